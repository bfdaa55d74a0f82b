"""Segmentation quality and speed on real labeled scenes (mOSD) and on simulated runs.

For every method and setting: per mOSD category (learn 0-16 boxes, 17-24 stacked boxes, 25-32
occluded objects, 33-44 cylindric objects) recall, precision and F1 at IoU 0.5, recall at
IoU 0.8, merges and splits (definitions: occlusion_cli/segment/scoring.py; a truth segment is
one mOSD label, background 0-9; points without coordinates belong to no segment), and the time
per scene: the whole segment_cloud call (crop, plane, method) on one pinned CPU, CPU and wall
time, median over the scenes, every setting run on each scene in turn so that they share the
machine's load.

    python benchmarks/segmentation.py [--data ../shared/data] [--scenes 0-44]
    python benchmarks/segmentation.py --cross-validate      # how the crease parameters were chosen
    python benchmarks/segmentation.py --sim RUN_DIR [RUN_DIR ...] [--every 4]

``--cross-validate`` scores the crease method over a grid of its three parameters (chord,
seed and merge thresholds) and the support margin, then chooses them by cross-validation over
whole scenes: leave one category out (choose on the other three, score the fourth) and five
folds of scenes; it prints the choice of each fold and the held-out scores. ``--sim`` scores
the frames of simulated runs (`occlude simulate --recipe datasets/clutter_high.toml --seed S
--out RUN_DIR`, seeds 0-99 only): truth = the per-point instance ``label`` (0 = floor), over
every instance in view and over those with at least ``--min-size`` visible points (the
smallest segment a method may report).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from occlusion_cli.cli.output import format_table  # noqa: E402
from occlusion_cli.io.pcd import read_pcd  # noqa: E402
from occlusion_cli.segment import SegmentParams, segment_cloud  # noqa: E402
from occlusion_cli.segment.scoring import (  # noqa: E402
    ScoreReport,
    combine_reports,
    parse_label_set,
    score_segmentation,
)

CATEGORIES = {
    "boxes": range(0, 17),
    "stacked": range(17, 25),
    "occluded": range(25, 33),
    "cylindric": range(33, 45),
}
# mOSD: 0.58-1.30 m away, so no 0.8 m near limit; 1 cm tolerance separates more than 2 cm.
MOSD = dict(min_range_m=0.0, tolerance_m=0.01)
SETTINGS: dict[str, SegmentParams] = {
    "euclidean 1 cm, dominant plane": SegmentParams(**MOSD, method="euclidean", plane_selection="dominant"),
    "euclidean 2 cm, dominant plane": SegmentParams(min_range_m=0.0, tolerance_m=0.02, method="euclidean",
                                                    plane_selection="dominant"),
    "euclidean-grid 1 cm, dominant": SegmentParams(**MOSD, method="euclidean-grid", plane_selection="dominant"),
    "euclidean 1 cm, support plane": SegmentParams(**MOSD, method="euclidean", plane_selection="support"),
    "crease, dominant plane": SegmentParams(**MOSD, method="crease", plane_selection="dominant"),
    "crease, support plane": SegmentParams(**MOSD, method="crease", plane_selection="support"),
    "defaults (min-range 0)": SegmentParams(min_range_m=0.0),
}

# --cross-validate: the grid (chord metres, seed sigmas, merge sigmas, support margin sigmas)
CV_CHORDS = (0.006, 0.01, 0.014)
CV_SEEDS = (1.5, 2.0, 3.0)
CV_MERGES = (1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
CV_MARGINS = (3.0, 4.0, 5.0)


def category_of(scene: int) -> str:
    return next(name for name, scenes in CATEGORIES.items() if scene in scenes)


def pin_one_cpu() -> None:
    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[0]})


def score_table(reports: dict[str, dict[int, ScoreReport]], times: dict[str, list[tuple[float, float]]]) -> str:
    rows = []
    for name, by_scene in reports.items():
        groups = [(cat, [by_scene[s] for s in scenes if s in by_scene]) for cat, scenes in CATEGORIES.items()]
        groups.append(("all", list(by_scene.values())))
        first = True
        for cat, group in groups:
            if not group:
                continue
            r = combine_reports(group)
            row = [name if first else "", cat, str(r.n_segments), str(r.n_clusters), f"{r.recall(0.5):.3f}", f"{r.precision(0.5):.3f}",
                   f"{r.f1(0.5):.3f}", f"{r.recall(0.8):.3f}", str(r.merges), str(r.splits)]
            if cat == "all" and times.get(name):
                cpu = statistics.median(t[0] for t in times[name]) * 1000
                wall = statistics.median(t[1] for t in times[name]) * 1000
                row += [f"{cpu:.0f}", f"{wall:.0f}"]
            else:
                row += ["", ""]
            rows.append(row)
            first = False
    header = ["setting", "category", "segments", "clusters", "R@0.5", "P@0.5", "F1@0.5", "R@0.8",
              "merges", "splits", "cpu ms", "wall ms"]
    return format_table(header, rows)


def run_mosd(data: Path, scenes: list[int]) -> None:
    pin_one_cpu()
    reports: dict[str, dict[int, ScoreReport]] = {name: {} for name in SETTINGS}
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in SETTINGS}
    methods_ran: dict[str, set[str]] = {name: set() for name in SETTINGS}
    stage_times: dict[str, list[tuple[float, float]]] = {}
    background = parse_label_set("0-9")
    for scene in scenes:
        cloud = read_pcd(data / "mosd" / f"learn{scene}.pcd")
        truth = cloud.field("label")
        valid = cloud.finite_mask()
        for name, params in SETTINGS.items():
            cpu, wall = time.process_time(), time.perf_counter()
            seg = segment_cloud(cloud, params)
            times[name].append((time.process_time() - cpu, time.perf_counter() - wall))
            methods_ran[name].add(seg.method)
            reports[name][scene] = score_segmentation(seg.labels, truth, background, valid=valid)
        method_times(cloud, stage_times)
        print(f"learn{scene} done", file=sys.stderr, flush=True)
    print(f"mOSD learn scenes {scenes[0]}-{scenes[-1]} ({len(scenes)}), IoU thresholds 0.5 / 0.8; "
          "time = one segment_cloud call per VGA scene on one pinned CPU, median")
    print(score_table(reports, times))
    for name, ran in methods_ran.items():
        print(f"  {name}: method run {', '.join(sorted(ran))}")
    print("\nthe segmentation step alone (after crop and support plane, same kept points), one "
          "pinned CPU, median over the scenes:")
    print(format_table(["method", "cpu ms", "wall ms"], [
        [name, f"{statistics.median(t[0] for t in ts) * 1000:.1f}",
         f"{statistics.median(t[1] for t in ts) * 1000:.1f}"] for name, ts in stage_times.items()]))


STAGE_METHODS = ("euclidean", "euclidean-grid", "crease")


def method_times(cloud: Any, out: dict[str, list[tuple[float, float]]]) -> None:
    """Time each of :data:`STAGE_METHODS` alone on the kept points of ``cloud`` (support plane,
    mOSD settings), in turn, appending (cpu s, wall s) to ``out[name]``."""
    from occlusion_cli.segment.methods import MethodInput, get_method

    seg = segment_cloud(cloud, SegmentParams(**MOSD, plane_selection="support"))
    for name in STAGE_METHODS:
        params = SegmentParams(**MOSD, method=name, plane_selection="support")
        inp = MethodInput(stored_points=cloud.points, kept=seg.kept, shape=cloud.shape,
                          params=params, colors=cloud.colors, plane=seg.plane_coefficients)
        function = get_method(name).load()
        function(inp)  # first call: imports and caches outside the timing
        cpu, wall = time.process_time(), time.perf_counter()
        function(inp)
        out.setdefault(name, []).append((time.process_time() - cpu, time.perf_counter() - wall))


# --------------------------------------------------------------------- cross-validation


def cv_grid_scores(
    data: Path, scenes: list[int], cache: Path | None = None
) -> dict[tuple[float, float, float, float], dict[int, ScoreReport]]:
    """Per grid point (chord, seed, merge, margin) and scene, the crease method's scores. Regions
    depend on (chord, seed, margin) only; the merge threshold is applied to them afterwards.
    With ``cache`` (a folder), each scene's scores are kept in a pickle there and reused."""
    import pickle

    from occlusion_cli.features.grid_normals import estimate_intrinsics
    from occlusion_cli.segment import support
    from occlusion_cli.segment.crease import crease_regions, merge_regions
    from occlusion_cli.segment.labels import order_labels

    base = SegmentParams(**MOSD, method="crease", plane_selection="support")
    out: dict[tuple[float, float, float, float], dict[int, ScoreReport]] = {}
    background = parse_label_set("0-9")
    saved_margin = support.NOISE_SIGMAS
    try:
        for scene in scenes:
            cached = None if cache is None else cache / f"learn{scene}.pkl"
            if cached is not None and cached.exists():
                for key, report in pickle.loads(cached.read_bytes()).items():
                    out.setdefault(key, {})[scene] = report
                continue
            mine: dict[tuple[float, float, float, float], ScoreReport] = {}
            cloud = read_pcd(data / "mosd" / f"learn{scene}.pcd")
            truth, valid = cloud.field("label"), cloud.finite_mask()
            intrinsics = estimate_intrinsics(cloud.points, cloud.shape)
            assert intrinsics is not None
            f_px = 0.5 * (intrinsics.fx + intrinsics.fy)
            points = cloud.points.astype(np.float64)
            # scores only depend on the points in a truth segment or a cluster: score those
            foreground = (~np.isin(truth, np.fromiter(background, dtype=np.int64))) & valid
            for margin in CV_MARGINS:
                support.NOISE_SIGMAS = margin
                seg = segment_cloud(cloud, dataclasses.replace(base, method="euclidean"))
                kept = seg.kept
                scored = foreground | kept
                for chord, seed in itertools.product(CV_CHORDS, CV_SEEDS):
                    label, pairs, medians = crease_regions(points, kept, cloud.shape, f_px, chord, seed)
                    for merge in CV_MERGES:
                        labels = order_labels(merge_regions(label, pairs, medians, merge),
                                              base.min_cluster_size, base.max_cluster_size)
                        mine[(chord, seed, merge, margin)] = score_segmentation(
                            labels[scored], truth[scored], background)
            for key, report in mine.items():
                out.setdefault(key, {})[scene] = report
            if cached is not None:
                cache.mkdir(parents=True, exist_ok=True)
                cached.write_bytes(pickle.dumps(mine))
            print(f"learn{scene} done", file=sys.stderr, flush=True)
    finally:
        support.NOISE_SIGMAS = saved_margin
    return out


