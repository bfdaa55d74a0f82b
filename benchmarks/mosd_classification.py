"""Reproduce docs/classification.md's mOSD table: boxes against cylinders, leave one scene out.

Objects are cut by their ground-truth labels from the real mOSD Kinect scenes (box scenes 0,
5, 10 against cylinder scenes 33, 38, 40, 44 of ../shared/data/mosd), described with each
feature / normalisation / normal setting, and scored by leave-one-scene-out with the grid
search nested inside each training part. An accuracy table, not a timing one; it lives here
because, like the benchmarks, it is run by hand and quoted (about a minute on two cores).

    python benchmarks/mosd_classification.py [--data ../shared/data]

``--scenes all`` uses every box and cylinder learn scene (boxes 0-16 against cylinders 33-44);
``--normals radius,hybrid,grid,grid-segment`` compares normal methods instead of the fixed
settings, for each of ``--features`` (docs/performance.md's choice of the default normals):

    python benchmarks/mosd_classification.py --scenes all --normals radius,hybrid,grid,grid-segment
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from occlusion_cli.cli.output import format_table  # noqa: E402
from occlusion_cli.features.covariance import DescriptorConfig  # noqa: E402
from occlusion_cli.features.normals import NormalParams  # noqa: E402
from occlusion_cli.learn.dataset import load_dataset  # noqa: E402
from occlusion_cli.learn.evaluate import cross_validate  # noqa: E402

BOX_SCENES = (0, 5, 10)
CYLINDER_SCENES = (33, 38, 40, 44)
SETTINGS = [
    ("xyz,rgb,normals", "raw", NormalParams(method="radius", radius_m=0.03)),
    ("xyz,rgb,normals", "raw", NormalParams(method="hybrid", radius_m=0.03, k=30)),
    ("xyz,rgb,normals", "core", NormalParams(method="radius", radius_m=0.03)),
    ("xyz,normals", "raw", NormalParams(method="radius", radius_m=0.03)),
    ("xyz,normals", "raw", NormalParams(method="hybrid", radius_m=0.03, k=30)),
    ("xyz,normals", "core", NormalParams(method="radius", radius_m=0.03)),
]


ALL_BOX_SCENES = tuple(range(0, 17))
ALL_CYLINDER_SCENES = tuple(range(33, 45))


def normal_setting(method: str, radius_m: float = 0.03, k: int = 30) -> NormalParams:
    """The normal setting compared under one method name."""
    return NormalParams(method=method, radius_m=radius_m, k=k)


def normals_label(normals: NormalParams) -> str:
    if normals.method == "hybrid":
        return f"hybrid k={normals.k} {normals.radius_m} m"
    return f"{normals.method} {normals.radius_m} m"


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    parser.add_argument("--scenes", choices=["paper", "all"], default="paper",
                        help="paper: boxes 0, 5, 10 vs cylinders 33, 38, 40, 44; all: 0-16 vs 33-44")
    parser.add_argument("--normals", default="", help="comma-separated normal methods to compare")
    parser.add_argument("--features", default="xyz,rgb,normals;xyz,normals",
                        help="feature sets for --normals, separated by ';'")
    args = parser.parse_args()
    settings = SETTINGS
    if args.normals:
        settings = [(f, "raw", normal_setting(m)) for f in args.features.split(";")
                    for m in args.normals.split(",")]
    box_scenes, cylinder_scenes = (
        (ALL_BOX_SCENES, ALL_CYLINDER_SCENES) if args.scenes == "all" else (BOX_SCENES, CYLINDER_SCENES)
    )
    lines = ['object_labels = "mosd"']
    for scenes, cls in [(box_scenes, "box"), (cylinder_scenes, "cylinder")]:
        for s in scenes:
            path = args.data / "mosd" / f"learn{s}.pcd"
            if not path.is_file():
                print(f"missing {path}", file=sys.stderr)
                return 1
            lines += ["[[scene]]", f'file = "{path}"', f'class = "{cls}"']
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        manifest = Path(tmp) / "mosd.toml"
        manifest.write_text("\n".join(lines) + "\n")
        for features, normalisation, normals in settings:
            start = time.perf_counter()
            config = DescriptorConfig(features=features, normalisation=normalisation, normals=normals)
            table = load_dataset(manifest, config)
            described = time.perf_counter() - start
            report = cross_validate(table, "group")
            errors = int(round((1 - report["accuracy"]) * len(table)))
            rows.append([features, normalisation, normals_label(normals), len(table),
                         round(report["accuracy"], 3), errors, round(report["balanced_accuracy"], 3),
                         round(report["majority_baseline"], 3), round(described, 1),
                         round(time.perf_counter() - start, 1)])
            print(format_table(["features", "norm", "normals", "objects", "accuracy", "errors", "balanced",
                                "majority", "describe s", "s"], rows[-1:]), file=sys.stderr, flush=True)
    counts = f"{len(box_scenes)} box scenes vs {len(cylinder_scenes)} cylinder scenes"
    print(f"mOSD boxes vs cylinders ({counts}), leave-one-scene-out, nested grid search; "
          f"'describe s' = reading + normals + descriptors of all scenes")
    print(format_table(["features", "norm", "normals", "objects", "accuracy", "errors", "balanced", "majority",
                        "describe s", "s"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
