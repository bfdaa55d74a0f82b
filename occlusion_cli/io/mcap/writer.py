"""Write segment / classify results as an MCAP that Foxglove displays without any set-up.

Per frame, in the cloud's own ``frame_id``, with the cloud's ``stamp_ns`` as every message's
header timestamp and the source message's log time (``cloud.log_time_ns``; the stamp when the
cloud has none) as every message's log time, so the file overlays the original recording when
both are opened together (one result per source cloud, on the source's timeline):

- ``<prefix>/segments`` — ``foxglove.PointCloud``: x y z (float32), ``rgb`` (packed uint32,
  coloured by segment), ``label`` (int32, the segment id; the background label keeps grey) and
  ``class`` (int32, index into the class names, -1 = none);
- ``<prefix>/classes`` — the same points with ``rgb`` coloured by predicted class (Foxglove
  colours a cloud by its ``rgb`` field by default, so each topic needs its own colours);
- ``<prefix>/scene`` — ``foxglove.SceneUpdate``: a deletion of everything earlier, then per
  segment one entity ``segment/<label>`` with an axis-aligned box around its points and a text
  label (``<label>: <class> <score>``; metadata ``track``: the object track it was associated
  with), one entity ``track/<id>`` per object track (a box around its footprint, its fused
  class, confidence and views), and, when known, the entity ``aiming`` with the aiming circle
  (line loop), its centre and the aiming point (spheres).

All messages are protobuf with the official Foxglove schemas (``foxglove-schemas-protobuf``);
the class names are stored in a metadata record ``occlude`` (key ``class_names``, JSON list).
The file is written to a temporary name and renamed when closed cleanly.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli import __version__
from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import InputError
from occlusion_cli.io.atomic import atomic_write
from occlusion_cli.io.pointcloud2 import ROS_TO_FOXGLOVE, encode_points

# Distinct colours (tab10 + tab20 light tones), RGB 0-255; segment k gets PALETTE[k % len].
PALETTE = np.array(
    [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
        (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (174, 199, 232),
        (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213), (196, 156, 148),
        (247, 182, 210), (219, 219, 141), (158, 218, 229),
    ],
    dtype=np.uint8,
)
BACKGROUND_RGB = (128, 128, 128)


@dataclasses.dataclass(frozen=True)
class AimingOverlay:
    """The aiming circle and point of the motion law, in ``frame_id`` (default: the cloud's).

    ``center`` (3,) m: the circle's centre C (the objects' centroid, on the ground plane);
    ``radius_m``: its radius r; ``aiming_point`` (3,) m: A, or None; ``normal`` (3,): the
    ground plane's normal in that frame (z up for a robot base frame; -y for a camera's optical
    frame).
    """

    center: Sequence[float]
    radius_m: float
    aiming_point: Sequence[float] | None = None
    frame_id: str | None = None
    normal: Sequence[float] = (0.0, 0.0, 1.0)

    def circle_points(self, n: int = 72) -> np.ndarray:
        """(n, 3) points on the circle, metres."""
        c = np.asarray(self.center, dtype=np.float64)
        nrm = np.asarray(self.normal, dtype=np.float64)
        nrm = nrm / np.linalg.norm(nrm)
        helper = np.array([1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(nrm, helper)
        u /= np.linalg.norm(u)
        v = np.cross(nrm, u)
        ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        return c + self.radius_m * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)


@dataclasses.dataclass(frozen=True)
class TrackOverlay:
    """One object track as the tracker sees it at a frame, in ``frame_id`` (default: the
    cloud's): a box (``center`` (3,) m, ``size`` (3,) m, ``orientation`` quaternion x, y, z, w)
    around its footprint and height, its ``label`` (fused class, None if none yet),
    ``confidence`` and the number of ``views`` fused."""

    track_id: int
    center: Sequence[float]
    size: Sequence[float]
    label: str | None = None
    confidence: float | None = None
    views: int = 0
    orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0)
    frame_id: str | None = None


def _palette(ids: np.ndarray, background: np.ndarray) -> np.ndarray:
    colors = PALETTE[np.mod(ids, len(PALETTE))]
    colors[background] = BACKGROUND_RGB
    return colors


class ResultMCAPWriter:
    """Write result frames to ``path`` (see module doc). Use as a context manager:

    >>> with ResultMCAPWriter("out.mcap") as w:            # doctest: +SKIP
    ...     w.write_frame(cloud, labels, segment_classes={1: "box"}, aiming=overlay)

    ``class_names`` fixes the class index order; names met later are appended. Nothing is
    written under ``path`` unless the block ends without an exception. An existing ``path`` is
    refused unless ``overwrite``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        topic_prefix: str = "/occlude",
        class_names: Sequence[str] = (),
        background_label: int | None = -1,
        overwrite: bool = False,
    ) -> None:
        from mcap.writer import CompressionType
        from mcap_protobuf.writer import Writer

        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise InputError(self.path, "exists (use --overwrite to replace it)")
        self.prefix = topic_prefix.rstrip("/")
        self.class_names = list(class_names)
        self.background_label = background_label
        self.frames = 0
        self._stack = contextlib.ExitStack()
        self._handle = self._stack.enter_context(atomic_write(self.path, "wb"))
        self._writer = Writer(self._handle, compression=CompressionType.ZSTD, profile="")
        self._closed = False

    def __enter__(self) -> ResultMCAPWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort(exc_type, exc, tb)

    def close(self) -> None:
        """Finish the file (summary, indexes, metadata) and rename it into place."""
        if self._closed:
            return
        self._closed = True
        self._writer.add_metadata(
            "occlude", {"class_names": json.dumps(self.class_names), "version": __version__}
        )
        self._writer.finish()
        self._stack.close()

    def abort(self, *exc_info: Any) -> None:
        """Drop the temporary file; ``path`` is left as it was."""
        if not self._closed:
            self._closed = True
            self._stack.__exit__(*(exc_info or (RuntimeError, RuntimeError("aborted"), None)))

    def _class_index(self, name: str) -> int:
        if name not in self.class_names:
            self.class_names.append(name)
        return self.class_names.index(name)

    def write_frame(
        self,
        cloud: PointCloud,
        labels: np.ndarray | None = None,
        *,
        segment_classes: Mapping[int, str] | None = None,
        segment_scores: Mapping[int, float] | None = None,
        aiming: AimingOverlay | None = None,
        tracks: Sequence[TrackOverlay] = (),
        segment_tracks: Mapping[int, str] | None = None,
        log_time_ns: int | None = None,
    ) -> None:
        """Write one frame: both coloured clouds and the scene update.

        ``labels`` (N,) int: segment id per point (default ``cloud.fields["label"]``);
        ``segment_classes``: segment id -> predicted class name; ``segment_scores``: segment id
        -> confidence (shown in the text label); ``aiming``: the law's circle, centroid and
        aiming point; ``tracks``: one entity ``track/<id>`` per object track with its fused
        class; ``segment_tracks``: segment id -> the track(s) it was associated with (its
        entity's ``track`` metadata); ``log_time_ns``: the messages' log time
        (default: ``cloud.log_time_ns``, else its stamp). Non-finite points are dropped from the
        clouds (Foxglove cannot place them); boxes use the finite points of each segment.
        """
        from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        if labels is None:
            labels = cloud.field("label")
        labels = np.asarray(labels).astype(np.int32, copy=False)
        if labels.shape != (len(cloud),):
            raise ValueError(f"labels must have shape ({len(cloud)},), got {labels.shape}")
        segment_classes = dict(segment_classes or {})
        segment_scores = dict(segment_scores or {})
        stamp = int(cloud.stamp_ns)
        if log_time_ns is None:
            log_time_ns = cloud.log_time_ns if cloud.log_time_ns is not None else stamp
        log_time = int(log_time_ns)
        finite = cloud.finite_mask()
        pts = cloud.points[finite].astype(np.float32)
        lab = labels[finite]
        background = (
            np.zeros(len(lab), bool) if self.background_label is None else lab == self.background_label
        )
        class_of_segment = {k: self._class_index(v) for k, v in sorted(segment_classes.items())}
        cls = np.full(len(lab), -1, np.int32)
        for seg, ci in class_of_segment.items():
            cls[lab == seg] = ci

        base = PointCloud(points=pts, stamp_ns=stamp, frame_id=cloud.frame_id)
        for topic, colors in (
            ("segments", _palette(lab, background)),
            ("classes", _palette(cls, cls < 0)),
        ):
            out = base.replace(colors=colors, fields={"label": lab, "class": cls})
            self._writer.write_message(
                f"{self.prefix}/{topic}", _foxglove_cloud(out), log_time=log_time, publish_time=log_time
            )

        update = SceneUpdate()
        deletion = update.deletions.add()
        deletion.type = SceneEntityDeletion.ALL
        deletion.timestamp.FromNanoseconds(stamp)
        for seg in np.unique(lab[~background]):
            seg = int(seg)
            seg_pts = pts[lab == seg].astype(np.float64)
            name = segment_classes.get(seg)
            score = segment_scores.get(seg)
            text = f"{seg}" + (f": {name}" if name else "") + (f" {score:.2f}" if score is not None else "")
            color = [float(v) / 255.0 for v in PALETTE[seg % len(PALETTE)]]
            meta = {"label": str(seg), "class": name or "", "points": str(len(seg_pts))}
            if segment_tracks and seg in segment_tracks:
                meta["track"] = segment_tracks[seg]
            _add_box_entity(update, f"segment/{seg}", cloud.frame_id, stamp, seg_pts, text, color, meta)
        for track in tracks:
            _add_track_entity(update, track, track.frame_id or cloud.frame_id, stamp)
        if aiming is not None:
            _add_aiming_entity(update, aiming, aiming.frame_id or cloud.frame_id, stamp)
        self._writer.write_message(f"{self.prefix}/scene", update, log_time=log_time, publish_time=log_time)
        self.frames += 1


