"""One entry point for every input occlude reads: yields :class:`PointCloud` frames.

:func:`open_frames` accepts

- a ``.pcd`` file (one frame);
- a folder of ``.pcd`` frames (natural name order: ``2.pcd`` before ``10.pcd``), with an optional
  ``poses.csv`` beside them (format: :mod:`occlusion_cli.io.poses`), which sets each listed
  frame's ``stamp_ns`` and ``world_pose``;
- a ``.mcap`` recording (:class:`~occlusion_cli.io.mcap.MCAPReader`: one point-cloud topic,
  world poses from tf / odometry).

``world_pose`` from a folder: when ``poses.csv`` has the extra columns that ``occlude ingest``
writes (``tx ty tz qx qy qz qw``: the full transform world <- cloud frame), that transform;
otherwise the planar pose (x, y, yaw) of the row, taken to be the pose of the cloud's frame.

Selection works the same for every kind: ``start_ns``/``end_ns`` (stamps for folders, log time
for MCAP), ``every`` (every Nth frame) and ``skip_bad`` (unreadable frames are recorded in
``source.skipped`` instead of raising).
"""

from __future__ import annotations

import csv
import logging
import math
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import InputError, OccludeError
from occlusion_cli.io.mcap import MAGIC as MCAP_MAGIC
from occlusion_cli.io.mcap import MCAPReader, SkippedMessage, pose_matrix

log = logging.getLogger(__name__)

POSES_FILE = "poses.csv"
# Extra poses.csv columns (ignored by io.poses) holding world <- cloud frame in full.
FULL_POSE_COLUMNS = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")


def natural_key(name: str) -> list[Any]:
    """Sort key that orders embedded numbers numerically (``f2`` < ``f10``)."""
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", name)]


def input_kind(path: str | os.PathLike[str]) -> str:
    """"pcd", "folder" or "mcap"; :class:`InputError` for anything else.

    Decided by the first bytes where they are distinctive (MCAP's magic, a PCD header), else
    by the suffix.
    """
    p = Path(path)
    if p.is_dir():
        return "folder"
    try:
        with open(p, "rb") as fh:
            head = fh.read(8)
    except FileNotFoundError:
        raise InputError(p, "no such file or folder") from None
    except OSError as exc:
        raise InputError(p, f"cannot open: {exc.strerror or exc}") from None
    if head == MCAP_MAGIC or p.suffix.lower() == ".mcap":
        return "mcap"
    if p.suffix.lower() == ".pcd" or head.startswith((b"#", b"VERSION", b"FIELDS")):
        return "pcd"
    raise InputError(p, "not an input occlude reads (expected a .pcd file, a folder of .pcd, or a .mcap)")


def planar_pose(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 transform of a planar pose (metres, radians ccw about z)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _full_poses(path: Path) -> dict[str, np.ndarray]:
    """frame name -> 4x4 from the optional full-pose columns of a poses.csv (may be empty)."""
    out: dict[str, np.ndarray] = {}
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        return out
    header = [h.strip() for h in rows[0]]
    if "frame" not in header or not all(c in header for c in FULL_POSE_COLUMNS):
        return out
    idx = {c: header.index(c) for c in ("frame", *FULL_POSE_COLUMNS)}
    for row in rows[1:]:
        try:
            vals = [float(row[idx[c]]) for c in FULL_POSE_COLUMNS]
            out[row[idx["frame"]].strip()] = pose_matrix(vals[:3], vals[3:])
        except (ValueError, IndexError):
            continue  # an empty or malformed cell: the planar pose is used instead
    return out


class FrameSource:
    """Iterable of :class:`PointCloud` from any supported input (see module doc).

    Attributes: ``kind`` ("pcd", "folder", "mcap"), ``path``, ``skipped`` (what ``skip_bad``
    passed over), ``poses`` (the folder's :class:`~occlusion_cli.io.poses.PosesTable` or None),
    ``reader`` (the :class:`MCAPReader` for MCAP input), ``topic`` (the MCAP cloud topic).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        topic: str | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
        every: int = 1,
        skip_bad: bool = False,
        world_frame: str | None = None,
        tf_tolerance_ns: int = 0,
    ) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.path = Path(path)
        self.kind = input_kind(self.path)
        self.start_ns, self.end_ns, self.every, self.skip_bad = start_ns, end_ns, every, skip_bad
        self.skipped: list[SkippedMessage] = []
        self.poses = None
        self.reader: MCAPReader | None = None
        self.topic: str | None = topic
        if self.kind == "mcap":
            self.reader = MCAPReader(
                self.path,
                topics=None if topic is None else [topic],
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
            poses_path = self.path / POSES_FILE
            self._full: dict[str, np.ndarray] = {}
            if poses_path.exists():
                from occlusion_cli.io.poses import read_poses

                self.poses = read_poses(poses_path)
                self._full = _full_poses(poses_path)

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.reader is not None:
            self.reader.close()

    def __iter__(self) -> Iterator[PointCloud]:
        if self.kind == "mcap":
            assert self.reader is not None
            yield from self.reader
            return
        from occlusion_cli.io.pcd import read_pcd

        files = [self.path] if self.kind == "pcd" else self.files
        rows: dict[str, int] = {}
        if self.poses is not None:
            rows = {name: i for i, name in enumerate(self.poses.frames)}
        kept = 0
        for index, file in enumerate(files):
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
                cloud.stamp_ns = int(self.poses.stamps_ns[row])
                full = self._full.get(file.name)
                cloud.world_pose = full if full is not None else planar_pose(*self.poses.poses[row])
            yield cloud


def open_frames(path: str | os.PathLike[str], **options: Any) -> FrameSource:
    """Open a .pcd file, a folder of .pcd frames or a .mcap (options as :class:`FrameSource`)."""
    return FrameSource(path, **options)


def iter_frames(path: str | os.PathLike[str], **options: Any) -> Iterator[PointCloud]:
    """The frames of ``path``, closing the input when done."""
    with FrameSource(path, **options) as source:
        yield from source
