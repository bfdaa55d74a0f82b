"""Which plane is the support (the table or the floor), and which points go with it.

Plane *fitting* (RANSAC and its fast variants, :mod:`occlusion_cli.segment.filters`) finds the
dominant plane of a set of points; this module decides whether that plane is the support the
objects stand on, and if not, which other plane is. Two rules (``SegmentParams.plane_selection``):

- ``dominant`` (PCL's and CORE's pipeline, the paper's): the plane with the most points, and its
  inliers (closer than ``plane_distance_m``) are removed.
- ``support``: objects stand *on* the support, so (almost) nothing lies beneath it, while
  beneath a box top or a box side lie the table and the rest of the box. Planes are fitted one
  after another on one random sample of :data:`SAMPLE` points (each on the sample's points the
  earlier ones left, up to :data:`MAX_CANDIDATES`, with
  an inlier distance of :data:`NOISE_SIGMAS` sigma_z at the points' median depth, at most
  ``plane_distance_m``: a real plane's points lie within the depth noise of it, while a plane
  cut through a box top and a piece of table does not collect them), and
  the support is the largest (at least :data:`MIN_CANDIDATE_FRACTION` of all points within
  ``plane_distance_m``) whose far side holds at most :data:`MAX_BENEATH_FRACTION` of the other points
  (farther than ``plane_distance_m`` beyond it, seen from the sensor). When the objects cover
  most of the view the largest plane is often a box face; this rule still finds the table.
  If no candidate qualifies, the dominant rule is used (and the result says so): the
  sample's dominant plane, its inliers among all points. Removed are
  the points beneath the plane and those above it by less than the depth noise
  (:data:`NOISE_SIGMAS` sigma_z(z), at most ``plane_distance_m``): object parts just above the
  table (handles, rims, the bottom of a bowl) stay, and the table's own warp and the sensor's
  depth distortion at the image corners (which bend it *away* from the sensor) go.

Functions take the fitter (``fit(points, distance_m, iterations, seed) -> PlaneFit | None``),
so a faster RANSAC can be used for the candidates without changing the selection.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from occlusion_cli import _kernels, xtion
from occlusion_cli.segment.filters import PlaneFit, fit_plane_ransac
from occlusion_cli.segment.params import PLANE_SELECTIONS as SELECTIONS

__all__ = ["SELECTIONS", "SupportPlane", "select_support_plane"]

# Candidate planes tried by the "support" rule, and the smallest share of the points one must
# hold: enough for a table seen between boxes that fill the view (9-40 % of the points in the
# crops of mOSD scenes the tests use), few enough to stay cheap (one fit on the sample per
# candidate, and only when the dominant plane is not the support).
MAX_CANDIDATES = 6
MIN_CANDIDATE_FRACTION = 0.03
# A support has at most this share of the other points beneath it (sensor noise, the odd
# stray return); beneath a box top lie the table and the box (30-100 % in those crops).
MAX_BENEATH_FRACTION = 0.05
# Points at most this many depth-noise sigmas above the support are removed with it. Table
# points on mOSD (0.6-1.5 m) lie within +-3.4 mm of the fitted plane at 1-99 % (1.5-2.5 mm
# standard deviation, close to the sensor model's 1.4-4.2 mm there); 4 sigma keeps object
# parts 6-9 mm above the table.
NOISE_SIGMAS = 4.0
# Least-squares refits of the chosen plane to the points within that margin, until the plane
# moves less than REFIT_TOLERANCE (normal components and offset in metres: 0.1 mm; 2-4 rounds).
REFIT_ROUNDS = 10
REFIT_TOLERANCE = 1e-4
# The sample every plane of the support rule is fitted and judged on (module doc).
SAMPLE = 30_000

Fitter = Callable[[np.ndarray, float, int, int], "PlaneFit | None"]


@dataclasses.dataclass(frozen=True)
class SupportPlane:
    """The chosen support plane of M points.

    ``coefficients`` (4,) ``a x + b y + c z + d = 0`` with unit normal towards the sensor;
    ``removed`` bool (M,) the points that go with it; ``rule`` how it was chosen
    (``"dominant"``, ``"support"``, or ``"dominant (no plane with nothing beneath)"``);
    ``candidates`` how many planes were fitted.
    """

    coefficients: np.ndarray
    removed: np.ndarray
    rule: str
    candidates: int


def _oriented(coefficients: np.ndarray) -> np.ndarray:
    """Normal towards the sensor at the origin (d > 0)."""
    return -coefficients if coefficients[3] < 0 else coefficients


def heights(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Signed distance of each of ``points`` (M, 3) to ``plane`` (4,), in the points' dtype;
    written out rather than a matrix product, which BLAS threads make slow on a pinned CPU."""
    p = np.asarray(plane, dtype=points.dtype)
    return points[:, 0] * p[0] + points[:, 1] * p[1] + points[:, 2] * p[2] + p[3]


