"""ROS 1 bags (``.bag``, format 2.0) as a :class:`~occlusion_cli.io.messages.MessageSource`.

The bag's index (connections, chunk infos, the per-connection index of every message) is read
by the ``rosbags`` library (:class:`rosbags.rosbag1.Reader`). Messages are then read here from
that index, one chunk at a time, so that every chunk is decompressed within a bound (never
more than its header claims, no claim above :data:`MAX_CHUNK_BYTES` nor
:data:`MAX_CHUNK_RATIO` times its compressed size: a small bz2 chunk cannot make the reader
allocate gigabytes) and damage is reported per chunk with the topic and message index.

- Connections of the same topic and type (one per publisher in ROS 1) are one channel; a
  channel's messages are numbered from 0 in time order from the start of the bag, whatever
  window is read.
- Messages come in log-time order (the bag's record time; ties: position in the file).
- Schemas are the connections' own message definitions (``ros1msg``), named the ROS 1 way
  (``sensor_msgs/PointCloud2``).
- A bag without an index (a recording cut short, or still being written) cannot be read by
  ``rosbags``: opening it raises :class:`~occlusion_cli.errors.BagError` saying so
  (``rosbag reindex`` rebuilds the index).
"""

from __future__ import annotations

import bisect
import bz2
import heapq
import io
import os
import struct
from collections.abc import Iterator
from typing import Any

from rosbags.rosbag1 import ReaderError

from occlusion_cli.errors import BagError
from occlusion_cli.io.messages import (
    Channel,
    ChannelFilter,
    Problem,
    ProblemHandler,
    RawMessage,
    Schema,
)

#: No chunk may claim more decompressed bytes than this ...
MAX_CHUNK_BYTES = 512 * 2**20
#: ... nor more than this many times its compressed size (plus 1 MiB): bz2 and lz4 chunks of
#: real bags compress 1-10x.
MAX_CHUNK_RATIO = 1000
_RATIO_SLACK = 1 << 20

_OP_MSGDATA, _OP_CHUNK, _OP_CONNECTION = 2, 5, 7

#: Exceptions the rosbags reader lets through on a damaged file (besides its ReaderError):
#: it asserts, indexes and unpacks without checking lengths.
DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    AssertionError, IndexError, KeyError, ValueError, TypeError, struct.error, OSError, EOFError,
    OverflowError, UnicodeDecodeError, MemoryError,
)


#: What reading one chunk or record can raise on damage (rosbags' header parser raises its
#: ReaderError).
CHUNK_ERRORS: tuple[type[BaseException], ...] = (ValueError, ReaderError, *DAMAGE_ERRORS)


