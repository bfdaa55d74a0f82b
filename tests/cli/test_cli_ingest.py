"""`occlude ingest` end to end: PCD frames + poses.csv from MCAP recordings, read back through
the PCD reader, the poses reader and the frames entry point; flags, refusals, --skip-bad.

Truths: the real Ouster recording's known layout and tf_static, and hand-computed odometry
poses of a generated ROS 2 recording.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.io.frames import open_frames
from occlusion_cli.io.mcap import MCAPReader
from occlusion_cli.io.pcd import read_pcd
from occlusion_cli.io.transforms import read_poses
from occlusion_cli.sim.record import ODOMETRY_MSGDEF, POINTCLOUD2_MSGDEF

TWIST_STAMPED = """std_msgs/Header header
geometry_msgs/Twist twist
================================================================================
MSG: geometry_msgs/Twist
Vector3 linear
Vector3 angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
FIELDS = [{"name": c, "offset": 4 * i, "datatype": 7, "count": 1} for i, c in enumerate("xyz")]
S = 10**9


def _stamp(t: int) -> dict:
    return {"sec": t // S, "nanosec": t % S}


def _cloud_msg(t: int, n: int, seed: int, frame: str = "base_link", short: bool = False) -> dict:
    pts = np.random.default_rng(seed).normal(size=(n, 3)).astype("<f4")
    data = pts.tobytes()[: -12 if short else None]
    return {"header": {"stamp": _stamp(t), "frame_id": frame}, "height": 1, "width": n, "fields": FIELDS,
            "is_bigendian": False, "point_step": 12, "row_step": 12 * n, "data": data, "is_dense": True}


def _recording(path: Path, *, clouds: int = 6, bad: int | None = None, second_topic: bool = False) -> None:
    """Clouds every second from t = 1 s on /points (frame base_link), odometry odom <- base_link
    at 0.5 s steps moving 1 m/s along x with yaw = 0.1 rad/s * t, TwistStamped commands."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        pc = w.register_msgdef("sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF)
        odom = w.register_msgdef("nav_msgs/msg/Odometry", ODOMETRY_MSGDEF)
        cmd = w.register_msgdef("geometry_msgs/msg/TwistStamped", TWIST_STAMPED)
        zero = {"x": 0.0, "y": 0.0, "z": 0.0}
        for k in range(2 * clouds + 3):
            t = k * S // 2
            yaw = 0.1 * t / S
            w.write_message("/odom", odom, {
                "header": {"stamp": _stamp(t), "frame_id": "odom"}, "child_frame_id": "base_link",
                "pose": {"pose": {"position": {"x": t / S, "y": 0.0, "z": 0.0},
                                  "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}},
                         "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": zero, "angular": zero}, "covariance": [0.0] * 36}}, log_time=t)
            w.write_message("/cmd_vel", cmd, {"header": {"stamp": _stamp(t), "frame_id": ""},
                                              "twist": {"linear": {"x": 1.0, "y": 0.0, "z": 0.0},
                                                        "angular": {"x": 0.0, "y": 0.0, "z": 0.1 * k}}}, log_time=t)
        for k in range(clouds):
            t = (k + 1) * S
            w.write_message("/points", pc, _cloud_msg(t, 50 + k, k, short=(k == bad)), log_time=t)
            if second_topic:
                w.write_message("/other", pc, _cloud_msg(t, 10, k), log_time=t)
        w.finish()


def _run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return result.exit_code, result.stdout, result.stderr


def test_ingest_real_ouster_recording(tmp_path: Path, shared_data) -> None:
    src = shared_data("mcap/ouster_os1_64_ros1.mcap")
    out = tmp_path / "frames"
    code, stdout, _ = _run("ingest", str(src), "--out", str(out))
    assert code == 0
    summary = json.loads(stdout)
    assert summary["frames"] == 2 and summary["poses"] == 2 and summary["topic"] == "/os1_cloud_node/points"
    originals = list(MCAPReader(src))
    for k, original in enumerate(originals):
        frame = read_pcd(out / f"{k:06d}.pcd")
        assert frame.shape == (64, 2048)
        np.testing.assert_array_equal(frame.points, original.points)
        for name, values in original.fields.items():
            np.testing.assert_array_equal(frame.fields[name], values)
    table = read_poses(out / "poses.csv")
    assert table.frames == ["000000.pcd", "000001.pcd"]
    assert table.stamps_ns.tolist() == [c.stamp_ns for c in originals]
    # no base_link in this recording: the lidar frame's pose, 180 deg about z, is used
    np.testing.assert_allclose(table.poses[:, 2], math.pi)
    # the folder reads back with the full world <- lidar transform
    again = list(open_frames(out))
    assert len(again) == len(originals)
    for back, original in zip(again, originals, strict=True):
        np.testing.assert_allclose(back.world_pose, original.world_pose, atol=1e-12)
    with open(out / "poses.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["cloud_frame"] for r in rows] == [c.frame_id for c in originals]
    assert all(float(r["qw"]) >= 0 for r in rows)


def test_ingest_poses_commands_window_and_every(tmp_path: Path) -> None:
    rec = tmp_path / "run.mcap"
    _recording(rec)
    out = tmp_path / "out"
    code, stdout, _ = _run("ingest", str(rec), "--out", str(out), "--start", "1.5s", "--end", str(6 * S), "--every", "2")
    assert code == 0, stdout
    assert json.loads(stdout)["frames"] == 2  # clouds at 2, 3, 4, 5 s; every 2nd -> 2 s and 4 s
    table = read_poses(out / "poses.csv")
    assert table.stamps_ns.tolist() == [2 * S, 4 * S]
    np.testing.assert_allclose(table.poses, [[2.0, 0.0, 0.2], [4.0, 0.0, 0.4]], atol=1e-12)
    assert table.v.tolist() == [1.0, 1.0]
    np.testing.assert_allclose(table.omega, [0.1 * 4, 0.1 * 8])  # command k is issued at k/2 s
    assert len(read_pcd(out / "000001.pcd")) == 50 + 3


def test_refuses_existing_output_and_picks_topics(tmp_path: Path) -> None:
    rec = tmp_path / "two.mcap"
    _recording(rec, clouds=2, second_topic=True)
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["ingest", str(rec), "--out", str(out)])
    assert result.exit_code == 2 and "/other, /points" in result.stderr
    assert _run("ingest", str(rec), "--out", str(out), "--topic", "/other")[0] == 0
    code, _, stderr = _run("ingest", str(rec), "--out", str(out), "--topic", "/points")
    assert code == 2 and "pass --overwrite" in stderr  # a usage error, as in every command
    code, stdout, _ = _run("ingest", str(rec), "--out", str(out), "--topic", "/points", "--overwrite")
    assert code == 0 and json.loads(stdout)["frames"] == 2
    assert len(read_pcd(out / "000000.pcd")) == 50
    code, _, stderr = _run("ingest", str(rec), "--out", str(out), "--topic", "/nope", "--overwrite")
    assert code == 1 and "no topic /nope" in stderr


def test_skip_bad_reports_and_goes_on(tmp_path: Path) -> None:
    rec = tmp_path / "bad.mcap"
    _recording(rec, clouds=4, bad=2)
    code, _, stderr = _run("ingest", str(rec), "--out", str(tmp_path / "a"))
    assert code == 1
    assert "/points message #2: bad point cloud: data holds" in stderr
    assert len(stderr.strip().splitlines()) == 1  # one clean line, no traceback
    code, stdout, _ = _run("ingest", str(rec), "--out", str(tmp_path / "b"), "--skip-bad")
    assert code == 0
    summary = json.loads(stdout)
    assert summary["frames"] == 3
    assert [(s["topic"], s["index"]) for s in summary["skipped"]] == [("/points", 2)]


def test_bad_time_flag_is_a_usage_error(tmp_path: Path) -> None:
    rec = tmp_path / "run.mcap"
    _recording(rec, clouds=1)
    result = CliRunner().invoke(cli, ["ingest", str(rec), "--out", str(tmp_path / "o"), "--start", "soon"])
    assert result.exit_code == 2 and "--start" in result.stderr


def test_info_describes_an_mcap(tmp_path: Path) -> None:
    rec = tmp_path / "run.mcap"
    _recording(rec, clouds=3)
    code, stdout, _ = _run("info", str(rec))
    assert code == 0
    (record,) = json.loads(stdout)
    topics = {t["topic"]: t for t in record["topics"]}
    assert topics["/points"]["messages"] == 3 and topics["/odom"]["messages"] == 9
    assert [f["name"] for f in topics["/points"]["fields"]] == ["x", "y", "z"]
    assert record["point_cloud_topics"] == ["/points"] and record["duration_s"] == pytest.approx(4.0)
    assert _run("info", str(rec), "--table")[0] == 0



def test_recording_without_clouds_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    rec = tmp_path / "nocloud.mcap"
    with open(rec, "wb") as fh:
        w = Writer(fh)
        w.start()
        cid = w.register_channel("/log", "json", 0)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    code, _, stderr = _run("ingest", str(rec), "--out", str(tmp_path / "o"))
    assert code == 1 and "no point-cloud topic" in stderr
    assert not (tmp_path / "o").exists()


def test_failure_before_the_first_frame_leaves_no_folder_it_made(tmp_path: Path) -> None:
    rec = tmp_path / "bad.mcap"
    _recording(rec, clouds=2, bad=0)  # the very first cloud is undecodable
    out = tmp_path / "new" / "deeper" / "out"
    code, _, stderr = _run("ingest", str(rec), "--out", str(out))
    assert code == 1 and "/points message #0" in stderr
    assert not (tmp_path / "new").exists()  # out and the parents this run created are gone
    mine = tmp_path / "mine"
    mine.mkdir()
    code, _, _ = _run("ingest", str(rec), "--out", str(mine))
    assert code == 1 and mine.is_dir()  # a folder the user had is kept


def test_empty_window_and_absent_type_are_refused_before_any_work(tmp_path: Path) -> None:
    rec = tmp_path / "run.mcap"
    _recording(rec, clouds=2)
    out = tmp_path / "o"
    # [2 s, 2 s) is empty, whatever the units: ns and seconds from the start mixed
    result = CliRunner().invoke(cli, ["ingest", str(rec), "--out", str(out), "--start", "2s", "--end", str(2 * S)])
    assert result.exit_code == 2 and "--start 2s must be before --end" in result.stderr
    code, _, stderr = _run("ingest", str(rec), "--out", str(out), "--type", "sensor_msgs/msg/PointCloud")
    assert code == 1 and "no topic of type sensor_msgs/msg/PointCloud" in stderr
    assert "sensor_msgs/PointCloud2" in stderr  # the types the file has
    assert not out.exists()


def test_a_failed_ingest_leaves_no_half_folder_and_the_rerun_needs_no_overwrite(tmp_path: Path) -> None:
    """Damage after some frames used to leave frames without poses.csv in --out, which the
    rerun (after the recording was fixed) refused without --overwrite."""
    bad, good = tmp_path / "bad.mcap", tmp_path / "good.mcap"
    _recording(bad, clouds=5, bad=3)  # frames 0-2 decode, frame 3 does not
    _recording(good, clouds=5)
    out = tmp_path / "out"
    code, _, stderr = _run("ingest", str(bad), "--out", str(out))
    assert code == 1 and "/points message #3" in stderr
    assert not out.exists() and not [p for p in tmp_path.iterdir() if ".ingest-" in p.name]
    code, stdout, _ = _run("ingest", str(good), "--out", str(out))
    assert code == 0 and json.loads(stdout)["frames"] == 5
    assert sorted(p.name for p in out.iterdir()) == [f"{k:06d}.pcd" for k in range(5)] + ["poses.csv"]
    # a failed run over an existing folder (with --overwrite) leaves the earlier frames as they were
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, _, _ = _run("ingest", str(bad), "--out", str(out), "--overwrite")
    assert code == 1 and {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_skip_bad_that_reads_no_cloud_is_an_error(tmp_path: Path) -> None:
    rec = tmp_path / "one_bad.mcap"
    _recording(rec, clouds=1, bad=0)  # its only cloud is undecodable
    code, stdout, stderr = _run("ingest", str(rec), "--out", str(tmp_path / "out"), "--skip-bad")
    assert code == 1 and stdout == ""
    assert "no point cloud could be read (1 skipped as bad)" in stderr and str(rec) in stderr
    assert not (tmp_path / "out").exists()