def _objective(by_scene: dict[int, ScoreReport], scenes: list[int]) -> float:
    """F1 at IoU 0.5 pooled over ``scenes``, ties broken by recall at 0.8."""
    r = combine_reports([by_scene[s] for s in scenes])
    return r.f1(0.5) + 1e-3 * r.recall(0.8)


def run_cross_validation(data: Path, scenes: list[int], cache: Path | None) -> None:
    grid = cv_grid_scores(data, scenes, cache)
    folds: list[tuple[str, list[int]]] = [(f"leave out {c}", [s for s in CATEGORIES[c] if s in scenes])
                                          for c in CATEGORIES]
    rng = np.random.default_rng(0)
    shuffled = list(rng.permutation(scenes))
    folds += [(f"scene fold {k + 1}/5", sorted(int(s) for s in shuffled[k::5])) for k in range(5)]
    rows = []
    for name, held_out in folds:
        train = [s for s in scenes if s not in held_out]
        best = max(grid, key=lambda key: _objective(grid[key], train))
        test = combine_reports([grid[best][s] for s in held_out])
        rows.append([name, f"{best[0]:g}", f"{best[1]:g}", f"{best[2]:g}", f"{best[3]:g}",
                     f"{test.recall(0.5):.3f}", f"{test.precision(0.5):.3f}", f"{test.f1(0.5):.3f}",
                     str(test.merges), str(test.splits)])
    best_all = max(grid, key=lambda key: _objective(grid[key], scenes))
    print("crease parameters chosen on the training scenes of each fold (max pooled F1@0.5), "
          "scored on the held-out scenes")
    print(format_table(["fold", "chord m", "seed sigma", "merge sigma", "margin sigma", "R@0.5", "P@0.5",
                        "F1@0.5", "merges", "splits"], rows))
    print(f"chosen on all {len(scenes)} scenes: chord {best_all[0]} m, seed {best_all[1]}, "
          f"merge {best_all[2]}, support margin {best_all[3]} sigma")
    # how flat the optimum is: F1 over all scenes around the choice
    near = sorted(grid, key=lambda key: -_objective(grid[key], scenes))[:10]
    print("the ten best grid points on all scenes (chord, seed, merge, margin): F1@0.5")
    for key in near:
        print(f"  {key}: {combine_reports([grid[key][s] for s in scenes]).f1(0.5):.3f}")