def beneath_fraction(points: np.ndarray, coefficients: np.ndarray, distance_m: float) -> float:
    """Share of the points not within ``distance_m`` of the plane that lie farther than
    ``distance_m`` beyond it, seen from the sensor at the origin (``points`` (M, 3))."""
    return _judged(points, coefficients, 0.0, distance_m)[1]


def _judged(points: np.ndarray, coefficients: np.ndarray, near_m: float, distance_m: float) -> tuple[int, float]:
    """(how many of ``points`` lie within ``near_m`` of the plane, :func:`beneath_fraction`):
    one compiled pass over float64 points when the kernels are built (the same heights)."""
    if _kernels.available() and points.dtype == np.float64:
        n_near, n_off, n_beneath = _kernels.plane_sides(points, coefficients, near_m, distance_m)
    else:
        height = heights(points, coefficients)
        n_near = int(np.count_nonzero(np.abs(height) < near_m))
        n_off = int(np.count_nonzero(np.abs(height) >= distance_m))
        n_beneath = int(np.count_nonzero(height <= -distance_m))
    return n_near, float(n_beneath) / n_off if n_off else 0.0


def select_support_plane(
    points: np.ndarray,
    selection: str,
    distance_m: float,
    iterations: int,
    seed: int,
    fit: Fitter = fit_plane_ransac,
    *,
    mask: np.ndarray | None = None,
    mask_rows: np.ndarray | None = None,
) -> SupportPlane | None:
    """The support plane of ``points`` ((M, 3) finite metres, float32 or float64, sensor at the
    origin) by the rule ``selection`` (module doc), or None when no plane can be fitted.

    ``dominant``: the plane ``fit`` finds in all M points, and its inliers. ``support``: every
    plane is fitted, and every share and refit measured, on one random sample of
    :data:`SAMPLE` points (30,000 points estimate a share to +-0.3 % and fit a table as well as
    300,000; fitting the candidates to all points cost a full fit each, up to
    :data:`MAX_CANDIDATES` of them, for planes the rule then judged and refitted on the
    sample); only the removal at the end is decided for every point.

    ``mask`` (N,) bool: ``points`` is a whole frame (N, 3) and the M points are those where
    ``mask`` is set (the others may be NaN); the returned ``removed`` is then over all N
    points (never set outside the mask). Same plane and points as for ``points[mask]``,
    without gathering them. ``mask_rows``: ``np.flatnonzero(mask)`` when the caller has it
    already.
    """
    if selection not in SELECTIONS:
        raise ValueError(f"unknown plane selection {selection!r} (choices: {', '.join(SELECTIONS)})")
    # with a mask, the M points' rows of the frame
    rows = None if mask is None else (np.flatnonzero(mask) if mask_rows is None else mask_rows)
    if selection == "dominant":
        first = fit(np.asarray(points if rows is None else np.take(points, rows, axis=0), dtype=np.float64),
                    distance_m, iterations, seed)
        if first is None:
            return None
        return SupportPlane(_oriented(first.coefficients), _over_frame(first.inliers, len(points), rows),
                            "dominant", 1)
    m = len(points) if rows is None else len(rows)
    rng = np.random.default_rng(seed)
    picked = rng.integers(0, m, SAMPLE) if m > SAMPLE else None
    if rows is not None:
        picked = rows if picked is None else rows[picked]
    # np.take: the same rows as fancy indexing, several times faster for (n, 3) rows
    sample = np.asarray(points if picked is None else np.take(points, picked, axis=0), dtype=np.float64)
    first = fit(sample, distance_m, iterations, seed)
    if first is None:
        return None
    dominant = _oriented(first.coefficients)

    chosen, rule, n_fits = None, "support", 1
    if beneath_fraction(sample, dominant, distance_m) <= MAX_BENEATH_FRACTION:
        chosen = dominant
    else:
        left = sample[~first.inliers]  # the sample's points not yet taken
        best_count = -1
        # candidates are real planes: their points lie within the depth noise of them
        near = min(distance_m, NOISE_SIGMAS * float(xtion.depth_sigma_m(np.median(np.maximum(sample[:, 2], 0.0)))))
        while n_fits < MAX_CANDIDATES and len(left) >= 3:
            candidate = fit(left, near, iterations, seed + n_fits)
            n_fits += 1
            if candidate is None or candidate.inlier_count < 3:
                break
            coefficients = _oriented(candidate.coefficients)
            # its support among all points (earlier planes took some of the table with them)
            count, beneath = _judged(sample, coefficients, near, distance_m)
            if (
                count > best_count
                and count >= MIN_CANDIDATE_FRACTION * len(sample)
                and beneath <= MAX_BENEATH_FRACTION
            ):
                chosen, best_count = coefficients, count
            left = left[~candidate.inliers]
        if chosen is None:  # fall back to the dominant rule: its inliers among all points
            return SupportPlane(dominant, _within(points, dominant, distance_m, mask),
                                "dominant (no plane with nothing beneath)", n_fits)
    chosen = _refit_within_noise(sample, chosen, _margin(sample, distance_m))
    return SupportPlane(chosen, _removed(points, chosen, distance_m, mask), rule, n_fits)


