"""The simulator's eight classes on instances never seen in training, alone and inside cluttered
runs: the old and the new default descriptor of `occlude train` (and variants).

Training: ``datasets/objects8_train.toml`` (or ``--train objects8_occluded_train``) with seed 0.
Tests, seeds 1 and 2 (never 1000+, reserved):

- isolated views: the same recipe with the test seeds (instances are drawn per seed and
  dataset, so no test object is a training object);
- clutter: ``datasets/clutter_{low,medium,high}.toml`` runs; every object's visible points in
  every frame (its ground-truth ``label``, at least ``--min-points`` valid points) are one
  segment, described with normals over all object points of the frame (the floor removed, as
  a segmentation does) and classified. This measures recognition of partly hidden objects, not
  segmentation.

C and gamma (and the block weight) by a grid search over 5 grouped folds of training
instances. Accuracy with Wilson (segments) and bootstrap (instances) 95 % intervals, and the
Brier score of the probabilities. An accuracy table run by hand (tens of minutes):

    python benchmarks/sim_clutter_classification.py [--steps 60] [--seeds 1,2] [--settings default,paper]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from occlusion_cli.cli.output import format_table  # noqa: E402
from occlusion_cli.features.covariance import DescriptorConfig, describe  # noqa: E402
from occlusion_cli.features.normals import NormalParams  # noqa: E402
from occlusion_cli.io.pcd import read_pcd  # noqa: E402
from occlusion_cli.learn.calibration import accuracy_intervals, calibration_report  # noqa: E402
from occlusion_cli.learn.dataset import load_moments  # noqa: E402
from occlusion_cli.learn.estimator import grid_search  # noqa: E402
from occlusion_cli.sim.recipe import class_table, load_recipe, make_dataset  # noqa: E402

SETTINGS: dict[str, dict[str, Any]] = {
    "paper": {"features": "xyz,rgb,normals", "regulariser": "additive", "normals": NormalParams(method="radius")},
    "paper-grid": {"features": "xyz,rgb,normals", "regulariser": "additive", "normals": NormalParams(method="grid")},
    "xyz,normals-radius": {"features": "xyz,normals", "normals": NormalParams(method="radius")},
    "xyz,normals-grid": {"features": "xyz,normals", "normals": NormalParams(method="grid")},
    "default-radius": {"features": "normals+xyz,normals", "normals": NormalParams(method="radius")},
    "default": {"features": "normals+xyz,normals"},
}


def clutter_segments(run: Path, config: DescriptorConfig, names: list[str], min_points: int) -> dict[str, np.ndarray]:
    """Descriptors of every object's visible points in every frame of a simulated run."""
    vectors, classes, units = [], [], []
    for frame in sorted(run.glob("frame_*.pcd")):
        cloud = read_pcd(frame)
        label = cloud.field("label").astype(np.int64)
        class_id = cloud.field("class_id").astype(np.int64)
        objects = np.where(cloud.finite_mask() & (label > 0), label, -1)
        present, counts = np.unique(objects[objects >= 0], return_counts=True)
        objects = np.where(np.isin(objects, present[counts < min_points]), -1, objects)
        if not np.any(objects >= 0):
            continue
        ids, vecs = describe(cloud, objects, config, normal_support=objects >= 0, skip_small=True)
        for obj, vec in zip(ids.tolist(), vecs, strict=True):
            cid = int(np.bincount(class_id[objects == obj]).argmax())
            vectors.append(vec)
            classes.append(names[cid - 1])
            units.append(f"{run.name}:{obj}")
    return {"vectors": np.array(vectors), "classes": np.array(classes), "units": np.array(units)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--train", default="objects8_train")
    parser.add_argument("--seeds", default="1,2", help="test seeds (0-99; 1000+ are reserved)")
    parser.add_argument("--steps", type=int, default=60, help="frames per clutter run")
    parser.add_argument("--clutter", default="clutter_low,clutter_medium,clutter_high")
    parser.add_argument("--settings", default=";".join(SETTINGS), help="names separated by ';'")
    parser.add_argument("--work", type=Path, default=None,
                        help="keep the simulated data here (reused when present) instead of a temporary folder")
    parser.add_argument("--min-points", type=int, default=100)
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    if any(s >= 1000 for s in seeds):
        print("seeds 1000 and above are reserved for the final evaluation", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = args.work or Path(tmp)

        def made(recipe: Any, seed: int, out: Path, **kwargs: Any) -> None:
            if not any(out.glob("*.json")):  # a finished dataset has its dataset.json / run.json
                make_dataset(recipe, seed, out, **kwargs)

        train_recipe = load_recipe(HERE.parent / "datasets" / f"{args.train}.toml")
        names = class_table(train_recipe)
        start = time.perf_counter()
        made(train_recipe, 0, root / args.train)
        views = load_recipe(HERE.parent / "datasets" / "objects8_train.toml")
        for seed in seeds:
            made(views, seed, root / f"views_{seed}")
        runs = []
        for name in args.clutter.split(","):
            for seed in seeds:
                out = root / f"{name}_{seed}_{args.steps}"
                made(load_recipe(HERE.parent / "datasets" / f"{name}.toml"), seed, out, steps=args.steps)
                runs.append((name, out))
        print(f"simulated in {time.perf_counter() - start:.0f} s", file=sys.stderr)
        for key in args.settings.split(";"):
            config = DescriptorConfig(**SETTINGS[key])
            start = time.perf_counter()
            train = load_moments(root / args.train, config.normals if config.uses_normals else None).describe(config)
            model, report = grid_search(train.vectors, train.classes, train.groups, block_sizes=config.block_lengths)
            parts: dict[str, list[dict[str, np.ndarray]]] = {"isolated views": []}
            for seed in seeds:
                table = load_moments(root / f"views_{seed}", config.normals if config.uses_normals else None).describe(config)
                parts["isolated views"].append({"vectors": table.vectors, "classes": table.classes,
                                                "units": np.char.add(f"s{seed}:", table.groups)})
            for name, out in runs:
                parts.setdefault(name, []).append(clutter_segments(out, config, names, args.min_points))
            tests = {name: {k: np.concatenate([p[k] for p in chunks]) for k in ("vectors", "classes", "units")}
                     for name, chunks in parts.items()}
            for test_name, data in tests.items():
                predicted = model.predict(data["vectors"])
                iv = accuracy_intervals(data["classes"], predicted, data["units"])
                cal = calibration_report(model.predict_proba(data["vectors"]), data["classes"],
                                         model.classes_.tolist())
                rows.append([key, config.feature_spec, config.normals.method, test_name, iv["n_segments"],
                             iv["n_units"], round(iv["accuracy"], 3),
                             "-".join(f"{v:.3f}" for v in iv["accuracy_wilson_95"]),
                             "-".join(f"{v:.3f}" for v in iv["accuracy_bootstrap_95"]),
                             round(iv["balanced_accuracy"], 3), round(cal["brier"], 3),
                             round(time.perf_counter() - start, 1)])
                print(format_table(HEADERS, rows[-1:]), file=sys.stderr, flush=True)
    print(f"simulator, 8 classes, unseen instances: train {args.train} seed 0; tests seeds {args.seeds}; "
          f"clutter runs {args.steps} frames, segments = ground-truth visible points >= {args.min_points}")
    print(format_table(HEADERS, rows))
    return 0


HEADERS = ["setting", "features", "normals", "test", "segments", "objects", "accuracy", "Wilson 95",
           "bootstrap 95", "balanced", "Brier", "s"]

if __name__ == "__main__":
    sys.exit(main())
