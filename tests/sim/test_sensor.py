"""The Xtion model: intrinsics, noise statistics, quantisation, field of view, range, occlusion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from occlusion_cli.errors import ConfigError
from occlusion_cli.sim.objects import ObjectInstance, ObjectMesh, Texture, box
from occlusion_cli.sim.scene import PlacedObject, Scene, yaw_pose
from occlusion_cli.sim.sensor import XtionSensor, look_at

EYE = np.array([0.0, 0.0, 1.0])
FORWARD = look_at(EYE, EYE + [1.0, 0.0, 0.0])  # camera at 1 m height looking along world +x


def _box_object(lo, hi, name="box", color=(200, 30, 30)) -> ObjectInstance:
    v, t = box(lo, hi)
    mesh = ObjectMesh(v, t, np.zeros(len(t), dtype=np.int32), (Texture(color),))
    return ObjectInstance(name, "cereal_box", mesh)


def _scene(*boxes) -> Scene:
    placed = [PlacedObject(i + 1, 5, b, yaw_pose(0, 0, 0)) for i, b in enumerate(boxes)]
    return Scene(placed, ["coffee_can", "paper_towel_roll", "shoe", "space_shuttle", "cereal_box"], floor=None)


def _wall(distance_m: float) -> Scene:
    return _scene(_box_object((distance_m, -6.0, -5.0), (distance_m + 0.05, 6.0, 7.0), "wall"))


def test_intrinsics_from_field_of_view():
    s = XtionSensor()
    assert s.fx == pytest.approx(320 / math.tan(math.radians(29)))  # 577.3 px
    assert s.fy == pytest.approx(240 / math.tan(math.radians(22.5)))  # 579.4 px
    # the outermost pixel centres are half a pixel inside the 58 x 45 degree frustum
    d = s.pixel_directions()
    assert math.degrees(math.atan(np.abs(d[:, 0]).max())) == pytest.approx(29.0, abs=0.06)
    assert math.degrees(math.atan(np.abs(d[:, 1]).max())) == pytest.approx(22.5, abs=0.06)


def test_output_is_an_organized_optical_frame_cloud():
    s = XtionSensor(width=160, height=120, dropout=0.0)
    frame = s.render(_wall(2.0), FORWARD, np.random.default_rng(0), stamp_ns=123)
    c = frame.cloud
    assert c.shape == (120, 160) and len(c) == 160 * 120
    assert c.points.dtype == np.float32 and c.colors.dtype == np.uint8
    assert c.fields["label"].dtype == np.uint32 and c.fields["class_id"].dtype == np.uint16
    assert np.array_equal(c.sensor_pose, np.eye(4)) and np.array_equal(c.world_pose, FORWARD)
    assert c.stamp_ns == 123
    pts = c.points.reshape(120, 160, 3)
    # optical frame: z forward, x grows to the right (columns), y grows downward (rows)
    assert np.nanmean(pts[:, :, 2]) == pytest.approx(2.0, abs=0.01)
    assert pts[60, 159, 0] > 0 > pts[60, 0, 0]
    assert pts[119, 80, 1] > 0 > pts[0, 80, 1]
    assert set(np.unique(c.fields["label"])) == {1}
    assert set(np.unique(c.fields["class_id"])) == {5}


@pytest.mark.parametrize("distance", [1.0, 2.0, 3.0])
def test_axial_noise_matches_nguyen_model(distance):
    """Measured sigma of a flat wall facing the camera vs sigma_z = 0.0012 + 0.0019 (z - 0.4)^2."""
    expected = 0.0012 + 0.0019 * (distance - 0.4) ** 2
    # Without quantisation the noise is the model's Gaussian: 76,800 samples give ~0.3 % error.
    s = XtionSensor(width=320, height=240, dropout=0.0, disparity_step_px=0.0)
    z = s.render(_wall(distance), FORWARD, np.random.default_rng(1)).cloud.points[:, 2].astype(np.float64)
    z = z[np.isfinite(z)]
    assert len(z) > 70000
    assert np.mean(z) == pytest.approx(distance, abs=3 * expected / math.sqrt(len(z)) + 1e-5)
    assert np.std(z) == pytest.approx(expected, rel=0.03)
    # With 1/8-pixel disparity quantisation: the exact std of a Gaussian depth rounded to the
    # disparity lattice, computed here from the normal CDF over each lattice cell.
    q = XtionSensor(width=320, height=240, dropout=0.0)
    zq = q.render(_wall(distance), FORWARD, np.random.default_rng(1)).cloud.points[:, 2].astype(np.float64)
    zq = zq[np.isfinite(zq)]
    fb = 320 / math.tan(math.radians(29)) * 0.075  # native VGA focal length x baseline
    k0 = fb / distance / 0.125
    ks = np.arange(math.floor(k0) - 40, math.ceil(k0) + 41)
    z_lattice = fb / (ks * 0.125)
    # cell of lattice point k: disparities in [(k - 1/2), (k + 1/2)) * step
    z_hi, z_lo = fb / ((ks - 0.5) * 0.125), fb / ((ks + 0.5) * 0.125)
    mass = norm.cdf(z_hi, distance, expected) - norm.cdf(z_lo, distance, expected)
    mean_ref = np.sum(mass * z_lattice) / mass.sum()
    std_ref = math.sqrt(np.sum(mass * (z_lattice - mean_ref) ** 2) / mass.sum())
    assert np.std(zq) == pytest.approx(std_ref, rel=0.04)
    assert np.std(zq) >= expected * 0.97  # quantisation never hides noise
    # every depth lies on the disparity lattice: fx * baseline / z is a multiple of 1/8 px
    steps = fb / zq / 0.125
    assert np.max(np.abs(steps - np.round(steps))) < 2e-3


def test_depth_step_grows_with_square_of_depth():
    s = XtionSensor()
    assert s.depth_step_m(1.0) == pytest.approx(0.125 / (577.29 * 0.075), rel=1e-4)  # ~2.9 mm
    assert s.depth_step_m(3.0) / s.depth_step_m(1.0) == pytest.approx(9.0)
    # the step belongs to the device, not to the chosen output resolution
    assert XtionSensor(width=160, height=120).depth_step_m(2.0) == pytest.approx(s.depth_step_m(2.0))


@pytest.mark.parametrize("distance,finite", [(0.7, False), (0.9, True), (3.3, True), (3.7, False)])
def test_range_limits(distance, finite):
    s = XtionSensor(width=80, height=60, dropout=0.0)
    z = s.render(_wall(distance), FORWARD, np.random.default_rng(2)).cloud.points[:, 2]
    if finite:
        assert np.isfinite(z).mean() > 0.95
        assert np.nanmin(z) >= 0.8 and np.nanmax(z) <= 3.5
    else:
        assert not np.isfinite(z).any()


def test_field_of_view_limits():
    s = XtionSensor(width=320, height=240, dropout=0.0)
    d = 2.0
    boxes = []
    # small cubes 2 m ahead at horizontal angles 26 (inside) and 32 degrees (outside the 29)
    for k, deg in enumerate((26.0, -26.0, 32.0, -32.0)):
        y = -d * math.tan(math.radians(deg))  # world y is left; image x is right
        boxes.append(_box_object((d, y - 0.02, 0.98), (d + 0.04, y + 0.02, 1.02), f"c{k}"))
    # and vertically 20 (inside) / 25 degrees (outside the 22.5) above the axis
    for k, deg in enumerate((20.0, 25.0)):
        z = 1.0 + d * math.tan(math.radians(deg))
        boxes.append(_box_object((d, -0.02, z - 0.02), (d + 0.04, 0.02, z + 0.02), f"v{k}"))
    frame = s.render(_scene(*boxes), FORWARD, np.random.default_rng(3))
    seen = set(np.unique(frame.cloud.fields["label"])) - {0}
    assert seen == {1, 2, 5}
    p = frame.cloud.points[frame.cloud.finite_mask()]
    assert np.all(np.abs(p[:, 0] / p[:, 2]) <= math.tan(math.radians(29.0)) + 1e-6)
    assert np.all(np.abs(p[:, 1] / p[:, 2]) <= math.tan(math.radians(22.5)) + 1e-6)
    assert set(frame.alone_pixels) == {1, 2, 5}  # objects outside the view are not "in view"


def _ray_hits_box(origins, dirs, lo, hi):
    """Slab test, written independently of the ray caster: (N,) bool."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.asarray(lo) - origins) / dirs
        t2 = (np.asarray(hi) - origins) / dirs
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return (tmax >= np.maximum(tmin, 0)) & (tmax > 0)


