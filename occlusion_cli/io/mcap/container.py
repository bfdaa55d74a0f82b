"""The MCAP container: records, chunks, the summary, CRCs and limits, from a path or a stream.

:class:`McapContainer` opens a file (or any seekable binary stream), reads its summary when the
file has an intact one (the footer points to it; its CRC is checked, and every chunk index is
checked to lie inside the data section), and yields raw messages of the channels a caller
wants, **in log-time order across chunks** (ties: file position), as the mcap library does:

- with a summary, chunks are visited through their chunk indexes: a heap holds each chunk
  (keyed by its first log time) and, once loaded, a cursor over its messages sorted by log
  time, so overlapping chunks interleave correctly; a chunk that holds none of the wanted
  channels (by its message indexes) or lies after the time window is never read, and one
  before the window is only counted (from its message index records) when it can be;
- without one (a recording cut short, a damaged summary), records are read in file order, and
  chunks met along the way are merged the same way (read ahead while a chunk may start before
  the next message due).

Every chunk is decompressed with a bound: never more bytes than it claims, and no claim above
:data:`MAX_CHUNK_BYTES` or :data:`MAX_CHUNK_RATIO` times its compressed size (a small file
cannot make the reader allocate gigabytes). Its CRC is checked when the writer stored one.
Chunks open at once while merging are bounded by :data:`MERGE_BUDGET_BYTES`; beyond that
(chunks that overlap in time across more than that many bytes) messages are merged within the
budget and the reader warns that order is approximate.

Damage is reported as a :class:`~occlusion_cli.io.messages.Problem` to the caller's ``on_bad``
callback (which raises the typed error, or records it and returns to go on): a corrupt or
unreadable chunk, a truncated tail, a message on an unknown channel, a Schema or Channel record
that contradicts an earlier one (or the summary). A damaged summary is not an error: reading
falls back to the data section, and :attr:`McapContainer.summary_problem` says why.
"""

from __future__ import annotations

import array
import dataclasses
import heapq
import io
import itertools
import logging
import os
import struct
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from occlusion_cli.errors import MCAPError
from occlusion_cli.io.mcap import records as rec
from occlusion_cli.io.messages import (
    Channel,
    ChannelFilter,
    Problem,
    ProblemHandler,
    RawMessage,
    Schema,
)

log = logging.getLogger(__name__)

# CRC-32 of chunks and the summary: occlude's compiled one where built (crc32.c: PCLMULQDQ
# folding, 3x zlib's on a VGA cloud's chunk), else zlib's (the same values).
crc32: Callable[..., int]
try:
    from occlusion_cli._kernels._native import crc32
except ImportError:  # the extension is not built: a plain source checkout
    crc32 = zlib.crc32

#: No chunk may claim more decompressed bytes than this.
MAX_CHUNK_BYTES = 512 * 2**20
#: ... nor more than this many times its compressed size (plus :data:`RATIO_SLACK_BYTES`):
#: real point-cloud chunks compress 1-10x; zstd's own limit is far higher, so a corrupt or
#: hostile chunk could otherwise turn kilobytes of file into gigabytes of work.
MAX_CHUNK_RATIO = 1000
RATIO_SLACK_BYTES = 1 << 20
#: Decompressed bytes of chunks held open at once while merging overlapping chunks.
MERGE_BUDGET_BYTES = 1 << 30


def _limit_text(n: int) -> str:
    return f"{n / 2**20:.0f} MiB" if n >= 2**20 else f"{n} bytes"


def decompress_chunk(chunk: rec.ChunkHeader, *, max_bytes: int = MAX_CHUNK_BYTES,
                     max_ratio: int = MAX_CHUNK_RATIO) -> memoryview:
    """The decompressed, CRC-checked records of a chunk; ValueError for anything wrong.

    Output goes into a buffer of the claimed size plus one byte (zstd) or stops one byte
    past it (lz4), so a chunk that expands beyond its claim costs no more than the claim.
    """
    claimed = chunk.uncompressed_size
    packed = len(chunk.records)
    limit = min(max_bytes, max_ratio * packed + RATIO_SLACK_BYTES)
    if chunk.compression == "":
        if packed != claimed:
            raise ValueError(f"uncompressed chunk holds {packed} bytes, its header says {claimed}")
        out: memoryview = chunk.records
    else:
        if claimed > limit:
            raise ValueError(
                f"chunk claims {claimed} uncompressed bytes from {packed} compressed: beyond the "
                f"reader's limit of {_limit_text(limit)} (at most {_limit_text(max_bytes)}, and at most "
                f"{max_ratio}x the compressed size)")
        data: bytes | memoryview
        if chunk.compression == "zstd":
            data = _zstd(chunk.records, claimed)
        elif chunk.compression == "lz4":
            data = _lz4(chunk.records, claimed)
        else:
            raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
        if len(data) != claimed:
            raise ValueError(f"chunk decompressed to {len(data)} bytes, its header says {claimed}")
        out = memoryview(data)
    if chunk.uncompressed_crc != 0 and crc32(out) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch (corrupt data)")
    return out


