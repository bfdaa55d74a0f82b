"""A recording's segments table, kept column by column while the recording is processed.

The table cannot be written frame by frame: which tracks survive (and so which ``object_id``
values stay) is known only at the end. It used to be kept as one dict per row until then:
2,390 bytes a row on the simulator's VGA recording (the descriptor alone as 45-66 Python
floats), about 15 KB a frame, 270 MB for ten minutes at 30 frames a second. Here every column
is a numpy array that doubles its capacity when full, so a row costs the bytes of its values
(8 a number; a string column holds a small code).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.pipeline import FrameClassification


class GrowingColumn:
    """A numpy column that rows are appended to, in blocks (amortised doubling)."""

    def __init__(self, dtype: Any, width: int | None = None, capacity: int = 256) -> None:
        self._dtype = np.dtype(dtype)
        self._width = width  # None: one value a row; set by the first block if -1
        self._data: np.ndarray | None = None
        self._capacity = capacity
        self.size = 0

    def extend(self, values: Any) -> None:
        block = np.asarray(values, dtype=self._dtype)
        if self._width == -1:
            self._width = block.shape[1] if block.ndim == 2 else 0
        shape = (len(block),) if self._width is None else (len(block), self._width)
        if block.shape != shape:
            raise ValueError(f"a block of shape {block.shape}, expected {shape}")
        if self._data is None or self.size + len(block) > len(self._data):
            capacity = max(self._capacity, 2 * self.size, self.size + len(block))
            grown = np.empty((capacity, *shape[1:]), dtype=self._dtype)
            if self._data is not None:
                grown[: self.size] = self._data[: self.size]
            self._data = grown
        self._data[self.size: self.size + len(block)] = block
        self.size += len(block)

    def values(self) -> np.ndarray:
        """The rows appended so far (a view)."""
        if self._data is None:
            return np.empty((0,) if self._width in (None, -1) else (0, self._width), dtype=self._dtype)
        return self._data[: self.size]

    @property
    def nbytes(self) -> int:
        return 0 if self._data is None else int(self._data.nbytes)


NO_OBJECT = -1  # object_id's code for "no single track" (track ids are >= 0)


class SegmentColumns:
    """The segments table (:func:`occlusion_cli.batch.chain.segments_schema`) of one recording,
    a frame at a time: :meth:`add_frame` after the frame is classified and tracked, then
    :meth:`table` with the tracks kept at the end."""

    def __init__(self, classes: Sequence[str], min_points: int) -> None:
        self.classes = [str(c) for c in classes]
        self._skipped_reason = f"fewer than {min_points} points with valid features"
        self._roles: list[str] = []  # the track roles seen, coded in order of appearance
        self.frame_index = GrowingColumn(np.int32)
        self.segment_id = GrowingColumn(np.int32)
        self.n_points = GrowingColumn(np.int64)
        self.centroid = GrowingColumn(np.float64, 3)
        self.position = GrowingColumn(np.float64, 3)
        self.object_id = GrowingColumn(np.int32)  # NO_OBJECT: null
        self.role = GrowingColumn(np.int16)  # index into _roles, -1: null
        self.completeness = GrowingColumn(np.float64)  # NaN: null
        self.described = GrowingColumn(np.bool_)
        # the described segments' values, one row per described segment, in table order
        self.descriptor = GrowingColumn(np.float64, -1)
        self.label = GrowingColumn(np.int16)  # index into classes
        self.confidence = GrowingColumn(np.float64)
        self.probabilities = GrowingColumn(np.float64, len(self.classes))
        self._merged: dict[int, list[int]] = {}  # table row -> the tracks a merge segment covers

    def __len__(self) -> int:
        return self.segment_id.size

    @property
    def nbytes(self) -> int:
        """Bytes held by the columns (their capacity, not only the rows filled)."""
        columns = [v for v in vars(self).values() if isinstance(v, GrowingColumn)]
        return sum(c.nbytes for c in columns)

    def _role_code(self, role: str) -> int:
        if role not in self._roles:
            self._roles.append(role)
        return self._roles.index(role)

    def add_frame(self, index: int, cloud: PointCloud, found: FrameClassification,
                  completeness: Mapping[int, float], assigned: Mapping[int, Sequence[tuple[int, str]]]) -> None:
        """The rows of one classified frame, in cluster order. ``completeness``: segment id ->
        share of its outline in view (absent or not finite: null); ``assigned``: segment id ->
        its (track id, role) links, the first one deciding the role (a ``merge`` segment lists
        every track it covers and has no single object id)."""
        if [str(c) for c in found.classes] != self.classes:  # labels and probabilities are coded by position
            raise ValueError(f"a frame classified into {list(found.classes)}, the table's classes are {self.classes}")
        clusters = found.segmentation.clusters
        k = len(clusters)
        if not k:
            return
        row_of = {int(i): j for j, i in enumerate(found.ids)}
        to_world = cloud.world_pose
        centroids = np.empty((k, 3))
        positions = np.empty((k, 3))
        object_ids = np.full(k, NO_OBJECT, dtype=np.int32)
        roles = np.full(k, -1, dtype=np.int16)
        complete = np.full(k, np.nan)
        described = np.zeros(k, dtype=bool)
        picked = []
        for j, info in enumerate(clusters):
            centroid = np.asarray(info.centroid, dtype=np.float64)
            centroids[j] = centroid
            # one segment at a time, as the fusion frame's positions always were computed
            positions[j] = centroid if to_world is None else to_world[:3, :3] @ centroid + to_world[:3, 3]
            c = completeness.get(int(info.id))
            if c is not None and np.isfinite(c):
                complete[j] = c
            links = assigned.get(int(info.id), [])
            if links:
                roles[j] = self._role_code(links[0][1])
                if links[0][1] == "merge":
                    self._merged[len(self) + j] = [int(t) for t, _ in links]
                else:
                    object_ids[j] = links[0][0]
            r = row_of.get(int(info.id))
            if r is not None:
                described[j] = True
                picked.append(r)
        self.frame_index.extend(np.full(k, index))
        self.segment_id.extend([info.id for info in clusters])
        self.n_points.extend([info.point_count for info in clusters])
        self.centroid.extend(centroids)
        self.position.extend(positions)
        self.object_id.extend(object_ids)
        self.role.extend(roles)
        self.completeness.extend(complete)
        self.described.extend(described)
        if picked:
            rows = np.asarray(picked)
            self.descriptor.extend(np.asarray(found.vectors, dtype=np.float64)[rows])
            self.label.extend(found.class_indices[rows])
            self.confidence.extend(found.confidences[rows])
            self.probabilities.extend(np.asarray(found.probabilities, dtype=np.float64)[rows])

    def table(self, kept_tracks: set[int], schema: Any) -> Any:
        """The pyarrow table in ``schema``'s columns. A segment of a track not in
        ``kept_tracks`` (dropped as noise) belongs to no object; a merge segment lists only the
        kept tracks it covers."""
        import pyarrow as pa

        n = len(self)
        described = self.described.values()
        missing = ~described

        def spread(values: np.ndarray) -> np.ndarray:
            """The described segments' rows placed in table rows (the others left zero)."""
            out = np.zeros((n, *values.shape[1:]), dtype=values.dtype)
            out[described] = values
            return out

        object_id = self.object_id.values()
        no_object = (object_id == NO_OBJECT) | ~np.isin(object_id, np.fromiter(kept_tracks, np.int64, len(kept_tracks)))
        role = self.role.values()
        roles = np.array([*self._roles, ""], dtype=object)[role]  # -1: the last entry, masked
        merged: list[list[int] | None] = [None] * n
        for row, tracks in self._merged.items():
            merged[row] = [t for t in tracks if t in kept_tracks]
        completeness = self.completeness.values()
        centroid, position = self.centroid.values(), self.position.values()
        descriptor = self.descriptor.values()
        width = descriptor.shape[1] if descriptor.ndim == 2 else 0
        offsets = np.zeros(n + 1, dtype=np.int32)
        offsets[1:] = np.cumsum(np.where(described, width, 0))
        descriptors = pa.ListArray.from_arrays(pa.array(offsets), pa.array(descriptor.reshape(-1)),
                                               mask=pa.array(missing))
        labels = np.array(self.classes, dtype=object)[spread(self.label.values())]
        probabilities = spread(self.probabilities.values())
        columns: dict[str, Any] = {
            "frame_index": pa.array(self.frame_index.values()),
            "segment_id": pa.array(self.segment_id.values()),
            "n_points": pa.array(self.n_points.values()),
            "centroid_x_m": pa.array(centroid[:, 0]),
            "centroid_y_m": pa.array(centroid[:, 1]),
            "centroid_z_m": pa.array(centroid[:, 2]),
            "position_x_m": pa.array(position[:, 0]),
            "position_y_m": pa.array(position[:, 1]),
            "position_z_m": pa.array(position[:, 2]),
            "object_id": pa.array(object_id, mask=no_object),
            "track_role": pa.array(roles, type=pa.string(), mask=role < 0),
            "merged_object_ids": pa.array(merged, type=pa.list_(pa.int32())),
            "completeness": pa.array(completeness, mask=np.isnan(completeness)),
            "descriptor": descriptors,
            "label": pa.array(labels, type=pa.string(), mask=missing),
            "confidence": pa.array(spread(self.confidence.values()), mask=missing),
        }
        for c, name in enumerate(self.classes):
            columns[f"prob_{name}"] = pa.array(probabilities[:, c], mask=missing)
        columns["skipped"] = pa.array(np.full(n, self._skipped_reason, dtype=object), type=pa.string(), mask=described)
        return pa.Table.from_arrays([columns[name].cast(schema.field(name).type) for name in schema.names],
                                    schema=schema)
