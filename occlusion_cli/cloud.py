"""The one point-cloud type that every part of occlude reads, writes and passes around.

A :class:`PointCloud` holds N points and whatever was measured with them:

- ``points``: ndarray, shape (N, 3), float32 or float64 (kept as the source stored them, so
  that writing a cloud back loses nothing). Invalid returns are NaN, as in organized clouds.
- ``colors``: ndarray, shape (N, 3), uint8 R, G, B, or None.
- ``normals``: ndarray, shape (N, 3), float, or None.
- ``fields``: every other per-point field by name (``label``, ``intensity``, ``ring``, ``alpha``,
  ``curvature``, ...), each an ndarray of shape (N,) or (N, k) in its source dtype.
- ``shape``: (height, width) for an organized cloud (row-major, N == height * width), else None.
- ``stamp_ns``: acquisition time, integer nanoseconds.
- ``frame_id``: the coordinate frame the points are expressed in.
- ``sensor_pose``: (4, 4) pose of the sensor in that frame (PCD's VIEWPOINT); identity when the
  points are in the sensor's own frame.
- ``world_pose``: (4, 4) transform from ``frame_id`` to the world frame (odometry / tf), or None.
- ``log_time_ns``: log time of the recorded message the cloud came from (MCAP), or of its row
  in a frames folder's ``poses.csv``; None when the cloud has no recording behind it. Results
  written with this time line up with the source in a timeline (Foxglove).

The type is a plain container with checked shapes; algorithms live in their own modules.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from occlusion_cli.errors import MissingFieldError

# Field names the model stores as attributes rather than in ``fields``.
RESERVED_FIELDS = frozenset({"x", "y", "z", "rgb", "rgba", "normal_x", "normal_y", "normal_z"})


def _as_pose(value: Any, name: str) -> np.ndarray:
    pose = np.asarray(value, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ValueError(f"{name} must be finite")
    return pose


@dataclasses.dataclass(eq=False)
class PointCloud:
    """N points with optional colours, normals and named per-point fields. See module doc."""

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    fields: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    shape: tuple[int, int] | None = None
    stamp_ns: int = 0
    frame_id: str = ""
    sensor_pose: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    world_pose: np.ndarray | None = None
    log_time_ns: int | None = None

    def __post_init__(self) -> None:
        points = np.asarray(self.points)
        if points.dtype.kind != "f":
            points = points.astype(np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {points.shape}")
        self.points = points
        n = len(points)
        if self.colors is not None:
            colors = np.asarray(self.colors)
            if colors.shape != (n, 3):
                raise ValueError(f"colors must have shape ({n}, 3), got {colors.shape}")
            if colors.dtype != np.uint8:
                if colors.dtype.kind == "f":
                    raise ValueError("colors must be uint8 0-255; convert float colours explicitly")
                if colors.size and (colors.min() < 0 or colors.max() > 255):
                    raise ValueError("colors must lie in 0-255")
                colors = colors.astype(np.uint8)
            self.colors = colors
        if self.normals is not None:
            normals = np.asarray(self.normals)
            if normals.dtype.kind != "f":
                normals = normals.astype(np.float64)
            if normals.shape != (n, 3):
                raise ValueError(f"normals must have shape ({n}, 3), got {normals.shape}")
            self.normals = normals
        checked: dict[str, np.ndarray] = {}
        for name, values in dict(self.fields).items():
            if name in RESERVED_FIELDS:
                raise ValueError(f"field {name!r} is stored as an attribute, not in fields")
            arr = np.asarray(values)
            if arr.ndim not in (1, 2) or len(arr) != n:
                raise ValueError(f"field {name!r} must have shape ({n},) or ({n}, k), got {arr.shape}")
            checked[name] = arr
        self.fields = checked
        if self.shape is not None:
            height, width = (int(v) for v in self.shape)
            if height < 1 or width < 1 or height * width != n:
                raise ValueError(f"organized shape {height}x{width} does not hold {n} points")
            self.shape = (height, width)
        self.stamp_ns = int(self.stamp_ns)
        if self.log_time_ns is not None:
            self.log_time_ns = int(self.log_time_ns)
        self.sensor_pose = _as_pose(self.sensor_pose, "sensor_pose")
        if self.world_pose is not None:
            self.world_pose = _as_pose(self.world_pose, "world_pose")

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        parts = [f"{len(self)} points"]
        if self.shape is not None:
            parts.append(f"organized {self.shape[0]}x{self.shape[1]}")
        if self.colors is not None:
            parts.append("colors")
        if self.normals is not None:
            parts.append("normals")
        if self.fields:
            parts.append("fields=" + ",".join(self.fields))
        if self.frame_id:
            parts.append(f"frame_id={self.frame_id!r}")
        return f"PointCloud({'; '.join(parts)})"

    @property
    def is_organized(self) -> bool:
        return self.shape is not None

    def finite_mask(self) -> np.ndarray:
        """Boolean mask, shape (N,): points whose x, y and z are all finite."""
        return np.all(np.isfinite(self.points), axis=1)

    def field(self, name: str) -> np.ndarray:
        """The per-point field ``name`` from :attr:`fields`; :class:`MissingFieldError` naming
        what exists if absent. The coordinates, colour and normals are not such fields (they
        are :attr:`points`, :attr:`colors` and :attr:`normals`): asking for one by its PCD name
        (``x``, ``rgb``, ``normal_x`` ...) says so, rather than 'no field' while listing it."""
        try:
            return self.fields[name]
        except KeyError:
            pass
        kept_apart = {axis: "a coordinate (points)" for axis in "xyz"}
        if self.colors is not None:
            kept_apart.update(rgb="the colour (colors, r g b per point)", rgba="the colour (colors)")
        if self.normals is not None:
            kept_apart.update({f"normal_{axis}": "a normal component (normals)" for axis in "xyz"})
        if name in kept_apart:
            others = ", ".join(self.fields) or "none"
            raise MissingFieldError(
                f"{name!r} is {kept_apart[name]}, not a separate per-point field such as a label "
                f"(the cloud's other fields: {others})")
        have = ", ".join(self.field_names()) or "none"
        raise MissingFieldError(f"the cloud has no field {name!r} (fields: {have})")

    def field_names(self) -> list[str]:
        """All per-point field names, in the PCD spelling (x y z, rgb, normal_*, then others)."""
        names = ["x", "y", "z"]
        if self.colors is not None:
            names.append("rgb")
        if self.normals is not None:
            names += ["normal_x", "normal_y", "normal_z"]
        return names + list(self.fields)

    def select(self, index: np.ndarray) -> PointCloud:
        """A new unorganized cloud of the points picked by ``index`` (boolean mask or indices).

        Metadata (stamp, frame, poses) is kept; the organized shape is dropped unless the
        selection keeps every point in order.
        """
        index = np.asarray(index)
        if index.dtype == bool and index.shape != (len(self),):
            raise ValueError(f"mask must have shape ({len(self)},), got {index.shape}")
        keeps_all = index.dtype == bool and bool(index.all())
        return dataclasses.replace(
            self,
            points=self.points[index],
            colors=None if self.colors is None else self.colors[index],
            normals=None if self.normals is None else self.normals[index],
            fields={k: v[index] for k, v in self.fields.items()},
            shape=self.shape if keeps_all else None,
        )

    def with_fields(self, **new_fields: np.ndarray) -> PointCloud:
        """A copy with fields added or replaced (other arrays shared, not copied)."""
        merged: Mapping[str, np.ndarray] = {**self.fields, **new_fields}
        return dataclasses.replace(self, fields=dict(merged))

    def replace(self, **changes: Any) -> PointCloud:
        """A copy with the given attributes replaced (re-validated)."""
        return dataclasses.replace(self, **changes)
