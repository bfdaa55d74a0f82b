"""occlude's compiled kernels: the inner loops of the fast paths that numpy cannot make fast.

The C source (``native.c``, ``crease.c``, ``lzf.c``, ``crc32.c``) is built into the extension
``_native`` by the normal ``pip install`` (``setup.py``). Its kernels are loaded here through
:mod:`ctypes` and wrapped in functions that check shapes and dtypes, so a wrong array raises
:class:`ValueError` instead of crashing; its two Python functions are imported where they are
used: the LZF decoder by :mod:`occlusion_cli.io.lzf`, the CRC-32 by
:mod:`occlusion_cli.io.mcap.container`.
Why C and not numba: the same loops run as fast, but ``import numba`` plus loading cached
kernels costs about 1.2 s in every new process (every ``occlude`` command and every batch
worker), and a clean checkout (CI) would JIT-compile them again; the extension loads in
0.1 ms (docs/performance.md).

Every kernel is single-threaded (a few hot loops also have an AVX2 copy, chosen at run time,
that gives the same results). Callers: ``features`` (covariance, grid_normals), ``segment``
(crease, filters, grid, labels, pipeline, support), ``track`` (observe, tracker), ``learn.svm``,
``io`` (pcd, lzf, pointcloud2, mcap.container) and ``batch.chain``.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import threading

import numpy as np

from occlusion_cli.errors import OccludeError

_P = ctypes.c_void_p
_I = ctypes.c_int64
_D = ctypes.c_double

_SIGNATURES = {
    "occ_smallest_eigenvector": (ctypes.c_int, [_P, _P]),
    "occ_set_ball_vectors": (ctypes.c_int, [ctypes.c_int]),
    "occ_set_crease_vectors": (ctypes.c_int, [ctypes.c_int]),
    "occ_set_moment_vectors": (ctypes.c_int, [ctypes.c_int]),
    "occ_set_plane_screen": (ctypes.c_int, [ctypes.c_int]),
    "occ_lzf_set_level": (ctypes.c_int, [ctypes.c_int]),
    "occ_grid_normals_at_f32": (ctypes.c_int, [_P, _I, _I, _P, _P, _P, _I, _D, _D, _D, _D, _I, _I, _P, _P]),
    "occ_grid_normals_at_f64": (ctypes.c_int, [_P, _I, _I, _P, _P, _P, _I, _D, _D, _D, _D, _I, _I, _P, _P]),
    "occ_ball_normals_at_f32": (ctypes.c_int, [_P, _I, _I, _P, _P, _P, _I, _D, _D, _D, _I, _I, _I, _I, _I, _D, _P, _P]),
    "occ_ball_normals_at_f64": (ctypes.c_int, [_P, _I, _I, _P, _P, _P, _I, _D, _D, _D, _I, _I, _I, _I, _I, _D, _P, _P]),
    "occ_range_mask_f32": (_I, [_P, _I, _D, _D, _P, _P]),
    "occ_range_mask_f64": (_I, [_P, _I, _D, _D, _P, _P]),
    "occ_sensor_distance_f32": (None, [_P, _I, _D, _D, _D, _P]),
    "occ_sensor_distance_f64": (None, [_P, _I, _D, _D, _D, _P]),
    "occ_count_near": (_I, [_P, _I, _P, _I, _D, _P, _P]),
    "occ_nearest_sq": (ctypes.c_int, [_P, _I, _P, _I, _I, _P]),
    "occ_near_flags": (ctypes.c_int, [_P, _I, _P, _I, _D, _P]),
    "occ_label_stats_f32": (None, [_P, _I, _P, _I, _P, _P, _P, _P]),
    "occ_label_stats_f64": (None, [_P, _I, _P, _I, _P, _P, _P, _P]),
    "occ_grid_components": (_I, [_P, _I, _I, _P, _D, _D, _D, _I, _I, _P]),
    "occ_plane_counts": (None, [_P, _I, _P, _I, _D, _P]),
    "occ_lean_block": (_I, [_P, _I, _P, _P, _P, _I, _D, _P]),
    "occ_plane_inliers_f64": (_I, [_P, _I, _P, _P, _D, _P, _P, _P]),
    "occ_plane_inliers_f32": (_I, [_P, _I, _P, _P, _D, _P, _P, _P]),
    "occ_plane_sides": (None, [_P, _I, _P, _D, _D, _P]),
    "occ_label_scatter": (None, [_P, _I, _I, _P, _I, _P, _P, _P]),
    "occ_plane_refit_sums": (_I, [_P, _I, _P, _P, _P, _P]),
    "occ_support_removed_f32": (_I, [_P, _I, _P, _P, _D, _D, _P, _P]),
    "occ_support_removed_f64": (_I, [_P, _I, _P, _P, _D, _D, _P, _P]),
    "occ_segment_moments_f32": (None, [_P, _P, _P, _P, _I, _P, _I, _P, _P, _P, _P]),
    "occ_segment_moments_f64": (None, [_P, _P, _P, _P, _I, _P, _I, _P, _P, _P, _P]),
    "occ_outline_counts": (None, [_P, _I, _I, _P, _P, _P, _P, _I, _D, _I, _P, _P]),
    "occ_gap_lines_many": (None, [_P, _I, _I, _P, _P, _I, _P, _P, _P, _P, _P, _P]),
    "occ_take_flagged": (_I, [_P, _I, _P, _I, _I, _P]),
    "occ_cell_keys": (_I, [_P, _I, _I, _D, _I, _I, _P]),
    "occ_order_labels": (_I, [_P, _I, _I, _I, _P]),
    "occ_label_index": (_I, [_P, _I, _I, _I, _P, _P, _P, _P, _P]),
    "occ_crease_workspace_bytes": (_I, [_I, _I]),
    "occ_crease_regions": (_I, [_P, _I, _I, _I, _P, _P, _P, _I, _P, _P, _P, _I, _P]),
    "occ_crease_merge": (_I, [_P, _I, _I, _P, _P, _I, _D, _P]),
    "occ_pairwise_coupling": (_I, [_P, _I, _I, _P]),
    "occ_squared_distances": (None, [_P, _I, _P, _I, _I, _P]),
    "occ_gather_xyz_rgb": (None, [_P, _I, _I, _I, _I, _I, _I, _P, _P, _P]),
    "occ_columns_xyz_rgb": (None, [_P, _P, _P, _P, _I, _P, _P]),
}


class KernelsUnavailableError(OccludeError):
    """The compiled module is missing (occlude was not installed with ``pip install``)."""


@functools.lru_cache(maxsize=1)
def _library() -> ctypes.CDLL:
    spec = importlib.util.find_spec("occlusion_cli._kernels._native")
    if spec is None or spec.origin is None:
        raise KernelsUnavailableError(
            "occlude's compiled kernels are not built; reinstall with `pip install -e .` "
            "(needs a C compiler), or use the exact methods (normals 'radius', cluster 'euclidean')"
        )
    lib = ctypes.CDLL(spec.origin)
    missing = [name for name in _SIGNATURES if not hasattr(lib, name)]
    if missing:  # a build older than this code (the source updated, the extension not rebuilt)
        raise KernelsUnavailableError(
            f"occlude's compiled kernels ({spec.origin}) are older than its code: they lack "
            f"{', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}; rebuild them with `pip install -e .`"
        )
    for name, (restype, argtypes) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = argtypes
    return lib


def available() -> bool:
    """Whether the compiled module can be loaded."""
    try:
        _library()
    except (KernelsUnavailableError, OSError):
        return False
    return True


def _arr(a: np.ndarray, dtype: type, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``a`` as a C-contiguous array of ``dtype`` with ``shape`` (a copy only when needed; a
    bool mask is read as the uint8 0 / 1 it is stored as)."""
    if dtype is np.uint8 and isinstance(a, np.ndarray) and a.dtype == np.bool_:
        a = np.ascontiguousarray(a).view(np.uint8)
    out: np.ndarray = np.ascontiguousarray(a, dtype=dtype)
    if out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    return out


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


