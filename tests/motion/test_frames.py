"""Frame conventions: REP-103 robot/world, optical camera frame, the 90-degree mount."""

from __future__ import annotations

import math

import numpy as np

from occlusion_cli.motion.frames import (
    CameraMount,
    camera_pose_in_world,
    invert_transform,
    robot_xy_to_world,
    transform_points,
    world_to_camera,
    world_to_robot,
    world_xy_to_robot,
)


def test_default_mount_looks_along_robot_y():
    T = camera_pose_in_world((0.0, 0.0, 0.0), CameraMount())
    R = T[:3, :3]
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 1, 0], atol=1e-15)  # optical z: robot left
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-15)  # image right: forward
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1], atol=1e-15)  # image down: down
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.3])
    assert abs(np.linalg.det(R) - 1) < 1e-12  # a rotation, not a reflection


def test_robot_yaw_and_offset():
    mount = CameraMount(yaw_rad=math.pi / 2, height_m=0.5, offset_m=(0.1, 0.0))
    T = camera_pose_in_world((1.0, 2.0, math.pi / 2), mount)  # robot faces world +y
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [-1, 0, 0], atol=1e-12)  # looks at -x
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.1, 0.5], atol=1e-12)
    # A world point 2 m to the robot's left is 2 m deep on the optical axis, 0.5 m below.
    p = transform_points(world_to_camera((1.0, 2.0, math.pi / 2), mount), np.array([[-1.0, 2.1, 0.0]]))
    np.testing.assert_allclose(p, [[0.0, 0.5, 2.0]], atol=1e-12)


def test_pitch_positive_looks_down():
    T = camera_pose_in_world((0, 0, 0), CameraMount(pitch_rad=0.2))
    view = T[:3, :3] @ [0, 0, 1]
    assert view[2] < 0 and view[1] > 0


def test_inverses_round_trip():
    rng = np.random.default_rng(0)
    pose = (0.7, -1.2, 2.5)
    mount = CameraMount(yaw_rad=1.3, height_m=0.4, pitch_rad=0.1, offset_m=(0.05, -0.02))
    T = camera_pose_in_world(pose, mount)
    np.testing.assert_allclose(world_to_camera(pose, mount) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(invert_transform(T), np.linalg.inv(T), atol=1e-12)
    pts = rng.normal(size=(20, 2))
    np.testing.assert_allclose(robot_xy_to_world(world_xy_to_robot(pts, pose), pose), pts, atol=1e-12)
    full = transform_points(world_to_robot(pose), np.column_stack((pts, np.zeros(20))))
    np.testing.assert_allclose(full[:, :2], world_xy_to_robot(pts, pose), atol=1e-12)
