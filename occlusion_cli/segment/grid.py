"""Euclidean clustering on the image grid of an organized cloud (the ``euclidean-grid``
segmentation method): PCL's strict-tolerance chaining, with the candidate neighbours of a pixel
restricted to the image instead of a 3-D search.

Two kept pixels are linked when their points are strictly closer than ``tolerance_m`` (the
test of :mod:`occlusion_cli.segment.euclidean`) and either they are 8-neighbours, or both are
*border* pixels (a pixel with an 8-neighbour that is not kept -- NaN, out of range, support
plane -- or whose point is ``tolerance_m`` or more away) at most ``tolerance_m * f / z`` pixels
apart: further apart in the image, two points at depth z cannot be closer than the tolerance.
Segments are the connected components, found by union-find in one compiled pass.

What this changes against exact Euclidean clustering (counted on real frames in
tests/segment/test_grid.py): inside a surface, chains of neighbour links join whatever a
longer exact link would; a long link across a hole, a missing-depth gap or past a thin
occluder leaves its surface at a border pixel and lands on one, and those are all tested. An
exact link is missed only if it starts or ends at an interior pixel while no border-to-border
or neighbour chain joins the same two parts -- possible in principle, not seen on the 11 real
frames measured (identical partitions, office1's 1,113 clusters included). The grid never
links points that exact clustering keeps apart (every link passes the same strict distance
test), so each grid segment lies inside one exact cluster: grid segments are never merges.
"""

from __future__ import annotations

import logging

import numpy as np

from occlusion_cli.segment.methods import MethodInput

log = logging.getLogger(__name__)

# Longest link (pixels) between border pixels; tolerance * f / z reaches it only below 0.33 m
# for a 2 cm tolerance and a 525 px focal length.
MAX_GAP_PX = 32


def grid_components(
    points: np.ndarray, kept: np.ndarray, shape: tuple[int, int], tolerance_m: float,
    fx: float, fy: float,
) -> np.ndarray:
    """Component id per pixel (module doc): int64 (h * w,), 0..K-1 numbered by first pixel,
    -1 outside ``kept``. ``points`` (h * w, 3) metres, finite where ``kept`` (bool (h * w,))."""
    from occlusion_cli import _kernels

    h, w = shape
    xyz = np.ascontiguousarray(points, dtype=np.float64).reshape(h, w, 3)
    comp = _kernels.grid_components(xyz, np.asarray(kept).reshape(h, w), fx, fy, tolerance_m, MAX_GAP_PX)
    return comp.reshape(-1)


def accepts(inp: MethodInput) -> bool:
    """Whether ``inp`` is an organized image from a pinhole camera (so ``auto`` clusters an
    organized lidar scan with ``euclidean`` instead)."""
    return inp.intrinsics() is not None


def segment_euclidean_grid(inp: MethodInput) -> np.ndarray:
    """The ``euclidean-grid`` method: :func:`grid_components` at ``params.tolerance_m``.
    A cloud that is an image but not a pinhole camera's (an organized lidar scan) is clustered
    exactly instead (``euclidean``). Returns int64 (M,), -1 outside ``inp.kept``."""
    from occlusion_cli.segment.euclidean import segment_euclidean

    intrinsics = inp.intrinsics()
    if intrinsics is None or inp.shape is None:
        log.info("euclidean-grid: not a pinhole camera image; clustering exactly")
        return segment_euclidean(inp)
    return grid_components(inp.points, inp.kept, inp.shape, inp.params.tolerance_m, intrinsics.fx, intrinsics.fy)