def smallest_eigenvector(cov: np.ndarray) -> np.ndarray:
    """Unit eigenvector (3,) of the smallest eigenvalue of one symmetric 3x3 matrix (NaN for
    the zero matrix). The closed form the grid normals use; exposed for tests."""
    c = _arr(cov, np.float64, (3, 3), "cov")
    out = np.empty(3)
    if _library().occ_smallest_eigenvector(_ptr(c), _ptr(out)) != 0:
        out[:] = np.nan
    return out


def stored_points(points: np.ndarray) -> np.ndarray:
    """``points`` C-contiguous as the kernels read them: a float32 array as stored (they widen
    it to double exactly, so it gives what its float64 copy gives; no frame-sized copy), any
    other type as float64."""
    pts = np.asarray(points)
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float64)
    return np.ascontiguousarray(pts)


def _points(points: np.ndarray, n: int | None = None) -> tuple[np.ndarray, str]:
    """:func:`stored_points` of an (n, 3) array, checked, and the kernel suffix for its type."""
    pts = stored_points(points)
    if pts.ndim != 2 or pts.shape[1] != 3 or (n is not None and len(pts) != n):
        raise ValueError(f"points must have shape ({n if n is not None else 'n'}, 3), got {pts.shape}")
    return pts, ("f32" if pts.dtype == np.float32 else "f64")


def _organized_inputs(
    points: np.ndarray, shape: tuple[int, int], label: np.ndarray, index: np.ndarray, viewpoint: np.ndarray,
) -> tuple[np.ndarray, str, np.ndarray, np.ndarray, np.ndarray]:
    """The checked arrays every organized-normals kernel reads: points (h * w, 3) as stored and
    their kernel suffix, label (h * w,) int32, index (k,) int64 of pixels in the image,
    viewpoint (3,) float64."""
    h, w = shape
    pts, suffix = _points(points, h * w)
    lab = _arr(label, np.int32, (h * w,), "label")
    idx = np.ascontiguousarray(index, dtype=np.int64)
    if idx.ndim != 1 or (len(idx) and (idx.min() < 0 or idx.max() >= h * w)):
        raise ValueError("index must be a 1-D array of pixel indices")
    return pts, suffix, lab, idx, _arr(viewpoint, np.float64, (3,), "viewpoint")


def grid_normals_at(
    points: np.ndarray,
    shape: tuple[int, int],
    label: np.ndarray,
    index: np.ndarray,
    fx: float,
    fy: float,
    radius_m: float,
    depth_change_factor: float,
    min_count: int,
    max_half_px: int,
    viewpoint: np.ndarray,
    group: np.ndarray | None = None,
) -> np.ndarray:
    """Grid normals of an organized cloud at the pixels ``index`` (see native.c).

    ``points`` (h * w, 3) metres, float32 or float64; ``label`` (h * w,) int32, >= 0 for support
    pixels (only pixels of the centre's label enter its window); ``index`` (k,) int64 pixels
    that need a normal (label >= 0). ``fx``, ``fy``: focal lengths in pixels. ``group`` (k,)
    int: which indexed pixels share one integral-image tile (pixels of a group must share a
    label; default: the label). Returns (k, 3) float64 in ``index`` order, NaN where no normal
    was estimated.
    """
    h, w = shape
    pts, suffix, lab, idx, vp = _organized_inputs(points, shape, label, index, viewpoint)
    if len(idx) and np.any(lab[idx] < 0):
        raise ValueError("every indexed pixel must be a support pixel (label >= 0)")
    grp = lab[idx] if group is None else _arr(group, np.int32, (len(idx),), "group")
    if len(idx) and grp.min() < 0:
        raise ValueError("groups must be >= 0")  # (a pixel whose label is not its group's gets NaN)
    out = np.empty((len(idx), 3))
    status = getattr(_library(), f"occ_grid_normals_at_{suffix}")(
        _ptr(pts), h, w, _ptr(lab), _ptr(grp), _ptr(idx), len(idx), float(fx), float(fy), float(radius_m),
        float(depth_change_factor), int(min_count), int(max_half_px), _ptr(vp), _ptr(out),
    )
    if status != 0:
        raise MemoryError("grid normals: out of memory")
    return out


