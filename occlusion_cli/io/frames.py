"""One entry point for every input occlude reads: yields :class:`PointCloud` frames.

:func:`open_frames` accepts

- a ``.pcd`` file (one frame), with the row of a ``poses.csv`` beside it when that table lists
  the file;
- a folder of ``.pcd`` frames (natural name order: ``2.pcd`` before ``10.pcd``), with an optional
  ``poses.csv`` beside them (format: :mod:`occlusion_cli.io.transforms`);
- a ``.mcap`` recording, as a path or a seekable binary stream
  (:class:`~occlusion_cli.io.mcap.MCAPReader`: one point-cloud topic, world poses from tf /
  odometry);
- a ROS 1 ``.bag``, a rosbag2 folder (``metadata.yaml`` with ``.db3`` or ``.mcap`` storage) or
  a lone ``.db3`` (:mod:`occlusion_cli.io.rosbag`), read the same way.

The cloud topic of a recording may also be a depth image topic: its clouds are then made from
the depth, colour and CameraInfo images (:mod:`occlusion_cli.io.rgbd`; ``rgbd`` options).

What a ``poses.csv`` row gives its frame: ``stamp_ns``; ``world_pose`` (the full transform
world <- cloud frame when the row has the ``tx ty tz qx qy qz qw`` columns that ``occlude
ingest`` writes, otherwise the planar pose (x, y, yaw) of the row, taken to be the pose of the
cloud's frame); ``frame_id`` from ``cloud_frame``; ``log_time_ns`` from ``log_time_ns`` (else
the stamp), so that results of a folder line up with the recording it came from.

Selection works the same for every kind: ``start_ns``/``end_ns`` (stamps for folders, log time
for MCAP), ``every`` (every Nth frame) and ``skip_bad`` (unreadable frames are recorded in
``source.skipped`` instead of raising).
"""

from __future__ import annotations

import dataclasses
import io
import logging
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import InputError, OccludeError
from occlusion_cli.io.messages import SkippedMessage
from occlusion_cli.io.transforms import FULL_POSE_COLUMNS, PosesTable, read_poses

if TYPE_CHECKING:
    from occlusion_cli.io.cloud_reader import CloudReader
    from occlusion_cli.io.rgbd import RgbdOptions

log = logging.getLogger(__name__)

POSES_FILE = "poses.csv"
MCAP_MAGIC = b"\x89MCAP0\r\n"
BAG_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
#: Kinds that are recordings (read through occlusion_cli.io.recording).
RECORDING_KINDS = ("mcap", "rosbag1", "rosbag2")
__all__ = ["FULL_POSE_COLUMNS", "FrameSource", "SourceFrame", "apply_pose_row", "input_kind", "iter_frames", "natural_key", "open_frames"]


def natural_key(name: str) -> list[Any]:
    """Sort key that orders embedded numbers numerically (``f2`` < ``f10``)."""
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", name)]


def _kind_of_head(head: bytes, suffix: str) -> str | None:
    if head[:8] == MCAP_MAGIC or suffix == ".mcap":
        return "mcap"
    if head.startswith(BAG_MAGIC) or suffix == ".bag":
        return "rosbag1"
    if head.startswith(SQLITE_MAGIC) or suffix == ".db3":
        return "rosbag2"
    if suffix == ".pcd" or head.startswith((b"#", b"VERSION", b"FIELDS")):
        return "pcd"
    return None


def input_kind(path: str | os.PathLike[str] | IO[bytes]) -> str:
    """"pcd", "folder", "mcap", "rosbag1" (a ROS 1 bag) or "rosbag2" (a folder with
    ``metadata.yaml``, or a ``.db3``); :class:`InputError` for anything else.

    Decided by the first bytes where they are distinctive (MCAP's magic, a PCD header), else
    by the suffix. A binary stream is read (and rewound) for its first bytes.
    """
    if not isinstance(path, (str, os.PathLike)):
        name = str(getattr(path, "name", "") or "<stream>")
        try:
            where = path.tell()
            head = path.read(16)
            path.seek(where)
        except (OSError, io.UnsupportedOperation) as exc:
            raise InputError(name, f"cannot read the stream: {exc}") from None
        kind = _kind_of_head(head, Path(name).suffix.lower())
        if kind is None:
            raise InputError(name, "not an input occlude reads (expected PCD or MCAP data)")
        return kind
    p = Path(path)
    if p.is_dir():
        return "rosbag2" if (p / "metadata.yaml").is_file() else "folder"
    try:
        with open(p, "rb") as fh:
            head = fh.read(16)
    except FileNotFoundError:
        raise InputError(p, "no such file or folder") from None
    except OSError as exc:
        raise InputError(p, f"cannot open: {exc.strerror or exc}") from None
    kind = _kind_of_head(head, p.suffix.lower())
    if kind is None:
        raise InputError(p, "not an input occlude reads (expected a .pcd file, a folder of .pcd, a .mcap, "
                         "a ROS 1 .bag, or a rosbag2 folder or .db3)")
    return kind


def _poses_beside(file: Path) -> PosesTable | None:
    """The poses table of the folder holding ``file``, when it has one that lists the file."""
    table_path = file.parent / POSES_FILE
    if not table_path.is_file():
        return None
    table = read_poses(table_path)
    return table if file.name in table.frames else None


@dataclasses.dataclass
class SourceFrame:
    """A frame with where it came from: ``cloud``; ``name`` (the PCD file name, or
    ``<topic>#<index>`` for a recorded message); ``index`` (the file's position in the folder,
    or the message index on its topic); ``file`` (the PCD file; None for a recording);
    ``topic`` (None for PCD frames)."""

    cloud: PointCloud
    name: str
    index: int
    file: Path | None = None
    topic: str | None = None


