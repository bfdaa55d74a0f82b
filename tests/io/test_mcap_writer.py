"""The results MCAP: readable by the mcap library's own reader, indexes consistent with the data,
SceneUpdate / PointCloud decodable with the official Foxglove schemas, written atomically.

Truths: the mcap library's StreamReader (CRC-validating) and the foxglove-schemas-protobuf
classes; box geometry computed here from the segment points.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import InputError
from occlusion_cli.io.mcap import MCAPReader
from occlusion_cli.io.mcap.writer import AimingOverlay, ResultMCAPWriter


def _scene(seed: int) -> tuple[PointCloud, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = np.array([[1.0, 0.0, 0.2], [1.5, 0.8, 0.3], [0.7, -0.9, 0.1]])
    pts, labels = [], []
    for k, c in enumerate(centres):
        pts.append(c + rng.uniform(-0.1, 0.1, (200, 3)))
        labels += [k + 1] * 200
    pts.append(rng.uniform(-3, 3, (300, 3)))
    labels += [-1] * 300
    points = np.concatenate(pts).astype(np.float32)
    points[5] = np.nan  # one invalid return inside segment 1
    cloud = PointCloud(points, stamp_ns=1_700_000_000_000_000_000 + seed, frame_id="camera_depth_optical_frame")
    return cloud, np.array(labels)


def _write(path: Path, frames: int = 2) -> list[tuple[PointCloud, np.ndarray]]:
    scenes = [_scene(k) for k in range(frames)]
    with ResultMCAPWriter(path, class_names=["box"]) as w:
        for cloud, labels in scenes:
            w.write_frame(
                cloud, labels,
                segment_classes={1: "box", 2: "cylinder", 3: "box"},
                segment_scores={1: 0.91, 2: 0.55},
                aiming=AimingOverlay(center=(1.1, 0.0, 0.0), radius_m=0.6, aiming_point=(0.9, -0.57, 0.0)),
            )
    return scenes


def test_file_reads_back_and_indexes_are_consistent(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message, MessageIndex
    from mcap.stream_reader import StreamReader, breakup_chunk

    path = tmp_path / "results.mcap"
    scenes = _write(path)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    topics = [ch.topic for _, ch, _ in messages]
    assert sorted(set(topics)) == ["/occlude/classes", "/occlude/scene", "/occlude/segments"]
    assert len(messages) == 6 == summary.statistics.message_count
    assert sorted({m.log_time for *_, m in messages}) == [c.stamp_ns for c, _ in scenes]
    assert json.loads(metadata["occlude"]["class_names"]) == ["box", "cylinder"]
    per_channel = {cid: sum(1 for _, ch, _ in messages if ch.id == cid) for cid in summary.channels}
    assert per_channel == dict(summary.statistics.channel_message_counts)

    # every chunk index points at a chunk whose CRC, time range and message indexes agree
    raw = path.read_bytes()
    seen = 0
    for ci in summary.chunk_indexes:
        stream = StreamReader(io.BytesIO(raw[ci.chunk_start_offset:]), skip_magic=True, emit_chunks=True)
        chunk = next(stream.records)
        assert isinstance(chunk, Chunk) and raw[ci.chunk_start_offset] == 0x06  # Chunk opcode
        record_length = int.from_bytes(raw[ci.chunk_start_offset + 1:ci.chunk_start_offset + 9], "little")
        assert record_length + 9 == ci.chunk_length
        assert chunk.compression == ci.compression and len(chunk.data) == ci.compressed_size
        inner = [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        assert ci.message_start_time == min(m.log_time for m in inner)
        assert ci.message_end_time == max(m.log_time for m in inner)
        for cid, offset in ci.message_index_offsets.items():
            index = next(StreamReader(io.BytesIO(raw[offset:]), skip_magic=True).records)
            assert isinstance(index, MessageIndex) and index.channel_id == cid
            times = sorted(t for t, _ in index.records)
            assert times == sorted(m.log_time for m in inner if m.channel_id == cid)
        seen += len(inner)
    assert seen == len(messages)
    # and the whole file passes the library's CRC-validating linear read
    assert sum(1 for r in StreamReader(io.BytesIO(raw), validate_crcs=True).records if isinstance(r, Message)) == 6


def test_scene_updates_decode_with_the_official_schema(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = tmp_path / "results.mcap"
    scenes = _write(path)
    with open(path, "rb") as fh:
        updates = [(m, SceneUpdate.FromString(m.data)) for _, _, m in make_reader(fh).iter_messages(topics=["/occlude/scene"])]
    with open(path, "rb") as fh:  # the schema embedded in the file decodes them too
        embedded = [d for *_, d in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/occlude/scene"])]
    assert [e.SerializeToString() for e in embedded] == [u.SerializeToString() for _, u in updates]
    assert len(updates) == 2
    for (cloud, labels), (msg, update) in zip(scenes, updates, strict=True):
        assert msg.log_time == cloud.stamp_ns
        assert update.deletions[0].type == SceneEntityDeletion.ALL
        entities = {e.id: e for e in update.entities}
        assert set(entities) == {"segment/1", "segment/2", "segment/3", "aiming"}
        for seg in (1, 2, 3):
            e = entities[f"segment/{seg}"]
            assert e.frame_id == cloud.frame_id and e.timestamp.ToNanoseconds() == cloud.stamp_ns
            pts = cloud.points[(labels == seg) & cloud.finite_mask()].astype(np.float64)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            cube = e.cubes[0]
            np.testing.assert_allclose([cube.pose.position.x, cube.pose.position.y, cube.pose.position.z], (lo + hi) / 2, atol=1e-6)
            np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], hi - lo, atol=1e-6)
        assert entities["segment/1"].texts[0].text == "1: box 0.91"
        assert entities["segment/2"].texts[0].text == "2: cylinder 0.55"
        assert entities["segment/3"].texts[0].text == "3: box"
        aim = entities["aiming"]
        assert aim.lines[0].type == LinePrimitive.LINE_LOOP
        ring = np.array([[p.x, p.y, p.z] for p in aim.lines[0].points])
        np.testing.assert_allclose(np.linalg.norm(ring - [1.1, 0.0, 0.0], axis=1), 0.6, atol=1e-9)
        np.testing.assert_allclose(ring[:, 2], 0.0, atol=1e-12)
        centres = sorted((s.pose.position.x, s.pose.position.y) for s in aim.spheres)
        assert centres == [pytest.approx((0.9, -0.57)), pytest.approx((1.1, 0.0))]


def test_clouds_carry_label_and_class_and_read_back(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as FoxPointCloud
    from mcap.reader import make_reader

    path = tmp_path / "results.mcap"
    scenes = _write(path, frames=1)
    cloud, labels = scenes[0]
    finite = cloud.finite_mask()
    with open(path, "rb") as fh:
        fox = [FoxPointCloud.FromString(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/occlude/segments"])]
    assert {f.name for f in fox[0].fields} == {"x", "y", "z", "rgb", "label", "class"}
    # numeric types as the official schema names them (Foxglove numbers them unlike ROS)
    types = {f.name: PackedElementField.NumericType.Name(f.type) for f in fox[0].fields}
    assert types == {"x": "FLOAT32", "y": "FLOAT32", "z": "FLOAT32", "rgb": "UINT32", "label": "INT32",
                     "class": "INT32"}
    assert fox[0].frame_id == cloud.frame_id and fox[0].point_stride * finite.sum() == len(fox[0].data)
    got = {m.topic: m.cloud for m in MCAPReader(path).messages()}
    for topic in ("/occlude/segments", "/occlude/classes"):
        back = got[topic]
        np.testing.assert_array_equal(back.points, cloud.points[finite])
        np.testing.assert_array_equal(back.fields["label"], labels[finite])
        expected_class = np.select([labels == 1, labels == 2, labels == 3], [0, 1, 0], -1)[finite]
        np.testing.assert_array_equal(back.fields["class"], expected_class)
    seg_colors, cls_colors = got["/occlude/segments"].colors, got["/occlude/classes"].colors
    bg = labels[finite] == -1
    assert np.all(seg_colors[bg] == 128)  # background grey
    # segments 1 and 3 share a class: same class colour, different segment colours
    m1, m3 = labels[finite] == 1, labels[finite] == 3
    assert (cls_colors[m1][0] == cls_colors[m3][0]).all() and not (seg_colors[m1][0] == seg_colors[m3][0]).all()


def test_writes_atomically_and_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "results.mcap"
    cloud, labels = _scene(0)
    with pytest.raises(RuntimeError, match="boom"), ResultMCAPWriter(path) as w:
        w.write_frame(cloud, labels)
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    _write(path, frames=1)
    with pytest.raises(InputError, match="exists"):
        ResultMCAPWriter(path)
    with ResultMCAPWriter(path, overwrite=True) as w:
        w.write_frame(cloud, labels)
    assert len(list(MCAPReader(path))) == 2


def test_aiming_circle_in_a_camera_frame() -> None:
    overlay = AimingOverlay(center=(0.0, 0.5, 2.0), radius_m=0.3, normal=(0.0, -1.0, 0.0))
    ring = overlay.circle_points(16)
    np.testing.assert_allclose(ring[:, 1], 0.5, atol=1e-12)  # stays on the y = 0.5 ground plane
    np.testing.assert_allclose(np.hypot(ring[:, 0], ring[:, 2] - 2.0), 0.3, atol=1e-12)
    assert math.isclose(np.ptp(ring[:, 0]), 0.6, rel_tol=0.05)
