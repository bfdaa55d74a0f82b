"""The lean RANSAC (fit_plane_lean) against the full one (fit_plane_ransac): inlier IoU on
real frames, exactness on a built scene, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.segment.filters import fit_plane_lean, fit_plane_ransac, range_mask


def scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A noisy floor (60 % of the points) under random clutter; returns points and plane."""
    rng = np.random.default_rng(seed)
    normal = np.array([0.1, -0.9, 0.3])
    normal /= np.linalg.norm(normal)
    basis = np.linalg.svd(normal[None, :])[2][1:]
    floor = rng.uniform(-1, 1, (6000, 2)) @ basis + 2.0 * normal + rng.normal(0, 0.003, (6000, 1)) * normal
    clutter = rng.uniform(-1, 1, (4000, 3)) + 1.0 * normal
    return np.vstack([floor, clutter]), np.r_[normal, -2.0]


def test_lean_plane_is_the_floor_and_its_inliers_are_exactly_those_within_the_distance():
    pts, truth = scene()
    fit = fit_plane_lean(pts, 0.015)
    assert fit is not None
    n = fit.coefficients[:3]
    assert abs(abs(n @ truth[:3]) - 1) < 1e-3
    dist = np.abs(pts @ fit.coefficients[:3] + fit.coefficients[3])
    assert np.array_equal(fit.inliers, dist < 0.015)
    assert fit.coefficients[3] > 0  # oriented toward the origin
    again = fit_plane_lean(pts, 0.015)
    assert again is not None and np.array_equal(again.coefficients, fit.coefficients)


def test_lean_plane_degenerate_inputs():
    assert fit_plane_lean(np.zeros((2, 3)), 0.01) is None
    assert fit_plane_lean(np.zeros((50, 3)), 0.01) is None  # every hypothesis degenerate


@pytest.mark.shared_data
@pytest.mark.parametrize("name", [
    "pcl/milk_cartoon_all_small_clorox.pcd", "pcl/office1.pcd", "mosd/learn0.pcd", "mosd/learn33.pcd",
])
def test_lean_plane_inliers_match_the_full_ransac_on_real_frames(shared_data, name):
    """Measured IoU 1.000 on milk and the mOSD scenes (a table or floor with 60-85 % of the
    points) and 0.992-0.997 on office1 (no dominant plane: 18 % of the points, 2-5 m away,
    where the last refit on all points moves the noisy wall's border), seeds 0-2."""
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data(name))
    pts = cloud.points[range_mask(cloud.points, 0.0, 3.5)].astype(np.float64)
    full = fit_plane_ransac(pts, 0.015, 1000, 0)
    assert full is not None
    for seed in (0, 1):
        lean = fit_plane_lean(pts, 0.015, seed=seed)
        assert lean is not None
        iou = np.count_nonzero(lean.inliers & full.inliers) / np.count_nonzero(lean.inliers | full.inliers)
        assert iou >= 0.99, (seed, iou)


@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["pcl/milk_cartoon_all_small_clorox.pcd", "mosd/learn33.pcd"])
def test_lean_plane_of_a_float32_frame_is_that_of_its_float64_copy(shared_data, name):
    """The frame is read as stored (no float64 copy of it): the same plane, bit for bit, and
    the same inliers, with the range mask (in place) and on the cropped points (gathered)."""
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data(name))
    assert cloud.points.dtype == np.float32
    mask = range_mask(cloud.points, 0.0, 3.5)
    for points, fit_mask in ((cloud.points, mask), (cloud.points[mask], None)):
        as32 = fit_plane_lean(points, 0.015, seed=1, mask=fit_mask)
        as64 = fit_plane_lean(points.astype(np.float64), 0.015, seed=1, mask=fit_mask)
        assert as32 is not None and as64 is not None
        np.testing.assert_array_equal(as32.coefficients, as64.coefficients)
        np.testing.assert_array_equal(as32.inliers, as64.inliers)


def test_plane_from_moments_is_the_formula_it_replaced_bit_for_bit():
    """The lean fit's moments' plane is written out for speed; it must give exactly what the
    formula it replaced gives, so the planes, and every segmentation, are unchanged (the
    hypotheses' cross products and norms: tests/segment/test_plane_kernels.py)."""
    from occlusion_cli.segment.filters import _plane_from_moments

    rng = np.random.default_rng(11)
    for seed in range(20):
        pts, _ = scene(seed)
        shift = pts.mean(axis=0) + rng.normal(0, 1.0, 3)  # far from the mean: the subtraction cancels
        d = pts[: 1000 + 300 * seed] - shift
        moments = np.r_[len(d), d.sum(axis=0), [(d[:, i] * d[:, j]).sum() for i, j in
                                                ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]]
        n, mean = moments[0], moments[1:4] / moments[0]
        xx, xy, xz, yy, yz, zz = moments[4:10]
        scatter = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) - n * np.outer(mean, mean)
        normal = np.linalg.eigh(scatter)[1][:, 0]
        assert np.array_equal(_plane_from_moments(moments, shift), np.r_[normal, -normal @ (mean + shift)])
