"""What a depth camera can see: a field of view and a depth range (no occlusion).

Used by the closed loop so that only the object points the camera could see feed the law each
step. The defaults are the Asus Xtion's (paper, section V): 58 x 45 degrees, 0.8-3.5 m. The
range is measured along the optical axis (depth z), as a depth camera reports it. Occlusion
between objects is not modelled here (the simulator's sensor model does that).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from occlusion_cli import xtion
from occlusion_cli.errors import MotionError
from occlusion_cli.motion.frames import CameraMount, transform_points, world_to_camera


@dataclasses.dataclass(frozen=True)
class FieldOfView:
    """Horizontal / vertical full angles (degrees) and depth range (metres) of the camera."""

    h_fov_deg: float = xtion.H_FOV_DEG
    v_fov_deg: float = xtion.V_FOV_DEG
    min_range_m: float = xtion.MIN_RANGE_M
    max_range_m: float = xtion.MAX_RANGE_M

    def __post_init__(self) -> None:
        if not (0 < self.h_fov_deg < 180 and 0 < self.v_fov_deg < 180):
            raise MotionError(f"field of view angles must lie in (0, 180) degrees: {self}")
        if not (0 <= self.min_range_m < self.max_range_m and math.isfinite(self.max_range_m)):
            raise MotionError(f"range must satisfy 0 <= min < max < inf: {self}")

    def mask_optical(self, points_optical: np.ndarray) -> np.ndarray:
        """Boolean mask (N,) of points (N, 3) in the optical frame (z forward) that are seen."""
        pts = np.asarray(points_optical, dtype=np.float64).reshape(-1, 3)
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        with np.errstate(invalid="ignore"):
            in_range = (z >= self.min_range_m) & (z <= self.max_range_m)
            in_h = np.abs(x) <= z * math.tan(math.radians(self.h_fov_deg) / 2)
            in_v = np.abs(y) <= z * math.tan(math.radians(self.v_fov_deg) / 2)
        return in_range & in_h & in_v

    def mask_world(
        self, points_world: np.ndarray, robot_pose: tuple[float, float, float] | np.ndarray, mount: CameraMount
    ) -> np.ndarray:
        """Boolean mask (N,) of world points (N, 3) the camera sees from ``robot_pose``."""
        return self.mask_optical(transform_points(world_to_camera(robot_pose, mount), points_world))
