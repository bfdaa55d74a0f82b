"""The compiled steps of the support-plane selection against plain numpy: the refit sums
(``plane_refit_sums``) and the removal decision (``support_removed``), which must agree with
the numpy rule bit for bit (float32 heights, the margin in the points' type), including
points placed exactly on the decision boundaries."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli import _kernels, xtion
from occlusion_cli.segment import support

from .test_support import box_fills_the_view

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="compiled kernels not built")

NOISE = (xtion.NOISE_A_M, xtion.NOISE_B_PER_M, xtion.NOISE_Z0_M, xtion.DISPARITY_STEP_PX,
         xtion.NATIVE_FX_PX * xtion.BASELINE_M)
PLANE = np.array([0.01, -0.8, -0.6, 0.9]) / np.linalg.norm([0.01, -0.8, -0.6])  # a tilted table


def _near_plane(rng: np.random.Generator, n: int, spread_m: float) -> np.ndarray:
    """Points scattered within about ``spread_m`` of PLANE, seen from the origin."""
    xy = rng.uniform(-0.6, 0.6, (n, 2))
    # solve PLANE for z, then move along the normal
    z = -(PLANE[0] * xy[:, 0] + PLANE[1] * xy[:, 1] + PLANE[3]) / PLANE[2]
    pts = np.c_[xy, z] + rng.normal(0, spread_m, (n, 1)) * PLANE[:3]
    return pts


def _numpy_removed(points: np.ndarray, plane: np.ndarray, distance: float) -> np.ndarray:
    """The rule as written in numpy: height in float32, margin 4 sigma_z in the points' type."""
    p = plane.astype(np.float32)
    q = points.astype(np.float32)
    height = q[:, 0] * p[0] + q[:, 1] * p[1] + q[:, 2] * p[2] + p[3]
    margin = np.minimum(distance, support.NOISE_SIGMAS * xtion.depth_sigma_m(np.maximum(points[:, 2], 0.0)))
    return (height < 0) | ((height >= 0) & (height < distance) & (height < margin))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_support_removed_is_the_numpy_rule(dtype):
    rng = np.random.default_rng(3)
    pts = _near_plane(rng, 20000, 0.01).astype(dtype)
    pts[:50, 2] = -0.1  # behind the sensor: the margin uses depth 0
    want = _numpy_removed(pts, PLANE, 0.015)
    got = _kernels.support_removed(pts, PLANE, 0.015, support.NOISE_SIGMAS, NOISE)
    assert got.dtype == bool and 0.2 < got.mean() < 0.9
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_support_removed_on_the_boundaries(dtype):
    """Points whose float32 height is exactly 0, exactly the margin, or one float32 step
    either side of them."""
    rng = np.random.default_rng(4)
    pts = _near_plane(rng, 4000, 0.0).astype(dtype)
    p32 = PLANE.astype(np.float32)
    q = pts.astype(np.float32)
    height = q[:, 0] * p32[0] + q[:, 1] * p32[1] + q[:, 2] * p32[2] + p32[3]
    # nudge x by whole float32 steps until the heights straddle 0 and the margin
    margin = np.minimum(0.015, 4 * xtion.depth_sigma_m(np.maximum(q[:, 2], 0)))
    target = np.where(np.arange(len(pts)) % 2 == 0, 0.0, margin)
    shift = ((target - height) / p32[0]).astype(np.float32)
    moved = pts.copy()
    moved[:, 0] = (q[:, 0] + shift).astype(dtype)
    q = moved.astype(np.float32)
    landed = q[:, 0] * p32[0] + q[:, 1] * p32[1] + q[:, 2] * p32[2] + p32[3]
    assert np.mean(np.abs(landed - target) < 1e-7) > 0.9  # within a float32 step or two of it
    for steps in (-1, 0, 1):
        probe = moved.copy()
        probe[:, 0] = np.nextafter(probe[:, 0], np.inf if steps > 0 else -np.inf) if steps else probe[:, 0]
        want = _numpy_removed(probe, PLANE, 0.015)
        got = _kernels.support_removed(probe, PLANE, 0.015, support.NOISE_SIGMAS, NOISE)
        np.testing.assert_array_equal(got, want)


