"""One frame's segments as world-frame observations, with what the frame says about each view.

:func:`observe_frame` takes a cloud and its segmentation (and, when classified, the class
probabilities of the described segments) and returns a :class:`FrameObservations`:

- every segment as an :class:`Observation` in the world frame (``cloud.world_pose``, z up; a
  cloud without one is turned so that its support plane is level, which is only right for a
  camera that does not move: :func:`level_frame`):
  centroid, a subsample of its points, its footprint as ground-plane cells (the unit the
  tracker associates by), its class probabilities, and where the sensor was;
- ``completeness`` of each view (organized clouds only): the share of the segment's outline in
  the image that is free, i.e. neither next to a nearer surface (something in front hides part
  of it) nor on the image border (the view cuts it). The floor (the removed support plane) is
  never an occluder: it is nearer than an object's foot in every view. A fully visible object
  scores 1; the paper's Fig. 10 shuttle, of which only the nose shows beside the shoe, scores low;
- ``occluded_pairs``: pairs of segments with a nearer surface between them in the image, across
  most of the rows (or columns) they share. Two segments of one track with an occluder between
  them are one object split by what stands in front of it (the tracker keeps them together);
  without one they are two objects that segmentation had merged before;
- ``view``: a pinhole model fitted to the organized cloud, which tells the tracker whether a
  track that was not seen is gone (the camera sees a surface beyond where it stood), or was
  out of view, behind something, or there but not segmented on its own.

Depth is the distance from the sensor (the norm of the cloud-frame points), so the tests work
in any cloud frame whose origin is the sensor.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.features.grid_normals import Intrinsics
    from occlusion_cli.segment.pipeline import Segmentation

# Two surfaces nearer than this along a ray are one surface (the clustering tolerance's scale).
DEPTH_MARGIN_M = 0.02
# Only segments this close (centroids, metres) are tested for an occluder between them.
PAIR_RADIUS_M = 0.6
# Points kept per observation (evenly spaced), for figures and nearest-point questions.
KEEP_POINTS = 600
_OFFSET = 1 << 20
_STRIDE = 1 << 21


def cell_keys(points_xy: np.ndarray, cell_m: float) -> np.ndarray:
    """Sorted unique int64 keys of the ground-plane cells (side ``cell_m``) holding points (N, 2+).
    One compiled pass when the kernels are built (the same keys: a bitmap of the footprint's
    box instead of a sort), else numpy."""
    from occlusion_cli import _kernels

    if _kernels.available():
        keys = _kernels.cell_keys(points_xy, cell_m, _OFFSET, _STRIDE)
        if keys is not None:
            return keys
    ij = np.floor(np.asarray(points_xy, dtype=np.float64)[:, :2] / cell_m).astype(np.int64) + _OFFSET
    return np.unique(ij[:, 0] * _STRIDE + ij[:, 1])


def cell_centres(keys: np.ndarray, cell_m: float) -> np.ndarray:
    """(K, 2) world x, y of the centres of cells ``keys`` (the inverse of :func:`cell_keys`)."""
    keys = np.asarray(keys, dtype=np.int64)
    ij = np.stack([keys // _STRIDE, keys % _STRIDE], axis=1) - _OFFSET
    return (ij + 0.5) * cell_m


def neighbour_keys(keys: np.ndarray, reach: int = 1) -> np.ndarray:
    """Keys of the cells within ``reach`` cells (Chebyshev) of ``keys``, ``keys`` included."""
    steps = np.array([di * _STRIDE + dj for di in range(-reach, reach + 1) for dj in range(-reach, reach + 1)],
                     dtype=np.int64)
    return np.unique((np.asarray(keys, dtype=np.int64)[:, None] + steps[None, :]).ravel())


@dataclasses.dataclass(eq=False)
class Observation:
    """One segment of one frame, in the world frame (metres).

    - ``frame``, ``stamp_ns``, ``segment_id``: where it comes from (the segmentation's label).
    - ``n_points``: the segment's points; ``points``: (M, 3) up to :data:`KEEP_POINTS` of them
      (a track's views older than its latest ten hold copies without them:
      :data:`~occlusion_cli.track.tracker.VIEW_POINTS_KEPT`).
    - ``centroid``: (3,) mean of all its points; ``cells``: (K,) ground-plane cell keys.
    - ``probabilities``: (k,) class probabilities (model order), None when not classified;
      ``label``: the predicted class name or None.
    - ``completeness``: 0-1 share of the outline that is free (NaN when unknown:
      unorganized clouds).
    - ``sensor``: (3,) the sensor's position when the frame was taken.
    """

    frame: int
    stamp_ns: int
    segment_id: int
    n_points: int
    centroid: np.ndarray
    points: np.ndarray
    cells: np.ndarray
    sensor: np.ndarray
    probabilities: np.ndarray | None = None
    label: str | None = None
    completeness: float = float("nan")

    @property
    def weight_completeness(self) -> float:
        """Completeness for weighting: an unknown one counts as complete (1)."""
        return 1.0 if not np.isfinite(self.completeness) else float(self.completeness)


@dataclasses.dataclass(frozen=True)
class FrameView:
    """What the camera of one frame could see: a pinhole model of an organized cloud.

    ``world_to_cloud`` (4, 4); ``fx, fy, cx, cy`` pixels; ``depth`` (H, W) distance from the
    sensor (NaN: no return); ``shape`` (H, W).
    """

    world_to_cloud: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    depth: np.ndarray

    def status(self, point_world: np.ndarray, radius_m: float) -> str:
        """What the frame shows where an object of ``radius_m`` around ``point_world`` would be:
        ``"outside"`` (behind the camera, out of the image, or no return there), ``"occluded"``
        (a surface nearer than the object), ``"present"`` (a surface at the object's place) or
        ``"absent"`` (a surface beyond it: the camera sees through where the object was)."""
        p = self.world_to_cloud[:3, :3] @ np.asarray(point_world, dtype=np.float64) + self.world_to_cloud[:3, 3]
        if p[2] <= 0:
            return "outside"
        h, w = self.depth.shape
        col = int(round(self.fx * p[0] / p[2] + self.cx))
        row = int(round(self.fy * p[1] / p[2] + self.cy))
        if not (0 <= row < h and 0 <= col < w):
            return "outside"
        window = sorted(v for v in self.depth[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2].ravel().tolist()
                        if math.isfinite(v))
        if len(window) == 0:
            return "outside"
        # np.median of the (at most 9) values: the middle one, or the mean of the middle two
        half = len(window) // 2
        surface = window[half] if len(window) % 2 else (window[half - 1] + window[half]) / 2
        distance = float(np.linalg.norm(p))
        if surface < distance - radius_m - DEPTH_MARGIN_M:
            return "occluded"
        if surface > distance + radius_m + DEPTH_MARGIN_M:
            return "absent"
        return "present"


@dataclasses.dataclass(eq=False)
class FrameObservations:
    """The observations of one frame (see the module doc)."""

    frame: int
    stamp_ns: int
    sensor: np.ndarray
    observations: list[Observation]
    occluded_pairs: frozenset[tuple[int, int]] = frozenset()
    view: FrameView | None = None
    depth: np.ndarray | None = None  # (H, W) distance from the sensor (NaN: no return); organized clouds only

    def occluder_between(self, a: int, b: int) -> bool:
        """True when segments ``a`` and ``b`` (segment ids) have a nearer surface between them."""
        return (min(a, b), max(a, b)) in self.occluded_pairs


def observe_frame(
    frame: int,
    cloud: PointCloud,
    segmentation: Segmentation,
    *,
    cell_m: float,
    ids: Sequence[int] | np.ndarray | None = None,
    probabilities: np.ndarray | None = None,
    labels: Sequence[str] | np.ndarray | None = None,
    to_world: np.ndarray | None = None,
) -> FrameObservations:
    """The :class:`FrameObservations` of ``cloud`` segmented as ``segmentation``.

    ``ids`` (n,), ``probabilities`` (n, k) and ``labels`` (n,): the classified segments (e.g.
    a :class:`~occlusion_cli.pipeline.FrameClassification`'s); segments not among ``ids`` are
    observed without a class. ``cell_m``: side of the ground-plane cells (metres).
    ``to_world`` (4, 4): world <- cloud frame, default ``cloud.world_pose`` (z up: the ground
    plane is world x, y), else the identity.
    """
    if to_world is None:
        to_world = cloud.world_pose if cloud.world_pose is not None else np.eye(4)
    sensor_cloud = np.asarray(cloud.sensor_pose, dtype=np.float64)[:3, 3]
    sensor = to_world[:3, :3] @ sensor_cloud + to_world[:3, 3]
    lab = np.asarray(segmentation.labels)
    row_of = {} if ids is None else {int(i): k for k, i in enumerate(np.asarray(ids).tolist())}
    depth_image = label_image = None
    boxes: dict[int, Box] = {}
    pixels_of: dict[int, np.ndarray] = {}
    medians: dict[int, float] | None = None
    if cloud.shape is not None:
        depth_image = sensor_distance(cloud.points, sensor_cloud).reshape(cloud.shape)
        label_image = lab.reshape(cloud.shape)
        boxes, pixels_of, medians = _label_index(label_image, depth_image, [c.id for c in segmentation.clusters])
    completeness = (_completeness(label_image, depth_image, segmentation.plane_mask.reshape(cloud.shape), boxes=boxes)
                    if label_image is not None and depth_image is not None else {})
    observations = []
    labeled = labeled_ids = None
    for info in segmentation.clusters:
        if info.id in pixels_of:  # an image's segment: its pixels in raster order
            index = pixels_of[info.id]
        elif info.id in boxes:  # the same pixels, found in its bounding box
            assert label_image is not None and cloud.shape is not None  # boxes come from the image
            r0, r1, c0, c1 = boxes[info.id]
            rows, cols = np.nonzero(label_image[r0:r1 + 1, c0:c1 + 1] == info.id)
            index = (rows + r0) * cloud.shape[1] + (cols + c0)
        elif info.id >= 0:
            if labeled is None:  # each segment's pixels are found among these only
                labeled = np.flatnonzero(lab >= 0)
                labeled_ids = lab[labeled]
            index = labeled[labeled_ids == info.id]
        else:
            index = np.flatnonzero(lab == info.id)
        # np.take: the same rows as fancy indexing, several times faster for (n, 3) rows
        pts = np.take(cloud.points, index, axis=0).astype(np.float64)
        if not np.isfinite(pts).all():  # segmentation labels finite points only; a caller's labels may not
            pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            continue
        world = pts @ to_world[:3, :3].T + to_world[:3, 3]
        keep = np.take(world, np.linspace(0, len(world) - 1, min(KEEP_POINTS, len(world))).astype(np.int64), axis=0)
        k = row_of.get(int(info.id))
        observations.append(Observation(
            frame=int(frame), stamp_ns=int(cloud.stamp_ns), segment_id=int(info.id), n_points=len(world),
            centroid=world.mean(axis=0), points=keep, cells=cell_keys(world, cell_m), sensor=sensor,
            probabilities=None if k is None or probabilities is None else np.asarray(probabilities[k], dtype=np.float64),
            label=None if k is None or labels is None else str(labels[k]),
            completeness=completeness.get(int(info.id), float("nan")),
        ))
    pairs: frozenset[tuple[int, int]] = frozenset()
    view = None
    if label_image is not None and depth_image is not None:
        pairs = _occluded_pairs(label_image, depth_image, segmentation.plane_mask.reshape(cloud.shape),
                                {o.segment_id: o.centroid for o in observations}, boxes=boxes, medians=medians)
        view = _fit_view(cloud, depth_image, to_world, segmentation.camera)
    return FrameObservations(int(frame), int(cloud.stamp_ns), sensor, observations, pairs, view, depth_image)


def sensor_distance(points: np.ndarray, sensor: np.ndarray) -> np.ndarray:
    """(N,) float64 distance of each point (N, 3) from ``sensor`` (3,): NaN where a coordinate is.

    The same numbers as ``np.linalg.norm(points.astype(np.float64) - sensor, axis=1)`` (the
    squares summed in the same order): in one compiled pass (0.9 ms on a VGA frame), else a
    column at a time (1.7 ms; no (N, 3) float64 copies).
    """
    from occlusion_cli import _kernels

    if _kernels.available():
        return _kernels.sensor_distance(points, sensor)
    sensor = np.asarray(sensor, dtype=np.float64)
    total = np.subtract(points[:, 0], sensor[0], dtype=np.float64)
    total *= total
    for axis in (1, 2):
        d = np.subtract(points[:, axis], sensor[axis], dtype=np.float64)
        d *= d
        total += d
    return np.sqrt(total, out=total)


Box = tuple[int, int, int, int]
"""First row, last row, first column, last column (inclusive) of a label's pixels."""


def _label_index(labels: np.ndarray, depth: np.ndarray,
                 ids: Sequence[int]) -> tuple[dict[int, Box], dict[int, np.ndarray], dict[int, float] | None]:
    """The boxes of the labels of the (H, W) image ``labels``, and where the compiled kernels
    are built, each label's pixels (flat indices, raster order) and median ``depth``, all in
    one pass (labels 0 .. max(``ids``): the segments'); else :func:`label_boxes`, no pixels
    and no medians (each is then found in its box)."""
    from occlusion_cli import _kernels

    k = max(ids, default=-1) + 1
    if not (_kernels.available() and min(ids, default=0) >= 0 and 0 < k <= 4 * labels.size + 1024):
        return label_boxes(labels), {}, None
    starts, box_rows, pixels, median_values = _kernels.label_index(labels, depth, k)
    present = np.flatnonzero(box_rows[:, 0] >= 0).tolist()
    boxes = {i: (int(r0), int(r1), int(c0), int(c1)) for i, (r0, r1, c0, c1) in zip(present, box_rows[present].tolist(), strict=True)}
    bounds = starts.tolist()
    return (boxes, {i: pixels[bounds[i]:bounds[i + 1]] for i in present},
            {i: m for i, m in zip(present, median_values[present].tolist(), strict=True)})


def label_boxes(labels: np.ndarray) -> dict[int, Box]:
    """Per label >= 0 of the (H, W) image ``labels``: the bounding box of its pixels."""
    w = labels.shape[1]
    flat = np.flatnonzero(labels.reshape(-1) >= 0)
    if len(flat) == 0:
        return {}
    ids = labels.reshape(-1)[flat]
    order = np.argsort(ids, kind="stable")  # flat is ascending, so each label's rows stay sorted
    ids, flat = ids[order], flat[order]
    rows, cols = np.divmod(flat, w)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ids)) + 1])
    ends = np.concatenate([starts[1:], [len(ids)]]) - 1
    c0, c1 = np.minimum.reduceat(cols, starts), np.maximum.reduceat(cols, starts)
    return {int(i): (int(rows[a]), int(rows[b]), int(lo), int(hi))
            for i, a, b, lo, hi in zip(ids[starts].tolist(), starts.tolist(), ends.tolist(), c0.tolist(), c1.tolist(),
                                       strict=True)}


