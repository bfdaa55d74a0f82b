"""Streaming reader of MCAP recordings: point clouds, poses (odometry, tf) and velocity commands.

Supported point-cloud messages (see docs/mcap.md):

- ROS 2 ``sensor_msgs/msg/PointCloud2`` (CDR), ROS 1 ``sensor_msgs/PointCloud2`` (ros1
  serialization): parsed by small parsers of our own, which slice the point blob out of the
  message without copying it and hand it to :mod:`occlusion_cli.io.pointcloud2`;
- ``foxglove.PointCloud`` in protobuf or JSON encoding.

Poses come from ``tf2_msgs/TFMessage`` (``/tf`` and ``/tf_static``), ``nav_msgs/Odometry``
(an odometry message is one more tf edge, header.frame_id -> child_frame_id) and
``foxglove.FrameTransform(s)``; the chain from a cloud's frame to the world frame is resolved
and interpolated (lerp + slerp) at the cloud's stamp. Commands come from ``geometry_msgs/Twist``
and ``TwistStamped``.

Memory is bounded by one chunk plus one message: chunks are read and decompressed one at a time
(the summary's chunk index says which ones hold the selected topics and time window), and each
cloud owns its arrays, so nothing of the file stays referenced. Poses and commands (small) are
collected in a first pass over only the chunks that hold them.

Every failure is an :class:`~occlusion_cli.errors.MCAPError` naming the file, the topic and the
message index (0-based, per topic, in log-time order). With ``skip_bad=True`` a bad message, a
corrupt chunk, an unsupported schema or a truncated tail is recorded in ``reader.skipped`` and
reading goes on.
"""

from __future__ import annotations

import base64
import bisect
import contextlib
import dataclasses
import io
import json
import logging
import os
import struct
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import MCAPError, OccludeError
from occlusion_cli.io.pointcloud2 import (
    FOXGLOVE_TO_ROS,
    FOXGLOVE_TYPE_NAMES,
    ROS_DATATYPES,
    PointCloudLayoutError,
    PointField,
    decode_points,
)
from occlusion_cli.io.rotation import quaternion_to_matrix

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"

# Schema names after normalisation (ROS 2's "pkg/msg/Type" -> "pkg/Type").
POINTCLOUD2 = "sensor_msgs/PointCloud2"
FOXGLOVE_POINTCLOUD = "foxglove.PointCloud"
CLOUD_TYPES = frozenset({POINTCLOUD2, FOXGLOVE_POINTCLOUD})
TF_TYPES = frozenset({"tf2_msgs/TFMessage", "tf/tfMessage"})
ODOMETRY_TYPES = frozenset({"nav_msgs/Odometry"})
TWIST_TYPES = frozenset({"geometry_msgs/Twist", "geometry_msgs/TwistStamped"})
FOXGLOVE_TF_TYPES = frozenset({"foxglove.FrameTransform", "foxglove.FrameTransforms"})
POSE_TYPES = TF_TYPES | ODOMETRY_TYPES | FOXGLOVE_TF_TYPES

# No chunk or record we read may claim more than this (a corrupt length must not allocate GBs).
MAX_RECORD_BYTES = 2 * 2**30


def normalize_type(schema_name: str) -> str:
    """``sensor_msgs/msg/PointCloud2`` -> ``sensor_msgs/PointCloud2``; other names unchanged."""
    parts = schema_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return f"{parts[0]}/{parts[2]}"
    return schema_name


# --------------------------------------------------------------------------------------------
# Low-level records
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SchemaInfo:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclasses.dataclass(frozen=True)
class ChannelInfo:
    id: int
    schema_id: int
    topic: str
    message_encoding: str

    @property
    def key(self) -> tuple[int, str]:
        return (self.id, self.topic)


@dataclasses.dataclass
class RawMessage:
    """One message as stored: ``data`` is a view into the decompressed chunk (valid until the
    next message is requested). ``index`` counts messages of this channel from 0."""

    channel: ChannelInfo
    schema: SchemaInfo | None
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


class _Bad(Exception):
    """Internal: a problem at a known place, turned into MCAPError / SkippedMessage."""

    def __init__(self, topic: str, index: int | None, reason: str) -> None:
        super().__init__(reason)
        self.topic = topic
        self.index = index
        self.reason = reason

    def describe(self) -> str:
        where = self.topic or "<unknown topic>"
        if self.index is not None:
            where += f" message #{self.index}"
        return f"{where}: {self.reason}"


