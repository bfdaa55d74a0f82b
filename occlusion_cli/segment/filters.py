"""The filters that come before clustering: range crop, voxel downsampling, support-plane removal.

Each filter is a pure function over arrays (metres) that returns masks or indices, so that the
pipeline can map every result back to the input points.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from occlusion_cli.errors import SegmentationError

# Plane hypotheses are scored on a fixed random subsample of at most this many points (the
# inlier fraction of a subsample of 10k estimates the full one to about +-0.5 %), then the
# best one is refined on all points. Keeps RANSAC at a few tens of ms on a VGA frame.
PLANE_SCORE_SAMPLE = 10_000
# At most this many least-squares refinement rounds after RANSAC (it converges in 2-10).
_REFINE_ROUNDS = 20
# Refinement rounds run first on a subsample of this many points, then on all of them.
_REFINE_SAMPLE = 30_000
# Hypotheses are scored in blocks of this many; RANSAC stops after the block at which an
# all-inlier sample has been drawn with this probability (PCL's default is 0.99).
_BLOCK = 64
_CONFIDENCE = 0.99999


def range_mask(
    points: np.ndarray,
    min_range_m: float,
    max_range_m: float,
    sensor_pose: np.ndarray | None = None,
) -> np.ndarray:
    """Points whose depth along the sensor's optical axis lies in [min_range_m, max_range_m].

    ``points``: (N, 3) metres in the cloud's frame; ``sensor_pose``: (4, 4) pose of the sensor
    in that frame (PCD VIEWPOINT; None or identity when the points are in the sensor frame).
    Depth is the z coordinate in the sensor frame, as PCL's PassThrough filter on "z" uses it;
    both limits are inclusive, like PassThrough. Non-finite points are never in range.
    Returns bool (N,).
    """
    pts = np.asarray(points)
    if sensor_pose is None or np.array_equal(sensor_pose, np.eye(4)):
        from occlusion_cli import _kernels

        return _kernels.range_mask(pts, min_range_m, max_range_m)  # one compiled pass
    pose = np.asarray(sensor_pose, dtype=np.float64)
    # z_sensor = (R^T (p - t))_z = (p - t) . R[:, 2]
    depth = (pts - pose[:3, 3]) @ pose[:3, 2]
    finite = np.all(np.isfinite(pts), axis=1)
    with np.errstate(invalid="ignore"):
        return finite & (depth >= min_range_m) & (depth <= max_range_m)


def voxel_downsample(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Replace the points of every occupied cube of side ``voxel_m`` by their centroid.

    ``points``: (M, 3) finite metres. Voxels are aligned to the origin of the frame (as PCL's
    VoxelGrid and Open3D's voxel_down_sample with the bounding-box corner are not; alignment
    to the origin makes the result independent of the cloud's extent).
    Returns ``(centroids (V, 3) float64, voxel_of_point (M,) int64)`` with voxels ordered by
    their first point.
    """
    pts = np.asarray(points, dtype=np.float64)
    if not (math.isfinite(voxel_m) and voxel_m > 0):
        raise SegmentationError(f"voxel size must be a positive number of metres, got {voxel_m!r}")
    if len(pts) == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    cells = np.floor(pts / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) > 2.0**62:
        raise SegmentationError(f"voxel size {voxel_m} m is too small for the cloud's extent")
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    # Renumber voxels by first occurrence so the order follows the input.
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    voxel_of_point = rank[inverse.ravel()]
    counts = np.bincount(voxel_of_point)
    centroids = np.stack(
        [np.bincount(voxel_of_point, weights=pts[:, k]) / counts for k in range(3)], axis=1
    )
    return centroids, voxel_of_point


class PlaneFit:
    """A fitted plane ``a x + b y + c z + d = 0`` with unit normal (a, b, c).

    ``coefficients``: (4,) float64, normal oriented towards the sensor origin (d > 0 when the
    origin is off the plane). ``inliers``: bool (M,) over the points it was fitted to: points
    strictly closer than the distance threshold. A fitter may give, instead of the inliers,
    ``find_inliers`` (no arguments -> the inliers), called when they are first asked for: the
    support rule usually needs only the plane, and a pass over a VGA frame costs 0.6 ms.
    """

    __slots__ = ("coefficients", "_inliers", "_find_inliers")

    def __init__(self, coefficients: np.ndarray, inliers: np.ndarray | None = None,
                 find_inliers: Callable[[], np.ndarray] | None = None) -> None:
        if (inliers is None) == (find_inliers is None):
            raise ValueError("a PlaneFit needs either its inliers or find_inliers")
        self.coefficients = coefficients
        self._inliers = inliers
        self._find_inliers = find_inliers

    @property
    def inliers(self) -> np.ndarray:
        if self._inliers is None:
            assert self._find_inliers is not None
            self._inliers, self._find_inliers = self._find_inliers(), None
        return self._inliers

    @property
    def inlier_count(self) -> int:
        return int(np.count_nonzero(self.inliers))


