"""The segmentation pipeline: range crop -> optional voxel grid -> support-plane removal ->
a segmentation method (Euclidean clustering by default; see ``segment/methods.py``), with
every result mapped back to the input points.

``segment_cloud(cloud, SegmentParams(...))`` returns a :class:`Segmentation` whose ``labels``
has one entry per *input* point (-1 = in no cluster), so an organized cloud's labels reshape
to its (height, width) image, and whose stage masks (``in_range``, ``plane_mask``, ``kept``)
let later stages (normals over the filtered cloud, as CORE computes them) reuse the filtering.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli import _kernels
from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import SegmentationError
from occlusion_cli.segment.filters import (
    fit_plane_lean,
    fit_plane_ransac,
    voxel_downsample,
)
from occlusion_cli.segment.labels import order_labels
from occlusion_cli.segment.methods import AUTO, MethodInput, resolve_method, runnable
from occlusion_cli.segment.params import SegmentParams
from occlusion_cli.segment.support import select_support_plane

if TYPE_CHECKING:
    from occlusion_cli.features.grid_normals import Intrinsics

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
    - ``method``: the name of the segmentation method that ran (``params.method`` resolved:
      ``auto`` becomes a real method's name).
    - ``plane_rule``: how the support plane was chosen (``params.plane_selection``; see
      :mod:`occlusion_cli.segment.support`), None when no plane was removed.
    - ``warnings``: messages about the input that the caller should show (e.g. the range crop
      removed most of the finite points); the library does not print them.
    - ``finite_count``: how many input points are finite (counted by the range crop), None
      when a caller built the result without it.
    - ``camera``: the pinhole intrinsics fitted to the organized cloud when the method used
      the image grid (:func:`~occlusion_cli.features.grid_normals.estimate_intrinsics`), for
      the later steps on the same frame (normals, the tracker's view); None otherwise.
    """

    labels: np.ndarray
    clusters: list[ClusterInfo]
    in_range: np.ndarray
    plane_mask: np.ndarray
    plane_coefficients: np.ndarray | None
    shape: tuple[int, int] | None
    params: SegmentParams
    timings_s: dict[str, float]
    method: str = "euclidean"
    warnings: tuple[str, ...] = ()
    plane_rule: str | None = None
    finite_count: int | None = None
    camera: Intrinsics | None = None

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
            "method": self.method,
            "points": int(len(self.labels)),
            "in_range": int(np.count_nonzero(self.in_range)),
            "plane_inliers": self.plane_inlier_count,
            "plane_coefficients": None
            if self.plane_coefficients is None
            else [float(v) for v in self.plane_coefficients],
            "plane_rule": self.plane_rule,
            "clustered_points": int(np.count_nonzero(self.labels >= 0)),
            "clusters": [c.to_dict() for c in self.clusters],
            "timings_s": dict(self.timings_s),
            "warnings": list(self.warnings),
        }


