"""Simulated robot runs around a cluster, and isolated training views of single objects.

A **run**: the robot starts at a pose and, each step, the simulated Xtion (on a
:class:`~occlusion_cli.motion.frames.CameraMount`) renders a frame; a *perception* function
says which points of that frame are objects; those points are moved into the robot frame and
fed to the aiming-point law of :mod:`occlusion_cli.motion.law`; the commanded (V, omega) drives
the unicycle for one step. The loop is :func:`occlusion_cli.motion.simulate.closed_loop`, with
the rendered frame as what the camera sees.

Perception (``perception=``, a function cloud -> (N,) int32 object cluster per point, -1 =
none): by default :func:`segmentation_perception`, the segmentation a user runs
(:func:`occlusion_cli.segment.segment_cloud` with the given or default
:class:`~occlusion_cli.segment.params.SegmentParams`: range crop, support plane removed,
objects clustered), so the robot steers by what it perceives and ground truth stays out of the
loop (it is written beside the frames, for scoring only). :func:`truth_perception` (the
ground-truth labels, as a perfect segmentation would give) is kept for comparison. The
perceived clusters are stored with each frame as its ``cluster`` field, so replaying frame k's
stored cloud (float32, optical frame; ``replay-trajectory`` selects the ``cluster`` field) with
the mount reproduces the command: record k holds the pose at which frame k was taken and the
command computed from frame k, exactly as ``motion.simulate`` records. A run can also follow a
given path of poses instead (no perception is needed then: nothing steers).

On disk (``write_run``)::

    OUT/frame_000000.pcd          organized cloud, optical frame, rgb + label + class_id
                                  (+ cluster: what the robot perceived, closed loop only)
    OUT/poses.csv                 per-step frame name, robot pose, commands, camera pose
    OUT/ground_truth.csv          per frame and object in view: visible / alone pixels
    OUT/instances.csv             the scene's objects (ids, class, pose, size)
    OUT/run.json                  sensor, mount, law parameters, class table, summary

**Training views** (``write_training_views``): each instance alone on the floor, seen from many
azimuths, distances and heights; every file holds one segment (the object's points only, the
floor removed with the ground-truth labels) in the classifier's layout
``OUT/<class>/<instance>/view_NNN.pcd``, and ``OUT/views.csv`` the camera pose of every view
(world <- camera optical frame, the floor at world z = 0), so that a view's heights above the
floor can be known.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError
from occlusion_cli.io.atomic import atomic_write_text, make_output_dir
from occlusion_cli.io.text import csv_text, to_json
from occlusion_cli.motion.frames import (
    CameraMount,
    camera_pose_in_robot,
    camera_pose_in_world,
    transform_points,
)
from occlusion_cli.motion.law import AimingParams
from occlusion_cli.motion.simulate import closed_loop
from occlusion_cli.segment.params import SegmentParams
from occlusion_cli.sim.objects import ObjectInstance
from occlusion_cli.sim.scene import Floor, PlacedObject, Scene, yaw_pose
from occlusion_cli.sim.sensor import SensorFrame, XtionSensor, look_at

# poses.csv: the columns of occlusion_cli.io.transforms (frame, stamp_ns, x/y/yaw, v/omega in their
# unit-suffixed spellings), the camera's full world pose (tx..qw, the columns io.frames reads as
# world <- cloud frame), then what the law saw and computed.
POSES_COLUMNS = ("frame", "step", "stamp_ns", "x_m", "y_m", "yaw_rad", "v_mps", "omega_rps",
                 "tx", "ty", "tz", "qx", "qy", "qz", "qw",
                 "object_points", "status", "aim_x_m", "aim_y_m", "centroid_x_m", "centroid_y_m")
# views.csv of training views: the view's file (relative to the dataset) and its camera pose
VIEWS_COLUMNS = ("view", "class_name", "instance_name", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
GROUND_TRUTH_COLUMNS = ("frame", "stamp_ns", "instance_id", "class_id", "class_name",
                        "visible_pixels", "alone_pixels", "visible_fraction", "valid_points")


def frame_rng(seed: int, step: int, stream: int = 0) -> np.random.Generator:
    """The generator for frame ``step`` of a dataset made with ``seed`` (independent streams,
    so that a frame's noise does not depend on how many frames came before)."""
    return np.random.default_rng([int(seed), int(stream), int(step)])


@dataclasses.dataclass
class RunStep:
    """One step: pose (3,) (x_m, y_m, yaw_rad) at which the frame was taken, the command
    computed from it (m/s, rad/s), the frame, and the law's aim / centroid in the world (NaN
    when nothing was seen)."""

    step: int
    stamp_ns: int
    pose: np.ndarray
    v_mps: float
    omega_rps: float
    frame: SensorFrame
    object_points: int
    status: str
    aim_world: np.ndarray
    centroid_world: np.ndarray


@dataclasses.dataclass
class RunResult:
    """A simulated run; ``params``, ``on_lost`` and ``perception`` are None when it followed a
    given path. ``perception``: the name of what steered it (``segmentation``, ``truth``, or a
    custom function's name); ``segment_params``: the segmentation's, None for the defaults."""

    scene: Scene
    sensor: XtionSensor
    mount: CameraMount
    params: AimingParams | None
    rate_hz: float
    steps: list[RunStep]
    on_lost: str | None = None
    perception: str | None = None
    segment_params: SegmentParams | None = None


def start_pose_facing(scene: Scene, distance_m: float, bearing_deg: float, mount: CameraMount) -> np.ndarray:
    """A robot pose (3,) at ``distance_m`` from the cluster centre, at ``bearing_deg`` (world,
    from the centre), turned so that the mounted camera looks at the centre."""
    c = scene.center_xy
    phi = math.radians(bearing_deg)
    x, y = c[0] + distance_m * math.cos(phi), c[1] + distance_m * math.sin(phi)
    yaw = phi + math.pi - mount.yaw_rad  # camera heading = yaw + mount yaw = direction to C
    return np.array([x, y, math.atan2(math.sin(yaw), math.cos(yaw))])


PERCEPTIONS = ("segmentation", "truth")
Perception = Callable[[PointCloud], np.ndarray]


def truth_perception(cloud: PointCloud) -> np.ndarray:
    """The simulator's ground truth as perception: (N,) int32 cluster = instance id - 1 on
    labelled points, -1 elsewhere (a perfect segmentation; for comparison only)."""
    label = cloud.field("label").astype(np.int64)
    return np.where(label > 0, label - 1, -1).astype(np.int32)


def segmentation_perception(params: SegmentParams | None = None) -> Perception:
    """The user's segmentation as perception: :func:`occlusion_cli.segment.segment_cloud` with
    ``params`` (default :class:`~occlusion_cli.segment.params.SegmentParams()`, so the default
    method of ``occlude segment``), returning its (N,) int32 cluster labels."""
    from occlusion_cli.segment import segment_cloud

    def perceive(cloud: PointCloud) -> np.ndarray:
        return segment_cloud(cloud, params).labels.astype(np.int32)

    return perceive


def make_perception(name: str, params: SegmentParams | None = None) -> Perception:
    """The perception called ``name`` (one of :data:`PERCEPTIONS`)."""
    if name == "segmentation":
        return segmentation_perception(params)
    if name == "truth":
        return truth_perception
    raise ConfigError(f"perception must be one of {', '.join(PERCEPTIONS)}, got {name!r}")


def object_points_robot(cloud: PointCloud, mount: CameraMount, clusters: np.ndarray | None = None) -> np.ndarray:
    """The perceived object points of a frame (``clusters`` >= 0; default the cloud's
    ``cluster`` field, else its ground-truth ``label`` > 0), (M, 3) in the robot frame, from the
    stored float32 optical-frame points, so that a replay from files computes the same thing."""
    if clusters is None:
        clusters = cloud.fields["cluster"] if "cluster" in cloud.fields else cloud.fields["label"].astype(np.int64) - 1
    keep = (np.asarray(clusters) >= 0) & cloud.finite_mask()
    return transform_points(camera_pose_in_robot(mount), cloud.points[keep])


def simulate_run(
    scene: Scene,
    sensor: XtionSensor,
    start_pose: Sequence[float] | np.ndarray,
    *,
    seed: int,
    n_steps: int = 100,
    rate_hz: float = 5.0,
    mount: CameraMount | None = None,
    params: AimingParams | None = None,
    path: np.ndarray | None = None,
    start_stamp_ns: int = 0,
    on_lost: str = "memory",
    perception: Perception | str = "segmentation",
    segment_params: SegmentParams | None = None,
) -> RunResult:
    """Drive the robot for ``n_steps`` frames at ``rate_hz``.

    Closed loop (``path`` None): :func:`occlusion_cli.motion.simulate.closed_loop` with the
    law of ``params`` fed by each frame's perceived object points (``perception``: a function
    cloud -> (N,) cluster labels, or the name of one of :data:`PERCEPTIONS`, ``segmentation``
    with ``segment_params`` by default; see the module doc); when a frame shows no object,
    ``on_lost`` decides (default ``"memory"``: the law runs on the last points seen,
    remembered in the world frame through odometry, status ``memory``); before anything was
    seen the robot stands still (status ``lost``). With ``path`` (T, 3) of poses the robot
    follows it (commands recorded as the velocities between successive poses).
    """
    mount = mount or CameraMount()
    if not (rate_hz > 0 and math.isfinite(rate_hz)) or n_steps < 1:
        raise ConfigError("a run needs rate_hz > 0 and n_steps >= 1")

    name = perception if isinstance(perception, str) else getattr(perception, "__name__", "custom")
    perceive_clusters = make_perception(perception, segment_params) if isinstance(perception, str) else perception

    def render(step: int, stamp_ns: int, pose: np.ndarray) -> SensorFrame:
        return sensor.render(scene, camera_pose_in_world(pose, mount), frame_rng(seed, step), stamp_ns=stamp_ns)

    def perceive(step: int, stamp_ns: int, pose: np.ndarray) -> tuple[np.ndarray, SensorFrame]:
        frame = render(step, stamp_ns, pose)
        clusters = np.asarray(perceive_clusters(frame.cloud), dtype=np.int32)
        frame.cloud = frame.cloud.with_fields(cluster=clusters)
        return object_points_robot(frame.cloud, mount, clusters), frame

    if path is None:
        params = params or AimingParams()
        loop = closed_loop(perceive, start_pose, params, n_steps=n_steps, rate_hz=rate_hz, on_lost=on_lost,
                           start_stamp_ns=start_stamp_ns)
        steps = [RunStep(s.step, s.stamp_ns, s.pose, s.decision.v, s.decision.omega, s.observation,
                         len(s.decision.seen_world), s.decision.status, s.decision.aim_world,
                         s.decision.centroid_world) for s in loop]
        return RunResult(scene, sensor, mount, params, rate_hz, steps, on_lost, name,
                         segment_params if name == "segmentation" else None)
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 1 or not np.all(np.isfinite(path)):
        raise ConfigError("path must be finite poses of shape (T, 3): x_m, y_m, yaw_rad")
    dt = 1.0 / rate_hz
    nan2 = np.full(2, np.nan)
    steps = []
    for k, pose in enumerate(path):
        stamp = start_stamp_ns + int(round(k * 1e9 / rate_hz))
        frame = render(k, stamp, pose)
        if k + 1 < len(path):
            nxt = path[k + 1]
            v = float(np.hypot(*(nxt[:2] - pose[:2]))) / dt
            omega = math.atan2(math.sin(nxt[2] - pose[2]), math.cos(nxt[2] - pose[2])) / dt
        else:
            v = omega = 0.0
        labelled = int(np.count_nonzero((frame.cloud.fields["label"] > 0) & frame.cloud.finite_mask()))
        steps.append(RunStep(k, stamp, pose.copy(), v, omega, frame, labelled, "path", nan2, nan2))
    return RunResult(scene, sensor, mount, None, rate_hz, steps, None)


# --- tables and files -------------------------------------------------------------------




def ground_truth_rows(steps: Sequence[RunStep], scene: Scene) -> list[list[Any]]:
    """Per frame and object in view (alone_pixels > 0): the rows of ground_truth.csv."""
    rows = []
    for s in steps:
        labels = s.frame.cloud.fields["label"]
        valid_counts = np.bincount(labels.astype(np.int64), minlength=len(scene.objects) + 1)
        for obj in scene.objects:
            alone = s.frame.alone_pixels.get(obj.instance_id, 0)
            if alone == 0:
                continue
            visible = s.frame.visible_pixels.get(obj.instance_id, 0)
            rows.append([s.step, s.stamp_ns, obj.instance_id, obj.class_id, obj.obj.class_name,
                         visible, alone, visible / alone, int(valid_counts[obj.instance_id])])
    return rows


def instance_rows(scene: Scene) -> tuple[list[str], list[list[Any]]]:
    table = scene.instance_table()
    columns = list(table[0]) if table else ["instance_id", "class_id", "class_name", "instance_name"]
    return columns, [[row[c] for c in columns] for row in table]


def visibility_summary(rows: Sequence[Sequence[Any]]) -> dict[str, Any]:
    """Distribution of visible fractions over (frame, object) pairs of ground-truth rows."""
    frac = np.array([r[7] for r in rows], dtype=np.float64)
    if len(frac) == 0:
        return {"pairs": 0}
    q = np.quantile(frac, [0.1, 0.25, 0.5, 0.75, 0.9])
    return {
        "pairs": len(frac),
        "mean": float(frac.mean()),
        "p10": float(q[0]), "p25": float(q[1]), "median": float(q[2]), "p75": float(q[3]), "p90": float(q[4]),
        "fully_visible": float(np.mean(frac >= 0.99)),
        "below_half": float(np.mean(frac < 0.5)),
        "histogram_edges": [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
        "histogram": np.histogram(frac, bins=np.linspace(0, 1, 11))[0].tolist(),
    }




def write_run(result: RunResult, out_dir: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write a run as PCD frames + poses.csv + ground_truth.csv + instances.csv + run.json.

    Returns the summary that run.json holds (frames, classes, visibility distribution).
    """
    from occlusion_cli.io.pcd import pose_to_viewpoint, write_pcd

    out = make_output_dir(out_dir)
    pose_rows = []
    for s in result.steps:
        name = f"frame_{s.step:06d}.pcd"
        write_pcd(out / name, s.frame.cloud)
        assert s.frame.cloud.world_pose is not None  # the sensor always sets it
        tx, ty, tz, qw, qx, qy, qz = pose_to_viewpoint(s.frame.cloud.world_pose)
        pose_rows.append([name, s.step, s.stamp_ns, s.pose[0], s.pose[1], s.pose[2], s.v_mps, s.omega_rps,
                          tx, ty, tz, qx, qy, qz, qw,
                          s.object_points, s.status, s.aim_world[0], s.aim_world[1],
                          s.centroid_world[0], s.centroid_world[1]])
    atomic_write_text(out / "poses.csv", csv_text(POSES_COLUMNS, pose_rows))
    gt = ground_truth_rows(result.steps, result.scene)
    atomic_write_text(out / "ground_truth.csv", csv_text(GROUND_TRUTH_COLUMNS, gt))
    cols, inst = instance_rows(result.scene)
    atomic_write_text(out / "instances.csv", csv_text(cols, inst))
    summary = {
        "kind": "run",
        "frames": len(result.steps),
        "rate_hz": result.rate_hz,
        "classes": {str(i + 1): name for i, name in enumerate(result.scene.class_names)},
        "instances": {str(o.instance_id): o.obj.class_name for o in result.scene.objects},
        "sensor": dataclasses.asdict(result.sensor),
        "mount": dataclasses.asdict(result.mount),
        "law": None if result.params is None else dataclasses.asdict(result.params),
        # what the loop does on a frame without objects (motion.replay reads this key)
        "on_lost": result.on_lost,
        # what the robot steered by: the segmentation a user runs, or the ground truth
        "perception": None if result.perception is None else {
            "method": result.perception,
            "segment": dataclasses.asdict(result.segment_params or SegmentParams()) if result.perception == "segmentation" else None,
        },
        "frame_id": "camera_optical",
        "visible_fraction": visibility_summary(gt),
        **(meta or {}),
    }
    atomic_write_text(out / "run.json", to_json(summary, sort_keys=True) + "\n")
    return summary


@dataclasses.dataclass(frozen=True)
class ViewSampling:
    """Where training views are taken from: ``n_views`` azimuths evenly spread (with jitter),
    distances uniform in ``distance_m``, camera heights uniform in ``height_m`` (metres).

    ``partial_views``: for each view, this many more copies with part of the object hidden, as
    an object in front or the image border hides it in a cluttered run (the paper's Fig. 10: a
    classifier trained on whole objects fails on partial views). Each copy keeps the object's
    image rows above a cut (the lower part hidden behind a nearer object), or its columns on
    one side of a cut (hidden beside one), the cut leaving a share drawn uniformly in
    ``partial_keep`` of the object's extent in the image.
    """

    n_views: int = 12
    distance_m: tuple[float, float] = (1.0, 2.0)
    height_m: tuple[float, float] = (0.25, 0.7)
    partial_views: int = 0
    partial_keep: tuple[float, float] = (0.4, 0.85)

    def __post_init__(self) -> None:
        if not (isinstance(self.n_views, int) and self.n_views >= 1):
            raise ConfigError(f"n_views must be a whole number >= 1, got {self.n_views!r}")
        if not (isinstance(self.partial_views, int) and self.partial_views >= 0):
            raise ConfigError(f"partial_views must be a whole number >= 0, got {self.partial_views!r}")
        keep = self.partial_keep
        if not (isinstance(keep, tuple) and len(keep) == 2 and all(isinstance(v, (int, float)) for v in keep)
                and 0 < keep[0] <= keep[1] <= 1):
            raise ConfigError(f"partial_keep must be a range [low, high] within (0, 1], got {keep!r}")
        for name in ("distance_m", "height_m"):
            pair = getattr(self, name)
            ok = (isinstance(pair, tuple) and len(pair) == 2
                  and all(isinstance(v, (int, float)) and math.isfinite(v) for v in pair))
            if not ok or not 0 <= pair[0] <= pair[1] or (name == "distance_m" and pair[0] <= 0):
                raise ConfigError(f"{name} must be a range [low, high] with 0 < low <= high (metres), got {pair!r}")


def render_training_views(
    obj: ObjectInstance, class_names: Sequence[str], sensor: XtionSensor, sampling: ViewSampling,
    seed: int, stream: int, floor: Floor | None = None,
) -> list[PointCloud]:
    """The segments of ``obj`` alone on the floor, one per view: organized clouds (the
    sensor's image) whose points are NaN wherever the object is not (floor and background
    removed, label 0 there), so that normals from the image grid can be estimated on them as
    on a frame's segments. Views where fewer than 50 points are returned are skipped."""
    if obj.class_name not in class_names:
        raise ConfigError(f"class {obj.class_name!r} is not in the class table")
    placed = PlacedObject(1, list(class_names).index(obj.class_name) + 1, obj, yaw_pose(0.0, 0.0, 0.0))
    scene = Scene([placed], list(class_names), floor or Floor(size_m=6.0))
    rng = np.random.default_rng([int(seed), int(stream), 1_000_000])
    target = np.array([0.0, 0.0, obj.mesh.extent_m[2] / 2])
    segments = []
    for k in range(sampling.n_views):
        az = 2 * math.pi * (k + rng.uniform(-0.3, 0.3)) / sampling.n_views
        dist = rng.uniform(*sampling.distance_m)
        height = rng.uniform(*sampling.height_m)
        horizontal = math.sqrt(max(dist**2 - (height - target[2]) ** 2, 0.25))
        eye = np.array([horizontal * math.cos(az), horizontal * math.sin(az), height])
        frame = sensor.render(scene, look_at(eye, target), frame_rng(seed, k, stream), stamp_ns=k, visibility=False)
        cloud = frame.cloud
        keep = (cloud.fields["label"] == 1) & cloud.finite_mask()
        if np.count_nonzero(keep) < 50:
            continue
        masks = [keep] + [_partial(keep, cloud.shape, sampling.partial_keep, rng) for _ in range(sampling.partial_views)]
        for mask in masks:
            if np.count_nonzero(mask) >= 50:
                points = np.where(mask[:, None], cloud.points, np.nan).astype(cloud.points.dtype)
                label = np.where(mask, cloud.fields["label"], 0).astype(cloud.fields["label"].dtype)
                segments.append(cloud.replace(points=points, fields={**cloud.fields, "label": label}))
    return segments


def _partial(keep: np.ndarray, shape: tuple[int, int] | None, share: tuple[float, float],
             rng: np.random.Generator) -> np.ndarray:
    """``keep`` (N,) with the object's lower part, or its left or right part, cut away (see
    :class:`ViewSampling`)."""
    assert shape is not None  # rendered frames are organized
    rows, cols = np.divmod(np.flatnonzero(keep), shape[1])
    side = int(rng.integers(3))
    q = float(rng.uniform(*share))
    row_of, col_of = np.divmod(np.arange(len(keep)), shape[1])
    if side == 0:  # the lower part hidden behind something nearer
        return keep & (row_of <= rows.min() + q * (rows.max() - rows.min()))
    if side == 1:
        return keep & (col_of <= cols.min() + q * (cols.max() - cols.min()))
    return keep & (col_of >= cols.max() - q * (cols.max() - cols.min()))


def write_training_views(
    objects: Sequence[ObjectInstance], class_names: Sequence[str], sensor: XtionSensor,
    sampling: ViewSampling, seed: int, out_dir: str | os.PathLike[str], meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``OUT/<class>/<instance>/view_NNN.pcd`` for every object, plus
    ``OUT/views.csv`` (each view's camera pose), ``OUT/instances.csv`` and
    ``OUT/dataset.json``; returns the summary."""
    from occlusion_cli.io.pcd import pose_to_viewpoint, write_pcd

    out = Path(out_dir)
    rows: list[list[Any]] = []
    view_rows: list[list[Any]] = []
    n_views = 0
    for i, obj in enumerate(objects):
        segs = render_training_views(obj, class_names, sensor, sampling, seed, stream=i + 1)
        for k, seg in enumerate(segs):
            name = f"{obj.class_name}/{obj.name}/view_{k:03d}.pcd"
            write_pcd(out / name, seg)
            assert seg.world_pose is not None  # the sensor always sets it
            tx, ty, tz, qw, qx, qy, qz = pose_to_viewpoint(seg.world_pose)
            view_rows.append([name, obj.class_name, obj.name, tx, ty, tz, qx, qy, qz, qw])
        n_views += len(segs)
        ext = obj.mesh.extent_m
        rows.append([obj.name, obj.class_name, len(segs), float(ext[0]), float(ext[1]), float(ext[2]),
                     json.dumps(obj.params, sort_keys=True)])
    atomic_write_text(out / "views.csv", csv_text(VIEWS_COLUMNS, view_rows))
    atomic_write_text(out / "instances.csv", csv_text(
        ["instance_name", "class_name", "views", "size_x_m", "size_y_m", "size_z_m", "params"], rows))
    summary = {
        "kind": "training_views",
        "classes": sorted({o.class_name for o in objects}),
        "instances": len(objects),
        "views": n_views,
        "sensor": dataclasses.asdict(sensor),
        "sampling": dataclasses.asdict(sampling),
        **(meta or {}),
    }
    atomic_write_text(out / "dataset.json", to_json(summary, sort_keys=True) + "\n")
    return summary
