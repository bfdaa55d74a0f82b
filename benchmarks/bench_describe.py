"""Descriptors per second and SVM train / predict times, beside baselines measured in the same run.

1. Real frame (PCL milk scene, CORE's three clusters): normals once per frame over the
   filtered cloud, then three descriptors — against CORE's way, normals recomputed for every
   cluster over the whole filtered cloud (what made CORE take ~2.2 s per cluster).
2. Synthetic segments (precomputed normals): covariance + batched eigh logarithm, against
   the same covariances with ``scipy.linalg.logm`` one matrix at a time.
3. SVM on 45-number vectors: fit (with Platt probabilities), grid search (5 x 5, 5-fold),
   predict of 1000 vectors — against scikit-learn's SVC fit / predict on the same data.

Medians of N runs; ratio = occlude / baseline (< 1: occlude is faster).

    python benchmarks/bench_describe.py [--runs 3] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from occlusion_cli.cli.output import format_table
from occlusion_cli.features.covariance import (
    DescriptorConfig,
    covariance_of_features,
    describe,
    feature_matrix,
)
from occlusion_cli.features.normals import NormalParams, cloud_normals
from occlusion_cli.features.spd import log_euclidean_vectors, vectorize_log


def median_time(func: Callable[[], object], runs: int) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        func()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def real_frame_rows(data: Path, runs: int) -> list[list[object]]:
    from occlusion_cli.io.pcd import read_pcd
    from occlusion_cli.segment.filters import fit_plane_ransac, range_mask

    cloud_path = data / "pcl/milk_cartoon_all_small_clorox.pcd"
    ref = data.parent / "reference/core_milk"
    if not cloud_path.exists() or not ref.exists():
        return [["milk frame (missing data)", "-", "-", "-", "-"]]
    cloud = read_pcd(cloud_path)
    kept = np.flatnonzero(range_mask(cloud.points, 0.0, 1.5) & (cloud.points[:, 2] > 0))
    plane = fit_plane_ransac(cloud.points[kept], 0.015)
    support = np.zeros(len(cloud), bool)
    support[kept[~plane.inliers]] = True
    labels = np.full(len(cloud), -1)
    for k in range(3):
        labels[np.loadtxt(ref / f"milk_default_c{k}.pixels.txt", dtype=np.int64)] = k
    rows = []
    for method in ("radius", "hybrid"):
        cfg = DescriptorConfig(normalisation="core", normals=NormalParams(method=method, radius_m=0.03, k=30))

        def once_per_frame(cfg: DescriptorConfig = cfg) -> None:
            describe(cloud, labels, cfg, normal_support=support)

        def per_cluster(cfg: DescriptorConfig = cfg) -> None:  # CORE's way: normals again per cluster
            for k in range(3):
                normals = cloud_normals(cloud, cfg.normals, support)
                idx = labels == k
                covariance_of_features(
                    feature_matrix(cloud.points[idx], cloud.colors[idx], normals[idx], cfg), cfg
                )

        ours = median_time(once_per_frame, runs)
        base = median_time(per_cluster, runs)
        rows.append([f"milk frame, 3 clusters, normals {method} 0.03 m", f"{ours:.3f}", f"{base:.3f}",
                     f"{ours / base:.2f}", f"{3 / ours:.1f}"])
    return rows


def synthetic_rows(runs: int) -> list[list[object]]:
    import scipy.linalg

    rng = np.random.default_rng(0)
    cfg = DescriptorConfig()
    n_seg, n_pts = 200, 2000
    segments = []
    for _ in range(n_seg):
        pts = rng.normal([0, 0, 1], 0.05, size=(n_pts, 3))
        cols = rng.integers(0, 256, size=(n_pts, 3)).astype(np.uint8)
        nrm = rng.normal(size=(n_pts, 3))
        segments.append(feature_matrix(pts, cols, nrm / np.linalg.norm(nrm, axis=1, keepdims=True), cfg))

    def ours() -> None:
        covs = np.stack([covariance_of_features(f, cfg) for f in segments])
        log_euclidean_vectors(covs)

    def baseline() -> None:
        covs = [covariance_of_features(f, cfg) for f in segments]
        vectorize_log(np.stack([scipy.linalg.logm(c).real for c in covs]))

    t_ours = median_time(ours, runs)
    t_base = median_time(baseline, runs)
    covs = np.stack([covariance_of_features(f, cfg) for f in segments])
    t_log = median_time(lambda: log_euclidean_vectors(covs), runs)
    t_log_base = median_time(lambda: [scipy.linalg.logm(c) for c in covs], runs)
    return [
        [f"{n_seg} segments x {n_pts} points: covariance + log", f"{t_ours:.3f}", f"{t_base:.3f}",
         f"{t_ours / t_base:.2f}", f"{n_seg / t_ours:.0f}"],
        [f"{n_seg} matrix logs only (batched eigh vs scipy logm)", f"{t_log:.4f}", f"{t_log_base:.4f}",
         f"{t_log / t_log_base:.2f}", f"{n_seg / t_log:.0f}"],
    ]


def svm_rows(runs: int) -> list[list[object]]:
    from sklearn.svm import SVC

    from occlusion_cli.learn.estimator import LogEuclideanSVC, grid_search

    rng = np.random.default_rng(1)
    n = 400
    X = np.r_[rng.normal(0, 1, (n // 2, 45)), rng.normal(0.3, 1, (n // 2, 45))]
    y = np.repeat(["a", "b"], n // 2)
    X_test = rng.normal(0.15, 1, (1000, 45))
    gamma = 0.01
    model = LogEuclideanSVC(C=1.0, gamma=gamma).fit(X, y)
    svc = SVC(C=1.0, gamma=gamma).fit(X, y)
    t_fit = median_time(lambda: LogEuclideanSVC(C=1.0, gamma=gamma, probability=False).fit(X, y), runs)
    t_fit_p = median_time(lambda: LogEuclideanSVC(C=1.0, gamma=gamma).fit(X, y), runs)
    t_svc_fit = median_time(lambda: SVC(C=1.0, gamma=gamma).fit(X, y), runs)
    t_pred = median_time(lambda: model.predict(X_test), runs)
    t_proba = median_time(lambda: model.predict_proba(X_test), runs)
    t_svc_pred = median_time(lambda: svc.predict(X_test), runs)
    t_grid = median_time(lambda: grid_search(X, y, cv=5), 1)
    return [
        [f"fit, {n} vectors (no probabilities)", f"{t_fit:.3f}", f"{t_svc_fit:.3f}", f"{t_fit / t_svc_fit:.2f}", "-"],
        [f"fit, {n} vectors + Platt (5-fold)", f"{t_fit_p:.3f}", f"{t_svc_fit:.3f}", f"{t_fit_p / t_svc_fit:.2f}", "-"],
        ["grid search 5 C x 5 gamma, 5-fold + refit", f"{t_grid:.3f}", "-", "-", "-"],
        ["predict 1000 vectors", f"{t_pred:.4f}", f"{t_svc_pred:.4f}", f"{t_pred / t_svc_pred:.2f}",
         f"{1000 / t_pred:.0f}"],
        ["predict_proba 1000 vectors", f"{t_proba:.4f}", f"{t_svc_pred:.4f}", f"{t_proba / t_svc_pred:.2f}",
         f"{1000 / t_proba:.0f}"],
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data")
    args = parser.parse_args()
    rows = real_frame_rows(args.data, args.runs) + synthetic_rows(args.runs) + svm_rows(args.runs)
    headers = ["case", "occlude s", "baseline s", "ratio", "per s"]
    print(format_table(headers, rows))
    print("baselines: CORE's per-cluster normals; scipy.linalg.logm per matrix; sklearn SVC fit/predict")


if __name__ == "__main__":
    main()
