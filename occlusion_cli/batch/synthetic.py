"""Small synthetic recordings with known answers, for trying, testing and timing batch runs.

A recording is a folder of PCD frames seen by a static camera (optical frame: x right, y down,
z forward, metres) 0.4 m above a floor, looking at a few boxes and cylinders standing on it.
Every frame samples the same scene anew (fresh noise), so one object appears in every frame.
Points carry a ground-truth ``label`` field: 0 = floor, k = object k (1-based), and the
generator returns what it placed, so a test can check segmentation, classes and fused objects
against the truth instead of against the code's own output.

This is not the simulator (:mod:`occlusion_cli.sim`, ray-cast sensor model); it is a fast,
dependency-free scene of points sampled on the objects' surfaces.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from occlusion_cli.cloud import PointCloud

CAMERA_HEIGHT_M = 0.4  # the floor is the plane y = +0.4 in the camera's optical frame
BOX_COLOUR = (200, 60, 40)
CYLINDER_COLOUR = (40, 90, 200)
FLOOR_COLOUR = (120, 120, 120)


@dataclasses.dataclass(frozen=True)
class SyntheticObject:
    """One placed object: ``kind`` "box" or "cylinder"; ``center_x_m``/``center_z_m`` its
    footprint centre on the floor (camera frame); ``size_m`` (width, height, depth) for a box,
    (diameter, height, diameter) for a cylinder."""

    kind: str
    center_x_m: float
    center_z_m: float
    size_m: tuple[float, float, float]

    @property
    def centroid_guess(self) -> np.ndarray:
        """(3,) the middle of the object's volume (camera frame, metres)."""
        return np.array([self.center_x_m, CAMERA_HEIGHT_M - self.size_m[1] / 2, self.center_z_m])


def _grid(a: float, b: float, spacing: float) -> np.ndarray:
    n = max(2, int(round((b - a) / spacing)) + 1)
    return np.linspace(a, b, n)


def _box_points(obj: SyntheticObject, spacing: float) -> np.ndarray:
    w, h, d = obj.size_m
    x0, x1 = obj.center_x_m - w / 2, obj.center_x_m + w / 2
    z0, z1 = obj.center_z_m - d / 2, obj.center_z_m + d / 2
    y0, y1 = CAMERA_HEIGHT_M - h, CAMERA_HEIGHT_M  # top, bottom (y points down)
    faces = []
    xs, ys, zs = _grid(x0, x1, spacing), _grid(y0, y1, spacing), _grid(z0, z1, spacing)
    for z in (z0, z1):
        gx, gy = np.meshgrid(xs, ys)
        faces.append(np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)]))
    for x in (x0, x1):
        gz, gy = np.meshgrid(zs, ys)
        faces.append(np.column_stack([np.full(gz.size, x), gy.ravel(), gz.ravel()]))
    gx, gz = np.meshgrid(xs, zs)
    faces.append(np.column_stack([gx.ravel(), np.full(gx.size, y0), gz.ravel()]))  # top
    return np.vstack(faces)


def _cylinder_points(obj: SyntheticObject, spacing: float) -> np.ndarray:
    diameter, h, _ = obj.size_m
    r = diameter / 2
    n_around = max(8, int(np.ceil(np.pi * diameter / spacing)))
    angles = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    ys = _grid(CAMERA_HEIGHT_M - h, CAMERA_HEIGHT_M, spacing)
    ga, gy = np.meshgrid(angles, ys)
    side = np.column_stack([obj.center_x_m + r * np.cos(ga.ravel()), gy.ravel(), obj.center_z_m + r * np.sin(ga.ravel())])
    rings = []
    for radius in np.arange(spacing, r, spacing):
        k = max(6, int(np.ceil(2 * np.pi * radius / spacing)))
        a = np.linspace(0, 2 * np.pi, k, endpoint=False)
        rings.append(np.column_stack([obj.center_x_m + radius * np.cos(a), np.full(k, CAMERA_HEIGHT_M - h), obj.center_z_m + radius * np.sin(a)]))
    top = np.vstack(rings + [[[obj.center_x_m, CAMERA_HEIGHT_M - h, obj.center_z_m]]])
    return np.vstack([side, top])


def random_scene(rng: np.random.Generator, n_objects: int = 3) -> list[SyntheticObject]:
    """``n_objects`` boxes and cylinders in a row across the view, at least 0.15 m apart,
    1.3-1.8 m in front of the camera. Kinds alternate from a random start, so any scene of two
    or more objects holds both kinds."""
    objects = []
    first = int(rng.integers(2))
    xs = np.linspace(-0.45, 0.45, n_objects) if n_objects > 1 else np.zeros(1)
    for i, x in enumerate(xs):
        z = float(rng.uniform(1.3, 1.8))
        if (i + first) % 2 == 0:
            size = (float(rng.uniform(0.12, 0.2)), float(rng.uniform(0.15, 0.25)), float(rng.uniform(0.12, 0.2)))
            objects.append(SyntheticObject("box", float(x), z, size))
        else:
            d = float(rng.uniform(0.08, 0.12))
            objects.append(SyntheticObject("cylinder", float(x), z, (d, float(rng.uniform(0.15, 0.25)), d)))
    return objects


