"""`occlude segment FILE... --out DIR`: Euclidean segmentation of PCD frames.

Writes one labeled PCD per input (every input field kept, plus an int32 ``cluster`` field,
-1 = in no cluster) and prints a JSON summary on stdout: per file the clusters (point count,
centroid, bounding box), stage counts and timings, and, with ``--truth-field``, scores against
the ground truth per file and over all files.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import click

from occlusion_cli.segment.params import SegmentParams

log = logging.getLogger(__name__)

_D = SegmentParams()


def _output_path(out_dir: Path, source: Path) -> Path:
    return out_dir / f"{source.stem}.clusters.pcd"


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
@click.option(
    "--min-range",
    type=click.FloatRange(min=0),
    default=_D.min_range_m,
    show_default=True,
    help="Near limit of the crop along the sensor's optical axis (z), metres. "
    "0.8 is the Xtion's near limit; tabletop scenes closer than that need 0.",
)
@click.option(
    "--max-range",
    type=click.FloatRange(min=0, min_open=True),
    default=_D.max_range_m,
    show_default=True,
    help="Far limit of the crop along the optical axis, metres.",
)
@click.option(
    "--voxel",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Voxel-grid side in metres before plane fit and clustering (default: none). "
    "Every input point takes its voxel's label.",
)
@click.option(
    "--plane/--no-plane",
    "remove_plane",
    default=_D.remove_plane,
    show_default=True,
    help="Remove the dominant plane (table, floor) by RANSAC before clustering.",
)
@click.option(
    "--plane-distance",
    type=click.FloatRange(min=0, min_open=True),
    default=_D.plane_distance_m,
    show_default=True,
    help="RANSAC inlier threshold: distance to the plane, metres (strict).",
)
@click.option(
    "--plane-iterations",
    type=click.IntRange(min=1),
    default=_D.plane_iterations,
    show_default=True,
    help="RANSAC hypotheses (count).",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=_D.seed,
    show_default=True,
    help="RANSAC random seed; the same seed gives the same result.",
)
@click.option(
    "--tolerance",
    type=click.FloatRange(min=0, min_open=True),
    default=_D.tolerance_m,
    show_default=True,
    help="Clustering tolerance, metres: neighbours are strictly "
    "closer than this (as PCL's radius search).",
)
@click.option(
    "--min-size",
    type=click.IntRange(min=1),
    default=_D.min_cluster_size,
    show_default=True,
    help="Smallest cluster kept, in input points.",
)
@click.option(
    "--max-size",
    type=click.IntRange(min=0),
    default=_D.max_cluster_size,
    show_default=True,
    help="Largest cluster kept, in input points (0 = no limit).",
)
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
    min_range: float,
    max_range: float,
    voxel: float | None,
    remove_plane: bool,
    plane_distance: float,
    plane_iterations: int,
    seed: int,
    tolerance: float,
    min_size: int,
    max_size: int,
    truth_field: str | None,
    background: str,
    merge_parts: bool,
    overwrite: bool,
) -> None:
    """Find the objects in PCD frames: range crop, optional voxel grid, support-plane removal
    and Euclidean clustering (PCL's semantics). Prints a JSON summary on stdout."""
    import numpy as np

    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.errors import ConfigError, OccludeError
    from occlusion_cli.io.pcd import read_pcd, write_pcd
    from occlusion_cli.segment.pipeline import segment_cloud
    from occlusion_cli.segment.scoring import combine_reports, parse_label_set, score_segmentation

    try:
        params = SegmentParams(
            min_range_m=min_range,
            max_range_m=max_range,
            voxel_m=voxel,
            remove_plane=remove_plane,
            plane_distance_m=plane_distance,
            plane_iterations=plane_iterations,
            seed=seed,
            tolerance_m=tolerance,
            min_cluster_size=min_size,
            max_cluster_size=max_size or None,
        )
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from None
    background_set = None
    if truth_field is not None:
        try:
            background_set = parse_label_set(background)
        except ConfigError as exc:
            raise click.BadParameter(str(exc), param_hint="--background") from None

    outputs = [_output_path(out_dir, f) for f in files]
    seen: dict[Path, Path] = {}
    for source, target in zip(files, outputs, strict=True):
        if target in seen:
            raise click.UsageError(f"{seen[target]} and {source} would both be written to {target}")
        seen[target] = source
        if target.resolve() == source.resolve():
            raise click.UsageError(f"{source}: the output would replace the input")
        if target.exists() and not overwrite:
            raise click.ClickException(f"{target} exists (use --overwrite to replace it)")

    results: list[dict[str, Any]] = []
    reports = []
    for source, target in zip(files, outputs, strict=True):
        t0 = time.perf_counter()
        cloud = read_pcd(source)
        t_read = time.perf_counter() - t0
        truth = None
        if truth_field is not None:
            truth = cloud.field(truth_field)
            if truth.ndim != 1:
                raise OccludeError(f"{source}: truth field {truth_field!r} has COUNT > 1")
            if truth.dtype.kind == "f":
                if not np.all(np.isfinite(truth)) or not np.all(truth == np.round(truth)):
                    raise OccludeError(
                        f"{source}: truth field {truth_field!r} is not integer-valued"
                    )
        seg = segment_cloud(cloud, params)
        if "cluster" in cloud.fields:
            log.warning("%s: replacing its existing 'cluster' field", source)
        t1 = time.perf_counter()
        write_pcd(target, cloud.with_fields(cluster=seg.labels), encoding="binary_compressed")
        t_write = time.perf_counter() - t1
        entry: dict[str, Any] = {"path": str(source), "output": str(target)}
        entry["shape"] = list(cloud.shape) if cloud.shape else None
        summary = seg.summary()
        summary["timings_s"] = {"read": t_read, **summary["timings_s"], "write": t_write}
        entry.update(summary)
        if truth is not None:
            report = score_segmentation(seg.labels, truth, background_set or (), merge_parts)
            reports.append(report)
            entry["score"] = report.to_dict()
        log.info("%s: %d clusters -> %s", source, len(seg.clusters), target)
        results.append(entry)

    out: dict[str, Any] = {
        "params": {
            "min_range_m": params.min_range_m,
            "max_range_m": params.max_range_m,
            "voxel_m": params.voxel_m,
            "remove_plane": params.remove_plane,
            "plane_distance_m": params.plane_distance_m,
            "plane_iterations": params.plane_iterations,
            "seed": params.seed,
            "tolerance_m": params.tolerance_m,
            "min_cluster_size": params.min_cluster_size,
            "max_cluster_size": params.max_cluster_size,
        },
        "files": results,
    }
    if truth_field is not None:
        out["truth"] = {"field": truth_field, "background": background, "merge_parts": merge_parts}
        out["overall_score"] = combine_reports(reports).to_dict(with_segments=False)
    echo_json(out)
