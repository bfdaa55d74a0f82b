"""Damaged and hostile MCAP files (issue 14), each made here byte by byte by a small writer of
the MCAP specification written in this file (independent of occlude's reader and of the mcap
library): every one is reported as damage, in one line naming the file, and none costs more
than a bounded amount of memory and time.

- a corrupt first chunk: `info` exits 1 and says so (it used to exit 0, reporting nothing);
- an edited message count behind an intact footer: the summary's CRC catches it;
- a Channel record in the data section that contradicts the summary: a damage line, not a
  KeyError traceback;
- a summary Channel pointing at the wrong schema: a damage report, not "no point-cloud topic";
- chunks whose data expands beyond what they claim (lz4, zstd), or that claim gigabytes from
  kilobytes: refused, with memory bounded by the claim and the documented caps.
"""

from __future__ import annotations

import json
import struct
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.errors import MCAPError
from occlusion_cli.io.mcap import McapContainer, MCAPReader, summarize_mcap

MAGIC = b"\x89MCAP0\r\n"


# --------------------------------------------------------------------------------------------
# A writer of the specification (https://mcap.dev/spec), for crafted files
# --------------------------------------------------------------------------------------------


def _rec(op: int, body: bytes) -> bytes:
    return bytes([op]) + struct.pack("<Q", len(body)) + body


def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _schema(sid: int, name: str, encoding: str = "jsonschema", data: bytes = b"{}") -> bytes:
    return _rec(3, struct.pack("<H", sid) + _s(name) + _s(encoding) + struct.pack("<I", len(data)) + data)


def _channel(cid: int, sid: int, topic: str, encoding: str = "json") -> bytes:
    return _rec(4, struct.pack("<HH", cid, sid) + _s(topic) + _s(encoding) + struct.pack("<I", 0))


def _message(cid: int, t: int, data: bytes) -> bytes:
    return _rec(5, struct.pack("<HIQQ", cid, 0, t, t) + data)


def _chunk(records: bytes, t0: int, t1: int, compression: str = "", *, claimed: int | None = None,
           packed: bytes | None = None, crc: bool = True) -> bytes:
    if packed is None:
        if compression == "zstd":
            import zstandard

            packed = zstandard.ZstdCompressor().compress(records)
        elif compression == "lz4":
            import lz4.frame

            packed = lz4.frame.compress(records)
        else:
            packed = records
    size = len(records) if claimed is None else claimed
    body = struct.pack("<QQQI", t0, t1, size, zlib.crc32(records) if crc else 0)
    body += _s(compression) + struct.pack("<Q", len(packed)) + packed
    return _rec(6, body)


def _chunk_index(t0: int, t1: int, offset: int, length: int, compression: str, packed: int, claimed: int) -> bytes:
    body = struct.pack("<QQQQ", t0, t1, offset, length) + struct.pack("<I", 0)  # no message indexes
    body += struct.pack("<Q", 0) + _s(compression) + struct.pack("<QQ", packed, claimed)
    return _rec(8, body)


def _statistics(count: int, counts: dict[int, int], t0: int, t1: int, chunks: int, channels: int = 1, schemas: int = 1) -> bytes:
    body = struct.pack("<QHIIIIQQ", count, schemas, channels, 0, 0, chunks, t0, t1)
    entries = b"".join(struct.pack("<HQ", cid, n) for cid, n in counts.items())
    return _rec(11, body + struct.pack("<I", len(entries)) + entries)


