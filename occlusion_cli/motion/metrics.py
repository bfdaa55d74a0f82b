"""How well a trajectory circles a set of objects: angle swept, time to a full circle, closest
approach, distance to the aiming circle, steady-state error.

All inputs in the world frame: poses (T, 3) as (x_m, y_m, yaw_rad), stamps in integer
nanoseconds, the circle's centre (2,) and radius in metres, object points (N, 2) or (N, 3).
"""

from __future__ import annotations

import math

import numpy as np

from occlusion_cli.errors import MotionError

DEFAULT_BAND_M = 0.05


def radial_errors(poses: np.ndarray, center_xy: np.ndarray, radius_m: float) -> np.ndarray:
    """Signed distance of each robot position to the circle, (T,): |R - C| - r (m, > 0 outside)."""
    xy = np.asarray(poses, dtype=np.float64)[:, :2]
    return np.hypot(*(xy - np.asarray(center_xy, dtype=np.float64)).T) - radius_m


def swept_angles(poses: np.ndarray, center_xy: np.ndarray) -> np.ndarray:
    """Unwrapped polar angle of the robot about C relative to the start, (T,), radians (ccw > 0)."""
    d = np.asarray(poses, dtype=np.float64)[:, :2] - np.asarray(center_xy, dtype=np.float64)
    angles = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return angles - angles[0]


def time_to_band(errors_m: np.ndarray, times_s: np.ndarray, band_m: float) -> float | None:
    """First time after which |error| <= band_m until the end; None if the run ends outside."""
    outside = np.flatnonzero(np.abs(errors_m) > band_m)
    if len(outside) == 0:
        return float(times_s[0])
    last = int(outside[-1])
    return None if last + 1 >= len(errors_m) else float(times_s[last + 1])


def circling_metrics(
    poses: np.ndarray,
    stamps_ns: np.ndarray,
    center_xy: np.ndarray,
    radius_m: float,
    objects_xy: np.ndarray | None = None,
    band_m: float = DEFAULT_BAND_M,
) -> dict[str, object]:
    """Summary of a circling run (JSON-ready dict; None where a value is not defined).

    - ``swept_angle_deg``: signed angle swept about C (ccw > 0).
    - ``full_circle_time_s``: time from the start until |swept| first reaches 360 deg, or None.
    - ``closest_approach_m``: smallest distance from the robot centre to any object point.
    - ``distance_to_circle_mean_m`` / ``_std_m``: mean and std of |(|RC| - r)| over the run.
    - ``time_to_band_s``: first time after which the robot stays within ``band_m`` of the
      circle until the end (None if it ends outside).
    - ``steady_state_error_m`` / ``steady_state_std_m``: mean and std of the signed radial
      error over the last quarter of the run (negative = inside the circle).
    - ``one_direction_after_band``: True if the angle about C never decreases (ccw runs) or
      never increases (cw runs) after entering the band; None without a band entry.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    if len(poses) == 0 or len(poses) != len(stamps):
        raise MotionError(f"need as many poses as stamps (> 0), got {len(poses)} and {len(stamps)}")
    times = (stamps - stamps[0]).astype(np.float64) * 1e-9
    errors = radial_errors(poses, center_xy, radius_m)
    swept = swept_angles(poses, center_xy)
    full = np.flatnonzero(np.abs(swept) >= 2 * math.pi)
    closest = None
    if objects_xy is not None and len(objects_xy):
        from scipy.spatial import cKDTree

        tree = cKDTree(np.asarray(objects_xy, dtype=np.float64)[:, :2])
        closest = float(tree.query(poses[:, :2])[0].min())
    tail = errors[-max(1, len(errors) // 4) :]
    t_band = time_to_band(errors, times, band_m)
    one_direction = None
    if t_band is not None:
        after = swept[times >= t_band]
        steps = np.diff(after)
        sign = 1.0 if swept[-1] >= 0 else -1.0
        one_direction = bool(np.all(sign * steps >= -1e-12))
    return {
        "steps": int(len(poses)),
        "duration_s": float(times[-1]),
        "radius_m": float(radius_m),
        "center_xy": [float(v) for v in center_xy],
        "swept_angle_deg": float(math.degrees(swept[-1])),
        "full_circle_time_s": float(times[full[0]]) if len(full) else None,
        "closest_approach_m": closest,
        "distance_to_circle_mean_m": float(np.abs(errors).mean()),
        "distance_to_circle_std_m": float(np.abs(errors).std()),
        "band_m": float(band_m),
        "time_to_band_s": t_band,
        "steady_state_error_m": float(tail.mean()),
        "steady_state_std_m": float(tail.std()),
        "one_direction_after_band": one_direction,
    }