def _zstd_reader(data: memoryview, claimed: int) -> Any:
    import zstandard

    # A frame cannot need a window larger than its content; refusing larger windows keeps a
    # corrupt header from allocating the decoder's default 128 MiB.
    window = max(1 << 23, 1 << max(claimed - 1, 1).bit_length())
    return zstandard.ZstdDecompressor(max_window_size=min(window, 1 << 31)).stream_reader(data)


def _zstd(data: memoryview, claimed: int) -> memoryview:
    import zstandard

    # Decompressed into one buffer of the claim plus one byte (a chunk expanding beyond its
    # claim is caught there): read() in pieces is 3-4x slower on an 8 MB point-cloud chunk.
    # Uninitialised (np.empty, not bytearray's zero fill): only the bytes written are returned.
    view = np.empty(claimed + 1, dtype=np.uint8).data
    total = 0
    try:
        reader = _zstd_reader(data, claimed)
        with reader:
            while total <= claimed:
                n = reader.readinto(view[total:])
                if not n:
                    break
                total += n
    except zstandard.ZstdError as exc:
        raise ValueError(f"zstd decompression failed: {exc}") from None
    if total > claimed:
        raise ValueError(f"zstd data expands beyond the claimed {claimed} bytes")
    return view[:total].toreadonly()  # read-only, as bytes were: decoded arrays must not write into the chunk


def decompress_chunk_prefix(chunk: rec.ChunkHeader, last_record: int, *, max_bytes: int = MAX_CHUNK_BYTES,
                            max_ratio: int = MAX_CHUNK_RATIO) -> memoryview | None:
    """The records of a zstd chunk up to the end of the record that starts at byte
    ``last_record`` of its uncompressed records (the last message a caller wants, from the
    chunk's message indexes), decompressed no further. Its CRC covers the whole chunk and is
    not checked: the caller leaves that to a pass that reads the chunk whole. None when this
    does not apply (not zstd, the offset beyond the claim); ValueError for broken data."""
    claimed = chunk.uncompressed_size
    limit = min(max_bytes, max_ratio * len(chunk.records) + RATIO_SLACK_BYTES)
    if chunk.compression != "zstd" or claimed > limit or not 0 <= last_record <= claimed - rec.RECORD_PREFIX:
        return None
    import zstandard

    view = np.empty(claimed, dtype=np.uint8).data

    def fill(total: int, upto: int) -> int:
        while total < upto:
            n = reader.readinto(view[total:upto])
            if not n:
                break
            total += n
        return total

    try:
        reader = _zstd_reader(chunk.records, claimed)
        with reader:
            head = last_record + rec.RECORD_PREFIX
            if fill(0, head) < head:
                raise ValueError("zstd data ends before the last wanted message")
            end = head + struct.unpack_from("<Q", view, last_record + 1)[0]
            if end > claimed:
                return None  # the whole chunk's reading reports it
            if fill(head, end) < end:
                raise ValueError("zstd data ends inside the last wanted message")
    except zstandard.ZstdError as exc:
        raise ValueError(f"zstd decompression failed: {exc}") from None
    return view[:end].toreadonly()


def _lz4(data: memoryview, claimed: int) -> bytes:
    import lz4.frame

    try:
        dec = lz4.frame.LZ4FrameDecompressor()
        out = dec.decompress(bytes(data), max_length=claimed + 1)
    except RuntimeError as exc:  # lz4 reports corrupt frames as RuntimeError
        raise ValueError(f"lz4 decompression failed: {exc}") from None
    if len(out) > claimed:
        raise ValueError(f"lz4 data expands beyond the claimed {claimed} bytes")
    if not dec.eof:
        raise ValueError("lz4 data ends inside its frame")
    return out


