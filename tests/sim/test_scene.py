"""Scenes: objects placed on the floor without interpenetration, touching on request."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as MplPath

from occlusion_cli.errors import ConfigError
from occlusion_cli.sim.objects import class_names, make_object
from occlusion_cli.sim.scene import Scene, place_cluster, polygon_gap


def _objects(seed: int, n: int = 8):
    rng = np.random.default_rng(seed)
    names = class_names()
    return [make_object(names[i % len(names)], rng, f"o{i}") for i in range(n)]


def _boundary(poly: np.ndarray, step: float = 0.001) -> np.ndarray:
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
        out.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    return np.concatenate(out)


def _true_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two polygons by dense boundary sampling (independent of SAT)."""
    pa, pb = _boundary(a), _boundary(b)
    d = np.sqrt(((pa[:, None, :] - pb[None, :, :]) ** 2).sum(-1))
    return float(d.min())


def _overlap_cells(fps: list[np.ndarray], cell: float = 0.002) -> int:
    """Grid cells (cell x cell m) that lie strictly inside two footprints at once."""
    allp = np.concatenate(fps)
    lo, hi = allp.min(0), allp.max(0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], cell), np.arange(lo[1], hi[1], cell))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    inside = np.stack([MplPath(fp).contains_points(grid, radius=-1e-4) for fp in fps])
    return int(np.count_nonzero(inside.sum(0) > 1))


def test_polygon_gap_hand_computed():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert polygon_gap(sq, sq + [1.5, 0]) == pytest.approx(0.5)
    assert polygon_gap(sq, sq + [0, 2.25]) == pytest.approx(1.25)
    assert polygon_gap(sq, sq + [0.5, 0.5]) < 0
    assert polygon_gap(sq, sq + [1.0, 0]) == pytest.approx(0.0)


@pytest.mark.parametrize("layout", ["packed", "row", "ring", "scatter"])
@pytest.mark.parametrize("spacing", [0.0, 0.05])
def test_no_interpenetration(layout, spacing):
    for seed in range(2):
        objs = _objects(seed)
        placed = place_cluster(objs, np.random.default_rng(seed), class_names(), layout=layout,
                               spacing_m=spacing, touch_fraction=0.5)
        fps = [p.footprint_world() for p in placed]
        assert _overlap_cells(fps) == 0
        # Actual 3-D meshes: no vertex of one object inside another's footprint hull and height.
        for i, a in enumerate(placed):
            for j, b in enumerate(placed):
                if i != j:
                    inside = MplPath(b.footprint_world()).contains_points(a.world_vertices()[:, :2], radius=-1e-4)
                    assert not inside.any()


def test_touching_and_spacing_are_controlled():
    objs = _objects(3, 6)
    touching = place_cluster(objs, np.random.default_rng(3), class_names(), spacing_m=0.0, touch_fraction=1.0)
    fps = [p.footprint_world() for p in touching]
    # Every object after the first was slid into contact: its nearest neighbour is within 2 mm.
    for i in range(1, len(fps)):
        nearest = min(_true_distance(fps[i], fps[j]) for j in range(len(fps)) if j != i)
        assert nearest < 0.002
    spaced = place_cluster(objs, np.random.default_rng(3), class_names(), spacing_m=0.12, touch_fraction=0.0)
    fps = [p.footprint_world() for p in spaced]
    gaps = [_true_distance(fps[i], fps[j]) for i in range(len(fps)) for j in range(i + 1, len(fps))]
    assert min(gaps) >= 0.12 - 0.002
    # ...and "packed" means packed: someone is close to the wanted gap.
    assert min(gaps) < 0.2


def test_ids_classes_and_centre():
    objs = _objects(5, 5)
    placed = place_cluster(objs, np.random.default_rng(0), class_names(), center_xy=(2.0, -1.0))
    scene = Scene(placed, class_names())
    assert [p.instance_id for p in placed] == [1, 2, 3, 4, 5]
    for p in placed:
        assert class_names()[p.class_id - 1] == p.obj.class_name
    assert np.allclose(np.mean([p.pose[:2, 3] for p in placed], axis=0), (2.0, -1.0), atol=0.1)
    rows = scene.instance_table()
    assert [r["instance_id"] for r in rows] == [1, 2, 3, 4, 5]


def test_seeded_layout():
    objs = _objects(1, 5)
    a = place_cluster(objs, np.random.default_rng(4), class_names())
    b = place_cluster(objs, np.random.default_rng(4), class_names())
    c = place_cluster(objs, np.random.default_rng(5), class_names())
    assert all(np.array_equal(p.pose, q.pose) for p, q in zip(a, b, strict=True))
    assert not all(np.allclose(p.pose, q.pose) for p, q in zip(a, c, strict=True))


def test_bad_layout_arguments():
    objs = _objects(0, 2)
    with pytest.raises(ConfigError, match="layout"):
        place_cluster(objs, np.random.default_rng(0), class_names(), layout="heap")
    with pytest.raises(ConfigError):
        place_cluster(objs, np.random.default_rng(0), class_names(), spacing_m=-1)
    with pytest.raises(ConfigError, match="class"):
        place_cluster(objs, np.random.default_rng(0), ["ball"])


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 9), spacing=st.floats(0.0, 0.2),
       touch=st.floats(0.0, 1.0), layout=st.sampled_from(["packed", "row", "ring", "scatter"]))
def test_placement_never_interpenetrates_property(seed, n, spacing, touch, layout):
    objs = _objects(seed, n)
    placed = place_cluster(objs, np.random.default_rng(seed), class_names(), layout=layout,
                           spacing_m=spacing, touch_fraction=touch, spread_m=1.5)
    fps = [p.footprint_world() for p in placed]
    assert _overlap_cells(fps, cell=0.004) == 0
    for i in range(n):
        for j in range(i + 1, n):
            assert polygon_gap(fps[i], fps[j]) > 0  # apart, by at least the contact clearance