def fox_cloud(t: int, n: int = 3) -> bytes:
    """A foxglove.PointCloud in JSON with n points (x y z float32)."""
    import base64

    data = struct.pack(f"<{3 * n}f", *[float(v) for v in range(3 * n)])
    return json.dumps({
        "timestamp": {"sec": t // 10**9, "nsec": t % 10**9}, "frame_id": "lidar", "point_stride": 12,
        "fields": [{"name": c, "offset": 4 * k, "type": 7} for k, c in enumerate("xyz")],
        "data": base64.b64encode(data).decode(),
    }).encode()


def write_file(path: Path, chunks: list[tuple[bytes, int, int, str]], *, summary_schemas: bytes | None = None,
               summary_channels: bytes | None = None, statistics: bytes | None = None,
               summary_crc: bool = True, claims: list[int] | None = None) -> bytes:
    """MAGIC, header, the given chunks ((records, t0, t1, compression)), data end, a summary
    (schemas, channels, chunk indexes, statistics) and the footer. Returns the file's bytes."""
    out = bytearray(MAGIC + _rec(1, _s("") + _s("hand")))
    index = b""
    for k, (records, t0, t1, compression) in enumerate(chunks):
        claimed = None if claims is None else claims[k]
        record = _chunk(records, t0, t1, compression, claimed=claimed)
        offset = len(out)
        out += record
        (_, _, usize, _), comp = struct.unpack_from("<QQQI", record, 9), ""
        comp_len = struct.unpack_from("<I", record, 9 + 28)[0]
        comp = record[9 + 32 : 9 + 32 + comp_len].decode()
        (packed,) = struct.unpack_from("<Q", record, 9 + 32 + comp_len)
        index += _chunk_index(t0, t1, offset, len(record), comp, packed, usize)
    out += _rec(15, struct.pack("<I", 0))
    summary_start = len(out)
    out += (summary_schemas or b"") + (summary_channels or b"") + index + (statistics or b"")
    footer_at = len(out)
    footer = bytes([2]) + struct.pack("<Q", 20) + struct.pack("<QQ", summary_start, 0)  # + crc
    crc = zlib.crc32(bytes(out[summary_start:footer_at]) + footer) if summary_crc else 0
    out += footer + struct.pack("<I", crc) + MAGIC
    path.write_bytes(bytes(out))
    return bytes(out)


def _cloud_file(path: Path, n_chunks: int = 3, **kwargs) -> bytes:
    schema, channel = _schema(1, "foxglove.PointCloud"), _channel(1, 1, "/points")
    chunks = []
    for k in range(n_chunks):
        t = 1_000 + k
        chunks.append(((schema + channel if k == 0 else b"") + _message(1, t, fox_cloud(t)), t, t, "zstd"))
    kwargs.setdefault("summary_schemas", schema)
    kwargs.setdefault("summary_channels", channel)
    kwargs.setdefault("statistics", _statistics(n_chunks, {1: n_chunks}, 1_000, 1_000 + n_chunks - 1, n_chunks))
    return write_file(path, chunks, **kwargs)


def _info(path: Path) -> tuple[int, dict]:
    """`occlude info`'s exit code and record (its problems are the warning lines on stderr)."""
    result = CliRunner().invoke(cli, ["info", str(path)])
    assert "Traceback" not in result.output and result.exception is None or isinstance(result.exception, SystemExit)
    (record,) = json.loads(result.stdout)
    return result.exit_code, record


# --------------------------------------------------------------------------------------------


def test_the_hand_writer_makes_files_the_mcap_library_reads(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "ok.mcap"
    _cloud_file(path)
    with open(path, "rb") as fh:
        assert len(list(make_reader(fh, validate_crcs=True).iter_messages())) == 3
    assert len(list(MCAPReader(path))) == 3
    assert "problems" not in summarize_mcap(path)


def test_info_reports_a_corrupt_first_chunk(tmp_path):
    path = tmp_path / "first.mcap"
    raw = bytearray(_cloud_file(path))
    first_chunk = len(MAGIC) + len(_rec(1, _s("") + _s("hand")))
    raw[first_chunk + 70] ^= 0xFF  # inside the first chunk's compressed records
    path.write_bytes(bytes(raw))
    code, record = _info(path)
    assert code == 1
    assert any("corrupt chunk at byte" in p for p in record["problems"]), record
    assert record["messages"] == 2  # the other chunks still counted
    with pytest.raises(MCAPError, match="corrupt chunk"):
        list(MCAPReader(path))


def test_an_edited_message_count_is_caught_by_the_summary_crc(tmp_path):
    path = tmp_path / "edited.mcap"
    raw = _cloud_file(path)
    good = _statistics(3, {1: 3}, 1_000, 1_002, 3)
    edited = _statistics(3000, {1: 3000}, 1_000, 1_002, 3)
    path.write_bytes(raw.replace(good, edited))  # same length: the footer still points right
    code, record = _info(path)
    assert code == 1 and any("summary section CRC mismatch" in p for p in record["problems"])
    assert record["messages"] == 3  # the truth, not 3000
    assert len(list(MCAPReader(path))) == 3  # the data is intact and still read


def test_statistics_that_disagree_with_the_data_are_reported_without_a_crc(tmp_path):
    path = tmp_path / "nocrc.mcap"
    _cloud_file(path, statistics=_statistics(7, {1: 7}, 1_000, 1_002, 3), summary_crc=False)
    code, record = _info(path)
    assert code == 1
    assert any("statistics count 7 messages, the data section holds 3" in p for p in record["problems"])


def test_a_data_section_channel_that_contradicts_the_summary_is_damage(tmp_path):
    path = tmp_path / "channel.mcap"
    schema = _schema(1, "foxglove.PointCloud")
    chunks = [(schema + _channel(1, 1, "/other") + _message(1, 1_000, fox_cloud(1_000)), 1_000, 1_000, "")]
    write_file(path, chunks, summary_schemas=schema, summary_channels=_channel(1, 1, "/points"),
               statistics=_statistics(1, {1: 1}, 1_000, 1_000, 1))
    code, record = _info(path)
    assert code == 1
    (line,) = [p for p in record["problems"] if "channel record 1" in p]
    assert "'/other'" in line and "'/points'" in line and "damaged" in line
    with pytest.raises(MCAPError, match="the file is damaged"):
        list(MCAPReader(path))


@pytest.mark.parametrize("how", ["edited-later", "written-so", "no-crc"])
def test_a_summary_channel_pointing_at_the_wrong_schema_is_damage(tmp_path, how):
    """Edited after writing, the summary's CRC catches it and the data section is read;
    written so (CRC intact) or without a CRC, the channel records in the chunks show it."""
    path = tmp_path / "schema.mcap"
    cloud_schema, tf_schema = _schema(1, "foxglove.PointCloud"), _schema(2, "foxglove.FrameTransform")
    right, wrong = _channel(1, 1, "/points"), _channel(1, 2, "/points")
    records = cloud_schema + tf_schema + right + _message(1, 1_000, fox_cloud(1_000))
    write_file(path, [(records, 1_000, 1_000, "zstd")], summary_schemas=cloud_schema + tf_schema,
               summary_channels=right if how == "edited-later" else wrong,
               statistics=_statistics(1, {1: 1}, 1_000, 1_000, 1, schemas=2), summary_crc=how != "no-crc")
    if how == "edited-later":
        raw = path.read_bytes()
        at = raw.rindex(right)
        path.write_bytes(raw[:at] + wrong + raw[at + len(right):])
    result = CliRunner().invoke(cli, ["segment", str(path), "--out", str(tmp_path / "out")])
    assert "Traceback" not in result.output
    if how == "edited-later":  # the file is read from its data section, where all is right
        assert result.exit_code == 0, result.output
        assert len(json.loads(result.stdout)["files"]) == 1
    else:
        assert result.exit_code == 1
        assert "no point-cloud topic" not in result.stderr and "the file is damaged" in result.stderr
        assert str(path) in result.stderr


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_a_chunk_that_expands_beyond_its_claim_costs_only_the_claim(tmp_path, compression):
    """64 MiB of zeros in a chunk that claims 1 MiB (the 13 MB lz4 file reached 3.3 GB)."""
    import lz4.frame
    import zstandard

    big = bytes(64 << 20)
    packed = lz4.frame.compress(big) if compression == "lz4" else zstandard.ZstdCompressor().compress(big)
    del big
    path = tmp_path / "bomb.mcap"
    records = _schema(1, "foxglove.PointCloud") + _channel(1, 1, "/points")
    chunk = _chunk(records, 1, 1, compression, claimed=1 << 20, packed=packed, crc=False)
    path.write_bytes(MAGIC + _rec(1, _s("") + _s("hand")) + chunk + _rec(15, struct.pack("<I", 0)))
    problems: list = []

    def read() -> None:
        with McapContainer(path) as c:
            list(c.iter_messages(lambda ch, s: True, None, None, problems.append))

    peak = _peak_bytes(read)
    assert problems and "expands beyond the claimed" in problems[0].reason
    assert peak < 2 * (1 << 20) + len(packed) + (8 << 20), peak


def test_a_chunk_claiming_gigabytes_from_kilobytes_is_refused_before_decompressing(tmp_path):
    """The 49 KB zstd chunk that expanded to 1.5 GB took 88 s in info: the claim is refused."""
    path = tmp_path / "claim.mcap"
    schema, channel = _schema(1, "foxglove.PointCloud"), _channel(1, 1, "/points")
    records = schema + channel + _message(1, 5, fox_cloud(5))
    write_file(path, [(records, 5, 5, "zstd")], summary_schemas=schema, summary_channels=channel,
               statistics=_statistics(1, {1: 1}, 5, 5, 1), claims=[1_500_000_000])
    peak = _peak_bytes(lambda: summarize_mcap(path))
    info = summarize_mcap(path)
    assert any("beyond the reader's limit" in p for p in info["problems"]), info
    assert peak < 8 << 20
    with pytest.raises(MCAPError, match="beyond the reader's limit"):
        list(MCAPReader(path))


def test_a_zstd_chunk_decompresses_to_its_records_read_only_and_short_data_is_caught():
    from occlusion_cli.io.mcap import records as rec
    from occlusion_cli.io.mcap.container import decompress_chunk

    rng = np.random.default_rng(2)
    records = rng.integers(0, 4, 9 << 20, dtype=np.uint8).tobytes()  # larger than any one read of the decoder
    header = rec.parse_chunk(memoryview(_chunk(records, 1, 2, "zstd"))[9:])
    out = decompress_chunk(header)
    assert out.readonly and out.tobytes() == records
    short = rec.parse_chunk(memoryview(_chunk(records, 1, 2, "zstd", claimed=len(records) + 5, crc=False))[9:])
    with pytest.raises(ValueError, match="decompressed to"):
        decompress_chunk(short)
