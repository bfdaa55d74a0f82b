"""Replay of a closed-loop run reproduces the logged commands; object selection; what-if."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.motion.frames import CameraMount, camera_pose_in_robot, transform_points
from occlusion_cli.motion.law import AimingParams
from occlusion_cli.motion.recording import open_run, write_simulation_run
from occlusion_cli.motion.replay import (
    ObjectSelection,
    command_errors,
    replay_frames,
    select_object_points,
    what_if,
)
from occlusion_cli.motion.simulate import simulate
from occlusion_cli.motion.visibility import FieldOfView


def cluster(offset=(2.0, 1.0)) -> np.ndarray:
    rng = np.random.default_rng(5)
    centres = np.array([[0.15, 0.1], [-0.1, -0.12], [-0.12, 0.15]]) + offset
    return np.concatenate([np.c_[c + rng.uniform(-0.05, 0.05, (40, 2)), rng.uniform(0.02, 0.3, 40)] for c in centres])


@pytest.mark.parametrize("dtype, tol", [("float64", 1e-12), ("float32", 1e-5)])
def test_replay_reproduces_logged_commands(tmp_path, dtype, tol):
    params = AimingParams(k_v=0.6, d0_m=0.9)
    sim = simulate(cluster(), (2.0, -1.2, 0.2), params, n_steps=120, fov=FieldOfView(), point_noise_m=0.005)
    assert {r.status for r in sim.records} >= {"ok"}
    write_simulation_run(sim, tmp_path / "run", dtype=dtype)
    frames = open_run(tmp_path / "run")
    steps = list(replay_frames(frames, params, CameraMount()))
    errors = command_errors(steps)
    assert errors["compared_frames"] == 120
    assert errors["v_max_abs_mps"] < tol and errors["omega_max_abs_rps"] < tol
    assert [s.status for s in steps] == [r.status for r in sim.records]
    # With other gains the recomputed commands differ: the comparison can fail.
    other = command_errors(list(replay_frames(frames, params.replace(k_v=0.3), CameraMount())))
    assert other["v_max_abs_mps"] > 0.01


def test_what_if_same_params_follows_recording(tmp_path):
    params = AimingParams()
    sim = simulate(cluster(), (2.0, -1.0, 0.0), params, n_steps=90)  # full knowledge
    write_simulation_run(sim, tmp_path / "run")
    steps = list(replay_frames(open_run(tmp_path / "run"), params, CameraMount()))
    again = what_if(steps, params, CameraMount(), voxel_m=0.0)
    # dt comes from integer-ns stamps (33,333,333 ns vs 1/30 s): agreement to ~1e-8 m.
    np.testing.assert_allclose(again.poses, sim.poses, atol=1e-6)
    faster = what_if(steps, params.replace(d0_m=0.5), CameraMount(), voxel_m=0.0)
    assert np.abs(faster.poses - sim.poses).max() > 0.05


def test_select_object_points_methods():
    mount = CameraMount()
    to_optical = np.linalg.inv(camera_pose_in_robot(mount))
    robot = np.array([[0.0, 1.5, 0.0], [0.0, 1.5, 0.2], [0.0, 0.5, 0.2], [0.0, 2.0, 0.3], [np.nan, 0, 0]])
    cloud = PointCloud(points=transform_points(to_optical, robot))
    pts, used = select_object_points(cloud, np.zeros(3), mount)
    assert used == "height"  # floor point (z = 0) and the 0.5 m-deep point are dropped
    np.testing.assert_allclose(pts, robot[[1, 3]], atol=1e-12)
    labelled = cloud.with_fields(label=np.array([0, 3, 3, 0, 3]))
    pts, used = select_object_points(labelled, np.zeros(3), mount)
    assert used == "label" and len(pts) == 2
    pts, used = select_object_points(labelled, np.zeros(3), mount, ObjectSelection(method="label", background_label=5))
    assert len(pts) == 0
    clustered = labelled.with_fields(cluster=np.array([-1, 0, 1, -1, 0]))
    assert select_object_points(clustered, np.zeros(3), mount)[1] == "cluster"
    assert math.isclose(len(select_object_points(cloud, np.zeros(3), mount, ObjectSelection(method="all"))[0]), 4)
