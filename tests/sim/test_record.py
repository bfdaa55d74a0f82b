"""Simulated runs as ROS 2 MCAP recordings, read back by the project's MCAP reader."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from occlusion_cli.io.mcap import MCAPReader
from occlusion_cli.motion.frames import CameraMount
from occlusion_cli.sim.objects import class_names, make_object
from occlusion_cli.sim.record import CLOUD_TOPIC, write_run_mcap
from occlusion_cli.sim.run import simulate_run, start_pose_facing
from occlusion_cli.sim.scene import Scene, place_cluster
from occlusion_cli.sim.sensor import XtionSensor


def _result(seed: int = 0):
    rng = np.random.default_rng(seed)
    objs = [make_object(c, rng, c) for c in ("coffee_can", "shoe", "ball")]
    scene = Scene(place_cluster(objs, rng, class_names(), spacing_m=0.05), class_names())
    mount = CameraMount()
    return simulate_run(scene, XtionSensor(width=80, height=60), start_pose_facing(scene, 1.8, -90, mount),
                        seed=seed, n_steps=4, mount=mount)


def test_mcap_recording_reads_back_with_poses_labels_and_commands(tmp_path):
    res = _result()
    path = tmp_path / "run.mcap"
    write_run_mcap(res, path)
    reader = MCAPReader(path)
    clouds = list(reader)
    assert len(clouds) == 4
    for cloud, step in zip(clouds, res.steps, strict=True):
        assert cloud.stamp_ns == step.stamp_ns and cloud.shape == (60, 80)
        assert cloud.frame_id == "camera_optical"
        np.testing.assert_array_equal(cloud.points, step.frame.cloud.points)
        np.testing.assert_array_equal(cloud.fields["label"], step.frame.cloud.fields["label"])
        np.testing.assert_array_equal(cloud.fields["class_id"], step.frame.cloud.fields["class_id"])
        np.testing.assert_array_equal(cloud.colors, step.frame.cloud.colors)
        # tf chain odom -> base_link -> camera_optical gives the camera pose of the frame
        assert cloud.world_pose == pytest.approx(step.frame.cloud.world_pose, abs=1e-9)
    # the commands, as a robot logs them
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        twists = [m for _, ch, _, m in r.iter_decoded_messages(topics=["/cmd_vel"])]
        assert [t.linear.x for t in twists] == pytest.approx([s.v_mps for s in res.steps])
        assert [t.angular.z for t in twists] == pytest.approx([s.omega_rps for s in res.steps])
        topics = {c.topic for c in r.get_summary().channels.values()}
        assert topics == {CLOUD_TOPIC, "/odom", "/cmd_vel", "/tf", "/tf_static"}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert "occlude" in meta and "coffee_can" in meta["occlude"]["class_names"]


def test_same_run_same_bytes(tmp_path):
    write_run_mcap(_result(1), tmp_path / "a.mcap")
    write_run_mcap(_result(1), tmp_path / "b.mcap")
    digest = [hashlib.sha256((tmp_path / n).read_bytes()).hexdigest() for n in ("a.mcap", "b.mcap")]
    assert digest[0] == digest[1]


def test_a_lone_recording_replays_with_its_own_gains(tmp_path):
    """The run's law and mount travel inside the MCAP: replaying the file alone (no run.json
    beside it) with non-default gains reproduces every logged command."""
    import dataclasses

    from occlusion_cli.motion.law import AimingParams
    from occlusion_cli.motion.recording import mcap_run_settings, open_run
    from occlusion_cli.motion.replay import command_errors, replay_frames

    rng = np.random.default_rng(3)
    objs = [make_object(c, rng, c) for c in ("coffee_can", "mug")]
    scene = Scene(place_cluster(objs, rng, class_names(), spacing_m=0.05), class_names())
    mount = CameraMount()
    params = dataclasses.replace(AimingParams(), k_v=0.8, k_w=1.7, d0_m=0.9)
    res = simulate_run(scene, XtionSensor(width=80, height=60), start_pose_facing(scene, 1.8, -90, mount),
                       seed=3, n_steps=5, mount=mount, params=params)
    path = tmp_path / "alone.mcap"
    write_run_mcap(res, path)
    settings = mcap_run_settings(path)
    assert settings["params"] == params and settings["mount"] == mount
    steps = list(replay_frames(open_run(path), settings["params"], settings["mount"]))
    errors = command_errors(steps)
    assert errors["compared_frames"] == 5
    assert errors["v_max_abs_mps"] < 1e-9 and errors["omega_max_abs_rps"] < 1e-9
