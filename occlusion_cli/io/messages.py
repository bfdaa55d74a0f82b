"""The format-neutral shape of a logged message, shared by every recording format.

A recording (an MCAP file, and any other log format a reader adds under ``io/``) is a set of
**channels** (topic, message encoding, schema) and a stream of **raw messages** (channel,
log time, serialized bytes). Containers produce :class:`RawMessage`; decoder factories
(:mod:`occlusion_cli.io.decoders`) turn the bytes into clouds or message objects;
:class:`~occlusion_cli.io.cloud_reader.CloudReader` does the rest (selection, poses, errors)
for every format alike.

Times are integer nanoseconds. Message type names are compared after :func:`normalize_type`
(ROS 2's ``pkg/msg/Type`` -> ``pkg/Type``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from typing import Protocol

# Schema names after normalisation.
POINTCLOUD2 = "sensor_msgs/PointCloud2"
FOXGLOVE_POINTCLOUD = "foxglove.PointCloud"
CLOUD_TYPES = frozenset({POINTCLOUD2, FOXGLOVE_POINTCLOUD})
TF_TYPES = frozenset({"tf2_msgs/TFMessage", "tf/tfMessage"})
ODOMETRY_TYPES = frozenset({"nav_msgs/Odometry"})
TWIST_TYPES = frozenset({"geometry_msgs/Twist", "geometry_msgs/TwistStamped"})
FOXGLOVE_TF_TYPES = frozenset({"foxglove.FrameTransform", "foxglove.FrameTransforms"})
POSE_TYPES = TF_TYPES | ODOMETRY_TYPES | FOXGLOVE_TF_TYPES


def normalize_type(schema_name: str) -> str:
    """``sensor_msgs/msg/PointCloud2`` -> ``sensor_msgs/PointCloud2``; other names unchanged."""
    parts = schema_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return f"{parts[0]}/{parts[2]}"
    return schema_name


@dataclasses.dataclass(frozen=True)
class Schema:
    """A message type: ``name`` (e.g. ``sensor_msgs/msg/PointCloud2``), ``encoding`` of its
    definition (``ros2msg``, ``ros1msg``, ``protobuf``, ``jsonschema``...) and ``data`` (the
    definition itself)."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclasses.dataclass(frozen=True)
class Channel:
    """A topic: ``message_encoding`` says how its messages are serialized (``cdr``, ``ros1``,
    ``protobuf``, ``json``); ``schema_id`` 0 means no schema."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: tuple[tuple[str, str], ...] = ()

    @property
    def key(self) -> tuple[int, str]:
        return (self.id, self.topic)


@dataclasses.dataclass
class RawMessage:
    """One message as stored: ``data`` is a view into the container's buffer (valid until the
    next message is requested). ``index`` counts the messages of this channel from 0, in
    log-time order, from the start of the recording (whatever window is read)."""

    channel: Channel
    schema: Schema | None
    index: int
    log_time_ns: int
    publish_time_ns: int
    data: memoryview


@dataclasses.dataclass(frozen=True)
class SkippedMessage:
    """What ``skip_bad`` passed over: ``topic`` (or "" when unknown), ``index`` (message index
    on that topic, None for a whole chunk or tail) and why."""

    topic: str
    index: int | None
    reason: str


class Problem(Exception):
    """A problem at a known place of a recording (a topic, a message index, a byte offset).

    Containers hand it to their ``on_bad`` callback, which raises the typed error or records a
    :class:`SkippedMessage` and lets reading go on.
    """

    def __init__(self, topic: str, index: int | None, reason: str) -> None:
        super().__init__(reason)
        self.topic = topic
        self.index = index
        self.reason = reason

    def describe(self) -> str:
        """``<topic> message #<index>: <reason>`` (the parts that are known)."""
        if not self.topic and self.index is None:
            return self.reason
        where = self.topic or "<unknown topic>"
        if self.index is not None:
            where += f" message #{self.index}"
        return f"{where}: {self.reason}"

    def skipped(self) -> SkippedMessage:
        return SkippedMessage(self.topic, self.index, self.reason)


#: Which channels a reader wants: (channel, its schema or None) -> bool.
ChannelFilter = Callable[[Channel, "Schema | None"], bool]
#: Called with each problem met while reading; raises to stop, returns to go on.
ProblemHandler = Callable[[Problem], None]


class MessageSource(Protocol):
    """What :class:`~occlusion_cli.io.cloud_reader.CloudReader` needs of a container.

    ``channels()`` is None when the channels are only known by reading (a file without an
    index); ``iter_messages`` yields wanted channels' messages in log-time order within
    ``[start_ns, end_ns)`` (None: unbounded), numbering each channel's messages from the start
    of the recording, and hands damage to ``on_bad``. ``whole_later`` is a hint: the caller
    reads the messages of those channels afterwards; a source may then read less of the data
    that holds them in this pass (MCAP: see McapContainer.iter_messages), the same messages.
    """

    name: str

    def channels(self) -> dict[int, Channel] | None: ...

    def schemas(self) -> dict[int, Schema]: ...

    @property
    def start_time_ns(self) -> int | None: ...

    def iter_messages(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                      on_bad: ProblemHandler, *, whole_later: ChannelFilter | None = None) -> Iterator[RawMessage]: ...

    def close(self) -> None: ...
