"""The aiming-point law of the paper (section III, eqs. 1-13), in the robot frame.

Object points are projected to the ground plane of the robot frame (x forward, y left; z is
dropped). From them: the centroid C, the convex hull, d_m = the distance from C to the farthest
object point, the aiming radius r = d_m + d_0, d = |CR| with R the robot (the origin), and the
aiming point A on the circle of radius r about C where the line from R is tangent to the circle
(cos(theta) = r / d, eq. 11):

    psi   = atan2(C_y, C_x)                  (eq. 7; atan2, so every quadrant is right)
    psi'  = psi + pi                         (eq. 8; the direction from C towards R)
    A     = C + rot(psi') [r cos theta, r sin theta]     (eqs. 1-3)
    V     = K_v |RA|                          (eq. 12)
    omega = K_w atan2(A_y, A_x)               (eq. 13)

``theta`` takes the sign of the circling direction: +1 circles counter-clockwise seen from above
(objects on the robot's left, where the paper's camera looks), -1 clockwise.

Two modes differ only in when d is replaced by r + r_0:

- ``"literal"``: the paper exactly, d := r + r_0 when d <= r (robot on or inside the circle).
  Measured (docs/motion.md, FINDINGS.md): from outside, the robot drives to the tangent point and
  stops there, because A -> R and V = K_v |RA| -> 0 as d -> r from above.
- ``"lookahead"`` (default): d := r + r_0 whenever d < r + r_0. The aiming point is then never
  less than theta_0 = acos(r / (r + r_0)) ahead of the robot around the circle, the look-ahead
  the paper's own r_0 rule gives inside the circle. It equals the literal law farther than
  r + r_0 from C and inside the circle, and makes A continuous across the circle (the literal A
  jumps at d = r), so the robot keeps circling at V = 2 K_v r sin(theta_0 / 2) > 0.
  It also gates the speed by the bearing alpha of A: V *= clip(2 cos(alpha), 0, 1), i.e. full
  speed while |alpha| <= 60 deg, turning in place when A is behind the robot (|alpha| >= 90
  deg). Without the gate a robot inside the circle and facing the objects drives into them
  while it turns round (measured: 3 mm from an object point, docs/motion.md). On the circle
  alpha = theta_0 / 2 (18 deg with the defaults), so the gate does not change the steady state.

Optional saturation clips V to [0, v_max] and omega to [-w_max, w_max] independently, like a
real base's velocity limits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from occlusion_cli.errors import MotionError

MODES = ("lookahead", "literal")
CENTROIDS = ("points", "hull")


@dataclasses.dataclass(frozen=True)
class AimingParams:
    """Every parameter of the law, with units.

    - ``k_v``: 1/s, V = k_v |RA| (m/s per metre).
    - ``k_w``: 1/s, omega = k_w * bearing of A (rad/s per rad).
    - ``d0_m``: clearance between the farthest object point and the circle, r = d_m + d0_m.
      The default 1.0 m keeps the nearest object beyond the Xtion's 0.8 m near limit.
    - ``r0_m``: the paper's offset: d := r + r0_m when the robot is inside (literal) or within
      r0_m of the circle (lookahead).
    - ``direction``: +1 counter-clockwise (objects on the left; matches the default +90 degree
      camera mount), -1 clockwise (camera on the right).
    - ``v_max_mps``: linear speed limit, m/s, or None for no limit. V is also kept >= 0.
    - ``w_max_rps``: turn-rate limit, rad/s, or None for no limit.
    - ``mode``: ``"lookahead"`` (default) or ``"literal"``; see the module docstring.
    - ``centroid``: ``"points"`` (mean of the projected object points, default) or ``"hull"``
      (area centroid of their convex hull: does not move when one face is sampled densely).
    """

    k_v: float = 0.5
    k_w: float = 1.0
    d0_m: float = 1.0
    r0_m: float = 0.3
    direction: int = 1
    v_max_mps: float | None = 0.5
    w_max_rps: float | None = 1.5
    mode: str = "lookahead"
    centroid: str = "points"

    def __post_init__(self) -> None:
        for name in ("k_v", "k_w", "d0_m", "r0_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise MotionError(f"AimingParams.{name} must be a finite number >= 0, got {value!r}")
        if self.r0_m <= 0:
            raise MotionError(f"AimingParams.r0_m must be > 0 (it keeps theta defined), got {self.r0_m}")
        for name in ("v_max_mps", "w_max_rps"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise MotionError(f"AimingParams.{name} must be > 0 or None, got {value!r}")
        if self.direction not in (1, -1):
            raise MotionError(f"AimingParams.direction must be +1 (ccw) or -1 (cw), got {self.direction!r}")
        if self.mode not in MODES:
            raise MotionError(f"AimingParams.mode must be one of {MODES}, got {self.mode!r}")
        if self.centroid not in CENTROIDS:
            raise MotionError(f"AimingParams.centroid must be one of {CENTROIDS}, got {self.centroid!r}")

    def replace(self, **changes: object) -> AimingParams:
        """A copy with some parameters changed (re-validated)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class AimingResult:
    """Everything the law computed for one frame, in the robot frame (metres, radians).

    - ``centroid``: C, shape (2,).
    - ``hull``: convex hull vertices, shape (H, 2), counter-clockwise; H = 1 or 2 when the
      points are a single point or collinear.
    - ``d_m``: distance from C to the farthest object point.
    - ``r``: aiming radius d_m + d_0.
    - ``d``: the true |CR|; ``d_used``: the d that entered eq. 11 (r + r_0 when replaced).
    - ``theta``: signed angle RCA (its sign is the circling direction).
    - ``aim``: A, shape (2,).
    - ``v``, ``omega``: commands after saturation (m/s, rad/s); ``v_raw``, ``omega_raw`` before
      saturation (``v_raw`` includes the lookahead mode's heading gate).
    - ``inside``: True when d <= r (on or inside the aiming circle).
    - ``n_points``: finite object points used.
    """

    centroid: np.ndarray
    hull: np.ndarray
    d_m: float
    r: float
    d: float
    d_used: float
    theta: float
    aim: np.ndarray
    v: float
    omega: float
    v_raw: float
    omega_raw: float
    inside: bool
    n_points: int


