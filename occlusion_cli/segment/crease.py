"""The ``crease`` segmentation method: connected surfaces on the organized image, split where
the surface folds inwards (a concave crease) or jumps in depth.

Objects that touch are joined by a concave crease (a box standing on another, a can against a
roll) or seen one in front of the other (a depth step); the surface of one object is smooth or
folds outwards (the convex edges of a box). This is the convexity principle of LCCP (Stein et
al. 2014) and of edge-aware organized connected components (Trevor et al. 2013), applied on the
depth image with thresholds from the sensor's noise:

1. **Depth steps.** Two 4-neighbour pixels are *continuous* when their depths differ by at most
   what a surface slanted up to :data:`MAX_SLANT_DEG` covers between two pixels (tan(slant) z / f)
   plus three standard deviations of the difference of two depth readings
   (3 sqrt(2) sigma_z(z), :func:`occlusion_cli.xtion.depth_sigma_m`).
2. **Creases.** At every pixel p and along four image directions, the point p is compared with
   the midpoint of the points a chord ``crease_chord_m`` away on either side: its distance
   behind that chord along the viewing ray (the discrete second derivative of the surface)
   is ~0 on a plane, a fraction of a millimetre on a curved surface, negative on a convex edge
   and grows linearly with the chord on a concave crease. It is averaged over a small window
   (the chord's pixel length) and compared with the depth noise sigma_z(z); the chord spans
   k = chord f / z pixels, so the test has the same physical scale at every depth.
3. **Seeds.** Pixels that are neither creased (``crease_seed_sigmas`` sigma behind their chord
   along some direction) nor next to a depth step form seed regions (connected components).
4. **Growth.** The other kept pixels join the seed region they reach first through continuous
   neighbours (regions grow at the same speed, so two regions meet in the middle of a crease
   band); pixels no seed reaches form regions of their own.
5. **Merging.** Seeds are cut generously, so one surface may hold several regions. Two
   adjacent regions merge when the median, over the pixel pairs of their common border, of the
   pair's concavity (in sigma; a depth step counts as infinite) is below
   ``crease_merge_sigmas``: a border of noise merges, a crease or a depth step does not. The
   decision uses the whole border, so a few noisy pixels neither join nor split objects.

It needs an organized cloud from a pinhole camera (the points must be an image); the
pipeline refuses unorganized clouds for it and ``auto`` uses Euclidean clustering for them.
No normals are needed.
"""

from __future__ import annotations

import math

import numpy as np

from occlusion_cli import xtion
from occlusion_cli.errors import SegmentationError
from occlusion_cli.segment.methods import MethodInput

# Largest surface slant (angle between the viewing ray and the surface normal) whose
# neighbouring pixels still count as continuous: a Kinect-class sensor loses most returns
# beyond ~75-80 degrees of incidence, and a steeper step is an occlusion edge.
MAX_SLANT_DEG = 75.0
# Depth steps are tested at this many standard deviations of the difference of two readings.
STEP_SIGMAS = 3.0
# The chord is at least this many depth-noise sigmas long: a right-angle crease seen at 45
# degrees puts the middle point about half a chord behind it, so a chord of 5 sigma lifts a
# crease 2.5 sigma out of the noise (above the seed threshold) however far the surface is.
# At 0.6-1.05 m the 1 cm chord is longer; at 2 m it is 3.5 cm.
CHORD_SIGMAS = 5.0
# Chord lengths are rounded to whole pixels within these limits: over a single pixel the
# depth quantisation dominates (far or low-resolution frames use the shortest chord).
MIN_CHORD_PX = 2
MAX_CHORD_PX = 24
# Growth stops after this many rounds (a band of creased pixels is a few chords wide); pixels
# still unreached become regions of their own.
MAX_GROW_ROUNDS = 64

# The four chord directions (row step, column step): horizontal, vertical, two diagonals.
_DIRECTIONS = ((0, 1), (1, 0), (1, 1), (1, -1))


def _shifted(a: np.ndarray, dy: int, dx: int, fill: float | bool | int) -> np.ndarray:
    """``out[i, j] = a[i + dy, j + dx]`` (``fill`` outside the image); ``a`` (h, w, ...)."""
    h, w = a.shape[:2]
    out = np.full_like(a, fill)
    if abs(dy) >= h or abs(dx) >= w:
        return out
    out[max(-dy, 0) : h - max(dy, 0), max(-dx, 0) : w - max(dx, 0)] = a[
        max(dy, 0) : h - max(-dy, 0), max(dx, 0) : w - max(-dx, 0)
    ]
    return out