def _foxglove_cloud(cloud: PointCloud) -> Any:
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as FoxPointCloud

    fields, step, data = encode_points(cloud)
    msg = FoxPointCloud()
    msg.timestamp.FromNanoseconds(cloud.stamp_ns)
    msg.frame_id = cloud.frame_id
    msg.pose.orientation.w = 1.0
    msg.point_stride = step
    for f in fields:
        pf = msg.fields.add()
        pf.name, pf.offset, pf.type = f.name, f.offset, ROS_TO_FOXGLOVE[f.datatype]
    msg.data = data
    return msg


def _entity(update: Any, entity_id: str, frame_id: str, stamp: int) -> Any:
    entity = update.entities.add()
    entity.id = entity_id
    entity.frame_id = frame_id
    entity.frame_locked = True
    entity.timestamp.FromNanoseconds(stamp)
    return entity


def _rgba(msg: Any, rgb: Sequence[float], a: float) -> None:
    msg.r, msg.g, msg.b, msg.a = float(rgb[0]), float(rgb[1]), float(rgb[2]), a


def _add_box_entity(update: Any, entity_id: str, frame_id: str, stamp: int, pts: np.ndarray,
                    text: str, color: Sequence[float], metadata: Mapping[str, str]) -> None:
    if len(pts) == 0:
        return
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center, size = (lo + hi) / 2.0, np.maximum(hi - lo, 1e-3)
    entity = _entity(update, entity_id, frame_id, stamp)
    for key, value in metadata.items():
        kv = entity.metadata.add()
        kv.key, kv.value = key, value
    cube = entity.cubes.add()
    cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = (float(v) for v in center)
    cube.pose.orientation.w = 1.0
    cube.size.x, cube.size.y, cube.size.z = (float(v) for v in size)
    _rgba(cube.color, color, 0.35)
    label = entity.texts.add()
    label.pose.position.x, label.pose.position.y, label.pose.position.z = (
        float(center[0]), float(center[1]), float(center[2])
    )
    label.pose.orientation.w = 1.0
    label.billboard = True
    label.scale_invariant = True
    label.font_size = 14.0
    _rgba(label.color, (1.0, 1.0, 1.0), 1.0)
    label.text = text


