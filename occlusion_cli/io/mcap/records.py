"""MCAP records: opcodes and bounds-checked parsers of the record bodies we read.

The layout follows the MCAP specification (https://mcap.dev/spec): every record is an opcode
byte, a uint64 little-endian body length and the body; strings are uint32-length-prefixed
UTF-8, maps and arrays uint32-byte-length-prefixed. Every parser raises ValueError or
``struct.error`` for a body that does not hold what its lengths claim (callers turn these into
typed errors naming the file and byte offset); nothing is allocated beyond the body itself.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Iterator

import numpy as np

from occlusion_cli.io.messages import Channel, Schema

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15

RECORD_PREFIX = 9  # opcode + uint64 length
FOOTER_BODY = 20  # summary_start u64, summary_offset_start u64, summary_crc u32
FOOTER_RECORD = RECORD_PREFIX + FOOTER_BODY
MESSAGE_HEADER = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64


def read_str(buf: memoryview | bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise ValueError("string runs past the record")
    return bytes(buf[pos : pos + n]).decode("utf-8", "replace"), pos + n


def _read_bytes(buf: memoryview, pos: int, width: str) -> tuple[memoryview, int]:
    (n,) = struct.unpack_from(width, buf, pos)
    pos += struct.calcsize(width)
    if pos + n > len(buf):
        raise ValueError("byte array runs past the record")
    return buf[pos : pos + n], pos + n


def _str_map(buf: memoryview, pos: int) -> tuple[tuple[tuple[str, str], ...], int]:
    body, end = _read_bytes(buf, pos, "<I")
    items = []
    p = 0
    while p < len(body):
        key, p = read_str(body, p)
        value, p = read_str(body, p)
        items.append((key, value))
    return tuple(items), end


def _id_map(body: memoryview, pos: int) -> tuple[dict[int, int], int]:
    """A map<uint16, uint64> (chunk index offsets, statistics counts) at ``pos``."""
    raw, end = _read_bytes(body, pos, "<I")
    if len(raw) % 10:
        raise ValueError(f"a map of {len(raw)} bytes is not a whole number of uint16 -> uint64 entries")
    return {cid: value for cid, value in struct.iter_unpack("<HQ", raw)}, end


def parse_header(body: memoryview) -> tuple[str, str]:
    """(profile, library) of a Header record."""
    profile, pos = read_str(body, 0)
    library, _ = read_str(body, pos)
    return profile, library


def parse_schema(body: memoryview) -> Schema:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = read_str(body, 2)
    encoding, pos = read_str(body, pos)
    data, _ = _read_bytes(body, pos, "<I")
    return Schema(sid, name, encoding, bytes(data))


def parse_channel(body: memoryview) -> Channel:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = read_str(body, 4)
    encoding, pos = read_str(body, pos)
    metadata, _ = _str_map(body, pos)
    return Channel(cid, sid, topic, encoding, metadata)


def parse_message(rec: memoryview) -> tuple[int, int, int, memoryview]:
    """(channel id, log_time_ns, publish_time_ns, data view) of a Message record body."""
    cid, _seq, log_time, publish_time = struct.unpack_from("<HIQQ", rec, 0)
    return cid, log_time, publish_time, rec[MESSAGE_HEADER:]


@dataclasses.dataclass(frozen=True)
class ChunkHeader:
    """A Chunk record's fields; ``records`` is a view of its (compressed) records."""

    start_ns: int
    end_ns: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    records: memoryview


def parse_chunk(body: memoryview) -> ChunkHeader:
    start, end, usize, crc = struct.unpack_from("<QQQI", body, 0)
    compression, pos = read_str(body, 28)
    records, _ = _read_bytes(body, pos, "<Q")
    return ChunkHeader(start, end, usize, crc, compression, records)


def chunk_times(body: memoryview) -> tuple[int, int]:
    """(message_start_time, message_end_time) of a Chunk record body, without reading more."""
    start, end = struct.unpack_from("<QQ", body, 0)
    return start, end


@dataclasses.dataclass(frozen=True)
class ChunkIndex:
    """Where a chunk is and what it holds (from the summary)."""

    start_ns: int
    end_ns: int
    offset: int
    length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


def parse_chunk_index(body: memoryview) -> ChunkIndex:
    t0, t1, offset, length = struct.unpack_from("<QQQQ", body, 0)
    offsets, pos = _id_map(body, 32)
    (index_length,) = struct.unpack_from("<Q", body, pos)
    compression, pos = read_str(body, pos + 8)
    compressed, uncompressed = struct.unpack_from("<QQ", body, pos)
    return ChunkIndex(t0, t1, offset, length, offsets, index_length, compression, compressed, uncompressed)


def message_index_count(body: memoryview) -> tuple[int, int]:
    """(channel id, number of entries) of a MessageIndex record body."""
    cid, nbytes = struct.unpack_from("<HI", body, 0)
    if 6 + nbytes > len(body) or nbytes % 16:
        raise ValueError("message index entries do not fit the record")
    return cid, nbytes // 16


def message_index_last_offset(body: memoryview) -> tuple[int, int]:
    """(channel id, the largest message offset, -1 for none) of a MessageIndex record body:
    its entries are (log time, offset into the chunk's uncompressed records) pairs."""
    cid, n = message_index_count(body)
    if not n:
        return cid, -1
    entries = np.frombuffer(body, dtype="<u8", count=2 * n, offset=6)
    return cid, int(entries[1::2].max())


@dataclasses.dataclass(frozen=True)
class Statistics:
    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    start_ns: int
    end_ns: int
    channel_message_counts: dict[int, int]


def parse_statistics(body: memoryview) -> Statistics:
    messages, schemas, channels, attachments, metadata, chunks, start, end = struct.unpack_from("<QHIIIIQQ", body, 0)
    counts, _ = _id_map(body, 42)
    return Statistics(messages, schemas, channels, attachments, metadata, chunks, start, end, counts)


@dataclasses.dataclass(frozen=True)
class Metadata:
    name: str
    metadata: dict[str, str]


def parse_metadata(body: memoryview) -> Metadata:
    name, pos = read_str(body, 0)
    items, _ = _str_map(body, pos)
    return Metadata(name, dict(items))


def parse_metadata_index(body: memoryview) -> tuple[int, int, str]:
    """(offset, length, name) of a MetadataIndex record body."""
    offset, length = struct.unpack_from("<QQ", body, 0)
    name, _ = read_str(body, 16)
    return offset, length, name


def parse_footer(body: memoryview) -> tuple[int, int, int]:
    """(summary_start, summary_offset_start, summary_crc) of a Footer record body."""
    start, offset_start, crc = struct.unpack_from("<QQI", body, 0)
    return start, offset_start, crc


def iter_records(buf: memoryview, base: int = 0) -> Iterator[tuple[int, int, memoryview]]:
    """(byte offset, opcode, body) of each record in ``buf`` (a decompressed chunk or the
    summary section); ``base`` is added to the offsets reported in errors and results."""
    pos, end = 0, len(buf)
    while pos < end:
        if pos + RECORD_PREFIX > end:
            raise ValueError(f"record header cut at byte {base + pos} of {base + end}")
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        if length > end - pos - RECORD_PREFIX:
            raise ValueError(f"record of {length} bytes at byte {base + pos} runs past the end at {base + end}")
        yield base + pos, op, buf[pos + RECORD_PREFIX : pos + RECORD_PREFIX + length]
        pos += RECORD_PREFIX + length
