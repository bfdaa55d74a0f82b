"""The Asus Xtion Pro Live as the paper gives it (section V): one definition of its numbers.

Used as defaults by the range crop (segment), the visibility model of the closed loop (motion)
and the simulated sensor (sim), so that the three agree.
"""

from __future__ import annotations

WIDTH_PX = 640
HEIGHT_PX = 480
H_FOV_DEG = 58.0  # horizontal field of view, full angle
V_FOV_DEG = 45.0  # vertical field of view, full angle
MIN_RANGE_M = 0.8  # depth range, along the optical axis
MAX_RANGE_M = 3.5
