"""The procedural object library: sizes, seeding, shapes and textures."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from occlusion_cli.errors import ConfigError
from occlusion_cli.sim.objects import Texture, class_names, convex_hull_2d, make_object

# Real-world size ranges (metres) of each class, from the module's documented table:
# (axis extents that must fall in the ranges, with 1 mm slack).
SIZE_CHECKS = {
    "coffee_can": {"diameter_m": (0.100, 0.155), "height_m": (0.120, 0.180)},
    "paper_towel_roll": {"outer_diameter_m": (0.110, 0.140), "height_m": (0.22, 0.28)},
    "shoe": {"length_m": (0.24, 0.31), "width_m": (0.085, 0.110), "height_m": (0.09, 0.13)},
    "space_shuttle": {"length_m": (0.22, 0.34)},
    "cereal_box": {"height_m": (0.25, 0.33), "width_m": (0.17, 0.22), "depth_m": (0.05, 0.08)},
    "mug": {"diameter_m": (0.075, 0.092), "height_m": (0.085, 0.110)},
    "bottle": {"diameter_m": (0.060, 0.090), "height_m": (0.20, 0.32)},
    "ball": {"diameter_m": (0.065, 0.220)},
}


def test_at_least_eight_classes_including_the_papers():
    names = class_names()
    assert len(names) >= 8
    for needed in ("coffee_can", "paper_towel_roll", "shoe", "space_shuttle"):
        assert needed in names


@pytest.mark.parametrize("cls", list(SIZE_CHECKS))
def test_mesh_extents_are_realistic(cls):
    for seed in range(6):
        obj = make_object(cls, np.random.default_rng(seed))
        ext = obj.mesh.extent_m
        v = obj.mesh.vertices
        assert v[:, 2].min() >= 0.0 and v[:, 2].min() < 0.01  # stands on the floor
        # The geometry itself, measured from the vertices, must match the class's real size.
        measured = {
            "diameter_m": min(ext[0], ext[1]),
            "outer_diameter_m": min(ext[0], ext[1]),
            "height_m": ext[2] if cls != "ball" else ext[2],
            "length_m": ext[0],
            "width_m": ext[1],
            "depth_m": ext[0],
        }
        if cls == "cereal_box":
            measured["width_m"], measured["depth_m"] = ext[1], ext[0]
        for key, (lo, hi) in SIZE_CHECKS[cls].items():
            assert lo - 0.002 <= measured[key] <= hi + 0.002, (cls, key, measured[key])


def test_same_seed_same_instance_different_seed_different():
    a = make_object("mug", np.random.default_rng(7))
    b = make_object("mug", np.random.default_rng(7))
    c = make_object("mug", np.random.default_rng(8))
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert a.mesh.textures == b.mesh.textures
    assert not np.array_equal(a.mesh.vertices, c.mesh.vertices) or a.mesh.textures != c.mesh.textures


def test_instances_vary_in_size_and_colour_within_a_class():
    objs = [make_object("coffee_can", np.random.default_rng(s)) for s in range(10)]
    heights = [o.mesh.extent_m[2] for o in objs]
    colours = {o.mesh.textures[0].base for o in objs}
    assert np.std(heights) > 0.005
    assert len(colours) >= 5


def test_paper_towel_roll_is_hollow():
    import open3d as o3d

    obj = make_object("paper_towel_roll", np.random.default_rng(0))
    scene = o3d.t.geometry.RaycastingScene()
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(obj.mesh.vertices.astype(np.float32))
    mesh.triangle.indices = o3d.core.Tensor(obj.mesh.triangles)
    scene.add_triangles(mesh)
    core_r = obj.params["core_diameter_m"] / 2
    outer_r = obj.params["outer_diameter_m"] / 2
    rays = np.array([
        [0, 0, 1.0, 0, 0, -1],                       # down the axis: through the core
        [0.6 * core_r, 0, 1.0, 0, 0, -1],            # still inside the core
        [(core_r + outer_r) / 2, 0, 1.0, 0, 0, -1],  # onto the paper ring
    ], dtype=np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert np.isinf(t[0]) and np.isinf(t[1])
    assert t[2] == pytest.approx(1.0 - obj.params["height_m"], abs=1e-4)


def test_mug_has_a_handle_sticking_out():
    obj = make_object("mug", np.random.default_rng(3))
    ext = obj.mesh.extent_m
    assert ext[0] > obj.params["diameter_m"] + 0.01  # handle along local +x
    assert ext[1] == pytest.approx(obj.params["diameter_m"], abs=1e-6)


def test_unknown_class_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown object class"):
        make_object("teapot", np.random.default_rng(0))


def test_textures_hand_computed():
    pts = np.array([[0.005, 0.005, 0.005], [0.015, 0.005, 0.005], [0.015, 0.015, 0.005]])
    checker = Texture((10, 10, 10), (200, 200, 200), "checker", period_m=0.01)
    assert checker.colors(pts)[:, 0].tolist() == [10, 200, 10]
    band = Texture((1, 2, 3), (9, 9, 9), "band", axis=2, lo_m=0.1, hi_m=0.2)
    z = np.array([[0, 0, 0.05], [0, 0, 0.15], [0, 0, 0.25]])
    assert band.colors(z).tolist() == [[1, 2, 3], [9, 9, 9], [1, 2, 3]]
    stripes = Texture((0, 0, 0), (50, 50, 50), "stripes", axis=0, period_m=0.1, duty=0.25)
    x = np.array([[0.01, 0, 0], [0.05, 0, 0], [0.12, 0, 0]])
    assert stripes.colors(x)[:, 0].tolist() == [50, 0, 50]
    with pytest.raises(ConfigError):
        Texture((0, 0, 0), pattern="plaid")


def test_speckle_is_deterministic_and_bounded():
    tex = Texture((100, 100, 100), speckle=0.2)
    pts = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    a, b = tex.colors(pts), tex.colors(pts.copy())
    assert np.array_equal(a, b)
    assert a.min() >= 90 - 1e-9 and a.max() <= 110 + 1e-9 and a.std() > 1


def test_convex_hull_matches_scipy():
    pts = np.random.default_rng(1).normal(size=(200, 2))
    hull = convex_hull_2d(pts)
    ref = pts[ConvexHull(pts).vertices]
    assert {tuple(np.round(p, 9)) for p in hull} == {tuple(np.round(p, 9)) for p in ref}
    # counter-clockwise: positive signed area
    x, y = hull[:, 0], hull[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0
