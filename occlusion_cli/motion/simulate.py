"""Closed loop: a unicycle robot driven by the aiming-point law at the sensor rate.

Each step k (time t_k = k / rate_hz) of :func:`closed_loop`:

1. the robot is at pose_k = (x, y, yaw) in the world;
2. a ``perceive`` callback says which object points the camera sees from there. For
   :func:`simulate`: all of them, or with a :class:`FieldOfView` only those the camera
   (placed with :func:`camera_pose_in_world`) sees, optionally jittered by Gaussian noise
   (``point_noise_m``, as segmentation noise); for the simulator (:mod:`occlusion_cli.sim.run`)
   the labelled points of a rendered frame;
3. the law (through :class:`AimingController`, with the ``on_lost`` rule below) turns them, in
   the robot frame, into V_k, omega_k;
4. the unicycle integrates V_k, omega_k exactly (along an arc) for dt = 1 / rate_hz.

Record k holds pose_k and the command computed from what was seen at pose_k, so replaying the
recorded frame k with pose_k must give the same command (the replay test relies on it).

When nothing is visible, ``on_lost`` decides:

- ``"memory"`` (default): the law runs on the last object points that were seen, remembered in
  the world frame (what a robot with odometry can do). Needed because the paper's sideways
  camera loses the objects whenever the robot heads for the tangent point from farther than
  about r / sin(90 - h_fov / 2) = 1.14 r: the objects are then ahead-left, outside the view.
- ``"hold"``: keep the last command (continue the current arc).
- ``"stop"``: V = omega = 0.

Before anything has been seen there is nothing to remember or hold: V = omega = 0.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import MotionError
from occlusion_cli.motion.frames import (
    CameraMount,
    robot_pose_matrix,
    robot_xy_to_world,
    transform_points,
    world_to_robot,
)
from occlusion_cli.motion.law import AimingParams, AimingResult, aiming_point
from occlusion_cli.motion.visibility import FieldOfView

ON_LOST = ("memory", "hold", "stop")
_NAN2 = np.full(2, np.nan)
_NAN2.flags.writeable = False


@dataclasses.dataclass(frozen=True)
class Decision:
    """What one frame's object points made the robot do (world frame, metres, m/s, rad/s).

    - ``v``, ``omega``: the command.
    - ``status``: ``"ok"`` (the frame had object points); ``"memory"`` (none, the law ran on
      the remembered ones); ``"lost"`` (nothing to run the law on: the on_lost rule, or
      V = omega = 0 before anything was seen).
    - ``law``: the law's :class:`AimingResult` (robot frame), None when lost.
    - ``aim_world``, ``centroid_world``: (2,) A and C in the world, NaN when lost.
    - ``seen_world``: (M, 3) the frame's own object points in the world (M = 0 when none).
    """

    v: float
    omega: float
    status: str
    law: AimingResult | None
    aim_world: np.ndarray
    centroid_world: np.ndarray
    seen_world: np.ndarray


class AimingController:
    """The law and the ``on_lost`` rule applied frame after frame, as a robot runs them.

    It remembers the last object points seen (world frame, through the robot pose: what
    odometry gives) and the last command. The closed loop, the simulator's runs and the
    replay of recordings all decide through this one class, so a recorded run replays with
    exactly the rule that drove it.
    """

    def __init__(self, params: AimingParams | None = None, on_lost: str = "memory") -> None:
        if on_lost not in ON_LOST:
            raise MotionError(f"on_lost must be one of {ON_LOST}, got {on_lost!r}")
        self.params = params or AimingParams()
        self.on_lost = on_lost
        self._memory_world = np.empty((0, 3))
        self._last = (0.0, 0.0)

    def decide(self, points_robot: np.ndarray, pose: np.ndarray) -> Decision:
        """The command for one frame: ``points_robot`` (M, 3) finite object points in the
        robot frame (M may be 0), ``pose`` (3,) the robot's (x_m, y_m, yaw_rad)."""
        pts = np.asarray(points_robot, dtype=np.float64).reshape(-1, 3)
        seen_world = transform_points(robot_pose_matrix(pose), pts)
        status, feed = "ok", pts
        if len(pts):
            self._memory_world = seen_world
        elif self.on_lost == "memory":
            status, feed = "memory", transform_points(world_to_robot(pose), self._memory_world)
        law: AimingResult | None = None
        if len(feed):
            law = aiming_point(feed, self.params)
            command = (float(law.v), float(law.omega))
            aim_w = robot_xy_to_world(law.aim, pose)[0]
            cen_w = robot_xy_to_world(law.centroid, pose)[0]
        else:
            command = self._last if self.on_lost == "hold" else (0.0, 0.0)
            aim_w = cen_w = _NAN2
            status = "lost"
        self._last = command
        return Decision(command[0], command[1], status, law, aim_w, cen_w, seen_world)