def ball_normals_at(
    points: np.ndarray,
    shape: tuple[int, int],
    label: np.ndarray,
    index: np.ndarray,
    fx: float,
    fy: float,
    radius_m: float,
    min_count: int,
    max_half_px: int,
    sample_half_px: int,
    viewpoint: np.ndarray,
    own_label: bool = False,
    segment: np.ndarray | None = None,
    centre_step_px: int = 1,
    share_within_m: float | None = None,
) -> np.ndarray:
    """Radius normals of an organized cloud at the pixels ``index``, the neighbours found
    through the image grid (see native.c).

    ``points`` (h * w, 3) metres, float32 or float64; ``label`` (h * w,) int32, >= 0 for support
    pixels (the points a neighbourhood may hold); ``index`` (k,) int64 pixels that need a
    normal. ``sample_half_px`` > 0 scans each window on a lattice of at most
    (2 * sample_half_px + 1) squared pixels; 0 scans every pixel (the exact radius
    neighbourhood). With ``own_label`` only points of the centre's label are neighbours.
    ``centre_step_px`` > 1: the pixels of each block of that many pixels square that share a
    ``segment`` (h * w,) int32 (default: one segment) share the normal of its first pixel,
    where the block's far corner lies within ``share_within_m`` of that pixel at its depth (None:
    at any depth). Returns (k, 3) float64 in ``index`` order, NaN where fewer than ``min_count`` neighbours.
    """
    h, w = shape
    pts, suffix, lab, idx, vp = _organized_inputs(points, shape, label, index, viewpoint)
    if int(sample_half_px) < 0 or int(max_half_px) < 1:
        raise ValueError("sample_half_px must be >= 0 and max_half_px >= 1")
    seg = None if segment is None else _arr(segment, np.int32, (h * w,), "segment")
    if int(centre_step_px) < 1:
        raise ValueError("centre_step_px must be >= 1")
    if share_within_m is not None and not (share_within_m >= 0):
        raise ValueError("share_within_m must be None or >= 0")
    out = np.empty((len(idx), 3))
    status = getattr(_library(), f"occ_ball_normals_at_{suffix}")(
        _ptr(pts), h, w, _ptr(lab), None if seg is None else _ptr(seg), _ptr(idx), len(idx), float(fx), float(fy),
        float(radius_m), int(min_count), int(max_half_px), int(sample_half_px), int(bool(own_label)),
        int(centre_step_px), -1.0 if share_within_m is None else float(share_within_m), _ptr(vp), _ptr(out),
    )
    if status != 0:
        raise MemoryError("grid-radius normals: out of memory")
    return out


def set_ball_vectors(on: bool) -> bool:
    """Let :func:`ball_normals_at` compute four pixels at once where the CPU has AVX2 (the
    default), or only one at a time (the reference the four-pixel kernel is tested against).
    Process-wide; returns the previous setting."""
    return bool(_library().occ_set_ball_vectors(int(bool(on))))


def set_moment_vectors(on: bool) -> bool:
    """Let :func:`segment_moments` and :func:`plane_inliers` sum a point's products in vectors
    of four where the CPU has AVX2 (the default), or in the scalar loops (the references the
    vector passes are tested against). Process-wide; returns the previous setting."""
    return bool(_library().occ_set_moment_vectors(int(bool(on))))


def set_plane_screen(on: bool) -> bool:
    """Let :func:`plane_counts` and :func:`lean_block` screen the points in float32 where the
    CPU has AVX2 (the default: a hypothesis with a point near the distance is counted again in
    double, so the counts are the same), or count every hypothesis in double (the reference
    they are tested against). Process-wide; returns the previous setting."""
    return bool(_library().occ_set_plane_screen(int(bool(on))))


def set_crease_vectors(on: bool) -> bool:
    """Let :func:`crease_regions` compute the four chord directions in the lanes of one vector
    where the CPU has AVX2 (the default), or in a scalar loop (the reference the vector copy is
    tested against). Process-wide; returns the previous setting."""
    return bool(_library().occ_set_crease_vectors(int(bool(on))))


def set_lzf_level(level: int) -> int:
    """Which fast loop the LZF decoder (lzf.c) takes: -1 the best the CPU has (the default:
    SSSE3 on x86-64 CPUs that have it), 0 the plain one; they decode the same bytes, and tests
    run both. Process-wide; returns the previous setting."""
    if level not in (-1, 0):
        raise ValueError("LZF level must be -1 or 0")
    return int(_library().occ_lzf_set_level(int(level)))


def range_mask(points: np.ndarray, min_z: float, max_z: float) -> np.ndarray:
    """bool (n,): finite points with ``min_z <= z <= max_z`` (both inclusive)."""
    return range_mask_counted(points, min_z, max_z)[0]


def range_mask_counted(points: np.ndarray, min_z: float, max_z: float) -> tuple[np.ndarray, int]:
    """:func:`range_mask` and the number of finite points, from the same pass."""
    pts, suffix = _points(points)
    out = np.empty(len(pts), dtype=np.uint8)
    finite = ctypes.c_int64(0)
    getattr(_library(), f"occ_range_mask_{suffix}")(_ptr(pts), len(pts), float(min_z), float(max_z), _ptr(out),
                                                    ctypes.addressof(finite))
    return out.view(bool), int(finite.value)


def sensor_distance(points: np.ndarray, sensor: np.ndarray) -> np.ndarray:
    """(n,) float64 distance of each point (n, 3) from ``sensor`` (3,), NaN where a coordinate
    is: the same numbers as numpy's norm of the float64 differences, in one pass."""
    pts, suffix = _points(points)
    s = _arr(sensor, np.float64, (3,), "sensor")
    out = np.empty(len(pts))
    getattr(_library(), f"occ_sensor_distance_{suffix}")(_ptr(pts), len(pts), float(s[0]), float(s[1]), float(s[2]),
                                                          _ptr(out))
    return out


