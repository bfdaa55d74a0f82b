"""Normals of organized (camera-grid) clouds from box sums over the image, as PCL's
IntegralImageNormalEstimation computes them, with a window matched to a metric radius.

At a pixel of depth z the window is the box of ``radius_m * fx / z`` by ``radius_m * fy / z``
pixels on each side: the image footprint of the metric radius at that depth, so a near and a
far object are smoothed over the same physical size. The covariance of the window's points
comes from integral images of (1, x, y, z, xx, xy, xz, yy, yz, zz) in constant time per pixel,
and the normal is its smallest eigenvector. Only *support* pixels enter the sums (CORE's
support: in range, plane removed), and no window crosses a depth jump: either the window shrinks
to the distance to the nearest depth-change edge (``grid``: a 4-neighbour more than
``depth_change_factor * z`` deeper or shallower, as PCL's depth-change map), or only the pixels
of the centre pixel's own segment count (``grid-segment``; the segmentation has already cut the
cloud at every gap wider than its tolerance). Normals are computed only at the pixels that need
them (the segments'), and the loops are compiled (:mod:`occlusion_cli._kernels`).

``grid-radius`` is the sphere itself: radius normals whose neighbours are looked up in the image
window that must contain them, instead of a k-d tree (:func:`radius_normals_at`), sampled on a
lattice so that a pixel costs a bounded number of distance tests.

The box is not the sphere of radius normals: on a slanted surface it reaches further in depth,
and at silhouettes it holds fewer points. The descriptor it gives is therefore a different
descriptor; it is judged by classification accuracy (docs/performance.md), not by its angle
to radius normals alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Largest half window in pixels (a 3 cm radius at 0.3 m is 53 px with a Kinect's 525 px focal
# length); the box sums cost the same at any size, the cap only bounds nonsense depths.
MAX_HALF_WINDOW_PX = 64
# A pinhole fit is accepted when every fitted pixel lies within this many pixels of its column
# and row (real Kinect/Xtion frames and the simulator's: below 0.001 px).
_PINHOLE_TOLERANCE_PX = 0.05
# Pixels looked at for the intrinsics fit: about this many, evenly spaced.
_FIT_PIXELS = 4000
# Fewer valid pixels than this in the sample: fit on every valid pixel instead.
_MIN_FIT_PIXELS = 200


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an organized cloud, in pixels: u = fx x / z + cx, v = fy y / z + cy."""

    fx: float
    fy: float
    cx: float
    cy: float


def estimate_intrinsics(points: np.ndarray, shape: tuple[int, int]) -> Intrinsics | None:
    """The pinhole camera that projects ``points`` (h * w, 3) onto their own pixels, or None
    when they are not a pinhole image (a lidar's organized scan, a cloud moved out of the
    camera frame, too few valid points).

    Fitted by least squares on a subsample of the valid pixels (u against x / z, v against
    y / z); accepted only when every fitted pixel is reproduced to ``_PINHOLE_TOLERANCE_PX``.
    When the fit reads the sampled rows only (every image but a nearly empty one), its answer
    is kept with them: asked again for the same frame (segmentation, then the descriptors'
    normals), it is not refitted.
    """
    global _last_fit
    h, w = shape
    pts = np.asarray(points).reshape(h * w, 3)
    # an odd stride, so the sampled pixels do not all fall in a few columns
    stride = max(1, (h * w) // _FIT_PIXELS) | 1
    sampled = pts[::stride].astype(np.float64)  # float64: a float32 frame and its copy match
    last = _last_fit
    if last is not None and last[0] == (h, w) and np.array_equal(last[1], sampled, equal_nan=True):
        return last[2]
    z = sampled[:, 2]
    zvalid = np.isfinite(z) & (z > 0)
    from_sample = True  # whether the answer depends on the sampled rows only
    if np.count_nonzero(zvalid) >= _MIN_FIT_PIXELS:
        index = np.flatnonzero(zvalid)
        sub = sampled[index]  # the sampled rows already in float64
        index = index * stride
    else:
        from_sample = stride == 1
        # a small object alone in its image (a training view of a mug: ~200 valid pixels) is
        # missed by the sparse sample; fit on all its pixels rather than fall back to radius
        z = pts[:, 2]
        index = np.flatnonzero(np.isfinite(z) & (z > 0))
        sub = pts[index].astype(np.float64)
    if len(index) < 10:
        return None
    ok = np.isfinite(sub).all(axis=1)
    index, sub = index[ok], sub[ok]
    if len(index) < 10:
        return None
    rows, cols = np.divmod(index, w)
    fitted = []
    for ratio, pixel in ((sub[:, 0] / sub[:, 2], cols), (sub[:, 1] / sub[:, 2], rows)):
        line = _fit_line(ratio, pixel.astype(np.float64))
        if line is None:
            return None
        fitted.append(line)
    (fx, cx), (fy, cy) = fitted
    camera = Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy)
    if from_sample:
        _last_fit = ((h, w), sampled, camera)
    return camera