# --------------------------------------------------------------------------------------------
# The summary
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Summary:
    """A file's summary section: schemas, channels, chunk indexes, statistics (or None when
    the writer stored none) and metadata indexes ``(offset, length, name)``."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    chunks: list[rec.ChunkIndex]
    statistics: rec.Statistics | None
    metadata_indexes: list[tuple[int, int, str]]

    @property
    def message_count(self) -> int:
        return 0 if self.statistics is None else self.statistics.message_count

    @property
    def start_ns(self) -> int | None:
        return None if self.statistics is None or not self.message_count else self.statistics.start_ns

    @property
    def end_ns(self) -> int | None:
        return None if self.statistics is None or not self.message_count else self.statistics.end_ns


class _Channels:
    """Schemas and channels met so far, which channels the caller wants, and per channel how
    many messages have gone by (the 0-based message index of the next one).

    MCAP repeats identical Schema / Channel records; one that contradicts the first seen (or
    the summary's) is damage, reported by :meth:`take`.
    """

    def __init__(self, wanted: ChannelFilter, schemas: dict[int, Schema] | None = None,
                 channels: dict[int, Channel] | None = None) -> None:
        self.wanted = wanted
        self.schemas: dict[int, Schema] = dict(schemas or {})
        self.channels: dict[int, Channel] = {}
        self.want: dict[int, bool] = {}
        self.counters: dict[int, int] = defaultdict(int)
        self.from_summary = bool(channels)
        self._reported: set[tuple[int, int]] = set()
        for channel in (channels or {}).values():
            self._add_channel(channel)

    def _add_channel(self, channel: Channel) -> None:
        self.channels[channel.id] = channel
        self.want[channel.id] = self.wanted(channel, self.schemas.get(channel.schema_id))

    def take(self, op: int, body: memoryview, offset: int) -> Problem | None:
        """Register a Schema or Channel record (other records are ignored); the damage report
        when it contradicts what is known."""
        where = "the summary" if self.from_summary else "an earlier record"
        if op == rec.OP_SCHEMA:
            schema = rec.parse_schema(body)
            old = self.schemas.get(schema.id)
            if old is None:
                self.schemas[schema.id] = schema
            elif old != schema and (rec.OP_SCHEMA, schema.id) not in self._reported:
                self._reported.add((rec.OP_SCHEMA, schema.id))
                return Problem("", None, f"schema record {schema.id} at byte {offset} is {schema.name!r} "
                               f"({schema.encoding}), {where} says {old.name!r} ({old.encoding}): the file is damaged")
        elif op == rec.OP_CHANNEL:
            channel = rec.parse_channel(body)
            old_channel = self.channels.get(channel.id)
            if old_channel is None:
                self._add_channel(channel)
            elif _differs(old_channel, channel) and (rec.OP_CHANNEL, channel.id) not in self._reported:
                self._reported.add((rec.OP_CHANNEL, channel.id))
                return Problem(old_channel.topic, None, f"channel record {channel.id} at byte {offset} is "
                               f"{_channel_text(channel, self.schemas)}, {where} says "
                               f"{_channel_text(old_channel, self.schemas)}: the file is damaged")
        return None

    def count(self, cid: int) -> int:
        """The message index of this message of channel ``cid``; advances the counter."""
        index = self.counters[cid]
        self.counters[cid] += 1
        return index

    def raw(self, cid: int, index: int, log_time: int, publish_time: int, data: memoryview) -> RawMessage:
        channel = self.channels[cid]
        return RawMessage(channel, self.schemas.get(channel.schema_id), index, log_time, publish_time, data)


def _differs(a: Channel, b: Channel) -> bool:
    return (a.topic, a.schema_id, a.message_encoding) != (b.topic, b.schema_id, b.message_encoding)


def _channel_text(channel: Channel, schemas: dict[int, Schema]) -> str:
    schema = schemas.get(channel.schema_id)
    kind = schema.name if schema is not None else f"schema {channel.schema_id}"
    return f"{channel.topic!r} ({kind}, {channel.message_encoding})"


# --------------------------------------------------------------------------------------------
# Message cursors: the messages of one chunk, sorted by log time
# --------------------------------------------------------------------------------------------


class _Cursor:
    """The wanted messages of one loaded chunk (or one unchunked message), in log-time order;
    holds the chunk's buffer until exhausted."""

    __slots__ = ("buf", "times", "publish", "channels", "starts", "ends", "order", "k", "nbytes")

    def __init__(self, buf: memoryview, times: array.array, publish: array.array, channels: array.array,
                 starts: array.array, ends: array.array) -> None:
        self.buf = buf
        t = np.frombuffer(times, dtype=np.uint64) if len(times) else np.zeros(0, np.uint64)
        # stable sort: equal log times keep their record order (file position)
        self.order = np.argsort(t, kind="stable")
        self.times, self.publish, self.channels, self.starts, self.ends = times, publish, channels, starts, ends
        self.k = 0
        self.nbytes = len(buf) + 40 * len(times)

    def __len__(self) -> int:
        return len(self.order)

    def exhausted(self) -> bool:
        return self.k >= len(self.order)

    def key(self) -> tuple[int, int]:
        """(log time, record position) of the current message."""
        j = int(self.order[self.k])
        return int(self.times[j]), j

    def take(self) -> tuple[int, int, int, memoryview]:
        """(channel id, log time, publish time, data) of the current message; advances."""
        j = int(self.order[self.k])
        self.k += 1
        msg = (int(self.channels[j]), int(self.times[j]), int(self.publish[j]),
               self.buf[self.starts[j] : self.ends[j]])
        if self.k >= len(self.order):
            self.buf = memoryview(b"")  # release the chunk
        return msg


def _cursor_of_records(records: memoryview, base: int, known: _Channels,
                       on_record: Callable[[Problem], None]) -> _Cursor:
    """A cursor over the wanted messages among ``records`` (a decompressed chunk); Schema and
    Channel records are registered on the way. ValueError / struct.error for broken records."""
    times, publish, channels = array.array("Q"), array.array("Q"), array.array("H")
    starts, ends = array.array("q"), array.array("q")
    for offset, op, body in rec.iter_records(records, base):
        if op == rec.OP_MESSAGE:
            cid, log_time, publish_time = struct.unpack_from("<HxxxxQQ", body, 0)
            wanted = known.want.get(cid)
            if wanted is None:
                raise ValueError(f"message at byte {offset} is on unknown channel id {cid}")
            if not wanted:
                continue
            start = offset - base + rec.RECORD_PREFIX + rec.MESSAGE_HEADER
            times.append(log_time)
            publish.append(publish_time)
            channels.append(cid)
            starts.append(start)
            ends.append(start + len(body) - rec.MESSAGE_HEADER)
        elif op in (rec.OP_SCHEMA, rec.OP_CHANNEL):
            problem = known.take(op, body, offset)
            if problem is not None:
                on_record(problem)
    return _Cursor(records, times, publish, channels, starts, ends)


# --------------------------------------------------------------------------------------------
# The container
# --------------------------------------------------------------------------------------------


class McapContainer:
    """An open MCAP file or stream (see the module doc).

    ``source``: a path, or a seekable binary stream (``IO[bytes]``, e.g. ``BytesIO``; it is not
    closed by :meth:`close`). ``name`` names the source in errors (default: the path, or the
    stream's ``name``). Raises :class:`~occlusion_cli.errors.MCAPError` when the source cannot
    be opened or is not MCAP.

    Attributes: ``size`` (bytes), ``profile`` and ``library`` (from the header), ``summary``
    (:class:`Summary` or None), ``summary_problem`` (why a summary that the footer announces
    is not used: damaged, CRC mismatch; None otherwise).
    """

    def __init__(self, source: str | os.PathLike[str] | IO[bytes], *, name: str | None = None,
                 max_chunk_bytes: int = MAX_CHUNK_BYTES, max_chunk_ratio: int = MAX_CHUNK_RATIO,
                 merge_budget_bytes: int = MERGE_BUDGET_BYTES) -> None:
        self.max_chunk_bytes, self.max_chunk_ratio = max_chunk_bytes, max_chunk_ratio
        self.merge_budget_bytes = merge_budget_bytes
        self._owned = isinstance(source, (str, os.PathLike))
        if isinstance(source, (str, os.PathLike)):
            self.name = name or os.fspath(source)
            try:
                self.fh: IO[bytes] = open(source, "rb")  # noqa: SIM115 - closed in close()
            except IsADirectoryError:
                raise MCAPError(self.name, "is a directory, not an MCAP file") from None
            except OSError as exc:
                raise MCAPError(self.name, f"cannot open: {exc.strerror or exc}") from None
        else:
            self.name = name or str(getattr(source, "name", "") or "<stream>")
            self.fh = source
            if not (getattr(source, "seekable", lambda: False)()):
                raise MCAPError(self.name, "the stream is not seekable (give a file or a BytesIO)")
        try:
            self.fh.seek(0, io.SEEK_END)
            self.size = self.fh.tell()
            self.fh.seek(0)
            head = self.fh.read(8)
        except OSError as exc:
            self.close()
            raise MCAPError(self.name, f"cannot read: {exc.strerror or exc}") from None
        if head != rec.MAGIC:
            self.close()
            raise MCAPError(self.name, "not an MCAP file (bad magic bytes)")
        self.profile = self.library = ""
        try:
            op, body = self.read_record_at(8)
            if op == rec.OP_HEADER:
                self.profile, self.library = rec.parse_header(body)
        except (ValueError, struct.error):
            pass  # reported when the data section is read
        self.summary: Summary | None = None
        self.summary_problem: str | None = None
        self.summary, self.summary_problem = self._read_summary()
        self._warned_order = False

    @property
    def path(self) -> Path:
        return Path(self.name)

    def close(self) -> None:
        if self._owned:
            self.fh.close()

    def __enter__(self) -> McapContainer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- records ----------------------------------------------------------------------

    def read_record_at(self, offset: int) -> tuple[int, memoryview]:
        """(opcode, body) of the record at byte ``offset``; ValueError when it does not fit."""
        if offset < 0 or offset + rec.RECORD_PREFIX > self.size:
            raise ValueError(f"no record fits at byte {offset} of {self.size}")
        self.fh.seek(offset)
        head = self.fh.read(rec.RECORD_PREFIX)
        if len(head) < rec.RECORD_PREFIX:
            raise ValueError(f"file ends inside a record header at byte {offset}")
        op = head[0]
        (length,) = struct.unpack_from("<Q", head, 1)
        if length > self.size - offset - rec.RECORD_PREFIX:
            raise ValueError(f"record at byte {offset} claims {length} bytes, past the file end")
        body = self.fh.read(length)
        if len(body) != length:
            raise ValueError(f"file ends inside a record at byte {offset}")
        return op, memoryview(body)

    def _read_summary(self) -> tuple[Summary | None, str | None]:
        """The summary section, or (None, why) when it is damaged; (None, None) without one."""
        if self.size < 8 + rec.FOOTER_RECORD + 8:
            return None, None
        footer_at = self.size - 8 - rec.FOOTER_RECORD
        try:
            self.fh.seek(self.size - 8)
            if self.fh.read(8) != rec.MAGIC:
                return None, None  # cut short: no footer
            op, body = self.read_record_at(footer_at)
            if op != rec.OP_FOOTER or len(body) != rec.FOOTER_BODY:
                return None, "the footer record is damaged"
            summary_start, _offset_start, crc = rec.parse_footer(body)
            if summary_start == 0:
                return None, None
            if not 8 < summary_start <= footer_at:
                return None, f"the footer points to the summary at byte {summary_start}, outside the file"
            self.fh.seek(summary_start)
            raw = memoryview(self.fh.read(footer_at - summary_start))
            if crc != 0:
                covered = crc32(raw)
                covered = crc32(self.fh.read(rec.RECORD_PREFIX + 16), covered)
                if covered != crc:
                    return None, "summary section CRC mismatch (the summary was altered or is corrupt)"
            summary = self._parse_summary(raw, summary_start)
        except (ValueError, struct.error, OSError) as exc:
            return None, f"the summary section is unreadable ({exc})"
        problem = self._check_summary(summary, summary_start)
        return (None, problem) if problem else (summary, None)

    def _parse_summary(self, raw: memoryview, base: int) -> Summary:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        chunks: list[rec.ChunkIndex] = []
        statistics = None
        metadata: list[tuple[int, int, str]] = []
        for _offset, op, body in rec.iter_records(raw, base):
            if op == rec.OP_SCHEMA:
                s = rec.parse_schema(body)
                schemas[s.id] = s
            elif op == rec.OP_CHANNEL:
                c = rec.parse_channel(body)
                channels[c.id] = c
            elif op == rec.OP_CHUNK_INDEX:
                chunks.append(rec.parse_chunk_index(body))
            elif op == rec.OP_STATISTICS:
                statistics = rec.parse_statistics(body)
            elif op == rec.OP_METADATA_INDEX:
                metadata.append(rec.parse_metadata_index(body))
        return Summary(schemas, channels, chunks, statistics, metadata)

    def _check_summary(self, s: Summary, summary_start: int) -> str | None:
        """Why the summary cannot be trusted (its parts contradict the file or each other)."""
        for c in s.chunks:
            if c.offset < 8 or c.offset + c.length > summary_start or c.start_ns > c.end_ns:
                return f"a chunk index points outside the data section (byte {c.offset}, {c.length} bytes)"
            for cid, offset in c.message_index_offsets.items():
                if not 8 <= offset < summary_start:
                    return f"a message index of channel {cid} lies outside the data section (byte {offset})"
        for ch in s.channels.values():
            if ch.schema_id != 0 and ch.schema_id not in s.schemas and s.schemas:
                return f"summary channel {ch.id} ({ch.topic}) refers to schema {ch.schema_id}, which the summary lacks"
        st = s.statistics
        if st is not None:
            if st.channel_message_counts and sum(st.channel_message_counts.values()) != st.message_count:
                return (f"the statistics count {st.message_count} messages but their per-channel counts "
                        f"add up to {sum(st.channel_message_counts.values())}")
            if st.message_count and st.start_ns > st.end_ns:
                return "the statistics' time span ends before it starts"
            if s.chunks and st.chunk_count != len(s.chunks):
                return f"the statistics count {st.chunk_count} chunks but the summary indexes {len(s.chunks)}"
        return None

    def channels(self) -> dict[int, Channel] | None:
        return None if self.summary is None else dict(self.summary.channels)

    def schemas(self) -> dict[int, Schema]:
        return {} if self.summary is None else dict(self.summary.schemas)

    @property
    def start_time_ns(self) -> int | None:
        """Log time of the first message (from the summary), or None without a summary."""
        return None if self.summary is None else self.summary.start_ns

    # ---- messages ---------------------------------------------------------------------

    def iter_messages(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                      on_bad: ProblemHandler, *, whole_later: ChannelFilter | None = None) -> Iterator[RawMessage]:
        """Messages of wanted channels in [start_ns, end_ns) log time, in log-time order (see
        the module doc). ``on_bad`` is called for damage (it raises, or records and returns to
        go on with the next chunk).

        ``whole_later``: the caller reads every chunk that holds a message of these channels
        again, whole, and has its CRC checked then. Such a zstd chunk is decompressed here only
        up to the end of its last wanted message (from its message indexes), and its CRC is
        left to that reading: a pose pass before the clouds decompressed every cloud chunk
        twice (a cloud, the chunk's bulk, usually comes last in its chunk). The same messages
        either way."""
        if self.summary is not None and self.summary.chunks:
            yield from self._iter_indexed(wanted, start_ns, end_ns, on_bad, whole_later)
        else:
            yield from self._iter_linear(wanted, start_ns, end_ns, on_bad)

    def _load(self, header: rec.ChunkHeader, base: int, known: _Channels, on_bad: ProblemHandler) -> _Cursor:
        records = decompress_chunk(header, max_bytes=self.max_chunk_bytes, max_ratio=self.max_chunk_ratio)
        return _cursor_of_records(records, base, known, on_bad)

    def _merge(self, heap: list[Any], known: _Channels, start_ns: int | None, end_ns: int | None,
               on_bad: ProblemHandler, load: Callable[[Any], _Cursor | None],
               refill: Callable[[int | None], None] | None = None) -> Iterator[RawMessage]:
        """Pop the heap in order: chunk entries are loaded into cursors (``load``), cursors
        yield their current message, problem entries go to ``on_bad``. ``refill(t)`` reads
        ahead (linear files) until no unread chunk can start before log time ``t``."""
        seq = itertools.count()
        open_bytes = 0
        open_cursors = 0
        deferred: list[Any] = []
        while True:
            if refill is not None:
                refill(heap[0][0] if heap else None)
            if not heap:
                if not deferred:
                    return
                for entry in deferred:
                    heapq.heappush(heap, entry)
                deferred.clear()
                continue
            t, offset, position, _n, item = heap[0]
            if isinstance(item, _Cursor):
                heapq.heappop(heap)
                cid, log_time, publish_time, data = item.take()
                index = known.count(cid)
                if item.exhausted():
                    open_bytes -= item.nbytes
                    open_cursors -= 1
                    for entry in deferred:
                        heapq.heappush(heap, entry)
                    deferred.clear()
                else:
                    lt, pos = item.key()
                    heapq.heappush(heap, (lt, offset, pos, next(seq), item))
                if (start_ns is None or log_time >= start_ns) and (end_ns is None or log_time < end_ns):
                    yield known.raw(cid, index, log_time, publish_time, data)
                continue
            if isinstance(item, Problem):
                heapq.heappop(heap)
                on_bad(item)
                continue
            # a chunk to load
            claimed = getattr(item, "uncompressed_size", 0)
            if open_cursors and open_bytes + claimed > self.merge_budget_bytes:
                deferred.append(heapq.heappop(heap))
                if not self._warned_order:
                    self._warned_order = True
                    log.warning("%s: chunks overlap in time over more than %s; messages are merged "
                                "in log-time order within that budget only", self.name,
                                _limit_text(self.merge_budget_bytes))
                continue
            heapq.heappop(heap)
            cursor = load(item)
            if cursor is None or not len(cursor):
                continue
            open_bytes += cursor.nbytes
            open_cursors += 1
            lt, pos = cursor.key()
            heapq.heappush(heap, (lt, offset, pos, next(seq), cursor))

    def _iter_indexed(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                      on_bad: ProblemHandler, whole_later: ChannelFilter | None = None) -> Iterator[RawMessage]:
        s = self.summary
        assert s is not None
        known = _Channels(wanted, s.schemas, s.channels)
        later = None if whole_later is None else _Channels(whole_later, s.schemas, s.channels)
        heap: list[Any] = []
        seq = itertools.count()
        for ref in sorted(s.chunks, key=lambda c: (c.start_ns, c.offset)):
            ids = [cid for cid in ref.message_index_offsets if known.want.get(cid, False)]
            if ref.message_index_offsets and not ids:
                continue
            if end_ns is not None and ref.start_ns >= end_ns:
                continue  # after the window: its messages never count before a wanted one
            if start_ns is not None and ref.end_ns < start_ns and self._count_from_indexes(ref, ids, known.counters):
                continue
            heapq.heappush(heap, (ref.start_ns, ref.offset, -1, next(seq), ref))

        def load(ref: rec.ChunkIndex) -> _Cursor | None:
            ids = [cid for cid in ref.message_index_offsets if known.want.get(cid, False)]
            try:
                op, body = self.read_record_at(ref.offset)
                if op != rec.OP_CHUNK:
                    raise ValueError(f"no chunk record at byte {ref.offset}")
                header = rec.parse_chunk(body)
                base = ref.offset + rec.RECORD_PREFIX + (len(body) - len(header.records))
                if later is not None and any(later.want.get(cid, False) for cid in ref.message_index_offsets):
                    last = self._last_message_offset(ref, ids)
                    prefix = None if last is None else decompress_chunk_prefix(
                        header, last, max_bytes=self.max_chunk_bytes, max_ratio=self.max_chunk_ratio)
                    if prefix is not None:
                        try:
                            return _cursor_of_records(prefix, base, known, on_bad)
                        except (ValueError, struct.error):
                            pass  # an index that does not fit the records: read the chunk whole
                return self._load(header, base, known, on_bad)
            except (ValueError, struct.error, OSError) as exc:
                on_bad(self._corrupt_chunk(ref, ids, known, exc))
                return None

        yield from self._merge(heap, known, start_ns, end_ns, on_bad, load)

    def _message_indexes(self, ref: rec.ChunkIndex, ids: list[int], parse: Callable[[memoryview], tuple[int, int]]
                         ) -> dict[int, int] | None:
        """``parse`` (``(channel id, value)`` of a MessageIndex body) of the chunk's MessageIndex
        record of each channel in ``ids``: {channel: value}, or None when one cannot be read
        or belongs to another channel."""
        out: dict[int, int] = {}
        try:
            for cid in ids:
                op, body = self.read_record_at(ref.message_index_offsets[cid])
                if op != rec.OP_MESSAGE_INDEX:
                    return None
                index_cid, value = parse(body)
                if index_cid != cid:
                    return None
                out[cid] = value
        except (ValueError, struct.error, OSError):
            return None
        return out

    def _last_message_offset(self, ref: rec.ChunkIndex, ids: list[int]) -> int | None:
        """Where in the chunk's uncompressed records the last message of channels ``ids``
        starts (its MessageIndex records), or None when they cannot be read."""
        offsets = self._message_indexes(ref, ids, rec.message_index_last_offset)
        if not offsets:
            return None
        last = max(offsets.values())
        return last if last >= 0 else None

    def _corrupt_chunk(self, ref: rec.ChunkIndex, ids: list[int], known: _Channels, exc: Exception) -> Problem:
        """The report of an unreadable indexed chunk; advances the counters past it."""
        channels = known.channels
        first = {cid: known.counters[cid] for cid in ids}
        counted = self._count_from_indexes(ref, ids, known.counters)
        where = ", ".join(f"{channels[c].topic} from message #{first[c]}" for c in ids if c in channels) or (
            "topics unknown: no message index")
        return Problem(
            ", ".join(sorted({channels[c].topic for c in ids if c in channels})),
            first[ids[0]] if len(ids) == 1 else None,
            f"corrupt chunk at byte {ref.offset} ({where}"
            f"{'' if counted else '; later message indexes may be off'}): {exc}",
        )

    def _count_from_indexes(self, ref: rec.ChunkIndex, ids: list[int], counters: dict[int, int]) -> bool:
        """Advance per-channel counters by a skipped chunk's message counts (MessageIndex
        records); False when they cannot be read, or the chunk has none (then its messages
        can only be counted by reading it)."""
        if not ids:
            return False
        counts = self._message_indexes(ref, ids, rec.message_index_count)
        if counts is None:
            return False
        for cid, n in counts.items():
            counters[cid] += n
        return True

    def _iter_linear(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                     on_bad: ProblemHandler) -> Iterator[RawMessage]:
        known = _Channels(wanted)
        heap: list[Any] = []
        seq = itertools.count()
        state: dict[str, Any] = {"pos": 8, "done": False, "ahead": None}
        last: dict[str, Any] = {"topic": None, "index": None}

        def damage(item: _Deferred) -> Problem:
            # The damage lies after the last message counted whole (its index is the next one).
            topic, index = last["topic"], last["index"]
            if topic is None:
                return Problem("", None, f"{item.what} before any selected message: {item.exc}")
            return Problem(topic, index + 1, f"{item.what} after {topic} message #{index}: {item.exc}")

        def read_next() -> tuple[int, int, Any] | None:
            """The next heap entry of the data section: (start time, offset, item), or None."""
            pos = state["pos"]
            try:
                op, body = self.read_record_at(pos)
            except (ValueError, struct.error) as exc:
                state["done"] = True
                return (2**64, 2**63, _Deferred("truncated or corrupt", exc))
            state["pos"] = pos + rec.RECORD_PREFIX + len(body)
            if op in (rec.OP_DATA_END, rec.OP_FOOTER):
                state["done"] = True
                return None
            try:
                if op == rec.OP_CHUNK:
                    header = rec.parse_chunk(body)
                    base = pos + rec.RECORD_PREFIX + (len(body) - len(header.records))
                    return (header.start_ns, pos, _PendingChunk(header, base, pos))
                if op == rec.OP_MESSAGE:
                    cursor = self._single(body, pos, known)
                    return None if cursor is None else (cursor.key()[0], pos, cursor)
                if op in (rec.OP_SCHEMA, rec.OP_CHANNEL):
                    problem = known.take(op, body, pos)
                    if problem is not None:
                        on_bad(problem)
            except (ValueError, struct.error) as exc:
                return (-1, pos, _Deferred(f"corrupt record at byte {pos}", exc))
            return None

        def refill(due: int | None) -> None:
            # Read ahead while the next unread record may start before the next message due.
            while not state["done"] or state["ahead"] is not None:
                if state["ahead"] is None:
                    state["ahead"] = read_next()
                    if state["ahead"] is None:
                        continue
                start, offset, item = state["ahead"]
                if due is not None and start > due:
                    return
                state["ahead"] = None
                position = item.key()[1] if isinstance(item, _Cursor) else -1
                key = start if start >= 0 else (due or 0)  # damage in a record: report it now
                heapq.heappush(heap, (key, offset, position, next(seq), item))
                return

        def load(item: Any) -> _Cursor | None:
            if isinstance(item, _Deferred):
                on_bad(damage(item))
                return None
            try:
                return self._load(item.header, item.base, known, on_bad)
            except (ValueError, struct.error) as exc:
                on_bad(damage(_Deferred(f"corrupt chunk at byte {item.offset}", exc)))
                return None

        for raw in self._merge(heap, known, start_ns, end_ns, on_bad, load, refill):
            last["topic"], last["index"] = raw.channel.topic, raw.index
            yield raw

    def _single(self, body: memoryview, pos: int, known: _Channels) -> _Cursor | None:
        """A cursor over one unchunked Message record."""
        cid, log_time, publish_time = struct.unpack_from("<HxxxxQQ", body, 0)
        wanted = known.want.get(cid)
        if wanted is None:
            raise ValueError(f"message at byte {pos} is on unknown channel id {cid}")
        if not wanted:
            return None
        starts = array.array("q", [rec.MESSAGE_HEADER])
        ends = array.array("q", [len(body)])
        return _Cursor(body, array.array("Q", [log_time]), array.array("Q", [publish_time]),
                       array.array("H", [cid]), starts, ends)

    def check_channel_records(self, on_bad: ProblemHandler) -> None:
        """Read every chunk's Schema and Channel records and report those that contradict the
        summary (or one another): what a damaged summary looks like when its CRC was not stored.
        Reads the whole data section."""
        if self.summary is None or not self.summary.chunks:
            return
        known = _Channels(lambda c, s: False, self.summary.schemas, self.summary.channels)
        for ref in self.summary.chunks:
            try:
                op, body = self.read_record_at(ref.offset)
                if op != rec.OP_CHUNK:
                    continue
                header = rec.parse_chunk(body)
                records = decompress_chunk(header, max_bytes=self.max_chunk_bytes, max_ratio=self.max_chunk_ratio)
                for offset, rop, rbody in rec.iter_records(records, ref.offset):
                    if rop in (rec.OP_SCHEMA, rec.OP_CHANNEL):
                        problem = known.take(rop, rbody, offset)
                        if problem is not None:
                            on_bad(problem)
            except (ValueError, struct.error, OSError):
                continue  # a damaged chunk is reported when its messages are read

    # ---- metadata ---------------------------------------------------------------------

    def iter_metadata(self) -> Iterator[rec.Metadata]:
        """The file's Metadata records (through the summary's index when there is one);
        ValueError / struct.error for a damaged one."""
        if self.summary is not None and self.summary.metadata_indexes:
            for offset, _length, _name in self.summary.metadata_indexes:
                op, body = self.read_record_at(offset)
                if op != rec.OP_METADATA:
                    raise ValueError(f"no metadata record at byte {offset}")
                yield rec.parse_metadata(body)
            return
        pos = 8
        while True:
            try:
                op, body = self.read_record_at(pos)
            except ValueError:
                return
            if op in (rec.OP_DATA_END, rec.OP_FOOTER):
                return
            if op == rec.OP_METADATA:
                yield rec.parse_metadata(body)
            pos += rec.RECORD_PREFIX + len(body)


@dataclasses.dataclass
class _Deferred:
    """Damage met while reading ahead, reported when the merge reaches it (so that the
    message index it names is right)."""

    what: str
    exc: Exception


@dataclasses.dataclass
class _PendingChunk:
    """A chunk of a file read in order, not decompressed yet."""

    header: rec.ChunkHeader
    base: int
    offset: int

    @property
    def uncompressed_size(self) -> int:
        return self.header.uncompressed_size


__all__ = ["MAX_CHUNK_BYTES", "MAX_CHUNK_RATIO", "McapContainer", "Summary", "decompress_chunk"]
