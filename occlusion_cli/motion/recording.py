"""Recordings of robot runs: reading them as :class:`RunFrame` for the replay, and writing one.

A **run** is a folder of PCD frames plus a poses table (:mod:`occlusion_cli.io.transforms`) and an
optional ``run.json`` of settings, or a recording — MCAP, ROS 1 bag, rosbag2 — (:class:`MCAPRun`:
clouds of one topic, point clouds or depth images, robot poses from tf, logged Twist commands,
settings in a metadata record or a JSON file beside it). :func:`open_run`
opens either; other formats plug in by returning any iterable of :class:`RunFrame`.
:func:`write_simulation_run` writes a :func:`~occlusion_cli.motion.simulate.simulate` result as
a folder run. What is computed on the frames is :mod:`occlusion_cli.motion.replay`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
from collections.abc import Callable, Generator, Iterator
from pathlib import Path

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import MotionError, OccludeError, PosesError, RecordingError
from occlusion_cli.io.transforms import PosesTable, planar_from_pose, read_poses
from occlusion_cli.motion.frames import CameraMount, camera_pose_in_robot, transform_points
from occlusion_cli.motion.law import AimingParams
from occlusion_cli.motion.simulate import ON_LOST, SimulationResult

log = logging.getLogger(__name__)


@dataclasses.dataclass
class RunFrame:
    """One recorded frame: its cloud, the robot pose and the logged commands (NaN if none)."""

    index: int
    name: str
    stamp_ns: int
    pose: np.ndarray
    v_logged: float
    omega_logged: float
    load: Callable[[], PointCloud]
    # Frame the loaded cloud's points are in, when the recording says so (MCAP: moved into the
    # robot frame through tf); None -> the ``points_frame`` the caller passes.
    points_frame: str | None = None


def _frame_files(folder: Path, n_rows: int) -> list[Path]:
    candidates = sorted(folder.glob("*.pcd")) or sorted((folder / "frames").glob("*.pcd"))
    if len(candidates) != n_rows:
        raise PosesError(
            folder / "poses.csv",
            f"no 'frame' column, and the {len(candidates)} PCD files found do not pair with its {n_rows} rows",
        )
    return candidates


def open_run(
    path: str | os.PathLike[str],
    poses_name: str = "poses.csv",
    *,
    topic: str | None = None,
    base_frame: str = "base_link",
    world_frame: str | None = None,
    tf_tolerance_ns: int = 0,
    use_tf_for_points: bool = True,
    rgbd: object = None,
) -> list[RunFrame] | MCAPRun:
    """The frames of a recording, in time order.

    ``path``: a folder holding ``poses_name`` and the PCD frames it names (``frame`` column,
    relative to the folder). Without a ``frame`` column the table's rows are paired in order
    with the sorted ``*.pcd`` files of the folder (or of its ``frames/`` subfolder); the counts
    must match. Or a recording (``.mcap``, ROS 1 ``.bag``, rosbag2 folder or ``.db3``): an
    :class:`MCAPRun` (the other keywords are its options; they do not apply to folders).
    """
    from occlusion_cli.io.frames import RECORDING_KINDS, input_kind
    from occlusion_cli.io.pcd import read_pcd

    folder = Path(path)
    if folder.exists() and input_kind(folder) in RECORDING_KINDS:
        return MCAPRun(folder, topic=topic, base_frame=base_frame, world_frame=world_frame,
                       tf_tolerance_ns=tf_tolerance_ns, use_tf_for_points=use_tf_for_points, rgbd=rgbd)
    if not folder.is_dir():
        raise MotionError(f"{folder}: not a run folder (expected PCD frames + {poses_name})")
    table = read_poses(folder / poses_name, require_frame=False)
    if table.frames:
        files = [folder / name for name in table.frames]
        for i, file in enumerate(files):
            if not file.is_file():
                raise PosesError(folder / poses_name, f"row for frame {table.frames[i]!r}: no such file {file}")
        named = {file.resolve() for file in files}
        unnamed = sorted(p.name for p in folder.glob("*.pcd") if p.resolve() not in named)
        if unnamed:  # the run is the table's rows; say which frames it leaves out
            log.warning("%s: %d .pcd file(s) of the folder have no row (%s%s) and are not replayed",
                        folder / poses_name, len(unnamed), ", ".join(unnamed[:3]), ", ..." if len(unnamed) > 3 else "")
    else:
        files = _frame_files(folder, len(table))
    nan = math.nan
    return [
        RunFrame(
            index=i,
            name=file.name,
            stamp_ns=int(table.stamps_ns[i]),
            pose=table.poses[i].copy(),
            v_logged=float(table.v[i]) if table.v is not None else nan,
            omega_logged=float(table.omega[i]) if table.omega is not None else nan,
            load=functools.partial(read_pcd, file),
        )
        for i, file in enumerate(files)
    ]


def write_simulation_run(
    result: SimulationResult, folder: str | os.PathLike[str], *, dtype: str = "float64", encoding: str = "binary"
) -> Path:
    """Write a closed-loop run as a replayable recording: one PCD per step (the points seen at
    that step, in the camera optical frame, with a ``cluster`` field of 0), ``poses.csv``
    with the logged commands, and ``run.json`` with the law parameters and the mount.

    ``dtype`` "float64" keeps the points exact, so a replay reproduces the commands to
    rounding; "float32" is what real cameras store. Returns the folder.
    """
    import json

    from occlusion_cli.io.atomic import atomic_write_text, make_output_dir
    from occlusion_cli.io.pcd import write_pcd
    from occlusion_cli.io.transforms import write_poses
    from occlusion_cli.motion.frames import world_to_camera

    out = make_output_dir(folder)
    names = []
    for rec in result.records:
        name = f"frame_{rec.step:06d}.pcd"
        optical = transform_points(world_to_camera(rec.pose, result.mount), rec.visible_world).astype(dtype)
        cloud = PointCloud(points=optical, fields={"cluster": np.zeros(len(optical), dtype=np.int32)},
                           stamp_ns=rec.stamp_ns, frame_id="camera_optical")
        write_pcd(out / name, cloud, encoding=encoding)
        names.append(name)
    commands = result.commands
    write_poses(out / "poses.csv", PosesTable(frames=names, stamps_ns=result.stamps_ns, poses=result.poses,
                                              v=commands[:, 0], omega=commands[:, 1]))
    meta = {"law": dataclasses.asdict(result.params), "mount": dataclasses.asdict(result.mount),
            "rate_hz": result.rate_hz, "on_lost": result.on_lost}
    atomic_write_text(out / "run.json", json.dumps(meta, indent=2))
    return out


def load_run_settings(folder: str | os.PathLike[str]) -> dict[str, object]:
    """Law parameters, mount and on_lost rule recorded in ``folder/run.json`` (keys ``law``,
    ``mount``, ``on_lost``; returned as ``params``, ``mount``, ``on_lost``), each present only
    if the file has it. No file -> {}. Unreadable or invalid values -> :class:`MotionError`
    naming the file."""
    return _settings_file(Path(folder) / "run.json")


def _settings_file(path: Path) -> dict[str, object]:
    import json

    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MotionError(f"{path}: cannot read run settings: {exc}") from None
    if not isinstance(meta, dict):
        raise MotionError(f"{path}: run settings must be a JSON object")
    return _settings_from_meta(meta, str(path))


def _settings_from_meta(meta: dict[str, object], where: str) -> dict[str, object]:
    out: dict[str, object] = {}
    try:
        if isinstance(meta.get("law"), dict):
            out["params"] = AimingParams(**meta["law"])  # type: ignore[arg-type]
        if isinstance(meta.get("mount"), dict):
            mount = dict(meta["mount"])  # type: ignore[call-overload]
            if "offset_m" in mount:
                mount["offset_m"] = tuple(float(v) for v in mount["offset_m"])
            out["mount"] = CameraMount(**mount)
    except (TypeError, ValueError, MotionError) as exc:  # MotionError: AimingParams' own checks
        raise MotionError(f"{where}: invalid law or mount settings: {exc}") from None
    on_lost = meta.get("on_lost")
    if on_lost is not None:  # null: a run that followed a path, no rule to replay
        if on_lost not in ON_LOST:
            raise MotionError(f"{where}: on_lost must be one of {ON_LOST}, got {on_lost!r}")
        out["on_lost"] = on_lost
    return out


# --------------------------------------------------------------------------------------------
# MCAP runs
# --------------------------------------------------------------------------------------------


def mount_from_transform(t_robot_optical: np.ndarray, tolerance: float = 1e-6) -> CameraMount | None:
    """The :class:`CameraMount` whose ``camera_pose_in_robot`` is ``t_robot_optical`` (4, 4),
    or None when the transform is not of that form (a rolled camera) within ``tolerance``."""
    from occlusion_cli.motion.frames import _LINK_FROM_OPTICAL

    t = np.asarray(t_robot_optical, dtype=np.float64)
    link = t[:3, :3] @ _LINK_FROM_OPTICAL.T  # the camera link's axes: x = viewing direction
    yaw = math.atan2(link[1, 0], link[0, 0])
    pitch = math.atan2(-link[2, 0], math.hypot(link[0, 0], link[1, 0]))
    mount = CameraMount(yaw_rad=yaw, height_m=float(t[2, 3]), pitch_rad=pitch,
                        offset_m=(float(t[0, 3]), float(t[1, 3])))
    if np.abs(camera_pose_in_robot(mount) - t).max() > tolerance:
        return None
    return mount


def _mcap_metadata(path: Path, name: str = "occlude") -> dict[str, str]:
    """The string map of metadata record ``name`` in the MCAP, {} when absent or unreadable
    (settings are optional: a damaged metadata index must not stop the replay)."""
    import struct

    from occlusion_cli.errors import OccludeError
    from occlusion_cli.io.mcap import McapContainer

    try:
        with McapContainer(path) as container:
            for record in container.iter_metadata():
                if record.name == name:
                    return dict(record.metadata)
    except (OccludeError, ValueError, struct.error, OSError):
        return {}
    return {}


def mcap_run_settings(path: str | os.PathLike[str]) -> dict[str, object]:
    """Law parameters, mount and on_lost rule of a recorded run (``params``, ``mount``,
    ``on_lost``, each present only when recorded).

    Looked for, in order: the MCAP metadata record ``occlude`` (keys ``law``, ``mount``, JSON
    objects; ``on_lost``, a string); else a JSON file with the recording's stem beside it
    (``run.mcap`` or ``run.bag`` or the rosbag2 folder ``run/`` -> ``run.json``, which
    ``occlude simulate`` writes with the same run). The mount of the tf tree is
    :attr:`MCAPRun.mount`, not this.
    """
    import json

    from occlusion_cli.io.frames import input_kind

    path = Path(path)
    meta = _mcap_metadata(path) if path.is_file() and input_kind(path) == "mcap" else {}
    parsed: dict[str, object] = {}
    for key in ("law", "mount"):
        if key in meta:
            try:
                parsed[key] = json.loads(meta[key])
            except json.JSONDecodeError as exc:
                raise MotionError(f"{path}: metadata 'occlude' key {key!r} is not JSON: {exc}") from None
    if "on_lost" in meta:
        parsed["on_lost"] = meta["on_lost"]
    if parsed:
        return _settings_from_meta(parsed, f"{path} (metadata 'occlude')")
    return _settings_file(path.with_suffix(".json"))


def _constant(cloud: PointCloud) -> Callable[[], PointCloud]:
    return lambda: cloud


class MCAPRun:
    """The frames of a recording (MCAP, ROS 1 bag, rosbag2), as :class:`RunFrame`, streamed
    (one cloud in memory).

    - **Clouds**: the one point-cloud topic of the file (else its one depth image topic), or
      ``topic``; ``rgbd`` (:class:`~occlusion_cli.io.rgbd.RgbdOptions`) for depth images.
    - **Robot pose** of a frame: T_world<-base_frame from the tf tree (``/tf``, ``/tf_static``
      and odometry) at the cloud's stamp, interpolated between samples, reduced to (x, y, yaw);
      ``world_frame`` defaults to the root of ``base_frame``'s tree. A frame whose pose does
      not resolve (a cloud before the first or after the last odometry sample, beyond
      ``tf_tolerance_ns``) is skipped and counted in :attr:`skipped_no_pose`.
    - **Points**: when the tf chain base_frame <- cloud frame resolves (and
      ``use_tf_for_points``), the cloud is moved into the robot frame with it, whatever frame
      it was recorded in (``points_frame`` "robot"); otherwise it is left as recorded and the
      caller's ``points_frame`` and mount apply.
    - **Logged command** of frame k: the *last* ``geometry_msgs/Twist`` (log time) or
      ``TwistStamped`` (header stamp) with stamp in [t_k, t_k+1), t_k+1 the next cloud's stamp
      (for the last frame t_k plus the previous frame interval): the command computed from
      frame k is published after the frame was taken and before the next one. The simulator
      publishes it at exactly t_k; a real robot's controller publishes it after its processing
      delay, and when it re-publishes at a higher rate the last one before the next frame is
      still frame k's command (as long as the delay is below one frame interval). No command in
      the window -> NaN (not compared).

    :attr:`mount` is the camera mount read from the tf tree (base_frame <- cloud frame at the
    first cloud), or None (no such chain, or a rolled camera); :attr:`cloud_frame` the first
    cloud's frame_id. Errors (no point-cloud topic, several without ``topic``, no poses)
    are :class:`~occlusion_cli.errors.MCAPError` (``BagError`` for bags) naming the file.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        topic: str | None = None,
        base_frame: str = "base_link",
        world_frame: str | None = None,
        tf_tolerance_ns: int = 0,
        use_tf_for_points: bool = True,
        rgbd: object = None,
    ) -> None:
        from occlusion_cli.io.frames import input_kind, open_frames
        from occlusion_cli.io.recording import error_type_of

        self.path = Path(path)
        self.kind = input_kind(self.path)
        self.rgbd = rgbd
        self._error = error_type_of(self.kind)
        self.base_frame = base_frame.lstrip("/")
        self.tf_tolerance_ns = int(tf_tolerance_ns)
        self.use_tf_for_points = use_tf_for_points
        self.skipped_no_pose = 0
        self.mount: CameraMount | None = None
        self.cloud_frame = ""
        try:
            with open_frames(self.path, topic=topic, rgbd=rgbd) as source:
                self.topic = source.topic
                reader = source.reader
                assert reader is not None
                reader.load_poses()
                self._tf = reader.transforms
                self._commands = reader.commands
                pose_problems = list(reader.pose_problems)
        except RecordingError as exc:
            if isinstance(exc, self._error):
                raise
            raise self._error(self.path, getattr(exc, "problem", str(exc))) from None  # several topics
        except OccludeError as exc:  # io.frames says InputError for topic problems
            raise self._error(self.path, getattr(exc, "problem", str(exc))) from None
        frames = self._tf.frames()
        if self.base_frame not in frames:
            if pose_problems:  # the file is damaged: say so rather than blame --base-frame
                raise self._error(self.path, f"no robot poses: the pose data is damaged "
                                           f"({pose_problems[0].reason}); frames read: {', '.join(sorted(frames)) or 'none'}")
            known = ", ".join(sorted(frames)) or "none"
            raise self._error(self.path, f"no robot poses: the tf tree has no frame {self.base_frame!r} "
                                       f"(frames: {known}); choose one with --base-frame")
        self.world_frame = (world_frame or self._tf.root(self.base_frame)).lstrip("/")
        if self.world_frame == self.base_frame:
            raise self._error(self.path, f"no robot poses: {self.base_frame!r} has no parent in the tf tree")
        if self.world_frame not in frames:
            raise self._error(self.path, f"no frame {self.world_frame!r} in the tf tree (frames: {', '.join(sorted(frames))})")
        # The first cloud says the topic (files without a summary) and the camera frame.
        clouds = self._clouds()
        first = next(clouds, None)
        clouds.close()  # closes the reader
        if first is None:
            raise self._error(self.path, f"no point clouds on {self.topic or 'any topic'}")
        self.cloud_frame = first[1].frame_id.lstrip("/")
        t = self._tf.lookup(self.base_frame, self.cloud_frame, int(first[1].stamp_ns), self.tf_tolerance_ns) \
            if self.cloud_frame else None
        if t is not None:
            self.mount = mount_from_transform(t)

    def _pose(self, stamp_ns: int) -> np.ndarray | None:
        t = self._tf.lookup(self.world_frame, self.base_frame, stamp_ns, self.tf_tolerance_ns)
        if t is None:
            return None
        return np.array(planar_from_pose(t))

    def _command(self, start_ns: int, end_ns: int) -> tuple[float, float]:
        import bisect

        stamps = self._commands.stamps_ns
        lo = bisect.bisect_left(stamps, start_ns)
        hi = bisect.bisect_left(stamps, end_ns)
        if hi <= lo:
            return math.nan, math.nan
        return self._commands.v[hi - 1], self._commands.omega[hi - 1]

    def _clouds(self) -> Generator[tuple[str, PointCloud], None, None]:
        from occlusion_cli.io.recording import open_cloud_reader

        with open_cloud_reader(self.path, self.kind, topic=self.topic, read_poses=False, rgbd=self.rgbd) as reader:
            for msg in reader.messages():
                if self.topic is None:  # a file without a summary: the topic shows while reading
                    self.topic = msg.topic
                elif msg.topic != self.topic:
                    raise self._error(self.path, f"has point clouds on {self.topic} and {msg.topic}; choose one with --topic")
                yield f"{msg.topic}#{msg.index}", msg.cloud

    def __iter__(self) -> Iterator[RunFrame]:
        self.skipped_no_pose = 0
        pending: tuple[str, PointCloud] | None = None
        previous_stamp: int | None = None
        index = 0

        def emit(name: str, cloud: PointCloud, next_stamp: int | None) -> RunFrame | None:
            nonlocal previous_stamp, index
            stamp = int(cloud.stamp_ns)
            end = next_stamp if next_stamp is not None and next_stamp > stamp else (
                stamp + (stamp - previous_stamp if previous_stamp is not None and stamp > previous_stamp else 10**9))
            previous_stamp = stamp
            pose = self._pose(stamp)
            if pose is None:
                self.skipped_no_pose += 1
                return None
            points_frame = None
            if self.use_tf_for_points and cloud.frame_id:
                t = self._tf.lookup(self.base_frame, cloud.frame_id, stamp, self.tf_tolerance_ns)
                if t is not None:
                    cloud = cloud.replace(points=transform_points(t, cloud.points), frame_id=self.base_frame)
                    points_frame = "robot"
            v, omega = self._command(stamp, end)
            frame = RunFrame(index=index, name=name, stamp_ns=stamp, pose=pose, v_logged=v, omega_logged=omega,
                             load=_constant(cloud), points_frame=points_frame)
            index += 1
            return frame

        for item in self._clouds():
            if pending is not None:
                frame = emit(*pending, int(item[1].stamp_ns))
                if frame is not None:
                    yield frame
            pending = item
        if pending is not None:
            frame = emit(*pending, None)
            if frame is not None:
                yield frame
        if self.skipped_no_pose:
            log.warning("%s: %d frame(s) without a robot pose at their stamp were skipped", self.path, self.skipped_no_pose)
        if index == 0:
            what = "no point clouds" if self.skipped_no_pose == 0 else (
                f"no cloud has a robot pose ({self.world_frame} <- {self.base_frame}) at its stamp")
            raise self._error(self.path, f"{what} on {self.topic or 'any topic'}")


def recorded_rate_hz(stamps_ns: np.ndarray, default_hz: float = 30.0) -> float:
    """The frame rate of a recording: 1 / median stamp interval (``default_hz`` for one frame)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if len(stamps) < 2:
        return default_hz
    return 1e9 / float(np.median(np.diff(stamps)))
