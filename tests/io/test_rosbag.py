"""ROS 1 bags and rosbag2 recordings (db3 and mcap storage) through the one entry point.

Fixtures are written by the rosbags writer (bags) and the mcap library (MCAP), messages
serialized by rosbags (tests/io/conftest.py); expected values are the arrays and poses the
test put in, or computed here by hand.
"""

from __future__ import annotations

import math
import random
import shutil
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.errors import BagError, RecordingError
from occlusion_cli.io.cloud_reader import SeveralCloudTopicsError
from occlusion_cli.io.frames import input_kind, open_frames

PC2 = "sensor_msgs/msg/PointCloud2"
TF = "tf2_msgs/msg/TFMessage"
TWIST = "geometry_msgs/msg/Twist"
T0 = 1_700_000_000_000_000_000
DT = 100_000_000  # 10 Hz


def _points(k: int, n: int = 7) -> np.ndarray:
    return np.random.default_rng(k).uniform(-2, 2, (n, 3)).astype(np.float32)


def _run(m, n: int = 6, topics=("/points",)) -> list:
    """n clouds per topic; odom -> base_link moving along x and turning (tf samples at the
    cloud stamps +- DT/2, so each cloud's pose is their midpoint); base_link -> cam static;
    a Twist per cloud."""
    out = [("/tf_static", TF, T0 - DT, m.tf(T0 - DT, "base_link", "cam", (0.1, 0.0, 0.3)))]
    for k in range(n + 1):
        t = T0 + k * DT - DT // 2
        out.append(("/tf", TF, t, m.tf(t, "odom", "base_link", (0.2 * k, 0.0, 0.0), 0.1 * k)))
    for k in range(n):
        t = T0 + k * DT
        for topic in topics:
            out.append((topic, PC2, t, m.pointcloud2(t, "cam", _points(k + 10 * topics.index(topic)))))
        out.append(("/cmd_vel", TWIST, t + 1000, m.twist(0.1 * k, -0.05 * k)))
    return sorted(out, key=lambda item: item[2])