def _cluster_infos(points: np.ndarray, labels: np.ndarray) -> list[ClusterInfo]:
    k = int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
    if k == 0:
        return []
    counts, sums, lo, hi = _kernels.label_stats(points, labels, k)  # one compiled pass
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
    """Segment ``cloud`` (see the module doc and :class:`SegmentParams`) with the method
    ``params.method`` names (:mod:`occlusion_cli.segment.methods`).

    Works on organized and unorganized clouds (methods that need an organized one raise
    :class:`~occlusion_cli.errors.SegmentationError` otherwise; ``auto`` falls back to
    Euclidean clustering); NaN points are never clustered. The range crop uses the z coordinate
    of the points as stored (the sensor's optical axis for camera-frame clouds);
    ``cloud.sensor_pose`` is not applied. Returns a :class:`Segmentation` over the N input
    points; ``Segmentation.method`` says which method ran.
    """
    params = params or SegmentParams()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    n = len(cloud)
    organized = cloud.shape is not None and params.voxel_m is None
    spec = resolve_method(params.method, organized)

    t = time.perf_counter()
    # Depth = z of the points' own frame, as PCL's PassThrough (and CORE) use it. The PCD
    # VIEWPOINT is not applied: PCL's writers set it inconsistently (office1.pcd says "rotated
    # 180 deg about x" while its points are plainly optical-frame, z = depth 1.8-5.4 m).
    in_range, n_finite = _kernels.range_mask_counted(cloud.points, params.min_range_m, params.max_range_m)
    range_idx = np.flatnonzero(in_range)
    # The in-range points as a new array, only where a step needs them (the voxel grid, the
    # full RANSAC); the lean plane fit reads them in place through the mask.
    lean_in_place = params.voxel_m is None and params.plane_method == "lean"
    pts = np.zeros((0, 3)) if lean_in_place else cloud.points[range_idx].astype(np.float64)
    timings["crop"] = time.perf_counter() - t

    # The working points: every input point (so an organized cloud stays an image), or the
    # voxel centroids; work_in_range marks those that passed the crop.
    t = time.perf_counter()
    colors = normals = None
    if params.voxel_m is not None:
        if len(pts):
            work, voxel_of = voxel_downsample(pts, params.voxel_m)
        else:
            work, voxel_of = np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        work_in_range = np.ones(len(work), dtype=bool)
        work_shape = None
    else:
        work = cloud.points  # as stored: MethodInput converts to float64 only if a method asks
        work_in_range = in_range
        work_shape = cloud.shape
        colors, normals = cloud.colors, cloud.normals
    timings["voxel"] = time.perf_counter() - t

    t = time.perf_counter()
    plane_coefficients = None
    plane_in_range = np.zeros(len(range_idx) if params.voxel_m is None else len(work), dtype=bool)
    plane_mask = np.zeros(n, dtype=bool)
    plane_rule = None
    fit_plane = fit_plane_lean if params.plane_method == "lean" else fit_plane_ransac
    if params.remove_plane and params.plane_selection != "dominant":
        # which plane is the support (segment/support.py), fitted on a sample of the in-range
        # points gathered from the frame as stored (removed is then over the frame)
        if lean_in_place:
            support = select_support_plane(
                cloud.points, params.plane_selection, params.plane_distance_m,
                params.plane_iterations, params.seed, fit=fit_plane, mask=in_range,
                mask_rows=range_idx,
            )
            if support is not None:
                plane_coefficients, plane_mask, plane_rule = (
                    support.coefficients, support.removed, support.rule)
        else:
            support = select_support_plane(
                work if params.voxel_m is not None else pts, params.plane_selection,
                params.plane_distance_m, params.plane_iterations, params.seed, fit=fit_plane,
            )
            if support is not None:
                plane_coefficients, plane_in_range, plane_rule = (
                    support.coefficients, support.removed, support.rule)
    elif params.remove_plane and lean_in_place:
        fit = fit_plane_lean(work, params.plane_distance_m, params.plane_iterations, params.seed,
                             mask=in_range)
        if fit is not None:
            plane_coefficients, plane_mask, plane_rule = fit.coefficients, fit.inliers, "dominant"
    elif params.remove_plane:
        fit_on = pts if params.voxel_m is None else work
        fit = fit_plane(fit_on, params.plane_distance_m, params.plane_iterations, params.seed)
        if fit is not None:
            plane_coefficients, plane_in_range, plane_rule = fit.coefficients, fit.inliers, "dominant"
    if params.voxel_m is None:
        if not lean_in_place:
            plane_mask[range_idx] = plane_in_range
        work_plane = plane_mask
    else:
        plane_mask[range_idx] = plane_in_range[voxel_of]
        work_plane = plane_in_range
    timings["plane"] = time.perf_counter() - t

    t = time.perf_counter()
    method_input = MethodInput(
        stored_points=work,
        kept=work_in_range & ~work_plane,
        shape=work_shape,
        params=params,
        colors=colors,
        normals=normals,
        plane=plane_coefficients,
    )
    # e.g. an organized lidar scan is no camera image: auto (or a method's own fallback) runs
    # what can, and Segmentation.method says which ran
    spec = runnable(spec, method_input, auto=params.method == AUTO)
    work_comp = np.asarray(spec.load()(method_input), dtype=np.int64)
    if work_comp.shape != (len(work),):
        raise SegmentationError(
            f"segmentation method {spec.name!r} returned {work_comp.shape} ids for "
            f"{len(work)} points"
        )
    work_comp[~method_input.kept] = -1
    if params.voxel_m is None:
        comp = work_comp
    else:
        comp = np.full(n, -1, dtype=np.int64)
        comp[range_idx] = work_comp[voxel_of]
    labels = order_labels(comp, params.min_cluster_size, params.max_cluster_size)
    timings["cluster"] = time.perf_counter() - t

    clusters = _cluster_infos(cloud.points, labels)
    warnings = [w for w in (range_crop_warning(cloud.points, in_range, params, n_finite),) if w]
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
        method=spec.name,
        warnings=tuple(warnings),
        plane_rule=plane_rule,
        finite_count=n_finite,
        camera=method_input.fitted_intrinsics() if work_shape is not None else None,
    )


# The crop is reported when it removes more than this fraction of the finite points.
CROP_WARNING_FRACTION = 0.5


def range_crop_warning(points: np.ndarray, in_range: np.ndarray, params: SegmentParams,
                       n_finite: int | None = None) -> str:
    """A message when the range crop removed most (> 50 %) of the finite points, naming the
    parameter (and its flag) that changes it; "" otherwise. ``points`` (N, 3), ``in_range``
    bool (N,), ``n_finite`` the number of finite points when the caller counted them."""
    kept = int(np.count_nonzero(in_range))
    if kept >= (1.0 - CROP_WARNING_FRACTION) * len(points):  # no need to count the finite ones
        return ""
    if n_finite is None:
        n_finite = _kernels.range_mask_counted(points, -math.inf, math.inf)[1]  # one compiled pass
    if n_finite == 0 or kept >= (1.0 - CROP_WARNING_FRACTION) * n_finite:
        return ""
    finite = _kernels.range_mask(points, -math.inf, math.inf)  # the message says where they went
    depth = np.asarray(points)[:, 2]  # counted where finite, without gathering those rows
    near = int(np.count_nonzero(finite & (depth < params.min_range_m)))
    far = int(np.count_nonzero(finite & (depth > params.max_range_m)))
    if near >= far:
        hint = (f"{near:,} are nearer than min_range_m = {params.min_range_m:g} m: lower it "
                f"(--min-range 0 for close tabletop recordings)")
    else:
        hint = f"{far:,} are farther than max_range_m = {params.max_range_m:g} m: raise it (--max-range)"
    return (f"the range crop kept only {kept:,} of {n_finite:,} finite points "
            f"({100.0 * kept / n_finite:.0f} %); {hint}")