@dataclasses.dataclass
class StepRecord:
    """One step of a closed-loop run (world frame, metres, radians, m/s, rad/s).

    - ``pose``: (3,) robot pose (x, y, yaw) when the frame was taken.
    - ``v``, ``omega``: command applied from this step to the next.
    - ``aim_world``, ``centroid_world``: (2,) A and C in the world, NaN when nothing was seen.
    - ``law``: the full :class:`AimingResult` (robot frame), None when nothing was seen.
    - ``visible_world``: (M, 3) object points seen at this step (after noise), world frame;
      empty on a ``memory`` step (the remembered points fed the law) or with keep_visible off.
    - ``status``: ``"ok"``; ``"memory"`` (nothing visible, the law ran on remembered points);
      ``"lost"`` (nothing visible, the hold / stop rule gave the command).
    """

    step: int
    stamp_ns: int
    pose: np.ndarray
    v: float
    omega: float
    aim_world: np.ndarray
    centroid_world: np.ndarray
    law: AimingResult | None
    visible_world: np.ndarray
    status: str


@dataclasses.dataclass
class SimulationResult:
    """A closed-loop run: its records plus the settings that made it."""

    records: list[StepRecord]
    params: AimingParams
    mount: CameraMount
    rate_hz: float
    objects_world: np.ndarray
    on_lost: str = "memory"

    @property
    def poses(self) -> np.ndarray:
        """(T, 3) robot poses."""
        return np.array([r.pose for r in self.records]).reshape(-1, 3)

    @property
    def stamps_ns(self) -> np.ndarray:
        """(T,) int64 stamps."""
        return np.array([r.stamp_ns for r in self.records], dtype=np.int64)

    @property
    def commands(self) -> np.ndarray:
        """(T, 2) applied (V m/s, omega rad/s)."""
        return np.array([(r.v, r.omega) for r in self.records]).reshape(-1, 2)

    @property
    def aims_world(self) -> np.ndarray:
        """(T, 2) aiming points in the world (NaN rows where nothing was seen)."""
        return np.array([r.aim_world for r in self.records]).reshape(-1, 2)


def unicycle_step(pose: np.ndarray, v_mps: float, omega_rps: float, dt_s: float) -> np.ndarray:
    """Integrate a unicycle exactly for ``dt_s`` at constant (v, omega); pose (3,) -> (3,)."""
    x, y, yaw = (float(p) for p in pose)
    turn = omega_rps * dt_s
    if abs(turn) < 1e-9:
        # Straight line (second-order term keeps it smooth as omega -> 0).
        mid = yaw + turn / 2
        return np.array([x + v_mps * dt_s * math.cos(mid), y + v_mps * dt_s * math.sin(mid), yaw + turn])
    radius = v_mps / omega_rps
    return np.array(
        [
            x + radius * (math.sin(yaw + turn) - math.sin(yaw)),
            y - radius * (math.cos(yaw + turn) - math.cos(yaw)),
            yaw + turn,
        ]
    )


def object_points(objects: np.ndarray | PointCloud | Sequence, spacing_m: float = 0.02) -> np.ndarray:
    """Object geometry in the world frame as points, shape (N, 3), float64.

    Accepts a :class:`PointCloud` (its finite points), an array of points (N, 2) or (N, 3)
    (2-D points get z = 0), or segments of shape (S, 2, 2) / (S, 2, 3) (each sampled every
    ``spacing_m`` metres, endpoints included).
    """
    if isinstance(objects, PointCloud):
        pts = objects.points[objects.finite_mask()].astype(np.float64)
    else:
        arr = np.asarray(objects, dtype=np.float64)
        if arr.ndim == 3 and arr.shape[1] == 2 and arr.shape[2] in (2, 3):
            if spacing_m <= 0:
                raise MotionError(f"segment spacing must be > 0 m, got {spacing_m}")
            parts = []
            for a, b in arr:
                n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / spacing_m)) + 1)
                parts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
            arr = np.concatenate(parts)
        if arr.ndim != 2 or arr.shape[1] not in (2, 3):
            raise MotionError(
                f"objects must be points (N, 2)/(N, 3), segments (S, 2, 2)/(S, 2, 3) or a PointCloud, got shape {arr.shape}"
            )
        if arr.shape[1] == 2:
            arr = np.column_stack((arr, np.zeros(len(arr))))
        pts = arr
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise MotionError("objects must be a non-empty set of finite points")
    return pts