def ground_points(points: np.ndarray) -> np.ndarray:
    """Project object points to the ground plane: (N, 2) or (N, 3) -> finite (M, 2) float64.

    Rows with a non-finite x or y (invalid returns of organized clouds) are dropped.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise MotionError(f"object points must have shape (N, 2) or (N, 3), got {pts.shape}")
    xy = pts[:, :2]
    return xy[np.all(np.isfinite(xy), axis=1)]


def convex_hull_2d(points_xy: np.ndarray) -> np.ndarray:
    """Convex hull vertices of planar points (N, 2), counter-clockwise, shape (H, 2).

    Degenerate inputs are handled without Qhull errors: one distinct point gives H = 1,
    two distinct or collinear points give the two extreme points (H = 2).
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    if len(pts) == 0:
        raise MotionError("convex hull of no points")
    unique = np.unique(pts, axis=0)
    if len(unique) == 1:
        return unique
    extent = float(np.max(np.ptp(unique, axis=0)))
    if len(unique) >= 3:
        centred = unique - unique.mean(axis=0)
        # Collinear (or numerically so): the smaller singular value vanishes against the extent.
        singular = np.linalg.svd(centred, compute_uv=False)
        if singular[1] > 1e-9 * max(extent, 1e-300) * math.sqrt(len(unique)):
            from scipy.spatial import ConvexHull, QhullError

            try:
                hull = ConvexHull(unique)
                return unique[hull.vertices]
            except QhullError:
                pass  # fall through to the collinear case
    centred = unique - unique.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    t = centred @ axis
    return unique[[int(np.argmin(t)), int(np.argmax(t))]]


def polygon_centroid(hull: np.ndarray) -> np.ndarray:
    """Area centroid of a convex polygon (H, 2) in order; the mean of its vertices if H < 3."""
    if len(hull) < 3:
        return hull.mean(axis=0)
    x, y = hull[:, 0], hull[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-15:
        return hull.mean(axis=0)
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def object_extent(points_xy: np.ndarray, centroid: str = "points") -> tuple[np.ndarray, np.ndarray, float]:
    """Centroid C (2,), convex hull (H, 2) and d_m (metres, C to the farthest point) of
    finite ground-plane points (N, 2), N >= 1; ``centroid`` as in :class:`AimingParams`."""
    hull = convex_hull_2d(points_xy)
    centre = points_xy.mean(axis=0) if centroid == "points" else polygon_centroid(hull)
    return centre, hull, float(np.max(np.hypot(*(hull - centre).T)))


def _saturate(value: float, limit: float | None, lower: float | None) -> float:
    if limit is not None:
        value = min(value, limit)
    if lower is not None:
        value = max(value, lower)
    return value


def aiming_point(points_robot: np.ndarray, params: AimingParams | None = None) -> AimingResult:
    """Apply the law to object points given in the robot frame.

    ``points_robot``: shape (N, 2) or (N, 3), metres, robot frame (x forward, y left); z is
    ignored (ground projection). Non-finite rows are dropped; none left -> :class:`MotionError`.
    """
    params = params or AimingParams()
    xy = ground_points(points_robot)
    if len(xy) == 0:
        raise MotionError("no finite object points to aim at")
    centroid, hull, d_m = object_extent(xy, params.centroid)
    r = d_m + params.d0_m
    d = float(math.hypot(centroid[0], centroid[1]))
    inside = d <= r
    if params.mode == "literal":
        d_used = r + params.r0_m if inside else d
    else:
        d_used = max(d, r + params.r0_m)
    theta = params.direction * math.acos(min(1.0, r / d_used))
    psi = math.atan2(centroid[1], centroid[0])
    psi_prime = psi + math.pi
    angle = psi_prime + theta
    aim = centroid + r * np.array([math.cos(angle), math.sin(angle)])
    bearing = math.atan2(aim[1], aim[0])
    v_raw = params.k_v * float(math.hypot(aim[0], aim[1]))
    if params.mode == "lookahead":
        v_raw *= min(1.0, max(0.0, 2.0 * math.cos(bearing)))
    omega_raw = params.k_w * bearing
    v = _saturate(v_raw, params.v_max_mps, 0.0)
    w_max = params.w_max_rps
    omega = omega_raw if w_max is None else max(-w_max, min(w_max, omega_raw))
    return AimingResult(
        centroid=centroid,
        hull=hull,
        d_m=d_m,
        r=r,
        d=d,
        d_used=d_used,
        theta=theta,
        aim=aim,
        v=v,
        omega=omega,
        v_raw=v_raw,
        omega_raw=omega_raw,
        inside=inside,
        n_points=len(xy),
    )


def direction_for_mount(camera_yaw_rad: float) -> int:
    """The circling direction that keeps the objects on the camera's side: +1 (ccw) for a camera
    looking left (yaw in (0, pi)), -1 (cw) for one looking right.

    Raises :class:`MotionError` for a camera looking along the robot's x axis (no side)."""
    s = math.sin(camera_yaw_rad)
    if abs(s) < 1e-9:
        raise MotionError(
            f"a camera at yaw {math.degrees(camera_yaw_rad):.1f} deg looks along the driving "
            "direction: a circling robot cannot keep the objects in view; mount it sideways"
        )
    return 1 if s > 0 else -1