def test_support_removed_only_within_the_mask():
    rng = np.random.default_rng(5)
    pts = _near_plane(rng, 3000, 0.01)
    mask = rng.random(len(pts)) < 0.6
    pts[~mask] = np.nan  # outside the mask the frame may hold anything
    got = _kernels.support_removed(pts, PLANE, 0.015, support.NOISE_SIGMAS, NOISE, mask)
    want = np.zeros(len(pts), dtype=bool)
    want[mask] = _numpy_removed(pts[mask], PLANE, 0.015)
    np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="mask"):
        _kernels.support_removed(pts, PLANE, 0.015, support.NOISE_SIGMAS, NOISE, mask[:-1])


def test_refit_sums_are_the_inliers_centroid_and_scatter():
    rng = np.random.default_rng(6)
    pts = _near_plane(rng, 10000, 0.01)
    margin = rng.uniform(0.002, 0.01, len(pts))
    count, centroid, scatter = _kernels.plane_refit_sums(pts, PLANE, margin)
    inliers = pts[np.abs(pts @ PLANE[:3] + PLANE[3]) < margin]
    assert count == len(inliers) and 0 < count < len(pts)
    np.testing.assert_allclose(centroid, inliers.mean(axis=0), rtol=1e-13)
    centred = inliers - inliers.mean(axis=0)
    np.testing.assert_allclose(scatter, centred.T @ centred, rtol=1e-10)
    # and exactly the sums of one loop in point order (the kernel lists the inliers first)
    total = np.zeros(3)
    for q in inliers:
        total += q
    mean = total / count
    np.testing.assert_array_equal(centroid, mean)
    products = np.zeros(6)
    for x, y, z in inliers - mean:
        products += [x * x, x * y, x * z, y * y, y * z, z * z]
    np.testing.assert_array_equal(scatter.ravel()[[0, 1, 2, 4, 5, 8]], products)
    assert _kernels.plane_refit_sums(pts, PLANE, np.zeros(len(pts)))[0] == 0


@pytest.mark.parametrize("box_fills_view", [False, True])
def test_masked_selection_equals_the_selection_of_the_gathered_points(box_fills_view):
    """select_support_plane over a frame and a mask: the plane and points of points[mask],
    with the dominant plane the support and with the table found among later candidates."""
    rng = np.random.default_rng(7)
    if box_fills_view:
        scene, _ = box_fills_the_view()
    else:
        scene = np.concatenate([_near_plane(rng, 40000, 0.002),
                                rng.uniform([-0.1, -0.1, 0.9], [0.1, 0.1, 1.0], (8000, 3))])
    frame = scene.astype(np.float32)
    mask = rng.random(len(frame)) < 0.8
    frame[~mask] = np.nan
    gathered = support.select_support_plane(frame[mask], "support", 0.015, 200, 0)
    masked = support.select_support_plane(frame, "support", 0.015, 200, 0, mask=mask)
    assert gathered is not None and masked is not None
    assert (gathered.candidates > 1) == box_fills_view
    np.testing.assert_array_equal(masked.coefficients, gathered.coefficients)
    assert masked.rule == gathered.rule and not masked.removed[~mask].any()
    np.testing.assert_array_equal(masked.removed[mask], gathered.removed)


def test_the_numpy_fallbacks_give_what_the_kernels_give(monkeypatch):
    """Builds without the compiled module choose the support by numpy alone: the same points
    removed, the same refitted plane (to rounding: the sums run in another order)."""
    points, _ = box_fills_the_view()
    frame = points.astype(np.float32)
    mask = np.random.default_rng(8).random(len(frame)) < 0.9
    frame[~mask] = np.nan
    compiled = support.select_support_plane(frame, "support", 0.015, 200, 0, mask=mask)
    monkeypatch.setattr(_kernels, "available", lambda: False)
    plain = support.select_support_plane(frame, "support", 0.015, 200, 0, mask=mask)
    assert compiled is not None and plain is not None and compiled.rule == plain.rule == "support"
    np.testing.assert_allclose(plain.coefficients, compiled.coefficients, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(plain.removed, compiled.removed)