def _finite_rows(points: np.ndarray, name: str, widths: tuple[int, ...]) -> np.ndarray:
    """``points`` as C-contiguous float64 (n, d) rows, d one of ``widths``, all finite."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in widths:
        raise ValueError(f"{name} must be (n, {' or '.join(map(str, widths))}) points, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{name} must be finite")
    return pts


def sorted_by_x(points: np.ndarray) -> np.ndarray:
    """``points`` (m, 3), or (m, 2), as a C-contiguous float64 copy in ascending x (the
    reference set of :func:`count_near`, :func:`near_flags` and :func:`nearest_distances`;
    NaN rows are not allowed)."""
    pts = _finite_rows(points, "points", (2, 3))
    return np.ascontiguousarray(pts[np.argsort(pts[:, 0], kind="stable")])


def count_near(query: np.ndarray, reference_sorted: np.ndarray, radius: float,
               box: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """How many points of ``query`` (n, 3) have a point of ``reference_sorted`` (m, 3, from
    :func:`sorted_by_x`) nearer than ``radius``: the count of
    ``cKDTree(reference).query(query, distance_upper_bound=radius)[0] < radius``. With ``box``
    (lo, hi: (3,) each), only the query points inside it (inclusive) are counted, as if
    ``query`` had been cut to it first (without making that copy)."""
    q = _arr(query, np.float64, (len(query), 3), "query")
    ref = _arr(reference_sorted, np.float64, (len(reference_sorted), 3), "reference_sorted")
    lo = hi = None
    if box is not None:
        lo, hi = (_arr(v, np.float64, (3,), name) for v, name in zip(box, ("box low", "box high"), strict=True))
    near = int(_library().occ_count_near(_ptr(q), len(q), _ptr(ref), len(ref), float(radius),
                                         None if lo is None else _ptr(lo), None if hi is None else _ptr(hi)))
    if near < 0:  # the kernel checks the order in its pass (numpy's check cost as much as the count)
        raise ValueError("reference_sorted must be sorted by x (use sorted_by_x)")
    return near


def nearest_distances(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(n,) float64: the distance from each point of ``query`` (n, d), d = 2 or 3, to the
    nearest point of ``reference`` (m, d), inf when m = 0. ``cKDTree(reference).query(query)[0]``
    bit for bit: the same squared sums (a sweep over the reference sorted by x, not a tree),
    their root taken by numpy."""
    q = _finite_rows(query, "query", (2, 3))
    ref = sorted_by_x(reference)
    if ref.shape[1] != q.shape[1]:
        raise ValueError(f"reference must be (n, {q.shape[1]}) points, got shape {ref.shape}")
    out = np.empty(len(q))
    _library().occ_nearest_sq(_ptr(q), len(q), _ptr(ref), len(ref), q.shape[1], _ptr(out))
    return np.sqrt(out)


def near_flags(query: np.ndarray, reference_sorted: np.ndarray, radius: float) -> np.ndarray:
    """(n,) bool: which points of ``query`` (n, 3) lie within ``radius`` (inclusive) of a
    point of ``reference_sorted`` (m, 3, from :func:`sorted_by_x`): the points that
    ``cKDTree(query).query_ball_point(reference, radius)`` finds, as flags (squared distance at
    most ``radius ** 2``, summed in scipy's order)."""
    q = _finite_rows(query, "query", (3,))
    ref = _arr(reference_sorted, np.float64, (len(reference_sorted), 3), "reference_sorted")
    out = np.zeros(len(q), dtype=np.uint8)
    if _library().occ_near_flags(_ptr(q), len(q), _ptr(ref), len(ref), float(radius), _ptr(out)) < 0:
        raise ValueError("reference_sorted must be sorted by x (use sorted_by_x)")
    return out.view(bool)


