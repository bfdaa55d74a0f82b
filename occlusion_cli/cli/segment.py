"""`occlude segment INPUT... --out DIR`: Euclidean segmentation of frames.

INPUT is a PCD frame, a folder of PCD frames (with its ``poses.csv``) or an MCAP recording
(every cloud of its point-cloud topic), read through the one entry point
(:mod:`occlusion_cli.cli.frame_inputs`). Writes one labeled PCD per frame (every input field
kept, plus an int32 ``cluster`` field, -1 = in no cluster) and prints a JSON summary on
stdout: per frame the clusters (point count, centroid, bounding box), stage counts and
timings, where it came from (stamp, log time, frame_id; topic and index for a recording), and,
with ``--truth-field``, scores against the ground truth per frame and over all frames.

Every input is checked before the first output is written, so a broken later frame leaves
nothing behind; data that is damaged past a valid header stops the command at that frame,
after the earlier frames' outputs are written. ``--resume`` then keeps those outputs (their
settings and input are checked) and finishes the rest; stdout is one complete JSON document
or nothing.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

import click

from occlusion_cli.cli.frame_inputs import (
    FrameOutputs,
    check_frame_inputs,
    frame_label,
    frame_source_options,
    input_field_order,
    iter_input_frames,
    read_ahead_option,
    source_record,
)
from occlusion_cli.cli.options import resume_option, segment_options
from occlusion_cli.segment.params import SegmentParams

log = logging.getLogger(__name__)


@click.command("segment")
@click.argument("files", metavar="INPUT...", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Directory for the labeled clouds (<name>.clusters.pcd); created if missing.",
)
@segment_options
@click.option(
    "--truth-field",
    default=None,
    help="Per-point ground-truth field (e.g. label in mOSD) to score the result against.",
)
@click.option(
    "--background",
    default="0-9",
    show_default=True,
    help="Truth values that are not segments (mOSD: 0 invalid, 1-9 table); "
    "comma-separated integers and ranges a-b.",
)
@click.option(
    "--merge-parts",
    is_flag=True,
    help="Score per object (truth // 10 for values >= 10, mOSD's object id) instead of "
    "per disjoint part (the raw truth value, the default).",
)
@frame_source_options
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
@resume_option
@read_ahead_option
def segment(
    files: tuple[Path, ...],
    out_dir: Path,
    segment_params: SegmentParams,
    truth_field: str | None,
    background: str,
    merge_parts: bool,
    topic: str | None,
    rgbd: Any,
    overwrite: bool,
    resume: bool,
    read_ahead: int | None,
) -> None:
    """Find the objects in frames (PCD files, folders of PCD frames, MCAP recordings): range
    crop, optional voxel grid, support-plane removal and Euclidean clustering (PCL's
    semantics). Prints a JSON summary on stdout."""
    import numpy as np

    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.errors import ConfigError, InputError, MissingFieldError
    from occlusion_cli.segment.pipeline import segment_cloud
    from occlusion_cli.segment.scoring import combine_reports, parse_label_set, score_segmentation

    background_set = None
    if truth_field is not None:
        try:
            background_set = parse_label_set(background)
        except ConfigError as exc:
            raise click.BadParameter(str(exc), param_hint="--background") from None

    kinds = check_frame_inputs(files, topic, rgbd)
    outputs = FrameOutputs(out_dir, ".clusters.pcd", {
        "command": "segment", "params": dataclasses.asdict(segment_params), "truth_field": truth_field,
        "background": background, "merge_parts": merge_parts, "topic": topic,
        **({"rgbd": dataclasses.asdict(rgbd)} if rgbd is not None else {}),
    }, overwrite=overwrite, resume=resume)
    outputs.check(files, kinds)

    results: list[dict[str, Any]] = []
    reports = []
    replaced: set[Path] = set()  # inputs whose frames had a 'cluster' field already
    t0 = time.perf_counter()
    for source, frame in iter_input_frames(files, topic, rgbd, read_ahead):
        t_read = time.perf_counter() - t0
        cloud = frame.cloud
        where = frame.file or source
        target = outputs.name(source, frame)
        previous = outputs.previous(target, source, frame)
        if previous is not None:
            results.append(previous)
            if truth_field is not None and "score" in previous:
                reports.append(_report_of(previous["score"]))
            t0 = time.perf_counter()
            continue
        truth = None
        if truth_field is not None:
            try:
                truth = cloud.field(truth_field)
            except MissingFieldError as exc:
                raise InputError(where, f"--truth-field {truth_field}: {exc}") from None
            if truth.ndim != 1:
                raise InputError(where, f"truth field {truth_field!r} has COUNT > 1")
            if truth.dtype.kind == "f":
                if not np.all(np.isfinite(truth)) or not np.all(truth == np.round(truth)):
                    raise InputError(where, f"truth field {truth_field!r} is not integer-valued")
        seg = segment_cloud(cloud, segment_params)
        for warning in seg.warnings:
            log.warning("%s: %s", frame_label(source, frame), warning)
        if "cluster" in cloud.fields and source not in replaced:  # once an input, not every frame
            replaced.add(source)
            log.warning("%s: replacing its existing 'cluster' field (said once for this input)",
                        frame_label(source, frame))
        entry: dict[str, Any] = {"path": str(source), "frame": frame.name, "output": str(target),
                                 "source": source_record(frame)}
        entry["shape"] = list(cloud.shape) if cloud.shape else None
        summary = seg.summary()
        entry.update(summary)
        if truth is not None:
            report = score_segmentation(
                seg.labels, truth, background_set or (), merge_parts, valid=cloud.finite_mask()
            )
            reports.append(report)
            entry["score"] = report.to_dict()
        t1 = time.perf_counter()
        entry["timings_s"] = {"read": t_read, **summary["timings_s"]}
        # the input's fields in its order, the cluster field appended
        outputs.write(target, source, frame, cloud.with_fields(cluster=seg.labels), entry,
                      field_order=input_field_order(frame))
        entry["timings_s"]["write"] = time.perf_counter() - t1
        log.info("%s: %d clusters -> %s", frame.name, len(seg.clusters), target)
        results.append(entry)
        t0 = time.perf_counter()
    if outputs.reused:
        log.info("--resume: kept %d complete output(s) of an earlier run", outputs.reused)

    out: dict[str, Any] = {
        "params": dataclasses.asdict(segment_params),
        "files": results,
    }
    if truth_field is not None:
        out["truth"] = {"field": truth_field, "background": background, "merge_parts": merge_parts}
        out["overall_score"] = combine_reports(reports).to_dict(with_segments=False)
    echo_json(out)


def _report_of(score: dict[str, Any]) -> Any:
    """The score report of a resumed frame, rebuilt from its JSON record (precision is
    matched / clusters, so the matched counts come back exactly)."""
    from occlusion_cli.segment.scoring import THRESHOLDS, ScoreReport, SegmentScore

    keys = {t: f"iou{int(round(t * 100))}" for t in THRESHOLDS}
    clusters = int(score["clusters"])
    return ScoreReport(
        segments=[SegmentScore(**s) for s in score["per_segment"]],
        n_clusters=clusters,
        found={t: int(score[k]["found"]) for t, k in keys.items()},
        matched_clusters={t: round(float(score[k]["precision"]) * clusters) if clusters else 0
                          for t, k in keys.items()},
        merges=int(score["merges"]),
        splits=int(score["splits"]),
    )
