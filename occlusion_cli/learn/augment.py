"""More training data from the same segments: partial views, subsampled views, depth noise.

Each labelled segment of a dataset can be copied with part of it hidden or disturbed, as a new
view of the same object would be:

- **partial views** (``partial_views`` copies): the object's points above a cut (the lower part
  hidden, as behind a nearer object) or on one side of a vertical cut (hidden by a neighbour or
  the image border), keeping a fraction drawn from ``partial_keep`` (camera optical frame: y
  down, x right; the same cuts as the simulator's ``ViewSampling.partial_views``);
- **subsampled views** (``subsampled_views``): a random fraction (``subsample_keep``) of the
  points, as a farther or lower-resolution view sees fewer;
- **depth noise** (``noise_views``): every point moved along its viewing ray by Gaussian noise
  of the Xtion's depth sigma at its range (``1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2``) times
  ``noise_scale``.

Normals are those of the original frame (computed once): a hidden part does not change the
normals of the visible points, except next to the cut.

A copy keeps its source's class, group and physical object, and its instance name gets
``~<k>``: :func:`~occlusion_cli.learn.evaluate.cross_validate` (``extra_training``) adds copies
to a fold's training part only when their physical object (or group) is not tested in that
fold, so no view of a test object reaches training through its copies.

Measured (docs/classification.md): on the mOSD learn objects under the unseen-object protocol,
with grid-radius normals, four partial views per object moved the normals-only descriptor from
0.974 to 0.961 and the default from 0.974 to 0.987 (one object each way, within the noise of
76 objects), so ``occlude train`` does not augment; the benchmark keeps the comparison.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError, DatasetError
from occlusion_cli.features.covariance import (
    DescriptorConfig,
    SegmentMoments,
    segment_moments,
)
from occlusion_cli.features.normals import NormalParams, cloud_normals_at

DEPTH_SIGMA_A_M = 0.0012
DEPTH_SIGMA_B_PER_M = 0.0019
DEPTH_SIGMA_Z0_M = 0.4


@dataclasses.dataclass(frozen=True)
class AugmentParams:
    """How many copies of each segment, and how they are made (module doc)."""

    partial_views: int = 0
    partial_keep: tuple[float, float] = (0.4, 0.85)
    subsampled_views: int = 0
    subsample_keep: tuple[float, float] = (0.2, 0.6)
    noise_views: int = 0
    noise_scale: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("partial_views", "subsampled_views", "noise_views"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ConfigError(f"{name} must be a whole number >= 0")
        for name in ("partial_keep", "subsample_keep"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi <= 1:
                raise ConfigError(f"{name} must be a range 0 < low <= high <= 1, got {(lo, hi)}")
        if not (np.isfinite(self.noise_scale) and self.noise_scale >= 0):
            raise ConfigError("noise_scale must be a number >= 0")

    @property
    def copies(self) -> int:
        return self.partial_views + self.subsampled_views + self.noise_views

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def depth_sigma_m(z_m: np.ndarray) -> np.ndarray:
    """The Xtion's depth noise (one sigma, metres) at range ``z_m`` (the simulator's model)."""
    return DEPTH_SIGMA_A_M + DEPTH_SIGMA_B_PER_M * (np.asarray(z_m) - DEPTH_SIGMA_Z0_M) ** 2


def _camera_points(cloud: PointCloud, index: np.ndarray) -> np.ndarray:
    """Points ``index`` in the sensor's optical frame (y down, x right)."""
    pose = cloud.sensor_pose
    pts = np.asarray(cloud.points[index], dtype=np.float64)
    return (pts - pose[:3, 3]) @ pose[:3, :3]


