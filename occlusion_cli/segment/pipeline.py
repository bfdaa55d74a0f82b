"""The segmentation pipeline: range crop -> optional voxel grid -> support-plane removal ->
Euclidean clustering, with every result mapped back to the input points.

``segment_cloud(cloud, SegmentParams(...))`` returns a :class:`Segmentation` whose ``labels``
has one entry per *input* point (-1 = in no cluster), so an organized cloud's labels reshape
to its (height, width) image, and whose stage masks (``in_range``, ``plane_mask``, ``kept``)
let later stages (normals over the filtered cloud, as CORE computes them) reuse the filtering.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.segment.euclidean import connected_cells, order_labels
from occlusion_cli.segment.filters import fit_plane_ransac, range_mask, voxel_downsample
from occlusion_cli.segment.params import SegmentParams

__all__ = ["ClusterInfo", "SegmentParams", "Segmentation", "segment_cloud"]


@dataclasses.dataclass(frozen=True)
class ClusterInfo:
    """One cluster: ``id`` (its label), ``point_count`` input points, ``centroid`` (3,),
    axis-aligned ``bbox_min`` / ``bbox_max`` (3,), all in metres in the cloud's frame."""

    id: int
    point_count: int
    centroid: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "point_count": self.point_count,
            "centroid_m": [float(v) for v in self.centroid],
            "bbox_min_m": [float(v) for v in self.bbox_min],
            "bbox_max_m": [float(v) for v in self.bbox_max],
        }


@dataclasses.dataclass(frozen=True)
class Segmentation:
    """The result of :func:`segment_cloud`; every mask and label array has shape (N,) over the
    input points.

    - ``labels``: int32, cluster id per input point, -1 = none (out of range, NaN, plane, or in
      a dropped cluster). Clusters are numbered by size, largest first.
    - ``clusters``: one :class:`ClusterInfo` per label 0..K-1.
    - ``in_range``: finite and within the range limits.
    - ``plane_mask``: removed as the support plane (all False when plane removal is off).
    - ``plane_coefficients``: (4,) ``a x + b y + c z + d = 0``, unit normal, or None.
    - ``timings_s``: seconds per stage ("crop", "voxel", "plane", "cluster", "total").
    """

    labels: np.ndarray
    clusters: list[ClusterInfo]
    in_range: np.ndarray
    plane_mask: np.ndarray
    plane_coefficients: np.ndarray | None
    shape: tuple[int, int] | None
    params: SegmentParams
    timings_s: dict[str, float]

    @property
    def kept(self) -> np.ndarray:
        """bool (N,): the filtered cloud that was clustered (in range, not plane)."""
        return self.in_range & ~self.plane_mask

    @property
    def plane_inlier_count(self) -> int:
        return int(np.count_nonzero(self.plane_mask))

    def label_image(self) -> np.ndarray:
        """Labels as a (height, width) image; :class:`ValueError` for an unorganized cloud."""
        if self.shape is None:
            raise ValueError("the segmented cloud is not organized")
        return self.labels.reshape(self.shape)

    def cluster_indices(self, cluster_id: int) -> np.ndarray:
        """Input-point indices (int64, ascending) of cluster ``cluster_id``."""
        return np.flatnonzero(self.labels == cluster_id)

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary: counts per stage, plane, clusters, timings."""
        return {
            "points": int(len(self.labels)),
            "in_range": int(np.count_nonzero(self.in_range)),
            "plane_inliers": self.plane_inlier_count,
            "plane_coefficients": None
            if self.plane_coefficients is None
            else [float(v) for v in self.plane_coefficients],
            "clustered_points": int(np.count_nonzero(self.labels >= 0)),
            "clusters": [c.to_dict() for c in self.clusters],
            "timings_s": dict(self.timings_s),
        }


def _cluster_infos(points: np.ndarray, labels: np.ndarray) -> list[ClusterInfo]:
    k = int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
    if k == 0:
        return []
    sel = labels >= 0
    lab = labels[sel]
    pts = points[sel].astype(np.float64)
    counts = np.bincount(lab, minlength=k)
    sums = np.stack([np.bincount(lab, weights=pts[:, d], minlength=k) for d in range(3)], axis=1)
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, lab, pts)
    np.maximum.at(hi, lab, pts)
    return [
        ClusterInfo(
            id=i,
            point_count=int(counts[i]),
            centroid=sums[i] / counts[i],
            bbox_min=lo[i],
            bbox_max=hi[i],
        )
        for i in range(k)
    ]


def segment_cloud(cloud: PointCloud, params: SegmentParams | None = None) -> Segmentation:
    """Segment ``cloud`` into Euclidean clusters (see the module doc and :class:`SegmentParams`).

    Works on organized and unorganized clouds; NaN points are never clustered. The range crop
    uses the z coordinate of the points as stored (the sensor's optical axis for camera-frame
    clouds); ``cloud.sensor_pose`` is not applied. Returns a :class:`Segmentation` over the N
    input points.
    """
    params = params or SegmentParams()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    n = len(cloud)

    t = time.perf_counter()
    # Depth = z of the points' own frame, as PCL's PassThrough (and CORE) use it. The PCD
    # VIEWPOINT is not applied: PCL's writers set it inconsistently (office1.pcd says "rotated
    # 180 deg about x" while its points are plainly optical-frame, z = depth 1.8-5.4 m).
    in_range = range_mask(cloud.points, params.min_range_m, params.max_range_m)
    range_idx = np.flatnonzero(in_range)
    pts = cloud.points[range_idx].astype(np.float64)
    timings["crop"] = time.perf_counter() - t

    t = time.perf_counter()
    if params.voxel_m is not None and len(pts):
        work, voxel_of = voxel_downsample(pts, params.voxel_m)
    else:
        work, voxel_of = pts, np.arange(len(pts))
    timings["voxel"] = time.perf_counter() - t

    t = time.perf_counter()
    plane_coefficients = None
    work_plane = np.zeros(len(work), dtype=bool)
    if params.remove_plane:
        fit = fit_plane_ransac(work, params.plane_distance_m, params.plane_iterations, params.seed)
        if fit is not None:
            plane_coefficients, work_plane = fit.coefficients, fit.inliers
    plane_mask = np.zeros(n, dtype=bool)
    plane_mask[range_idx] = work_plane[voxel_of]
    timings["plane"] = time.perf_counter() - t

    t = time.perf_counter()
    work_comp = np.full(len(work), -1, dtype=np.int64)
    keep = ~work_plane
    if keep.any():
        work_comp[keep] = connected_cells(work[keep], params.tolerance_m)
    comp = np.full(n, -1, dtype=np.int64)
    comp[range_idx] = work_comp[voxel_of]
    labels = order_labels(comp, params.min_cluster_size, params.max_cluster_size)
    timings["cluster"] = time.perf_counter() - t

    clusters = _cluster_infos(cloud.points, labels)
    timings["total"] = time.perf_counter() - t_start
    return Segmentation(
        labels=labels,
        clusters=clusters,
        in_range=in_range,
        plane_mask=plane_mask,
        plane_coefficients=plane_coefficients,
        shape=cloud.shape,
        params=params,
        timings_s=timings,
    )
