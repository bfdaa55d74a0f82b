"""Quaternion <-> matrix conversions against scipy's Rotation (an independent implementation),
including the half-turn rotations where each of Shepperd's four branches is taken."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlusion_cli.io.rotation import matrix_to_quaternion, quaternion_to_matrix


def test_random_rotations_match_scipy() -> None:
    rng = np.random.default_rng(7)
    for q in rng.normal(size=(200, 4)):
        np.testing.assert_allclose(quaternion_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)
        expected = Rotation.from_quat(q).as_quat()  # (x, y, z, w), unit
        expected = expected if expected[3] >= 0 else -expected
        np.testing.assert_allclose(matrix_to_quaternion(Rotation.from_quat(q).as_matrix()), expected, atol=1e-12)


@pytest.mark.parametrize("axis", [None, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)])
def test_half_turns_take_every_branch(axis) -> None:
    # identity (trace branch) and a half turn about each axis (the diagonal branches)
    rot = Rotation.identity() if axis is None else Rotation.from_rotvec(math.pi * np.array(axis))
    q = matrix_to_quaternion(rot.as_matrix())
    assert q[3] >= 0
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), rot.as_matrix(), atol=1e-12)


def test_invalid_quaternions_are_refused() -> None:
    for bad in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0]):
        with pytest.raises(ValueError, match="invalid quaternion"):
            quaternion_to_matrix(bad)
