"""The Asus Xtion Pro Live as the paper gives it (section V): one definition of its numbers.

Used as defaults by the range crop (segment), the visibility model of the closed loop (motion)
and the simulated sensor (sim), so that the three agree.
"""

from __future__ import annotations

import math
from typing import Any

WIDTH_PX = 640
HEIGHT_PX = 480
H_FOV_DEG = 58.0  # horizontal field of view, full angle
V_FOV_DEG = 45.0  # vertical field of view, full angle
MIN_RANGE_M = 0.8  # depth range, along the optical axis
MAX_RANGE_M = 3.5

# Depth noise of Kinect-class structured-light sensors (not in the paper): axial noise
# sigma = a + b (z - z0)^2 (Nguyen, Izadi and Lovell 2012, incidence below 60 degrees) and the
# disparity quantisation of 1/8 pixel on the native 640-pixel image with a 7.5 cm baseline
# (depth step z^2 step / (f baseline): 2.9 mm at 1 m). The simulated sensor (sim/sensor.py)
# uses the same numbers; the segmentation's noise-scaled thresholds use depth_sigma_m.
NOISE_A_M = 0.0012
NOISE_B_PER_M = 0.0019
NOISE_Z0_M = 0.4
BASELINE_M = 0.075
DISPARITY_STEP_PX = 0.125
NATIVE_FX_PX = (WIDTH_PX / 2) / math.tan(math.radians(H_FOV_DEG / 2))  # 577.3 px


def depth_sigma_m(z_m: Any) -> Any:
    """Standard deviation (metres) of one depth reading at depth ``z_m`` (metres; scalar or
    array): the axial noise and the quantisation step's uniform error (step / sqrt(12))
    added in quadrature: 1.4 mm at 0.7 m, 2.1 mm at 1 m, 6.9 mm at 2 m. Returns an array of
    ``z_m``'s shape, float32 for float32 depths (ample for a noise level), else float64."""
    import numpy as np

    z = np.asarray(z_m)
    if z.dtype != np.float32:
        z = z.astype(np.float64)
    axial = NOISE_A_M + NOISE_B_PER_M * (z - NOISE_Z0_M) ** 2
    step = z**2 * DISPARITY_STEP_PX / (NATIVE_FX_PX * BASELINE_M)
    return np.sqrt(axial**2 + step**2 / 12.0)
