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


@pytest.fixture(params=[True, False], ids=["screened", "double"])
def plane_screen(request):
    """Both ways of counting: screened in float32 (the default where the CPU has AVX2) and
    every hypothesis in double (the reference)."""
    was = _kernels.set_plane_screen(request.param)
    yield request.param
    _kernels.set_plane_screen(was)


def _double_counts(pts: np.ndarray, planes: np.ndarray, distance: float) -> np.ndarray:
    """The counts with the kernel's double arithmetic, term by term in its order (a matrix
    product could fuse or reorder them and move a point that lies on the boundary)."""
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    e = x[:, None] * planes[:, 0] + y[:, None] * planes[:, 1] + z[:, None] * planes[:, 2] + planes[:, 3]
    return ((e < distance) & (e > -distance)).sum(axis=0)


@pytest.mark.parametrize("m", [0, 1, 7, 8, 9, 4999, 5000])
def test_plane_counts_on_the_boundary_are_those_of_the_double_loop(m, plane_screen):
    # points a few ulps to a few micrometres either side of +-dist from their plane, where a
    # float32 distance cannot decide, mixed with points far inside and outside
    rng = np.random.default_rng(m)
    planes = _planes(rng, 40)
    dist = 0.015
    pts = rng.uniform(-3.0, 3.0, (m, 3)).astype(np.float32).astype(np.float64)
    on = rng.random(m) < 0.5
    for j in (0, 1, 2):
        n, d = planes[j, :3], planes[j, 3]
        # move the chosen points to height +-dist (+ a tiny offset) over plane j
        height = np.where(rng.random(m) < 0.5, -1.0, 1.0) * dist + rng.choice([0.0, 1e-12, -1e-12, 3e-7, -3e-7, 2e-6], m)
        pick = on & (rng.random(m) < 0.6)
        pts[pick] = pts[pick] - np.outer(pts[pick] @ n + d - height[pick], n)
    planes[1] = planes[1].astype(np.float32)  # coefficients exact in float32, too
    np.testing.assert_array_equal(_kernels.plane_counts(pts, planes, dist), _double_counts(pts, planes, dist))


@pytest.mark.parametrize("far", [1e20, np.inf, np.nan])
def test_plane_counts_with_points_float32_cannot_hold(far, plane_screen):
    rng = np.random.default_rng(5)
    pts = rng.normal(0, 0.5, (100, 3))
    pts[17, 1] = far
    planes = _planes(rng, 9)
    with np.errstate(invalid="ignore"):
        want = _double_counts(pts, planes, 0.1)
    np.testing.assert_array_equal(_kernels.plane_counts(pts, planes, 0.1), want)


