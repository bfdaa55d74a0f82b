"""Quaternion <-> matrix conversions (occlusion_cli.io.transforms) against an independent
implementation written here: the textbook quaternion-to-matrix formula and Shepperd's method for
the inverse, including the half-turn rotations where each of Shepperd's four branches is taken;
and the quaternion-to-matrix conversion, written out in numpy, against scipy's Rotation, which
it replaced, bit for bit."""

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


def test_quaternion_to_matrix_is_scipys_bit_for_bit() -> None:
    """The poses of every frame (a PCD's VIEWPOINT, a recording's poses) go through it: the
    numpy version must give scipy's very matrices, so no pose, track or table moves."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(11)
    scales = rng.choice([1e-3, 1.0, 1e3], size=5000)
    near_unit = rng.normal(size=(2000, 4)) * 1e-9 + np.array([0.0, 0.0, 0.0, 1.0])
    for q in np.r_[rng.normal(size=(5000, 4)) * scales[:, None], near_unit, [[0.0, 0.0, 0.7071067811865476, 0.7071067811865476]]]:
        checked = q / np.linalg.norm(q)  # as the function normalises it before scipy did
        np.testing.assert_array_equal(quaternion_to_matrix(q), Rotation.from_quat(checked).as_matrix())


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