def _fit_line(ratio: np.ndarray, pixel: np.ndarray) -> tuple[float, float] | None:
    """``pixel = f ratio + c`` by least squares, centred (two sums a parameter where a
    general solver's SVD costs ten times as much), or None unless f > 0 and every pixel is
    reproduced to ``_PINHOLE_TOLERANCE_PX``."""
    ratio_mean, pixel_mean = float(ratio.mean()), float(pixel.mean())
    centred = ratio - ratio_mean
    spread = float(centred @ centred)
    if not spread > 0:
        return None
    f = float(centred @ (pixel - pixel_mean)) / spread
    c = pixel_mean - f * ratio_mean
    if not (np.isfinite(f) and f > 0 and np.isfinite(c)):
        return None
    if float(np.max(np.abs(ratio * f + c - pixel))) > _PINHOLE_TOLERANCE_PX:
        return None
    return f, c


# The last successful fit of estimate_intrinsics that read its sampled rows only: (shape,
# those rows as float64, the camera).
_last_fit: tuple[tuple[int, int], np.ndarray, Intrinsics] | None = None


def organized_normals(
    points: np.ndarray,
    shape: tuple[int, int],
    intrinsics: Intrinsics,
    *,
    radius_m: float,
    support: np.ndarray,
    want: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    depth_change_factor: float = 0.0,
    min_count: int = 3,
    viewpoint: np.ndarray | None = None,
) -> np.ndarray:
    """Grid normals of an organized cloud (module doc).

    Parameters
    ----------
    points : ndarray, shape (N, 3) with N = h * w, metres, camera frame (z = depth)
    shape : (h, w)
    intrinsics : from :func:`estimate_intrinsics`
    radius_m : metric half width of the window
    support : bool (N,), the pixels whose points enter the sums
    want : bool (N,), the pixels that need a normal (default: the support)
    labels : int (N,), optional: only pixels of the centre pixel's own label (>= 0) enter its
        window (``grid-segment``); default one label for all support pixels
    depth_change_factor : > 0 shrinks windows at depth-change edges (``grid``); 0 disables
    min_count : fewer window points than this -> NaN
    viewpoint : (3,), normals are flipped toward it (default the origin)

    Returns
    -------
    ndarray, shape (N, 3), float64; NaN outside ``want``, on depth-change edges and where
    the window holds fewer than ``min_count`` points.
    """
    lab = _support_labels(points, support, labels)
    wanted = lab >= 0 if want is None else (np.asarray(want, dtype=bool) & (lab >= 0))
    index = np.flatnonzero(wanted)
    normals = np.full((len(lab), 3), np.nan)
    normals[index] = _normals_at(points, shape, intrinsics, lab, index, radius_m, depth_change_factor,
                                 min_count, viewpoint)
    return normals


