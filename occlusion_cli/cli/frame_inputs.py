"""Inputs and per-frame outputs of the frame commands (`segment`, `classify`, `describe`).

**Inputs.** Every input goes through the one entry point
(:func:`occlusion_cli.io.frames.open_frames`): a ``.pcd`` file (with its row of a
``poses.csv`` beside it), a folder of ``.pcd`` frames (+ ``poses.csv``), or a recording — MCAP,
ROS 1 bag, rosbag2 folder or ``.db3`` — (its one cloud topic, or ``--topic``; depth image
topics with ``--color-topic`` and ``--pair-tolerance-ms``). :func:`check_frame_inputs` checks all of
them before any output is written: every PCD header (a truncated later frame stops the command
before the earlier outputs exist), and every recording's container and topic choice.

**Outputs** (:class:`FrameOutputs`): one file per frame in ``--out``, named after the input
(``<stem><suffix>`` for a PCD file or a folder member, ``<stem>_<message index:06d><suffix>``
for a recorded message). Nothing is replaced without ``--overwrite``. Each output carries, in
a ``#`` line of its PCD header, what produced it: the command, a hash of its settings, a hash
of the input, and the frame's JSON record. With ``--resume`` an output whose settings and
input are identical is kept as it is and its record reused, so an interrupted run finishes
the work without redoing it (outputs are written atomically: one that exists is complete).
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.io.frames import SourceFrame

#: Bump when the records or outputs of the frame commands change meaning.
OUTPUT_VERSION = 1
_MARK = "occlude-output "
# A record larger than this is not kept in the header (that frame is recomputed on resume).
_MAX_RECORD_CHARS = 512 * 1024


def frame_source_options(command: Any) -> Any:
    """``--topic`` for recordings with several cloud topics, and the options of recordings of
    depth images (``--color-topic``, ``--pair-tolerance-ms``: the command gets ``rgbd``)."""
    from occlusion_cli.cli.options import rgbd_options

    return click.option("--topic", default=None,
                        help="Cloud topic of recordings (MCAP, ROS bags): point clouds or depth images "
                        "(default: their only one).")(rgbd_options(command))


def read_ahead_option(command: Any) -> Any:
    """``--read-ahead FRAMES`` (the command gets ``read_ahead``, None for the default; see
    :func:`iter_input_frames`)."""
    return click.option("--read-ahead", type=click.IntRange(min=0), default=None, metavar="FRAMES",
                        help="Frames read ahead of the work on a second thread (0: read in turn, one frame "
                        "in memory; default: 2 where this process may use two CPUs, else 0). The results "
                        "are the same either way.")(command)


def input_kind(path: Path) -> str:
    from occlusion_cli.io.frames import input_kind as kind_of

    return kind_of(path)


def check_frame_inputs(files: Sequence[Path], topic: str | None = None, rgbd: Any = None,
                       poses_throughout: bool = False) -> list[str]:
    """Check every input before any work (see the module doc); their kinds, in order.

    ``poses_throughout`` (for tracking, ``--fuse``): a folder whose poses table names some of
    its frames but not all would mix frames with and without world poses, which cannot be
    fused; that is an error here too, before any frame is worked on or output written.

    Raises :class:`~occlusion_cli.errors.PCDError` / ``MCAPError`` / ``InputError`` naming
    the file."""
    from occlusion_cli.errors import InputError
    from occlusion_cli.io.frames import POSES_FILE, open_frames
    from occlusion_cli.io.pcd import read_pcd_header

    kinds = []
    for path in files:
        kind = input_kind(path)
        kinds.append(kind)
        if kind == "pcd":
            read_pcd_header(path)
        elif kind == "folder":
            with open_frames(path) as source:
                for member in source.files:
                    read_pcd_header(member)
                unposed = source.unposed_files() if poses_throughout else []
                if unposed and len(unposed) < len(source.files):
                    more = f" and {len(unposed) - 1} more" if len(unposed) > 1 else ""
                    raise InputError(path / POSES_FILE, f"no row for frame {unposed[0].name}{more}, unlike the "
                                     f"other {len(source.files) - len(unposed)}: frames with and without poses "
                                     "cannot be fused")
        else:
            open_frames(path, topic=topic, rgbd=rgbd).close()
    return kinds


def iter_input_frames(files: Sequence[Path], topic: str | None = None, rgbd: Any = None,
                      read_ahead: int | None = None) -> Iterator[tuple[Path, SourceFrame]]:
    """(input, frame) for every frame of every input, in order: read on a second thread, at
    most ``read_ahead`` frames ahead of the command's work (None:
    :func:`~occlusion_cli.io.readahead.default_depth`, 0 where this process has one CPU; 0:
    read in turn, one frame in memory). Errors come where reading in turn would raise them."""
    from occlusion_cli.io.readahead import ReadAhead, default_depth

    depth = default_depth() if read_ahead is None else read_ahead
    if depth <= 0:
        yield from _input_frames(files, topic, rgbd)
        return
    with ReadAhead(_input_frames(files, topic, rgbd), depth) as ahead:  # closed when the command stops
        yield from ahead


def _input_frames(files: Sequence[Path], topic: str | None, rgbd: Any) -> Iterator[tuple[Path, SourceFrame]]:
    from occlusion_cli.io.frames import RECORDING_KINDS, open_frames

    for path in files:
        recording = input_kind(path) in RECORDING_KINDS
        with open_frames(path, topic=topic if recording else None, rgbd=rgbd if recording else None) as source:
            for frame in source.frames():
                yield path, frame


def frame_label(source: Path, frame: SourceFrame) -> str:
    """How log lines name a frame: its PCD file, or ``<recording> <topic>#<index>``."""
    return str(frame.file or source) if frame.topic is None else f"{source} {frame.name}"