def _view_images(labels: np.ndarray, depth: np.ndarray, plane: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (h, w) label (int32), depth (float64) and floor (uint8) images as the view kernels read them."""
    if labels.ndim != 2 or depth.shape != labels.shape or plane.shape != labels.shape:
        raise ValueError(f"labels, depth and plane must be (h, w) images of one shape, got "
                         f"{labels.shape}, {depth.shape}, {plane.shape}")
    n = labels.size
    return (_arr(labels.reshape(-1), np.int32, (n,), "labels"), _arr(depth.reshape(-1), np.float64, (n,), "depth"),
            _arr(plane.reshape(-1), np.uint8, (n,), "plane"))


def outline_counts(labels: np.ndarray, depth: np.ndarray, plane: np.ndarray, ids: np.ndarray, boxes: np.ndarray,
                   margin: float, cut_by_other: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per label ``ids`` (k,) with its bounding box ``boxes`` (k, 4: first and last row, first
    and last column): its free and total outline pixel pairs (k,) int64 each, by the rule of
    :func:`occlusion_cli.track.observe.view_completeness`."""
    lab, dep, pl = _view_images(labels, depth, plane)
    h, w = labels.shape
    ids = _arr(ids, np.int64, (len(ids),), "ids")
    bx = _arr(boxes, np.int64, (len(ids), 4), "boxes")
    if len(bx) and (bx[:, 0].min() < 0 or bx[:, 1].max() >= h or bx[:, 2].min() < 0 or bx[:, 3].max() >= w):
        raise ValueError("boxes must lie inside the image")
    free, total = np.empty(len(ids), dtype=np.int64), np.empty(len(ids), dtype=np.int64)
    _library().occ_outline_counts(_ptr(lab), h, w, _ptr(dep), _ptr(pl), _ptr(ids), _ptr(bx), len(ids),
                                  float(margin), int(cut_by_other), _ptr(free), _ptr(total))
    return free, total


def gap_lines(labels: np.ndarray, depth: np.ndarray, plane: np.ndarray, pairs: np.ndarray, boxes: np.ndarray,
              thresholds: np.ndarray, by_columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For k requests at once (label pairs ``pairs`` (k, 2), their boxes ``boxes`` (k, 8: the
    first label's box, then the second's), ``thresholds`` (k,), ``by_columns`` (k,) bool): the
    rows (columns, ``by_columns``) with a gap between the two labels, and how many gaps are at
    least half occluded (not floor, nearer than the threshold): the rule of
    :func:`occlusion_cli.track.observe._gap_occluded`, read in the labels' boxes. Returns the
    lines and the covered gaps, (k,) int64 each."""
    lab, dep, pl = _view_images(labels, depth, plane)
    h, w = labels.shape
    k = len(pairs)
    pr = _arr(pairs, np.int64, (k, 2), "pairs")
    bx = _arr(boxes, np.int64, (k, 8), "boxes")
    th = _arr(thresholds, np.float64, (k,), "thresholds")
    cols = _arr(by_columns, np.int64, (k,), "by_columns")
    if k and (bx[:, 0::4].min() < 0 or bx[:, 1::4].max() >= h or bx[:, 2::4].min() < 0 or bx[:, 3::4].max() >= w):
        raise ValueError("boxes must lie inside the image")
    lines, covered = np.zeros(k, dtype=np.int64), np.zeros(k, dtype=np.int64)
    _library().occ_gap_lines_many(_ptr(lab), h, w, _ptr(dep), _ptr(pl), k, _ptr(pr), _ptr(bx), _ptr(th), _ptr(cols),
                                  _ptr(lines), _ptr(covered))
    return lines, covered


def take_flagged(candidates: np.ndarray, flags: np.ndarray, need: int) -> np.ndarray:
    """``candidates[flags[candidates] != 0][:need]`` (int64 indices into the uint8 or bool
    ``flags``), without the mask and the copy: one pass that stops when ``need`` are found."""
    c = _arr(candidates, np.int64, (len(candidates),), "candidates")
    f = _arr(flags, np.uint8, (len(flags),), "flags")
    out = np.empty(max(min(int(need), len(c)), 0), dtype=np.int64)
    k = _library().occ_take_flagged(_ptr(c), len(c), _ptr(f), len(f), len(out), _ptr(out))
    if k < 0:
        raise ValueError("candidates must index flags")
    return out[:k]


def cell_keys(points: np.ndarray, cell_m: float, offset: int, stride: int) -> np.ndarray | None:
    """The sorted unique ground-plane cell keys of ``points`` (n, 2 or more; x, y first):
    ``np.unique((floor(x / cell_m) + offset) * stride + floor(y / cell_m) + offset)`` with
    numpy's float64 division, floor and int64 cast; None where numpy must answer (a coordinate
    not finite, or a cell index outside 0 .. stride - 1 after the offset)."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"points must have shape (n, 2 or more), got {pts.shape}")
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    keys = np.empty(len(pts), dtype=np.int64)
    m = _library().occ_cell_keys(_ptr(pts), len(pts), pts.shape[1], float(cell_m), int(offset), int(stride), _ptr(keys))
    return None if m < 0 else keys[:m]


def order_labels(components: np.ndarray, min_size: int, max_size: int | None) -> np.ndarray | None:
    """``components`` (n,) int64 ids (negative = none) renumbered by size, largest first, ties
    by the smallest point index, sizes outside [min_size, max_size] as -1: int32 (n,), as
    ``segment.labels.order_labels`` numbers them; None when the ids are too large for its
    tables (the caller sorts them instead)."""
    comp = _arr(components, np.int64, (len(components),), "components")
    out = np.empty(len(comp), dtype=np.int32)
    # the kernel reads a negative max_size as no limit; a negative limit keeps no size (>= 1)
    limit = -1 if max_size is None else max(int(max_size), 0)
    kept = _library().occ_order_labels(_ptr(comp), len(comp), int(min_size), limit, _ptr(out))
    if kept == -1:
        raise MemoryError("order_labels: no memory for its tables")
    return None if kept == -2 else out


def label_index(labels: np.ndarray, depth: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per label 0..k-1 of the (h, w) image ``labels`` (other values: none), in one pass: the
    pixels' flat indices in raster order, label after label (``pixels``, with ``starts`` (k + 1)
    offsets into it), the bounding boxes (k, 4: first and last row, first and last column; -1
    for a label without pixels) and the median of ``depth`` (h, w) at each label's pixels (what
    ``np.median`` gives; NaN when one is NaN or the label has none)."""
    if labels.ndim != 2 or depth.shape != labels.shape:
        raise ValueError(f"labels and depth must be (h, w) images of one shape, got {labels.shape}, {depth.shape}")
    h, w = labels.shape
    lab = _arr(labels.reshape(-1), np.int32, (h * w,), "labels")
    dep = _arr(depth.reshape(-1), np.float64, (h * w,), "depth")
    k = int(k)
    starts, boxes = np.empty(k + 1, dtype=np.int64), np.empty((k, 4), dtype=np.int64)
    pixels, medians = np.empty(h * w, dtype=np.int64), np.empty(k)
    m = _library().occ_label_index(_ptr(lab), h, w, k, _ptr(dep), _ptr(starts), _ptr(boxes), _ptr(pixels),
                                   _ptr(medians))
    if m < 0:
        raise MemoryError("label_index: no memory for its scratch buffers")
    return starts, boxes, pixels[:m], medians


def label_stats(
    points: np.ndarray, labels: np.ndarray, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per label 0..L-1 of ``labels`` (n,) (negative = none): point count (L,) int64, coordinate
    sums (L, 3), minima (L, 3) and maxima (L, 3) of ``points`` (n, 3)."""
    pts, suffix = _points(points)
    lab = _arr(labels, np.int32, (len(pts),), "labels")
    count = np.empty(n_labels, dtype=np.int64)
    sums, lo, hi = np.empty((n_labels, 3)), np.empty((n_labels, 3)), np.empty((n_labels, 3))
    getattr(_library(), f"occ_label_stats_{suffix}")(
        _ptr(pts), len(pts), _ptr(lab), int(n_labels), _ptr(count), _ptr(sums), _ptr(lo), _ptr(hi)
    )
    return count, sums, lo, hi


def grid_components(
    xyz: np.ndarray, mask: np.ndarray, fx: float, fy: float, tolerance_m: float, max_gap_px: int,
    window_px: int = 1,
) -> np.ndarray:
    """Components of the grid-restricted strict-tolerance graph (see native.c): links to
    every pixel within ``window_px`` and along the 8 rays up to the tolerance's footprint.

    ``xyz`` (h, w, 3) metres, finite where ``mask`` (h, w) is set. Returns (h, w) int64 ids
    0..K-1 (numbered by first pixel), -1 outside the mask.
    """
    h, w = np.shape(mask)
    pts = _arr(xyz, np.float64, (h, w, 3), "xyz")
    m = _arr(mask, np.uint8, (h, w), "mask")
    comp = np.empty((h, w), dtype=np.int64)
    k = _library().occ_grid_components(
        _ptr(pts), h, w, _ptr(m), float(fx), float(fy), float(tolerance_m), int(max_gap_px),
        int(window_px), _ptr(comp)
    )
    if k < 0:
        raise MemoryError("grid components: out of memory")
    return comp


