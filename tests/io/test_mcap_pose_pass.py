"""The pose pass of an MCAP recording decompresses a cloud's chunk only as far as its last pose
message (container.decompress_chunk_prefix), leaving the chunk's CRC to the cloud pass that
reads it whole: the same clouds and world poses as decompressing every chunk twice, far fewer
bytes, and damage is caught as before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.errors import MCAPError
from occlusion_cli.io.mcap import MCAPReader
from occlusion_cli.io.mcap import container as mc
from occlusion_cli.motion.frames import CameraMount
from occlusion_cli.sim.objects import class_names, make_object
from occlusion_cli.sim.record import write_run_mcap
from occlusion_cli.sim.run import simulate_run, start_pose_facing
from occlusion_cli.sim.scene import Scene, place_cluster
from occlusion_cli.sim.sensor import XtionSensor


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A simulated run at 320 x 240: each cloud (1.8 MB) fills its own chunk, after the tf,
    odometry and command messages of its step, as a robot's recorder writes them."""
    rng = np.random.default_rng(3)
    objs = [make_object(c, rng, c) for c in ("coffee_can", "shoe", "ball")]
    scene = Scene(place_cluster(objs, rng, class_names(), spacing_m=0.05), class_names())
    mount = CameraMount()
    result = simulate_run(scene, XtionSensor(width=320, height=240), start_pose_facing(scene, 1.8, -90, mount),
                          seed=3, n_steps=5, mount=mount)
    path = tmp_path_factory.mktemp("pose_pass") / "run.mcap"
    write_run_mcap(result, path)
    return path


def _read(path: Path, **options):
    reader = MCAPReader(path, **options)
    return [(m.index, m.cloud) for m in reader.messages()], reader


def _whole_chunks_only(monkeypatch) -> None:
    monkeypatch.setattr(mc, "decompress_chunk_prefix", lambda *a, **k: None)


def test_the_pose_pass_reads_only_the_prefix_and_gets_the_same_poses(recording, monkeypatch):
    spans = []
    real = mc.decompress_chunk_prefix

    def spy(chunk, last, **kw):
        out = real(chunk, last, **kw)
        spans.append((0 if out is None else len(out), chunk.uncompressed_size))
        return out

    monkeypatch.setattr(mc, "decompress_chunk_prefix", spy)
    fast, _ = _read(recording)
    assert len(spans) == 5 and all(n > 0 for n, _ in spans)  # every cloud chunk, a prefix each
    assert sum(n for n, _ in spans) < 0.01 * sum(c for _, c in spans)
    _whole_chunks_only(monkeypatch)
    slow, _ = _read(recording)
    assert [i for i, _ in fast] == [i for i, _ in slow] == list(range(5))
    for (_, a), (_, b) in zip(fast, slow, strict=True):
        assert a.world_pose is not None
        np.testing.assert_array_equal(a.world_pose, b.world_pose)
        np.testing.assert_array_equal(a.points, b.points)
        assert a.stamp_ns == b.stamp_ns


def test_only_a_full_reading_that_follows_takes_the_prefix(recording, monkeypatch):
    """A time window, skip_bad (whose pose pass must see each chunk's CRC itself) or a pose
    pass alone (the trajectory of a replay) decompress every chunk whole."""
    calls = []
    monkeypatch.setattr(mc, "decompress_chunk_prefix", lambda *a, **k: calls.append(a) or None)
    _read(recording, skip_bad=True)
    _read(recording, start_ns=0, end_ns=10**18)
    MCAPReader(recording).load_poses()
    assert calls == []


def _with_bad_crc(path: Path, out: Path, chunk: int) -> Path:
    """The file with the stored CRC of chunk ``chunk`` changed (its data intact)."""
    from mcap.reader import make_reader

    raw = bytearray(path.read_bytes())
    with open(path, "rb") as fh:
        ref = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[chunk]
    # chunk record: opcode, length (8), start and end time (8 + 8), uncompressed size (8), CRC (4)
    raw[ref.chunk_start_offset + 1 + 8 + 24] ^= 0x01
    out.write_bytes(bytes(raw))
    return out


def test_a_chunk_whose_crc_fails_still_stops_the_reading_and_is_skipped_as_before(recording, tmp_path, monkeypatch):
    bad = _with_bad_crc(recording, tmp_path / "bad.mcap", 2)
    with pytest.raises(MCAPError, match="CRC"):
        _read(bad)
    skipped, reader = _read(bad, skip_bad=True)
    _whole_chunks_only(monkeypatch)
    with pytest.raises(MCAPError, match="CRC"):
        _read(bad)
    before, reader_before = _read(bad, skip_bad=True)
    assert [i for i, _ in skipped] == [i for i, _ in before] and len(skipped) == 4
    for (_, a), (_, b) in zip(skipped, before, strict=True):
        np.testing.assert_array_equal(a.world_pose, b.world_pose)
    assert [(s.topic, s.index) for s in reader.skipped] == [(s.topic, s.index) for s in reader_before.skipped]


def test_prefix_of_a_chunk(recording):
    """decompress_chunk_prefix gives the chunk's first bytes, ending with the record at the
    offset; None for an offset it cannot serve."""
    from occlusion_cli.io.mcap import records as rec

    with mc.McapContainer(recording) as c:
        ref = c.summary.chunks[1]
        op, body = c.read_record_at(ref.offset)
        header = rec.parse_chunk(body)
        whole = bytes(mc.decompress_chunk(header))
        starts = [off for off, _, _ in rec.iter_records(memoryview(whole))]
        for k in (0, 1, len(starts) - 1):
            end = starts[k + 1] if k + 1 < len(starts) else len(whole)
            assert bytes(mc.decompress_chunk_prefix(header, starts[k])) == whole[:end]
        assert mc.decompress_chunk_prefix(header, len(whole)) is None
        assert mc.decompress_chunk_prefix(header, -1) is None


def test_a_message_index_that_misses_the_records_reads_the_chunk_whole(recording, monkeypatch):
    """An index that does not fit the records (damage the CRC does not see: the chunk itself
    is intact) costs nothing: pointing beyond the chunk, or at a prefix that ends inside a
    record, the chunk is then decompressed whole, and the poses are the same."""
    good, _ = _read(recording)
    real_offset, real_prefix = mc.McapContainer._last_message_offset, mc.decompress_chunk_prefix
    monkeypatch.setattr(mc.McapContainer, "_last_message_offset",
                        lambda self, ref, ids: None if (at := real_offset(self, ref, ids)) is None else at + 3)
    beyond, reader = _read(recording)
    assert reader.pose_problems == []
    monkeypatch.setattr(mc.McapContainer, "_last_message_offset", real_offset)
    monkeypatch.setattr(mc, "decompress_chunk_prefix", lambda *a, **k: None if (p := real_prefix(*a, **k)) is None else p[:-5])
    cut, reader = _read(recording)
    assert reader.pose_problems == []
    for (_, a), (_, b), (_, c) in zip(good, beyond, cut, strict=True):
        np.testing.assert_array_equal(a.world_pose, b.world_pose)
        np.testing.assert_array_equal(a.world_pose, c.world_pose)