def _over_frame(selected: np.ndarray, n: int, rows: np.ndarray | None) -> np.ndarray:
    """bool (n,): ``selected`` (over ``rows``, or over all n points when rows is None)."""
    if rows is None:
        return np.array(selected, dtype=bool)
    out = np.zeros(n, dtype=bool)
    out[rows] = selected
    return out


def _within(points: np.ndarray, plane: np.ndarray, distance_m: float, mask: np.ndarray | None) -> np.ndarray:
    """bool (N,): the points closer than ``distance_m`` to ``plane`` (strict, as RANSAC's
    inliers), in float64, never outside ``mask``."""
    if _kernels.available() and points.dtype in (np.float32, np.float64) and points.flags.c_contiguous:
        # the same float64 heights in one compiled pass, without a float64 copy of the frame
        within = np.zeros(len(points), dtype=np.uint8)
        _kernels.plane_inliers(points, plane, distance_m, within, np.zeros(3),
                               None if mask is None else np.ascontiguousarray(mask, dtype=bool).view(np.uint8),
                               moments=False)
        return within.view(bool)
    near = np.abs(heights(np.asarray(points, dtype=np.float64), plane)) < distance_m
    return near if mask is None else near & mask


def _removed(points: np.ndarray, plane: np.ndarray, distance_m: float, mask: np.ndarray | None) -> np.ndarray:
    """Everything beneath the plane and, within ``distance_m`` above it, what lies within the
    noise margin (computed only there: the margin never exceeds ``distance_m``); heights in
    float32, the margin in the points' type. One compiled pass when the kernels are built."""
    if _kernels.available():
        noise = (xtion.NOISE_A_M, xtion.NOISE_B_PER_M, xtion.NOISE_Z0_M, xtion.DISPARITY_STEP_PX,
                 xtion.NATIVE_FX_PX * xtion.BASELINE_M)
        return _kernels.support_removed(points, plane, distance_m, NOISE_SIGMAS, noise, mask)
    rows = None if mask is None else np.flatnonzero(mask)
    pts = points if rows is None else points[rows]
    height = heights(np.asarray(pts, dtype=np.float32), plane)
    removed = height < 0
    near_above = np.flatnonzero((height >= 0) & (height < distance_m))
    removed[near_above] = height[near_above] < _margin(np.asarray(pts[near_above]), distance_m)
    if rows is None:
        return removed
    out = np.zeros(len(points), dtype=bool)
    out[rows] = removed
    return out


def _margin(pts: np.ndarray, distance_m: float) -> np.ndarray:
    """Per point, how far above the support it still goes with it: NOISE_SIGMAS sigma_z of its
    depth along the optical axis (camera-frame points, as the sensor model has it), at most
    ``distance_m``."""
    return np.minimum(distance_m, NOISE_SIGMAS * xtion.depth_sigma_m(np.maximum(pts[:, 2], 0.0)))


def _refit_within_noise(pts: np.ndarray, plane: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """Least-squares plane of the points within ``margin`` (M,) of ``plane``, repeated until
    they stop changing (at most :data:`REFIT_ROUNDS`): RANSAC's inliers within
    ``plane_distance_m`` include the low parts of objects standing on a small visible piece of
    table, which tilt its fit; the points within the depth noise are the table's own."""
    compiled = _kernels.available()
    for _ in range(REFIT_ROUNDS):
        if compiled:  # one pass for the inliers' centroid and scatter, no gathered copy
            count, centroid, scatter = _kernels.plane_refit_sums(pts, plane, margin)
        else:
            inliers = np.abs(heights(pts, plane)) < margin
            count = int(np.count_nonzero(inliers))
            chosen = pts[inliers]
            centroid = chosen.mean(axis=0) if count else np.full(3, np.nan)
            centred = chosen - centroid
            scatter = np.einsum("ij,ik->jk", centred, centred)
        if count < 3:
            break
        _, vectors = np.linalg.eigh(scatter)
        normal = vectors[:, 0]
        refit = _oriented(np.r_[normal, -normal @ centroid])
        moved = np.abs(refit - plane).max()
        plane = refit
        if moved < REFIT_TOLERANCE:
            break
    return plane