def copy_masks(camera_points: np.ndarray, params: AugmentParams, rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    """The kept points (bool masks over ``camera_points`` (m, 3)) of every partial and
    subsampled copy of one segment, with their kind."""
    out: list[tuple[str, np.ndarray]] = []
    x, y = camera_points[:, 0], camera_points[:, 1]
    for k in range(params.partial_views):
        keep = rng.uniform(*params.partial_keep)
        if k % 2 == 0:  # the lower part hidden: keep the top (small y)
            mask = y <= np.quantile(y, keep)
        elif rng.random() < 0.5:
            mask = x <= np.quantile(x, keep)
        else:
            mask = x >= np.quantile(x, 1 - keep)
        out.append(("partial", mask))
    for _ in range(params.subsampled_views):
        out.append(("subsampled", rng.random(len(camera_points)) < rng.uniform(*params.subsample_keep)))
    return out


def augmented_moments(
    cloud: PointCloud,
    labels: np.ndarray,
    normal_params: NormalParams | None,
    params: AugmentParams,
    *,
    normal_support: np.ndarray | None = None,
    stream: int = 0,
) -> tuple[SegmentMoments, np.ndarray]:
    """Moments of the copies of every labelled segment of one frame.

    Returns the copies' moments (their ``ids`` are the source segments' ids) and the copy
    number of each (k,) int64. ``stream`` seeds this frame's draws (with ``params.seed``).
    """
    labels = np.asarray(labels).astype(np.int64)
    in_segment = np.flatnonzero(labels >= 0)
    normals = None
    if normal_params is not None and len(in_segment):
        support = np.all(np.isfinite(cloud.points), axis=1) if normal_support is None else normal_support
        normals = np.full((len(cloud), 3), np.nan)
        normals[in_segment] = cloud_normals_at(cloud, normal_params, support, in_segment, labels)
    rng = np.random.default_rng([int(params.seed), int(stream)])
    parts: list[SegmentMoments] = []
    numbers: list[int] = []
    for seg in np.unique(labels[in_segment]).tolist():
        members = np.flatnonzero(labels == seg)
        camera = _camera_points(cloud, members)
        copies = copy_masks(camera, params, rng)
        for number, (_, mask) in enumerate(copies):
            copy_labels = np.full(len(cloud), -1, dtype=np.int64)
            copy_labels[members[mask]] = seg
            parts.append(segment_moments(cloud, copy_labels, normal_params, normals=normals))
            numbers.append(number)
        for k in range(params.noise_views):
            depth = np.linalg.norm(camera, axis=1)
            shift = rng.normal(0.0, 1.0, len(members)) * depth_sigma_m(camera[:, 2]) * params.noise_scale
            moved = np.array(cloud.points, dtype=np.float64)
            direction = moved[members] - cloud.sensor_pose[:3, 3]
            moved[members] += direction * (shift / np.maximum(depth, 1e-9))[:, None]
            noisy = dataclasses.replace(cloud, points=moved)
            copy_labels = np.where(labels == seg, seg, -1)
            parts.append(segment_moments(noisy, copy_labels, normal_params, normals=normals))
            numbers.append(len(copies) + k)
    if not parts:
        return segment_moments(cloud, np.full(len(cloud), -1), normal_params), np.zeros(0, np.int64)
    return SegmentMoments.concatenate(parts), np.asarray(numbers, dtype=np.int64)


def augmented_table(
    path: str | os.PathLike[str], config: DescriptorConfig, params: AugmentParams
) -> Any:
    """The copies of every segment of a dataset (a scene manifest or segment folders) as a
    :class:`~occlusion_cli.learn.dataset.DescriptorTable`: class, group and physical object of
    the source, instance ``<source instance>~<copy>``, sources the file."""
    from occlusion_cli.learn.dataset import (
        MomentTable,
        _object_table,
        _parse_manifest,
        _read,
        object_ids,
    )

    normals = config.normals if config.uses_normals else None
    p = Path(path)
    rows: list[tuple[SegmentMoments, str, str, str, str, str]] = []
    if p.is_file() and p.suffix.lower() == ".toml":
        data = _parse_manifest(p)
        scheme = str(data.get("object_labels", "mosd"))
        min_points = int(data.get("min_points", 50))
        for stream, scene in enumerate(data["scene"]):
            file = (p.parent / scene["file"]).resolve()
            cloud = _read(file)
            ids = np.where(cloud.finite_mask(), object_ids(cloud.field("label"), scheme), -1)
            present, counts = np.unique(ids[ids >= 0], return_counts=True)
            ids = np.where(np.isin(ids, present[counts < min_points]), -1, ids)
            per_object = _object_table(p, scene, "objects") if "objects" in scene else None
            if per_object is not None:
                ids = np.where(np.isin(ids, list(per_object)), ids, -1)
            physical = _object_table(p, scene, "physical") if "physical" in scene else {}
            moments, numbers = augmented_moments(cloud, ids, normals, params, normal_support=ids >= 0, stream=stream)
            for row, (seg, number) in enumerate(zip(moments.ids.tolist(), numbers.tolist(), strict=True)):
                cls = str(scene["class"]) if per_object is None else per_object[seg]
                rows.append((moments.select(np.array([row])), cls, file.stem, f"{file.stem}:{seg}~{number}",
                             str(file), physical.get(seg, "")))
    elif p.is_dir():
        for stream, pcd in enumerate(sorted(p.glob("*/*/*.pcd"))):
            cloud = _read(pcd)
            moments, numbers = augmented_moments(cloud, np.where(cloud.finite_mask(), 0, -1), normals, params,
                                                 stream=stream)
            group = f"{pcd.parent.parent.name}/{pcd.parent.name}"
            for row, number in enumerate(numbers.tolist()):
                rows.append((moments.select(np.array([row])), pcd.parent.parent.name, group,
                             f"{group}/{pcd.stem}~{number}", str(pcd), group))
    else:
        raise DatasetError(p, "not a dataset: give a DATASET/<class>/<instance>/*.pcd folder or a .toml scene manifest")
    if not rows:
        raise DatasetError(p, "no segment gave a copy")
    table = MomentTable(
        moments=SegmentMoments.concatenate([r[0] for r in rows]),
        classes=np.array([r[1] for r in rows], dtype=str), groups=np.array([r[2] for r in rows], dtype=str),
        instances=np.array([r[3] for r in rows], dtype=str), sources=np.array([r[4] for r in rows], dtype=str),
        physical=np.array([r[5] for r in rows], dtype=str), strict=False, where=p)
    return table.describe(config)