def _window(image: np.ndarray, box: Box, fill: float | int | bool) -> np.ndarray:
    """``image[r0 - 1:r1 + 2, c0 - 1:c1 + 2]`` of ``box`` grown by one pixel, ``fill`` beyond the image."""
    r0, r1, c0, c1 = box[0] - 1, box[1] + 1, box[2] - 1, box[3] + 1
    h, w = image.shape
    out = np.full((r1 - r0 + 1, c1 - c0 + 1), fill, dtype=image.dtype)
    rs, re, cs, ce = max(r0, 0), min(r1, h - 1), max(c0, 0), min(c1, w - 1)
    out[rs - r0:re - r0 + 1, cs - c0:ce - c0 + 1] = image[rs:re + 1, cs:ce + 1]
    return out


def level_frame(segmentation: Segmentation) -> np.ndarray | None:
    """(4, 4) rotation of a cloud's frame that makes its support plane level (the plane's
    normal, turned toward the sensor, becomes +z), for clouds without a world pose; None when
    the segmentation found no plane."""
    coefficients = segmentation.plane_coefficients
    if coefficients is None:
        return None
    up = np.asarray(coefficients[:3], dtype=np.float64)
    up = up / np.linalg.norm(up) * (1.0 if coefficients[3] >= 0 else -1.0)  # toward the sensor at the origin
    return _rotation_onto(up, np.array([0.0, 0.0, 1.0]))


