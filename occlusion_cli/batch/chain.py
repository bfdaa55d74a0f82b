"""The batch's processing chain and the shape of its tables.

For every frame of a recording: segment, describe each segment by its covariance descriptor,
classify it with the model (all three by :func:`occlusion_cli.pipeline.classify_frame`), and
track it (:class:`occlusion_cli.track.recording.RecordingTracker`, the one fusion every command
uses: segments moved to the world frame with each frame's pose, associated with object tracks,
their class probabilities fused per track; docs/study.md). Frames with world poses are tracked
in the world; frames without are taken as seen by a camera that did not move.

Tables (pyarrow; column units in names):

- frames: ``frame_index`` int32, ``stamp_ns`` int64, ``frame_id`` str, ``n_points`` int64,
  ``n_finite`` int64, ``n_segments`` int32.
- segments: ``frame_index``, ``segment_id`` int32, ``n_points`` int64, ``centroid_x_m``,
  ``centroid_y_m``, ``centroid_z_m`` (cloud frame), ``position_x_m`` .. ``position_z_m``
  (fusion frame), ``object_id`` int32 (its track; null for a segment covering several tracks,
  or one no track kept), ``track_role`` str (``alone``, ``split``: one of several pieces of the
  track in the frame, ``merge``: it covers several tracks, listed in ``merged_object_ids``),
  ``merged_object_ids`` list<int32>, ``completeness`` float64 (0-1, the share of its outline
  nothing nearer hides; null for unorganized clouds), ``descriptor`` list<float64>
  (d (d + 1) / 2 numbers, null if the segment could not be described), ``label`` str,
  ``confidence`` float64, ``prob_<class>`` float64 per model class, ``skipped`` str (why a
  segment has no descriptor, else null).
- objects: ``object_id`` int32, ``status`` str (``active``, ``hidden``, ``ended``,
  ``tentative``: seen in fewer than two frames), ``n_frames`` int32 (frames with a view),
  ``first_frame``, ``last_frame`` int32, ``position_x_m`` .. ``position_z_m`` (its footprint
  centre, fusion frame), ``position_frame`` str, ``label`` str (the fused class),
  ``views`` int32 (views with class evidence), ``angle_swept_deg`` float64 (around the object,
  by those views), ``confidence`` float64, ``prob_<class>`` float64 (the fused belief).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import BatchError, ConfigError
from occlusion_cli.pipeline import classify_frame
from occlusion_cli.segment.params import SegmentParams

DEFAULT_FUSION_RULE = "log"


# --------------------------------------------------------------------------------------------
# Tables


def _prob_columns(classes: Sequence[str]) -> list[str]:
    return [f"prob_{c}" for c in classes]


def frames_schema():
    import pyarrow as pa

    return pa.schema(
        [
            ("frame_index", pa.int32()),
            ("stamp_ns", pa.int64()),
            ("frame_id", pa.string()),
            ("n_points", pa.int64()),
            ("n_finite", pa.int64()),
            ("n_segments", pa.int32()),
        ]
    )


def segments_schema(classes: Sequence[str]):
    import pyarrow as pa

    fields = [
        ("frame_index", pa.int32()),
        ("segment_id", pa.int32()),
        ("n_points", pa.int64()),
        ("centroid_x_m", pa.float64()),
        ("centroid_y_m", pa.float64()),
        ("centroid_z_m", pa.float64()),
        ("position_x_m", pa.float64()),
        ("position_y_m", pa.float64()),
        ("position_z_m", pa.float64()),
        ("object_id", pa.int32()),
        ("track_role", pa.string()),
        ("merged_object_ids", pa.list_(pa.int32())),
        ("completeness", pa.float64()),
        ("descriptor", pa.list_(pa.float64())),
        ("label", pa.string()),
        ("confidence", pa.float64()),
    ]
    fields += [(name, pa.float64()) for name in _prob_columns(classes)]
    fields.append(("skipped", pa.string()))
    return pa.schema(fields, metadata={"classes": ",".join(classes)})


def objects_schema(classes: Sequence[str]):
    import pyarrow as pa

    fields = [
        ("object_id", pa.int32()),
        ("status", pa.string()),
        ("n_frames", pa.int32()),
        ("first_frame", pa.int32()),
        ("last_frame", pa.int32()),
        ("position_x_m", pa.float64()),
        ("position_y_m", pa.float64()),
        ("position_z_m", pa.float64()),
        ("position_frame", pa.string()),
        ("label", pa.string()),
        ("views", pa.int32()),
        ("angle_swept_deg", pa.float64()),
        ("confidence", pa.float64()),
    ]
    fields += [(name, pa.float64()) for name in _prob_columns(classes)]
    return pa.schema(fields, metadata={"classes": ",".join(classes)})


def _table(rows: Sequence[Mapping[str, Any]], schema):
    import pyarrow as pa

    return pa.Table.from_pydict({name: [row.get(name) for row in rows] for name in schema.names}, schema=schema)


def frame_row(index: int, cloud: PointCloud, n_segments: int, n_finite: int | None = None) -> dict[str, Any]:
    """The frames-table row of one frame; ``n_finite``: its finite points when already
    counted (the segmentation's range crop counts them)."""
    if n_finite is None:
        from occlusion_cli import _kernels

        # one compiled pass (numpy's isfinite + all costs ~1.5 ms a VGA frame)
        n_finite = _kernels.range_mask_counted(cloud.points, -np.inf, np.inf)[1]
    return {
        "frame_index": index,
        "stamp_ns": cloud.stamp_ns,
        "frame_id": cloud.frame_id,
        "n_points": len(cloud),
        "n_finite": n_finite,
        "n_segments": n_segments,
    }


def frames_table(rows: Sequence[Mapping[str, Any]]):
    return _table(rows, frames_schema())


def empty_segments_table(classes: Sequence[str]):
    return _table([], segments_schema(classes))


def empty_objects_table(classes: Sequence[str]):
    return _table([], objects_schema(classes))


# --------------------------------------------------------------------------------------------
# Objects: the tracks of a recording


def objects_rows(objects: Sequence[Any], classes: Sequence[str], position_frame: str) -> list[dict[str, Any]]:
    """One objects-table row per :class:`~occlusion_cli.track.fusion.ObjectSummary`."""
    rows = []
    prob_names = _prob_columns(classes)
    for o in objects:
        row: dict[str, Any] = {
            "object_id": o.track_id,
            "status": o.status,
            "n_frames": o.frames,
            "first_frame": o.first_frame,
            "last_frame": o.last_frame,
            "position_x_m": float(o.position[0]),
            "position_y_m": float(o.position[1]),
            "position_z_m": float(o.position[2]),
            "position_frame": position_frame,
            "label": o.label,
            "views": o.views,
            "angle_swept_deg": float(o.angle_deg),
            "confidence": None if not np.isfinite(o.confidence) else float(o.confidence),
        }
        row.update({name: (None if not np.isfinite(v) else float(v)) for name, v in zip(prob_names, o.posterior, strict=True)})
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------
# The chain


@functools.lru_cache(maxsize=4)
def _load_model(path: str, content_hash: str) -> Any:
    """The classifier of a model file, loaded once per worker per (path, content)."""
    from occlusion_cli.learn.modelfile import load_model

    return load_model(path)


def check_available(options: Mapping[str, Any]) -> None:
    """Raise now (not once per recording) if the chain cannot run with these options: no model
    file (:class:`BatchError`) or an unreadable one (:class:`~occlusion_cli.errors.ModelFileError`),
    bad segmentation parameters (:class:`~occlusion_cli.errors.ConfigError`)."""
    if not options.get("model_path"):
        raise BatchError("the classification chain needs a model file (--model)")
    _load_model(options["model_path"], options.get("model_hash") or "")
    segment_params(options)


def segment_params(options: Mapping[str, Any]) -> SegmentParams:
    """The :class:`~occlusion_cli.segment.params.SegmentParams` of the options' ``segment``
    table; an unknown name raises :class:`~occlusion_cli.errors.ConfigError`."""
    values = dict(options.get("segment") or {})
    known = {f.name for f in dataclasses.fields(SegmentParams)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"unknown segmentation parameter(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    return SegmentParams(**values)


def process_recording(frames: Iterable[tuple[int, PointCloud]], context: Any) -> Any:
    """Segment -> describe -> classify every frame of a recording
    (:func:`occlusion_cli.pipeline.classify_frame`), then fuse segments into objects.

    ``context.options`` keys: ``model_path`` and ``model_hash`` (required), ``segment`` (a dict of
    :class:`~occlusion_cli.segment.params.SegmentParams` fields), ``fusion_rule`` (``log`` or
    ``vote``). Returns :class:`~occlusion_cli.batch.tasks.RecordingTables`.
    """
    from occlusion_cli.batch.columns import SegmentColumns
    from occlusion_cli.batch.tasks import RecordingTables
    from occlusion_cli.errors import InputError
    from occlusion_cli.track.recording import FusionSettings, RecordingTracker

    options = context.options
    model = _load_model(options["model_path"], options.get("model_hash") or "")
    params = segment_params(options)
    classes = [str(c) for c in model.classes]
    fuser = RecordingTracker(classes, FusionSettings(rule=str(options.get("fusion_rule", DEFAULT_FUSION_RULE))), model=model)
    frame_rows: list[dict[str, Any]] = []
    segments = SegmentColumns(classes, model.descriptor.min_points)
    position_frames: set[str] = set()
    annotated = _annotated_writer(context, classes) if options.get("write_mcap") else None
    aimer = None
    try:
        for index, cloud in frames:
            found = classify_frame(cloud, model, params)
            try:
                observed, assigned = fuser.add(index, cloud, found)
            except InputError:  # frames with and without poses
                raise BatchError(f"{context.recording.path}: frames are in different frames (some with world "
                                 "poses, some without); cannot fuse objects") from None
            segments.add_frame(index, cloud, found, {o.segment_id: o.completeness for o in observed.observations},
                               assigned)
            position_frames.add("world" if cloud.world_pose is not None else (cloud.frame_id or "sensor"))
            frame_rows.append(frame_row(index, cloud, n_segments=len(found.segmentation.clusters),
                                        n_finite=found.segmentation.finite_count))
            if annotated is not None:
                from occlusion_cli.track.overlay import frame_overlays, recording_aimer

                if aimer is None:
                    aimer = recording_aimer(context.recording.path)
                ids = [int(i) for i in found.ids]
                annotated.write_frame(
                    cloud,
                    found.segmentation.labels,
                    segment_classes=dict(zip(ids, (str(label) for label in found.labels), strict=True)),
                    segment_scores=dict(zip(ids, (float(c) for c in found.confidences), strict=True)),
                    **frame_overlays(fuser, aimer, cloud, found, assigned),
                )
    except BaseException as exc:
        if annotated is not None:
            annotated.abort(type(exc), exc, exc.__traceback__)
        raise
    if annotated is not None:
        annotated.close()
    if len(position_frames) > 1:
        # Mixed frames (some clouds with poses, some without) cannot be fused meaningfully.
        raise BatchError(f"{context.recording.path}: frames are in different frames ({', '.join(sorted(position_frames))}); cannot fuse objects")
    objects = fuser.objects(include_tentative=True)
    position_frame = next(iter(position_frames), "")
    return RecordingTables(
        frames=frames_table(frame_rows),
        segments=segments.table({o.track_id for o in objects}, segments_schema(classes)),
        objects=_table(objects_rows(objects, classes, position_frame), objects_schema(classes)),
    )


ANNOTATED_MCAP_NAME = "annotated.mcap"


def _annotated_writer(context: Any, classes: Sequence[str]) -> Any:
    """The annotated-MCAP writer of a recording (Foxglove-ready segments and classes), writing
    into the recording's temporary folder."""
    from occlusion_cli.io.mcap.writer import ResultMCAPWriter

    return ResultMCAPWriter(context.work_dir / ANNOTATED_MCAP_NAME, class_names=list(classes), background_label=-1)
