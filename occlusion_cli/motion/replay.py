"""Replay a recorded run through the aiming-point law, and re-simulate it with other settings.

The recordings themselves (folders of PCD frames + poses.csv, MCAP files) are read by
:mod:`occlusion_cli.motion.recording` as :class:`~occlusion_cli.motion.recording.RunFrame`.
For every frame the object points are selected (:func:`select_object_points`), moved into the
robot frame with the mount (or through tf, for MCAP), and fed to the law; the recomputed
(V, omega) is compared with the logged commands. Frames without object points use the same
``on_lost`` rule as the closed loop (:class:`~occlusion_cli.motion.simulate.AimingController`),
so a run recorded by that loop replays exactly.

**What-if**: the object points of all frames, accumulated in the world frame through the
recorded poses (and thinned on a voxel grid), become the objects of a new closed loop that
starts at the recorded start pose and runs as long as the recording, with other parameters.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import MotionError
from occlusion_cli.motion.frames import (
    CameraMount,
    camera_pose_in_robot,
    transform_points,
    world_to_robot,
)
from occlusion_cli.motion.law import AimingParams, AimingResult, ground_points
from occlusion_cli.motion.recording import RunFrame, recorded_rate_hz
from occlusion_cli.motion.simulate import AimingController, SimulationResult
from occlusion_cli.motion.visibility import FieldOfView

SELECT_METHODS = ("auto", "cluster", "label", "height", "all")
POINTS_FRAMES = ("camera", "robot", "world")


@dataclasses.dataclass(frozen=True)
class ObjectSelection:
    """How the object points are picked from a frame's cloud.

    - ``method``: ``"auto"`` (default): a ``cluster`` field -> points with cluster >= 0; else a
      ``label`` field -> points with label > ``background_label``; else ``"height"``.
      ``"height"``: points whose depth lies in [min_range_m, max_range_m] and which stand at
      least ``min_height_m`` above the ground plane (robot z = 0, known from the mount): the
      floor a circling robot sees is removed without fitting a plane. ``"all"``: every finite
      point (clouds that already hold only objects).
    """

    method: str = "auto"
    background_label: int = 0
    min_range_m: float = 0.8
    max_range_m: float = 3.5
    min_height_m: float = 0.02

    def __post_init__(self) -> None:
        if self.method not in SELECT_METHODS:
            raise MotionError(f"object selection must be one of {SELECT_METHODS}, got {self.method!r}")
        if not (0 <= self.min_range_m < self.max_range_m):
            raise MotionError(f"need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")


def cloud_to_robot(
    cloud: PointCloud, pose: np.ndarray, mount: CameraMount, points_frame: str = "camera"
) -> np.ndarray:
    """All points of ``cloud`` in the robot frame, (N, 3) float64 (NaN rows kept)."""
    if points_frame == "camera":
        return transform_points(camera_pose_in_robot(mount), cloud.points)
    if points_frame == "robot":
        return np.asarray(cloud.points, dtype=np.float64)
    if points_frame == "world":
        return transform_points(world_to_robot(pose), cloud.points)
    raise MotionError(f"points frame must be one of {POINTS_FRAMES}, got {points_frame!r}")


def select_object_points(
    cloud: PointCloud,
    pose: np.ndarray,
    mount: CameraMount,
    selection: ObjectSelection | None = None,
    points_frame: str = "camera",
) -> tuple[np.ndarray, str]:
    """The frame's object points in the robot frame, (M, 3), and the method actually used."""
    selection = selection or ObjectSelection()
    method = selection.method
    if method == "auto":
        method = "cluster" if "cluster" in cloud.fields else "label" if "label" in cloud.fields else "height"
    keep = cloud.finite_mask()
    if method in ("cluster", "label"):
        values = np.asarray(cloud.field(method))
        values = values[:, 0] if values.ndim == 2 else values
        keep &= values >= 0 if method == "cluster" else values > selection.background_label
    robot_pts = cloud_to_robot(cloud.select(keep), pose, mount, points_frame)
    if method == "height":
        optical = transform_points(np.linalg.inv(camera_pose_in_robot(mount)), robot_pts)
        depth = optical[:, 2]
        robot_pts = robot_pts[
            (depth >= selection.min_range_m)
            & (depth <= selection.max_range_m)
            & (robot_pts[:, 2] >= selection.min_height_m)
        ]
    return robot_pts, method


@dataclasses.dataclass
class ReplayStep:
    """The law recomputed for one recorded frame (world frame unless said; NaN = undefined).

    ``law`` is the law's result (robot frame), None on a ``lost`` frame; ``n_points`` and
    ``object_points_world`` (M, 3) are the frame's own object points (none on a ``memory``
    frame, where the law ran on remembered ones).
    """

    index: int
    name: str
    stamp_ns: int
    pose: np.ndarray
    n_points: int
    status: str
    method: str
    centroid_world: np.ndarray
    aim_world: np.ndarray
    law: AimingResult | None
    v: float
    omega: float
    v_logged: float
    omega_logged: float
    object_points_world: np.ndarray

    @property
    def r_m(self) -> float:
        """Aiming radius r (m)."""
        return math.nan if self.law is None else self.law.r

    @property
    def d_cr_m(self) -> float:
        """d = |CR|, the distance from the centroid to the robot (m)."""
        return math.nan if self.law is None else self.law.d

    @property
    def theta_rad(self) -> float:
        """The signed angle RCA (rad)."""
        return math.nan if self.law is None else self.law.theta

    @property
    def inside(self) -> bool:
        """The robot is on or inside the aiming circle."""
        return self.law is not None and self.law.inside

    @property
    def v_error(self) -> float:
        return self.v - self.v_logged

    @property
    def omega_error(self) -> float:
        return self.omega - self.omega_logged


