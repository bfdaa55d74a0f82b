"""The batch's processing chain and the shape of its tables.

For every frame of a recording: segment, describe each segment by its covariance descriptor,
classify it with the model (all three by :func:`occlusion_cli.pipeline.classify_frame`); then fuse the classified segments of all frames into objects:
a segment joins the nearest object whose mean position is within ``object_radius_m`` (world
frame when the frames carry ``world_pose``, else the clouds' own frame), at most one segment
per object and frame, and an object's class is the majority of its segments' labels, ties
going to the higher mean class probability (several views vote, which is the point of
circling the objects).

Tables (pyarrow; column units in names):

- frames: ``frame_index`` int32, ``stamp_ns`` int64, ``frame_id`` str, ``n_points`` int64,
  ``n_finite`` int64, ``n_segments`` int32.
- segments: ``frame_index``, ``segment_id`` int32, ``n_points`` int64, ``centroid_x_m``,
  ``centroid_y_m``, ``centroid_z_m`` (cloud frame), ``position_x_m`` .. ``position_z_m``
  (fusion frame), ``object_id`` int32 (null if unclassified), ``descriptor`` list<float64>
  (d (d + 1) / 2 numbers, null if the segment could not be described), ``label`` str,
  ``confidence`` float64, ``prob_<class>`` float64 per model class, ``skipped`` str (why a
  segment has no descriptor, else null).
- objects: ``object_id`` int32, ``n_frames`` int32, ``first_frame``, ``last_frame`` int32,
  ``position_x_m`` .. ``position_z_m`` (mean, fusion frame), ``position_frame`` str,
  ``label`` str, ``votes`` int32 (segments that said ``label``), ``confidence`` float64 (mean
  probability of ``label``), ``prob_<class>`` float64 (mean over the object's segments).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import BatchError, ConfigError
from occlusion_cli.pipeline import FrameClassification, classify_frame
from occlusion_cli.segment.params import SegmentParams

DEFAULT_OBJECT_RADIUS_M = 0.10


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
        ("n_frames", pa.int32()),
        ("first_frame", pa.int32()),
        ("last_frame", pa.int32()),
        ("position_x_m", pa.float64()),
        ("position_y_m", pa.float64()),
        ("position_z_m", pa.float64()),
        ("position_frame", pa.string()),
        ("label", pa.string()),
        ("votes", pa.int32()),
        ("confidence", pa.float64()),
    ]
    fields += [(name, pa.float64()) for name in _prob_columns(classes)]
    return pa.schema(fields, metadata={"classes": ",".join(classes)})


def _table(rows: Sequence[Mapping[str, Any]], schema):
    import pyarrow as pa

    return pa.Table.from_pydict({name: [row.get(name) for row in rows] for name in schema.names}, schema=schema)


def frame_row(index: int, cloud: PointCloud, n_segments: int) -> dict[str, Any]:
    """The frames-table row of one frame."""
    from occlusion_cli import _kernels

    # the finite points counted in one compiled pass (numpy's isfinite + all costs ~1.5 ms a VGA frame)
    n_finite = int(np.count_nonzero(_kernels.range_mask(cloud.points, -np.inf, np.inf)))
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
# Fusing segments across frames into objects


def fuse_objects(
    frame_index: np.ndarray,
    positions: np.ndarray,
    radius_m: float = DEFAULT_OBJECT_RADIUS_M,
) -> np.ndarray:
    """Assign classified segments of many frames to objects.

    Parameters
    ----------
    frame_index : ndarray of int, shape (n,), frame of each segment, non-decreasing
    positions : ndarray, shape (n, 3), segment positions in one common frame (metres)
    radius_m : a segment joins the nearest object whose running mean position is closer than
        this, unless that object already has a segment from the same frame.

    Returns
    -------
    object_id : ndarray of int32, shape (n,), 0, 1, ... in order of first appearance.
    """
    n = len(frame_index)
    if positions.shape != (n, 3):
        raise ValueError("frame_index and positions must have the same length")
    if radius_m <= 0 or not np.isfinite(radius_m):
        raise BatchError(f"object radius must be a positive number of metres, not {radius_m}")
    object_id = np.full(n, -1, dtype=np.int32)
    # Running sums, counts and last frame of every object so far (at most n objects). The
    # distances to all objects are computed at once: a run without world poses from a moving
    # camera makes new objects every frame, and a loop over them would be quadratic in Python.
    sums = np.zeros((n, 3), dtype=np.float64)
    counts = np.zeros(n, dtype=np.int64)
    last_frame = np.zeros(n, dtype=np.int64)
    k_objects = 0
    for i in range(n):
        best = -1
        if k_objects:
            d = np.linalg.norm(sums[:k_objects] / counts[:k_objects, None] - positions[i], axis=1)
            d[last_frame[:k_objects] == frame_index[i]] = np.inf
            nearest = int(np.argmin(d))
            if d[nearest] < radius_m:
                best = nearest
        if best < 0:
            best = k_objects
            k_objects += 1
        sums[best] += positions[i]
        counts[best] += 1
        last_frame[best] = frame_index[i]
        object_id[i] = best
    return object_id


def objects_rows(segment_rows: Sequence[Mapping[str, Any]], classes: Sequence[str], position_frame: str) -> list[dict[str, Any]]:
    """One row per object from segment rows that carry ``object_id`` and probabilities."""
    by_object: dict[int, list[Mapping[str, Any]]] = {}
    for row in segment_rows:
        if row.get("object_id") is not None:
            by_object.setdefault(int(row["object_id"]), []).append(row)
    rows = []
    prob_names = _prob_columns(classes)
    for oid in sorted(by_object):
        members = by_object[oid]
        probs = np.array([[m[p] for p in prob_names] for m in members], dtype=np.float64).mean(axis=0)
        pos = np.array([[m["position_x_m"], m["position_y_m"], m["position_z_m"]] for m in members]).mean(axis=0)
        frames = [int(m["frame_index"]) for m in members]
        votes = np.array([sum(1 for m in members if m.get("label") == c) for c in classes])
        # Majority of the per-view labels; ties go to the higher mean probability. (Hard votes,
        # not the arg-max of mean probabilities: Platt probabilities of a model trained on few
        # samples can sit near 1/k while its decisions are right.)
        best = max(range(len(classes)), key=lambda c: (votes[c], probs[c]))
        row = {
            "object_id": oid,
            "n_frames": len(set(frames)),
            "first_frame": min(frames),
            "last_frame": max(frames),
            "position_x_m": float(pos[0]),
            "position_y_m": float(pos[1]),
            "position_z_m": float(pos[2]),
            "position_frame": position_frame,
            "label": classes[best],
            "votes": int(votes[best]),
            "confidence": float(probs[best]),
        }
        row.update({name: float(v) for name, v in zip(prob_names, probs, strict=True)})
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


def _segment_rows(index: int, cloud: PointCloud, found: FrameClassification, min_points: int) -> list[dict[str, Any]]:
    """The segments-table rows of one classified frame, in cluster order."""
    prob_names = _prob_columns(found.classes)
    row_of = {int(i): k for k, i in enumerate(found.ids)}
    confidences = found.confidences
    to_world = cloud.world_pose
    rows = []
    for info in found.segmentation.clusters:
        centroid = np.asarray(info.centroid, dtype=np.float64)
        position = centroid if to_world is None else to_world[:3, :3] @ centroid + to_world[:3, 3]
        row: dict[str, Any] = {
            "frame_index": index,
            "segment_id": info.id,
            "n_points": info.point_count,
            "centroid_x_m": float(centroid[0]),
            "centroid_y_m": float(centroid[1]),
            "centroid_z_m": float(centroid[2]),
            "position_x_m": float(position[0]),
            "position_y_m": float(position[1]),
            "position_z_m": float(position[2]),
        }
        k = row_of.get(info.id)
        if k is None:
            row["skipped"] = f"fewer than {min_points} points with valid features"
        else:
            row.update(
                descriptor=[float(v) for v in found.vectors[k]],
                label=str(found.labels[k]),
                confidence=float(confidences[k]),
                **{name: float(v) for name, v in zip(prob_names, found.probabilities[k], strict=True)},
            )
        rows.append(row)
    return rows


def process_recording(frames: Iterable[tuple[int, PointCloud]], context: Any) -> Any:
    """Segment -> describe -> classify every frame of a recording
    (:func:`occlusion_cli.pipeline.classify_frame`), then fuse segments into objects.

    ``context.options`` keys: ``model_path`` and ``model_hash`` (required), ``segment`` (a dict of
    :class:`~occlusion_cli.segment.params.SegmentParams` fields), ``object_radius_m``.
    Returns :class:`~occlusion_cli.batch.tasks.RecordingTables`.
    """
    from occlusion_cli.batch.tasks import RecordingTables

    options = context.options
    model = _load_model(options["model_path"], options.get("model_hash") or "")
    params = segment_params(options)
    radius_m = float(options.get("object_radius_m", DEFAULT_OBJECT_RADIUS_M))
    classes = [str(c) for c in model.classes]
    frame_rows: list[dict[str, Any]] = []
    segment_rows: list[dict[str, Any]] = []
    position_frames: set[str] = set()
    annotated = _annotated_writer(context, classes) if options.get("write_mcap") else None
    try:
        for index, cloud in frames:
            found = classify_frame(cloud, model, params)
            rows = _segment_rows(index, cloud, found, model.descriptor.min_points)
            segment_rows += rows
            position_frames.add("world" if cloud.world_pose is not None else (cloud.frame_id or "sensor"))
            frame_rows.append(frame_row(index, cloud, n_segments=len(found.segmentation.clusters)))
            if annotated is not None:
                named = [r for r in rows if r.get("label") is not None]
                annotated.write_frame(
                    cloud,
                    found.segmentation.labels,
                    segment_classes={int(r["segment_id"]): r["label"] for r in named},
                    segment_scores={int(r["segment_id"]): r["confidence"] for r in named},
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
    classified = [r for r in segment_rows if r.get("label") is not None]
    if classified:
        object_id = fuse_objects(
            np.array([r["frame_index"] for r in classified]),
            np.array([[r["position_x_m"], r["position_y_m"], r["position_z_m"]] for r in classified]),
            radius_m,
        )
        for r, oid in zip(classified, object_id, strict=True):
            r["object_id"] = int(oid)
    position_frame = next(iter(position_frames), "")
    return RecordingTables(
        frames=frames_table(frame_rows),
        segments=_table(segment_rows, segments_schema(classes)),
        objects=_table(objects_rows(classified, classes, position_frame), objects_schema(classes)),
    )


ANNOTATED_MCAP_NAME = "annotated.mcap"


def _annotated_writer(context: Any, classes: Sequence[str]) -> Any:
    """The annotated-MCAP writer of a recording (Foxglove-ready segments and classes), writing
    into the recording's temporary folder."""
    from occlusion_cli.io.mcap.writer import ResultMCAPWriter

    return ResultMCAPWriter(context.work_dir / ANNOTATED_MCAP_NAME, class_names=list(classes), background_label=-1)