class FrameSource:
    """Iterable of :class:`PointCloud` from any supported input (see module doc).

    Attributes: ``kind`` ("pcd", "folder", "mcap", "rosbag1", "rosbag2"), ``path``,
    ``skipped`` (what ``skip_bad`` passed over), ``poses`` (the
    :class:`~occlusion_cli.io.transforms.PosesTable` of the frames' folder, or None),
    ``reader`` (the :class:`~occlusion_cli.io.cloud_reader.CloudReader` of a recording),
    ``topic`` (the recording's cloud topic). :meth:`frames` yields :class:`SourceFrame`.
    ``rgbd`` (:class:`~occlusion_cli.io.rgbd.RgbdOptions`) says how a depth image topic
    becomes clouds.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | IO[bytes],
        *,
        topic: str | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
        every: int = 1,
        skip_bad: bool = False,
        world_frame: str | None = None,
        tf_tolerance_ns: int = 0,
        rgbd: RgbdOptions | None = None,
    ) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        if isinstance(path, (str, os.PathLike)):
            self.stream: IO[bytes] | None = None
            self.path = Path(path)
        else:
            self.stream = path
            self.path = Path(str(getattr(path, "name", "") or "<stream>"))
        self.kind = input_kind(path)
        self.start_ns, self.end_ns, self.every, self.skip_bad = start_ns, end_ns, every, skip_bad
        self.skipped: list[SkippedMessage] = []
        self.poses: PosesTable | None = None
        self.reader: CloudReader | None = None
        self.topic: str | None = topic
        self.files: list[Path] = []
        if self.kind in RECORDING_KINDS:
            from occlusion_cli.io.recording import open_cloud_reader

            self.reader = open_cloud_reader(
                path if self.stream is not None else self.path,
                self.kind,
                topic=topic,
                rgbd=rgbd,
                start_ns=start_ns,
                end_ns=end_ns,
                every=every,
                skip_bad=skip_bad,
                world_frame=world_frame,
                tf_tolerance_ns=tf_tolerance_ns,
            )
            self.skipped = self.reader.skipped
            if topic is None:
                try:
                    self.topic = self.reader.use_single_cloud_topic()
                except OccludeError:
                    self.reader.close()
                    raise
        elif self.kind == "folder":
            self.files = sorted(self.path.glob("*.pcd"), key=lambda p: natural_key(p.name))
            if not self.files:
                raise InputError(self.path, "folder holds no .pcd files")
            if (self.path / POSES_FILE).exists():
                self.poses = read_poses(self.path / POSES_FILE)
        elif self.stream is None:
            self.files = [self.path]
            self.poses = _poses_beside(self.path)

    def unposed_files(self) -> list[Path]:
        """The frames (folder or file) that the poses table, when there is one, has no row
        for: they get no world pose, unlike the frames it names."""
        if self.poses is None:
            return []
        named = set(self.poses.frames)
        return [file for file in self.files if file.name not in named]

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.reader is not None:
            self.reader.close()

    def __iter__(self) -> Iterator[PointCloud]:
        for frame in self.frames():
            yield frame.cloud

    def frames(self) -> Iterator[SourceFrame]:
        """The frames with their origin (see :class:`SourceFrame`)."""
        if self.kind in RECORDING_KINDS:
            assert self.reader is not None
            for msg in self.reader.messages():
                yield SourceFrame(msg.cloud, f"{msg.topic}#{msg.index}", msg.index, topic=msg.topic)
            return
        from occlusion_cli.io.pcd import read_pcd

        if self.stream is not None:
            yield SourceFrame(read_pcd(self.stream), self.path.name, 0)
            return
        rows: dict[str, int] = {}
        if self.poses is not None:
            rows = {name: i for i, name in enumerate(self.poses.frames)}
        kept = 0
        for index, file in enumerate(self.files):
            row = rows.get(file.name)
            stamp = None if row is None or self.poses is None else int(self.poses.stamps_ns[row])
            if stamp is not None and (
                (self.start_ns is not None and stamp < self.start_ns)
                or (self.end_ns is not None and stamp >= self.end_ns)
            ):
                continue
            kept += 1
            if (kept - 1) % self.every:
                continue
            try:
                cloud = read_pcd(file)
            except OccludeError as exc:
                if not self.skip_bad:
                    raise
                log.warning("skipped %s", exc)
                self.skipped.append(SkippedMessage(str(file), index, str(exc)))
                continue
            if row is not None and self.poses is not None:
                apply_pose_row(cloud, self.poses, row)
            yield SourceFrame(cloud, file.name, index, file=file)


def apply_pose_row(cloud: PointCloud, table: PosesTable, row: int) -> None:
    """Give ``cloud`` what row ``row`` of its poses table says (see the module doc)."""
    cloud.stamp_ns = int(table.stamps_ns[row])
    cloud.world_pose = table.world_pose(row)
    if table.cloud_frames and table.cloud_frames[row]:
        cloud.frame_id = table.cloud_frames[row]
    cloud.log_time_ns = int(table.log_times_ns[row]) if table.log_times_ns is not None else cloud.stamp_ns


def open_frames(path: str | os.PathLike[str] | IO[bytes], **options: Any) -> FrameSource:
    """Open a .pcd file, a folder of .pcd frames or a recording (options as :class:`FrameSource`)."""
    return FrameSource(path, **options)


def iter_frames(path: str | os.PathLike[str] | IO[bytes], **options: Any) -> Iterator[PointCloud]:
    """The frames of ``path``, closing the input when done."""
    with FrameSource(path, **options) as source:
        yield from source
