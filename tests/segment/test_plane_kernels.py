"""The compiled plane-scoring kernels of the lean RANSAC against plain numpy: the hypothesis
counts (``plane_counts``, vectorised over the points) and the inlier flags and moments
(``plane_inliers``, flags and sums done block by block), on sizes around the block length."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli import _kernels

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="compiled kernels not built")


def _planes(rng: np.random.Generator, k: int) -> np.ndarray:
    normals = rng.normal(size=(k, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.c_[normals, rng.uniform(-0.5, 0.5, k)]


@pytest.mark.parametrize(("m", "k"), [(0, 3), (1, 1), (5000, 200), (4097, 7)])
def test_plane_counts_are_the_numpy_counts(m, k):
    rng = np.random.default_rng(m + k)
    pts = rng.normal(0, 0.5, (m, 3))
    planes = _planes(rng, k)
    distance = np.abs(pts @ planes[:, :3].T + planes[:, 3])
    want = (distance < 0.1).sum(axis=0)
    np.testing.assert_array_equal(_kernels.plane_counts(pts, planes, 0.1), want)


@pytest.mark.parametrize("m", [0, 5, 2048, 2049, 3 * 2048 + 17])
@pytest.mark.parametrize("masked", [False, True])
def test_plane_inliers_flags_changes_and_moments(m, masked, moment_vectors):
    rng = np.random.default_rng(m)
    pts = rng.normal(0, 0.5, (m, 3))
    mask = rng.random(m) < 0.8
    if masked:
        pts[~mask] = np.nan  # rows outside the mask may be NaN
    plane = _planes(rng, 1)[0]
    shift = np.array([0.05, -0.02, 0.1])
    before = (rng.random(m) < 0.5).astype(np.uint8)
    flags = before.copy()
    changed, moments = _kernels.plane_inliers(
        pts, plane, 0.3, flags, shift, mask.astype(np.uint8) if masked else None)
    with np.errstate(invalid="ignore"):
        want = np.abs(pts @ plane[:3] + plane[3]) < 0.3
    if masked:
        want &= mask
    np.testing.assert_array_equal(flags.view(bool), want)
    assert changed == int(np.count_nonzero(want != before.view(bool)))
    q = pts[want] - shift
    expected = np.r_[len(q), q.sum(axis=0), [(q[:, i] * q[:, j]).sum() for i, j in
                                              ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]]
    np.testing.assert_allclose(moments, expected, rtol=1e-11, atol=1e-11)
    # the sums run in point order: exactly a sequential accumulation
    sequential = np.zeros(10)
    for x, y, z in q:
        sequential += [1.0, x, y, z, x * x, x * y, x * z, y * y, y * z, z * z]
    np.testing.assert_array_equal(moments, sequential)
    flags_only = before.copy()
    assert _kernels.plane_inliers(pts, plane, 0.3, flags_only, shift, mask.astype(np.uint8) if masked else None,
                                  moments=False)[0] == changed
    np.testing.assert_array_equal(flags_only, flags)


@pytest.mark.parametrize("masked", [False, True])
def test_plane_inliers_read_float32_points_as_their_float64_copy(masked, moment_vectors):
    """A float32 frame is read in place: every coordinate converts to double exactly, so its
    flags, changes and moments are those of its float64 copy, bit for bit."""
    rng = np.random.default_rng(7)
    pts = rng.normal(0, 0.5, (3 * 2048 + 5, 3)).astype(np.float32)
    mask = rng.random(len(pts)) < 0.7
    if masked:
        pts[~mask] = np.nan
    plane = _planes(rng, 1)[0]
    shift = np.array([0.01, 0.02, -0.03])
    m = mask.astype(np.uint8) if masked else None
    start = (rng.random(len(pts)) < 0.5).astype(np.uint8)
    got, want = start.copy(), start.copy()
    changed32, moments32 = _kernels.plane_inliers(pts, plane, 0.2, got, shift, m)
    changed64, moments64 = _kernels.plane_inliers(pts.astype(np.float64), plane, 0.2, want, shift, m)
    assert changed32 == changed64 > 0
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(moments32, moments64)
    with pytest.raises(ValueError, match="float64 or float32"):
        _kernels.plane_inliers(pts.astype(np.float16), plane, 0.2, got, shift, m)


def test_take_flagged_is_numpys_mask_and_cut():
    # The lean fit draws its sample under the range mask by rejection: the candidates whose
    # flag is set, the first `need` of them, in order (what numpy's mask and slice give).
    rng = np.random.default_rng(17)
    for n_flags, share, n, need in [(1000, 0.3, 500, 100), (1000, 0.3, 500, 10_000), (50, 0.0, 200, 5),
                                    (50, 1.0, 200, 7), (307_200, 0.35, 85_000, 30_000), (10, 0.5, 0, 3),
                                    (10, 0.5, 20, 0)]:
        flags = (rng.random(n_flags) < share).astype(np.uint8)
        candidates = rng.integers(0, n_flags, n)
        want = candidates[flags[candidates].view(bool)][:need]
        got = _kernels.take_flagged(candidates, flags, need)
        assert got.dtype == np.int64 and np.array_equal(got, want)
        assert np.array_equal(_kernels.take_flagged(candidates, flags.view(bool), need), want)  # a bool mask as is
    with pytest.raises(ValueError, match="index flags"):
        _kernels.take_flagged(np.array([0, 3, 10]), np.ones(10, dtype=np.uint8), 5)
    with pytest.raises(ValueError, match="index flags"):
        _kernels.take_flagged(np.array([-1]), np.ones(10, dtype=np.uint8), 5)
