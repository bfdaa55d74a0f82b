"""`occlude classify MODEL INPUT... --out DIR`: segment frames and name every segment.

INPUT is a PCD frame, a folder of PCD frames (with its ``poses.csv``) or an MCAP recording
(every cloud of its point-cloud topic), read through the one entry point
(:mod:`occlusion_cli.cli.frame_inputs`). Per frame: Euclidean segmentation (the options of
`occlude segment`), normals once over the filtered cloud (in range, plane removed), one
covariance descriptor per cluster, then the SVM's label and class probabilities. Prints JSON
(per frame: where it came from, and per segment: id, point count, centroid, class, probability
of that class, probabilities of all classes) and writes ``<name>.classified.pcd`` with every
input field plus int32 ``cluster`` (-1 = none) and int32 ``class`` (index into the model's
classes, listed in the JSON; -1 = not classified). With ``--mcap FILE`` the same results go to
one MCAP that Foxglove opens as it is, on the source's timeline: every result message has the
source message's log time, the cloud's stamp and its frame_id (docs/mcap.md). ``--out`` may be
left out when ``--mcap`` is given.

Every input is checked before the first output is written, so a broken later frame leaves
nothing behind (the MCAP is never left by a failed run); data that is damaged past a valid
header stops the command at that frame, after the earlier frames' outputs. ``--resume`` then
keeps those outputs (settings, model and input checked) and finishes the rest, rewriting the
MCAP from all frames.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from occlusion_cli.cli.frame_inputs import (
    FrameOutputs,
    check_frame_inputs,
    file_sha256,
    frame_label,
    frame_source_options,
    input_field_order,
    iter_input_frames,
    source_record,
)
from occlusion_cli.cli.options import check_writable, resume_option, segment_options
from occlusion_cli.segment.params import SegmentParams

if TYPE_CHECKING:
    from occlusion_cli.pipeline import FrameClassification

log = logging.getLogger(__name__)


@click.command("classify")
@click.argument("model_path", metavar="MODEL", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("files", metavar="INPUT...", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for <name>.classified.pcd files (optional with --mcap).")
@click.option("--mcap", "mcap_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the results of every frame to this MCAP for Foxglove: clouds coloured "
              "by segment and by class, a box and label per segment, on the source's timeline (docs/mcap.md).")
@segment_options
@frame_source_options
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
@resume_option
def classify(model_path: Path, files: tuple[Path, ...], out_dir: Path | None, mcap_path: Path | None,
             segment_params: SegmentParams, topic: str | None, rgbd: Any, overwrite: bool, resume: bool) -> None:
    """Segment each frame of the INPUTs (PCD files, folders of PCD frames, MCAP recordings)
    and label every segment with MODEL's classes and probabilities."""
    import contextlib

    import numpy as np

    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.errors import DescriptorError, InputError, MissingFieldError
    from occlusion_cli.learn.modelfile import load_model
    from occlusion_cli.pipeline import classify_frame

    if out_dir is None and mcap_path is None:
        raise click.UsageError("give --out DIR, --mcap FILE, or both")
    if resume and out_dir is None:
        raise click.UsageError("--resume keeps the per-frame outputs of --out; give --out")
    if mcap_path is not None:
        check_writable(mcap_path, overwrite or resume)
    kinds = check_frame_inputs(files, topic, rgbd)
    outputs = None
    if out_dir is not None:
        outputs = FrameOutputs(out_dir, ".classified.pcd", {
            "command": "classify", "params": dataclasses.asdict(segment_params), "topic": topic,
            **({"rgbd": dataclasses.asdict(rgbd)} if rgbd is not None else {}),
            "model_sha256": file_sha256(model_path),
        }, overwrite=overwrite, resume=resume)
        outputs.check(files, kinds)
    trained = load_model(model_path)
    classes = [str(c) for c in trained.estimator.classes_.tolist()]
    frames = []
    with contextlib.ExitStack() as stack:
        results_mcap = None
        if mcap_path is not None:
            from occlusion_cli.io.mcap.writer import ResultMCAPWriter

            # an exception leaves no file: the writer drops its temporary file on the way out
            results_mcap = stack.enter_context(ResultMCAPWriter(mcap_path, class_names=classes, overwrite=True))
        for source, frame in iter_input_frames(files, topic, rgbd):
            cloud = frame.cloud
            target = None if outputs is None else outputs.name(source, frame)
            previous = None if outputs is None or target is None else outputs.previous(target, source, frame)
            if previous is not None and target is not None:
                frames.append(previous)
                if results_mcap is not None:
                    _write_previous(results_mcap, target, previous)
                continue
            try:
                found = classify_frame(cloud, trained, segment_params)
            except (MissingFieldError, DescriptorError) as exc:  # e.g. a colour model, a colourless frame
                raise InputError(frame.file or source, str(exc)) from None
            record = frame_record(found)
            for warning in found.segmentation.warnings:
                log.warning("%s: %s", frame_label(source, frame), warning)
            labels = found.segmentation.labels.astype(np.int32)
            if record["unclassified_clusters"]:
                log.warning("%s: clusters %s have too few valid points to describe", frame_label(source, frame),
                            record["unclassified_clusters"])
            entry = {"file": str(source), "frame": frame.name, "source": source_record(frame),
                     **({"out": str(target)} if target is not None else {}), **record}
            if outputs is not None and target is not None:
                outputs.write(target, source, frame,
                              cloud.with_fields(cluster=labels, **{"class": found.point_classes()}), entry,
                              field_order=input_field_order(frame))  # input order, new fields last
            if results_mcap is not None:
                results_mcap.write_frame(
                    cloud, labels,
                    segment_classes={s["id"]: s["class"] for s in record["segments"]},
                    segment_scores={s["id"]: s["probability"] for s in record["segments"] if "probability" in s},
                )
            frames.append(entry)
    echo_json({"model": str(model_path), "classes": classes, "frames": frames,
               **({"mcap": str(mcap_path)} if mcap_path else {})})


def _write_previous(writer: Any, output: Path, record: dict[str, Any]) -> None:
    """Write a resumed frame's results to the MCAP from its output PCD and record."""
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(output)
    src = record.get("source") or {}
    cloud = cloud.replace(stamp_ns=int(src.get("stamp_ns") or 0), frame_id=str(src.get("frame_id") or ""),
                          log_time_ns=src.get("log_time_ns"))
    writer.write_frame(
        cloud, cloud.field("cluster"),
        segment_classes={s["id"]: s["class"] for s in record["segments"]},
        segment_scores={s["id"]: s["probability"] for s in record["segments"] if "probability" in s},
    )


def frame_record(found: FrameClassification) -> dict[str, Any]:
    """The JSON record of one classified frame: clusters, and per described segment its id,
    point count, centroid, class and (for a calibrated model) the class probabilities."""
    seg = found.segmentation
    segments = []
    for row, seg_id in enumerate(found.ids.tolist()):
        info = seg.clusters[seg_id]
        entry: dict[str, Any] = {"id": info.id, "n_points": info.point_count, "centroid_m": info.centroid,
                                 "class": str(found.labels[row])}
        if found.calibrated:
            entry["probability"] = float(found.confidences[row])
            entry["probabilities"] = dict(zip(found.classes, found.probabilities[row].tolist(), strict=True))
        segments.append(entry)
    return {"n_clusters": len(seg.clusters), "unclassified_clusters": found.skipped_ids,
            "segments": segments, "seconds": round(found.seconds, 3), "method": seg.method,
            "warnings": list(seg.warnings)}
