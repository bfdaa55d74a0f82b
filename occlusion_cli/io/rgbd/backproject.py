"""Depth images to organized point clouds, with the colour of a second camera registered to them.

:func:`backproject`: every pixel (u, v) with depth z becomes (x z, y z, z) in the depth camera's
optical frame, (x, y) the pixel's undistorted normalised direction
(:attr:`~occlusion_cli.io.rgbd.camera.CameraModel.rays`); pixels without depth are NaN, so the
cloud keeps the image's shape (row-major, ``shape = (height, width)``).

:func:`register_colors`: the colour of each point. When the colour image is registered to the
depth image (same frame, size and calibration: ``depth_registered``, ``aligned_depth_to_color``)
it is read at the same pixel. Otherwise, given the transform colour frame <- depth frame
(the extrinsics, from tf), each point is projected into the colour camera and takes the colour
of the nearest pixel; points the colour camera does not see (outside its image, or hidden
behind a nearer surface: more than :data:`OCCLUSION_MARGIN_M` + :data:`OCCLUSION_MARGIN_REL`
x depth behind the nearest point projected to that pixel) become NaN, so that no point
carries a colour that is not its own.
"""

from __future__ import annotations

import numpy as np

from occlusion_cli.io.rgbd.camera import CameraModel

#: A point is hidden from the colour camera when it lies this far behind the nearest point
#: seen at its colour pixel: 1 cm plus 2 % of its depth, about three depth-quantisation steps
#: of a structured-light sensor at 2 m (0.7 % of z per step at 2 m) and above its noise.
OCCLUSION_MARGIN_M = 0.01
OCCLUSION_MARGIN_REL = 0.02


def backproject(depth_m: np.ndarray, camera: CameraModel) -> np.ndarray:
    """(H*W, 3) float32 points in the camera's optical frame from (H, W) depth in metres
    (NaN = no depth), row-major; computed in float64."""
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth image is {depth.shape[1]}x{depth.shape[0]}, its camera's is "
                         f"{camera.width}x{camera.height}")
    rays = camera.rays
    points = np.empty((camera.height * camera.width, 3), dtype=np.float32)
    np.multiply(rays[..., 0], depth, out=points[:, 0].reshape(depth.shape), casting="same_kind")
    np.multiply(rays[..., 1], depth, out=points[:, 1].reshape(depth.shape), casting="same_kind")
    points[:, 2] = depth.reshape(-1)
    bad = ~np.isfinite(depth.reshape(-1))
    if camera.distortion:
        bad |= ~camera.ray_valid.reshape(-1)
    points[bad] = np.nan
    return points


def register_colors(
    points: np.ndarray,
    rgb: np.ndarray,
    color_camera: CameraModel,
    color_from_depth: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Colours (N, 3) uint8 of points (N, 3) in the depth optical frame, and which points the
    colour camera sees (N,) bool, by projection into ``rgb`` (Hc, Wc, 3) through the
    (4, 4) transform colour optical frame <- depth optical frame (see the module doc)."""
    pts = np.asarray(points, dtype=np.float64)
    t = np.eye(4) if color_from_depth is None else np.asarray(color_from_depth, dtype=np.float64)
    in_color = pts @ t[:3, :3].T + t[:3, 3]
    uv = color_camera.project(in_color)
    with np.errstate(invalid="ignore"):
        u = np.rint(uv[:, 0])
        v = np.rint(uv[:, 1])
        seen = (np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < color_camera.width)
                & (v >= 0) & (v < color_camera.height))
    index = np.full(len(pts), -1, dtype=np.int64)
    index[seen] = v[seen].astype(np.int64) * color_camera.width + u[seen].astype(np.int64)
    # z-buffer: the nearest point at each colour pixel; points well behind it are hidden.
    z = in_color[:, 2]
    nearest = np.full(color_camera.width * color_camera.height, np.inf)
    np.minimum.at(nearest, index[seen], z[seen])
    hidden = np.zeros(len(pts), dtype=bool)
    hidden[seen] = z[seen] > nearest[index[seen]] + OCCLUSION_MARGIN_M + OCCLUSION_MARGIN_REL * z[seen]
    seen &= ~hidden
    colors = np.zeros((len(pts), 3), dtype=np.uint8)
    flat = rgb.reshape(-1, 3)
    colors[seen] = flat[index[seen]]
    return colors, seen


__all__ = ["OCCLUSION_MARGIN_M", "OCCLUSION_MARGIN_REL", "backproject", "register_colors"]
