"""Unit quaternions <-> rotation matrices: the one conversion every reader and writer uses.

Quaternions are ``(x, y, z, w)``, the order of ROS, tf and Foxglove; PCD's VIEWPOINT stores
``w x y z`` and its reader / writer reorder.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np


def quaternion_to_matrix(quaternion_xyzw: Iterable[float]) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w), normalised first.

    ValueError for a quaternion that is not 4 finite numbers or has (near) zero norm.
    """
    q = np.asarray(list(quaternion_xyzw), dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"invalid quaternion {q}")
    norm = float(np.linalg.norm(q))
    if norm < 1e-12:
        raise ValueError(f"invalid quaternion {q} (zero norm)")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (3, 3).

    Shepperd's method: the largest of trace and diagonal picks the formula, so no division by a
    small number. The matrix is assumed orthonormal (callers check when it matters).
    """
    m = np.asarray(rotation, dtype=np.float64)
    trace = float(np.trace(m))
    k = int(np.argmax([trace, m[0, 0], m[1, 1], m[2, 2]]))
    if k == 0:
        s = math.sqrt(1.0 + trace) * 2
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif k == 1:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif k == 2:
        s = math.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2]) * 2
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = math.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2]) * 2
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    sign = -1.0 if q[3] < 0 else 1.0  # q and -q are the same rotation: pick w >= 0
    x, y, z, w = (sign * float(v) for v in q)
    return x, y, z, w