def _read_str(buf: memoryview | bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise ValueError("string runs past the record")
    return bytes(buf[pos : pos + n]).decode("utf-8", "replace"), pos + n


def _parse_schema(body: memoryview) -> SchemaInfo:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = _read_str(body, 2)
    encoding, pos = _read_str(body, pos)
    (n,) = struct.unpack_from("<I", body, pos)
    pos += 4
    if pos + n > len(body):
        raise ValueError("schema data runs past the record")
    return SchemaInfo(sid, name, encoding, bytes(body[pos : pos + n]))


def _parse_channel(body: memoryview) -> ChannelInfo:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _read_str(body, 4)
    encoding, pos = _read_str(body, pos)
    return ChannelInfo(cid, sid, topic, encoding)


OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_DATA_END = 7, 8, 11, 15


def _id_map(body: memoryview, pos: int, nbytes: int) -> dict[int, int]:
    """A map<uint16 channel id, uint64> of ``nbytes`` bytes at ``pos`` (a chunk index's message
    index offsets, the statistics' per-channel message counts)."""
    if pos + nbytes > len(body):
        raise ValueError("map runs past the record")
    return {
        cid: value for cid, value in (struct.unpack_from("<HQ", body, p) for p in range(pos, pos + nbytes - 9, 10))
    }


def _parse_message(rec: memoryview) -> tuple[int, int, int, memoryview]:
    """(channel id, log_time_ns, publish_time_ns, data view) of a Message record body."""
    cid, _seq, log_time, publish_time = struct.unpack_from("<HIQQ", rec, 0)
    return cid, log_time, publish_time, rec[22:]


def _in_window(log_time_ns: int, start_ns: int | None, end_ns: int | None) -> bool:
    """Whether log_time_ns lies in [start_ns, end_ns) (None: unbounded)."""
    return (start_ns is None or log_time_ns >= start_ns) and (end_ns is None or log_time_ns < end_ns)


class _Channels:
    """Schemas and channels met so far, which channels the caller wants, and per channel how
    many messages have gone by (the 0-based message index of the next one)."""

    def __init__(
        self,
        wanted: Callable[[ChannelInfo, SchemaInfo | None], bool],
        schemas: dict[int, SchemaInfo] | None = None,
        channels: dict[int, ChannelInfo] | None = None,
    ) -> None:
        self.wanted = wanted
        self.schemas: dict[int, SchemaInfo] = dict(schemas or {})
        self.channels: dict[int, ChannelInfo] = {}
        self.want: dict[int, bool] = {}
        self.counters: dict[int, int] = defaultdict(int)
        for channel in (channels or {}).values():
            self._add_channel(channel)

    def _add_channel(self, channel: ChannelInfo) -> None:
        # MCAP repeats identical schema / channel records; the first one seen stands.
        if channel.id not in self.channels:
            self.channels[channel.id] = channel
            self.want[channel.id] = self.wanted(channel, self.schemas.get(channel.schema_id))

    def take(self, op: int, rec: memoryview) -> None:
        """Register a Schema or Channel record (other records are ignored)."""
        if op == OP_SCHEMA:
            schema = _parse_schema(rec)
            self.schemas.setdefault(schema.id, schema)
        elif op == OP_CHANNEL:
            self._add_channel(_parse_channel(rec))

    def count(self, cid: int) -> int:
        """The message index of this message of channel ``cid``; advances the counter."""
        index = self.counters[cid]
        self.counters[cid] += 1
        return index

    def raw(self, cid: int, index: int, log_time: int, publish_time: int, data: memoryview) -> RawMessage:
        channel = self.channels[cid]
        return RawMessage(channel, self.schemas.get(channel.schema_id), index, log_time, publish_time, data)


def _iter_records(buf: memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of each record in a decompressed chunk."""
    pos, end = 0, len(buf)
    while pos < end:
        if pos + 9 > end:
            raise ValueError(f"record header cut at byte {pos} of {end}")
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        pos += 9
        if pos + length > end:
            raise ValueError(f"record of {length} bytes at byte {pos} runs past the chunk end {end}")
        yield op, buf[pos : pos + length]
        pos += length


def _decompress(compression: str, data: memoryview, uncompressed_size: int, crc: int) -> memoryview:
    if uncompressed_size > MAX_RECORD_BYTES:
        raise ValueError(f"chunk claims {uncompressed_size} uncompressed bytes")
    out: bytes | memoryview
    if compression == "":
        out = data
    elif compression in ("zstd", "lz4"):
        try:
            if compression == "zstd":
                import zstandard

                out = zstandard.ZstdDecompressor().decompress(
                    bytes(data), max_output_size=uncompressed_size
                )
            else:
                import lz4.frame

                out = lz4.frame.decompress(bytes(data))
        except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError: corrupt data
            raise ValueError(f"{compression} decompression failed: {exc}") from None
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(out) != uncompressed_size:
        raise ValueError(f"chunk decompressed to {len(out)} bytes, header says {uncompressed_size}")
    if crc != 0 and zlib.crc32(out) != crc:
        raise ValueError("chunk CRC mismatch (corrupt data)")
    return memoryview(out)


def _parse_chunk(body: memoryview) -> memoryview:
    """The decompressed, CRC-checked records of a Chunk record body."""
    _start, _end, usize, crc = struct.unpack_from("<QQQI", body, 0)
    compression, pos = _read_str(body, 28)
    (n,) = struct.unpack_from("<Q", body, pos)
    pos += 8
    if pos + n > len(body):
        raise ValueError("chunk records run past the chunk record")
    return _decompress(compression, body[pos : pos + n], usize, crc)


@dataclasses.dataclass
class _ChunkRef:
    offset: int
    length: int
    start_ns: int
    end_ns: int
    message_index_offsets: dict[int, int]


@dataclasses.dataclass
class _Summary:
    schemas: dict[int, SchemaInfo]
    channels: dict[int, ChannelInfo]
    chunks: list[_ChunkRef]
    message_counts: dict[int, int]
    start_ns: int | None
    end_ns: int | None
    message_count: int


class _McapFile:
    """An open MCAP file with its summary (when the file has an intact one)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self.fh: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise MCAPError(self.path, f"cannot open: {exc.strerror or exc}") from None
        self.size = os.fstat(self.fh.fileno()).st_size
        head = self.fh.read(8)
        if head != MAGIC:
            self.fh.close()
            raise MCAPError(self.path, "not an MCAP file (bad magic bytes)")
        self.profile = ""
        try:
            op, body = self._read_record_at(8)
            if op == OP_HEADER:
                self.profile, _ = _read_str(body, 0)
        except (ValueError, struct.error):
            pass
        self.summary = self._read_summary()

    def close(self) -> None:
        self.fh.close()

    def _read_record_at(self, offset: int) -> tuple[int, memoryview]:
        self.fh.seek(offset)
        head = self.fh.read(9)
        if len(head) < 9:
            raise ValueError(f"file ends inside a record header at byte {offset}")
        op = head[0]
        (length,) = struct.unpack_from("<Q", head, 1)
        if length > min(MAX_RECORD_BYTES, self.size - offset - 9):
            raise ValueError(f"record at byte {offset} claims {length} bytes, past the file end")
        body = self.fh.read(length)
        if len(body) != length:
            raise ValueError(f"file ends inside a record at byte {offset}")
        return op, memoryview(body)

    def _read_summary(self) -> _Summary | None:
        """The summary section, or None when missing or damaged (then we read linearly)."""
        if self.size < 8 + 9 + 20 + 8:
            return None
        try:
            self.fh.seek(self.size - 8)
            if self.fh.read(8) != MAGIC:
                return None
            op, body = self._read_record_at(self.size - 8 - 9 - 20)
            if op != OP_FOOTER:
                return None
            summary_start, _offset_start, _crc = struct.unpack_from("<QQI", body, 0)
            if summary_start == 0:
                return None
            end = self.size - 8 - 9 - 20
            schemas: dict[int, SchemaInfo] = {}
            channels: dict[int, ChannelInfo] = {}
            chunks: list[_ChunkRef] = []
            counts: dict[int, int] = {}
            start_ns = end_ns = None
            total = 0
            self.fh.seek(summary_start)
            raw = memoryview(self.fh.read(end - summary_start))
            for op, body in _iter_records(raw):
                if op == OP_SCHEMA:
                    s = _parse_schema(body)
                    schemas[s.id] = s
                elif op == OP_CHANNEL:
                    c = _parse_channel(body)
                    channels[c.id] = c
                elif op == OP_CHUNK_INDEX:
                    t0, t1, off, length, mlen = struct.unpack_from("<QQQQI", body, 0)
                    chunks.append(_ChunkRef(off, length, t0, t1, _id_map(body, 36, mlen)))
                elif op == OP_STATISTICS:
                    total, _s, _c, _a, _m, _ch, t0, t1, clen = struct.unpack_from(
                        "<QHIIIIQQI", body, 0
                    )
                    start_ns, end_ns = t0, t1
                    counts = _id_map(body, 46, clen)
            for ch in chunks:
                if ch.offset + ch.length > summary_start:
                    return None
            return _Summary(schemas, channels, chunks, counts, start_ns, end_ns, total)
        except (ValueError, struct.error, OSError):
            log.warning("%s: summary section unreadable, reading the file linearly", self.path)
            return None

    # ---- message iteration ------------------------------------------------------------

    def iter_messages(
        self,
        wanted: Callable[[ChannelInfo, SchemaInfo | None], bool],
        start_ns: int | None,
        end_ns: int | None,
        on_bad: Callable[[_Bad], None],
    ) -> Iterator[RawMessage]:
        """Messages of wanted channels in [start_ns, end_ns) log time, in log-time order within
        each chunk and chunks in start-time order. ``on_bad`` is called for a corrupt chunk or
        truncated tail (it raises, or records and returns to go on)."""
        if self.summary is not None and self.summary.chunks:
            yield from self._iter_indexed(wanted, start_ns, end_ns, on_bad)
        else:
            yield from self._iter_linear(wanted, start_ns, end_ns, on_bad)

    def _iter_indexed(self, wanted, start_ns, end_ns, on_bad) -> Iterator[RawMessage]:
        s = self.summary
        assert s is not None
        known = _Channels(wanted, s.schemas, s.channels)
        for ref in sorted(s.chunks, key=lambda c: (c.start_ns, c.offset)):
            ids = [cid for cid in ref.message_index_offsets if known.want.get(cid, False)]
            if ref.message_index_offsets and not ids:
                continue
            outside = (start_ns is not None and ref.end_ns < start_ns) or (
                end_ns is not None and ref.start_ns >= end_ns
            )
            if outside and self._count_from_indexes(ref, ids, known.counters):
                continue
            try:
                op, body = self._read_record_at(ref.offset)
                if op != OP_CHUNK:
                    raise ValueError(f"no chunk record at byte {ref.offset}")
                records = _parse_chunk(body)
                msgs: list[tuple[int, int, int, int, memoryview]] = []
                for op, rec in _iter_records(records):
                    if op == OP_MESSAGE:
                        cid, lt, pt, data = _parse_message(rec)
                        msgs.append((lt, len(msgs), cid, pt, data))
                    else:
                        known.take(op, rec)
            except (ValueError, struct.error, OSError) as exc:
                on_bad(self._corrupt_chunk(ref, ids, known, exc))
                continue
            msgs.sort(key=lambda m: (m[0], m[1]))
            for lt, _i, cid, pt, data in msgs:
                if not known.want.get(cid, False):
                    continue
                index = known.count(cid)
                if _in_window(lt, start_ns, end_ns):
                    yield known.raw(cid, index, lt, pt, data)
            del msgs, records, body

    def _corrupt_chunk(self, ref: _ChunkRef, ids: list[int], known: _Channels, exc: Exception) -> _Bad:
        """The report of an unreadable indexed chunk; advances the counters past it."""
        channels = known.channels
        first = {cid: known.counters[cid] for cid in ids}
        counted = self._count_from_indexes(ref, ids, known.counters)
        where = ", ".join(
            f"{channels[c].topic} from message #{first[c]}" for c in ids if c in channels
        ) or "unknown topics"
        return _Bad(
            ", ".join(sorted({channels[c].topic for c in ids if c in channels})),
            first[ids[0]] if len(ids) == 1 else None,
            f"corrupt chunk at byte {ref.offset} ({where}"
            f"{'' if counted else '; later message indexes may be off'}): {exc}",
        )

    def _count_from_indexes(self, ref: _ChunkRef, ids: list[int], counters: dict[int, int]) -> bool:
        """Advance per-channel counters by a skipped chunk's message counts (MessageIndex
        records); False when they cannot be read, or the chunk has none (then its messages
        can only be counted by reading it)."""
        if not ids:
            return False
        try:
            for cid in ids:
                op, body = self._read_record_at(ref.message_index_offsets[cid])
                if op != OP_MESSAGE_INDEX:
                    return False
                (_cid, nbytes) = struct.unpack_from("<HI", body, 0)
                counters[cid] += nbytes // 16
            return True
        except (ValueError, struct.error, OSError):
            return False

    def _iter_linear(self, wanted, start_ns, end_ns, on_bad) -> Iterator[RawMessage]:
        known = _Channels(wanted)
        last: tuple[str, int] | None = None  # topic and index of the last wanted message

        def take(op: int, rec: memoryview) -> Iterator[RawMessage]:
            nonlocal last
            if op != OP_MESSAGE:
                known.take(op, rec)
                return
            cid, lt, pt, data = _parse_message(rec)
            if cid not in known.channels:
                raise ValueError(f"message on unknown channel id {cid}")
            if not known.want[cid]:
                return
            index = known.count(cid)
            last = (known.channels[cid].topic, index)
            if _in_window(lt, start_ns, end_ns):
                yield known.raw(cid, index, lt, pt, data)

        def bad(what: str, exc: Exception) -> _Bad:
            # The damage is somewhere after the last message that was read whole.
            if last is None:
                return _Bad("", None, f"{what}: {exc}")
            topic, index = last
            return _Bad(topic, index + 1, f"{what} after {topic} message #{index}: {exc}")

        pos = 8
        while True:
            try:
                op, body = self._read_record_at(pos)
            except (ValueError, struct.error) as exc:
                on_bad(bad("truncated or corrupt" + ("" if last else " before any selected message"), exc))
                return
            start = pos
            pos += 9 + len(body)
            if op == OP_DATA_END or op == OP_FOOTER:
                return
            try:
                if op == OP_CHUNK:
                    for cop, rec in _iter_records(_parse_chunk(body)):
                        yield from take(cop, rec)
                else:
                    yield from take(op, body)
            except (ValueError, struct.error) as exc:
                on_bad(bad(f"corrupt chunk at byte {start}", exc))


# --------------------------------------------------------------------------------------------
# Point-cloud message decoders
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class _PC2:
    stamp_ns: int
    frame_id: str
    height: int
    width: int
    fields: list[PointField]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview


class _Cursor:
    """Bounds-checked reading of a serialized message (ROS 1 or CDR, either byte order)."""

    __slots__ = ("buf", "pos", "order", "origin", "align")

    def __init__(self, buf: memoryview, pos: int, order: str, align: bool) -> None:
        self.buf, self.pos, self.order, self.origin, self.align = buf, pos, order, pos, align

    def _aligned(self, n: int) -> None:
        if self.align:
            self.pos += (-(self.pos - self.origin)) % n

    def u8(self) -> int:
        if self.pos + 1 > len(self.buf):
            raise PointCloudLayoutError("message ends early")
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def u32(self) -> int:
        self._aligned(4)
        if self.pos + 4 > len(self.buf):
            raise PointCloudLayoutError("message ends early")
        (v,) = struct.unpack_from(self.order + "I", self.buf, self.pos)
        self.pos += 4
        return v

    def i32(self) -> int:
        v = self.u32()
        return v - (1 << 32) if v >= 1 << 31 else v

    def blob(self) -> memoryview:
        n = self.u32()
        if self.pos + n > len(self.buf):
            raise PointCloudLayoutError(f"a {n}-byte array runs past the message end")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def string(self) -> str:
        raw = bytes(self.blob())
        if self.align and raw.endswith(b"\x00"):  # CDR strings carry their terminator
            raw = raw[:-1]
        return raw.decode("utf-8", "replace")


def _parse_pc2_body(c: _Cursor, ros1: bool) -> _PC2:
    if ros1:
        c.u32()  # seq
        sec, nsec = c.u32(), c.u32()
    else:
        sec, nsec = c.i32(), c.u32()
    frame_id = c.string()
    height, width = c.u32(), c.u32()
    nfields = c.u32()
    if nfields > 10_000:
        raise PointCloudLayoutError(f"{nfields} point fields is not plausible")
    fields = []
    for _ in range(nfields):
        name = c.string()
        offset = c.u32()
        datatype = c.u8()
        count = c.u32()
        fields.append(PointField(name, offset, datatype, count))
    is_bigendian = bool(c.u8())
    point_step, row_step = c.u32(), c.u32()
    data = c.blob()
    return _PC2(sec * 1_000_000_000 + nsec, frame_id, height, width, fields, is_bigendian,
                point_step, row_step, data)


def parse_pointcloud2_cdr(buf: memoryview) -> _PC2:
    """Parse a CDR-encoded ROS 2 sensor_msgs/msg/PointCloud2 (data is a view into ``buf``)."""
    if len(buf) < 4:
        raise PointCloudLayoutError("message shorter than the CDR header")
    kind = buf[1]
    if kind not in (0, 1):
        raise PointCloudLayoutError(f"unsupported CDR representation 0x{buf[0]:02x}{kind:02x}")
    return _parse_pc2_body(_Cursor(buf, 4, "<" if kind == 1 else ">", True), ros1=False)


def parse_pointcloud2_ros1(buf: memoryview) -> _PC2:
    """Parse a ROS 1 serialized sensor_msgs/PointCloud2 (data is a view into ``buf``)."""
    return _parse_pc2_body(_Cursor(buf, 0, "<", False), ros1=True)


def _pc2_to_cloud(m: _PC2) -> PointCloud:
    return decode_points(
        m.fields,
        m.data,
        width=m.width,
        height=m.height,
        point_step=m.point_step,
        row_step=m.row_step,
        is_bigendian=m.is_bigendian,
        stamp_ns=m.stamp_ns,
        frame_id=m.frame_id,
    )


def pose_matrix(translation: Iterable[float], quaternion_xyzw: Iterable[float]) -> np.ndarray:
    """4x4 homogeneous transform from a translation (m) and a quaternion (x, y, z, w)."""
    t = np.eye(4)
    t[:3, :3] = quaternion_to_matrix(quaternion_xyzw)
    t[:3, 3] = list(translation)
    return t


def _foxglove_cloud(stamp_ns: int, frame_id: str, position, orientation, stride: int,
                    fields: list[PointField], data: memoryview | bytes) -> PointCloud:
    if stride <= 0:
        raise PointCloudLayoutError(f"point_stride must be positive, got {stride}")
    if len(data) % stride:
        raise PointCloudLayoutError(
            f"data holds {len(data)} bytes, not a multiple of point_stride {stride}"
        )
    cloud = decode_points(fields, data, width=len(data) // stride, height=1, point_step=stride,
                          stamp_ns=stamp_ns, frame_id=frame_id)
    pose = pose_matrix(position, orientation) if any(orientation) else np.eye(4)
    if not np.allclose(pose, np.eye(4)):
        # foxglove.PointCloud points are relative to ``pose`` in frame_id; the PointCloud model
        # holds points in frame_id with the sensor at sensor_pose (PCD VIEWPOINT semantics).
        rot, trans = pose[:3, :3], pose[:3, 3]
        pts = (cloud.points.astype(np.float64) @ rot.T + trans).astype(cloud.points.dtype)
        normals = None if cloud.normals is None else (cloud.normals @ rot.T).astype(cloud.normals.dtype)
        cloud = cloud.replace(points=pts, normals=normals, sensor_pose=pose)
    return cloud


def _fox_fields(items: Iterable[tuple[str, int, int]]) -> list[PointField]:
    out = []
    for name, offset, ftype in items:
        if ftype not in FOXGLOVE_TO_ROS:
            raise PointCloudLayoutError(f"field {name!r} has unknown numeric type {ftype}")
        out.append(PointField(name, int(offset), FOXGLOVE_TO_ROS[ftype], 1))
    return out


def _json_cloud(buf: memoryview) -> PointCloud:
    try:
        msg = json.loads(bytes(buf))
        ts = msg.get("timestamp") or {}
        stamp = int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", ts.get("nanosec", 0)))
        pose = msg.get("pose") or {}
        p, o = pose.get("position") or {}, pose.get("orientation") or {}
        items = []
        for f in msg.get("fields", []):
            t = f.get("type", 0)
            t = FOXGLOVE_TYPE_NAMES.get(t, 0) if isinstance(t, str) else int(t)
            items.append((str(f["name"]), int(f.get("offset", 0)), t))
        data = base64.b64decode(msg.get("data", ""), validate=True)
        return _foxglove_cloud(
            stamp, str(msg.get("frame_id", "")),
            [float(p.get(k, 0.0)) for k in "xyz"],
            [float(o.get(k, 1.0 if k == "w" else 0.0)) for k in "xyzw"],
            int(msg.get("point_stride", 0)), _fox_fields(items), data,
        )
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        if isinstance(exc, PointCloudLayoutError):
            raise
        raise PointCloudLayoutError(f"bad JSON foxglove.PointCloud: {exc}") from None


def _mcap_schema(schema: SchemaInfo) -> Any:
    """The mcap library's Schema record of ``schema`` (what its decoder factories take)."""
    from mcap.records import Schema

    return Schema(id=schema.id, name=schema.name, encoding=schema.encoding, data=schema.data)


def _protobuf_decoder(schema: SchemaInfo) -> Callable[[bytes], Any]:
    from mcap_protobuf.decoder import DecoderFactory

    dec = DecoderFactory().decoder_for("protobuf", _mcap_schema(schema))
    if dec is None:
        raise ValueError("no protobuf decoder for this schema")
    return dec


def _cloud_decoder(channel: ChannelInfo, schema: SchemaInfo | None) -> Callable[[memoryview], PointCloud] | str:
    """A function decoding this channel's messages to clouds, or the reason there is none."""
    if schema is None:
        return "channel has no schema"
    kind = normalize_type(schema.name)
    enc = channel.message_encoding
    if kind == POINTCLOUD2 and enc == "cdr":
        return lambda b: _pc2_to_cloud(parse_pointcloud2_cdr(b))
    if kind == POINTCLOUD2 and enc == "ros1":
        return lambda b: _pc2_to_cloud(parse_pointcloud2_ros1(b))
    if kind == FOXGLOVE_POINTCLOUD and enc == "json":
        return _json_cloud
    if kind == FOXGLOVE_POINTCLOUD and enc == "protobuf":
        try:
            dec = _protobuf_decoder(schema)
        except Exception as exc:  # protobuf raises many types for a bad descriptor set
            return f"unreadable protobuf schema: {exc}"

        def decode(b: memoryview) -> PointCloud:
            try:
                m = dec(bytes(b))
            except Exception as exc:
                raise PointCloudLayoutError(f"protobuf decode failed: {exc}") from None
            return _foxglove_cloud(
                m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos, m.frame_id,
                [m.pose.position.x, m.pose.position.y, m.pose.position.z],
                [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w],
                m.point_stride, _fox_fields((f.name, f.offset, f.type) for f in m.fields), m.data,
            )

        return decode
    return (
        f"unsupported schema {schema.name!r} (schema encoding {schema.encoding!r}, message "
        f"encoding {enc!r}); supported: ROS 1/2 sensor_msgs/PointCloud2, foxglove.PointCloud "
        "(protobuf or json)"
    )


@contextlib.contextmanager
def _silenced() -> Iterator[None]:
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        yield


def _generic_decoder(channel: ChannelInfo, schema: SchemaInfo) -> Callable[[bytes], Any]:
    """The mcap support libraries' decoder for small messages (tf, odometry, twist)."""
    s = _mcap_schema(schema)
    enc = channel.message_encoding
    # The ROS support libraries print parse problems of a bad schema; the library must not
    # print (stdout carries the CLI's JSON), so their output is swallowed and the exception
    # they raise is reported instead.
    quiet = _silenced()
    if enc == "cdr":
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory

        with quiet:
            dec = Ros2Factory().decoder_for(enc, s)
    elif enc == "ros1":
        from mcap_ros1.decoder import DecoderFactory as Ros1Factory

        with quiet:
            dec = Ros1Factory().decoder_for(enc, s)
    elif enc == "protobuf":
        dec = _protobuf_decoder(schema)
    elif enc == "json":
        def dec(b: bytes) -> Any:
            return json.loads(b)
    else:
        dec = None
    if dec is None:
        raise ValueError(f"no decoder for message encoding {enc!r}")
    return dec


# --------------------------------------------------------------------------------------------
# Transforms: buffer, chain lookup, interpolation
# --------------------------------------------------------------------------------------------


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (x, y, z, w) at fraction u in [0, 1]."""
    q0 = np.asarray(q0, dtype=np.float64) / np.linalg.norm(q0)
    q1 = np.asarray(q1, dtype=np.float64) / np.linalg.norm(q1)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(dot, 1.0))
    s = np.sin(theta)
    return (np.sin((1 - u) * theta) * q0 + np.sin(u * theta) * q1) / s


@dataclasses.dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int] = dataclasses.field(default_factory=list)
    translations: list[tuple[float, float, float]] = dataclasses.field(default_factory=list)
    rotations: list[tuple[float, float, float, float]] = dataclasses.field(default_factory=list)
    _sorted: bool = True

    def add(self, stamp_ns: int, t, q) -> None:
        if self.stamps and stamp_ns < self.stamps[-1]:
            self._sorted = False
        self.stamps.append(int(stamp_ns))
        tx, ty, tz = (float(v) for v in t)
        qx, qy, qz, qw = (float(v) for v in q)
        self.translations.append((tx, ty, tz))
        self.rotations.append((qx, qy, qz, qw))

    def at(self, stamp_ns: int, tolerance_ns: int) -> np.ndarray | None:
        if not self._sorted:
            order = sorted(range(len(self.stamps)), key=self.stamps.__getitem__)
            self.stamps = [self.stamps[i] for i in order]
            self.translations = [self.translations[i] for i in order]
            self.rotations = [self.rotations[i] for i in order]
            self._sorted = True
        if self.static:
            return pose_matrix(self.translations[-1], self.rotations[-1])
        k = bisect.bisect_left(self.stamps, stamp_ns)
        n = len(self.stamps)
        if k < n and self.stamps[k] == stamp_ns:
            return pose_matrix(self.translations[k], self.rotations[k])
        if k == 0 or k == n:
            j = 0 if k == 0 else n - 1
            if abs(self.stamps[j] - stamp_ns) <= tolerance_ns:
                return pose_matrix(self.translations[j], self.rotations[j])
            return None
        t0, t1 = self.stamps[k - 1], self.stamps[k]
        u = (stamp_ns - t0) / (t1 - t0)
        trans = (1 - u) * np.asarray(self.translations[k - 1]) + u * np.asarray(self.translations[k])
        rot = slerp(np.asarray(self.rotations[k - 1]), np.asarray(self.rotations[k]), u)
        return pose_matrix(trans, rot)


class TransformBuffer:
    """Timed transforms between frames (a tree: each child has one parent), like tf2's buffer.

    An edge parent <- child holds samples (stamp_ns, translation m, quaternion xyzw); static
    edges hold one that is valid at every time. :meth:`lookup` composes the chain between two
    frames, interpolating each dynamic edge at the requested stamp (lerp for translation, slerp
    for rotation) and never extrapolating beyond ``tolerance_ns`` past the first/last sample.
    """

    def __init__(self) -> None:
        self.edges: dict[str, _Edge] = {}
        self.conflicts = 0

    def add(self, parent: str, child: str, stamp_ns: int, translation, rotation_xyzw, *, static: bool = False) -> None:
        """Add a sample of parent <- child; ValueError for a non-finite or non-unit transform."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if not parent or not child or parent == child:
            return
        t = np.asarray(list(translation), dtype=np.float64)
        q = np.asarray(list(rotation_xyzw), dtype=np.float64)
        if t.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise ValueError(f"non-finite transform {parent} <- {child}")
        with np.errstate(over="ignore"):  # a corrupt 1e300 component is refused, not warned
            norm = float(np.linalg.norm(q))
        if not 0.5 < norm < 2.0:
            # ROS requires unit quaternions; far from unit means a corrupt or unset rotation
            raise ValueError(f"transform {parent} <- {child} has a non-unit quaternion {q.tolist()}")
        edge = self.edges.get(child)
        if edge is None:
            edge = self.edges[child] = _Edge(parent, static)
        elif edge.parent != parent:
            self.conflicts += 1  # tf allows re-parenting; we keep the first parent seen
            return
        if static:
            edge.static = True
            edge.stamps, edge.translations, edge.rotations = [], [], []
        edge.add(stamp_ns, translation, rotation_xyzw)

    def __len__(self) -> int:
        return len(self.edges)

    def frames(self) -> set[str]:
        return set(self.edges) | {e.parent for e in self.edges.values()}

    def root(self, frame: str) -> str:
        """The top of the tree above ``frame``."""
        frame = frame.lstrip("/")
        seen = {frame}
        while frame in self.edges:
            frame = self.edges[frame].parent
            if frame in seen:
                break  # a cycle in the recorded tf: stop rather than loop
            seen.add(frame)
        return frame

    def _to_root(self, frame: str, stamp_ns: int, tolerance_ns: int) -> dict[str, np.ndarray]:
        """{ancestor: T_ancestor<-frame} for frame and each ancestor reachable at stamp_ns
        (climbing stops at an edge with no sample close enough)."""
        out = {frame: np.eye(4)}
        acc = np.eye(4)
        while frame in self.edges:
            edge = self.edges[frame]
            t = edge.at(stamp_ns, tolerance_ns)
            if t is None:
                break
            acc = t @ acc
            frame = edge.parent
            if frame in out:
                break  # a cycle in the recorded tf
            out[frame] = acc
        return out

    def lookup(self, target: str, source: str, stamp_ns: int, tolerance_ns: int = 0) -> np.ndarray | None:
        """T_target<-source (4, 4) at stamp_ns, or None when the frames are not connected or an
        edge on the chain has no sample close enough."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        up_s = self._to_root(source, stamp_ns, tolerance_ns)
        up_t = self._to_root(target, stamp_ns, tolerance_ns)
        for frame, t_frame_source in up_s.items():  # nearest common ancestor first
            if frame in up_t:
                return np.linalg.inv(up_t[frame]) @ t_frame_source
        return None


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


# --------------------------------------------------------------------------------------------
# The reader
# --------------------------------------------------------------------------------------------


class SeveralCloudTopicsError(MCAPError):
    """The file has more than one point-cloud topic and none was chosen (``topics`` lists them)."""

    def __init__(self, path: str | os.PathLike[str], topics: list[str]) -> None:
        super().__init__(path, f"has {len(topics)} point-cloud topics ({', '.join(topics)}); choose one")
        self.topics = topics


@dataclasses.dataclass
class CloudMessage:
    """A decoded cloud with where it came from: ``topic``, per-topic ``index``, ``log_time_ns``."""

    topic: str
    index: int
    log_time_ns: int
    cloud: PointCloud


class MCAPReader:
    """Stream point clouds (with poses) from an MCAP file.

    Parameters
    ----------
    path: the .mcap file.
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
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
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
        self.path = Path(path)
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
        self._file = _McapFile(self.path)
        if self.topics is not None and self._file.summary is not None:
            known = {c.topic for c in self._file.summary.channels.values()}
            missing = [t for t in self.topics if t not in known]
            if missing:
                self._file.close()
                raise MCAPError(
                    self.path, f"no topic {', '.join(missing)} (topics: {', '.join(sorted(known))})"
                )

    # context manager
    def __enter__(self) -> MCAPReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    @property
    def profile(self) -> str:
        return self._file.profile

    @property
    def has_summary(self) -> bool:
        """Whether the file has an intact summary (channels known before reading)."""
        return self._file.summary is not None

    @property
    def start_time_ns(self) -> int | None:
        """Log time of the first message (from the summary), or None without a summary."""
        s = self._file.summary
        return None if s is None or not s.message_count else s.start_ns

    def _selected(self, channel: ChannelInfo, schema: SchemaInfo | None) -> bool:
        kind = normalize_type(schema.name) if schema is not None else ""
        if self.topics is not None and channel.topic not in self.topics:
            return False
        if self.types is not None:
            return kind in self.types
        if self.topics is not None:
            return True  # named explicitly: an unsupported schema is reported, not ignored
        return kind in CLOUD_TYPES

    def cloud_topics(self) -> list[str]:
        """Selected cloud topics known from the summary (empty for a file without one)."""
        s = self._file.summary
        if s is None:
            return []
        return sorted({c.topic for c in s.channels.values() if self._selected(c, s.schemas.get(c.schema_id))})

    def _types_present(self) -> list[str]:
        """Message types of the summary's channels (normalised), sorted."""
        s = self._file.summary
        if s is None:
            return []
        return sorted({normalize_type(sc.name) for c in s.channels.values()
                       if (sc := s.schemas.get(c.schema_id)) is not None})

    def use_single_cloud_topic(self) -> str | None:
        """Restrict reading to the one selected point-cloud topic and return it.

        None for a file without a summary (its topics are only known by reading it).
        :class:`SeveralCloudTopicsError` when several topics qualify, :class:`MCAPError` when
        none does.
        """
        topics = self.cloud_topics()
        if len(topics) > 1:
            raise SeveralCloudTopicsError(self.path, topics)
        if not topics:
            if self.has_summary and self.types is not None:
                raise MCAPError(self.path, f"has no topic of type {', '.join(self._types_asked)} "
                                f"(types: {', '.join(self._types_present()) or 'none'})")
            if self.has_summary:
                raise MCAPError(self.path, "has no point-cloud topic (see `occlude info`)")
            return None
        self.topics = topics
        return topics[0]

    def _bad(self, bad: _Bad) -> None:
        if not self.skip_bad:
            raise MCAPError(self.path, bad.describe())
        log.warning("%s: skipped %s", self.path, bad.describe())
        self.skipped.append(SkippedMessage(bad.topic, bad.index, bad.reason))

    # ---- poses -----------------------------------------------------------------------

    def load_poses(self) -> None:
        """First pass: read tf, tf_static, odometry and twist messages (all of the file)."""
        if self._poses_loaded:
            return
        self._poses_loaded = True

        def wanted(ch: ChannelInfo, schema: SchemaInfo | None) -> bool:
            return schema is not None and normalize_type(schema.name) in POSE_TYPES | TWIST_TYPES

        decoders: dict[int, Callable[[bytes], Any] | None] = {}
        for raw in self._file.iter_messages(wanted, None, None, self._bad_pose):
            ch, schema = raw.channel, raw.schema
            assert schema is not None
            if ch.id not in decoders:
                try:
                    decoders[ch.id] = _generic_decoder(ch, schema)
                except Exception as exc:  # the support libraries raise their own types
                    log.warning("%s: cannot decode %s (%s): %s", self.path, ch.topic, schema.name, exc)
                    decoders[ch.id] = None
            dec = decoders[ch.id]
            if dec is None:
                continue
            try:
                msg = dec(bytes(raw.data))
                self._add_pose_message(normalize_type(schema.name), ch.topic, msg, raw.log_time_ns)
            except Exception as exc:  # a damaged pose message costs one pose, not the run
                self._bad_pose(_Bad(ch.topic, raw.index, f"undecodable {schema.name}: {exc}"))

    def _bad_pose(self, bad: _Bad) -> None:
        # Pose problems never stop cloud reading: clouds then simply lack world_pose. Debug
        # level: damage to the file (a truncated tail, a corrupt chunk) usually stops the cloud
        # pass too, which then raises the same text; messages() warns once at the end of a
        # stream that survived them.
        log.debug("%s: pose data: %s", self.path, bad.describe())
        self.pose_problems.append(SkippedMessage(bad.topic, bad.index, bad.reason))

    def _add_pose_message(self, kind: str, topic: str, msg: Any, log_time_ns: int) -> None:
        if kind in TF_TYPES:
            static = topic.rstrip("/").endswith("tf_static")
            for tr in _get(msg, "transforms", default=[]) or []:
                header = _get(tr, "header")
                t = _get(tr, "transform")
                self.transforms.add(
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
            self.transforms.add(
                str(_get(header, "frame_id", default="")),
                str(_get(msg, "child_frame_id", default="")),
                _stamp_ns(_get(header, "stamp")) or log_time_ns,
                _vec(_get(pose, "position"), "xyz"),
                _vec(_get(pose, "orientation"), "xyzw"),
            )
        elif kind in FOXGLOVE_TF_TYPES:
            items = _get(msg, "transforms", default=None)
            for tr in [msg] if items is None else items:
                self.transforms.add(
                    str(_get(tr, "parent_frame_id", default="")),
                    str(_get(tr, "child_frame_id", default="")),
                    _stamp_ns(_get(tr, "timestamp")) or log_time_ns,
                    _vec(_get(tr, "translation"), "xyz"),
                    _vec(_get(tr, "rotation"), "xyzw"),
                )
        elif kind == "geometry_msgs/TwistStamped":
            twist = _get(msg, "twist")
            stamp = _stamp_ns(_get(_get(msg, "header"), "stamp")) or log_time_ns
            self.commands.add(stamp, float(_get(_get(twist, "linear"), "x", default=0.0)),
                              float(_get(_get(twist, "angular"), "z", default=0.0)))
        elif kind == "geometry_msgs/Twist":
            self.commands.add(log_time_ns, float(_get(_get(msg, "linear"), "x", default=0.0)),
                              float(_get(_get(msg, "angular"), "z", default=0.0)))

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
            self.load_poses()
        decoders: dict[int, Callable[[memoryview], PointCloud] | str] = {}
        kept: dict[int, int] = defaultdict(int)
        seen_topics: set[str] = set()
        for raw in self._file.iter_messages(self._selected, self.start_ns, self.end_ns, self._bad):
            ch = raw.channel
            seen_topics.add(ch.topic)
            n = kept[ch.id]
            kept[ch.id] += 1
            if n % self.every:
                continue
            dec = decoders.get(ch.id)
            if dec is None:
                dec = decoders[ch.id] = _cloud_decoder(ch, raw.schema)
            if isinstance(dec, str):
                self._bad(_Bad(ch.topic, raw.index, dec))
                continue
            try:
                cloud = dec(raw.data)
            except (PointCloudLayoutError, ValueError, struct.error) as exc:
                self._bad(_Bad(ch.topic, raw.index, f"bad point cloud: {exc}"))
                continue
            if cloud.stamp_ns == 0:
                cloud.stamp_ns = raw.log_time_ns
            if self.read_poses and len(self.transforms):
                wp = self.world_pose_at(cloud.frame_id, cloud.stamp_ns)
                if wp is not None:
                    cloud.world_pose = wp
            yield CloudMessage(ch.topic, raw.index, raw.log_time_ns, cloud)
        if self.topics is not None and self._file.summary is None:
            missing = [t for t in self.topics if t not in seen_topics]
            if missing:
                raise MCAPError(self.path, f"no messages on topic {', '.join(missing)}")
        # The same damage met by both passes (skip_bad) was already logged as skipped.
        logged = {s.reason.rsplit(": ", 1)[-1] for s in self.skipped}
        unlogged = [p for p in self.pose_problems if p.reason.rsplit(": ", 1)[-1] not in logged]
        if unlogged:
            first = unlogged[0]
            log.warning("%s: %d pose message(s) or chunk(s) unusable, clouds may lack world_pose; "
                        "first: %s", self.path, len(unlogged),
                        _Bad(first.topic, first.index, first.reason).describe())

    def __iter__(self) -> Iterator[PointCloud]:
        for m in self.messages():
            yield m.cloud


def read_mcap_clouds(path: str | os.PathLike[str], **options: Any) -> Iterator[PointCloud]:
    """Stream the point clouds of an MCAP file (options as :class:`MCAPReader`)."""
    with MCAPReader(path, **options) as reader:
        yield from reader


# --------------------------------------------------------------------------------------------
# Summary for `occlude info`
# --------------------------------------------------------------------------------------------


def summarize_mcap(path: str | os.PathLike[str], *, inspect_clouds: bool = True) -> dict[str, Any]:
    """What an MCAP file holds: profile, time span, per topic the type, encoding and message
    count, and for point-cloud topics the fields (name, datatype, count) and sizes
    (width x height, point_step) of their first message.

    Times are integer ns; ``duration_s`` is float seconds. Counts come from the summary's
    statistics when present, else from a linear pass.
    """
    f = _McapFile(path)
    try:
        s = f.summary
        topics: dict[tuple[int, str], dict[str, Any]] = {}
        problems: list[str] = []
        start = end = None
        total = 0
        if s is not None and s.message_count:
            for cid, ch in sorted(s.channels.items()):
                sc = s.schemas.get(ch.schema_id)
                topics[ch.key] = {
                    "topic": ch.topic,
                    "type": sc.name if sc else "",
                    "message_encoding": ch.message_encoding,
                    "messages": int(s.message_counts.get(cid, 0)),
                }
            start, end, total = s.start_ns, s.end_ns, s.message_count
        else:
            def note(bad: _Bad) -> None:
                problems.append(bad.describe())

            for raw in f.iter_messages(lambda c, sc: True, None, None, note):
                ch = raw.channel
                entry = topics.setdefault(ch.key, {
                    "topic": ch.topic,
                    "type": raw.schema.name if raw.schema else "",
                    "message_encoding": ch.message_encoding,
                    "messages": 0,
                })
                entry["messages"] += 1
                total += 1
                start = raw.log_time_ns if start is None else min(start, raw.log_time_ns)
                end = raw.log_time_ns if end is None else max(end, raw.log_time_ns)
        clouds = [k for k, v in topics.items() if normalize_type(v["type"]) in CLOUD_TYPES]
        if inspect_clouds and clouds:
            want_ids = {k[0] for k in clouds}
            done: set[int] = set()

            def ignore(bad: _Bad) -> None:
                pass

            def wanted(c: ChannelInfo, sc: SchemaInfo | None) -> bool:
                return c.id in want_ids and c.id not in done

            for raw in f.iter_messages(wanted, None, None, ignore):
                key = raw.channel.key
                if raw.channel.id in done:
                    continue
                done.add(raw.channel.id)
                topics[key].update(_describe_cloud_message(raw))
                if done == want_ids:
                    break
        out: dict[str, Any] = {
            "path": str(path),
            "format": "mcap",
            "profile": f.profile,
            "bytes": f.size,
            "indexed": s is not None and bool(s.chunks),
            "messages": total,
            "start_ns": start,
            "end_ns": end,
            "duration_s": None if start is None or end is None else (end - start) / 1e9,
            "topics": sorted(topics.values(), key=lambda t: t["topic"]),
            "point_cloud_topics": sorted({topics[k]["topic"] for k in clouds}),
        }
        if problems:
            out["problems"] = problems
        return out
    finally:
        f.close()


_ROS_TYPE_NAMES = {datatype: np.dtype(code).name for datatype, code in ROS_DATATYPES.items()}


def _describe_cloud_message(raw: RawMessage) -> dict[str, Any]:
    """Fields and sizes of one cloud message (without decoding its points)."""
    kind = normalize_type(raw.schema.name) if raw.schema else ""
    try:
        if kind == POINTCLOUD2 and raw.channel.message_encoding in ("cdr", "ros1"):
            parse = parse_pointcloud2_cdr if raw.channel.message_encoding == "cdr" else parse_pointcloud2_ros1
            m = parse(raw.data)
            return {
                "frame_id": m.frame_id,
                "width": m.width,
                "height": m.height,
                "organized": m.height > 1,
                "point_step": m.point_step,
                "points": m.width * m.height,
                "fields": [
                    {"name": f.name, "offset": f.offset,
                     "datatype": _ROS_TYPE_NAMES.get(f.datatype, str(f.datatype)), "count": f.count}
                    for f in m.fields
                ],
            }
        dec = _cloud_decoder(raw.channel, raw.schema)
        if isinstance(dec, str):
            return {"problem": dec}
        cloud = dec(raw.data)
        return {
            "frame_id": cloud.frame_id,
            "width": len(cloud),
            "height": 1,
            "organized": False,
            "points": len(cloud),
            "fields": [{"name": n} for n in cloud.field_names()],
        }
    except (OccludeError, ValueError, struct.error) as exc:
        return {"problem": f"message #{raw.index}: {exc}"}


__all__ = [
    "CLOUD_TYPES",
    "CloudMessage",
    "CommandTrack",
    "MCAPReader",
    "RawMessage",
    "ROS_DATATYPES",
    "SeveralCloudTopicsError",
    "SkippedMessage",
    "TransformBuffer",
    "normalize_type",
    "parse_pointcloud2_cdr",
    "parse_pointcloud2_ros1",
    "pose_matrix",
    "read_mcap_clouds",
    "slerp",
    "summarize_mcap",
]
