"""Quaternion <-> matrix conversions (occlusion_cli.io.transforms, on scipy's Rotation)
against an independent implementation written here: the textbook quaternion-to-matrix formula
and Shepperd's method for the inverse, including the half-turn rotations where each of
Shepperd's four branches is taken."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlusion_cli.io.transforms import matrix_to_quaternion, quaternion_to_matrix


def _reference_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _reference_quaternion(m: np.ndarray) -> np.ndarray:
    """Shepperd's method, w >= 0."""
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
    out = np.array(q)
    return out if out[3] >= 0 else -out


def test_random_rotations_match_the_reference() -> None:
    rng = np.random.default_rng(7)
    for q in rng.normal(size=(200, 4)):
        m = _reference_matrix(q)
        np.testing.assert_allclose(quaternion_to_matrix(q), m, atol=1e-12)
        np.testing.assert_allclose(matrix_to_quaternion(m), _reference_quaternion(m), atol=1e-12)


@pytest.mark.parametrize("axis", [None, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)])
def test_half_turns_take_every_branch(axis) -> None:
    # identity (trace branch) and a half turn about each axis (the diagonal branches)
    q_in = np.array([0.0, 0.0, 0.0, 1.0]) if axis is None else np.array([*axis, 0.0])
    m = _reference_matrix(q_in)
    q = matrix_to_quaternion(m)
    assert q[3] >= 0
    np.testing.assert_allclose(_reference_matrix(np.array(q)), m, atol=1e-12)


def test_invalid_quaternions_are_refused() -> None:
    for bad in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1e308, 1e308, 0, 0]):
        with pytest.raises(ValueError, match="invalid quaternion"):
            quaternion_to_matrix(bad)
