"""`occlude info FILE...`: what is in each point-cloud file, as JSON (default) or a table.

For every file: its format and encoding, the fields with their types, the point count and
organized shape, how many points are finite, the bounds of the finite points, and the depth
range along the sensor's optical axis (z), which tells whether a range crop (the Xtion's
default 0.8-3.5 m) keeps the objects of a recording.

Each file kind has one *describer* in :data:`DESCRIBERS` (``kind -> function(path) -> dict``);
:func:`file_kind` decides the kind from the file's first bytes and suffix (the rules of
:func:`occlusion_cli.io.frames.input_kind`). A new input format adds its describer there and a
rule in ``input_kind``; rendering is generic.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click
import numpy as np

from occlusion_cli.cli.output import echo_json, format_table
from occlusion_cli.errors import InputError, OccludeError

log = logging.getLogger(__name__)


def file_kind(path: Path) -> str:
    """The kind of input at ``path``: "pcd", "mcap", "rosbag1" or "rosbag2" (as
    :func:`occlusion_cli.io.frames.input_kind` decides it). Raises :class:`InputError` for
    missing files, folders that are not rosbag2 recordings and kinds occlude does not read.
    """
    from occlusion_cli.io.frames import input_kind

    kind = input_kind(path)
    if kind == "folder":
        raise InputError(path, "is a directory, not a point-cloud file or a rosbag2 recording (no metadata.yaml)")
    return kind


def cloud_statistics(points: np.ndarray) -> dict[str, Any]:
    """Counts, bounds and depth range of ``points`` (N, 3), in metres, over finite points.

    ``nan_points`` counts points with any NaN or infinite coordinate (invalid returns).
    ``depth_m`` describes z, the optical axis of a camera's frame: min, 5th percentile,
    median, 95th percentile and max. Bounds and depth are None when no point is finite.
    """
    finite = np.all(np.isfinite(points), axis=1)
    good = points[finite]
    stats: dict[str, Any] = {
        "finite_points": int(finite.sum()),
        "nan_points": int(len(points) - finite.sum()),
        "bounds_m": None,
        "depth_m": None,
    }
    if len(good):
        stats["bounds_m"] = {
            "min": [float(v) for v in good.min(axis=0)],
            "max": [float(v) for v in good.max(axis=0)],
        }
        z = good[:, 2].astype(np.float64)
        p5, p50, p95 = np.percentile(z, [5, 50, 95])
        stats["depth_m"] = {
            "min": float(z.min()),
            "p5": float(p5),
            "median": float(p50),
            "p95": float(p95),
            "max": float(z.max()),
        }
    return stats


def describe_pcd(path: Path) -> dict[str, Any]:
    """The `info` record of one PCD file (reads the whole file; raises PCDError)."""
    from occlusion_cli.io.pcd import read_pcd, read_pcd_header

    header = read_pcd_header(path)
    cloud = read_pcd(path)
    record: dict[str, Any] = {
        "path": str(path),
        "format": "pcd",
        "version": header.version,
        "encoding": header.encoding,
        "file_bytes": path.stat().st_size,
        "fields": header.field_table(),
        "points": header.points,
        "width": header.width,
        "height": header.height,
        "organized": cloud.is_organized,
        "shape": list(cloud.shape) if cloud.shape is not None else None,
        "viewpoint": list(header.viewpoint),
    }
    if header.encoding == "binary_compressed":
        record["compressed_bytes"] = header.compressed_size
        record["uncompressed_bytes"] = header.uncompressed_size
    record.update(cloud_statistics(cloud.points))
    return record


def describe_mcap(path: Path) -> dict[str, Any]:
    """The `info` record of one MCAP recording: profile, time span, per topic the type and
    message count, and for point-cloud topics the fields and sizes (raises MCAPError)."""
    from occlusion_cli.io.mcap import McapContainer, summarize_mcap
    from occlusion_cli.io.recording import cloud_sources

    record = summarize_mcap(path)
    if record.get("indexed"):  # depth image topics are cloud sources too (their first messages say so)
        with McapContainer(path) as container:
            record["cloud_sources"] = cloud_sources(container)
    return record


def describe_bag(path: Path) -> dict[str, Any]:
    """The `info` record of a ROS 1 bag or a rosbag2 recording (raises BagError)."""
    from occlusion_cli.io.rosbag.summary import summarize_bag

    return summarize_bag(path, file_kind(path))


def render_mcap_table(record: dict[str, Any]) -> str:
    """A human-readable block for an MCAP record: key/value rows, then one row per topic."""
    rows = [(key, _cell(value)) for key, value in record.items() if key not in ("topics", "cloud_sources")]
    text = format_table(["property", "value"], rows)
    topic_rows = [
        [
            t["topic"],
            t["type"],
            t["messages"],
            f"{t['width']}x{t['height']}" if "width" in t else "-",
            " ".join(f["name"] for f in t.get("fields", [])) or "-",
        ]
        for t in record.get("topics", [])
    ]
    if topic_rows:
        text += "\n\n" + format_table(["topic", "type", "messages", "size", "fields"], topic_rows)
    source_rows = [
        [s["topic"], s["kind"], s.get("color") or "-", s.get("camera_info") or "-", s.get("problem") or "-"]
        for s in record.get("cloud_sources", [])
    ]
    if source_rows:
        text += "\n\n" + format_table(["cloud source", "kind", "colour", "camera info", "problem"], source_rows)
    return text


# kind -> describer.
DESCRIBERS: dict[str, Callable[[Path], dict[str, Any]]] = {
    "pcd": describe_pcd,
    "mcap": describe_mcap,
    "rosbag1": describe_bag,
    "rosbag2": describe_bag,
}


def describe(path: Path) -> dict[str, Any]:
    """The `info` record of ``path``, whatever its kind; raises OccludeError if unreadable."""
    kind = file_kind(path)
    describer = DESCRIBERS.get(kind)
    if describer is None:
        raise InputError(path, f"{kind.upper()} files are not supported by `info` yet")
    return describer(path)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return " ".join(_cell(v) for v in value)
    if isinstance(value, dict):
        return ", ".join(f"{k} {_cell(v)}" for k, v in value.items())
    return "-" if value is None else str(value)


def render_table(record: dict[str, Any]) -> str:
    """A human-readable block for one record: key/value rows, then the fields table."""
    if record.get("format") in ("mcap", "rosbag1", "rosbag2"):
        return render_mcap_table(record)
    rows = [(key, _cell(value)) for key, value in record.items() if key != "fields"]
    text = format_table(["property", "value"], rows)
    fields = record.get("fields")
    if fields:
        keys = list(fields[0])
        text += "\n\n" + format_table(keys, [[f[k] for k in keys] for f in fields])
    return text


@click.command("info")
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--table",
    "as_table",
    is_flag=True,
    help="Print a human-readable table per file instead of JSON.",
)
@click.pass_context
def info(ctx: click.Context, files: tuple[Path, ...], as_table: bool) -> None:
    """Describe point-cloud FILES (.pcd, .mcap, ROS 1 .bag, rosbag2 folders or .db3).

    A PCD file: format, encoding, fields (name, type, size, count), point count, organized
    shape, finite and NaN point counts, bounds of the finite points (m) and the depth range
    along the optical axis z (m: min, 5th percentile, median, 95th, max). An MCAP recording:
    profile, time span, per topic the type, encoding and message count, and for point-cloud
    topics the fields and size of the first message; a ROS bag the same. ``cloud_sources``
    lists what can be read as clouds: point-cloud topics, and depth image topics with the
    colour, CameraInfo and field images that pair with them.

    JSON (a list, one object per file) on stdout. An unreadable file gives one line on
    stderr; the others are still described, and the exit code is 1. A file read only in part
    (a truncated or corrupt MCAP: its record's "problems") is described as far as it reads,
    with one warning line per problem on stderr, and the exit code is 1 too.
    """
    records: list[dict[str, Any]] = []
    failed = 0
    for path in files:
        try:
            record = describe(path)
        except OccludeError as exc:
            failed += 1
            click.echo(f"Error: {exc}", err=True)
            continue
        records.append(record)
        # A damaged file is a failure too, even though part of it could be described.
        for problem in record.get("problems", []):
            log.warning("%s: %s", path, problem)
        failed += bool(record.get("problems"))
    if as_table:
        if records:
            click.echo("\n\n".join(f"{r['path']}\n{render_table(r)}" for r in records))
    elif records or not failed:
        echo_json(records)
    if failed:
        ctx.exit(1)
