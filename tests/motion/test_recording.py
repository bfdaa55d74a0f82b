"""Replay of MCAP recordings: the simulator's ROS 2 recording reproduces its commands and
replays like its PCD-folder form; tf poses, the command-matching rule, settings, bad files."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import MCAPError
from occlusion_cli.io.pcd import pose_to_viewpoint
from occlusion_cli.io.pointcloud2 import encode_points
from occlusion_cli.motion.frames import CameraMount, camera_pose_in_robot
from occlusion_cli.motion.law import AimingParams
from occlusion_cli.motion.recording import (
    MCAPRun,
    mcap_run_settings,
    mount_from_transform,
    open_run,
)
from occlusion_cli.motion.replay import command_errors, replay_frames, what_if
from occlusion_cli.sim.objects import class_names, make_object
from occlusion_cli.sim.record import POINTCLOUD2_MSGDEF, TF_MSGDEF, TWIST_MSGDEF, write_run_mcap
from occlusion_cli.sim.run import simulate_run, start_pose_facing, write_run
from occlusion_cli.sim.scene import Scene, place_cluster
from occlusion_cli.sim.sensor import XtionSensor

# A mount with yaw, pitch and offset, so that recovering it from tf is not trivially exact.
MOUNT = CameraMount(yaw_rad=1.4, height_m=0.35, pitch_rad=0.12, offset_m=(0.05, -0.03))
PARAMS = AimingParams(k_v=0.6, d0_m=0.9)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """A 15-frame 160x120 simulated run written both ways, as `simulate --mcap` does:
    DIR/frame_*.pcd + poses.csv + run.json, and DIR/run.mcap."""
    rng = np.random.default_rng(3)
    objs = [make_object(c, rng, c) for c in ("coffee_can", "shoe", "ball")]
    scene = Scene(place_cluster(objs, rng, class_names(), spacing_m=0.05), class_names())
    res = simulate_run(scene, XtionSensor(width=160, height=120), start_pose_facing(scene, 1.8, -90, MOUNT),
                       seed=3, n_steps=15, mount=MOUNT, params=PARAMS)
    out = tmp_path_factory.mktemp("simrun")
    write_run(res, out)
    write_run_mcap(res, out / "run.mcap")
    return res, out


def test_mcap_replay_reproduces_the_simulators_commands(sim_run):
    res, out = sim_run
    run = open_run(out / "run.mcap")
    assert isinstance(run, MCAPRun) and run.topic == "/camera/depth/points"
    assert run.world_frame == "odom" and run.cloud_frame == "camera_optical"
    # The mount read back from /tf_static is the simulator's.
    assert run.mount is not None
    for name in ("yaw_rad", "height_m", "pitch_rad"):
        assert getattr(run.mount, name) == pytest.approx(getattr(MOUNT, name), abs=1e-12)
    assert run.mount.offset_m == pytest.approx(MOUNT.offset_m, abs=1e-12)
    steps = list(replay_frames(run, PARAMS, run.mount))
    assert len(steps) == 15
    # Poses from tf and the matched commands are what the simulator drove and computed.
    np.testing.assert_allclose([s.pose for s in steps], [r.pose for r in res.steps], atol=1e-12)
    assert [s.v_logged for s in steps] == [r.v_mps for r in res.steps]
    assert [s.omega_logged for s in steps] == [r.omega_rps for r in res.steps]
    errors = command_errors(steps)
    assert errors["compared_frames"] == 15
    # Measured: 2.2e-16 m/s and 1.4e-15 rad/s (the camera transform went through a quaternion).
    assert errors["v_max_abs_mps"] < 1e-12 and errors["omega_max_abs_rps"] < 1e-12
    assert [s.status for s in steps] == [r.status for r in res.steps]
    assert max(abs(r.v_mps) for r in res.steps) > 0.05  # the run moved: the match is not 0 == 0
    # Other gains give other commands: the comparison can fail.
    other = command_errors(list(replay_frames(open_run(out / "run.mcap"), PARAMS.replace(k_w=0.4), run.mount)))
    assert other["omega_max_abs_rps"] > 0.01


def test_mcap_and_folder_forms_replay_the_same(sim_run):
    res, out = sim_run
    from_mcap = list(replay_frames(open_run(out / "run.mcap"), PARAMS, MOUNT))
    from_folder = list(replay_frames(open_run(out), PARAMS, MOUNT))
    assert len(from_mcap) == len(from_folder) == 15
    for a, b in zip(from_mcap, from_folder, strict=True):
        assert (a.index, a.stamp_ns, a.status, a.method, a.n_points) == (b.index, b.stamp_ns, b.status, b.method, b.n_points)
        assert a.n_points == res.steps[a.index].object_points  # the simulator's own count
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-12)
        np.testing.assert_allclose(a.centroid_world, b.centroid_world, atol=1e-9)
        np.testing.assert_allclose(a.aim_world, b.aim_world, atol=1e-9)
        assert (a.v, a.omega, a.r_m) == pytest.approx((b.v, b.omega, b.r_m), abs=1e-12)
        assert (a.v_logged, a.omega_logged) == (b.v_logged, b.omega_logged)
        np.testing.assert_allclose(a.object_points_world, b.object_points_world, atol=1e-9)
    # What-if on the MCAP steps: the same re-simulation as from the folder, and other gains move it.
    sim_m = what_if(from_mcap, PARAMS.replace(d0_m=0.5), MOUNT)
    sim_f = what_if(from_folder, PARAMS.replace(d0_m=0.5), MOUNT)
    np.testing.assert_allclose(sim_m.poses, sim_f.poses, atol=1e-9)
    np.testing.assert_allclose(sim_m.poses[0], res.steps[0].pose, atol=1e-12)
    assert np.abs(sim_m.poses - np.array([r.pose for r in res.steps])).max() > 0.01


def test_a_folder_frame_without_a_row_is_left_out_and_said_so(sim_run, tmp_path, caplog):
    """The run is the poses table's rows; a .pcd of the folder it has no row for is not
    replayed, and a warning names it (a user who lost a row should not find out by counting)."""
    _, out = sim_run
    run = tmp_path / "run"
    run.mkdir()
    for file in [*out.glob("*.pcd"), out / "poses.csv"]:
        shutil.copy(file, run / file.name)
    lines = (run / "poses.csv").read_text().splitlines()
    (run / "poses.csv").write_text("\n".join(line for line in lines if "frame_000004" not in line) + "\n")
    with caplog.at_level("WARNING", logger="occlusion_cli.motion.recording"):
        frames = open_run(run)
    assert len(frames) == 14 and "frame_000004.pcd" not in {f.name for f in frames}
    assert any("frame_000004.pcd" in r.getMessage() and "not replayed" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING", logger="occlusion_cli.motion.recording"):
        assert len(open_run(out)) == 15
    assert not caplog.records  # every frame has its row: nothing to say


def test_settings_from_the_json_beside_the_recording(sim_run, tmp_path):
    _, out = sim_run
    settings = mcap_run_settings(out / "run.mcap")  # run.json of `simulate --mcap`
    assert settings["params"] == PARAMS and settings["mount"] == MOUNT and settings["on_lost"] == "memory"
    # A lone copy carries the same settings in its `occlude` metadata record.
    alone = tmp_path / "alone.mcap"
    shutil.copy(out / "run.mcap", alone)
    assert mcap_run_settings(alone) == settings


def test_a_cut_off_recording_says_it_is_damaged(sim_run, tmp_path):
    # Cut inside the first chunk: no pose survives, and the error must say the file is
    # damaged rather than send the user to --base-frame.
    _, out = sim_run
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((out / "run.mcap").read_bytes()[:3000])
    with pytest.raises(MCAPError, match="pose data is damaged") as info:
        MCAPRun(cut)
    assert str(cut) in str(info.value) and "--base-frame" not in str(info.value)


def test_folder_settings_and_their_errors_name_the_file(tmp_path):
    import json

    from occlusion_cli.errors import MotionError
    from occlusion_cli.motion.recording import load_run_settings

    assert load_run_settings(tmp_path) == {}  # no run.json: nothing recorded
    meta = {"law": {"k_v": 0.7}, "mount": {"yaw_rad": -1.0, "offset_m": [0.1, 0.0]}, "on_lost": "hold"}
    (tmp_path / "run.json").write_text(json.dumps(meta))
    got = load_run_settings(tmp_path)
    assert got["params"] == AimingParams(k_v=0.7) and got["on_lost"] == "hold"
    assert got["mount"] == CameraMount(yaw_rad=-1.0, offset_m=(0.1, 0.0))
    (tmp_path / "run.json").write_text(json.dumps({"law": None, "on_lost": None}))  # a path run
    assert load_run_settings(tmp_path) == {}
    for bad, message in (({"law": {"k_v": "fast"}}, "invalid law or mount settings.*k_v"),
                         ({"mount": {"yaw_deg": 90}}, "invalid law or mount settings"),
                         ({"on_lost": "pray"}, "on_lost must be one of"),
                         ([1, 2], "must be a JSON object")):
        (tmp_path / "run.json").write_text(json.dumps(bad))
        with pytest.raises(MotionError, match=message) as info:
            load_run_settings(tmp_path)
        assert str(info.value).startswith(str(tmp_path / "run.json"))


def test_mount_from_transform_roundtrip_and_roll():
    mount = CameraMount(yaw_rad=-2.5, height_m=0.6, pitch_rad=-0.3, offset_m=(0.1, 0.2))
    back = mount_from_transform(camera_pose_in_robot(mount))
    assert back is not None
    assert (back.yaw_rad, back.height_m, back.pitch_rad, *back.offset_m) == pytest.approx((-2.5, 0.6, -0.3, 0.1, 0.2))
    rolled = camera_pose_in_robot(mount)
    c, s = math.cos(0.2), math.sin(0.2)
    rolled[:3, :3] = rolled[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # roll about the optical axis
    assert mount_from_transform(rolled) is None


# --- hand-made recordings ---------------------------------------------------------------------


def _stamp(ns):
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _planar(x, y, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def write_mcap(path, clouds=(), tf=(), twists=()):
    """clouds: (topic, stamp_ns, frame_id, points (N, 3)); tf: (stamp_ns, parent, child, 4x4,
    static); twists: (stamp_ns, v, omega) on /cmd_vel."""
    from mcap_ros2.writer import Writer

    events = [(t, 0, "tf", item) for item in tf for t in [item[0]]]
    events += [(t, 1, "tw", item) for item in twists for t in [item[0]]]
    events += [(item[1], 2, "pc", item) for item in clouds]
    with open(path, "wb") as fh:
        w = Writer(fh)
        pc = w.register_msgdef("sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF)
        tfs = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MSGDEF)
        tw = w.register_msgdef("geometry_msgs/msg/Twist", TWIST_MSGDEF)
        for t, _, kind, item in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == "tf":
                _, parent, child, pose, static = item
                tx, ty, tz, qw, qx, qy, qz = pose_to_viewpoint(pose)
                msg = {"transforms": [{"header": {"stamp": _stamp(t), "frame_id": parent}, "child_frame_id": child,
                                       "transform": {"translation": {"x": tx, "y": ty, "z": tz},
                                                     "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}}]}
                w.write_message("/tf_static" if static else "/tf", tfs, msg, log_time=t, publish_time=t)
            elif kind == "tw":
                _, v, omega = item
                w.write_message("/cmd_vel", tw, {"linear": {"x": v, "y": 0.0, "z": 0.0},
                                                 "angular": {"x": 0.0, "y": 0.0, "z": omega}}, log_time=t, publish_time=t)
            else:
                topic, _, frame_id, pts = item
                fields, step, data = encode_points(PointCloud(points=np.asarray(pts, dtype=np.float32)))
                w.write_message(topic, pc, {
                    "header": {"stamp": _stamp(t), "frame_id": frame_id}, "height": 1, "width": len(pts),
                    "fields": [{"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count} for f in fields],
                    "is_bigendian": False, "point_step": step, "row_step": step * len(pts), "data": data,
                    "is_dense": True}, log_time=t, publish_time=t)
        w.finish()
    return path


MS = 1_000_000
OBJ = np.array([[1.0, 0.2, 0.1], [1.2, -0.1, 0.2], [1.1, 0.0, 0.3]])  # in base_link


def test_command_matching_rule_and_interpolated_poses(tmp_path):
    clouds = [("/points", t * MS, "base_link", OBJ) for t in (100, 200, 300)]
    tf = [(0, "odom", "base_link", _planar(0.0, 0.0, 0.0), False),
          (400 * MS, "odom", "base_link", _planar(4.0, 2.0, 0.8), False)]
    # frame 100 ms: two commands in [100, 200) -> the last; one before it is ignored.
    # frame 200 ms: a command exactly at its stamp; frame 300 ms: none in [300, 400) -> NaN.
    twists = [(90 * MS, 9.0, 9.0), (130 * MS, 0.1, 0.2), (160 * MS, 0.3, 0.4), (200 * MS, 0.5, 0.6), (400 * MS, 7.0, 7.0)]
    path = write_mcap(tmp_path / "r.mcap", clouds, tf, twists)
    frames = list(open_run(path))
    assert [(f.v_logged, f.omega_logged) for f in frames[:2]] == [(0.3, 0.4), (0.5, 0.6)]
    assert math.isnan(frames[2].v_logged) and math.isnan(frames[2].omega_logged)
    # lerp of the translation, slerp of the yaw: a quarter of the way at 100 ms, and so on.
    for f, u in zip(frames, (0.25, 0.5, 0.75), strict=True):
        np.testing.assert_allclose(f.pose, [4.0 * u, 2.0 * u, 0.8 * u], atol=1e-12)
        assert f.points_frame == "robot"  # a cloud in base_link needs no mount
        np.testing.assert_allclose(f.load().points, OBJ, atol=1e-6)
    steps = list(replay_frames(frames, AimingParams(), CameraMount()))
    assert command_errors(steps)["compared_frames"] == 2
    # A cloud before the first pose sample is skipped (counted), unless the tolerance reaches it.
    early = write_mcap(tmp_path / "e.mcap", [("/points", 0, "base_link", OBJ), ("/points", 50 * MS, "base_link", OBJ)],
                       [(10 * MS, "odom", "base_link", _planar(0, 0, 0), False),
                        (90 * MS, "odom", "base_link", _planar(1, 0, 0), False)])
    run = open_run(early)
    assert len(list(run)) == 1 and run.skipped_no_pose == 1
    assert len(list(open_run(early, tf_tolerance_ns=20 * MS))) == 2


def test_bad_recordings_are_clear_errors(tmp_path):
    tf = [(0, "odom", "base_link", _planar(0, 0, 0), False), (500 * MS, "odom", "base_link", _planar(1, 0, 0), False)]
    no_cloud = write_mcap(tmp_path / "nocloud.mcap", tf=tf, twists=[(0, 0.1, 0.1)])
    with pytest.raises(MCAPError, match="no point-cloud topic"):
        open_run(no_cloud)
    two = write_mcap(tmp_path / "two.mcap", [("/a", 100 * MS, "base_link", OBJ), ("/b", 100 * MS, "base_link", OBJ)], tf)
    with pytest.raises(MCAPError, match=r"2 point-cloud topics \(/a, /b\)"):
        open_run(two)
    assert [f.name for f in open_run(two, topic="/b")] == ["/b#0"]
    with pytest.raises(MCAPError, match="no topic /c"):
        open_run(two, topic="/c")
    no_poses = write_mcap(tmp_path / "nopose.mcap", [("/a", 100 * MS, "camera", OBJ)])
    with pytest.raises(MCAPError, match="no robot poses.*no frame 'base_link'"):
        open_run(no_poses)
    with pytest.raises(MCAPError, match="no frame 'robot'"):
        open_run(two, topic="/a", base_frame="robot")
    out_of_time = write_mcap(tmp_path / "late.mcap", [("/a", 900 * MS, "base_link", OBJ)], tf)
    with pytest.raises(MCAPError, match="no cloud has a robot pose"):
        list(open_run(out_of_time))