def _box_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of the finite values in a window x window box around each pixel (NaN where the
    pixel itself is NaN). ``values`` (h, w)."""
    from scipy import ndimage

    if window <= 1:
        return values
    ok = np.isfinite(values)
    total = ndimage.uniform_filter(np.where(ok, values, values.dtype.type(0)), window, mode="constant")
    count = ndimage.uniform_filter(ok.astype(values.dtype), window, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, total / count, np.nan)


def concavity_maps(
    z: np.ndarray, chord_px: np.ndarray, finite: np.ndarray, sigma: np.ndarray, f_px: float
) -> list[np.ndarray]:
    """Per direction of :data:`_DIRECTIONS`, how far (metres along the optical axis; positive
    = behind, concave) each point lies behind the chord between the two points ``chord_px``
    pixels away on either side, averaged over a window of about the chord's length.

    On a pinhole image the inverse depth of a 3-D line is affine along its projection, so the
    chord's depth at the middle pixel is the harmonic mean of its ends' depths: the test needs
    the depth image only, and is exactly 0 on any plane. A chord end across a depth step (more
    than the continuity limit of step 1 per pixel of the chord) is not on the same surface:
    near an occluding edge the far surface would otherwise look concave. ``z`` (h, w) depths
    (NaN invalid), ``chord_px`` (h, w) int (the diagonals step chord / sqrt(2) pixels per
    axis), ``finite`` (h, w) bool, ``sigma`` (h, w) depth noise, ``f_px`` focal length.
    Returns four (h, w) float32 arrays, NaN where a point or a chord end is missing or across
    a step.
    """
    h, w = finite.shape
    maps = [np.full((h, w), np.nan, dtype=np.float32) for _ in _DIRECTIONS]
    # float32: a micrometre at these depths, far below the noise; half the memory traffic
    z = np.asarray(z, dtype=np.float32)
    inverse = np.where(finite, np.float32(1.0) / np.where(finite, z, np.float32(1.0)), np.float32(np.nan))
    slant = np.float32(math.tan(math.radians(MAX_SLANT_DEG)) / f_px) * z  # per pixel of a chord
    noise = np.float32(STEP_SIGMAS * math.sqrt(2.0)) * np.asarray(sigma, dtype=np.float32)
    for k in np.unique(chord_px[finite]):
        at_k = finite & (chord_px == k)
        window = 2 * ((int(k) + 1) // 2) - 1  # odd, about the chord: 1, 1, 3, 3, 5, 5 ...
        # the pixels with this chord (a band of depths), widened by what their tests read
        rows, cols = np.flatnonzero(at_k.any(axis=1)), np.flatnonzero(at_k.any(axis=0))
        pad = int(k) + window // 2 + 1
        box = (slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, h)),
               slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, w)))
        sub_z, sub_inverse, sub_at = z[box], inverse[box], at_k[box]
        limit = int(k) * slant[box] + noise[box]  # a chord of k pixels on one surface
        for d, (dy, dx) in enumerate(_DIRECTIONS):
            step = int(k) if dy == 0 or dx == 0 else max(1, int(round(k / math.sqrt(2))))
            ahead = _shifted(sub_inverse, dy * step, dx * step, np.nan)
            behind = _shifted(sub_inverse, -dy * step, -dx * step, np.nan)
            with np.errstate(invalid="ignore", divide="ignore"):
                across = (np.abs(np.float32(1.0) / ahead - sub_z) > limit) | (
                    np.abs(np.float32(1.0) / behind - sub_z) > limit)
                depth_behind = sub_z - np.float32(2.0) / (ahead + behind)
                depth_behind[across] = np.nan
            smoothed = _box_mean(depth_behind, window)
            maps[d][box][sub_at] = smoothed[sub_at]
    return maps


def chord_pixels(
    depth: np.ndarray, f_px: float, chord_m: float, sigma: np.ndarray | None = None
) -> np.ndarray:
    """The chord in whole pixels at each depth (array): ``chord_m``, or :data:`CHORD_SIGMAS`
    depth-noise sigmas (``sigma``, computed from ``depth`` if not given) where that is longer,
    rounded and clipped to the pixel limits."""
    if sigma is None:
        sigma = xtion.depth_sigma_m(depth)
    length = np.maximum(chord_m, CHORD_SIGMAS * sigma)
    return np.clip(np.rint(length * f_px / depth), MIN_CHORD_PX, MAX_CHORD_PX).astype(np.int64)


def continuity(z: np.ndarray, sigma: np.ndarray, f_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Whether each pixel is continuous with its right and its lower neighbour (module doc,
    step 1). ``z`` (h, w) depths, NaN where invalid; ``sigma`` (h, w) their depth noise
    (:func:`occlusion_cli.xtion.depth_sigma_m`). Returns two (h, w) bool arrays."""
    tan_slant = math.tan(math.radians(MAX_SLANT_DEG))
    # per pixel: slant allowance + 3 sigma of a difference of two readings (sqrt 2 sigma)
    own = tan_slant * z / f_px + STEP_SIGMAS * math.sqrt(2.0) * sigma
    out = []
    for dy, dx in ((0, 1), (1, 0)):
        limit = 0.5 * (own + _shifted(own, dy, dx, np.nan))
        with np.errstate(invalid="ignore"):
            out.append(np.abs(z - _shifted(z, dy, dx, np.nan)) <= limit)
    return out[0], out[1]