def organized_normals_at(
    points: np.ndarray,
    shape: tuple[int, int],
    intrinsics: Intrinsics,
    index: np.ndarray,
    *,
    radius_m: float,
    support: np.ndarray,
    labels: np.ndarray | None = None,
    segment_windows: bool = True,
    depth_change_factor: float = 0.0,
    min_count: int = 3,
    viewpoint: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`organized_normals` at the pixels ``index`` (k,) only: (k, 3), NaN for pixels
    outside the support (no full-frame array is made). ``labels`` (N,): the segments; with
    ``segment_windows`` only a pixel's own segment enters its window (``grid-segment``),
    without, every support pixel does (``grid``) and the segments only tile the work."""
    lab = _support_labels(points, support, labels if segment_windows else None)
    index = np.asarray(index, dtype=np.int64)
    out = np.full((len(index), 3), np.nan)
    ok = lab[index] >= 0
    # Tiles: one integral image per segment (a few small images instead of a frame-sized one).
    group = None
    if labels is not None and not segment_windows:
        group = np.asarray(labels)[index[ok]]
        group = np.where(group >= 0, group, 0).astype(np.int32)
    out[ok] = _normals_at(points, shape, intrinsics, lab, index[ok], radius_m, depth_change_factor,
                          min_count, viewpoint, group)
    return out


def radius_normals_at(
    points: np.ndarray,
    shape: tuple[int, int],
    intrinsics: Intrinsics,
    index: np.ndarray,
    *,
    radius_m: float,
    support: np.ndarray,
    min_count: int = 3,
    sample_half_px: int = 8,
    viewpoint: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    segments: np.ndarray | None = None,
    centre_step_px: int = 1,
    share_within_m: float | None = None,
) -> np.ndarray:
    """Radius normals (k, 3) at the pixels ``index`` (k,) of an organized cloud: the support
    points within ``radius_m`` of each pixel's point, found in the image window that holds all
    of them (native.c, ``occ_ball_normals_at``), scanned on a lattice of at most
    ``sample_half_px`` pixels either side (0: every pixel, the exact radius neighbourhood).
    NaN outside the support and where fewer than ``min_count`` neighbours. ``labels`` (N,):
    only points of the centre's own segment are neighbours (``grid-radius-segment``).
    ``centre_step_px`` > 1: the pixels of a block that share a segment of ``segments`` (N,)
    share one normal, where the block spans at most ``share_within_m`` at its depth (None:
    everywhere; native.c)."""
    from occlusion_cli import _kernels

    lab = _support_labels(points, support, labels)
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    return _kernels.ball_normals_at(
        points, shape, lab, np.asarray(index, dtype=np.int64), intrinsics.fx, intrinsics.fy, radius_m,
        min_count, MAX_HALF_WINDOW_PX, sample_half_px, vp, own_label=labels is not None,
        segment=None if segments is None else np.asarray(segments), centre_step_px=centre_step_px,
        share_within_m=share_within_m,
    )


def _support_labels(points: np.ndarray, support: np.ndarray, labels: np.ndarray | None) -> np.ndarray:
    """int32 (N,): the label whose pixels share windows (0 for all without ``labels``) at
    finite support pixels, -1 elsewhere."""
    keep = np.asarray(support, dtype=bool) & np.isfinite(points[:, 2])
    if labels is None:
        return np.subtract(keep, 1, dtype=np.int32)  # 0 / -1 in one pass (a where and a cast: 5x)
    lab = np.where(keep, np.asarray(labels), -1).astype(np.int32)
    lab[lab < 0] = -1
    return lab


def _normals_at(
    points: np.ndarray, shape: tuple[int, int], intrinsics: Intrinsics, lab: np.ndarray,
    index: np.ndarray, radius_m: float, depth_change_factor: float, min_count: int,
    viewpoint: np.ndarray | None, group: np.ndarray | None = None,
) -> np.ndarray:
    from occlusion_cli import _kernels

    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    # Only labelled (finite, support) pixels are read by the kernel, so NaNs elsewhere are fine;
    # float32 clouds are read as stored.
    return _kernels.grid_normals_at(
        points, shape, lab, index, intrinsics.fx, intrinsics.fy, radius_m, depth_change_factor,
        min_count, MAX_HALF_WINDOW_PX, vp, group,
    )