def plane_counts(points: np.ndarray, planes: np.ndarray, distance_m: float) -> np.ndarray:
    """(k,) int64: points (m, 3) strictly closer than ``distance_m`` to each plane (k, 4)."""
    pts = _arr(points, np.float64, (len(points), 3), "points")
    pl = _arr(planes, np.float64, (len(planes), 4), "planes")
    counts = np.empty(len(pl), dtype=np.int64)
    _library().occ_plane_counts(_ptr(pts), len(pts), _ptr(pl), len(pl), float(distance_m), _ptr(counts))
    return counts


def lean_block(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, distance_m: float) -> tuple[int, np.ndarray]:
    """One block of hypotheses of the lean RANSAC on ``points`` (m, 3), m >= 3: the draws ``a``
    (0..m-1), ``b`` (0..m-2), ``c`` (0..m-3) (n each; not modified) made distinct triples, the
    planes through them, and of those not degenerate the first that holds the most points
    strictly within ``distance_m``: (its count, its plane (4,)), or (-1, NaNs) when none is
    valid. The same plane, bit for bit, as the numpy block it replaces (tests/segment)."""
    pts = _arr(points, np.float64, (len(points), 3), "points")
    if len(pts) < 3:
        raise ValueError(f"a plane hypothesis needs 3 points, got {len(pts)}")
    n = len(a)
    # copies: the kernel makes the triples distinct in place
    draws = [np.array(v, dtype=np.int64, copy=True).reshape(-1) for v in (a, b, c)]
    if any(len(v) != n for v in draws):
        raise ValueError("hypothesis draws a, b, c must have the same length")
    best = np.full(4, np.nan)
    count = _library().occ_lean_block(_ptr(pts), len(pts), *(_ptr(v) for v in draws), n, float(distance_m), _ptr(best))
    if count == -2:
        raise MemoryError("lean RANSAC block: out of memory")
    if count == -3:
        raise ValueError("hypothesis draws out of range")
    return int(count), best


def plane_inliers(
    points: np.ndarray, plane: np.ndarray, distance_m: float, inliers: np.ndarray, shift: np.ndarray,
    mask: np.ndarray | None = None, moments: bool = True,
) -> tuple[int, np.ndarray]:
    """Update ``inliers`` (m,) uint8 in place to the points strictly within ``distance_m`` of
    ``plane`` (4,) (only points where ``mask`` (m,) uint8 is set, when given); return (number
    of flags changed, moments (10,) of the inliers about ``shift``: count, sums of x y z, sums
    of xx xy xz yy yz zz; empty when ``moments`` is False). ``points`` must already be C-contiguous float64 or float32 (m, 3)
    (it is passed many times per frame, so it is not copied; float32 is read as double, so a
    float32 frame and its float64 copy give the same result); rows outside ``mask`` may be NaN."""
    if points.dtype not in (np.float64, np.float32) or not points.flags.c_contiguous or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError("points must be a C-contiguous float64 or float32 (m, 3) array")
    if inliers.dtype != np.uint8 or not inliers.flags.c_contiguous or inliers.shape != (len(points),):
        raise ValueError("inliers must be a C-contiguous uint8 (m,) array")
    if mask is not None and (mask.dtype != np.uint8 or not mask.flags.c_contiguous or mask.shape != (len(points),)):
        raise ValueError("mask must be a C-contiguous uint8 (m,) array")
    pl = _arr(plane, np.float64, (4,), "plane")
    sh = _arr(shift, np.float64, (3,), "shift")
    mom = np.empty(10 if moments else 0)
    kernel = _library().occ_plane_inliers_f32 if points.dtype == np.float32 else _library().occ_plane_inliers_f64
    changed = kernel(
        _ptr(points), len(points), None if mask is None else _ptr(mask), _ptr(pl), float(distance_m),
        _ptr(sh), _ptr(inliers), _ptr(mom) if moments else None,
    )
    return int(changed), mom


def plane_sides(points: np.ndarray, plane: np.ndarray, near_m: float, distance_m: float) -> tuple[int, int, int]:
    """The support rule's counts for ``plane`` (4,) over ``points`` (m, 3) float64, in one
    pass: (|h| < ``near_m``, |h| >= ``distance_m``, h <= -``distance_m``), h the height of
    :func:`occlusion_cli.segment.support.heights` (the same arithmetic); NaN rows in none."""
    pts = _arr(points, np.float64, (len(points), 3), "points")
    pl = _arr(plane, np.float64, (4,), "plane")
    out = np.empty(3, dtype=np.int64)
    _library().occ_plane_sides(_ptr(pts), len(pts), _ptr(pl), float(near_m), float(distance_m), _ptr(out))
    near, off, beneath = out.tolist()
    return near, off, beneath