def render_frame(
    objects: Sequence[SyntheticObject],
    rng: np.random.Generator,
    spacing_m: float = 0.008,
    noise_m: float = 0.001,
    stamp_ns: int = 0,
) -> PointCloud:
    """One frame of the scene: surface points (spacing ``spacing_m``, Gaussian noise
    ``noise_m``) of the floor (x -1..1 m, z 0.9..2.6 m, 2.5 cm grid) and every object, with
    colours and a ground-truth ``label`` field (uint16: 0 floor, k object k)."""
    parts, colours, labels = [], [], []
    gx, gz = np.meshgrid(_grid(-1.0, 1.0, 0.025), _grid(0.9, 2.6, 0.025))
    floor = np.column_stack([gx.ravel(), np.full(gx.size, CAMERA_HEIGHT_M), gz.ravel()])
    keep = np.ones(len(floor), dtype=bool)
    for obj in objects:  # no floor points inside an object's footprint
        half_w, half_d = obj.size_m[0] / 2 + 0.01, obj.size_m[2] / 2 + 0.01
        keep &= ~((np.abs(floor[:, 0] - obj.center_x_m) < half_w) & (np.abs(floor[:, 2] - obj.center_z_m) < half_d))
    parts.append(floor[keep])
    colours.append(np.tile(FLOOR_COLOUR, (int(keep.sum()), 1)))
    labels.append(np.zeros(int(keep.sum()), dtype=np.uint16))
    for k, obj in enumerate(objects, start=1):
        pts = _box_points(obj, spacing_m) if obj.kind == "box" else _cylinder_points(obj, spacing_m)
        base = BOX_COLOUR if obj.kind == "box" else CYLINDER_COLOUR
        parts.append(pts)
        colours.append(np.tile(base, (len(pts), 1)))
        labels.append(np.full(len(pts), k, dtype=np.uint16))
    points = np.vstack(parts)
    points = points + rng.normal(0.0, noise_m, points.shape)
    rgb = np.clip(np.vstack(colours) + rng.normal(0.0, 8.0, (len(points), 3)), 0, 255).astype(np.uint8)
    return PointCloud(points=points.astype(np.float32), colors=rgb, fields={"label": np.concatenate(labels)}, stamp_ns=stamp_ns, frame_id="camera")


def write_pcd_recording(
    folder: str | os.PathLike[str],
    objects: Sequence[SyntheticObject],
    n_frames: int,
    seed: int,
    frame_period_ns: int = 100_000_000,
) -> Path:
    """Write ``n_frames`` frames of the scene as ``frame_0000.pcd``... into ``folder``."""
    from occlusion_cli.io.pcd import write_pcd

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n_frames):
        cloud = render_frame(objects, rng, stamp_ns=1_700_000_000_000_000_000 + i * frame_period_ns)
        write_pcd(folder / f"frame_{i:04d}.pcd", cloud, encoding="binary")
    return folder


def synthetic_segment_params() -> dict[str, float | int]:
    """Segmentation parameters that suit these scenes (the objects stand 1.2-1.9 m away)."""
    return {"min_range_m": 0.5, "max_range_m": 3.0, "tolerance_m": 0.02, "min_cluster_size": 100}


def train_synthetic_model(path: str | os.PathLike[str], seed: int = 0, n_scenes: int = 6) -> list[str]:
    """Train a box-vs-cylinder model on ground-truth segments of ``n_scenes`` random scenes and
    save it to ``path`` (the project's model file). Returns the class names."""
    from occlusion_cli.features.covariance import DescriptorConfig, describe
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import save_model, training_set_sha256

    rng = np.random.default_rng(seed)
    config = DescriptorConfig()
    vectors, names = [], []
    for _ in range(n_scenes):
        objects = random_scene(rng, n_objects=4)
        cloud = render_frame(objects, rng)
        labels = cloud.field("label").astype(np.int64) - 1  # floor -> -1 (no segment)
        ids, vecs = describe(cloud, labels, config, normal_support=labels >= 0)
        vectors.append(vecs)
        names += [objects[i].kind for i in ids]
    X = np.vstack(vectors)
    y = np.array(names)
    estimator = LogEuclideanSVC(probability=True, probability_cv=3, random_state=seed).fit(X, y)
    save_model(path, estimator, config, training_set_sha256(X, y), class_counts={c: int((y == c).sum()) for c in np.unique(y)})
    return [str(c) for c in estimator.classes_]
