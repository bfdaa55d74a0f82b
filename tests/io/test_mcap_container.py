"""The MCAP container layer: chunks merged in log-time order across overlapping chunks (with
and without a summary), binary streams as inputs, the summary's CRC, and the decoder
factories' "not mine" answers.

Truths: the order of the mcap library's own reader (``log_time_order=True``), the log times
the test wrote, bytes edited by hand with ``struct``.
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.io.mcap import McapContainer, MCAPReader, summarize_mcap
from occlusion_cli.io.messages import Channel, Problem, Schema


def _raise(problem: Problem) -> None:
    raise AssertionError(problem.describe())


def _write_interleaved(path: Path, times_per_chunk: list[list[int]], topics=("/a", "/b")) -> list[tuple[str, int, bytes]]:
    """JSON messages on ``topics`` (alternating), one chunk per inner list; returns (topic,
    log time, data) as written."""
    from mcap.writer import CompressionType, Writer

    written = []
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=10**9, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema("test.Blob", "jsonschema", b"{}")
        ids = {t: w.register_channel(t, "json", sid) for t in topics}
        k = 0
        for chunk in times_per_chunk:
            for t in chunk:
                topic = topics[k % len(topics)]
                data = json.dumps({"k": k, "t": t}).encode()
                w.add_message(ids[topic], log_time=t, publish_time=t, data=data)
                written.append((topic, t, data))
                k += 1
            w.flush()  # ends the chunk here
        w.finish()
    return written


def _mcap_library_order(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [(c.topic, m.log_time, bytes(m.data))
                for _, c, m in make_reader(fh).iter_messages(log_time_order=True)]


OVERLAPPING = [[0, 10, 20, 30], [5, 15, 25], [12, 13, 40], [1, 50]]


def test_overlapping_chunks_come_out_in_log_time_order(tmp_path: Path) -> None:
    path = tmp_path / "overlap.mcap"
    written = _write_interleaved(path, OVERLAPPING)
    with McapContainer(path) as c:
        assert c.summary is not None and len(c.summary.chunks) == 4  # the chunks do overlap
        got = [(m.channel.topic, m.log_time_ns, bytes(m.data)) for m in c.iter_messages(lambda ch, s: True, None, None, _raise)]
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in written)
    assert got == _mcap_library_order(path)


def test_indexes_count_in_log_time_order_and_windows_keep_them(tmp_path: Path) -> None:
    path = tmp_path / "overlap.mcap"
    written = _write_interleaved(path, OVERLAPPING)
    expected = {}
    for topic in ("/a", "/b"):
        times = sorted(t for tp, t, _ in written if tp == topic)
        expected[topic] = {t: i for i, t in enumerate(times)}
    with McapContainer(path) as c:
        window = list(c.iter_messages(lambda ch, s: True, 12, 30, _raise))
    assert [m.log_time_ns for m in window] == sorted(t for _, t, _ in written if 12 <= t < 30)
    for m in window:
        assert m.index == expected[m.channel.topic][m.log_time_ns]


def test_file_without_summary_is_merged_too(tmp_path: Path) -> None:
    """Read in file order, chunks that overlap the next ones are merged (a chunk met after
    later messages went out cannot be: the file must be read in order, in bounded memory)."""
    path = tmp_path / "overlap.mcap"
    written = _write_interleaved(path, [[0, 10, 20, 30], [5, 15, 25], [12, 13, 40], [35, 50]])
    raw = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    (start,) = struct.unpack_from("<Q", raw, len(raw) - 8 - 20)  # footer: summary_start
    cut.write_bytes(raw[:start])  # data section only: no summary, no footer
    with McapContainer(cut) as c:
        assert c.summary is None and c.summary_problem is None
        problems: list[Problem] = []
        got = [(m.channel.topic, m.log_time_ns, bytes(m.data))
               for m in c.iter_messages(lambda ch, s: True, None, None, problems.append)]
    assert got == _mcap_library_order(path)
    assert len(got) == len(written)


def test_chunks_beyond_the_merge_budget_are_merged_within_it(tmp_path: Path, caplog) -> None:
    path = tmp_path / "overlap.mcap"
    written = _write_interleaved(path, OVERLAPPING)
    with McapContainer(path, merge_budget_bytes=1) as c:
        got = [m.log_time_ns for m in c.iter_messages(lambda ch, s: True, None, None, _raise)]
    assert sorted(got) == sorted(t for _, t, _ in written)  # nothing lost or doubled
    assert any("within that budget" in r.getMessage() for r in caplog.records)


def test_readers_take_binary_streams(tmp_path: Path, shared_data) -> None:
    from occlusion_cli.io.frames import open_frames
    from occlusion_cli.io.pcd import read_pcd

    src = shared_data("mcap/ouster_os1_64_ros2_derived.mcap")
    from_path = list(MCAPReader(src))
    from_stream = list(MCAPReader(io.BytesIO(src.read_bytes())))
    assert len(from_path) == len(from_stream) == 2
    for a, b in zip(from_path, from_stream, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.world_pose, b.world_pose)
    info = summarize_mcap(io.BytesIO(src.read_bytes()))
    assert info["point_cloud_topics"] == ["/os1_cloud_node/points"] and "problems" not in info
    with open(src, "rb") as fh, open_frames(fh) as frames:
        assert frames.kind == "mcap" and len(list(frames)) == 2
    pcd = shared_data("pcl/bun0.pcd")
    np.testing.assert_array_equal(read_pcd(io.BytesIO(pcd.read_bytes())).points, read_pcd(pcd).points)


def test_a_stream_that_cannot_seek_is_refused_clearly() -> None:
    from occlusion_cli.errors import MCAPError

    class Pipe(io.RawIOBase):
        def readable(self) -> bool:
            return True

        def seekable(self) -> bool:
            return False

    with pytest.raises(MCAPError, match="not seekable"):
        McapContainer(Pipe())


def _statistics_body_offset(raw: bytes) -> int:
    """Byte offset of the Statistics record body, found by walking the summary by hand."""
    (pos,) = struct.unpack_from("<Q", raw, len(raw) - 8 - 20)
    while True:
        op = raw[pos]
        (length,) = struct.unpack_from("<Q", raw, pos + 1)
        if op == 0x0B:
            return pos + 9
        pos += 9 + length


def test_summary_crc_mismatch_is_damage_and_the_data_is_still_read(tmp_path: Path) -> None:
    path = tmp_path / "overlap.mcap"
    written = _write_interleaved(path, OVERLAPPING)
    raw = bytearray(path.read_bytes())
    at = _statistics_body_offset(bytes(raw))
    (count,) = struct.unpack_from("<Q", raw, at)
    assert count == len(written)
    struct.pack_into("<Q", raw, at, count + 1000)  # an edited message count
    edited = tmp_path / "edited.mcap"
    edited.write_bytes(bytes(raw))
    with McapContainer(edited) as c:
        assert c.summary is None and "CRC mismatch" in (c.summary_problem or "")
        assert len(list(c.iter_messages(lambda ch, s: True, None, None, _raise))) == len(written)
    info = summarize_mcap(edited)
    assert info["messages"] == len(written)  # the truth, not the edited count
    assert any("CRC mismatch" in p for p in info["problems"])


def test_decoder_factories_answer_not_mine() -> None:
    from occlusion_cli.io.decoders import cdr, cloud_decoder, jsonmsg, protobuf, ros1

    pc2_ros2 = Schema(1, "sensor_msgs/msg/PointCloud2", "ros2msg", b"")
    pc2_ros1 = Schema(1, "sensor_msgs/PointCloud2", "ros1msg", b"")
    fox = Schema(1, "foxglove.PointCloud", "jsonschema", b"{}")
    assert cdr.CloudDecoderFactory().decoder_for("cdr", pc2_ros2) is not None
    assert cdr.CloudDecoderFactory().decoder_for("ros1", pc2_ros1) is None
    assert ros1.CloudDecoderFactory().decoder_for("ros1", pc2_ros1) is not None
    assert ros1.CloudDecoderFactory().decoder_for("cdr", pc2_ros2) is None
    assert jsonmsg.CloudDecoderFactory().decoder_for("json", fox) is not None
    assert jsonmsg.CloudDecoderFactory().decoder_for("json", pc2_ros2) is None
    assert protobuf.CloudDecoderFactory().decoder_for("json", fox) is None
    reason = cloud_decoder(Channel(1, 1, "/x", "cbor"), fox)
    assert isinstance(reason, str) and "unsupported schema 'foxglove.PointCloud'" in reason