def crease_segments(
    points: np.ndarray,
    kept: np.ndarray,
    shape: tuple[int, int],
    f_px: float,
    chord_m: float,
    seed_sigmas: float,
    merge_sigmas: float,
    min_size: int = 1,
    *,
    compiled: bool | None = None,
) -> np.ndarray:
    """Segment ids per pixel by the method of the module doc: int64 (h * w,), -1 outside
    ``kept``. ``points`` (h * w, 3) metres (NaN where invalid), ``kept`` bool (h * w,),
    ``f_px`` the focal length in pixels, ``chord_m`` metres, thresholds in sigma;
    ``min_size``: see :func:`crease_regions`; ``compiled``: see :func:`crease_regions`."""
    label, pairs, medians = crease_regions(points, kept, shape, f_px, chord_m, seed_sigmas, min_size,
                                           compiled=compiled)
    return merge_regions(label, pairs, medians, merge_sigmas, compiled=compiled)


def _use_compiled(compiled: bool | None) -> bool:
    from occlusion_cli import _kernels

    return _kernels.available() if compiled is None else compiled


def kernel_config(f_px: float, chord_m: float, seed_sigmas: float, min_size: int) -> dict[str, float]:
    """The constants of this module and of the sensor model, for the compiled kernels
    (:data:`occlusion_cli._kernels.CREASE_CONFIG`): one source for both implementations."""
    return {
        "f_px": f_px, "chord_m": chord_m, "seed_sigmas": seed_sigmas,
        "tan_slant": math.tan(math.radians(MAX_SLANT_DEG)), "step_noise": STEP_SIGMAS * math.sqrt(2.0),
        "chord_sigmas": CHORD_SIGMAS, "min_chord_px": MIN_CHORD_PX, "max_chord_px": MAX_CHORD_PX,
        "max_grow_rounds": MAX_GROW_ROUNDS, "min_size": min_size,
        "noise_a_m": xtion.NOISE_A_M, "noise_b_per_m": xtion.NOISE_B_PER_M, "noise_z0_m": xtion.NOISE_Z0_M,
        "disparity_step_px": xtion.DISPARITY_STEP_PX,
        "native_fx_baseline": xtion.NATIVE_FX_PX * xtion.BASELINE_M,
    }


