"""Closed loop: unicycle integration, convergence to the circle, the literal law's stop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlusion_cli.errors import MotionError
from occlusion_cli.motion.frames import CameraMount, transform_points, world_to_camera
from occlusion_cli.motion.law import AimingParams
from occlusion_cli.motion.metrics import circling_metrics, radial_errors
from occlusion_cli.motion.simulate import object_points, simulate, unicycle_step
from occlusion_cli.motion.visibility import FieldOfView

BAND_M = 0.05  # documented band (docs/motion.md)
SETTLE_S = 15.0  # measured worst case 8.9 s from up to 3 m outside


def three_boxes() -> np.ndarray:
    """Outlines of three small boxes (0.08-0.12 m) around the origin, three heights."""
    parts = []
    for cx, cy, s in ((0.15, 0.1, 0.1), (-0.1, -0.12, 0.12), (-0.12, 0.15, 0.08)):
        t = np.linspace(-s / 2, s / 2, 6)
        edge = np.concatenate([np.c_[t, np.full(6, -s / 2)], np.c_[t, np.full(6, s / 2)],
                               np.c_[np.full(6, -s / 2), t], np.c_[np.full(6, s / 2), t]])
        for z in (0.05, 0.25):
            parts.append(np.c_[edge + [cx, cy], np.full(len(edge), z)])
    return np.concatenate(parts)


def test_unicycle_exact_circle_and_line():
    pose = np.array([1.0, 0.0, math.pi / 2])
    for _ in range(100):
        pose = unicycle_step(pose, 1.0, 1.0, 2 * math.pi / 100)
    np.testing.assert_allclose(pose[:2], [1.0, 0.0], atol=1e-12)  # unit circle about the origin
    np.testing.assert_allclose(unicycle_step(np.zeros(3), 2.0, 0.0, 0.5), [1.0, 0.0, 0.0])


def test_literal_law_stops_on_the_circle_lookahead_keeps_circling():
    # Robot on the tangent line, heading for the tangent point (0, -r): A stays dead ahead,
    # omega = 0 and V = K_v |RA| decays like exp(-K_v t): it never gets round (FINDINGS.md).
    obj = np.array([[0.0, 0.0, 0.1]])
    params = AimingParams(d0_m=0.6, r0_m=0.3, mode="literal")
    start = (-2.0, -0.6, 0.0)
    lit = simulate(obj, start, params, n_steps=900)
    m = circling_metrics(lit.poses, lit.stamps_ns, [0.0, 0.0], 0.6)
    assert lit.commands[-1, 0] < 1e-4
    assert abs(m["swept_angle_deg"]) < 90.0
    look = simulate(obj, start, params.replace(mode="lookahead"), n_steps=900)
    m2 = circling_metrics(look.poses, look.stamps_ns, [0.0, 0.0], 0.6)
    assert m2["swept_angle_deg"] > 360.0 and look.commands[-1, 0] > 0.1


def test_convergence_from_random_starts_outside_and_inside():
    obj = three_boxes()
    centre = obj[:, :2].mean(axis=0)
    d_m = float(np.max(np.hypot(*(obj[:, :2] - centre).T)))
    params = AimingParams()
    r = d_m + params.d0_m
    rng = np.random.default_rng(2024)
    for i in range(8):
        inside = i % 2 == 1
        d = rng.uniform(d_m + 0.4, r) if inside else rng.uniform(r + 0.05, r + 3.0)
        a, heading = rng.uniform(-math.pi, math.pi, 2)
        start = (centre[0] + d * math.cos(a), centre[1] + d * math.sin(a), heading)
        res = simulate(obj, start, params, n_steps=900, keep_visible=False)
        m = circling_metrics(res.poses, res.stamps_ns, centre, r, obj[:, :2], band_m=BAND_M)
        assert m["time_to_band_s"] is not None and m["time_to_band_s"] <= SETTLE_S, (start, m)
        t = (res.stamps_ns - res.stamps_ns[0]) * 1e-9
        assert np.all(np.abs(radial_errors(res.poses, centre, r)[t >= SETTLE_S]) <= BAND_M)
        assert m["one_direction_after_band"] is True and m["swept_angle_deg"] > 360.0  # ccw
        assert m["closest_approach_m"] > 0.25, (start, m)


def test_field_of_view_feeds_only_what_the_camera_sees():
    obj = three_boxes() + [2.0, 1.0, 0.0]
    fov = FieldOfView()
    res = simulate(obj, (2.0, -1.0, 0.0), AimingParams(), n_steps=300, fov=fov)
    mount = CameraMount()
    seen_any = 0
    for rec in res.records:
        if len(rec.visible_world):
            seen_any += 1
            optical = transform_points(world_to_camera(rec.pose, mount), rec.visible_world)
            assert np.all(optical[:, 2] >= 0.8) and np.all(optical[:, 2] <= 3.5)
            assert np.all(np.abs(np.arctan2(optical[:, 0], optical[:, 2])) <= math.radians(29) + 1e-9)
        else:
            assert rec.status in ("memory", "lost")
    assert seen_any > 0


def test_nothing_visible_stands_still_and_stop_rule():
    obj = np.array([[5.0, 0.0, 0.1]])  # straight ahead: a sideways camera never sees it
    res = simulate(obj, (0.0, 0.0, 0.0), n_steps=30, fov=FieldOfView())
    assert all(r.status == "lost" for r in res.records)
    np.testing.assert_allclose(res.poses[-1], [0.0, 0.0, 0.0])
    with pytest.raises(MotionError):
        simulate(obj, (0, 0, 0), on_lost="pray")


def test_object_points_segments_and_errors():
    seg = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    pts = object_points(seg, spacing_m=0.25)
    assert len(pts) == 5 and np.allclose(pts[:, 2], 0.0)
    np.testing.assert_allclose(pts[:, 0], [0, 0.25, 0.5, 0.75, 1.0])
    with pytest.raises(MotionError):
        object_points(np.empty((0, 3)))
    with pytest.raises(MotionError):
        object_points(np.array([[np.nan, 0.0]]))


def test_controller_memory_hold_stop_rules():
    # Points seen from pose a, then nothing from pose b: "memory" must aim at the same world
    # points as seen from b (computed here by hand through the frames), "hold" repeats a's
    # command, "stop" gives zero; before anything was seen every rule stands still.
    from occlusion_cli.motion.frames import robot_pose_matrix, world_to_robot
    from occlusion_cli.motion.law import aiming_point
    from occlusion_cli.motion.simulate import AimingController

    world = three_boxes() + [2.0, 1.0, 0.0]
    a, b = np.array([0.5, -1.0, 0.3]), np.array([1.2, -0.8, 0.9])
    seen_a = transform_points(world_to_robot(a), world)
    expect_a = aiming_point(seen_a, AimingParams())
    expect_b = aiming_point(transform_points(world_to_robot(b), world), AimingParams())
    for rule in ("memory", "hold", "stop"):
        c = AimingController(AimingParams(), rule)
        first = c.decide(np.empty((0, 3)), a)
        assert (first.v, first.omega, first.status, first.law) == (0.0, 0.0, "lost", None)
        assert np.all(np.isnan(first.aim_world)) and first.seen_world.shape == (0, 3)
        ok = c.decide(seen_a, a)
        assert ok.status == "ok" and (ok.v, ok.omega) == pytest.approx((expect_a.v, expect_a.omega))
        np.testing.assert_allclose(ok.seen_world, world, atol=1e-12)
        np.testing.assert_allclose(robot_pose_matrix(a)[:2, :2] @ expect_a.aim + a[:2], ok.aim_world, atol=1e-12)
        blind = c.decide(np.empty((0, 3)), b)
        if rule == "memory":
            assert blind.status == "memory"
            assert (blind.v, blind.omega) == pytest.approx((expect_b.v, expect_b.omega), abs=1e-12)
        else:
            assert blind.status == "lost" and blind.law is None
            assert (blind.v, blind.omega) == ((ok.v, ok.omega) if rule == "hold" else (0.0, 0.0))


def test_closed_loop_calls_perceive_at_the_recorded_pose_and_stamp():
    # A perceive callback that sees one fixed world point: the loop must ask it at the pose
    # and stamp it records, and integrate the recorded command to the next pose.
    from occlusion_cli.motion.frames import world_to_robot
    from occlusion_cli.motion.simulate import closed_loop

    target = np.array([[1.0, 2.0, 0.1]])
    calls = []

    def perceive(step, stamp_ns, pose):
        calls.append((step, stamp_ns, pose.copy()))
        return transform_points(world_to_robot(pose), target), f"obs{step}"

    steps = closed_loop(perceive, (0.0, 0.0, 0.0), AimingParams(), n_steps=5, rate_hz=4.0, start_stamp_ns=10)
    assert [s.stamp_ns for s in steps] == [10, 250_000_010, 500_000_010, 750_000_010, 1_000_000_010]
    assert [s.observation for s in steps] == [f"obs{k}" for k in range(5)]
    for (k, stamp, pose), s in zip(calls, steps, strict=True):
        assert (k, stamp) == (s.step, s.stamp_ns)
        np.testing.assert_array_equal(pose, s.pose)
    for s, nxt in zip(steps, steps[1:], strict=False):
        np.testing.assert_allclose(unicycle_step(s.pose, s.decision.v, s.decision.omega, 0.25), nxt.pose, atol=1e-12)
    assert steps[0].decision.v > 0
    with pytest.raises(MotionError):
        closed_loop(perceive, (0.0, np.nan, 0.0), n_steps=2, rate_hz=4.0)