def test_plane_counts_of_lean_hypotheses_on_a_real_frame(plane_screen, shared_data):
    # a block of the lean RANSAC's own hypotheses (3 points of the frame each) on a sample of
    # a real frame's points: many planes pass through the table, so points near +-dist abound
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data("pcl/milk_cartoon_all_small_clorox.pcd"))
    pts = cloud.points[np.isfinite(cloud.points).all(axis=1)].astype(np.float64)
    rng = np.random.default_rng(0)
    sample = pts[rng.integers(0, len(pts), 5000)]
    triples = sample[rng.integers(0, 5000, (200, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    keep = np.linalg.norm(normals, axis=1) > 1e-9
    normals = normals[keep] / np.linalg.norm(normals[keep], axis=1, keepdims=True)
    planes = np.c_[normals, -np.einsum("ij,ij->i", normals, triples[keep, 0])]
    got = _kernels.plane_counts(sample, planes, 0.015)
    np.testing.assert_array_equal(got, _double_counts(sample, planes, 0.015))
    assert got.max() > 1000  # the table was among them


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


def test_plane_sides_are_the_support_rules_counts():
    # heights as support.heights computes them; points on both boundaries, NaN rows in none
    from occlusion_cli.segment.support import heights

    rng = np.random.default_rng(3)
    plane = _planes(rng, 1)[0]
    pts = rng.uniform(-2.0, 2.0, (3001, 3))
    on = rng.random(len(pts)) < 0.3
    target = rng.choice([0.015, -0.015, 0.005, -0.005], len(pts))
    pts[on] -= np.outer(heights(pts[on], plane) - target[on], plane[:3])
    pts[::97] = np.nan
    with np.errstate(invalid="ignore"):
        h = heights(pts, plane)
        want = (int(np.count_nonzero(np.abs(h) < 0.005)), int(np.count_nonzero(np.abs(h) >= 0.015)),
                int(np.count_nonzero(h <= -0.015)))
    assert _kernels.plane_sides(pts, plane, 0.005, 0.015) == want
    assert _kernels.plane_sides(pts[:0], plane, 0.005, 0.015) == (0, 0, 0)


def _numpy_lean_block(sample: np.ndarray, triples: np.ndarray, dist: float):
    """The lean RANSAC's block as numpy computes it (the reference ``lean_block`` replaced):
    the planes through ``triples`` (from ``filters._distinct_triples``), the degenerate ones
    dropped, the first with the best count."""
    p0, p1, p2 = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    normals = np.cross(e1, e2)
    norms = np.linalg.norm(normals, axis=1)
    scale = np.maximum(np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
    valid = norms > 1e-9 * scale
    if not valid.any():
        return -1, None
    normals = normals[valid] / norms[valid, None]
    planes = np.column_stack([normals, -np.einsum("ij,ij->i", normals, p0[valid])])
    counts = _double_counts(sample, planes, dist)
    k = int(np.argmax(counts))
    return int(counts[k]), planes[k]


class _Given:
    """A stand-in generator whose ``integers`` calls return the given arrays in turn, so that
    ``_distinct_triples`` turns exactly the draws ``lean_block`` got into triples."""

    def __init__(self, *draws: np.ndarray) -> None:
        self._draws = iter(draws)

    def integers(self, *args: object, **kwargs: object) -> np.ndarray:
        return next(self._draws).copy()


def _both_blocks(sample: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, dist: float):
    """``lean_block`` on the draws a, b, c (as fit_plane_lean draws them), and the numpy block
    on the triples the project's own ``_distinct_triples`` makes of the same draws."""
    from occlusion_cli.segment.filters import _distinct_triples

    kept = a.copy(), b.copy(), c.copy()
    got = _kernels.lean_block(sample, a, b, c, dist)
    for after, before in zip((a, b, c), kept, strict=True):
        np.testing.assert_array_equal(after, before)  # the caller's draws are left alone
    triples = _distinct_triples(_Given(*kept), len(sample), len(a))  # type: ignore[arg-type]
    return got, _numpy_lean_block(sample, triples, dist)


def _draws(rng: np.random.Generator, m: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return rng.integers(0, m, n), rng.integers(0, m - 1, n), rng.integers(0, m - 2, n)


@pytest.mark.parametrize(("m", "n"), [(3, 1), (4, 50), (5000, 200), (777, 13)])
def test_lean_block_is_the_numpy_block_bit_for_bit(m, n, plane_screen):
    rng = np.random.default_rng(m * 31 + n)
    pts = rng.normal(0, 0.5, (m, 3)) * rng.uniform(0.01, 3.0, 3)
    for _ in range(5):
        (count, plane), (want_count, want_plane) = _both_blocks(pts, *_draws(rng, m, n), 0.05)
        assert count == want_count
        np.testing.assert_array_equal(plane, want_plane)  # exact, not close


def test_lean_block_on_a_real_frame_and_degenerate_hypotheses(plane_screen, shared_data):
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data("pcl/milk_cartoon_all_small_clorox.pcd"))
    pts = cloud.points[np.isfinite(cloud.points).all(axis=1)].astype(np.float64)
    rng = np.random.default_rng(3)
    sample = pts[rng.integers(0, len(pts), 5000)]
    sample[:40] = sample[40]  # repeated points: hypotheses through them are degenerate
    sample[40:80] = sample[80] + np.linspace(0, 1e-3, 40)[:, None] * [1.0, 2.0, 0.5]  # collinear
    for _ in range(10):
        a, b, c = _draws(rng, len(sample), 200)
        a[:20] = rng.integers(0, 80, 20)  # many triples among the degenerate points
        b[:20] = rng.integers(0, 79, 20)
        c[:20] = rng.integers(0, 78, 20)
        (count, plane), (want_count, want_plane) = _both_blocks(sample, a, b, c, 0.015)
        assert count == want_count
        np.testing.assert_array_equal(plane, want_plane)
    only_degenerate = _kernels.lean_block(sample, np.zeros(5, int), np.zeros(5, int), np.zeros(5, int), 0.015)
    assert only_degenerate[0] == -1 and np.isnan(only_degenerate[1]).all()


def test_lean_block_rejects_draws_out_of_range():
    pts = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(ValueError, match="out of range"):
        _kernels.lean_block(pts, np.array([10]), np.array([0]), np.array([0]), 0.1)
    with pytest.raises(ValueError, match="out of range"):
        _kernels.lean_block(pts, np.array([0]), np.array([9]), np.array([0]), 0.1)
    with pytest.raises(ValueError, match="3 points"):
        _kernels.lean_block(pts[:2], np.array([0]), np.array([0]), np.array([0]), 0.1)
