"""Range crop, voxel grid and RANSAC plane fit against hand-computed values and synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.errors import SegmentationError
from occlusion_cli.segment.filters import fit_plane_ransac, range_mask, voxel_downsample


def test_range_mask_inclusive_limits_and_nan():
    pts = np.array(
        [[0, 0, 0.79], [0, 0, 0.8], [1, 2, 2.0], [0, 0, 3.5], [0, 0, 3.51], [0, np.nan, 1.0]]
    )
    assert list(range_mask(pts, 0.8, 3.5)) == [False, True, True, True, False, False]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_range_mask_counts_the_finite_points_in_the_same_pass(dtype):
    from occlusion_cli import _kernels

    rng = np.random.default_rng(3)
    pts = rng.uniform(0.0, 5.0, (4001, 3)).astype(dtype)
    pts[rng.random(len(pts)) < 0.2] = np.nan
    pts[rng.random(len(pts)) < 0.05, 1] = -np.inf  # one non-finite coordinate is enough
    finite = np.isfinite(pts).all(axis=1)
    mask, n_finite = _kernels.range_mask_counted(pts, 1.0, 4.0)
    np.testing.assert_array_equal(mask, finite & (pts[:, 2] >= 1.0) & (pts[:, 2] <= 4.0))
    assert n_finite == int(finite.sum()) < len(pts)


def test_range_mask_uses_the_sensor_frame():
    # Sensor at (0, 0, 1) looking along -z of the cloud frame (rotation of 180 deg about x):
    # a point at cloud z = 0 is 1 m in front of it, a point at z = 3 is behind it.
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = [0.0, 0.0, 1.0]
    pts = np.array([[0.3, 0.2, 0.0], [0.0, 0.0, 3.0], [0.0, 0.0, -1.5]])
    # depths: 1.0, -2.0, 2.5
    assert list(range_mask(pts, 0.8, 2.0, pose)) == [True, False, False]
    assert list(range_mask(pts, 0.8, 3.0, pose)) == [True, False, True]


def test_voxel_downsample_centroids_by_hand():
    pts = np.array(
        [
            [0.01, 0.01, 0.01],
            [0.03, 0.01, 0.02],  # same 5 cm voxel as the first
            [-0.01, 0.0, 0.0],  # negative side: voxel -1 on x
            [0.06, 0.0, 0.0],
            [0.07, 0.04, 0.01],  # same voxel as the previous one
        ]
    )
    centroids, voxel_of = voxel_downsample(pts, 0.05)
    assert list(voxel_of) == [0, 0, 1, 2, 2]
    np.testing.assert_allclose(
        centroids, [[0.02, 0.01, 0.015], [-0.01, 0.0, 0.0], [0.065, 0.02, 0.005]]
    )
    with pytest.raises(SegmentationError):
        voxel_downsample(pts, 0.0)


def _plane_scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    # Table: z = 1.2 + 0.1 x, +-4 mm noise, 6000 points; clutter above it, 3000 points.
    xy = rng.uniform(-0.5, 0.5, size=(6000, 2))
    table = np.column_stack([xy, 1.2 + 0.1 * xy[:, 0] + rng.uniform(-0.004, 0.004, 6000)])
    clutter = rng.uniform([-0.5, -0.5, 0.6], [0.5, 0.5, 1.1], size=(3000, 3))
    return np.concatenate([table, clutter]), 6000


def test_ransac_finds_the_table_plane():
    pts, n_table = _plane_scene()
    fit = fit_plane_ransac(pts, 0.015, 200, seed=1)
    assert fit is not None
    normal_true = np.array([-0.1, 0.0, 1.0]) / np.linalg.norm([-0.1, 0.0, 1.0])
    angle = np.degrees(np.arccos(abs(fit.coefficients[:3] @ normal_true)))
    assert angle < 1.0
    assert np.isclose(np.linalg.norm(fit.coefficients[:3]), 1.0)
    assert fit.coefficients[3] > 0  # normal faces the sensor at the origin
    assert fit.inliers[:n_table].all()
    # Clutter points within 15 mm of the plane are inliers by definition; the rest are not.
    dist = np.abs(pts[n_table:] @ fit.coefficients[:3] + fit.coefficients[3])
    np.testing.assert_array_equal(fit.inliers[n_table:], dist < 0.015)


def test_ransac_is_seeded():
    pts, _ = _plane_scene(2)
    a = fit_plane_ransac(pts, 0.015, 50, seed=5)
    b = fit_plane_ransac(pts, 0.015, 50, seed=5)
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.coefficients, b.coefficients)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_ransac_degenerate_inputs():
    assert fit_plane_ransac(np.zeros((2, 3)), 0.01) is None
    assert fit_plane_ransac(np.zeros((10, 3)), 0.01) is None  # all coincident: no plane
    with pytest.raises(SegmentationError):
        fit_plane_ransac(np.zeros((10, 3)), -1.0)


@pytest.mark.parametrize("n_plane", [2_000, 8_000])  # 8k + 24k: refinement subsample path too
def test_ransac_finds_a_minority_plane(n_plane):
    # The plane holds a quarter of the points (1000 hypotheses then miss it with probability
    # (1 - 0.25**3)**1000 = 1e-7); clutter is spread through a 1 m cube above it.
    rng = np.random.default_rng(11)
    xy = rng.uniform(-0.5, 0.5, size=(n_plane, 2))
    plane = np.column_stack([xy, np.full(n_plane, 2.0) + rng.uniform(-0.003, 0.003, n_plane)])
    clutter = rng.uniform([-0.5, -0.5, 0.9], [0.5, 0.5, 1.9], size=(3 * n_plane, 3))
    fit = fit_plane_ransac(np.concatenate([plane, clutter]), 0.01, 1000, seed=0)
    assert fit is not None
    assert fit.inliers[:n_plane].all()
    assert abs(abs(fit.coefficients[2]) - 1.0) < 1e-4
    assert abs(abs(fit.coefficients[3]) - 2.0) < 2e-3
