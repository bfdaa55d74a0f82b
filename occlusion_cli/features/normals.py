"""Surface normals per point, computed once per frame and oriented toward the sensor.

A covariance descriptor needs a normal at every point of a segment. The normals are estimated
over a *support* set of points (by default every finite point; CORE's convention is the
range-filtered, plane-removed, NaN-free cloud) and only once per frame: a segment's normals
then see the same neighbourhoods whichever segment they end up in, and the cost is paid once
(CORE recomputed them for every cluster, about 2.2 s each).

Points outside the support, with non-finite coordinates, or with fewer than
``NormalParams.min_neighbours`` neighbours (the point itself included) get NaN normals, which
the descriptor drops explicitly. open3d silently writes (0, 0, 1) for such points, so the
neighbour count is checked here.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError
from occlusion_cli.features.normal_names import (
    DEFAULT_CENTRE_STEP_PX,
    DEFAULT_NORMAL_METHOD,
    DEFAULT_SAMPLE_HALF_PX,
    DEFAULT_SHARE_WITHIN_M,
    GRID_METHODS,
    NORMAL_METHODS,
)

if TYPE_CHECKING:
    from occlusion_cli.features.grid_normals import Intrinsics

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class NormalParams:
    """How normals are estimated.

    - ``method``: ``"radius"`` (every neighbour within ``radius_m``; PCL's and CORE's way),
      ``"knn"`` (the ``k`` nearest points) or ``"hybrid"`` (at most ``k`` within ``radius_m``;
      much faster on dense clouds); on organized camera clouds also ``"grid"`` (box sums over
      the image with a window of ``radius_m`` at each pixel's depth, shrunk at depth-change
      edges, as PCL's IntegralImageNormalEstimation) and ``"grid-segment"`` (the same box, over
      the pixels of the centre's own segment only). ``"grid-radius"`` is ``"radius"`` with the
      neighbours found through the image instead of a k-d tree (the same neighbourhood; its
      window scanned on a lattice of at most ``(2 * sample_half_px + 1)`` squared pixels), and
      ``"grid-radius-segment"`` the same over the points of the centre's own segment only. See
      :mod:`occlusion_cli.features.grid_normals`. A grid method on a cloud that is not an
      organized pinhole image (lidar, voxelised, moved frames) falls back to ``"radius"``.
    - ``radius_m``: neighbourhood radius in metres (radius, hybrid, grid). CORE uses 0.03 m.
    - ``k``: number of neighbours (knn) or the cap (hybrid).
    - ``min_neighbours``: fewer neighbours than this (point included) -> NaN normal. Three
      points are the fewest that define a plane (PCL returns NaN below that too).
    - ``depth_change_factor``: ``grid`` only: a depth step between 4-neighbour pixels larger
      than this times the depth is an edge that no window crosses (PCL's default, 0.02).
    - ``sample_half_px``: ``grid-radius`` only: each neighbourhood is scanned on a lattice of at
      most this many pixels either side of the centre (a uniform subsample of the radius
      neighbourhood: 8 gives at most 289 candidates where a 3 cm ball at 1 m holds about
      2,000 points); 0 scans every pixel, the exact radius neighbourhood.
    - ``centre_step_px``: ``grid-radius`` only: the pixels of each block of this many pixels
      square that belong to one segment share the normal of the block's first pixel (its ball
      centre a pixel or two away); 1 gives every pixel its own.
    - ``share_within_m``: with ``centre_step_px`` > 1, a block shares only where it spans at
      most this many metres (from its first pixel to its far corner, at its depth: the
      farthest any pixel's ball centre moves); ``None``: at every depth. Settings written
      before this existed load as ``None`` (what they were trained with).
    """

    method: str = DEFAULT_NORMAL_METHOD
    radius_m: float = 0.03
    k: int = 30
    min_neighbours: int = 3
    depth_change_factor: float = 0.02
    sample_half_px: int = DEFAULT_SAMPLE_HALF_PX
    centre_step_px: int = DEFAULT_CENTRE_STEP_PX
    share_within_m: float | None = DEFAULT_SHARE_WITHIN_M

    def __post_init__(self) -> None:
        if self.method not in NORMAL_METHODS:
            raise ConfigError(f"normal method must be one of {', '.join(NORMAL_METHODS)}, not {self.method!r}")
        if not (np.isfinite(self.radius_m) and self.radius_m > 0):
            raise ConfigError(f"normal radius must be a positive number of metres, not {self.radius_m}")
        if int(self.k) < 3:
            raise ConfigError(f"normal k must be at least 3, not {self.k}")
        if int(self.min_neighbours) < 3:
            raise ConfigError(f"min_neighbours must be at least 3, not {self.min_neighbours}")
        if not (np.isfinite(self.depth_change_factor) and self.depth_change_factor >= 0):
            raise ConfigError(f"depth_change_factor must be a number >= 0, not {self.depth_change_factor}")
        if isinstance(self.centre_step_px, bool) or int(self.centre_step_px) != self.centre_step_px \
                or self.centre_step_px < 1:
            raise ConfigError(f"centre_step_px must be a whole number >= 1, not {self.centre_step_px}")
        if self.share_within_m is not None and (
                isinstance(self.share_within_m, bool) or not (float(self.share_within_m) >= 0)):
            raise ConfigError(f"share_within_m must be a number of metres >= 0 or None, not {self.share_within_m}")
        if self.share_within_m is not None and np.isinf(self.share_within_m):
            object.__setattr__(self, "share_within_m", None)  # at every depth, one spelling (and valid JSON)
        if isinstance(self.sample_half_px, bool) or int(self.sample_half_px) != self.sample_half_px \
                or self.sample_half_px < 0:
            raise ConfigError(f"sample_half_px must be a whole number >= 0, not {self.sample_half_px}")

    @property
    def uses_grid(self) -> bool:
        """Whether the method works on the organized image grid."""
        return self.method in GRID_METHODS

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NormalParams:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown normal settings: {', '.join(sorted(unknown))}")
        data = dict(data)
        # written before these existed: what the model was trained with (every pixel its own
        # normal; blocks shared at every depth)
        data.setdefault("centre_step_px", 1)
        data.setdefault("share_within_m", None)
        return cls(**data)


def _has_enough_neighbours(points: np.ndarray, params: NormalParams) -> np.ndarray:
    """Boolean mask, shape (M,): whether each normal was estimated from at least
    ``min_neighbours`` support points (the point itself included).

    Only the ``min_neighbours`` nearest points within the radius are looked up, which is much
    cheaper than counting a dense radius neighbourhood.
    """
    n = len(points)
    need = int(params.min_neighbours)
    if params.method == "knn":
        return np.full(n, min(int(params.k), n) >= need)
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    dist, _ = tree.query(points, k=need, distance_upper_bound=params.radius_m)
    return np.isfinite(np.asarray(dist).reshape(n, need)[:, -1])


def estimate_normals(
    points: np.ndarray,
    params: NormalParams | None = None,
    viewpoint: np.ndarray | None = None,
    support: np.ndarray | None = None,
) -> np.ndarray:
    """Unit normals per point, oriented toward ``viewpoint``.

    Parameters
    ----------
    points : ndarray, shape (N, 3), metres
    params : NormalParams, default ``NormalParams()`` (radius 0.03 m)
    viewpoint : ndarray, shape (3,), metres, default the origin (the sensor of a camera-frame
        cloud). A normal n at p is flipped when ``dot(viewpoint - p, n) < 0``.
    support : ndarray of bool, shape (N,), optional
        The points normals are estimated over (and for). Default: every finite point.

    Returns
    -------
    ndarray, shape (N, 3), float64
        NaN rows for points outside the support, non-finite, or with too few neighbours.
    """
    import open3d as o3d

    params = _spatial(params or NormalParams())
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    mask = np.all(np.isfinite(pts), axis=1)
    if support is not None:
        support = np.asarray(support, dtype=bool)
        if support.shape != (len(pts),):
            raise ValueError(f"support must have shape ({len(pts)},), got {support.shape}")
        mask &= support
    normals = np.full(pts.shape, np.nan)
    index = np.flatnonzero(mask)
    if len(index) < params.min_neighbours:
        return normals
    sub = pts[index]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sub))
    search: Any
    if params.method == "radius":
        search = o3d.geometry.KDTreeSearchParamRadius(params.radius_m)
    elif params.method == "knn":
        search = o3d.geometry.KDTreeSearchParamKNN(int(params.k))
    else:
        search = o3d.geometry.KDTreeSearchParamHybrid(params.radius_m, int(params.k))
    pcd.estimate_normals(search, fast_normal_computation=False)
    est = np.asarray(pcd.normals, dtype=np.float64).copy()
    flip = np.einsum("ij,ij->i", vp - sub, est) < 0
    est[flip] *= -1.0
    est[~_has_enough_neighbours(sub, params)] = np.nan
    normals[index] = est
    return normals


def cloud_normals(
    cloud: PointCloud,
    params: NormalParams | None = None,
    support: np.ndarray | None = None,
    *,
    want: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> np.ndarray:
    """Normals of a cloud, oriented toward ``cloud.sensor_pose``'s translation.

    ``support`` (N,) bool: the points normals are estimated over (default every finite point).
    ``want`` (N,) bool: the points that need a normal (default the support); the grid methods
    compute only those, the spatial-index methods compute every support point.
    ``labels`` (N,) int: the segment of each point (needed by ``grid-segment``; negative = none).

    Returns ndarray, shape (len(cloud), 3), NaN where no normal was estimated.
    """
    params = params or NormalParams()
    n = len(cloud)
    if support is None:
        support = np.all(np.isfinite(cloud.points), axis=1)
    index = np.flatnonzero(support if want is None else (np.asarray(want, dtype=bool) & support))
    if not params.uses_grid or _intrinsics(cloud) is None:
        return estimate_normals(cloud.points, _spatial(params), cloud.sensor_pose[:3, 3], support)
    normals = np.full((n, 3), np.nan)
    normals[index] = cloud_normals_at(cloud, params, support, index, labels)
    return normals


def cloud_normals_at(
    cloud: PointCloud,
    params: NormalParams,
    support: np.ndarray,
    index: np.ndarray,
    labels: np.ndarray | None = None,
    *,
    camera: Intrinsics | None = None,
) -> np.ndarray:
    """Normals (k, 3) at the points ``index`` (k,) only, as :func:`cloud_normals` computes them
    (the grid methods never touch the rest of the frame; the spatial-index methods estimate
    over the whole support and return the rows of ``index``). ``camera``: the cloud's pinhole
    intrinsics when already fitted (``Segmentation.camera``), else they are fitted here."""
    viewpoint = cloud.sensor_pose[:3, 3]
    intrinsics = (camera if camera is not None else _intrinsics(cloud)) if params.uses_grid else None
    if intrinsics is None or cloud.shape is None:
        return estimate_normals(cloud.points, _spatial(params), viewpoint, support)[index]
    if params.method in ("grid-radius", "grid-radius-segment"):
        from occlusion_cli.features.grid_normals import radius_normals_at

        own = params.method == "grid-radius-segment"
        if own and labels is None:
            raise ValueError("grid-radius-segment normals need the segment labels")
        return radius_normals_at(
            cloud.points, cloud.shape, intrinsics, index, radius_m=params.radius_m, support=support,
            min_count=params.min_neighbours, sample_half_px=int(params.sample_half_px), viewpoint=viewpoint,
            labels=labels if own else None, centre_step_px=int(params.centre_step_px),
            share_within_m=None if params.share_within_m is None else float(params.share_within_m),
            segments=labels if params.centre_step_px > 1 else None,  # only block sharing reads them
        )
    from occlusion_cli.features.grid_normals import organized_normals_at

    if params.method == "grid-segment" and labels is None:
        raise ValueError("grid-segment normals need the segment labels")
    return organized_normals_at(
        cloud.points,
        cloud.shape,
        intrinsics,
        index,
        radius_m=params.radius_m,
        support=support,
        labels=labels,
        segment_windows=params.method == "grid-segment",
        depth_change_factor=params.depth_change_factor if params.method == "grid" else 0.0,
        min_count=params.min_neighbours,
        viewpoint=viewpoint,
    )


def _intrinsics(cloud: PointCloud) -> Any:
    """The cloud's pinhole intrinsics, or None when it is not an organized camera image."""
    from occlusion_cli.features.grid_normals import estimate_intrinsics

    return None if cloud.shape is None else estimate_intrinsics(cloud.points, cloud.shape)


_warned_fallback = False


def _spatial(params: NormalParams) -> NormalParams:
    """The spatial-index method that stands in for a grid method on clouds without a grid.
    Warns once per process: descriptors made this way differ from the grid descriptors of
    organized frames (a model trained on such clouds and used on camera frames sees both)."""
    global _warned_fallback
    if params.uses_grid:
        if not _warned_fallback:
            log.warning(
                "normals: a cloud is not an organized camera image, so %s normals fall back to radius "
                "normals (descriptors then differ from those of organized frames; see docs/performance.md)",
                params.method,
            )
            _warned_fallback = True
        return dataclasses.replace(params, method="radius")
    return params
