"""Point clouds, poses and commands from any recording container, streamed.

:class:`CloudReader` works on a :class:`~occlusion_cli.io.messages.MessageSource` (the MCAP
container, and any other format that yields raw messages): it selects the cloud topics
(by name or type), reads poses and commands in a first pass, then decodes the clouds of the
chosen topics one at a time (:mod:`occlusion_cli.io.decoders`: one decoder per channel) and
gives each its ``world_pose`` from the tf tree at its stamp. ``every``, the time window and
``skip_bad`` work the same for every format.

Poses come from ``tf2_msgs/TFMessage`` (``/tf`` and ``/tf_static``), ``nav_msgs/Odometry``
(an odometry message is one more tf edge, header.frame_id -> child_frame_id) and
``foxglove.FrameTransform(s)``; commands from ``geometry_msgs/Twist`` and ``TwistStamped``.

Every failure is an :class:`~occlusion_cli.errors.MCAPError` (a reader over another container
sets :attr:`CloudReader.error_type`, e.g. ``BagError``) naming the file, the topic and the
message index (0-based, per topic, in log-time order). With ``skip_bad=True`` a bad
message, a corrupt chunk, an unsupported schema or a truncated tail is recorded in
``reader.skipped`` and reading goes on.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import os
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import MCAPError, RecordingError
from occlusion_cli.io import decoders
from occlusion_cli.io.messages import (
    CLOUD_TYPES,
    FOXGLOVE_TF_TYPES,
    ODOMETRY_TYPES,
    POSE_TYPES,
    TF_TYPES,
    TWIST_TYPES,
    Channel,
    MessageSource,
    Problem,
    RawMessage,
    Schema,
    SkippedMessage,
    normalize_type,
)
from occlusion_cli.io.pointcloud2 import PointCloudLayoutError
from occlusion_cli.io.transforms import TransformBuffer

log = logging.getLogger(__name__)


class SeveralCloudTopicsError(RecordingError):
    """The file has more than one point-cloud topic and none was chosen (``topics`` lists them)."""

    def __init__(self, path: str | os.PathLike[str], topics: list[str]) -> None:
        super().__init__(path, f"has {len(topics)} point-cloud topics ({', '.join(topics)}); choose one")
        self.topics = topics


@dataclasses.dataclass
class CloudMessage:
    """A decoded cloud with where it came from: ``topic``, per-topic ``index``, ``log_time_ns``
    (the source message's log time; ``cloud.log_time_ns`` holds it too)."""

    topic: str
    index: int
    log_time_ns: int
    cloud: PointCloud


@dataclasses.dataclass
class CommandTrack:
    """Velocity commands over time: ``stamps_ns`` (sorted), ``v`` m/s (linear x), ``omega``
    rad/s (angular z)."""

    stamps_ns: list[int] = dataclasses.field(default_factory=list)
    v: list[float] = dataclasses.field(default_factory=list)
    omega: list[float] = dataclasses.field(default_factory=list)

    def add(self, stamp_ns: int, v: float, omega: float) -> None:
        k = bisect.bisect_right(self.stamps_ns, stamp_ns)
        self.stamps_ns.insert(k, int(stamp_ns))
        self.v.insert(k, float(v))
        self.omega.insert(k, float(omega))

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def at(self, stamp_ns: int, max_age_ns: int = 1_000_000_000) -> tuple[float, float] | None:
        """The last command issued at or before stamp_ns (zero-order hold), if at most
        ``max_age_ns`` old."""
        k = bisect.bisect_right(self.stamps_ns, stamp_ns) - 1
        if k < 0 or stamp_ns - self.stamps_ns[k] > max_age_ns:
            return None
        return self.v[k], self.omega[k]


def _get(obj: Any, *names: str, default: Any = None) -> Any:
    """Attribute or key lookup over decoded ROS 1 / ROS 2 / protobuf / JSON messages."""
    for name in names:
        if isinstance(obj, dict):
            if name in obj:
                return obj[name]
        elif hasattr(obj, name):
            return getattr(obj, name)
    return default


def _stamp_ns(stamp: Any) -> int:
    if stamp is None:
        return 0
    sec = _get(stamp, "sec", "secs", "seconds", default=0)
    nsec = _get(stamp, "nanosec", "nsecs", "nsec", "nanos", default=0)
    return int(sec) * 1_000_000_000 + int(nsec)


def _vec(v: Any, keys: str) -> list[float]:
    return [float(_get(v, k, default=0.0)) for k in keys]


def add_pose_message(transforms: TransformBuffer, commands: CommandTrack, kind: str, topic: str,
                     msg: Any, log_time_ns: int) -> None:
    """Add what a decoded pose or command message of type ``kind`` (normalised) says to
    ``transforms`` / ``commands``; ValueError / TypeError for a message that does not fit."""
    if kind in TF_TYPES:
        static = topic.rstrip("/").endswith("tf_static")
        for tr in _get(msg, "transforms", default=[]) or []:
            header = _get(tr, "header")
            t = _get(tr, "transform")
            transforms.add(
                str(_get(header, "frame_id", default="")),
                str(_get(tr, "child_frame_id", default="")),
                _stamp_ns(_get(header, "stamp")) or log_time_ns,
                _vec(_get(t, "translation"), "xyz"),
                _vec(_get(t, "rotation"), "xyzw"),
                static=static,
            )
    elif kind in ODOMETRY_TYPES:
        header = _get(msg, "header")
        pose = _get(_get(msg, "pose"), "pose")
        transforms.add(
            str(_get(header, "frame_id", default="")),
            str(_get(msg, "child_frame_id", default="")),
            _stamp_ns(_get(header, "stamp")) or log_time_ns,
            _vec(_get(pose, "position"), "xyz"),
            _vec(_get(pose, "orientation"), "xyzw"),
        )
    elif kind in FOXGLOVE_TF_TYPES:
        items = _get(msg, "transforms", default=None)
        for tr in [msg] if items is None else items:
            transforms.add(
                str(_get(tr, "parent_frame_id", default="")),
                str(_get(tr, "child_frame_id", default="")),
                _stamp_ns(_get(tr, "timestamp")) or log_time_ns,
                _vec(_get(tr, "translation"), "xyz"),
                _vec(_get(tr, "rotation"), "xyzw"),
            )
    elif kind == "geometry_msgs/TwistStamped":
        twist = _get(msg, "twist")
        stamp = _stamp_ns(_get(_get(msg, "header"), "stamp")) or log_time_ns
        commands.add(stamp, float(_get(_get(twist, "linear"), "x", default=0.0)),
                     float(_get(_get(twist, "angular"), "z", default=0.0)))
    elif kind == "geometry_msgs/Twist":
        commands.add(log_time_ns, float(_get(_get(msg, "linear"), "x", default=0.0)),
                     float(_get(_get(msg, "angular"), "z", default=0.0)))


class CloudReader:
    """Stream point clouds (with poses) from a :class:`MessageSource`.

    Parameters
    ----------
    source: the open container (closed by :meth:`close`).
    topics: cloud topics to read (exact names); default every point-cloud topic.
    types: message types to read (``sensor_msgs/PointCloud2`` matches ROS 1 and ROS 2 spellings).
    start_ns, end_ns: log-time window [start_ns, end_ns), integer nanoseconds.
    every: keep every Nth message of each topic inside the window (1 = all).
    skip_bad: record bad messages / chunks in ``skipped`` instead of raising.
    world_frame: frame that ``world_pose`` maps into; default the root of the cloud frame's tf
        tree. A cloud gets ``world_pose`` when the chain resolves at its stamp.
    tf_tolerance_ns: how far before the first / after the last sample of a dynamic edge a
        lookup may use that sample (no extrapolation beyond).
    read_poses: collect tf / odometry / twist in a first pass (False: clouds only).

    Iterating yields :class:`PointCloud`; :meth:`messages` yields :class:`CloudMessage`.
    Every cloud carries its source message's log time (``cloud.log_time_ns``), its header
    stamp (``stamp_ns``; the log time when the header has none) and ``frame_id``.
    """

    #: The typed error this reader raises (a reader over another container sets its own).
    error_type: type[RecordingError] = MCAPError

    def __init__(
        self,
        source: MessageSource,
        *,
        topics: Iterable[str] | None = None,
        types: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
        every: int = 1,
        skip_bad: bool = False,
        world_frame: str | None = None,
        tf_tolerance_ns: int = 0,
        read_poses: bool = True,
    ) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.source = source
        self.path = source.name
        self.topics = None if topics is None else list(topics)
        self._types_asked = [] if types is None else list(types)  # as spelled, for messages
        self.types = None if types is None else {normalize_type(t) for t in self._types_asked}
        self.start_ns, self.end_ns, self.every = start_ns, end_ns, every
        self.skip_bad = skip_bad
        self.world_frame = world_frame
        self.tf_tolerance_ns = tf_tolerance_ns
        self.read_poses = read_poses
        self.skipped: list[SkippedMessage] = []
        # Pose messages that could not be used (clouds then lack world_pose); never fatal.
        self.pose_problems: list[SkippedMessage] = []
        self.transforms = TransformBuffer()
        self.commands = CommandTrack()
        self._poses_loaded = False
        known = source.channels()
        if self.topics is not None and known is not None:
            names = {c.topic for c in known.values()}
            missing = [t for t in self.topics if t not in names]
            if missing:
                source.close()
                raise self.error_type(self.path, f"no topic {', '.join(missing)} (topics: {', '.join(sorted(names))})")

    # context manager
    def __enter__(self) -> CloudReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.source.close()

    @property
    def has_summary(self) -> bool:
        """Whether the channels are known before reading (an indexed file)."""
        return self.source.channels() is not None

    @property
    def start_time_ns(self) -> int | None:
        """Log time of the first message (from the index), or None without one."""
        return self.source.start_time_ns

    def _selected(self, channel: Channel, schema: Schema | None) -> bool:
        kind = normalize_type(schema.name) if schema is not None else ""
        if self.topics is not None and channel.topic not in self.topics:
            return False
        if self.types is not None:
            return kind in self.types
        if self.topics is not None:
            return True  # named explicitly: an unsupported schema is reported, not ignored
        return kind in CLOUD_TYPES

    def cloud_topics(self) -> list[str]:
        """Selected cloud topics known from the index (empty for a file without one)."""
        channels = self.source.channels()
        if channels is None:
            return []
        schemas = self.source.schemas()
        return sorted({c.topic for c in channels.values() if self._selected(c, schemas.get(c.schema_id))})

    def _types_present(self) -> list[str]:
        channels = self.source.channels() or {}
        schemas = self.source.schemas()
        return sorted({normalize_type(sc.name) for c in channels.values() if (sc := schemas.get(c.schema_id)) is not None})

    def use_single_cloud_topic(self) -> str | None:
        """Restrict reading to the one selected point-cloud topic and return it.

        None for a file without an index (its topics are only known by reading it).
        :class:`SeveralCloudTopicsError` when several topics qualify, :class:`MCAPError` when
        none does (or when the file's records contradict its index: a damage report).
        """
        topics = self.cloud_topics()
        if len(topics) > 1:
            raise SeveralCloudTopicsError(self.path, topics)
        if not topics:
            if not self.has_summary:
                return None
            check = getattr(self.source, "check_channel_records", None)
            if check is not None:  # a summary pointing at the wrong schema is damage, not absence
                check(self._fatal)
            if self.types is not None:
                raise self.error_type(self.path, f"has no topic of type {', '.join(self._types_asked)} "
                                f"(types: {', '.join(self._types_present()) or 'none'})")
            raise self.error_type(self.path, "has no point-cloud topic (see `occlude info`)")
        self.topics = topics
        return topics[0]

    def _fatal(self, problem: Problem) -> None:
        raise self.error_type(self.path, problem.describe())

    def _bad(self, problem: Problem) -> None:
        if not self.skip_bad:
            raise self.error_type(self.path, problem.describe())
        log.warning("%s: skipped %s", self.path, problem.describe())
        self.skipped.append(problem.skipped())

    # ---- poses -----------------------------------------------------------------------

    def load_poses(self, clouds_follow: bool = False) -> None:
        """First pass: read tf, tf_static, odometry and twist messages (all of the file).

        ``clouds_follow``: the cloud pass comes next and reads every chunk that holds a cloud
        whole (no time window), stopping at damage (not ``skip_bad``); the source may then
        read less of those chunks here, and their integrity is checked by that pass."""
        if self._poses_loaded:
            return
        self._poses_loaded = True

        decoder_of: dict[int, Any] = {}
        checked_later = clouds_follow and not self.skip_bad and self.start_ns is None and self.end_ns is None
        for raw in self.source.iter_messages(self._first_pass_wanted, None, None, self._bad_pose,
                                             whole_later=self._selected if checked_later else None):
            if self._first_pass_other(raw):
                continue
            ch, schema = raw.channel, raw.schema
            assert schema is not None
            if ch.id not in decoder_of:
                try:
                    decoder_of[ch.id] = decoders.message_decoder(ch, schema)
                except Exception as exc:  # the support libraries raise their own types
                    log.warning("%s: cannot decode %s (%s): %s", self.path, ch.topic, schema.name, exc)
                    decoder_of[ch.id] = None
            dec = decoder_of[ch.id]
            if dec is None:
                continue
            try:
                msg = dec(bytes(raw.data))
                add_pose_message(self.transforms, self.commands, normalize_type(schema.name), ch.topic,
                                 msg, raw.log_time_ns)
            except Exception as exc:  # a damaged pose message costs one pose, not the run
                self._bad_pose(Problem(ch.topic, raw.index, f"undecodable {schema.name}: {str(exc)[:200]}"))

    def _first_pass_wanted(self, channel: Channel, schema: Schema | None) -> bool:
        """Channels the first pass reads: poses and commands (a subclass adds its own)."""
        return schema is not None and normalize_type(schema.name) in POSE_TYPES | TWIST_TYPES

    def _first_pass_other(self, raw: RawMessage) -> bool:
        """Take a first-pass message that is not a pose or command (True when taken)."""
        return False

    def _bad_pose(self, problem: Problem) -> None:
        # Pose problems never stop cloud reading: clouds then simply lack world_pose. Debug
        # level: damage to the file (a truncated tail, a corrupt chunk) usually stops the cloud
        # pass too, which then raises the same text; messages() warns once at the end of a
        # stream that survived them.
        log.debug("%s: pose data: %s", self.path, problem.describe())
        self.pose_problems.append(problem.skipped())

    def world_pose_at(self, frame_id: str, stamp_ns: int) -> np.ndarray | None:
        """T_world<-frame_id (4, 4) at stamp_ns, or None when it does not resolve."""
        world = self.world_frame or self.transforms.root(frame_id)
        if world == frame_id.lstrip("/") and frame_id.lstrip("/") not in self.transforms.frames():
            return None if self.world_frame is None else np.eye(4)
        return self.transforms.lookup(world, frame_id, stamp_ns, self.tf_tolerance_ns)

    # ---- clouds ----------------------------------------------------------------------

    def messages(self) -> Iterator[CloudMessage]:
        """Decoded clouds of the selected topics, in log-time order."""
        if self.read_poses:
            self.load_poses(clouds_follow=True)
        decoder_of: dict[int, Any] = {}
        kept: dict[int, int] = defaultdict(int)
        seen_topics: set[str] = set()
        for raw in self.source.iter_messages(self._selected, self.start_ns, self.end_ns, self._bad):
            ch = raw.channel
            seen_topics.add(ch.topic)
            n = kept[ch.id]
            kept[ch.id] += 1
            if n % self.every:
                continue
            dec = decoder_of.get(ch.id)
            if dec is None:
                dec = decoder_of[ch.id] = decoders.cloud_decoder(ch, raw.schema)
            if isinstance(dec, str):
                self._bad(Problem(ch.topic, raw.index, dec))
                continue
            try:
                cloud = dec(raw.data)
            except (PointCloudLayoutError, ValueError, struct.error) as exc:
                self._bad(Problem(ch.topic, raw.index, f"bad point cloud: {exc}"))
                continue
            if cloud.stamp_ns == 0:
                cloud.stamp_ns = raw.log_time_ns
            cloud.log_time_ns = raw.log_time_ns
            if self.read_poses and len(self.transforms):
                wp = self.world_pose_at(cloud.frame_id, cloud.stamp_ns)
                if wp is not None:
                    cloud.world_pose = wp
            yield CloudMessage(ch.topic, raw.index, raw.log_time_ns, cloud)
        if self.topics is not None and not self.has_summary:
            missing = [t for t in self.topics if t not in seen_topics]
            if missing:
                raise self.error_type(self.path, f"no messages on topic {', '.join(missing)}")
        self._warn_unusable_poses()

    def _warn_unusable_poses(self) -> None:
        """One warning after a stream for the pose messages it could not use."""
        # The same damage met by both passes (skip_bad) was already logged as skipped.
        logged = {s.reason.rsplit(": ", 1)[-1] for s in self.skipped}
        unlogged = [p for p in self.pose_problems if p.reason.rsplit(": ", 1)[-1] not in logged]
        if unlogged:
            first = unlogged[0]
            log.warning("%s: %d pose message(s) or chunk(s) unusable, clouds may lack world_pose; "
                        "first: %s", self.path, len(unlogged),
                        Problem(first.topic, first.index, first.reason).describe())

    def __iter__(self) -> Iterator[PointCloud]:
        for m in self.messages():
            yield m.cloud


__all__ = ["CloudMessage", "CloudReader", "CommandTrack", "SeveralCloudTopicsError", "add_pose_message"]