def _add_track_entity(update: Any, track: TrackOverlay, frame_id: str, stamp: int) -> None:
    entity = _entity(update, f"track/{track.track_id}", frame_id, stamp)
    for key, value in (("track", str(track.track_id)), ("class", track.label or ""), ("views", str(track.views)),
                       ("confidence", "" if track.confidence is None else f"{track.confidence:.3f}")):
        kv = entity.metadata.add()
        kv.key, kv.value = key, value
    cube = entity.cubes.add()
    cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = (float(v) for v in track.center)
    (cube.pose.orientation.x, cube.pose.orientation.y, cube.pose.orientation.z,
     cube.pose.orientation.w) = (float(v) for v in track.orientation)
    cube.size.x, cube.size.y, cube.size.z = (max(float(v), 1e-3) for v in track.size)
    color = [float(v) / 255.0 for v in PALETTE[track.track_id % len(PALETTE)]]
    _rgba(cube.color, color, 0.2)
    label = entity.texts.add()
    label.pose.position.x, label.pose.position.y, label.pose.position.z = (float(v) for v in track.center)
    label.pose.orientation.w = 1.0
    label.billboard = True
    label.scale_invariant = True
    label.font_size = 16.0
    _rgba(label.color, (1.0, 1.0, 0.6), 1.0)
    conf = "" if track.confidence is None else f" {track.confidence:.2f}"
    label.text = f"track {track.track_id}: {track.label or '?'}{conf} ({track.views} views)"


def _add_aiming_entity(update: Any, aiming: AimingOverlay, frame_id: str, stamp: int) -> None:
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive

    entity = _entity(update, "aiming", frame_id, stamp)
    line = entity.lines.add()
    line.type = LinePrimitive.LINE_LOOP
    line.pose.orientation.w = 1.0
    line.thickness = 0.01
    _rgba(line.color, (1.0, 0.85, 0.0), 1.0)  # yellow, as the paper's Fig. 5
    for p in aiming.circle_points():
        q = line.points.add()
        q.x, q.y, q.z = (float(v) for v in p)
    for position, rgb, diameter in (
        (aiming.center, (1.0, 0.0, 0.0), 0.05),  # centroid in red
        (aiming.aiming_point, (0.0, 1.0, 1.0), 0.08),  # aiming point in cyan
    ):
        if position is None:
            continue
        sphere = entity.spheres.add()
        sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z = (
            float(v) for v in position
        )
        sphere.pose.orientation.w = 1.0
        sphere.size.x = sphere.size.y = sphere.size.z = diameter
        _rgba(sphere.color, rgb, 1.0)