def test_hidden_points_never_appear():
    """A near box in front of a far wall: no far point in the near box's shadow."""
    s = XtionSensor(width=320, height=240, dropout=0.0)
    near_lo, near_hi = (1.2, -0.15, 0.8), (1.4, 0.1, 1.25)
    near = _box_object(near_lo, near_hi, "near")
    far = _box_object((2.5, -1.0, 0.3), (2.6, 1.0, 1.7), "far", color=(30, 200, 30))
    frame = s.render(_scene(near, far), FORWARD, np.random.default_rng(4))
    c = frame.cloud
    label = c.fields["label"]
    # the ray of each pixel, in world coordinates
    dirs = s.pixel_directions() @ FORWARD[:3, :3].T
    origins = np.broadcast_to(EYE, dirs.shape)
    blocked = _ray_hits_box(origins, dirs, near_lo, near_hi)
    valid = c.finite_mask()
    assert blocked.sum() > 1000
    assert np.all(label[blocked & valid] == 1)  # every return there is the near box
    assert not np.any((label == 2) & blocked)
    # and every far-box return is at the far box's depth, not somewhere in between
    far_z = c.points[(label == 2) & valid, 2]
    assert far_z.min() > 2.4
    # visibility bookkeeping: the near box is complete, the far wall partly hidden
    assert frame.visible_fraction(1) == pytest.approx(1.0)
    assert frame.visible_fraction(2) == pytest.approx(1 - blocked[_ray_hits_box(origins, dirs, (2.5, -1.0, 0.3), (2.6, 1.0, 1.7))].mean(), abs=0.01)


