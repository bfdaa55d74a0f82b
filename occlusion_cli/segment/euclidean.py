"""Euclidean cluster extraction with exactly PCL's semantics, without storing all neighbour pairs.

Two points share a cluster iff a chain of points joins them in which each step is **strictly**
shorter than the tolerance (PCL's ``EuclideanClusterExtraction`` grows clusters with a radius
search, and PCL's radius searches keep a neighbour only when its squared distance is
``< radius**2``). Points exactly ``tolerance_m`` apart are therefore *not* neighbours. Clusters
with fewer than ``min_size`` or more than ``max_size`` points are dropped (label -1), and the
kept clusters are numbered 0, 1, ... by size, largest first (as PCL sorts them), ties broken
by the smallest point index in the cluster, so the labelling is deterministic.

Why not a neighbour list (``cKDTree.query_pairs``, Open3D's ``cluster_dbscan``)? On a Kinect
frame at 0.5-0.8 m with PCL's usual 5 cm tolerance each point has ~2,600 neighbours, i.e.
~50 million pairs for the 37k points of the milk scene (almost 1 GB as index arrays). Here the
connectivity is found on a grid instead, with the same exact answer:

1. Cells of side ``tolerance_m / sqrt(3)`` (shrunk by 1e-7 so floating point cannot break the
   bound): any two points of one cell are strictly closer than the tolerance, so a cell is
   connected and becomes one graph node.
2. Two cells can only be joined by a point pair when their indices differ by at most 2 on each
   axis. For each of those 62 offsets (half of the 124; the graph is undirected) the candidate
   cell pairs are found by a sorted-key lookup, then
   - rejected at once when the bounding boxes of the two cells' *points* are >= tolerance apart;
   - accepted at once when the two points that reach furthest towards each other (largest
     projection on the offset direction) or the nearest pair among a few axis-extreme points
     are strictly closer than the tolerance (they are real points, so this proves the edge);
3. the remaining pairs, whose two cells are not already connected through accepted edges, are
   decided exactly by a nearest-neighbour query between their points (boundary-near subsets).

Work and memory are O(number of points + number of occupied cells); the exact step touches
only the few cell pairs that the cheap tests cannot decide.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from occlusion_cli.errors import SegmentationError
from occlusion_cli.segment.labels import order_labels
from occlusion_cli.segment.methods import MethodInput

# Cell side = tolerance / sqrt(3) * (1 - _SHRINK): the shrink keeps the cell diagonal strictly
# below the tolerance despite rounding in the cell assignment.
_SHRINK = 1e-7
# Largest grid (cells per axis product) that fits an int64 key with room for offsets.
_MAX_CELLS = 2**60
# Cell-pair chunk for the vectorised accept test (bounds temporary memory to a few 10 MB).
_CHUNK = 200_000


# Sparse clouds (under 2 points per cell on average, none crowded) are faster through an
# explicit pair list, which is then small: at most ~124 cells x this many points per point.
_SPARSE_MAX_PER_CELL = 16


def _components_from_pairs(pts: np.ndarray, tol: float) -> np.ndarray:
    """Components from the explicit strict-tolerance pair list (for sparse clouds).

    ``cKDTree.query_pairs`` keeps pairs with distance <= r, so it is asked for a slightly
    larger radius and its pairs are filtered with the strict test ``d**2 < tol**2``.
    """
    pairs = cKDTree(pts).query_pairs(tol * (1.0 + 1e-9), output_type="ndarray")
    diff = pts[pairs[:, 0]] - pts[pairs[:, 1]]
    pairs = pairs[(diff * diff).sum(axis=1) < tol * tol]
    n = len(pts)
    graph = coo_matrix(
        (np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n)
    )
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _offsets() -> np.ndarray:
    """The 62 cell offsets (dx, dy, dz) in {-2..2}^3 that are lexicographically positive."""
    rows = [o for o in itertools.product(range(-2, 3), repeat=3) if o > (0, 0, 0)]
    return np.array(rows, dtype=np.int64)


class _UnionFind:
    """Union-find over component ids (path halving), for the few exact decisions."""

    def __init__(self, n: int) -> None:
        self.parent = list(range(n))

    def find(self, a: int) -> int:
        parent = self.parent
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _validate(
    points: np.ndarray, tolerance_m: float, min_size: int, max_size: int | None
) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise SegmentationError(f"points must have shape (M, 3), got {pts.shape}")
    if pts.dtype.kind not in "fiu":
        raise SegmentationError(f"points must be numeric, got dtype {pts.dtype}")
    pts = pts.astype(np.float64, copy=False)
    if not np.all(np.isfinite(pts)):
        raise SegmentationError("points contain NaN or infinite coordinates; drop them first")
    if not (
        isinstance(tolerance_m, (int, float, np.floating, np.integer))
        and math.isfinite(tolerance_m)
        and tolerance_m > 0
    ):
        raise SegmentationError(
            f"tolerance_m must be a positive finite number, got {tolerance_m!r}"
        )
    if min_size < 1:
        raise SegmentationError(f"min_size must be >= 1, got {min_size}")
    if max_size is not None and max_size < min_size:
        raise SegmentationError(f"max_size ({max_size}) is smaller than min_size ({min_size})")
    return pts


def _components_across_gaps(pts: np.ndarray, tol: float) -> np.ndarray:
    """connected_cells for a cloud too large for one grid: split along the first axis with a
    gap >= ``tol`` between consecutive sorted coordinates (points on either side are at least
    ``tol`` apart, so never joined) and cluster each part on its own grid."""
    for axis in range(3):
        order = np.argsort(pts[:, axis], kind="stable")
        cuts = np.flatnonzero(np.diff(pts[order, axis]) >= tol) + 1
        if not len(cuts):
            continue
        labels = np.empty(len(pts), dtype=np.int64)
        next_id = 0
        for part in np.split(order, cuts):
            ids = connected_cells(pts[part], tol)
            labels[part] = ids + next_id
            next_id += int(ids.max()) + 1
        return labels
    raise SegmentationError(
        f"cloud extent {np.ptp(pts, axis=0).max():.3g} m is too large for tolerance {tol} m"
    )


def connected_cells(points: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Component id of every point under strict-tolerance chaining (unordered, unfiltered).

    ``points``: ndarray (M, 3), finite, metres. Returns int64 (M,) ids in 0..K-1; points with
    equal ids are joined by a chain of steps each strictly shorter than ``tolerance_m``.
    """
    pts = _validate(points, tolerance_m, 1, None)
    m = len(pts)
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    tol = float(tolerance_m)
    tol2 = tol * tol
    side = tol / math.sqrt(3.0) * (1.0 - _SHRINK)
    origin = pts.min(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        span = (pts.max(axis=0) - origin) / side
        cells = float(np.prod(span + 5.0))
    if not math.isfinite(cells) or cells > _MAX_CELLS:
        # Far outliers (x = 1e30) would overflow the int64 cell keys: split the cloud where it
        # has gaps of at least the tolerance (nothing connects across them) and cluster each part.
        return _components_across_gaps(pts, tol)
    coords = np.floor((pts - origin) / side).astype(np.int64)
    # Room for offsets of +-2 on every axis: shift by 2 and size each axis + 4.
    coords += 2
    dims = coords.max(axis=0) + 3
    if float(dims[0]) * float(dims[1]) * float(dims[2]) > _MAX_CELLS:
        raise SegmentationError(
            f"cloud extent {np.ptp(pts, axis=0).max():.3g} m is too large for tolerance {tol} m"
        )
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    keys = coords @ strides

    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    cell_keys = sorted_keys[starts]
    n_cells = len(cell_keys)
    cell_of_sorted = np.repeat(np.arange(n_cells), np.diff(np.r_[starts, m]))
    cell_of_point = np.empty(m, dtype=np.int64)
    cell_of_point[order] = cell_of_sorted
    spts = pts[order]
    bb_min = np.minimum.reduceat(spts, starts, axis=0)
    bb_max = np.maximum.reduceat(spts, starts, axis=0)
    counts = np.diff(np.r_[starts, m])
    if m < 2 * n_cells and counts.max() <= _SPARSE_MAX_PER_CELL:
        return _components_from_pairs(pts, tol)

    # Axis-extreme points of each cell (argmin/argmax of x, y, z): (n_cells, 6, 3).
    extremes = np.empty((n_cells, 6, 3))
    for axis in range(3):
        for k, reduce in enumerate((np.minimum, np.maximum)):
            value = reduce.reduceat(spts[:, axis], starts)
            extremes[:, 2 * axis + k] = spts[
                _first_hit(spts[:, axis] == value[cell_of_sorted], cell_of_sorted)
            ]

    edges_a: list[np.ndarray] = []
    edges_b: list[np.ndarray] = []
    pending_a: list[np.ndarray] = []
    pending_b: list[np.ndarray] = []
    for offset in _offsets():
        nb_keys = cell_keys + offset @ strides
        pos = np.searchsorted(cell_keys, nb_keys)
        pos[pos >= n_cells] = n_cells - 1
        ok = cell_keys[pos] == nb_keys
        a = np.flatnonzero(ok)
        if len(a) == 0:
            continue
        b = pos[ok]
        # Exact reject: the gap between the point bounding boxes bounds every pair distance.
        gap = np.maximum(0.0, np.maximum(bb_min[b] - bb_max[a], bb_min[a] - bb_max[b]))
        near = (gap * gap).sum(axis=1) < tol2 * (1.0 + 1e-9)
        a, b = a[near], b[near]
        if len(a) == 0:
            continue
        # Points of a reaching furthest towards b and of b towards a along the offset.
        direction = offset / np.linalg.norm(offset)
        far_idx = _directional_extreme(spts, starts, counts, a, direction, largest=True)
        near_idx = _directional_extreme(spts, starts, counts, b, direction, largest=False)
        for lo in range(0, len(a), _CHUNK):
            ca, cb = a[lo : lo + _CHUNK], b[lo : lo + _CHUNK]
            d = spts[far_idx[lo : lo + _CHUNK]] - spts[near_idx[lo : lo + _CHUNK]]
            accept = (d * d).sum(axis=1) < tol2
            rest = ~accept
            if rest.any():
                ra, rb = ca[rest], cb[rest]
                diff = extremes[ra][:, :, None, :] - extremes[rb][:, None, :, :]
                d2 = (diff * diff).sum(axis=3).reshape(len(ra), -1).min(axis=1)
                accept[np.flatnonzero(rest)[d2 < tol2]] = True
            edges_a.append(ca[accept])
            edges_b.append(cb[accept])
            # Two single-point cells were decided exactly by the tests above.
            undecided = ~accept & ~((counts[ca] == 1) & (counts[cb] == 1))
            pending_a.append(ca[undecided])
            pending_b.append(cb[undecided])

    ea = np.concatenate(edges_a) if edges_a else np.zeros(0, dtype=np.int64)
    eb = np.concatenate(edges_b) if edges_b else np.zeros(0, dtype=np.int64)
    graph = coo_matrix((np.ones(len(ea), dtype=np.int8), (ea, eb)), shape=(n_cells, n_cells))
    _, comp = connected_components(graph, directed=False)

    pa = np.concatenate(pending_a) if pending_a else np.zeros(0, dtype=np.int64)
    pb = np.concatenate(pending_b) if pending_b else np.zeros(0, dtype=np.int64)
    todo = comp[pa] != comp[pb]
    pa, pb = pa[todo], pb[todo]
    if len(pa):
        # Cheapest first: small exact tests may connect components and make big ones moot.
        cost = counts[pa] * counts[pb]
        sequence = np.argsort(cost, kind="stable")
        uf = _UnionFind(int(comp.max()) + 1)
        for i in sequence:
            ca, cb = int(pa[i]), int(pb[i])
            ra, rb = uf.find(int(comp[ca])), uf.find(int(comp[cb]))
            if ra == rb:
                continue
            if _cells_touch(spts, starts, counts, bb_min, bb_max, ca, cb, tol, tol2):
                uf.union(ra, rb)
        roots = np.array([uf.find(c) for c in range(len(uf.parent))], dtype=np.int64)
        comp = roots[comp]
    _, comp = np.unique(comp, return_inverse=True)
    return comp[cell_of_point].astype(np.int64)


def _directional_extreme(
    spts: np.ndarray,
    starts: np.ndarray,
    counts: np.ndarray,
    cells: np.ndarray,
    direction: np.ndarray,
    *,
    largest: bool,
) -> np.ndarray:
    """For each of ``cells`` (may repeat), the sorted-point index of its point with the largest
    (smallest) projection on ``direction``; only the points of multi-point cells are visited."""
    out = starts[cells].copy()
    multi = np.flatnonzero(counts[cells] > 1)
    if len(multi) == 0:
        return out
    uniq, inverse = np.unique(cells[multi], return_inverse=True)
    lengths = counts[uniq]
    seg_starts = np.r_[0, np.cumsum(lengths)[:-1]]
    # Indices of all points of the cells in ``uniq``, cell after cell.
    gather = np.repeat(starts[uniq] - seg_starts, lengths) + np.arange(int(lengths.sum()))
    proj = spts[gather] @ direction
    reduce = np.maximum if largest else np.minimum
    best = reduce.reduceat(proj, seg_starts)
    seg_of = np.repeat(np.arange(len(uniq)), lengths)
    first = _first_hit(proj == best[seg_of], seg_of)
    out[multi] = gather[first][inverse.ravel()]
    return out


def _first_hit(hit: np.ndarray, cell_of_sorted: np.ndarray) -> np.ndarray:
    """Per cell, the first sorted-point index where ``hit`` is true (every cell has one)."""
    where = np.flatnonzero(hit)
    cells = cell_of_sorted[where]
    return where[np.r_[True, cells[1:] != cells[:-1]]]


def _cells_touch(
    spts: np.ndarray,
    starts: np.ndarray,
    counts: np.ndarray,
    bb_min: np.ndarray,
    bb_max: np.ndarray,
    ca: int,
    cb: int,
    tol: float,
    tol2: float,
) -> bool:
    """Exactly: is some point of cell ``ca`` strictly closer than ``tol`` to one of ``cb``?"""
    pa = spts[starts[ca] : starts[ca] + counts[ca]]
    pb = spts[starts[cb] : starts[cb] + counts[cb]]
    # Only points within tol of the other cell's box can take part (conservative margin).
    margin = tol * (1.0 + 1e-9)
    pa = pa[np.all((pa > bb_min[cb] - margin) & (pa < bb_max[cb] + margin), axis=1)]
    pb = pb[np.all((pb > bb_min[ca] - margin) & (pb < bb_max[ca] + margin), axis=1)]
    if len(pa) == 0 or len(pb) == 0:
        return False
    if len(pa) * len(pb) <= 250_000:
        diff = pa[:, None, :] - pb[None, :, :]
        return bool(((diff * diff).sum(axis=2) < tol2).any())
    if len(pa) < len(pb):
        pa, pb = pb, pa
    tree = cKDTree(pa)
    dist, idx = tree.query(pb, k=1, distance_upper_bound=margin)
    close = np.isfinite(dist)
    if not close.any():
        return False
    # Re-check with the same squared-distance arithmetic as everywhere else.
    diff = pa[idx[close]] - pb[close]
    if bool(((diff * diff).sum(axis=1) < tol2).any()):
        return True
    # The tree's nearest may differ from ours only at the exact boundary: check all within it.
    for j, cand in zip(
        np.flatnonzero(close), tree.query_ball_point(pb[close], margin), strict=True
    ):
        if cand:
            diff = pa[cand] - pb[j]
            if bool(((diff * diff).sum(axis=1) < tol2).any()):
                return True
    return False


def euclidean_clusters(
    points: np.ndarray,
    tolerance_m: float,
    min_size: int = 1,
    max_size: int | None = None,
) -> np.ndarray:
    """Euclidean clusters of ``points`` with PCL's semantics (see the module doc).

    Parameters
    ----------
    points : ndarray, shape (M, 3)
        Finite coordinates in metres (NaN raises :class:`SegmentationError`).
    tolerance_m : float
        Two points are neighbours iff their distance is strictly less than this.
    min_size, max_size : int
        Clusters with fewer than ``min_size`` or more than ``max_size`` points get label -1
        (``max_size=None``: no upper limit).

    Returns
    -------
    ndarray, shape (M,), int32
        Cluster id per point: 0 for the largest kept cluster, 1 for the next, ... (ties by the
        smallest point index), -1 for points in dropped clusters.
    """
    _validate(points, tolerance_m, min_size, max_size)
    return order_labels(connected_cells(points, float(tolerance_m)), min_size, max_size)


def segment_euclidean(inp: MethodInput) -> np.ndarray:
    """The ``euclidean`` segmentation method (see :mod:`occlusion_cli.segment.methods`):
    connected components of the kept points under ``params.tolerance_m`` (PCL's semantics).
    Returns int64 (M,) component ids, -1 outside ``inp.kept``."""
    out = np.full(len(inp.points), -1, dtype=np.int64)
    keep = np.flatnonzero(inp.kept)
    if len(keep):
        out[keep] = connected_cells(inp.points[keep], inp.params.tolerance_m)
    return out
