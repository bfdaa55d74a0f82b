"""The parameters of the segmentation pipeline (kept free of heavy imports, so that the CLI can
read their defaults without loading scipy)."""

from __future__ import annotations

import dataclasses
import math

from occlusion_cli import xtion
from occlusion_cli.errors import ConfigError

# Support-plane fitting: the lean RANSAC (default) or the full one (the exact reference).
PLANE_METHODS = ("lean", "ransac")
PLANE_SELECTIONS = ("dominant", "support")


@dataclasses.dataclass(frozen=True)
class SegmentParams:
    """Parameters of :func:`segment_cloud`; lengths in metres, sizes in input points.

    - ``min_range_m``, ``max_range_m``: keep points whose depth along the sensor's optical axis
      (the z coordinate of camera-frame points, as PCL's PassThrough on "z") is within these
      limits, inclusive. Default 0.8-3.5 m, the Asus
      Xtion's specified working range (closer returns are missing or unreliable). Tabletop
      recordings closer than 0.8 m (the PCL milk scene: 0.5-0.8 m) need ``min_range_m=0``.
    - ``voxel_m``: side of the voxel grid applied before plane fitting and clustering, or None
      (default) for no downsampling. Each input point takes its voxel's label.
    - ``remove_plane``: remove the dominant plane (the table or floor) before clustering.
    - ``plane_distance_m``: RANSAC inlier threshold (strict). Default 0.015 m, as CORE.
    - ``plane_iterations``: RANSAC hypotheses (at most). Default 1000: with a plane holding
      20 % of the points the chance of never drawing three of its points is 0.992**1000 = 3e-4.
    - ``plane_method``: ``"lean"`` (default: hypotheses scored on a 5,000-point sample by a
      compiled kernel, PCL's adaptive stop, refined on all points; a few ms, inliers equal to
      the full fit's on real frames, :func:`~occlusion_cli.segment.filters.fit_plane_lean`) or
      ``"ransac"`` (the exact reference, :func:`~occlusion_cli.segment.filters.fit_plane_ransac`).
    - ``seed``: RANSAC random seed; the same seed gives the same result.
    - ``tolerance_m``: Euclidean clustering tolerance; neighbours are *strictly* closer than
      this (PCL's radius search). Default 0.02 m: twice the Xtion's point spacing at 3.5 m
      (about 7 mm) plus its depth noise there, so far objects do not fall apart, while
      objects 2 cm apart stay separate.
    - ``min_cluster_size``, ``max_cluster_size``: clusters with fewer / more input points are
      dropped (label -1). Defaults 100 (a 10 cm object at 3.5 m still has ~200 points) and
      75,000 (CORE's upper limit; a quarter of a VGA frame is a wall, not an object).
      ``max_cluster_size=None`` means no upper limit. Sizes count input points, also when
      voxel downsampling is on, so the same limits work with and without it.
    - ``method``: the segmentation method that turns the kept points into segments, by its
      registered name (:mod:`occlusion_cli.segment.methods`): ``euclidean`` (the paper's,
      exact, with a spatial index; any cloud), ``euclidean-grid`` (the same clustering with
      neighbours looked up on the image of an organized camera cloud) or ``auto`` (default:
      the best method the cloud allows, ``euclidean-grid`` on organized clouds, ``euclidean``
      on others). Methods that need an organized cloud cannot be combined with ``voxel_m``.
    - ``plane_selection``: which plane is the support (:mod:`occlusion_cli.segment.support`):
      ``"dominant"`` (the largest plane and its inliers, as PCL and CORE) or ``"support"``
      (the largest plane with nothing beneath it, removed with everything beneath it and a
      noise margin above it; robust when the objects cover most of the view).
    - ``crease_chord_m``, ``crease_seed_sigmas``, ``crease_merge_sigmas``: the ``crease``
      method's chord (metres) and its seed and merge thresholds (depth-noise sigmas); see
      :mod:`occlusion_cli.segment.crease`.
    """

    min_range_m: float = xtion.MIN_RANGE_M
    max_range_m: float = xtion.MAX_RANGE_M
    voxel_m: float | None = None
    remove_plane: bool = True
    plane_distance_m: float = 0.015
    plane_iterations: int = 1000
    plane_method: str = "lean"
    seed: int = 0
    tolerance_m: float = 0.02
    min_cluster_size: int = 100
    max_cluster_size: int | None = 75_000
    method: str = "auto"
    plane_selection: str = "support"
    crease_chord_m: float = 0.01
    crease_seed_sigmas: float = 2.0
    crease_merge_sigmas: float = 2.0

    def __post_init__(self) -> None:
        def positive(name: str, value: float) -> None:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"segment: {name} must be a positive number, got {value!r}")

        for name in ("min_range_m", "max_range_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"segment: {name} must be a number >= 0, got {value!r}")
        if self.max_range_m <= self.min_range_m:
            raise ConfigError(
                f"segment: max_range_m ({self.max_range_m}) must exceed min_range_m ({self.min_range_m})"
            )
        if self.voxel_m is not None:
            positive("voxel_m", self.voxel_m)
        positive("plane_distance_m", self.plane_distance_m)
        positive("tolerance_m", self.tolerance_m)
        for name in ("plane_iterations", "min_cluster_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"segment: {name} must be an integer >= 1, got {value!r}")
        if self.max_cluster_size is not None and (
            not isinstance(self.max_cluster_size, int)
            or self.max_cluster_size < self.min_cluster_size
        ):
            raise ConfigError(
                f"segment: max_cluster_size ({self.max_cluster_size}) must be an integer "
                f">= min_cluster_size ({self.min_cluster_size})"
            )
        if self.plane_method not in PLANE_METHODS:
            raise ConfigError(
                f"segment: plane_method must be one of {', '.join(PLANE_METHODS)}, not {self.plane_method!r}"
            )
        if self.plane_selection not in PLANE_SELECTIONS:
            raise ConfigError(
                f"segment: plane_selection must be one of {', '.join(PLANE_SELECTIONS)}, "
                f"not {self.plane_selection!r}"
            )
        for name in ("crease_chord_m", "crease_seed_sigmas", "crease_merge_sigmas"):
            positive(name, getattr(self, name))
        self._check_method()
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"segment: seed must be an integer >= 0, got {self.seed!r}")

    def _check_method(self) -> None:
        from occlusion_cli.segment.methods import AUTO, get_method, method_names

        if self.method == AUTO:
            return
        if not isinstance(self.method, str) or self.method not in method_names():
            raise ConfigError(
                f"segment: unknown method {self.method!r} "
                f"(choices: {', '.join([*method_names(), AUTO])})"
            )
        if get_method(self.method).organized_only and self.voxel_m is not None:
            raise ConfigError(
                f"segment: method {self.method!r} works on the organized image and cannot "
                f"run after a voxel grid (voxel_m={self.voxel_m}); drop voxel_m or use "
                f"method 'euclidean'"
            )
