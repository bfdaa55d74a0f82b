"""Coordinate frames of a circling robot: world, robot base, and the camera's optical frame.

Conventions (REP-103 / REP-105 for the robot, the usual pinhole convention for the camera):

- **world** and **robot** frames: x forward, y left, z up, metres. The robot pose in the world
  is planar, ``(x_m, y_m, yaw_rad)``; yaw is counter-clockwise from the world x axis.
- **camera optical frame**: z forward (along the viewing ray), x right, y down (the frame a
  depth camera reports its points in, ``*_optical_frame`` in ROS).
- The camera is mounted with a :class:`CameraMount`: a yaw about the robot z axis (default
  +90 degrees, i.e. the camera looks along the robot's +y axis, the paper's 90-degree mount), a
  pitch (positive tilts the view down, REP-103 sign), a height above the ground plane z = 0 and
  a planar offset of the camera centre from the robot centre.

Every function returns or takes 4x4 homogeneous transforms ``T_a_b`` that map points given in
frame ``b`` into frame ``a`` (``p_a = T_a_b @ p_b``); ``camera_pose_in_world`` is
``T_world_optical``. The simulator places its camera with exactly these functions, and the law
consumes object points through them, so a recording made by one and replayed by the other
agrees by construction.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

# Columns are the optical axes (x right, y down, z forward) written in the camera's REP-103
# "link" frame (x forward, y left, z up).
_LINK_FROM_OPTICAL = np.array(
    [
        [0.0, 0.0, 1.0],
        [-1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
    ]
)


@dataclasses.dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot.

    - ``yaw_rad``: heading of the viewing direction in the robot frame, counter-clockwise from
      the robot's +x axis. ``pi/2`` (default) looks along +y (left), as in the paper.
    - ``height_m``: height of the optical centre above the ground plane (robot z = 0).
    - ``pitch_rad``: tilt of the viewing direction; positive looks down (REP-103 pitch).
    - ``offset_m``: (x, y) of the optical centre in the robot frame, metres.
    """

    yaw_rad: float = math.pi / 2
    height_m: float = 0.3
    pitch_rad: float = 0.0
    offset_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        values = (self.yaw_rad, self.height_m, self.pitch_rad, *self.offset_m)
        if len(self.offset_m) != 2 or not all(math.isfinite(float(v)) for v in values):
            raise ValueError(f"CameraMount values must be finite, offset (x, y): {self}")

    @property
    def side(self) -> int:
        """+1 if the camera looks to the robot's left (y > 0), -1 if to the right, 0 if along x."""
        s = math.sin(self.yaw_rad)
        return 0 if abs(s) < 1e-9 else (1 if s > 0 else -1)


def rotation_z(angle_rad: float) -> np.ndarray:
    """3x3 rotation about z by ``angle_rad`` (counter-clockwise)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_y(angle_rad: float) -> np.ndarray:
    """3x3 rotation about y by ``angle_rad`` (right-handed)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _homogeneous(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def robot_pose_matrix(robot_pose: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """``T_world_robot``, shape (4, 4), for a planar pose ``(x_m, y_m, yaw_rad)``."""
    from occlusion_cli.io.transforms import planar_pose

    x, y, yaw = (float(v) for v in np.asarray(robot_pose, dtype=np.float64).reshape(3))
    return planar_pose(x, y, yaw)


def camera_pose_in_robot(mount: CameraMount) -> np.ndarray:
    """``T_robot_optical``, shape (4, 4): maps optical-frame points into the robot frame."""
    link = rotation_z(mount.yaw_rad) @ rotation_y(mount.pitch_rad)
    translation = np.array([mount.offset_m[0], mount.offset_m[1], mount.height_m], dtype=float)
    return _homogeneous(link @ _LINK_FROM_OPTICAL, translation)


def camera_pose_in_world(
    robot_pose: tuple[float, float, float] | np.ndarray, mount: CameraMount
) -> np.ndarray:
    """``T_world_optical``, shape (4, 4): the camera's optical frame -> world, for a robot pose
    ``(x_m, y_m, yaw_rad)`` and a mount."""
    return robot_pose_matrix(robot_pose) @ camera_pose_in_robot(mount)


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (rotation transposed, no general matrix inverse)."""
    rot = transform[:3, :3]
    out = np.eye(4)
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ transform[:3, 3]
    return out


def world_to_camera(robot_pose: tuple[float, float, float] | np.ndarray, mount: CameraMount) -> np.ndarray:
    """``T_optical_world``, shape (4, 4): world points -> the camera's optical frame."""
    return invert_transform(camera_pose_in_world(robot_pose, mount))


def world_to_robot(robot_pose: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """``T_robot_world``, shape (4, 4): world points -> the robot frame."""
    return invert_transform(robot_pose_matrix(robot_pose))


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points of shape (N, 3); returns float64 (N, 3)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts @ transform[:3, :3].T + transform[:3, 3]


def world_xy_to_robot(points_xy: np.ndarray, robot_pose: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Planar points, shape (N, 2), world -> robot frame (metres)."""
    x, y, yaw = (float(v) for v in np.asarray(robot_pose, dtype=np.float64).reshape(3))
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2) - (x, y)
    return np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))


def robot_xy_to_world(points_xy: np.ndarray, robot_pose: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Planar points, shape (N, 2), robot -> world frame (metres)."""
    x, y, yaw = (float(v) for v in np.asarray(robot_pose, dtype=np.float64).reshape(3))
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    return np.column_stack((c * p[:, 0] - s * p[:, 1] + x, s * p[:, 0] + c * p[:, 1] + y))
