"""`occlude segment FILE... --out DIR`: Euclidean segmentation of PCD frames.

Writes one labeled PCD per input (every input field kept, plus an int32 ``cluster`` field,
-1 = in no cluster) and prints a JSON summary on stdout: per file the clusters (point count,
centroid, bounding box), stage counts and timings, and, with ``--truth-field``, scores against
the ground truth per file and over all files.

Every input's PCD header is checked before the first output is written, so a broken later
frame leaves nothing behind; data that is damaged past a valid header stops the command at
that frame, after the earlier frames' outputs are written.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

import click

from occlusion_cli.cli.options import check_pcd_inputs, outputs_per_input, segment_options
from occlusion_cli.segment.params import SegmentParams

log = logging.getLogger(__name__)


@click.command("segment")
@click.argument(
    "files", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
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
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
def segment(
    files: tuple[Path, ...],
    out_dir: Path,
    segment_params: SegmentParams,
    truth_field: str | None,
    background: str,
    merge_parts: bool,
    overwrite: bool,
) -> None:
    """Find the objects in PCD frames: range crop, optional voxel grid, support-plane removal
    and Euclidean clustering (PCL's semantics). Prints a JSON summary on stdout."""
    import numpy as np

    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.errors import ConfigError, InputError, MissingFieldError
    from occlusion_cli.io.pcd import read_pcd, read_pcd_header, write_pcd
    from occlusion_cli.segment.pipeline import segment_cloud
    from occlusion_cli.segment.scoring import combine_reports, parse_label_set, score_segmentation

    background_set = None
    if truth_field is not None:
        try:
            background_set = parse_label_set(background)
        except ConfigError as exc:
            raise click.BadParameter(str(exc), param_hint="--background") from None

    outputs = outputs_per_input(files, out_dir, ".clusters.pcd", overwrite)
    check_pcd_inputs(files)

    results: list[dict[str, Any]] = []
    reports = []
    for source, target in zip(files, outputs, strict=True):
        t0 = time.perf_counter()
        cloud = read_pcd(source)
        t_read = time.perf_counter() - t0
        truth = None
        if truth_field is not None:
            try:
                truth = cloud.field(truth_field)
            except MissingFieldError as exc:
                raise InputError(source, f"--truth-field {truth_field}: {exc}") from None
            if truth.ndim != 1:
                raise InputError(source, f"truth field {truth_field!r} has COUNT > 1")
            if truth.dtype.kind == "f":
                if not np.all(np.isfinite(truth)) or not np.all(truth == np.round(truth)):
                    raise InputError(source, f"truth field {truth_field!r} is not integer-valued")
        seg = segment_cloud(cloud, segment_params)
        for warning in seg.warnings:
            log.warning("%s: %s", source, warning)
        if "cluster" in cloud.fields:
            log.warning("%s: replacing its existing 'cluster' field", source)
        t1 = time.perf_counter()
        # the input's fields in its order, the cluster field appended
        write_pcd(target, cloud.with_fields(cluster=seg.labels), encoding="binary_compressed",
                  field_order=read_pcd_header(source).fields)
        t_write = time.perf_counter() - t1
        entry: dict[str, Any] = {"path": str(source), "output": str(target)}
        entry["shape"] = list(cloud.shape) if cloud.shape else None
        summary = seg.summary()
        summary["timings_s"] = {"read": t_read, **summary["timings_s"], "write": t_write}
        entry.update(summary)
        if truth is not None:
            report = score_segmentation(
                seg.labels, truth, background_set or (), merge_parts, valid=cloud.finite_mask()
            )
            reports.append(report)
            entry["score"] = report.to_dict()
        log.info("%s: %d clusters -> %s", source, len(seg.clusters), target)
        results.append(entry)

    out: dict[str, Any] = {
        "params": dataclasses.asdict(segment_params),
        "files": results,
    }
    if truth_field is not None:
        out["truth"] = {"field": truth_field, "background": background, "merge_parts": merge_parts}
        out["overall_score"] = combine_reports(reports).to_dict(with_segments=False)
    echo_json(out)
