"""``foxglove.PointCloud`` (in any encoding) to :class:`PointCloud`.

A foxglove.PointCloud carries a ``pose`` of its points in ``frame_id``: a non-identity pose is
applied to the points (and normals) and kept as ``sensor_pose``, so that the cloud's points
are in ``frame_id`` like every other input (PCD VIEWPOINT semantics).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.pointcloud2 import (
    FOXGLOVE_TO_ROS,
    PointCloudLayoutError,
    PointField,
    decode_points,
)
from occlusion_cli.io.transforms import pose_matrix


def fields_of(items: Iterable[tuple[str, int, int]]) -> list[PointField]:
    """PointFields of foxglove ``(name, offset, numeric type)`` triples."""
    out = []
    for name, offset, ftype in items:
        if ftype not in FOXGLOVE_TO_ROS:
            raise PointCloudLayoutError(f"field {name!r} has unknown numeric type {ftype}")
        out.append(PointField(name, int(offset), FOXGLOVE_TO_ROS[ftype], 1))
    return out


def to_cloud(stamp_ns: int, frame_id: str, position: Sequence[float], orientation: Sequence[float],
             stride: int, fields: list[PointField], data: memoryview | bytes) -> PointCloud:
    """The cloud of a decoded foxglove.PointCloud (see the module doc for the pose)."""
    if stride <= 0:
        raise PointCloudLayoutError(f"point_stride must be positive, got {stride}")
    if len(data) % stride:
        raise PointCloudLayoutError(f"data holds {len(data)} bytes, not a multiple of point_stride {stride}")
    cloud = decode_points(fields, data, width=len(data) // stride, height=1, point_step=stride,
                          stamp_ns=stamp_ns, frame_id=frame_id)
    try:
        pose = pose_matrix(position, orientation) if any(orientation) else np.eye(4)
    except ValueError as exc:
        raise PointCloudLayoutError(f"bad pose: {exc}") from None
    if not np.all(np.isfinite(pose)):
        raise PointCloudLayoutError("bad pose: not finite")
    if not np.allclose(pose, np.eye(4)):
        rot, trans = pose[:3, :3], pose[:3, 3]
        pts = (cloud.points.astype(np.float64) @ rot.T + trans).astype(cloud.points.dtype)
        normals = None if cloud.normals is None else (cloud.normals @ rot.T).astype(cloud.normals.dtype)
        cloud = cloud.replace(points=pts, normals=normals, sensor_pose=pose)
    return cloud
