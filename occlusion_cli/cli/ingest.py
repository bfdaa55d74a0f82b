"""`occlude ingest RECORDING --out DIR`: a recording's point clouds as PCD frames + poses.csv.

RECORDING is an MCAP file, a ROS 1 bag, or a rosbag2 folder (or .db3); its cloud topic a
point-cloud topic or a depth image topic (organized clouds from depth, colour and CameraInfo).

Writes ``DIR/000000.pcd``, ``DIR/000001.pcd``, ... (binary_compressed by default, points in the
cloud's own frame, organized clouds kept organized) and ``DIR/poses.csv`` in the format of
:mod:`occlusion_cli.io.transforms` (frame, stamp_ns, x, y, yaw, and v, omega when the recording
has Twist commands), plus ``log_time_ns`` (the source message's log time), ``cloud_frame`` and
``tx ty tz qx qy qz qw`` (the full transform world <- cloud frame), which
:mod:`occlusion_cli.io.frames` reads back as each frame's log time, frame_id and
``world_pose``. Only frames whose pose resolves get a row. Prints a JSON summary on stdout.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import click

from occlusion_cli.cli.options import FiniteFloatRange, rgbd_options

log = logging.getLogger(__name__)

FRAME_NAME = re.compile(r"^\d{6}\.pcd$")


def parse_time(value: str | None, recording_start_ns: int | None, name: str) -> int | None:
    """``--start`` / ``--end``: integer ns (absolute log time) or seconds from the recording's
    start with an ``s`` suffix (``2.5s``)."""
    if value is None:
        return None
    text = value.strip()
    try:
        if text.endswith("s"):
            if recording_start_ns is None:
                raise click.BadParameter("relative times need a recording with a summary; give ns", param_hint=name)
            return recording_start_ns + round(float(text[:-1]) * 1e9)
        return int(text)
    except ValueError:
        raise click.BadParameter(f"{value!r} is neither integer ns nor seconds like '2.5s'", param_hint=name) from None


@click.command("ingest")
@click.argument("recording", type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the PCD frames and poses.csv (created if missing).")
@click.option("--topic", default=None, help="Cloud topic to ingest: point clouds or depth images (default: the only one).")
@click.option("--type", "msg_type", default=None,
              help="Choose the cloud topic by message type instead, e.g. sensor_msgs/PointCloud2.")
@click.option("--start", default=None, help="First log time: integer ns, or seconds from the start like 2.5s.")
@click.option("--end", default=None, help="End log time (exclusive): integer ns, or seconds like 10s.")
@click.option("--every", default=1, show_default=True, type=click.IntRange(min=1),
              help="Keep every Nth cloud.")
@click.option("--skip-bad", is_flag=True, help="Skip undecodable clouds / corrupt chunks and report them.")
@click.option("--world-frame", default=None, help="World frame of the poses (default: root of the tf tree).")
@click.option("--base-frame", default="base_link", show_default=True,
              help="Robot frame whose planar pose fills x, y, yaw (the cloud's frame if absent from tf).")
@click.option("--tf-tolerance-ms", default=0.0, show_default=True, type=FiniteFloatRange(min=0),
              help="How far past the first/last tf sample a pose may still be used.")
@click.option("--encoding", default="binary_compressed", show_default=True,
              type=click.Choice(["binary_compressed", "binary", "ascii"]), help="PCD encoding.")
@rgbd_options
@click.option("--overwrite", is_flag=True, help="Replace frames and poses.csv left in --out by an earlier run.")
def ingest(recording: Path, out_dir: Path, topic: str | None, msg_type: str | None, start: str | None,
           end: str | None, every: int, skip_bad: bool, world_frame: str | None, base_frame: str,
           tf_tolerance_ms: float, encoding: str, rgbd: Any, overwrite: bool) -> None:
    """Convert the point clouds of RECORDING (.mcap, ROS 1 .bag, rosbag2 folder or .db3) into
    PCD frames plus a poses table.

    Every other command then works on DIR (or on the .mcap directly). Skipped messages are
    listed in the JSON summary and logged on stderr.
    """
    import numpy as np

    from occlusion_cli.errors import InputError
    from occlusion_cli.io.atomic import output_error
    from occlusion_cli.io.cloud_reader import SeveralCloudTopicsError
    from occlusion_cli.io.frames import RECORDING_KINDS, input_kind
    from occlusion_cli.io.pcd import write_pcd
    from occlusion_cli.io.recording import open_cloud_reader
    from occlusion_cli.io.transforms import PosesTable, planar_from_pose, write_poses

    if topic and msg_type:
        raise click.UsageError("give --topic or --type, not both")
    stale = [p for p in out_dir.glob("*") if FRAME_NAME.match(p.name) or p.name == "poses.csv"] if out_dir.exists() else []
    if stale and not overwrite:
        raise click.UsageError(f"{out_dir} already holds {len(stale)} frame/poses files; pass --overwrite to replace them")
    kind = input_kind(recording)
    if kind == "folder":
        raise click.BadParameter(f"{recording} is a directory but not a rosbag2 recording (no metadata.yaml)",
                                 param_hint="RECORDING")
    if kind not in RECORDING_KINDS:
        raise InputError(recording, f"a {kind.upper()} file is not a recording (expected MCAP, a ROS 1 bag, "
                         "or a rosbag2 folder or .db3)")
    try:
        reader = open_cloud_reader(recording, kind, topic=topic, types=[msg_type] if msg_type else None, rgbd=rgbd,
                                   every=every, skip_bad=skip_bad, world_frame=world_frame,
                                   tf_tolerance_ns=round(tf_tolerance_ms * 1e6))
    except SeveralCloudTopicsError as exc:
        raise click.UsageError(f"{exc}: choose one with --topic") from None
    with reader:
        start_ns = parse_time(start, reader.start_time_ns, "--start")
        end_ns = parse_time(end, reader.start_time_ns, "--end")
        if start_ns is not None and end_ns is not None and start_ns >= end_ns:
            # [start, end) would be empty: an exit 0 with no frames would hide the mistake.
            raise click.UsageError(f"--start {start} must be before --end {end}")
        reader.start_ns, reader.end_ns = start_ns, end_ns
        try:
            chosen = reader.use_single_cloud_topic()
        except SeveralCloudTopicsError as exc:
            raise click.UsageError(f"{exc}: choose one with --topic") from None
        # Frames and poses.csv are written into a temporary folder beside --out and moved
        # into place only when the whole recording has been read: a failed or interrupted
        # ingest leaves --out as it was (no frames without their poses.csv to block a rerun).
        created = [d for d in (out_dir, *out_dir.parents) if not d.exists()]
        try:
            out_dir.parent.mkdir(parents=True, exist_ok=True)
            work = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.ingest-", dir=out_dir.parent))
        except OSError as exc:
            raise output_error(out_dir, exc) from None
        rows: list[dict[str, Any]] = []
        written = 0
        unordered = 0
        try:
            for msg in reader.messages():
                cloud = msg.cloud
                name = f"{written:06d}.pcd"
                write_pcd(work / name, cloud, encoding)
                written += 1
                if cloud.world_pose is None:
                    continue
                base = None
                if base_frame in reader.transforms.frames():
                    world = world_frame or reader.transforms.root(cloud.frame_id)
                    base = reader.transforms.lookup(world, base_frame, cloud.stamp_ns, reader.tf_tolerance_ns)
                planar = cloud.world_pose if base is None else base
                if rows and cloud.stamp_ns <= rows[-1]["stamp_ns"]:
                    unordered += 1  # the table needs strictly increasing stamps
                    continue
                command = reader.commands.at(cloud.stamp_ns) if len(reader.commands) else None
                rows.append({
                    "frame": name, "stamp_ns": cloud.stamp_ns,
                    "pose": planar_from_pose(planar), "log_time_ns": msg.log_time_ns,
                    "command": command, "full": cloud.world_pose, "cloud_frame": cloud.frame_id,
                })
            if not written:
                skipped = len(reader.skipped)
                raise InputError(recording, f"no point cloud could be read{f' ({skipped} skipped as bad)' if skipped else ''}"
                                 f"{'' if start is None and end is None else ' in the --start/--end window'}; nothing written")
            if rows:
                table = PosesTable(
                    frames=[r["frame"] for r in rows],
                    stamps_ns=np.array([r["stamp_ns"] for r in rows], dtype=np.int64),
                    poses=np.array([r["pose"] for r in rows]),
                    v=np.array([r["command"][0] if r["command"] else np.nan for r in rows]) if len(reader.commands) else None,
                    omega=np.array([r["command"][1] if r["command"] else np.nan for r in rows]) if len(reader.commands) else None,
                    full_poses=np.stack([r["full"] for r in rows]),
                    cloud_frames=[r["cloud_frame"] for r in rows],
                    log_times_ns=np.array([r["log_time_ns"] for r in rows], dtype=np.int64),
                )
                write_poses(work / "poses.csv", table)
            _move_into_place(work, out_dir, stale)
        except BaseException:
            shutil.rmtree(work, ignore_errors=True)
            _remove_empty(created)
            raise
    from occlusion_cli.cli.output import echo_json

    if unordered:
        log.warning("%d frames left out of poses.csv: their stamps were not increasing", unordered)
    echo_json({
        "input": str(recording),
        "topic": chosen,
        "out": str(out_dir),
        "frames": written,
        "poses": len(rows),
        "frames_without_pose": written - len(rows),
        "skipped": [{"topic": s.topic, "index": s.index, "reason": s.reason} for s in reader.skipped],
        **({"unpaired": [{"topic": s.topic, "index": s.index, "reason": s.reason} for s in unpaired]}
           if (unpaired := getattr(reader, "unpaired", None)) else {}),
    })


def _move_into_place(work: Path, out_dir: Path, stale: list[Path]) -> None:
    """Put the finished frames of ``work`` into ``out_dir`` (a rename when it does not exist
    yet; else the earlier run's frames and poses.csv, ``stale``, are replaced)."""
    if not out_dir.exists():
        os.replace(work, out_dir)
        return
    for p in stale:
        p.unlink(missing_ok=True)
    for p in sorted(work.iterdir()):
        os.replace(p, out_dir / p.name)
    work.rmdir()


def _remove_empty(folders: list[Path]) -> None:
    """Remove ``folders`` (deepest first) while they are empty; stop at the first that is not."""
    for folder in folders:
        try:
            folder.rmdir()
        except FileNotFoundError:
            continue
        except OSError:
            return