T = TypeVar("T")


@dataclasses.dataclass
class LoopStep(Generic[T]):
    """One step of :func:`closed_loop`: the pose (3,) at which the camera looked, the
    decision made from what it saw, and the caller's ``observation`` of that step."""

    step: int
    stamp_ns: int
    pose: np.ndarray
    decision: Decision
    observation: T


def closed_loop(
    perceive: Callable[[int, int, np.ndarray], tuple[np.ndarray, T]],
    start_pose: Sequence[float] | np.ndarray,
    params: AimingParams | None = None,
    *,
    n_steps: int,
    rate_hz: float,
    on_lost: str = "memory",
    start_stamp_ns: int = 0,
) -> list[LoopStep[T]]:
    """Drive the unicycle with the law for ``n_steps`` steps at ``rate_hz``.

    Each step k (stamp ``start_stamp_ns + k / rate_hz`` in ns) calls
    ``perceive(k, stamp_ns, pose)``, which says what the camera sees from ``pose`` (3,):
    the object points (M, 3) in the robot frame, and an observation handed back in the step
    (a rendered frame, the points in the world, ...). An :class:`AimingController` turns the
    points into the command, which the unicycle integrates for 1 / rate_hz.
    """
    controller = AimingController(params, on_lost)
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise MotionError(f"rate_hz must be > 0, got {rate_hz}")
    if n_steps < 1:
        raise MotionError(f"n_steps must be >= 1, got {n_steps}")
    pose = np.asarray(start_pose, dtype=np.float64).reshape(3).copy()
    if not np.all(np.isfinite(pose)):
        raise MotionError(f"start pose must be finite, got {pose}")
    dt = 1.0 / rate_hz
    steps: list[LoopStep[T]] = []
    for k in range(n_steps):
        stamp = start_stamp_ns + int(round(k * 1e9 / rate_hz))
        points_robot, observation = perceive(k, stamp, pose.copy())
        decision = controller.decide(points_robot, pose)
        steps.append(LoopStep(k, stamp, pose.copy(), decision, observation))
        pose = unicycle_step(pose, decision.v, decision.omega, dt)
        pose[2] = math.atan2(math.sin(pose[2]), math.cos(pose[2]))
    return steps


def simulate(
    objects: np.ndarray | PointCloud | Sequence,
    start_pose: tuple[float, float, float] | np.ndarray,
    params: AimingParams | None = None,
    *,
    mount: CameraMount | None = None,
    n_steps: int = 900,
    rate_hz: float = 30.0,
    fov: FieldOfView | None = None,
    on_lost: str = "memory",
    point_noise_m: float = 0.0,
    seed: int | None = 0,
    start_stamp_ns: int = 0,
    keep_visible: bool = True,
) -> SimulationResult:
    """Run the closed loop for ``n_steps`` steps at ``rate_hz`` (default 30 s at 30 Hz).

    ``objects``: see :func:`object_points` (world frame). ``fov``: None = the law sees every
    object point; a :class:`FieldOfView` = only what the camera on ``mount`` sees.
    ``point_noise_m``: std of Gaussian noise added to each perceived point (x, y, z), seeded by
    ``seed``. ``keep_visible=False`` drops the per-step point arrays to save memory.
    """
    params = params or AimingParams()
    mount = mount or CameraMount()
    pts_world = object_points(objects)
    rng = np.random.default_rng(seed)
    empty = np.empty((0, 3))

    def perceive(step: int, stamp_ns: int, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seen = pts_world if fov is None else pts_world[fov.mask_world(pts_world, pose, mount)]
        if point_noise_m > 0 and len(seen):
            seen = seen + rng.normal(0.0, point_noise_m, seen.shape)
        return transform_points(world_to_robot(pose), seen), seen if keep_visible else empty

    loop = closed_loop(perceive, start_pose, params, n_steps=n_steps, rate_hz=rate_hz, on_lost=on_lost,
                       start_stamp_ns=start_stamp_ns)
    records = [
        StepRecord(
            step=s.step,
            stamp_ns=s.stamp_ns,
            pose=s.pose,
            v=s.decision.v,
            omega=s.decision.omega,
            aim_world=s.decision.aim_world,
            centroid_world=s.decision.centroid_world,
            law=s.decision.law,
            visible_world=s.observation,
            status=s.decision.status,
        )
        for s in loop
    ]
    return SimulationResult(
        records=records, params=params, mount=mount, rate_hz=rate_hz, objects_world=pts_world, on_lost=on_lost
    )
