"""How much does steering by perception change the robot's circle? (Perception vs ground truth.)

For each recipe and seed, the same run is simulated twice: the law fed by the user's
segmentation (the default, ``[run] perception = "segmentation"``) and by the simulator's
ground-truth labels (``"truth"``, the old loop). From each run's ``poses.csv`` (what the law
saw and computed) and ``instances.csv`` (where the objects really are, used here only to score):

- ``swept``: degrees swept about the true cluster centre in the run's frames;
- ``r``: mean aiming radius |CA| over frames where the law saw objects (m);
- ``dist``: mean distance robot - true cluster centre (m); ``min``: its minimum;
- ``C err``: mean distance between the law's centroid C and the true cluster centre (m);
- ``lost``: frames in which the law saw nothing and ran on memory.

    python benchmarks/perception_loop.py [--recipes paper6,clutter_high] [--seeds 0-4] [--steps 120]

Seeds 1000 and above are reserved for the held-out occlusion study; the script refuses them.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def run_metrics(folder: Path) -> dict[str, float]:
    """The metrics of the module doc from a written run."""
    poses = _rows(folder / "poses.csv")
    inst = _rows(folder / "instances.csv")
    centre = np.array([np.mean([float(r["x_m"]) for r in inst]), np.mean([float(r["y_m"]) for r in inst])])
    xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in poses])
    bearing = np.unwrap(np.arctan2(xy[:, 1] - centre[1], xy[:, 0] - centre[0]))
    ok = [r for r in poses if r["aim_x_m"] and r["centroid_x_m"]]
    aim = np.array([[float(r["aim_x_m"]), float(r["aim_y_m"])] for r in ok]).reshape(-1, 2)
    cen = np.array([[float(r["centroid_x_m"]), float(r["centroid_y_m"])] for r in ok]).reshape(-1, 2)
    dist = np.linalg.norm(xy - centre, axis=1)
    return {
        "swept_deg": float(math.degrees(bearing[-1] - bearing[0])),
        "r_m": float(np.mean(np.linalg.norm(aim - cen, axis=1))) if len(ok) else float("nan"),
        "dist_m": float(dist.mean()),
        "min_dist_m": float(dist.min()),
        "centroid_error_m": float(np.mean(np.linalg.norm(cen - centre, axis=1))) if len(ok) else float("nan"),
        "memory_frames": float(sum(r["status"] != "ok" for r in poses)),
    }


def parse_seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    return seeds


def main(argv: list[str] | None = None) -> int:
    from occlusion_cli.cli.output import format_table
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipes", default="paper6,clutter_high")
    parser.add_argument("--seeds", default="0-4")
    parser.add_argument("--steps", type=int, default=None, help="frames per run (default: the recipe's)")
    args = parser.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    if any(s >= 1000 for s in seeds):
        parser.error("seeds >= 1000 are reserved for the held-out occlusion study")
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rows = []
    for name in args.recipes.split(","):
        recipe = load_recipe(ROOT / "datasets" / f"{name}.toml")
        per_mode: dict[str, list[dict[str, float]]] = {"segmentation": [], "truth": []}
        seconds: dict[str, list[float]] = {"segmentation": [], "truth": []}
        for seed in seeds:
            for mode in per_mode:
                tables = {**recipe.tables, "run": {**recipe.table("run"), "perception": mode}}
                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.process_time()
                    make_dataset(dataclasses.replace(recipe, tables=tables), seed, Path(tmp) / "run", steps=args.steps)
                    seconds[mode].append(time.process_time() - t0)
                    per_mode[mode].append(run_metrics(Path(tmp) / "run"))
        for mode, metrics in per_mode.items():
            def stat(key: str, metrics: list[dict[str, float]] = metrics) -> str:
                values = [m[key] for m in metrics]
                return f"{statistics.mean(values):.3f} ({min(values):.3f}-{max(values):.3f})"
            rows.append([name, mode, len(metrics), stat("swept_deg"), stat("r_m"), stat("dist_m"), stat("min_dist_m"),
                         stat("centroid_error_m"), stat("memory_frames"), f"{statistics.median(seconds[mode]):.1f}"])
        seg, tru = per_mode["segmentation"], per_mode["truth"]
        diffs = [abs(a["swept_deg"] - b["swept_deg"]) for a, b in zip(seg, tru, strict=True)]
        rdiff = [abs(a["r_m"] - b["r_m"]) for a, b in zip(seg, tru, strict=True)]
        rows.append([name, "|seg - truth|", len(seg), f"{statistics.mean(diffs):.3f} (max {max(diffs):.3f})",
                     f"{statistics.mean(rdiff):.3f} (max {max(rdiff):.3f})", "", "", "", "", ""])
    print(format_table(["recipe", "perception", "runs", "swept deg", "r m", "dist m", "min dist m", "C err m",
                        "memory frames", "cpu s/run"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
