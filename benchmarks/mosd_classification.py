"""Reproduce docs/classification.md's mOSD table: boxes against cylinders, leave one scene out.

Objects are cut by their ground-truth labels from the real mOSD Kinect scenes (box scenes 0,
5, 10 against cylinder scenes 33, 38, 40, 44 of ../shared/data/mosd), described with each
feature / normalisation / normal setting, and scored by leave-one-scene-out with the grid
search nested inside each training part. An accuracy table, not a timing one; it lives here
because, like the benchmarks, it is run by hand and quoted (about a minute on two cores).

    python benchmarks/mosd_classification.py [--data ../shared/data]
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


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    args = parser.parse_args()
    lines = ['object_labels = "mosd"']
    for scenes, cls in [(BOX_SCENES, "box"), (CYLINDER_SCENES, "cylinder")]:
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
        for features, normalisation, normals in SETTINGS:
            start = time.perf_counter()
            config = DescriptorConfig(features=features, normalisation=normalisation, normals=normals)
            table = load_dataset(manifest, config)
            report = cross_validate(table, "group")
            label = normals.method if normals.method == "radius" else f"hybrid k={normals.k}"
            rows.append([features, normalisation, f"{label} {normals.radius_m} m", len(table),
                         round(report["accuracy"], 3), round(report["balanced_accuracy"], 3),
                         round(report["majority_baseline"], 3), round(time.perf_counter() - start, 1)])
    print("mOSD boxes (learn 0, 5, 10) vs cylinders (33, 38, 40, 44), leave-one-scene-out, nested grid search")
    print(format_table(["features", "norm", "normals", "objects", "accuracy", "balanced", "majority", "s"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