def crease_regions(
    points: np.ndarray,
    kept: np.ndarray,
    shape: tuple[int, int],
    f_px: float,
    chord_m: float,
    seed_sigmas: float,
    min_size: int = 1,
    *,
    compiled: bool | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-4 of the module doc and the border statistics of step 5.

    Every segment lies inside one 4-connected component of the kept pixels, so components of
    fewer than ``min_size`` pixels (the smallest segment the caller keeps) are left out first:
    the same result, and stray returns above the table do not widen the image box the method
    works on.

    ``compiled``: True runs the compiled kernels (``occlusion_cli/_kernels/crease.c``, the same
    arithmetic, identical results, 10-20x faster), False this module's numpy implementation
    (the reference the method was developed and cross-validated with); None (default) the
    compiled one when it is built.

    Returns ``label`` int64 (h * w,) region per pixel (-1 outside ``kept``), ``pairs`` int64
    (P, 2) adjacent region pairs (a < b) and ``medians`` float32 (P,): the median concavity
    (sigma; inf for a depth step) over each pair's border.
    """
    if _use_compiled(compiled):
        from occlusion_cli import _kernels

        h, w = shape
        # float32 frames are read in place (the kernel reads the depths as double, exactly)
        pts = _kernels.stored_points(np.asarray(points).reshape(h * w, 3))
        return _kernels.crease_regions(pts, np.asarray(kept, dtype=bool).reshape(-1), shape,
                                       kernel_config(f_px, chord_m, seed_sigmas, min_size))
    return _crease_regions_numpy(points, kept, shape, f_px, chord_m, seed_sigmas, min_size)


def _crease_regions_numpy(
    points: np.ndarray,
    kept: np.ndarray,
    shape: tuple[int, int],
    f_px: float,
    chord_m: float,
    seed_sigmas: float,
    min_size: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`crease_regions` in numpy (the reference)."""
    from scipy import ndimage

    h, w = shape
    keep_full = np.asarray(kept, dtype=bool).reshape(h, w)
    no_pairs = np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.float32)
    label_full = np.full((h, w), -1, dtype=np.int64)
    if min_size > 1 and keep_full.any():
        parts, _ = ndimage.label(keep_full)
        sizes = np.bincount(parts.reshape(-1))
        sizes[0] = 0
        keep_full = (sizes >= min_size)[parts]
    if not keep_full.any():
        return label_full.reshape(-1), *no_pairs
    # Work on the kept pixels' bounding box, widened by the longest chord and its window.
    z_full = np.asarray(points, dtype=np.float64).reshape(h, w, 3)[..., 2]
    rows = np.flatnonzero(keep_full.any(axis=1))
    cols = np.flatnonzero(keep_full.any(axis=0))
    finite_kept = z_full[keep_full]
    # the longest chord is at the nearest or the farthest depth (chord_m f / z falls with z,
    # 5 sigma f / z grows)
    k_max = int(chord_pixels(np.array([finite_kept.min(), finite_kept.max()]), f_px, chord_m).max())
    pad = 2 * k_max + 1
    box = (slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, h)),
           slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, w)))
    label, pairs, medians = _regions(z_full[box], keep_full[box], f_px, chord_m, seed_sigmas)
    label_full[box] = label
    return label_full.reshape(-1), pairs, medians


