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
    read_ahead_option,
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
@click.option("--fuse", is_flag=True,
              help="Track the segments across the frames of each INPUT (a folder with poses.csv, or a "
              "recording with tf) and fuse their classes per object; the JSON lists the objects with "
              "their fused class, confidence, views and angle swept, and --mcap shows the tracks and "
              "the aiming circle (docs/study.md).")
@click.option("--rule", type=click.Choice(["log", "vote"]), default="log", show_default=True,
              help="With --fuse: weighted sum of log-probabilities, or weighted majority vote.")
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
@resume_option
@read_ahead_option
def classify(model_path: Path, files: tuple[Path, ...], out_dir: Path | None, mcap_path: Path | None,
             segment_params: SegmentParams, topic: str | None, rgbd: Any, fuse: bool, rule: str,
             overwrite: bool, resume: bool, read_ahead: int | None) -> None:
    """Segment each frame of the INPUTs (PCD files, folders of PCD frames, MCAP recordings)
    and label every segment with MODEL's classes and probabilities; with --fuse, track the
    objects across each INPUT's frames and fuse their classes."""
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
    if resume and fuse:
        raise click.UsageError("--fuse tracks every frame in order; it cannot --resume")
    if mcap_path is not None:
        check_writable(mcap_path, overwrite or resume)
    kinds = check_frame_inputs(files, topic, rgbd, poses_throughout=fuse)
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
    fusion = _Fusion(classes, trained, rule) if fuse else None
    with contextlib.ExitStack() as stack:
        results_mcap = None
        if mcap_path is not None:
            from occlusion_cli.io.mcap.writer import ResultMCAPWriter

            # an exception leaves no file: the writer drops its temporary file on the way out
            results_mcap = stack.enter_context(ResultMCAPWriter(mcap_path, class_names=classes, overwrite=True))
        for source, frame in iter_input_frames(files, topic, rgbd, read_ahead):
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
            tracked = None if fusion is None else fusion.add(source, cloud, found, record, results_mcap is not None)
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
                    **(tracked or {}),
                )
            frames.append(entry)
    echo_json({"model": str(model_path), "classes": classes, "frames": frames,
               **({"recordings": fusion.results()} if fusion is not None else {}),
               **({"mcap": str(mcap_path)} if mcap_path else {})})


class _Fusion:
    """--fuse: one recording tracker per INPUT, and what the results MCAP shows of it."""

    def __init__(self, classes: list[str], model: Any, rule: str) -> None:
        from occlusion_cli.track.recording import FusionSettings

        self.classes, self.model, self.settings = classes, model, FusionSettings(rule=rule)
        self.fusers: dict[Path, Any] = {}
        self.aimers: dict[Path, Any] = {}
        self.counts: dict[Path, int] = {}

    def add(self, source: Path, cloud: Any, found: Any, record: dict[str, Any], overlays: bool) -> dict[str, Any] | None:
        """Track one frame; mark its segment records with their tracks; the MCAP overlays."""
        from occlusion_cli.track.overlay import frame_overlays, recording_aimer
        from occlusion_cli.track.recording import RecordingTracker

        if source not in self.fusers:
            self.fusers[source] = RecordingTracker(self.classes, self.settings, model=self.model)
            self.counts[source] = 0
        fuser = self.fusers[source]
        from occlusion_cli.errors import InputError

        try:
            _observed, assigned = fuser.add(self.counts[source], cloud, found)
        except InputError as exc:  # frames with and without poses: name the input
            raise InputError(source, exc.problem) from None
        self.counts[source] += 1
        for seg in record["segments"]:
            links = assigned.get(int(seg["id"]), [])
            if links:
                seg["track_role"] = links[0][1]
                if links[0][1] == "merge":
                    seg["merged_tracks"] = [t for t, _ in links]
                else:
                    seg["track"] = links[0][0]
        if not overlays:
            return None
        if source not in self.aimers:
            self.aimers[source] = recording_aimer(source)
        return frame_overlays(fuser, self.aimers[source], cloud, found, assigned)

    def results(self) -> list[dict[str, Any]]:
        """Per INPUT: its objects (tracks with their fused classes) and the tracker's events."""
        out = []
        for source, fuser in self.fusers.items():
            events: dict[str, int] = {}
            for e in fuser.tracker.events:
                events[e.kind] = events.get(e.kind, 0) + 1
            out.append({"input": str(source), "frames": self.counts[source], "fusion_rule": self.settings.rule,
                        "objects": [o.to_dict(self.classes) for o in fuser.objects(include_tentative=True)],
                        "tracking_events": events})
        return out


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
