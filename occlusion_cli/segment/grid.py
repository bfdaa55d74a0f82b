"""Euclidean clustering on the image grid of an organized cloud (the ``euclidean-grid``
segmentation method): PCL's strict-tolerance chaining, with the candidate neighbours of a pixel
restricted to the image instead of a 3-D search.

Two kept pixels are linked when their points are strictly closer than ``tolerance_m`` (the
test of :mod:`occlusion_cli.segment.euclidean`) and one is the first kept pixel met from the
other along one of the 8 image directions, skipping pixels that are not kept (NaN, out of
range, support plane) for at most ``tolerance_m * f / z`` steps: beyond that no two points of
a surface at depth z can be closer than the tolerance. Segments are the connected components.

What this changes against exact Euclidean clustering (counted on real frames in
tests/segment/test_grid.py): a link of the exact graph is missed only when its two points are
not on one image ray with nothing kept between them, and no chain of grid links joins them
either. On a surface seen by a depth camera every point's near neighbours are its adjacent
pixels, so this happens only across holes and occlusion gaps of irregular shape: a few small
fragments (tens of points) at segment borders, which the minimum segment size then drops or
leaves as separate small segments. The grid never links points that exact clustering keeps
apart (every link passes the same strict distance test), so grid segments are never merges
of exact ones: each grid segment lies inside one exact cluster.
"""

from __future__ import annotations

import logging

import numpy as np

from occlusion_cli.segment.methods import MethodInput

log = logging.getLogger(__name__)

# Longest gap (pixels) a link may bridge; tolerance * f / z reaches it only below 0.33 m for
# a 2 cm tolerance and a 525 px focal length.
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


def segment_euclidean_grid(inp: MethodInput) -> np.ndarray:
    """The ``euclidean-grid`` method: :func:`grid_components` at ``params.tolerance_m``.
    A cloud that is an image but not a pinhole camera's (an organized lidar scan) is clustered
    exactly instead (``euclidean``). Returns int64 (M,), -1 outside ``inp.kept``."""
    from occlusion_cli.features.grid_normals import estimate_intrinsics
    from occlusion_cli.segment.euclidean import segment_euclidean

    intrinsics = None if inp.shape is None else estimate_intrinsics(inp.points, inp.shape)
    if intrinsics is None or inp.shape is None:
        log.info("euclidean-grid: not a pinhole camera image; clustering exactly")
        return segment_euclidean(inp)
    return grid_components(inp.points, inp.kept, inp.shape, inp.params.tolerance_m, intrinsics.fx, intrinsics.fy)
