"""occlusion_cli.io.frames: one entry point for a .pcd file, a folder of .pcd (+ poses.csv) and
a .mcap. Fixtures are written here with the PCD writer and the mcap writer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import InputError, PCDError
from occlusion_cli.io.frames import input_kind, iter_frames, natural_key, open_frames
from occlusion_cli.io.pcd import write_pcd


def _cloud(n: int) -> PointCloud:
    return PointCloud(np.arange(3 * n, dtype=np.float32).reshape(n, 3))


def _folder(tmp_path: Path, names: list[str]) -> Path:
    folder = tmp_path / "run"
    for k, name in enumerate(names):
        write_pcd(folder / name, _cloud(k + 1))
    return folder


def test_single_file_and_kinds(tmp_path: Path) -> None:
    folder = _folder(tmp_path, ["a.pcd"])
    (cloud,) = iter_frames(folder / "a.pcd")
    assert len(cloud) == 1
    assert input_kind(folder) == "folder" and input_kind(folder / "a.pcd") == "pcd"
    (folder / "x.txt").write_text("hello")
    with pytest.raises(InputError, match="not an input occlude reads"):
        open_frames(folder / "x.txt")
    with pytest.raises(InputError, match="no such file"):
        open_frames(tmp_path / "missing.pcd")
    # content decides where the suffix does not: a PCD under another name, an MCAP named .bin
    (folder / "cloud.txt").write_bytes((folder / "a.pcd").read_bytes())
    (folder / "run.bin").write_bytes(b"\x89MCAP0\r\n" + bytes(8))
    assert input_kind(folder / "cloud.txt") == "pcd" and input_kind(folder / "run.bin") == "mcap"


def test_folder_in_natural_order_with_hand_written_poses(tmp_path: Path) -> None:
    folder = _folder(tmp_path, ["f2.pcd", "f10.pcd", "f1.pcd"])
    # f1 has 3 points, f2 1 point, f10 2 points (written in that list order)
    (folder / "poses.csv").write_text(
        "frame,stamp_ns,x,y,yaw\n"
        "f1.pcd,100,0.0,0.0,0.0\n"
        "f2.pcd,200,1.0,2.0,1.5707963267948966\n"
    )
    frames = list(open_frames(folder))
    assert [len(c) for c in frames] == [3, 1, 2]
    assert [c.stamp_ns for c in frames[:2]] == [100, 200]
    expected = np.array([[0, -1, 0, 1.0], [1, 0, 0, 2.0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_allclose(frames[1].world_pose, expected, atol=1e-12)
    assert frames[2].world_pose is None  # f10 has no row
    assert sorted(["f10", "f2", "f1"], key=natural_key) == ["f1", "f2", "f10"]


def test_folder_window_every_and_skip_bad(tmp_path: Path) -> None:
    folder = _folder(tmp_path, [f"{k:03d}.pcd" for k in range(6)])
    (folder / "poses.csv").write_text(
        "frame,stamp_ns,x,y,yaw\n" + "".join(f"{k:03d}.pcd,{10 * k},0,0,0\n" for k in range(6))
    )
    assert [c.stamp_ns for c in open_frames(folder, start_ns=10, end_ns=50)] == [10, 20, 30, 40]
    assert [c.stamp_ns for c in open_frames(folder, every=2)] == [0, 20, 40]
    (folder / "003.pcd").write_bytes(b"VERSION .7\nFIELDS x\n")
    with pytest.raises(PCDError):
        list(open_frames(folder))
    source = open_frames(folder, skip_bad=True)
    assert [c.stamp_ns for c in source] == [0, 10, 20, 40, 50]
    assert len(source.skipped) == 1 and source.skipped[0].topic.endswith("003.pcd")


def test_empty_folder_is_refused(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no .pcd files"):
        open_frames(tmp_path / "empty")


def test_mcap_input_with_one_cloud_topic(shared_data) -> None:
    path = shared_data("mcap/ouster_os1_64_ros2_derived.mcap")
    source = open_frames(path, every=2)
    assert source.kind == "mcap" and source.topic == "/os1_cloud_node/points"
    (cloud,) = source
    assert cloud.shape == (64, 2048)
    assert cloud.world_pose is not None and math.isclose(cloud.world_pose[2, 3], 0.03618)


def test_mcap_without_cloud_topic_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "log.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        cid = w.register_channel("/log", "json", 0)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    with pytest.raises(InputError, match="no point-cloud topic"):
        open_frames(path)