def ros1_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` (rosbags' spelling) -> ``sensor_msgs/Image`` (ROS 1's)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[2]}" if len(parts) == 3 and parts[1] == "msg" else msgtype


def _reason(exc: BaseException) -> str:
    text = str(exc.args[0]) if exc.args and isinstance(exc.args[0], str) else str(exc)
    return text or type(exc).__name__


def _decompress(compression: str, data: bytes, claimed: int) -> bytes:
    """A chunk's records, decompressed to at most ``claimed`` bytes (ValueError otherwise)."""
    if compression == "none":
        out = data
    elif compression == "bz2":
        try:
            out = bz2.BZ2Decompressor().decompress(data, max_length=claimed + 1)
        except (OSError, EOFError, ValueError) as exc:
            raise ValueError(f"bz2 decompression failed: {exc}") from None
    elif compression == "lz4":
        import lz4.frame

        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=claimed + 1)
        except RuntimeError as exc:
            raise ValueError(f"lz4 decompression failed: {exc}") from None
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(out) != claimed:
        raise ValueError(f"chunk holds {len(out)}{'+' if len(out) > claimed else ''} bytes, its header says {claimed}")
    return out


class Ros1BagContainer:
    """An open ROS 1 bag (see the module doc). Raises :class:`BagError` naming the file when it
    cannot be opened as a bag."""

    def __init__(self, path: str | os.PathLike[str], *, max_chunk_bytes: int = MAX_CHUNK_BYTES,
                 max_chunk_ratio: int = MAX_CHUNK_RATIO) -> None:
        from rosbags.rosbag1 import Reader

        self.name = os.fspath(path)
        self.max_chunk_bytes, self.max_chunk_ratio = max_chunk_bytes, max_chunk_ratio
        if os.path.isdir(path):
            raise BagError(self.name, "is a directory, not a ROS 1 bag")
        try:
            self.size = os.path.getsize(path)
            reader = Reader(os.fspath(path))
            reader.open()
        except FileNotFoundError:
            raise BagError(self.name, "no such file") from None
        except ReaderError as exc:
            raise BagError(self.name, _open_problem(_reason(exc))) from None
        except DAMAGE_ERRORS as exc:
            raise BagError(self.name, _open_problem(f"{type(exc).__name__}: {_reason(exc)}")) from None
        self._reader: Any = reader
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._members: dict[int, list[int]] = {}  # channel id -> connection ids
        by_key: dict[tuple[str, str], int] = {}
        for conn in reader.connections:
            key = (conn.topic, conn.msgtype)
            cid = by_key.get(key)
            if cid is None:
                cid = by_key[key] = len(by_key) + 1  # from 1: schema id 0 means "none"
                self._schemas[cid] = Schema(cid, ros1_type_name(conn.msgtype), "ros1msg",
                                            conn.msgdef.data.encode("utf-8"))
                self._channels[cid] = Channel(cid, cid, conn.topic, "ros1")
                self._members[cid] = []
            self._members[cid].append(conn.id)
        self._chunk_pos = -1
        self._chunk: bytes = b""
        self._chunk_headers: dict[int, tuple[str, int, int, int]] = {}

    def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            try:
                reader.close()
            except Exception:  # closing a damaged bag must not hide the error being reported
                pass

    def __enter__(self) -> Ros1BagContainer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- MessageSource ------------------------------------------------------------------

    def channels(self) -> dict[int, Channel]:
        return dict(self._channels)

    def schemas(self) -> dict[int, Schema]:
        return dict(self._schemas)

    @property
    def start_time_ns(self) -> int | None:
        infos = self._reader.chunk_infos
        return min(c.start_time for c in infos) if infos else None

    @property
    def end_time_ns(self) -> int | None:
        infos = self._reader.chunk_infos
        return max(c.end_time for c in infos) - 1 if infos else None

    def message_count(self, channel_id: int) -> int:
        return sum(len(self._reader.indexes.get(c, ())) for c in self._members[channel_id])

    def _entries(self, cid: int) -> list[Any]:
        members = self._members[cid]
        if len(members) == 1:
            return self._reader.indexes.get(members[0], [])
        return list(heapq.merge(*(self._reader.indexes.get(c, []) for c in members),
                                key=lambda e: (e.time, e.chunk_pos, e.offset)))

    def iter_messages(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                      on_bad: ProblemHandler, *, whole_later: ChannelFilter | None = None) -> Iterator[RawMessage]:
        from rosbags.rosbag1.reader import IndexData

        streams = []
        for cid, ch in self._channels.items():
            if not wanted(ch, self._schemas[cid]):
                continue
            entries = self._entries(cid)
            first = 0 if start_ns is None else bisect.bisect_left(entries, IndexData(start_ns, 0, 0))
            streams.append(_keyed(entries, first, cid))
        bad_chunks: set[int] = set()
        for time, chunk_pos, offset, cid, index in heapq.merge(*streams):
            if end_ns is not None and time >= end_ns:
                return
            ch = self._channels[cid]
            if chunk_pos in bad_chunks:
                continue  # reported once, at its first wanted message
            try:
                compression, _claimed, packed, datapos = self._chunk_header(chunk_pos)
                if compression == "none":  # read the one record, not the whole chunk
                    self._reader.bio.seek(datapos + offset)
                    source, size = self._reader.bio, packed - offset
                else:
                    chunk = self._load_chunk(chunk_pos)
                    source, size = io.BytesIO(chunk), len(chunk) - offset
                    source.seek(offset)
            except CHUNK_ERRORS as exc:
                bad_chunks.add(chunk_pos)
                on_bad(Problem(ch.topic, index, f"corrupt chunk at byte {chunk_pos}: {_reason(exc)}"))
                continue
            try:
                data = self._message_at(source, size, time, cid)
            except CHUNK_ERRORS as exc:
                on_bad(Problem(ch.topic, index, f"unreadable message in the chunk at byte {chunk_pos}: {_reason(exc)}"))
                continue
            yield RawMessage(ch, self._schemas[cid], index, time, time, memoryview(data))

    # ---- chunks and records -------------------------------------------------------------

    def _chunk_header(self, pos: int) -> tuple[str, int, int, int]:
        """(compression, claimed uncompressed size, stored size, data position) of the chunk
        record at ``pos``, checked against the file and the limits."""
        known = self._chunk_headers.get(pos)
        if known is not None:
            return known
        from rosbags.rosbag1.reader import Header, RecordType

        bio = self._reader.bio
        bio.seek(pos)
        header = Header.read(bio, RecordType.CHUNK)
        compression = header.get_string("compression")
        claimed = header.get_uint32("size")
        (packed,) = struct.unpack("<I", bio.read(4))
        datapos = bio.tell()
        if packed > self.size - datapos:
            raise ValueError(f"chunk claims {packed} bytes, past the end of the file")
        limit = min(self.max_chunk_bytes, self.max_chunk_ratio * packed + _RATIO_SLACK)
        if compression != "none" and claimed > limit:
            raise ValueError(f"chunk claims {claimed} uncompressed bytes from {packed}: beyond the reader's "
                             f"limit ({self.max_chunk_bytes} bytes, and {self.max_chunk_ratio}x the compressed size)")
        if compression == "none" and claimed != packed:
            raise ValueError(f"uncompressed chunk holds {packed} bytes, its header says {claimed}")
        self._chunk_headers[pos] = (compression, claimed, packed, datapos)
        return self._chunk_headers[pos]

    def _load_chunk(self, pos: int) -> bytes:
        if pos == self._chunk_pos:
            return self._chunk
        compression, claimed, packed, datapos = self._chunk_header(pos)
        bio = self._reader.bio
        bio.seek(datapos)
        data = bio.read(packed)
        if len(data) != packed:
            raise ValueError("file ends inside the chunk")
        self._chunk = b""
        self._chunk = _decompress(compression, data, claimed)
        self._chunk_pos = pos
        return self._chunk

    def _message_at(self, bio: Any, size: int, time: int, cid: int) -> bytes:
        """The data of the message record at ``bio``'s position (``size`` bytes left in its
        chunk), skipping connection records before it, checked against the index entry."""
        from rosbags.rosbag1.reader import Header

        start = bio.tell()
        while True:
            header = Header.read(bio)
            op = header.get_uint8("op")
            (length,) = struct.unpack("<I", bio.read(4))
            if length > size - (bio.tell() - start):
                raise ValueError(f"a record claims {length} bytes, past the end of its chunk")
            if op != _OP_CONNECTION:
                break
            bio.seek(length, io.SEEK_CUR)
        if op != _OP_MSGDATA:
            raise ValueError(f"the index points at a record of type {op}, not message data")
        if header.get_uint32("conn") not in self._members[cid]:
            raise ValueError("the index and the message disagree on the connection")
        if header.get_time("time") != time:
            raise ValueError("the index and the message disagree on the time")
        data = bio.read(length)
        if len(data) != length:
            raise ValueError("file ends inside a message")
        return data


def _keyed(entries: list[Any], first: int, cid: int) -> Iterator[tuple[int, int, int, int, int]]:
    """(time, chunk position, offset, channel, index) of a channel's index entries from ``first``."""
    for k in range(first, len(entries)):
        e = entries[k]
        yield e.time, e.chunk_pos, e.offset, cid, k


def _open_problem(reason: str) -> str:
    if "not indexed" in reason or "index looks damaged" in reason or "Header could not be read" in reason:
        return (f"cannot read the ROS 1 bag's index ({reason}): the file is truncated (a recording cut "
                "short) or still being written; `rosbag reindex` rebuilds the index")
    return f"not a readable ROS 1 bag: {reason}"


__all__ = ["MAX_CHUNK_BYTES", "MAX_CHUNK_RATIO", "Ros1BagContainer", "ros1_type_name"]