def input_field_order(frame: SourceFrame) -> tuple[str, ...] | None:
    """The FIELDS of a PCD frame's file (a labeled copy keeps its layout); None for a
    recorded message (its fields keep the decoder's order)."""
    from occlusion_cli.io.pcd import read_pcd_header

    return None if frame.file is None else read_pcd_header(frame.file).fields


def source_record(frame: SourceFrame) -> dict[str, Any]:
    """Where a frame came from, for its JSON record: stamp, log time, frame_id, and for a
    recorded message its topic and index."""
    cloud = frame.cloud
    out: dict[str, Any] = {"stamp_ns": int(cloud.stamp_ns), "log_time_ns": cloud.log_time_ns,
                           "frame_id": cloud.frame_id}
    if frame.topic is not None:
        out.update(topic=frame.topic, index=frame.index)
    return out


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    # a rosbag2 folder: its files (metadata.yaml and storage) in name order
    for member in sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]:
        h.update(member.name.encode() + b"\0" if path.is_dir() else b"")
        with open(member, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):  # noqa: B023 - used at once
                h.update(block)
    return h.hexdigest()


def settings_hash(settings: dict[str, Any]) -> str:
    """sha256 of the settings' canonical JSON (with the output version)."""
    text = json.dumps({"version": OUTPUT_VERSION, **settings}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class FrameOutputs:
    """The per-frame output files of one command run (see the module doc).

    ``settings``: everything that shapes an output (command name included); ``overwrite``
    allows replacing outputs; ``resume`` keeps identical ones.
    """

    def __init__(self, out_dir: Path, suffix: str, settings: dict[str, Any], *, overwrite: bool,
                 resume: bool) -> None:
        self.out_dir, self.suffix = out_dir, suffix
        self.overwrite, self.resume = overwrite, resume
        self.settings = settings_hash(settings)
        self._input_hash: dict[Path, str] = {}
        self._seen: dict[Path, str] = {}
        self.reused = 0

    # ---- naming and checks before any work ------------------------------------------

    def name(self, source: Path, frame: SourceFrame) -> Path:
        if frame.topic is not None:
            return self.out_dir / f"{source.stem}_{frame.index:06d}{self.suffix}"
        stem = frame.file.stem if frame.file is not None else source.stem
        return self.out_dir / f"{stem}{self.suffix}"

    def check(self, files: Sequence[Path], kinds: Sequence[str]) -> None:
        """Before any work: no two inputs may share an output, none may replace its own input,
        and none may replace an existing file unless ``--overwrite`` or ``--resume`` allows it
        (usage errors, exit 2). Recordings are checked by their output names' pattern."""
        from occlusion_cli.io.frames import RECORDING_KINDS, natural_key

        planned: dict[Path, Path] = {}
        for source, kind in zip(files, kinds, strict=True):
            if kind in RECORDING_KINDS:
                pattern = f"{glob.escape(source.stem)}_[0-9][0-9][0-9][0-9][0-9][0-9]{self.suffix}"
                prefix = self.out_dir / f"{source.stem}_*{self.suffix}"
                if prefix in planned:
                    raise click.UsageError(f"{planned[prefix]} and {source} would both be written to {prefix}")
                planned[prefix] = source
                existing = sorted(self.out_dir.glob(pattern))
                if existing:
                    self._refuse_existing(existing[0])
                continue
            members = [source] if kind == "pcd" else sorted(source.glob("*.pcd"), key=lambda p: natural_key(p.name))
            for member in members:
                target = self.out_dir / f"{member.stem}{self.suffix}"
                if target in planned:
                    raise click.UsageError(f"{planned[target]} and {member} would both be written to {target}")
                planned[target] = member
                if target.exists() and target.resolve() == member.resolve():
                    raise click.UsageError(f"{member}: the output would replace the input")
                if target.exists():
                    self._refuse_existing(target)

    def _refuse_existing(self, target: Path) -> None:
        if not (self.overwrite or self.resume):
            raise click.UsageError(f"{target} exists; pass --overwrite to replace it, or --resume "
                                   "to keep the outputs of an interrupted run")

    # ---- per frame ------------------------------------------------------------------

    def input_hash(self, source: Path, frame: SourceFrame) -> str:
        """sha256 naming the frame's input: its file (and the poses table beside a PCD
        frame, which sets its stamp and pose) and, for a recording, the message."""
        file = frame.file or source
        if file not in self._input_hash:
            h = _file_sha256(file)
            poses = file.parent / "poses.csv"
            if frame.topic is None and poses.is_file():
                h += _file_sha256(poses)
            self._input_hash[file] = h
        return hashlib.sha256(f"{self._input_hash[file]}:{frame.name}".encode()).hexdigest()

    def previous(self, target: Path, source: Path, frame: SourceFrame) -> dict[str, Any] | None:
        """The record of an identical earlier output at ``target`` when resuming; None when
        the frame must be (re)computed. A usage error for an existing output that differs
        and may not be replaced."""
        if target in self._seen:
            raise click.UsageError(f"{self._seen[target]} and {frame.name} would both be written to {target}")
        self._seen[target] = frame.name
        if not target.exists():
            return None
        if self.resume:
            stamp = _read_mark(target)
            if (stamp is not None and stamp.get("settings") == self.settings
                    and stamp.get("input") == self.input_hash(source, frame) and "record" in stamp):
                self.reused += 1
                return dict(stamp["record"], resumed=True)
            if not self.overwrite:
                raise click.UsageError(f"{target} exists but was made with other settings or from another "
                                       "input; pass --overwrite to replace it")
        elif not self.overwrite:
            raise click.UsageError(f"{target} exists; pass --overwrite to replace it")
        return None

    def write(self, target: Path, source: Path, frame: SourceFrame, cloud: PointCloud,
              record: dict[str, Any], encoding: str = "binary_compressed",
              field_order: Sequence[str] | None = None) -> None:
        """Write the output PCD (atomically) with its mark: settings, input and record;
        ``field_order`` as :func:`~occlusion_cli.io.pcd.write_pcd`."""
        from occlusion_cli.io.pcd import write_pcd
        from occlusion_cli.io.text import to_json

        mark = {"settings": self.settings, "input": self.input_hash(source, frame),
                "record": json.loads(to_json(record))}
        text = json.dumps(mark, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
        if len(text) > _MAX_RECORD_CHARS:
            mark.pop("record")
            text = json.dumps(mark, separators=(",", ":"))
        write_pcd(target, cloud, encoding, field_order, comments=[_MARK + text])


def _read_mark(path: Path) -> dict[str, Any] | None:
    from occlusion_cli.errors import OccludeError
    from occlusion_cli.io.pcd import read_pcd_header

    try:
        header = read_pcd_header(path)
    except OccludeError:
        return None  # not a complete output of ours: recompute it
    for comment in header.comments:
        if comment.startswith(_MARK):
            try:
                value = json.loads(comment[len(_MARK):])
            except ValueError:
                return None
            return value if isinstance(value, dict) else None
    return None


def file_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 (hex) of a file's bytes (e.g. the model, for the settings hash)."""
    return _file_sha256(Path(path))