def replay_frames(
    frames: Iterable[RunFrame],
    params: AimingParams,
    mount: CameraMount,
    *,
    selection: ObjectSelection | None = None,
    points_frame: str = "camera",
    on_lost: str = "memory",
) -> Iterator[ReplayStep]:
    """Recompute the law for every frame (lazily, one cloud in memory at a time), through the
    same :class:`~occlusion_cli.motion.simulate.AimingController` as the closed loop."""
    controller = AimingController(params, on_lost)
    for frame in frames:
        cloud = frame.load()
        pts, method = select_object_points(cloud, frame.pose, mount, selection, frame.points_frame or points_frame)
        decision = controller.decide(pts, frame.pose)
        yield ReplayStep(
            index=frame.index,
            name=frame.name,
            stamp_ns=frame.stamp_ns,
            pose=frame.pose,
            n_points=len(pts),
            status=decision.status,
            method=method,
            centroid_world=decision.centroid_world,
            aim_world=decision.aim_world,
            law=decision.law,
            v=decision.v,
            omega=decision.omega,
            v_logged=frame.v_logged,
            omega_logged=frame.omega_logged,
            object_points_world=decision.seen_world,
        )


class CameraFrameAimer:
    """The law on frames that carry the camera's world pose rather than the robot's: the robot
    pose is the camera pose with the mount taken off (``world <- robot = world <- camera @
    (robot <- camera)^-1``), the object points are moved into the robot frame with the mount,
    and the decision goes through the same :class:`AimingController` as the closed loop. For
    drawing the aiming circle of any recording with world poses (``occlude classify --fuse``)."""

    def __init__(self, params: AimingParams | None = None, mount: CameraMount | None = None,
                 on_lost: str = "memory") -> None:
        self.mount = mount or CameraMount()
        self.controller = AimingController(params, on_lost)

    def step(self, object_points_camera: np.ndarray, camera_world: np.ndarray) -> tuple[np.ndarray, object]:
        """``object_points_camera`` (M, 3) in the cloud (camera) frame, ``camera_world`` (4, 4)
        world <- camera; returns the robot pose (3,) and the
        :class:`~occlusion_cli.motion.simulate.Decision`."""
        from occlusion_cli.io.transforms import planar_from_pose
        from occlusion_cli.motion.frames import invert_transform

        robot_cam = camera_pose_in_robot(self.mount)
        pose = np.array(planar_from_pose(np.asarray(camera_world, dtype=np.float64) @ invert_transform(robot_cam)))
        pts = transform_points(robot_cam, np.asarray(object_points_camera, dtype=np.float64).reshape(-1, 3))
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        return pose, self.controller.decide(pts, pose)


def accumulate_objects(steps: Iterable[ReplayStep], voxel_m: float = 0.02) -> np.ndarray:
    """Object points of all steps, world frame, one point per ``voxel_m`` cube: (N, 3)."""
    chunks = [s.object_points_world for s in steps if len(s.object_points_world)]
    if not chunks:
        raise MotionError("no frame of the run has object points: nothing to circle")
    pts = np.concatenate(chunks)
    if voxel_m <= 0:
        return pts
    keys = np.floor(pts / voxel_m).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    sums = np.zeros((len(first), 3))
    np.add.at(sums, inverse.reshape(-1), pts)
    counts = np.bincount(inverse.reshape(-1), minlength=len(first))
    return sums / counts[:, None]


def command_errors(steps: list[ReplayStep]) -> dict[str, object]:
    """RMS and max |error| of the recomputed vs logged commands, over frames that logged both."""
    v_err = np.array([s.v_error for s in steps])
    w_err = np.array([s.omega_error for s in steps])
    ok = np.isfinite(v_err) & np.isfinite(w_err)
    if not ok.any():
        return {"compared_frames": 0, "v_rms_mps": None, "omega_rms_rps": None, "v_max_abs_mps": None, "omega_max_abs_rps": None}
    return {
        "compared_frames": int(ok.sum()),
        "v_rms_mps": float(np.sqrt(np.mean(v_err[ok] ** 2))),
        "omega_rms_rps": float(np.sqrt(np.mean(w_err[ok] ** 2))),
        "v_max_abs_mps": float(np.max(np.abs(v_err[ok]))),
        "omega_max_abs_rps": float(np.max(np.abs(w_err[ok]))),
    }


def reference_circle(objects_world: np.ndarray, params: AimingParams) -> tuple[np.ndarray, float, float]:
    """Centre C (2,), radius r and d_m of the circle the law aims for around all the objects
    (their ground projection, centroid as in ``params.centroid``)."""
    from occlusion_cli.motion.law import object_extent

    centre, _, d_m = object_extent(ground_points(objects_world), params.centroid)
    return centre, d_m + params.d0_m, d_m


def what_if(
    steps: list[ReplayStep],
    params: AimingParams,
    mount: CameraMount,
    *,
    fov: FieldOfView | None = None,
    on_lost: str = "memory",
    voxel_m: float = 0.02,
) -> SimulationResult:
    """Re-simulate the closed loop around the recorded objects (accumulated in the world) from
    the recorded start pose, for as many steps as the recording, at its frame rate."""
    from occlusion_cli.motion.simulate import simulate

    if not steps:
        raise MotionError("the run has no frames")
    objects = accumulate_objects(steps, voxel_m)
    stamps = np.array([s.stamp_ns for s in steps], dtype=np.int64)
    return simulate(
        objects,
        steps[0].pose,
        params,
        mount=mount,
        n_steps=len(steps),
        rate_hz=recorded_rate_hz(stamps),
        fov=fov,
        on_lost=on_lost,
        start_stamp_ns=int(stamps[0]),
        keep_visible=False,
    )