def label_scatter(
    features: np.ndarray, labels: np.ndarray, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-label count (L,), mean (L, d) and scatter matrix (L, d, d) of feature rows
    (n, d) with labels (n,) in -1..L-1 (negative: no label); rows with a non-finite entry are
    left out."""
    feats = np.ascontiguousarray(features, dtype=np.float64)
    if feats.ndim != 2 or feats.shape[1] > 64:
        raise ValueError(f"features must have shape (n, d <= 64), got {feats.shape}")
    n, d = feats.shape
    lab = _arr(labels, np.int64, (n,), "labels")
    count = np.empty(n_labels, dtype=np.int64)
    mean = np.empty((n_labels, d))
    scatter = np.empty((n_labels, d, d))
    _library().occ_label_scatter(_ptr(feats), n, d, _ptr(lab), int(n_labels), _ptr(count), _ptr(mean), _ptr(scatter))
    return count, mean, scatter


def plane_refit_sums(
    points: np.ndarray, plane: np.ndarray, margin: np.ndarray
) -> tuple[int, np.ndarray, np.ndarray]:
    """The points (m, 3) float64 within ``margin`` (m,) of ``plane`` (4,) (strictly): their
    number, centroid (3,) and scatter matrix about it (3, 3) (NaN centroid for none)."""
    pts = _arr(points, np.float64, (len(points), 3), "points")
    mg = _arr(margin, np.float64, (len(pts),), "margin")
    pl = _arr(plane, np.float64, (4,), "plane")
    centroid, scatter = np.empty(3), np.empty((3, 3))
    count = _library().occ_plane_refit_sums(_ptr(pts), len(pts), _ptr(pl), _ptr(mg), _ptr(centroid), _ptr(scatter))
    if count < 0:
        raise MemoryError("plane refit: out of memory")
    return int(count), centroid, scatter


def support_removed(
    points: np.ndarray, plane: np.ndarray, distance_m: float, sigmas: float, noise: tuple[float, ...],
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """bool (n,): the points (n, 3) (float32 or float64, read in place) that go with the support
    ``plane`` (4,): beneath it, or above it by less than min(``distance_m``, ``sigmas`` x the
    depth noise at max(z, 0)); ``noise`` = (a, b, z0, step, divisor) of
    :func:`occlusion_cli.xtion.depth_sigma_m`. The height is computed in float32 and the margin
    in the points' type, as the numpy code of segment/support.py does. Only points where
    ``mask`` (n,) bool is set can be removed (the others may be NaN)."""
    pts, suffix = _points(points)
    flags = None if mask is None else _arr(mask, np.uint8, (len(pts),), "mask")
    pl = _arr(plane, np.float64, (4,), "plane")
    nz = _arr(np.asarray(noise, dtype=np.float64), np.float64, (5,), "noise")
    out = np.empty(len(pts), dtype=np.uint8)
    getattr(_library(), f"occ_support_removed_{suffix}")(
        _ptr(pts), len(pts), None if flags is None else _ptr(flags), _ptr(pl), float(distance_m), float(sigmas),
        _ptr(nz), _ptr(out),
    )
    return out.view(bool)


def segment_moments(
    points: np.ndarray, colors: np.ndarray | None, normals: np.ndarray | None, index: np.ndarray,
    labels: np.ndarray, n_labels: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`label_scatter` of the features [x y z (r g b) (nx ny nz)] of the points ``index``
    (k,) of a cloud, read in place: ``points`` (N, 3) float32 or float64, ``colors`` (N, 3)
    uint8 or None, ``normals`` (k, 3) (one row per indexed point) or None, ``labels`` (k,) in
    -1..L-1. Rows with a non-finite feature are left out. Returns count (L,), mean (L, d),
    scatter (L, d, d) (equal to :func:`label_scatter` of the gathered features) and the largest
    |x|, |y|, |z| per label (L, 3), 0 for a label with no row."""
    pts, suffix = _points(points)
    n = len(pts)
    idx = _arr(index, np.int64, (len(index),), "index")
    k = len(idx)
    if k and (idx.min() < 0 or idx.max() >= n):
        raise ValueError("index must hold point indices 0..N-1")
    lab = _arr(labels, np.int64, (k,), "labels")
    rgb = None if colors is None else _arr(colors, np.uint8, (n, 3), "colors")
    nrm = None if normals is None else _arr(normals, np.float64, (k, 3), "normals")
    d = 3 + (3 if rgb is not None else 0) + (3 if nrm is not None else 0)
    count = np.empty(n_labels, dtype=np.int64)
    mean, scatter = np.empty((n_labels, d)), np.empty((n_labels, d, d))
    max_abs = np.empty((n_labels, 3))
    getattr(_library(), f"occ_segment_moments_{suffix}")(
        _ptr(pts), None if rgb is None else _ptr(rgb), None if nrm is None else _ptr(nrm), _ptr(idx), k,
        _ptr(lab), int(n_labels), _ptr(count), _ptr(mean), _ptr(scatter), _ptr(max_abs),
    )
    return count, mean, scatter, max_abs


# Layout of the configuration array of the crease kernels (crease.c's CF_* enum).
CREASE_CONFIG = (
    "f_px", "chord_m", "seed_sigmas", "tan_slant", "step_noise", "chord_sigmas", "min_chord_px",
    "max_chord_px", "max_grow_rounds", "min_size", "noise_a_m", "noise_b_per_m", "noise_z0_m",
    "disparity_step_px", "native_fx_baseline",
)


_workspaces = threading.local()


def _workspace(n_bytes: int) -> np.ndarray:
    """This thread's scratch buffer of at least ``n_bytes`` for the crease kernel (kept between
    calls: allocating fresh pages for every frame cost more than the kernel's work; the kernel
    initialises what it reads)."""
    buf: np.ndarray | None = getattr(_workspaces, "crease", None)
    if buf is None or len(buf) < n_bytes:
        buf = np.zeros(n_bytes, dtype=np.uint8)
        _workspaces.crease = buf
    return buf


def crease_regions(
    points: np.ndarray, kept: np.ndarray, shape: tuple[int, int], config: dict[str, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-4 of the crease method and its border statistics (crease.c; the numpy
    reference is :func:`occlusion_cli.segment.crease.crease_regions`).

    ``points`` (h * w, 3) float32 or float64 metres (read as stored: only the depths, exact in
    double either way), ``kept`` (h * w,) bool, ``config`` every name of
    :data:`CREASE_CONFIG`. Returns ``label`` int64 (h * w,) (-1 outside the kept pixels),
    ``pairs`` int64 (P, 2) (a < b, ascending) and ``medians`` float32 (P,).
    """
    h, w = shape
    if points.dtype not in (np.float32, np.float64) or not points.flags.c_contiguous or points.shape != (h * w, 3):
        raise ValueError(f"points must be a C-contiguous float32 or float64 ({h * w}, 3) array")
    keep = _arr(kept, np.uint8, (h * w,), "kept")
    cfg = np.array([float(config[name]) for name in CREASE_CONFIG])
    if not 1 <= config["min_chord_px"] <= config["max_chord_px"] <= 64:
        raise ValueError("chord lengths must lie within 1..64 pixels")
    label = np.empty(h * w, dtype=np.int64)
    cap = 2 * int(np.count_nonzero(keep)) + 1
    pairs = np.empty((cap, 2), dtype=np.int64)
    medians = np.empty(cap, dtype=np.float32)
    n_pairs = ctypes.c_int64(0)
    lib = _library()
    ws = _workspace(lib.occ_crease_workspace_bytes(h, w))
    n_regions = lib.occ_crease_regions(
        _ptr(points), int(points.dtype == np.float32), h, w, _ptr(keep), _ptr(cfg), _ptr(ws), len(ws), _ptr(label), _ptr(pairs),
        _ptr(medians), cap, ctypes.addressof(n_pairs),
    )
    if n_regions < 0:
        raise MemoryError("crease regions: out of memory")
    k = n_pairs.value
    return label, pairs[:k].copy(), medians[:k].copy()


def crease_merge(label: np.ndarray, pairs: np.ndarray, medians: np.ndarray, merge_sigmas: float) -> np.ndarray:
    """Join the regions of every pair whose border median is below ``merge_sigmas`` (the numpy
    reference is :func:`occlusion_cli.segment.crease.merge_regions`). ``label`` int64 (N,) (-1 =
    none), ``pairs`` (P, 2), ``medians`` (P,). Returns int64 (N,) segment ids numbered by their
    smallest region, -1 kept."""
    lab = np.ascontiguousarray(label, dtype=np.int64)
    pr = _arr(pairs, np.int64, (len(pairs), 2), "pairs")
    md = _arr(medians, np.float32, (len(pr),), "medians")
    n_regions = int(lab.max()) + 1 if len(lab) and lab.max() >= 0 else 0
    out = np.empty(len(lab), dtype=np.int64)
    if _library().occ_crease_merge(_ptr(lab), len(lab), n_regions, _ptr(pr), _ptr(md), len(pr),
                                   float(merge_sigmas), _ptr(out)) < 0:
        raise MemoryError("crease merge: out of memory")
    return out


def squared_distances(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances (n, m) between the rows of ``x`` (n, d) and ``y`` (m, d),
    float64, each summed over the coordinates in order: scipy's ``cdist(x, y, "sqeuclidean")``
    bit for bit (the Python reference is :func:`occlusion_cli.learn.svm.squared_distances`)."""
    xx = np.ascontiguousarray(x, dtype=np.float64)
    yy = np.ascontiguousarray(y, dtype=np.float64)
    if xx.ndim != 2 or yy.ndim != 2 or xx.shape[1] != yy.shape[1]:
        raise ValueError(f"x and y must be (n, d) and (m, d), got {xx.shape} and {yy.shape}")
    out = np.empty((len(xx), len(yy)))
    if out.size:
        _library().occ_squared_distances(_ptr(xx), len(xx), _ptr(yy), len(yy), xx.shape[1], _ptr(out))
    return out


def pairwise_coupling(r: np.ndarray, n_classes: int) -> np.ndarray:
    """libsvm's multiclass probabilities from pairwise ones (see native.c; the Python
    reference is :func:`occlusion_cli.learn.svm.pairwise_coupling_reference`): ``r``
    (n, n_classes (n_classes - 1) / 2) float64, returns (n, n_classes)."""
    k = int(n_classes)
    if k < 2:
        raise ValueError("pairwise coupling needs at least 2 classes")
    rr = _arr(r, np.float64, (len(r), k * (k - 1) // 2), "r")
    out = np.empty((len(rr), k))
    if _library().occ_pairwise_coupling(_ptr(rr), len(rr), k, _ptr(out)) < 0:
        raise MemoryError("pairwise coupling: out of memory")
    return out


def columns_xyz_rgb(x: np.ndarray, y: np.ndarray, z: np.ndarray, bgra: np.ndarray | None
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """float32 columns x, y, z (n,) as (n, 3) float32 points, bit for bit, and with ``bgra``
    ((n, 4) uint8, a PCD colour's bytes B, G, R, A) its (n, 3) R, G, B; one pass (native.c)."""
    n = len(x)
    cols = [_arr(c, np.float32, (n,), name) for c, name in ((x, "x"), (y, "y"), (z, "z"))]
    colour = None if bgra is None else _arr(bgra, np.uint8, (n, 4), "bgra")
    xyz = np.empty((n, 3), dtype=np.float32)
    rgb = None if colour is None else np.empty((n, 3), dtype=np.uint8)
    _library().occ_columns_xyz_rgb(_ptr(cols[0]), _ptr(cols[1]), _ptr(cols[2]),
                                   None if colour is None else _ptr(colour), n, _ptr(xyz),
                                   None if rgb is None else _ptr(rgb))
    return xyz, rgb


def gather_xyz_rgb(records: np.ndarray, x: int, y: int, z: int, rgb: int | None
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """From a C-contiguous structured array of little-endian records (a PointCloud2 blob): the
    float32 coordinates at byte offsets ``x, y, z`` as (n, 3) float32, bit for bit, and, with
    ``rgb`` (the offset of a packed little-endian 0xAARRGGBB colour), its (n, 3) uint8 R, G, B
    and (n,) uint8 alpha; one pass (see native.c)."""
    if not (isinstance(records, np.ndarray) and records.ndim == 1 and records.flags.c_contiguous):
        raise ValueError("records must be a C-contiguous 1-D structured array")
    n, step = len(records), records.dtype.itemsize
    for offset in (x, y, z):
        if not 0 <= offset <= step - 4:
            raise ValueError(f"coordinate offset {offset} outside a {step}-byte record")
    if rgb is not None and not 0 <= rgb <= step - 4:
        raise ValueError(f"colour offset {rgb} outside a {step}-byte record")
    xyz = np.empty((n, 3), dtype=np.float32)
    colors = None if rgb is None else np.empty((n, 3), dtype=np.uint8)
    alpha = None if rgb is None else np.empty(n, dtype=np.uint8)
    _library().occ_gather_xyz_rgb(
        records.ctypes.data, n, step, int(x), int(y), int(z), -1 if rgb is None else int(rgb), _ptr(xyz),
        None if colors is None else _ptr(colors), None if alpha is None else _ptr(alpha))
    return xyz, colors, alpha
