"""The held-out occlusion study: does circling the cluster recognise what standing still cannot?

Runs, with whatever the repository's defaults are at the time (segmentation method, normals,
classifier training, tracker and fusion), the commands a user would run:

1. ``occlude simulate --recipe TRAIN_RECIPE --seed TRAIN_SEED``: training views (instances
   seeded by (seed, dataset name), so never the test runs' objects);
2. ``occlude train`` with the demo's classifier settings (``occlusion_cli.demo``: geometry
   features x, y, z, normals, because simulated instances draw their own colours; its normal
   method, C = 10 and the data's scale gamma, chosen on the development seeds 0-4,
   docs/study.md; everything else the defaults);
3. ``occlude study --simulate RECIPE --seeds SEEDS``: per seed, the robot circles the cluster
   steered by its own segmentation, and a standing-still control records as many frames from
   its start pose; both are tracked, fused and scored (docs/study.md).

It prints the study table (single-view accuracy, fused accuracy after half and one full
circle, standing still for as many frames, each with its counts) and writes everything under
``--work``. Seeds from 1000 on are for held-out evaluations, each run once, at the end:
1000-1009 (once, by an earlier version of the tracker), 1010-1019 and 1020-1029 have been
used (docs/study.md); a new evaluation takes new seeds.

    python benchmarks/occlusion_study.py --seeds 1030-1039 [--work occlusion-study]
    python benchmarks/occlusion_study.py --seeds 0-4 --work /tmp/dev      # development seeds
    python benchmarks/occlusion_study.py --seeds 0-9 --work /tmp/dev --support-height   # a setting tried

``--support-height`` and ``--block-weights`` go to ``occlude train`` (docs/study.md, "Ten
development seeds").
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def occlude(*args: str) -> str:
    """Run ``occlude ARGS`` (this interpreter's package), return stdout; stderr passes through."""
    done = subprocess.run([sys.executable, "-m", "occlusion_cli", *args], stdout=subprocess.PIPE, text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"occlude {' '.join(args)} failed with exit code {done.returncode}")
    return done.stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", required=True, help="simulator seeds of the test runs, e.g. 1030-1039")
    parser.add_argument("--recipe", default=str(ROOT / "datasets" / "clutter_high.toml"))
    parser.add_argument("--train-recipe", default=str(ROOT / "datasets" / "objects8_occluded_train15.toml"))
    parser.add_argument("--train-seed", type=int, default=0)
    parser.add_argument("--work", default="occlusion-study", help="folder for the training views, model and study")
    parser.add_argument("--reuse-model", action="store_true", help="keep a model already in --work")
    parser.add_argument("--normals", default=None, help="normal method of the classifier (default: the demo's)")
    parser.add_argument("--support-height", action="store_true",
                        help="train with the height above the support (occlude train --support-height)")
    parser.add_argument("--block-weights", default=None, help="occlude train --block-weights")
    args = parser.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    model = work / "model.npz"
    if not (args.reuse_model and model.is_file()):
        print(f"training views: {args.train_recipe} seed {args.train_seed}", file=sys.stderr)
        occlude("simulate", "--recipe", args.train_recipe, "--seed", str(args.train_seed), "--out", str(work / "train"),
                "--overwrite")
        print("training the classifier (the demo's settings, with occlude train)", file=sys.stderr)
        from occlusion_cli.demo import DEMO_C, DEMO_FEATURES, DEMO_NORMALS

        extra = (["--support-height"] if args.support_height else []) + (
            ["--block-weights", args.block_weights] if args.block_weights else [])
        occlude("train", str(work / "train"), "--model", str(model), "--report", str(work / "train_report.json"),
                "--features", ",".join(DEMO_FEATURES), "--normal-method", args.normals or DEMO_NORMALS,
                "--C", str(DEMO_C), "--gamma-scale", "1", "--cv", "group", *extra, "--overwrite")
    seeds = args.seeds
    held_out = ["--held-out"] if any(int(p.split("-")[-1]) >= 1000 for p in seeds.split(",")) else []
    print(f"study: {args.recipe} seeds {seeds}", file=sys.stderr)
    table = occlude("-v", "study", "--simulate", args.recipe, "--seeds", seeds, *held_out, "--model", str(model),
                    "--out", str(work / "study"), "--overwrite")
    print(table)
    summary = json.loads((work / "study" / "study.json").read_text(encoding="utf-8"))
    t = summary["totals"]
    moving, still = t["fused_circle"], t["still_fused"]
    print(f"fused after one circle {moving['accuracy']:.3f} ({moving['named']}/{moving['total']} objects), "
          f"standing still {still['accuracy']:.3f} ({still['named']}/{still['total']}): "
          f"{100 * (moving['accuracy'] - still['accuracy']):+.1f} points; {summary['recipe']}, seeds {seeds}; "
          f"{time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