# --------------------------------------------------------------------- simulated runs


def run_sim(dirs: list[Path], every: int, min_size: int) -> None:
    pin_one_cpu()
    settings = {
        "euclidean 2 cm, dominant plane": SegmentParams(method="euclidean", plane_selection="dominant"),
        "euclidean-grid 2 cm, dominant": SegmentParams(method="euclidean-grid", plane_selection="dominant"),
        "euclidean 2 cm, support plane": SegmentParams(method="euclidean", plane_selection="support"),
        "crease, support plane": SegmentParams(method="crease", plane_selection="support"),
        "defaults": SegmentParams(),
    }
    reports: dict[str, list[ScoreReport]] = {name: [] for name in settings}
    visible: dict[str, list[ScoreReport]] = {name: [] for name in settings}
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in settings}
    n_frames = 0
    for run in dirs:
        frames = sorted(run.glob("frame_*.pcd"))[::every]
        for path in frames:
            cloud = read_pcd(path)
            truth = cloud.field("label").astype(np.int64)
            valid = cloud.finite_mask()
            sizes = np.bincount(truth[valid], minlength=int(truth.max()) + 1)
            small = [int(v) for v in np.flatnonzero((sizes > 0) & (sizes < min_size)) if v > 0]
            n_frames += 1
            for name, params in settings.items():
                cpu, wall = time.process_time(), time.perf_counter()
                seg = segment_cloud(cloud, params)
                times[name].append((time.process_time() - cpu, time.perf_counter() - wall))
                reports[name].append(score_segmentation(seg.labels, truth, (0,), valid=valid))
                visible[name].append(score_segmentation(seg.labels, truth, (0, *small), valid=valid))
        print(f"{run} done", file=sys.stderr, flush=True)
    rows = []
    for name in settings:
        for what, group in (("all in view", reports[name]), (f">= {min_size} points", visible[name])):
            r = combine_reports(group)
            cpu = statistics.median(t[0] for t in times[name]) * 1000
            wall = statistics.median(t[1] for t in times[name]) * 1000
            rows.append([name if what == "all in view" else "", what, str(r.n_segments), str(r.n_clusters),
                         f"{r.recall(0.5):.3f}", f"{r.precision(0.5):.3f}", f"{r.f1(0.5):.3f}",
                         f"{r.recall(0.8):.3f}", str(r.merges), str(r.splits),
                         f"{cpu:.0f}" if what == "all in view" else "", f"{wall:.0f}" if what == "all in view" else ""])
    print(f"{n_frames} simulated frames (every {every}th of {len(dirs)} runs); truth = instance label, floor 0")
    print(format_table(["setting", "instances", "segments", "clusters", "R@0.5", "P@0.5", "F1@0.5", "R@0.8",
                        "merges", "splits", "cpu ms", "wall ms"], rows))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    parser.add_argument("--scenes", default="0-44", help="mOSD learn scenes (ranges a-b, commas)")
    parser.add_argument("--cross-validate", action="store_true")
    parser.add_argument("--cv-cache", type=Path, default=None,
                        help="--cross-validate: folder keeping each scene's grid scores")
    parser.add_argument("--sim", type=Path, nargs="+", default=None, help="simulated run folders")
    parser.add_argument("--every", type=int, default=4, help="--sim: score every n-th frame")
    parser.add_argument("--min-size", type=int, default=SegmentParams().min_cluster_size)
    args = parser.parse_args()
    scenes = sorted(parse_label_set(args.scenes))
    if args.sim:
        run_sim(args.sim, args.every, args.min_size)
    elif args.cross_validate:
        run_cross_validation(args.data, scenes, args.cv_cache)
    else:
        run_mosd(args.data, scenes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