def _refine(points: np.ndarray) -> np.ndarray:
    """Least-squares plane through ``points`` (M >= 3): centroid + smallest principal axis."""
    centroid = points.mean(axis=0)
    centered = points - centroid
    _, vectors = np.linalg.eigh(centered.T @ centered)
    normal = vectors[:, 0]
    return np.r_[normal, -normal @ centroid]


def fit_plane_ransac(
    points: np.ndarray, distance_m: float, iterations: int = 1000, seed: int = 0
) -> PlaneFit | None:
    """The dominant plane of ``points`` by RANSAC, as PCL's SACSegmentation (SACMODEL_PLANE).

    ``points``: (M, 3) finite metres. ``iterations`` random 3-point hypotheses (drawn from a
    ``numpy.random.default_rng(seed)``, so the same seed gives the same plane) at most are
    scored by the number of points strictly closer than ``distance_m`` on a subsample of at
    most :data:`PLANE_SCORE_SAMPLE` points, stopping early (as PCL does) once an all-inlier
    sample has been drawn with probability 0.99999 given the best inlier ratio. The best is then refined as PCL's
    ``optimizeCoefficients`` does (least-squares plane of its inliers among all points, inliers
    re-selected), but repeated until the inlier set no longer changes: the fixed point hardly
    depends on the winning hypothesis, so different seeds give the same plane on real data
    (on the PCL milk scene, seeds 0-4 all give CORE's exact clusters). Returns None when there
    are fewer than 3 points or no non-degenerate hypothesis.
    """
    pts = np.asarray(points, dtype=np.float64)
    if not (math.isfinite(distance_m) and distance_m > 0):
        raise SegmentationError(
            f"plane distance must be a positive number of metres, got {distance_m!r}"
        )
    if iterations < 1:
        raise SegmentationError(f"plane iterations must be >= 1, got {iterations}")
    m = len(pts)
    if m < 3:
        return None
    rng = np.random.default_rng(seed)
    sample = (
        pts if m <= PLANE_SCORE_SAMPLE else pts[rng.choice(m, PLANE_SCORE_SAMPLE, replace=False)]
    )
    # Hypotheses: three distinct random points each (distinct indices, not necessarily
    # distinct positions; coincident or collinear triples give a zero normal and are skipped).
    triples = _distinct_triples(rng, m, iterations)
    p0, p1, p2 = pts[triples[:, 0]], pts[triples[:, 1]], pts[triples[:, 2]]
    normals = np.cross(p1 - p0, p2 - p0)
    norms = np.linalg.norm(normals, axis=1)
    scale = np.maximum(np.linalg.norm(p1 - p0, axis=1) * np.linalg.norm(p2 - p0, axis=1), 1e-300)
    valid = norms > 1e-9 * scale
    if not valid.any():
        return None
    normals = normals[valid] / norms[valid, None]
    offsets = -np.einsum("ij,ij->i", normals, p0[valid])
    best_count, best = -1, 0
    # Score in blocks of hypotheses: (sample x block) distance matrix stays ~ 10k x 128.
    # float32 is ample for scoring (micrometre resolution over metres) and 3x faster.
    sample32 = sample.astype(np.float32)
    normals32, offsets32 = normals.astype(np.float32), offsets.astype(np.float32)
    for lo in range(0, len(normals), _BLOCK):
        dist = np.abs(sample32 @ normals32[lo : lo + _BLOCK].T + offsets32[lo : lo + _BLOCK])
        counts = (dist < distance_m).sum(axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best = int(counts[k]), lo + k
        # Adaptive stop (as PCL's RANSAC, with a stricter confidence): enough hypotheses were
        # drawn that one of them was all-inlier with probability _CONFIDENCE.
        ratio = best_count / len(sample)
        if ratio >= 1.0 or (
            ratio > 0 and lo + _BLOCK >= math.log(1 - _CONFIDENCE) / math.log1p(-(ratio**3))
        ):
            break
    model = np.r_[normals[best], offsets[best]]
    # Refit by least squares to the inliers and re-select them until the inlier set is stable
    # (PCL refines once; iterating reaches a fixed point that hardly depends on which
    # hypothesis won, so the plane, and what is left of the objects, is stable across seeds).
    # Most rounds run on a subsample; the last ones on all points decide the final set.
    if m > _REFINE_SAMPLE:
        model, _ = _refine_to_fixed_point(
            pts[rng.choice(m, _REFINE_SAMPLE, replace=False)], model, distance_m
        )
    model, inliers = _refine_to_fixed_point(pts, model, distance_m)
    if model[3] < 0:  # orient the normal towards the origin (the sensor)
        model = -model
    return PlaneFit(coefficients=model, inliers=inliers)


def _refine_to_fixed_point(
    pts: np.ndarray, model: np.ndarray, distance_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Alternate inlier selection (strict ``< distance_m``) and least-squares refit, at most
    :data:`_REFINE_ROUNDS` times, until the inliers stop changing. Returns (model, inliers)."""
    inliers = np.abs(pts @ model[:3] + model[3]) < distance_m
    for _ in range(_REFINE_ROUNDS):
        if np.count_nonzero(inliers) < 3:
            break
        refined = _refine(pts[inliers])
        refined_inliers = np.abs(pts @ refined[:3] + refined[3]) < distance_m
        changed = not np.array_equal(refined_inliers, inliers)
        model, inliers = refined, refined_inliers
        if not changed:
            break
    return model, inliers


# The lean RANSAC (fit_plane_lean): hypotheses drawn from and scored on a random sample of
# LEAN_SAMPLE points by a compiled kernel, LEAN_BLOCK at a time, until one of them was
# all-inlier with probability LEAN_CONFIDENCE given the best inlier ratio so far (PCL's rule
# and confidence), at most ``hypotheses``. A table holding half of a frame stops after the
# first block; a plane with 18 % of the points (office1) needs about 800.
LEAN_SAMPLE = 5_000
LEAN_BLOCK = 200
LEAN_CONFIDENCE = 0.99


def fit_plane_lean(
    points: np.ndarray,
    distance_m: float,
    hypotheses: int = 1000,
    seed: int = 0,
    sample_size: int = LEAN_SAMPLE,
    mask: np.ndarray | None = None,
) -> PlaneFit | None:
    """The dominant plane like :func:`fit_plane_ransac`, in a few milliseconds.

    At most ``hypotheses`` random 3-point planes from a random sample of ``sample_size``
    points are scored on that sample (strict ``< distance_m``) by a compiled kernel, in blocks
    until PCL's adaptive stopping rule is met (:data:`LEAN_CONFIDENCE`); the best one is
    refined as in :func:`fit_plane_ransac` (least squares on its inliers, inliers
    re-selected, until they stop changing; on a 30,000-point subsample of larger clouds, then
    refitted once to its inliers among all points), each pass compiled. Same seed, same plane. Returns None for fewer than 3 points or no
    non-degenerate hypothesis.

    ``mask`` (M,) bool: fit to the points where it is set only (the others may be NaN, and are
    never inliers); saves gathering the in-range points of a frame into a new array.
    """
    from occlusion_cli import _kernels

    if not (math.isfinite(distance_m) and distance_m > 0):
        raise SegmentationError(
            f"plane distance must be a positive number of metres, got {distance_m!r}"
        )
    if hypotheses < 1:
        raise SegmentationError(f"plane hypotheses must be >= 1, got {hypotheses}")
    pts = _kernels.stored_points(points)
    flags = None if mask is None else np.ascontiguousarray(mask, dtype=np.uint8)
    m = len(pts) if flags is None else int(np.count_nonzero(flags))
    if m < 3:
        return None
    rng = np.random.default_rng(seed)

    def draw(k: int) -> np.ndarray:
        """k random indices of fitted points, with replacement (a permutation of every point
        would cost more than the whole fit); under a mask by rejection, so no index list of
        the masked points is built."""
        if flags is None:
            return rng.integers(0, len(pts), k)
        picked: list[np.ndarray] = []
        need = k
        while need > 0:
            candidates = rng.integers(0, len(pts), int(need * len(pts) / m) + 64)
            # candidates[flags[candidates].view(bool)][:need] in one compiled pass
            candidates = _kernels.take_flagged(candidates, flags, need)
            picked.append(candidates)
            need -= len(candidates)
        return np.concatenate(picked)

    # np.take: the same rows as fancy indexing, several times faster for (n, 3) rows
    sample = (pts if flags is None else pts[flags.view(bool)]) if m <= sample_size else np.take(pts, draw(sample_size), axis=0)
    sample = sample.astype(np.float64, copy=False)  # hypotheses in float64 whatever the frame's type
    best_count, model = -1, None
    drawn = 0
    while drawn < hypotheses:
        block = min(LEAN_BLOCK, hypotheses - drawn)
        drawn += block
        # the draws of _distinct_triples, made distinct, turned into planes and scored in one
        # compiled call (the numpy of it cost as much as the scoring)
        n_s = len(sample)
        count, plane = _kernels.lean_block(sample, rng.integers(0, n_s, block), rng.integers(0, n_s - 1, block),
                                           rng.integers(0, n_s - 2, block), distance_m)
        if count > best_count:
            best_count, model = count, plane
        ratio = max(best_count, 0) / len(sample)
        if ratio >= 1.0 or (
            ratio > 0 and drawn >= math.log(1 - LEAN_CONFIDENCE) / math.log1p(-(ratio**3))
        ):
            break
    if model is None:
        return None
    shift = sample.mean(axis=0)
    if m > 2 * _REFINE_SAMPLE:
        # The fixed point of a 30,000-point subsample, one least-squares refit to its inliers
        # among all points, and the inliers of that plane (fit_plane_ransac iterates on all
        # points until nothing changes; the inlier IoU against it is >= 0.99 on real frames).
        model, _ = _lean_fixed_point(np.take(pts, draw(_REFINE_SAMPLE), axis=0), model, distance_m, shift)
        inliers = np.zeros(len(pts), dtype=np.uint8)
        _, moments = _kernels.plane_inliers(pts, model, distance_m, inliers, shift, flags)
        if moments[0] >= 3:
            refit = _plane_from_moments(moments, shift)

            def find_inliers() -> np.ndarray:  # of the refitted plane, when asked for
                _kernels.plane_inliers(pts, refit, distance_m, inliers, shift, flags, moments=False)
                return inliers.view(bool)

            return PlaneFit(coefficients=-refit if refit[3] < 0 else refit, find_inliers=find_inliers)
    else:
        model, inliers = _lean_fixed_point(pts, model, distance_m, shift, flags)
    if model[3] < 0:  # orient the normal towards the origin (the sensor)
        model = -model
    return PlaneFit(coefficients=model, inliers=inliers.view(bool))


def _lean_fixed_point(
    pts: np.ndarray, model: np.ndarray, distance_m: float, shift: np.ndarray, mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_refine_to_fixed_point` with one compiled pass per round; inliers as uint8."""
    from occlusion_cli import _kernels

    pts = _kernels.stored_points(pts)
    inliers = np.zeros(len(pts), dtype=np.uint8)
    _, moments = _kernels.plane_inliers(pts, model, distance_m, inliers, shift, mask)
    for _ in range(_REFINE_ROUNDS):
        if moments[0] < 3:
            break
        model = _plane_from_moments(moments, shift)
        changed, moments = _kernels.plane_inliers(pts, model, distance_m, inliers, shift, mask)
        if changed == 0:
            break
    return model, inliers


def _plane_from_moments(moments: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Least-squares plane (4,) from inlier moments (count, sums, second-order sums about
    ``shift``), as :func:`_refine` computes it from the points. Written out in Python floats
    (the same operations as the scatter matrix minus n times the mean's outer product): a fit
    calls this tens of times, and the array helpers cost more than the 3 x 3 eigenproblem."""
    n = float(moments[0])
    mean = moments[1:4] / n
    m0, m1, m2 = mean.tolist()
    xx, xy, xz, yy, yz, zz = moments[4:10].tolist()
    scatter = np.array([[xx - n * (m0 * m0), xy - n * (m0 * m1), xz - n * (m0 * m2)],
                        [xy - n * (m1 * m0), yy - n * (m1 * m1), yz - n * (m1 * m2)],
                        [xz - n * (m2 * m0), yz - n * (m2 * m1), zz - n * (m2 * m2)]])
    _, vectors = np.linalg.eigh(scatter)
    normal = vectors[:, 0]
    return np.append(normal, -normal @ (mean + shift))


def _distinct_triples(rng: np.random.Generator, m: int, n: int) -> np.ndarray:
    """(n, 3) random index triples with three distinct entries each, from 0..m-1 (m >= 3)."""
    a = rng.integers(0, m, n)
    b = rng.integers(0, m - 1, n)
    b += b >= a
    c = rng.integers(0, m - 2, n)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c += c >= lo
    c += c >= hi
    return np.stack([a, b, c], axis=1)
