"""euclidean-grid: Euclidean clustering with neighbours looked up on the image grid, against
the exact (PCL-semantics) clustering on real frames and on scenes built to test its limits."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import SegmentationError
from occlusion_cli.segment import SegmentParams, segment_cloud
from occlusion_cli.segment.euclidean import euclidean_clusters
from occlusion_cli.segment.grid import grid_components

F, H, W = 525.0, 60, 80


def plane_image(depth: float = 1.0) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    x = (u - W / 2) / F * depth
    y = (v - H / 2) / F * depth
    return np.stack([x, y, np.full((H, W), depth)], axis=-1).reshape(-1, 3)


def partition_differences(exact: np.ndarray, grid: np.ndarray) -> tuple[int, bool]:
    """(points of exact clusters outside the grid segment holding most of that cluster,
    whether every grid segment lies inside a single exact cluster)."""
    sel = grid >= 0
    pairs = np.unique(np.c_[grid[sel], exact[sel]], axis=0)
    nested = len(np.unique(pairs[:, 0])) == len(pairs) and bool(np.all(exact[sel] >= 0))
    moved = 0
    for k in range(int(exact.max()) + 1):
        members = grid[exact == k]
        moved += len(members) - np.unique(members, return_counts=True)[1].max()
    return moved, nested


@pytest.mark.parametrize("gap_px, joined", [(6, True), (15, False)])
def test_holes_narrower_than_the_tolerance_are_bridged_as_exact_clustering_does(gap_px, joined):
    pts = plane_image(1.0)  # 1.9 mm between pixels at 1 m
    keep = np.ones(H * W, bool)
    cols = np.arange(H * W) % W
    keep[(cols >= 30) & (cols < 30 + gap_px)] = False  # a vertical strip of missing pixels
    exact = euclidean_clusters(pts[keep], 0.02)
    grid = grid_components(pts, keep, (H, W), 0.02, F, F)
    assert len(np.unique(exact)) == (1 if joined else 2)
    assert len(np.unique(grid[keep])) == len(np.unique(exact))
    assert np.all(grid[~keep] == -1)


def test_a_surface_seen_past_a_thin_occluder_stays_one_segment():
    """A 3-pixel pole 0.5 m in front of a wall: exact clustering joins the wall across the pole
    (its two sides are 6 mm apart in 3-D); so must the grid, though the pixels between are kept."""
    wall = plane_image(1.0)
    pole = plane_image(0.5)
    cols = np.arange(H * W) % W
    in_pole = (cols >= 40) & (cols < 43)
    pts = np.where(in_pole[:, None], pole, wall)
    keep = np.ones(H * W, bool)
    exact = euclidean_clusters(pts, 0.02)
    grid = grid_components(pts, keep, (H, W), 0.02, F, F)
    assert len(np.unique(exact)) == 2  # wall, pole
    assert len(np.unique(grid)) == 2
    assert partition_differences(exact, grid) == (0, True)


def test_points_exactly_one_tolerance_apart_are_not_linked():
    step = 2.0**-9  # exactly representable, so every pixel pair is exactly `step` apart or more
    v, u = np.mgrid[0:H, 0:W]
    pts = np.stack([u * step, v * step, np.ones((H, W))], axis=-1).reshape(-1, 3)
    keep = np.ones(H * W, bool)
    comp = grid_components(pts, keep, (H, W), step, 512.0, 512.0)  # strict: nothing is closer
    assert len(np.unique(comp)) == H * W == len(np.unique(euclidean_clusters(pts, step)))
    comp = grid_components(pts, keep, (H, W), step * (1 + 1e-9), 512.0, 512.0)
    assert len(np.unique(comp)) == 1


@pytest.mark.slow
@pytest.mark.shared_data
@pytest.mark.parametrize("name", [
    "pcl/milk_cartoon_all_small_clorox.pcd", "pcl/office1.pcd",
    "pcl/frame_20121214T142255.814212.pcd", "mosd/learn0.pcd", "mosd/learn40.pcd",
])
def test_grid_clusters_equal_exact_euclidean_clusters_on_real_frames(shared_data, name):
    """Measured: the same partition on all 11 frames tried (office1: 1,113 clusters each).
    Allowed: a grid link needs both ends near the same image neighbourhood, so an exact link
    between two points far apart in the image could in principle be missed (the module doc);
    the test allows 0.1 % of the clustered points and no merge at all."""
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data(name))
    exact = segment_cloud(cloud, SegmentParams(min_range_m=0.0, min_cluster_size=1, method="euclidean"))
    grid = segment_cloud(cloud, SegmentParams(min_range_m=0.0, min_cluster_size=1, method="euclidean-grid"))
    assert grid.method == "euclidean-grid"
    assert np.array_equal(grid.kept, exact.kept)
    moved, nested = partition_differences(exact.labels, grid.labels)
    assert nested  # never a merge of exact clusters
    assert moved <= 0.001 * np.count_nonzero(exact.labels >= 0)
    big = [c.point_count for c in exact.clusters if c.point_count >= 100]
    assert sorted(big) == sorted(c.point_count for c in grid.clusters if c.point_count >= 100)


def test_euclidean_grid_needs_an_organized_cloud_and_falls_back_on_non_pinhole_images():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (H * W, 3)) + [0, 0, 2]
    with pytest.raises(SegmentationError):
        segment_cloud(PointCloud(pts), SegmentParams(method="euclidean-grid"))
    # an image that no pinhole camera made (e.g. an organized lidar scan): exact clustering
    organized = PointCloud(pts, shape=(H, W))
    params = SegmentParams(method="euclidean-grid", remove_plane=False, min_cluster_size=1, tolerance_m=0.2)
    got = segment_cloud(organized, params)
    want = segment_cloud(organized, SegmentParams(remove_plane=False, min_cluster_size=1, tolerance_m=0.2,
                                                  method="euclidean"))
    assert np.array_equal(got.labels, want.labels)