def _regions(
    z: np.ndarray, keep: np.ndarray, f_px: float, chord_m: float, seed_sigmas: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`crease_regions` on an (h, w) depth image ``z`` (NaN invalid) and mask ``keep``."""
    from scipy import ndimage

    no_pairs = np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.float32)
    w = z.shape[1]
    finite = np.isfinite(z) & (z > 0)
    depth = np.where(finite, z, 1.0).astype(np.float32)
    sigma = xtion.depth_sigma_m(depth)
    chord_px = chord_pixels(depth, f_px, chord_m, sigma)

    # 1. continuity of right / lower neighbours, among kept pixels
    cont_r, cont_d = continuity(np.where(finite, z, np.nan), sigma, f_px)
    kept_r = keep & _shifted(keep, 0, 1, False)
    kept_d = keep & _shifted(keep, 1, 0, False)
    cont_r &= kept_r
    cont_d &= kept_d
    step_r, step_d = kept_r & ~cont_r, kept_d & ~cont_d
    at_step = step_r | step_d | _shifted(step_r, 0, -1, False) | _shifted(step_d, -1, 0, False)

    # 2. creases
    maps = concavity_maps(np.where(finite, z, np.nan), chord_px, finite, sigma, f_px)
    with np.errstate(invalid="ignore"):
        worst = np.fmax(np.fmax(maps[0], maps[1]), np.fmax(maps[2], maps[3]))
        creased = keep & (worst > seed_sigmas * sigma)

    # 3. seeds
    seeds, n_seeds = ndimage.label(keep & ~creased & ~at_step)
    label = seeds.astype(np.int64) - 1

    # 4. growth through continuous neighbours, visiting only the pixels still without a region
    # (flat indices into the image; a pixel's neighbour across the image border is never linked)
    flat = label.reshape(-1)
    todo = np.flatnonzero(keep.reshape(-1) & (flat < 0))
    links = (  # (index offset, linked?) towards the right, lower, left and upper neighbour
        (1, cont_r.reshape(-1)),
        (w, cont_d.reshape(-1)),
        (-1, _shifted(cont_r, 0, -1, False).reshape(-1)),
        (-w, _shifted(cont_d, -1, 0, False).reshape(-1)),
    )
    for _ in range(MAX_GROW_ROUNDS):
        if len(todo) == 0:
            break
        grew = False
        for offset, linked in links:
            open_ = todo[linked[todo]]  # linked implies the neighbour is inside the image
            take = open_[flat[open_ + offset] >= 0]
            take = take[flat[take] < 0]
            if len(take):
                flat[take] = flat[take + offset]
                grew = True
        todo = todo[flat[todo] < 0]
        if not grew:
            break
    rest = keep & (label < 0)
    if rest.any():
        extra, _ = ndimage.label(rest)
        label[rest] = extra[rest] - 1 + n_seeds
    n_regions = int(label.max()) + 1

    # 5. border statistics
    pair_a, pair_b, pair_r = [], [], []
    for (dy, dx), linked, concavity in (((0, 1), cont_r, maps[0]), ((1, 0), cont_d, maps[1])):
        neighbour = _shifted(label, dy, dx, -1)
        border = keep & (label >= 0) & (neighbour >= 0) & (label != neighbour)
        rows, cols = np.nonzero(border)
        if len(rows) == 0:
            continue
        a, b = label[rows, cols], neighbour[rows, cols]
        c1, c2 = concavity[rows, cols], concavity[rows + dy, cols + dx]
        s = 0.5 * (sigma[rows, cols] + sigma[rows + dy, cols + dx])
        with np.errstate(invalid="ignore"):
            r = np.fmax(c1, c2) / s
        r = np.where(np.isfinite(r), r, 0.0)  # no chord (near holes): no evidence of a crease
        r = np.where(linked[rows, cols], r, np.inf)
        pair_a.append(np.minimum(a, b))
        pair_b.append(np.maximum(a, b))
        pair_r.append(r)
    if not pair_a:
        return label, *no_pairs
    a, b, r = np.concatenate(pair_a), np.concatenate(pair_b), np.concatenate(pair_r)
    keys, inverse = np.unique(a * n_regions + b, return_inverse=True)
    counts = np.bincount(inverse)
    order = np.lexsort((r, inverse))
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    medians = r[order][starts + counts // 2]
    pairs = np.stack([keys // n_regions, keys % n_regions], axis=1)
    return label, pairs, medians


def merge_regions(
    label: np.ndarray, pairs: np.ndarray, medians: np.ndarray, merge_sigmas: float, *,
    compiled: bool | None = None,
) -> np.ndarray:
    """Step 5: join the regions of every pair whose border median is below ``merge_sigmas``.
    ``label`` int64 (N,) (-1 = none); returns int64 (N,) segment ids, -1 kept, numbered by
    their smallest region. ``compiled``: as :func:`crease_regions`."""
    if _use_compiled(compiled):
        from occlusion_cli import _kernels

        return _kernels.crease_merge(label, pairs, medians, merge_sigmas)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n_regions = int(label.max()) + 1 if len(label) and label.max() >= 0 else 0
    if n_regions == 0 or len(pairs) == 0:
        return label.copy()
    merge = medians < merge_sigmas
    graph = coo_matrix(
        (np.ones(int(merge.sum())), (pairs[merge, 0], pairs[merge, 1])),
        shape=(n_regions, n_regions),
    )
    _, component = connected_components(graph, directed=False)
    return np.where(label >= 0, component[np.maximum(label, 0)], -1).astype(np.int64)


def segment_crease(inp: MethodInput) -> np.ndarray:
    """The ``crease`` method (module doc) with the ``crease_*`` fields of ``inp.params``.
    Raises :class:`SegmentationError` when the cloud is not a pinhole camera's image."""
    if inp.shape is None:
        raise SegmentationError("the crease method needs an organized cloud")
    intrinsics = inp.intrinsics()
    if intrinsics is None:
        raise SegmentationError(
            "the crease method needs a depth camera's image (a pinhole projection); this "
            "organized cloud is not one (use method 'euclidean' or 'auto')"
        )
    p = inp.params
    return crease_segments(
        inp.stored_points,
        inp.kept,
        inp.shape,
        0.5 * (intrinsics.fx + intrinsics.fy),
        p.crease_chord_m,
        p.crease_seed_sigmas,
        p.crease_merge_sigmas,
        p.min_cluster_size,
    )