def test_colour_follows_the_surface_with_noise():
    s = XtionSensor(width=80, height=60, dropout=0.0, color_noise=3.0)
    c = s.render(_wall(2.0), FORWARD, np.random.default_rng(5)).cloud
    rgb = c.colors.astype(float)
    # A red wall lit from the camera: Lambertian shade = ambient + (1 - ambient) cos(incidence),
    # cos = 1 / |(x, y, 1)| for the pixel's ray against the wall's normal.
    cos = 1.0 / np.linalg.norm(s.pixel_directions(), axis=1)
    shade = 0.45 + 0.55 * cos
    for channel, base in enumerate((200, 30, 30)):
        residual = rgb[:, channel] - base * shade
        assert abs(residual.mean()) < 0.5
        assert 2.5 < residual.std() < 3.5


def test_missing_returns_are_nan_with_label_zero():
    s = XtionSensor(width=160, height=120, dropout=0.2)
    c = s.render(_wall(2.0), FORWARD, np.random.default_rng(6)).cloud
    lost = ~c.finite_mask()
    assert 0.17 < lost.mean() < 0.23
    assert np.all(np.isnan(c.points[lost]))
    assert np.all(c.fields["label"][lost] == 0) and np.all(c.fields["class_id"][lost] == 0)


def test_seeded_noise():
    s = XtionSensor(width=80, height=60)
    scene = _wall(2.0)
    a = s.render(scene, FORWARD, np.random.default_rng(7)).cloud
    b = s.render(scene, FORWARD, np.random.default_rng(7)).cloud
    c = s.render(scene, FORWARD, np.random.default_rng(8)).cloud
    assert np.array_equal(a.points, b.points, equal_nan=True) and np.array_equal(a.colors, b.colors)
    assert not np.array_equal(a.points, c.points, equal_nan=True)


def test_bad_parameters():
    with pytest.raises(ConfigError):
        XtionSensor(min_range_m=3.0, max_range_m=1.0)
    with pytest.raises(ConfigError):
        XtionSensor(width=1)
    with pytest.raises(ConfigError):
        XtionSensor().render(_wall(2.0), np.full((4, 4), np.nan), np.random.default_rng(0))
