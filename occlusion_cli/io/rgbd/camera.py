"""The pinhole camera of a depth image, from its ``sensor_msgs/CameraInfo``, with lens distortion.

Pixel (u, v) (column, row; centres at integer coordinates, as in ROS and OpenCV) of a camera
with matrix K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] sees along the normalised direction
(x, y, 1); a depth image stores z along the optical axis (REP 118), so the point is
(x z, y z, z) in the camera's optical frame (z forward, x right, y down).

Which matrix (the ROS convention, ``image_pipeline``): a *raw* image (``image_raw``, ``image``,
anything not rectified) is described by K and the distortion coefficients D; a *rectified*
image (``image_rect*``) by the left 3 x 3 of the projection matrix P, without distortion.

Distortion: ``plumb_bob`` (k1 k2 p1 p2 k3) and ``rational_polynomial`` (k1 k2 p1 p2 k3 k4 k5 k6)
are undone per pixel (:meth:`CameraModel.rays`: the distortion model inverted by fixed-point
iteration, as OpenCV's ``undistortPoints``, to 1e-10 in normalised coordinates); any model
with all coefficients zero is a plain pinhole; other models with non-zero coefficients
(``equidistant``...) are refused. Binning and a region of interest are refused too: they
change which pixels K describes.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from occlusion_cli.io.rgbd.messages import CameraInfoMessage

#: Distortion models undone here, with how many coefficients each takes.
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}
_UNDISTORT_ITERATIONS = 100
_UNDISTORT_TOLERANCE = 1e-10


@dataclasses.dataclass(frozen=True)
class CameraModel:
    """A calibrated camera: image size (px), focal lengths and principal point (px),
    ``distortion`` ("" = none, else a key of :data:`DISTORTION_MODELS`) with its coefficients
    ``d`` (padded to the model's length), and the optical frame it describes."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: str = ""
    d: tuple[float, ...] = ()
    frame_id: str = ""

    @classmethod
    def from_camera_info(cls, info: CameraInfoMessage, *, rectified: bool = False) -> CameraModel:
        """The model of a CameraInfo message; ValueError saying why it cannot be used."""
        if info.width <= 0 or info.height <= 0:
            raise ValueError(f"CameraInfo has image size {info.width}x{info.height}")
        if info.binning_x > 1 or info.binning_y > 1:
            raise ValueError(f"CameraInfo has binning {info.binning_x}x{info.binning_y}, which occlude does not apply")
        x_off, y_off, roi_h, roi_w, _ = info.roi
        if (x_off or y_off or roi_h or roi_w) and (x_off, y_off, roi_h, roi_w) != (0, 0, info.height, info.width):
            raise ValueError(f"CameraInfo has a region of interest ({roi_w}x{roi_h} at {x_off},{y_off}), "
                             "which occlude does not apply")
        d: tuple[float, ...] = ()
        distortion = ""
        if rectified:
            fx, fy, cx, cy = info.p[0], info.p[5], info.p[2], info.p[6]
            skew = info.p[1]
        else:
            fx, fy, cx, cy = info.k[0], info.k[4], info.k[2], info.k[5]
            skew = info.k[1]
            distortion, d = _distortion(info.distortion_model, info.d)
        if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
            which = "P" if rectified else "K"
            raise ValueError(f"CameraInfo {which} has no usable focal length (fx {fx}, fy {fy}, cx {cx}, cy {cy})")
        if skew != 0:
            raise ValueError(f"CameraInfo has a skewed camera matrix (K[0][1] = {skew})")
        return cls(info.width, info.height, float(fx), float(fy), float(cx), float(cy), distortion, d,
                   info.frame_id.lstrip("/"))

    @property
    def k(self) -> np.ndarray:
        """The (3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def same_as(self, other: CameraModel, rtol: float = 1e-6) -> bool:
        """Whether ``other`` describes the same image geometry (size, K, distortion)."""
        if (self.width, self.height, self.distortion) != (other.width, other.height, other.distortion):
            return False
        mine = (self.fx, self.fy, self.cx, self.cy, *self.d)
        theirs = (other.fx, other.fy, other.cx, other.cy, *other.d)
        return all(math.isclose(a, b, rel_tol=rtol, abs_tol=1e-9) for a, b in zip(mine, theirs, strict=True))

    def describe(self) -> str:
        text = f"{self.width}x{self.height} fx {self.fx:.6g} fy {self.fy:.6g} cx {self.cx:.6g} cy {self.cy:.6g}"
        return text + (f" {self.distortion} {list(self.d)}" if self.distortion else "")

    # ---- geometry -----------------------------------------------------------------------

    @functools.cached_property
    def rays(self) -> np.ndarray:
        """(height, width, 2) float64: the normalised (x, y) each pixel sees, distortion
        undone; NaN where the inversion does not converge (far outside the calibrated field)."""
        u = np.arange(self.width, dtype=np.float64)
        v = np.arange(self.height, dtype=np.float64)
        xd = np.broadcast_to(((u - self.cx) / self.fx)[None, :], (self.height, self.width))
        yd = np.broadcast_to(((v - self.cy) / self.fy)[:, None], (self.height, self.width))
        out = np.empty((self.height, self.width, 2))
        if not self.distortion:
            out[..., 0], out[..., 1] = xd, yd
        else:
            x, y = undistort_normalized(xd, yd, self.distortion, self.d)
            out[..., 0], out[..., 1] = x, y
        out.setflags(write=False)
        return out

    @functools.cached_property
    def ray_valid(self) -> np.ndarray:
        """(height, width) bool: pixels whose ray is known (see :attr:`rays`)."""
        return np.isfinite(self.rays[..., 0]) & np.isfinite(self.rays[..., 1])

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates (u, v) of points (N, 3) in this camera's optical frame
        (distortion applied); NaN for points at or behind the camera."""
        pts = np.asarray(points, dtype=np.float64)
        z = pts[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            x = np.where(z > 0, pts[:, 0] / z, np.nan)
            y = np.where(z > 0, pts[:, 1] / z, np.nan)
        if self.distortion:
            x, y = distort_normalized(x, y, self.distortion, self.d)
        return np.stack([x * self.fx + self.cx, y * self.fy + self.cy], axis=1)


def _distortion(model: str, coefficients: tuple[float, ...]) -> tuple[str, tuple[float, ...]]:
    if not any(coefficients):
        return "", ()
    if not all(math.isfinite(c) for c in coefficients):
        raise ValueError(f"CameraInfo distortion coefficients are not finite: {list(coefficients)}")
    n = DISTORTION_MODELS.get(model)
    if n is None:
        supported = ", ".join(DISTORTION_MODELS)
        raise ValueError(f"distortion model {model!r} with coefficients {list(coefficients)} is not supported "
                         f"(supported: {supported}, or all-zero coefficients); record a rectified image instead")
    if len(coefficients) > n and any(coefficients[n:]):
        raise ValueError(f"{model} takes {n} coefficients, CameraInfo has {len(coefficients)}: {list(coefficients)}")
    d = tuple(coefficients[:n]) + (0.0,) * max(0, n - len(coefficients))
    return model, d


def _coefficients(model: str, d: tuple[float, ...]) -> tuple[float, ...]:
    k = (tuple(d) + (0.0,) * 8)[:8]
    if model == "plumb_bob":
        k = k[:5] + (0.0, 0.0, 0.0)
    return k  # k1 k2 p1 p2 k3 k4 k5 k6


def distort_normalized(x: np.ndarray, y: np.ndarray, model: str, d: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The OpenCV / ROS radial-tangential model: undistorted normalised (x, y) -> distorted."""
    k1, k2, p1, p2, k3, k4, k5, k6 = _coefficients(model, d)
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def undistort_normalized(xd: np.ndarray, yd: np.ndarray, model: str, d: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort_normalized` by fixed-point iteration (OpenCV's method); points
    where it does not converge (1e-10) are NaN."""
    k1, k2, p1, p2, k3, k4, k5, k6 = _coefficients(model, d)
    xd = np.asarray(xd, dtype=np.float64)
    yd = np.asarray(yd, dtype=np.float64)
    x, y = xd.copy(), yd.copy()
    with np.errstate(all="ignore"):
        for _ in range(_UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            inv_radial = (1 + r2 * (k4 + r2 * (k5 + r2 * k6))) / (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x = (xd - dx) * inv_radial
            y = (yd - dy) * inv_radial
        ex, ey = distort_normalized(x, y, model, d)
        bad = ~(np.abs(ex - xd) + np.abs(ey - yd) <= _UNDISTORT_TOLERANCE * (1 + np.abs(xd) + np.abs(yd)))
    x[bad] = np.nan
    y[bad] = np.nan
    return x, y


__all__ = ["DISTORTION_MODELS", "CameraModel", "distort_normalized", "undistort_normalized"]