def _expected_pose(k: int) -> np.ndarray:
    """T_odom<-cam at cloud k: midpoint of the tf samples k and k+1 (x 0.2k+0.1, yaw 0.1k+0.05)."""
    x, yaw = 0.2 * k + 0.1, 0.1 * k + 0.05
    base = np.eye(4)
    base[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    base[0, 3] = x
    cam = np.eye(4)
    cam[:3, 3] = (0.1, 0.0, 0.3)
    return base @ cam


@pytest.mark.parametrize("kind", ["rosbag1", "rosbag2-db3", "rosbag2-mcap", "mcap"])
def test_every_container_gives_the_clouds_poses_and_commands_written(tmp_path: Path, rosrec, kind: str) -> None:
    path = rosrec.write(tmp_path / ("run.bag" if kind == "rosbag1" else "run.mcap" if kind == "mcap" else "run"), kind, _run)
    assert input_kind(path) == {"rosbag1": "rosbag1", "mcap": "mcap"}.get(kind, "rosbag2")
    with open_frames(path) as source:
        frames = list(source.frames())
        commands = source.reader.commands
    assert [f.name for f in frames] == [f"/points#{k}" for k in range(6)]
    for k, f in enumerate(frames):
        c = f.cloud
        np.testing.assert_array_equal(c.points, _points(k))
        assert c.stamp_ns == T0 + k * DT and c.log_time_ns == T0 + k * DT and c.frame_id == "cam"
        np.testing.assert_allclose(c.world_pose, _expected_pose(k), atol=1e-9)
    assert commands.stamps_ns == [T0 + k * DT + 1000 for k in range(6)]
    np.testing.assert_allclose(commands.v, [0.1 * k for k in range(6)])
    np.testing.assert_allclose(commands.omega, [-0.05 * k for k in range(6)])


def test_lone_db3_file_reads_like_its_folder(tmp_path: Path, rosrec) -> None:
    folder = rosrec.write(tmp_path / "run", "rosbag2-db3", _run)
    db3 = next(folder.glob("*.db3"))
    assert input_kind(db3) == "rosbag2"
    with open_frames(db3) as source:
        clouds = list(source)
    assert len(clouds) == 6
    np.testing.assert_allclose(clouds[3].world_pose, _expected_pose(3), atol=1e-9)


@pytest.mark.parametrize("kind", ["rosbag1", "rosbag2-db3", "rosbag2-mcap"])
def test_window_every_and_indexes_that_count_from_the_start(tmp_path: Path, rosrec, kind: str) -> None:
    path = rosrec.write(tmp_path / ("w.bag" if kind == "rosbag1" else "w"), kind, lambda m: _run(m, n=10))
    with open_frames(path, start_ns=T0 + 3 * DT, end_ns=T0 + 9 * DT, every=2) as source:
        got = [(f.index, f.cloud.stamp_ns) for f in source.frames()]
    # clouds 3..8 in the window; every 2nd of those; indexes are positions in the whole bag
    assert got == [(3, T0 + 3 * DT), (5, T0 + 5 * DT), (7, T0 + 7 * DT)]


def test_topic_choice_and_its_errors(tmp_path: Path, rosrec) -> None:
    path = rosrec.write(tmp_path / "two.bag", "rosbag1", lambda m: _run(m, topics=("/a", "/b")))
    with pytest.raises(SeveralCloudTopicsError, match=r"2 point-cloud topics \(/a, /b\)") as caught:
        open_frames(path)
    assert str(caught.value).startswith(str(path))
    with open_frames(path, topic="/b") as source:
        clouds = list(source)
    np.testing.assert_array_equal(clouds[2].points, _points(12))
    with pytest.raises(BagError, match=r"two\.bag: no topic /nope \(topics: "):
        open_frames(path, topic="/nope")


@pytest.mark.parametrize("kind", ["rosbag2-db3", "rosbag2-mcap"])
def test_split_rosbag2_numbers_messages_across_its_files(tmp_path: Path, rosrec, kind: str) -> None:
    """A recording split in two files (as rosbag2 splits by size): read in order, indexes go on."""
    from ruamel.yaml import YAML

    first = rosrec.write(tmp_path / "a", kind, lambda m: [x for x in _run(m) if x[2] < T0 + 3 * DT])
    second = rosrec.write(tmp_path / "b", kind, lambda m: [x for x in _run(m) if x[2] >= T0 + 3 * DT])
    yaml = YAML(typ="safe")
    meta_a = yaml.load((first / "metadata.yaml").read_text())
    meta_b = yaml.load((second / "metadata.yaml").read_text())
    moved = next(p for p in second.iterdir() if p.suffix in (".db3", ".mcap"))
    target = first / f"a_1{moved.suffix}"
    shutil.move(moved, target)
    info = meta_a["rosbag2_bagfile_information"]
    info["relative_file_paths"].append(target.name)
    counts = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    for t in meta_b["rosbag2_bagfile_information"]["topics_with_message_count"]:
        name = t["topic_metadata"]["name"]
        if name in counts:
            counts[name]["message_count"] += t["message_count"]
        else:
            info["topics_with_message_count"].append(t)
    info["message_count"] += meta_b["rosbag2_bagfile_information"]["message_count"]
    info.pop("files", None)
    with open(first / "metadata.yaml", "w") as fh:
        YAML(typ="safe").dump(meta_a, fh)
    with open_frames(first) as source:
        frames = list(source.frames())
    assert [f.index for f in frames] == list(range(6))
    np.testing.assert_array_equal(frames[4].cloud.points, _points(4))
    with open_frames(first, start_ns=T0 + 4 * DT) as source:
        assert [f.index for f in source.frames()] == [4, 5]


# ------------------------------------------------------------------------------------------
# Damage: typed one-line errors naming the file, skip_bad, bounded decompression
# ------------------------------------------------------------------------------------------


def test_truncated_bag_names_the_file_and_the_cure(tmp_path: Path, rosrec) -> None:
    path = rosrec.write(tmp_path / "run.bag", "rosbag1", _run)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(BagError, match=r"cut\.bag: cannot read the ROS 1 bag's index .* truncated .*rosbag reindex") as caught:
        open_frames(cut)
    assert "\n" not in str(caught.value)


def _bz2_bag(tmp_path: Path, rosrec) -> tuple[Path, list[int]]:
    """A bz2 bag of 8 clouds of 400 points, about one cloud per chunk; returns the path and
    the byte offsets of its chunk records."""
    path = rosrec.write(tmp_path / "bz.bag", "rosbag1",
                        lambda m: [("/points", PC2, T0 + k * DT, m.pointcloud2(T0 + k * DT, "cam", _points(k, 400)))
                                   for k in range(8)], chunk_bytes=4000, compression="bz2")
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        chunks = sorted(c.pos for c in r.chunk_infos)
    return path, chunks


def test_corrupt_chunk_names_topic_and_index_and_can_be_skipped(tmp_path: Path, rosrec) -> None:
    path, chunks = _bz2_bag(tmp_path, rosrec)
    raw = bytearray(path.read_bytes())
    for i in range(200, 260):  # inside the compressed data of the chunk holding cloud #3
        raw[chunks[3] + i] ^= 0x5A
    path.write_bytes(bytes(raw))
    with pytest.raises(BagError, match=r"bz\.bag: /points message #3: corrupt chunk at byte \d+: bz2"):
        list(open_frames(path))
    with open_frames(path, skip_bad=True) as source:
        frames = list(source.frames())
        skipped = source.skipped
    assert [f.index for f in frames] == [0, 1, 2, 4, 5, 6, 7]
    np.testing.assert_array_equal(frames[3].cloud.points, _points(4, 400))
    assert [(s.topic, s.index) for s in skipped] == [("/points", 3)]


def test_chunk_claiming_a_huge_size_is_refused_before_decompressing(tmp_path: Path, rosrec) -> None:
    path, chunks = _bz2_bag(tmp_path, rosrec)
    raw = bytearray(path.read_bytes())
    at = raw.index(b"size=", chunks[2]) + 5
    raw[at:at + 4] = (0xFFFFFF00).to_bytes(4, "little")
    path.write_bytes(bytes(raw))
    with pytest.raises(BagError, match=r"/points message #2: corrupt chunk .*beyond the reader's limit"):
        list(open_frames(path))


def test_truncated_or_corrupt_db3_and_bad_metadata_name_the_file(tmp_path: Path, rosrec) -> None:
    folder = rosrec.write(tmp_path / "run", "rosbag2-db3", lambda m: _run(m, n=30))
    db3 = next(folder.glob("*.db3"))
    whole = db3.read_bytes()
    db3.write_bytes(whole[: len(whole) // 3])
    with pytest.raises(BagError) as caught:
        list(open_frames(folder))
    assert str(caught.value).startswith(str(db3)) and "\n" not in str(caught.value)
    db3.write_bytes(b"SQLite format 3\x00" + bytes(4096))
    with pytest.raises(BagError, match=r"run_?\w*\.db3: cannot open the rosbag2 recording"):
        open_frames(db3)
    db3.write_bytes(whole)
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match=r"metadata\.yaml: not valid YAML"):
        open_frames(folder)


@pytest.mark.parametrize("kind", ["rosbag1", "rosbag2-db3"])
def test_damaged_bags_give_bag_errors_only(tmp_path: Path, rosrec, kind: str) -> None:
    """Seeded random damage (flipped bytes, cuts): reading raises only the typed error naming
    the file, and with skip_bad a bag that opens never raises."""
    from occlusion_cli.io.rosbag.summary import summarize_bag

    name = "base.bag" if kind == "rosbag1" else "base"
    base = rosrec.write(tmp_path / name, kind, lambda m: _run(m, n=8))
    target = base if kind == "rosbag1" else next(base.glob("*.db3"))
    raw = target.read_bytes()
    rng = random.Random(1515)
    outcomes = {"ok": 0, "error": 0}
    for _ in range(40):
        data = bytearray(raw)
        if rng.random() < 0.3:
            data = data[: rng.randrange(16, len(data))]
        else:
            for _ in range(rng.randint(1, 6)):
                data[rng.randrange(16, len(data))] = rng.randrange(256)
        target.write_bytes(bytes(data))
        try:
            list(open_frames(base))
            summarize_bag(base, "rosbag1" if kind == "rosbag1" else "rosbag2")
            outcomes["ok"] += 1
        except RecordingError as exc:
            assert str(exc).startswith(str(base)) and "\n" not in str(exc), exc
            outcomes["error"] += 1
        try:
            source = open_frames(base, skip_bad=True)
        except RecordingError:
            continue
        with source:
            list(source)
    assert outcomes["error"] >= 5 and outcomes["ok"] >= 5, outcomes


def test_real_rosbag2_folder_reads_as_its_mcap(rosbag2_mcap) -> None:
    """The rosbag2 recording written by rosbag2 itself (tests/conftest.py unpacks it): opened as
    its folder, through metadata.yaml, it gives the clouds of its .mcap, and info checks the
    counts metadata.yaml lists."""
    from occlusion_cli.io.rosbag.summary import summarize_bag

    folder = rosbag2_mcap.parent
    assert input_kind(folder) == "rosbag2"
    with open_frames(folder) as by_folder, open_frames(rosbag2_mcap) as by_file:
        pairs = list(zip(by_folder.frames(), by_file.frames(), strict=True))
    assert len(pairs) == 263
    for a, b in (pairs[0], pairs[131], pairs[-1]):
        assert (a.name, a.cloud.stamp_ns, a.cloud.log_time_ns) == (b.name, b.cloud.stamp_ns, b.cloud.log_time_ns)
        np.testing.assert_array_equal(a.cloud.points, b.cloud.points)
    record = summarize_bag(folder, "rosbag2")
    assert record["storage"] == "mcap" and "problems" not in record
    assert record["point_cloud_topics"] == [pairs[0][1].topic]
    assert sum(t["messages"] for t in record["topics"]) == record["messages"]
