"""`occlude describe INPUT... --out TABLE.csv`: covariance descriptors of segments, as a table.

INPUT is either one dataset — a ``DATASET/<class>/<instance>/*.pcd`` folder or a ``.toml``
scene manifest (docs/classification.md) — or one or more frames (PCD files or MCAP
recordings, read through the one entry point), which are segmented with the options of
`occlude segment` (normals over the filtered cloud, as `classify` does). The
table has one row per segment: ``id`` (row number), ``class`` (empty for frames), ``group``,
``instance`` (for frames ``<stem>:<cluster id>``, ``<stem>_<message index>:<cluster id>``
for a recorded message), ``source``, ``physical`` (the physical object, when the dataset
names it) and the numbers ``v0 ...`` of its descriptor (d (d + 1) / 2 per block: 45 for the
paper's nine features, 6 + 21 for ``normals+xyz,normals``). Described dataset files are
cached (``--cache-dir``, ``--no-cache``). A JSON summary goes to
stdout.
"""

from __future__ import annotations

import csv
import io
import logging
import time
from pathlib import Path
from typing import Any

import click

from occlusion_cli.cli.frame_inputs import check_frame_inputs, frame_source_options
from occlusion_cli.cli.options import (
    cache_options,
    check_writable,
    descriptor_options,
    segment_options,
    segment_options_given,
)
from occlusion_cli.segment.params import SegmentParams

log = logging.getLogger(__name__)


def table_csv(table: Any) -> str:
    """The descriptor table as CSV text (see the module doc)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    m = table.vectors.shape[1]
    writer.writerow(["id", "class", "group", "instance", "source", "physical"] + [f"v{i}" for i in range(m)])
    for k in range(len(table)):
        writer.writerow([k, table.classes[k], table.groups[k], table.instances[k], table.sources[k],
                         table.physical[k]] + [repr(float(v)) for v in table.vectors[k]])
    return buffer.getvalue()


def _is_dataset(path: Path) -> bool:
    # a folder with metadata.yaml is a rosbag2 recording, read as frames
    return (path.is_dir() and not (path / "metadata.yaml").is_file()) or path.suffix.lower() == ".toml"


@click.command("describe")
@click.argument("inputs", metavar="DATASET | FRAME...", nargs=-1, required=True,
                type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="CSV file for the descriptor table.")
@descriptor_options
@segment_options
@frame_source_options
@cache_options
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.pass_context
def describe(ctx: click.Context, inputs: tuple[Path, ...], out_path: Path, descriptor: Any,
             segment_params: SegmentParams, topic: str | None, rgbd: Any, cache: Any,
             overwrite: bool) -> None:
    """Describe every segment of a DATASET (folder or .toml manifest), or of FRAMEs (PCD
    files, MCAP recordings) segmented with the segmentation options (which apply to frames
    only), by its covariance descriptor (a CSV table)."""
    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.io.atomic import atomic_write_text
    from occlusion_cli.learn.dataset import load_dataset, load_frames

    datasets = [p for p in inputs if _is_dataset(p)]
    if datasets and len(inputs) > 1:
        raise click.UsageError(f"give one dataset ({datasets[0]}) or PCD frames, not both or several datasets")
    if datasets:
        given = segment_options_given(ctx)
        if given:
            raise click.UsageError(f"{', '.join(given)}: segmentation options apply to PCD frames, "
                                   f"not to the dataset {datasets[0]} (its files are the segments)")
    check_writable(out_path, overwrite)
    start = time.perf_counter()
    summary: dict[str, Any]
    if datasets:
        table = load_dataset(datasets[0], descriptor, cache)
        summary = {"dataset": str(datasets[0]), "class_counts": table.class_counts()}
    else:
        check_frame_inputs(list(inputs), topic, rgbd)
        table, frames = load_frames(list(inputs), descriptor, segment_params, topic, rgbd)
        for frame in frames:
            for warning in frame["warnings"]:
                log.warning("%s: %s", frame["file"], warning)
            if frame["skipped_clusters"]:
                log.warning("%s: clusters %s have too few valid points to describe", frame["file"],
                            frame["skipped_clusters"])
        if not len(table):
            log.warning("no segments found; check the segmentation options (e.g. --min-range)")
        summary = {"frames": frames}
    elapsed = time.perf_counter() - start
    atomic_write_text(out_path, table_csv(table))
    echo_json({
        **summary,
        "out": str(out_path),
        "n_segments": len(table),
        "vector_length": descriptor.vector_length,
        "descriptor": descriptor.to_dict(),
        "seconds": round(elapsed, 3),
    })