def _rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4, 4) rotation taking unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    out = np.eye(4)
    if np.linalg.norm(v) < 1e-12:
        if c < 0:  # opposite: half a turn about any axis perpendicular to a
            axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
            axis /= np.linalg.norm(axis)
            out[:3, :3] = 2 * np.outer(axis, axis) - np.eye(3)
        return out
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    out[:3, :3] = np.eye(3) + k + k @ k / (1 + c)
    return out


OPTICAL_LEVEL = _rotation_onto(np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
"""Level rotation of a camera optical frame (y down) looking horizontally: the fallback."""


def view_completeness(labels: np.ndarray, depth: np.ndarray, plane: np.ndarray,
                      cut_by_other_labels: bool = False) -> dict[int, float]:
    """Per label of the (H, W) image ``labels`` (-1 = none): the share of its outline pixel
    pairs that are neither next to a nearer non-floor surface nor on the image border (see the
    module doc). With ``cut_by_other_labels``, an outline next to another label counts as cut
    too (for the parts of a segment divided between tracks: the cut hides nothing, but it is
    not the object's own outline either)."""
    return _completeness(labels, depth, plane, cut_by_other_labels)


def _completeness(labels: np.ndarray, depth: np.ndarray, plane: np.ndarray,
                  cut_by_other_labels: bool = False, boxes: dict[int, Box] | None = None) -> dict[int, float]:
    """Per segment id: the share of its outline pixel pairs that are neither next to a nearer
    non-floor surface nor on the image border (see the module doc). ``boxes``: the labels'
    :func:`label_boxes`, if known.

    Each label is read in its bounding box grown by one pixel (its outline and the pixels
    beside it), not over the whole image; beyond the image border is label -2."""
    if boxes is None:
        boxes = label_boxes(labels)
    from occlusion_cli import _kernels

    if _kernels.available() and boxes:  # one compiled pass per box, the same counts
        ids = sorted(boxes)
        free_n, total_n = _kernels.outline_counts(labels, depth, plane, np.array(ids), np.array([boxes[i] for i in ids]),
                                                  DEPTH_MARGIN_M, cut_by_other_labels)
        return {i: f / t for i, f, t in zip(ids, free_n.tolist(), total_n.tolist(), strict=True) if t > 0}
    out = {}
    for i, box in sorted(boxes.items()):
        lab = _window(labels, box, -2)
        dep = _window(depth, box, np.nan)
        flat = _window(plane, box, False)
        h, w = lab.shape[0] - 2, lab.shape[1] - 2
        own = lab[1:-1, 1:-1] == i
        near_limit = dep[1:-1, 1:-1] - DEPTH_MARGIN_M
        free = total = 0
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            shifted = (slice(1 + dy, h + 1 + dy), slice(1 + dx, w + 1 + dx))
            other = lab[shifted]
            edge = own & (other != i)
            n = int(np.count_nonzero(edge))
            if n == 0:
                continue
            other_depth = dep[shifted]
            nearer = np.isfinite(other_depth) & ~flat[shifted] & (other_depth < near_limit)
            blocked = (other == -2) | nearer
            if cut_by_other_labels:
                blocked |= other >= 0
            total += n
            free += int(np.count_nonzero(edge & ~blocked))
        if total > 0:
            out[i] = free / total
    return out


def _extent_per_line(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each row of ``mask`` (H, W): present, first and last True column."""
    present = np.asarray(mask.any(axis=1))
    first = np.argmax(mask, axis=1)
    last = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
    return present, first, last


Extents = tuple[np.ndarray, np.ndarray, np.ndarray]


def _gap_occluded(ea: Extents, eb: Extents, plane: np.ndarray, depth: np.ndarray, threshold: float) -> tuple[int, int]:
    """Lines where the column gap between two masks (given by their per-line extents) exists,
    and how many of them are mostly covered by occluder pixels: not ``plane`` (H, W) and nearer
    than ``threshold`` in ``depth`` (H, W) (so finite: NaN is never nearer), read on those lines
    and across the gaps' columns only (nothing frame-sized is made per pair or per frame)."""
    (pa, fa, la), (pb, fb, lb) = ea, eb
    start = np.where(la < fb, la + 1, lb + 1)
    stop = np.where(la < fb, fb, fa)  # exclusive
    rows = np.flatnonzero(pa & pb & ((la < fb) | (lb < fa)) & (stop > start))
    if len(rows) == 0:
        return 0, 0
    start, stop = start[rows], stop[rows]
    lo, hi = int(start.min()), int(stop.max())
    occ = ~plane[rows, lo:hi] & (depth[rows, lo:hi] < threshold)
    csum = np.concatenate([np.zeros((len(rows), 1)), np.cumsum(occ, axis=1)], axis=1)
    line = np.arange(len(rows))
    covered = csum[line, stop - lo] - csum[line, start - lo]
    return len(rows), int(np.count_nonzero(covered >= 0.5 * (stop - start)))


def _extent_per_line_in_box(mask: np.ndarray, first_line: int, first_column: int, lines: int,
                            columns: int) -> Extents:
    """:func:`_extent_per_line` of a (lines, columns) mask that is False outside the part
    ``mask`` whose first pixel is at (``first_line``, ``first_column``): the same arrays."""
    p, f, last = _extent_per_line(mask)
    present = np.zeros(lines, dtype=bool)
    first = np.zeros(lines, dtype=f.dtype)
    end = np.full(lines, columns - 1, dtype=last.dtype)
    span = slice(first_line, first_line + len(p))
    present[span] = p
    first[span] = np.where(p, f + first_column, 0)
    end[span] = np.where(p, last + first_column, columns - 1)
    return present, first, end


def _occluded_pairs(labels: np.ndarray, depth: np.ndarray, plane: np.ndarray,
                    centroids: dict[int, np.ndarray], boxes: dict[int, Box] | None = None,
                    medians: dict[int, float] | None = None) -> frozenset[tuple[int, int]]:
    """Pairs (a, b), a < b, of nearby segments with a nearer surface between them in most of the
    rows (or columns) where a gap separates them. ``boxes``: the labels' :func:`label_boxes`,
    if known (each segment's mask is then made in its box only); ``medians``: each label's
    median depth, if known (:func:`_label_index`)."""
    from occlusion_cli import _kernels

    ids = sorted(centroids)
    if boxes is None:
        boxes = label_boxes(labels)
    compiled = _kernels.available()  # the gaps are then read by a kernel in the two boxes
    # the per-line extents, for the numpy rule (and a segment without pixels of its own)
    need_extents = not compiled or any(i not in boxes for i in ids)
    h, w = labels.shape
    median: dict[int, float] = {}
    extents: dict[int, tuple[Extents, Extents]] = {}
    for i in ids:
        if i not in boxes:  # no pixel of its own in the image: the whole-image rule
            mask = labels == i
            median[i] = float(np.median(depth[mask]))
            extents[i] = (_extent_per_line(mask), _extent_per_line(mask.T))
            continue
        r0, r1, c0, c1 = boxes[i]
        if medians is not None and i in medians and not need_extents:
            median[i] = medians[i]
            continue
        mask = labels[r0:r1 + 1, c0:c1 + 1] == i
        median[i] = float(np.median(depth[r0:r1 + 1, c0:c1 + 1][mask]))  # the same values, so the same median
        if need_extents:
            extents[i] = (_extent_per_line_in_box(mask, r0, c0, h, w), _extent_per_line_in_box(mask.T, c0, r0, w, h))
    out = set()
    # Pairs whose centroids differ by more than the radius along an axis are farther apart
    # than it (a sum of squares is never below one of its terms, the margin covers the
    # rounding): skipped without their distance, which decides for the others.
    centres = np.array([centroids[i] for i in ids], dtype=np.float64).reshape(len(ids), 3)
    far = np.abs(centres[:, None, :] - centres[None, :, :]).max(axis=2, initial=0.0) > PAIR_RADIUS_M * (1 + 1e-9)
    requests: list[tuple[int, int, int, float]] = []  # (a, b, orientation, threshold): read in one compiled call
    for x, a in enumerate(ids):
        for y in range(x + 1, len(ids)):
            b = ids[y]
            if far[x, y] or np.linalg.norm(centroids[a] - centroids[b]) > PAIR_RADIUS_M:
                continue
            threshold = min(median[a], median[b]) - DEPTH_MARGIN_M
            # rows, then columns (the transposed views: no copies)
            for orientation, (flat, dep) in enumerate(((plane, depth), (plane.T, depth.T))):
                if a in boxes and b in boxes and not _spans_meet(boxes[a], boxes[b], orientation):
                    continue  # no line holds both: no gap to read
                if compiled and a in boxes and b in boxes:  # the same rule, read in the two boxes
                    requests.append((a, b, orientation, threshold))
                    continue
                rows, covered = _gap_occluded(extents[a][orientation], extents[b][orientation], flat, dep, threshold)
                if rows and covered >= 0.5 * rows:
                    out.add((a, b))
                    break
    if requests:
        lines, covered_lines = _kernels.gap_lines(
            labels, depth, plane, np.array([(a, b) for a, b, _, _ in requests]),
            np.array([(*boxes[a], *boxes[b]) for a, b, _, _ in requests]),
            np.array([t for *_, t in requests]), np.array([o == 1 for _, _, o, _ in requests]))
        for (a, b, _, _), rows, covered in zip(requests, lines.tolist(), covered_lines.tolist(), strict=True):
            if rows and covered >= 0.5 * rows:
                out.add((a, b))
    return frozenset(out)


def _spans_meet(a: Box, b: Box, orientation: int) -> bool:
    """Whether boxes ``a`` and ``b`` share a row (``orientation`` 0) or a column (1)."""
    lo, hi = 2 * orientation, 2 * orientation + 1
    return max(a[lo], b[lo]) <= min(a[hi], b[hi])


def _fit_view(cloud: PointCloud, depth: np.ndarray, to_world: np.ndarray,
              camera: Intrinsics | None = None) -> FrameView | None:
    """A pinhole model (col = fx x / z + cx, row = fy y / z + cy) of the organized cloud: the
    ``camera`` segmentation fitted to the frame (``Segmentation.camera``; when it has none,
    the same strict fit made here), or when that strict fit (every sampled pixel within 0.05
    px) fails, one fitted here to the valid points; None when the cloud is not a pinhole image
    (residual over half a pixel)."""
    from occlusion_cli.features.grid_normals import estimate_intrinsics

    assert cloud.shape is not None
    h, w = cloud.shape
    if camera is None:
        camera = estimate_intrinsics(cloud.points, cloud.shape)
    if camera is not None:
        return FrameView(np.linalg.inv(to_world), camera.fx, camera.fy, camera.cx, camera.cy, depth.reshape(h, w))
    # the depth image (distance to the sensor) is finite exactly where all three coordinates
    # are: no frame-sized float64 copy of the points is needed to find the valid pixels
    valid = np.isfinite(depth.reshape(-1)) & (cloud.points[:, 2] > 0)
    index = np.flatnonzero(valid)
    if len(index) < 20:
        return None
    index = index[np.linspace(0, len(index) - 1, min(2000, len(index))).astype(np.int64)]
    pts = cloud.points[index].astype(np.float64)
    rows, cols = np.divmod(index, w)
    fits = []
    for pixel, coord in ((cols, pts[:, 0]), (rows, pts[:, 1])):
        ratio = coord / pts[:, 2]
        design = np.column_stack([ratio, np.ones_like(ratio)])
        solution, *_ = np.linalg.lstsq(design, pixel.astype(np.float64), rcond=None)
        if np.max(np.abs(design @ solution - pixel)) > 0.5 or solution[0] <= 0:
            return None
        fits.append(solution)
    (fx, cx), (fy, cy) = fits
    return FrameView(np.linalg.inv(to_world), float(fx), float(fy), float(cx), float(cy), depth.reshape(h, w))
