"""The aiming-point law against hand-worked geometry and the tangency property."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlusion_cli.errors import MotionError
from occlusion_cli.motion.law import AimingParams, aiming_point, convex_hull_2d, direction_for_mount

FREE = {"v_max_mps": None, "w_max_rps": None}


def test_robot_on_axis_single_point_hand_worked():
    # C = (3, 0), r = d0 = 1, d = 3: cos(theta) = 1/3, psi' = pi, A = C + (cos(pi+t), sin(pi+t)).
    res = aiming_point(np.array([[3.0, 0.0, 0.4]]), AimingParams(d0_m=1.0, **FREE))
    t = math.acos(1 / 3)
    assert res.d_m == 0.0 and res.r == pytest.approx(1.0) and res.d == pytest.approx(3.0)
    assert res.theta == pytest.approx(t)
    np.testing.assert_allclose(res.aim, [3 - 1 / 3, -math.sqrt(8) / 3], atol=1e-12)
    assert res.v == pytest.approx(0.5 * math.sqrt(8))  # K_v * sqrt(d^2 - r^2)
    assert res.omega == pytest.approx(math.atan2(-math.sqrt(8) / 3, 8 / 3))
    assert not res.inside
    # ccw circling passes the objects with them on the left: A lies to the right (y < 0).
    mirrored = aiming_point(np.array([[3.0, 0.0]]), AimingParams(d0_m=1.0, direction=-1, **FREE))
    np.testing.assert_allclose(mirrored.aim, [3 - 1 / 3, math.sqrt(8) / 3], atol=1e-12)


@pytest.mark.parametrize("mode", ["literal", "lookahead"])
def test_robot_inside_circle_uses_r_plus_r0(mode):
    # C = (0.5, 0), r = 1, d = 0.5 < r: d := 1.3, theta = acos(1/1.3), psi' = pi.
    res = aiming_point(np.array([[0.5, 0.0]]), AimingParams(d0_m=1.0, r0_m=0.3, mode=mode, **FREE))
    t = math.acos(1 / 1.3)
    assert res.inside and res.d_used == pytest.approx(1.3)
    np.testing.assert_allclose(res.aim, [0.5 - math.cos(t), -math.sin(t)], atol=1e-12)


def test_exactly_on_circle_and_just_outside():
    on = AimingParams(d0_m=1.0, mode="literal", **FREE)
    res = aiming_point(np.array([[1.0, 0.0]]), on)  # d == r: replaced (d <= r)
    t = math.acos(1 / 1.3)
    assert res.inside
    np.testing.assert_allclose(res.aim, [1 - math.cos(t), -math.sin(t)], atol=1e-12)
    # A hair outside, the literal tangent point sits on the robot: V ~ K_v sqrt(2 r eps) -> 0.
    eps = 1e-8
    lit = aiming_point(np.array([[1.0 + eps, 0.0]]), on)
    assert not lit.inside and lit.v < 1e-3
    look = aiming_point(np.array([[1.0 + eps, 0.0]]), on.replace(mode="lookahead"))
    # Lookahead keeps the same aim as from inside: continuous across the circle.
    np.testing.assert_allclose(look.aim, [1 + eps - math.cos(t), -math.sin(t)], atol=1e-7)
    assert look.v > 0.2


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("mode", ["literal", "lookahead"])
def test_tangency_outside_random_clusters(direction, mode):
    rng = np.random.default_rng(3)
    params = AimingParams(direction=direction, mode=mode, **FREE)
    for _ in range(50):
        centre = rng.uniform(-6, 6, 2)
        pts = centre + rng.normal(0, 0.2, (20, 2))
        res = aiming_point(pts, params)
        if res.d <= res.r + params.r0_m:
            continue
        ra = res.aim  # robot at the origin
        ca = res.aim - res.centroid
        assert np.linalg.norm(ca) == pytest.approx(res.r, rel=1e-12)
        assert abs(np.dot(ra, ca)) < 1e-9 * np.linalg.norm(ra) * np.linalg.norm(ca)
        # Sign of theta = circling direction: C on the left of R->A for ccw.
        cross = ra[0] * res.centroid[1] - ra[1] * res.centroid[0]
        assert np.sign(cross) == direction


def test_centroid_behind_robot_needs_atan2():
    # psi = atan(Cy/Cx) would give 0 for C = (-3, 0); atan2 gives pi, and A stays tangent.
    res = aiming_point(np.array([[-3.0, 0.0]]), AimingParams(d0_m=1.0, **FREE))
    assert np.dot(res.aim, res.aim - res.centroid) == pytest.approx(0.0, abs=1e-12)
    assert res.aim[0] < -2.0


def test_hull_and_d_m_degenerate_and_regular():
    assert len(convex_hull_2d(np.array([[1.0, 2.0]] * 4))) == 1
    two = convex_hull_2d(np.array([[0.0, 0.0], [1.0, 1.0]]))
    assert len(two) == 2
    line = np.column_stack((np.arange(5.0) + 2, np.full(5, 1.0)))
    hull = convex_hull_2d(line)
    assert sorted(hull[:, 0]) == [2.0, 6.0]
    res = aiming_point(line, AimingParams(d0_m=0.5))
    assert res.d_m == pytest.approx(2.0) and res.r == pytest.approx(2.5)
    square = np.array([[4, 1], [4, -1], [6, 1], [6, -1], [5, 0], [5.2, 0.3]], dtype=float)
    sq = aiming_point(square, AimingParams(centroid="hull"))
    assert len(sq.hull) == 4
    np.testing.assert_allclose(sq.centroid, [5, 0], atol=1e-12)
    assert sq.d_m == pytest.approx(math.sqrt(2))


def test_saturation_and_gate():
    far = np.array([[10.0, 0.0]])
    res = aiming_point(far, AimingParams(v_max_mps=0.3, w_max_rps=0.1))
    assert res.v == 0.3 and res.v_raw > 0.3
    assert res.omega == pytest.approx(-0.1) and res.omega_raw < -0.1
    # Objects behind: A behind the robot; lookahead turns in place, literal drives on.
    behind = np.array([[-3.0, 0.2]])
    assert aiming_point(behind, AimingParams(**FREE)).v == 0.0
    assert aiming_point(behind, AimingParams(mode="literal", **FREE)).v > 1.0


def test_bad_input_and_params():
    with pytest.raises(MotionError):
        aiming_point(np.full((3, 3), np.nan))
    with pytest.raises(MotionError):
        aiming_point(np.zeros((3, 4)))
    for bad in ({"k_v": -1}, {"r0_m": 0}, {"direction": 0}, {"mode": "x"}, {"v_max_mps": 0}):
        with pytest.raises(MotionError):
            AimingParams(**bad)
    pts = np.array([[3.0, 0.0], [np.nan, 1.0]])
    assert aiming_point(pts).n_points == 1


def test_direction_for_mount():
    assert direction_for_mount(math.pi / 2) == 1
    assert direction_for_mount(-math.pi / 2) == -1
    with pytest.raises(MotionError):
        direction_for_mount(0.0)
