"""Time each segmentation stage on real VGA frames, beside the same steps done by Open3D alone.

occlude: read_pcd, range crop, voxel grid, RANSAC plane, Euclidean clustering (exact PCL
semantics), total. Open3D: o3d.io.read_point_cloud, remove_non_finite_points, crop (z range),
voxel_down_sample, segment_plane, cluster_dbscan(eps=tolerance, min_points=1) (the same
partition as PCL's Euclidean clustering). Medians of N runs; ratio = occlude / Open3D
(< 1: occlude is faster).

    python benchmarks/bench_segment.py [--runs 5] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from occlusion_cli.cli.output import format_table
from occlusion_cli.io.pcd import read_pcd
from occlusion_cli.segment.euclidean import connected_cells
from occlusion_cli.segment.filters import fit_plane_ransac, range_mask, voxel_downsample

FRAMES = [
    "pcl/milk_cartoon_all_small_clorox.pcd",
    "pcl/office1.pcd",
    "pcl/frame_20121214T142255.814212.pcd",
    "mosd/learn0.pcd",
    "mosd/learn33.pcd",
]
STAGES = ["read", "crop", "voxel", "plane", "cluster", "total"]


def occlude_stages(path: Path, cfg: dict) -> tuple[dict[str, float], int]:
    """One run of occlude's chain; seconds per stage and the number of clusters (>= 1 point)."""
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    cloud = read_pcd(path)
    t["read"] = time.perf_counter() - t0
    s = time.perf_counter()
    pts = cloud.points[range_mask(cloud.points, cfg["min_z"], cfg["max_z"])].astype(np.float64)
    t["crop"] = time.perf_counter() - s
    s = time.perf_counter()
    if cfg["voxel"]:
        pts, _ = voxel_downsample(pts, cfg["voxel"])
    t["voxel"] = time.perf_counter() - s
    s = time.perf_counter()
    fit = fit_plane_ransac(pts, cfg["plane"], cfg["iterations"], seed=0)
    rest = pts if fit is None else pts[~fit.inliers]
    t["plane"] = time.perf_counter() - s
    s = time.perf_counter()
    comp = connected_cells(rest, cfg["tolerance"])
    t["cluster"] = time.perf_counter() - s
    t["total"] = time.perf_counter() - t0
    return t, int(comp.max()) + 1 if len(comp) else 0


def open3d_stages(path: Path, cfg: dict) -> tuple[dict[str, float], int]:
    """The same chain with Open3D only."""
    import open3d as o3d

    t: dict[str, float] = {}
    t0 = time.perf_counter()
    pc = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    t["read"] = time.perf_counter() - t0
    s = time.perf_counter()
    pc = pc.remove_non_finite_points()
    box = o3d.geometry.AxisAlignedBoundingBox([-1e6, -1e6, cfg["min_z"]], [1e6, 1e6, cfg["max_z"]])
    pc = pc.crop(box)
    t["crop"] = time.perf_counter() - s
    s = time.perf_counter()
    if cfg["voxel"]:
        pc = pc.voxel_down_sample(cfg["voxel"])
    t["voxel"] = time.perf_counter() - s
    s = time.perf_counter()
    _, inliers = pc.segment_plane(cfg["plane"], 3, cfg["iterations"])
    pc = pc.select_by_index(inliers, invert=True)
    t["plane"] = time.perf_counter() - s
    s = time.perf_counter()
    labels = np.asarray(pc.cluster_dbscan(cfg["tolerance"], 1, print_progress=False))
    t["cluster"] = time.perf_counter() - s
    t["total"] = time.perf_counter() - t0
    return t, int(labels.max()) + 1 if len(labels) else 0


def median_times(fn: Callable, path: Path, cfg: dict, runs: int) -> tuple[dict[str, float], int]:
    samples = [fn(path, cfg) for _ in range(runs)]
    return {k: statistics.median(s[0][k] for s in samples) for k in STAGES}, samples[-1][1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data"
    )
    parser.add_argument("--full-res-runs", type=int, default=3,
                        help="runs of the full-resolution (no voxel grid) configuration; 0 skips it")  # fmt: skip
    args = parser.parse_args()

    import open3d as o3d  # noqa: F401  (import once, outside the timings)

    configs = [
        ("voxel 5 mm", dict(min_z=0.0, max_z=3.5, voxel=0.005, plane=0.015, iterations=1000, tolerance=0.02), args.runs),
        ("full res", dict(min_z=0.0, max_z=3.5, voxel=None, plane=0.015, iterations=1000, tolerance=0.02), args.full_res_runs),
    ]  # fmt: skip
    for name, cfg, runs in configs:
        if runs <= 0:
            continue
        rows = []
        for rel in FRAMES:
            path = args.data / rel
            if not path.exists():
                print(f"skipping {path} (not found)")
                continue
            ours, n_ours = median_times(occlude_stages, path, cfg, runs)
            theirs, n_theirs = median_times(open3d_stages, path, cfg, runs)
            for stage in STAGES:
                rows.append(
                    [
                        Path(rel).stem[:22] if stage == "read" else "",
                        stage,
                        1000 * ours[stage],
                        1000 * theirs[stage],
                        ours[stage] / theirs[stage] if theirs[stage] > 0 else float("nan"),
                    ]
                )
            rows.append(["", "clusters", n_ours, n_theirs, ""])
        print(
            f"\n{name}: z 0-3.5 m, plane 15 mm / 1000 iterations, tolerance 20 mm; median of {runs} runs"
        )
        print(format_table(["frame", "stage", "occlude ms", "open3d ms", "ratio"], rows))


if __name__ == "__main__":
    main()
