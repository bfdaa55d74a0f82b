"""The tracker's nearest-point and within-radius questions (splitting a track, its own part of
a segment, dividing a merged segment among its tracks), compiled, against scipy's cKDTree,
which answered them before: random clouds at several scales, grids of cell centres with tied
distances, and points exactly the radius away (or a hair nearer or farther)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from occlusion_cli.track.observe import cell_centres, cell_keys
from occlusion_cli.track.tracker import TrackerParams, _near_flags, _near_index, nearest_distances


def _ball_point_flags(query: np.ndarray, reference: np.ndarray, radius: float) -> np.ndarray:
    """The points of ``query`` that scipy's query_ball_point finds around ``reference``."""
    flags = np.zeros(len(query), dtype=bool)
    for hits in cKDTree(query).query_ball_point(reference, radius):
        flags[hits] = True
    return flags


def test_nearest_distances_are_the_k_d_tree_query_bit_for_bit(kernel_path):
    rng = np.random.default_rng(3)
    compared = 0
    for case in range(200):
        width = 2 + case % 2
        scale = 10.0 ** rng.uniform(-3, 2)
        query = rng.normal(size=(int(rng.integers(0, 300)), width)) * scale
        reference = rng.normal(size=(int(rng.integers(1, 300)), width)) * scale + rng.normal(size=width) * scale
        if case % 3 == 0:  # coarse values: many tied distances and repeated x
            query, reference = np.round(query, 1), np.round(reference, 1)
        np.testing.assert_array_equal(nearest_distances(query, reference), cKDTree(reference).query(query)[0])
        compared += len(query)
    # the tracker's own use: world x, y of a segment's points against a track's cell centres
    cell = TrackerParams().cell_m
    points = rng.normal(0, 0.3, (5000, 3))
    centres = cell_centres(np.unique(cell_keys(points[:800] + [0.4, 0.0, 0.0], cell)), cell)
    np.testing.assert_array_equal(nearest_distances(points[:, :2], centres), cKDTree(centres).query(points[:, :2])[0])
    assert compared > 15_000


def test_near_flags_are_the_ball_point_query_with_the_radius_included(kernel_path):
    rng = np.random.default_rng(5)
    r = TrackerParams().match_m
    flagged = 0
    for _ in range(60):
        reference = rng.random((int(rng.integers(1, 400)), 3)) * 0.1
        query = reference[rng.integers(0, len(reference), 300)] + rng.normal(0, 0.01, (300, 3))
        got = _near_flags(query, _near_index(reference), r)
        np.testing.assert_array_equal(got, _ball_point_flags(query, reference, r))
        flagged += int(got.sum())
    assert 0 < flagged < 60 * 300  # some near, some not
    # a lattice of spacing 3r, shifted by r times a step: the boundary is inclusive here (the
    # tracker's overlap count, count_near, is strict)
    lattice = np.stack(np.meshgrid(*(np.arange(6) * 3 * r,) * 3), axis=-1).reshape(-1, 3) + 0.37
    shares = {}
    for step in (0.5, np.nextafter(1.0, 0.0), 1.0, np.nextafter(1.0, 2.0), 1.0 + 1e-9):
        for shift in ([r * step, 0.0, 0.0], [0.0, r * step * 0.6, r * step * 0.8]):
            query = lattice + shift
            got = _near_flags(query, _near_index(lattice), r)
            np.testing.assert_array_equal(got, _ball_point_flags(query, lattice, r))
            shares.setdefault(step, []).append(float(got.mean()))
    assert shares[0.5] == [1.0, 1.0] and shares[1.0 + 1e-9] == [0.0, 0.0]
    # a point exactly r from the reference (its squared distance is r * r itself) is within,
    # as for query_ball_point, where the overlap count's strict test leaves it out
    origin, at_r = np.zeros((1, 3)), np.array([[r, 0.0, 0.0], [0.0, -r, 0.0]])
    assert _near_flags(at_r, _near_index(origin), r).tolist() == [True, True]
    assert _ball_point_flags(at_r, origin, r).tolist() == [True, True]


def test_bad_points_are_refused():
    from occlusion_cli import _kernels

    with pytest.raises(ValueError, match="finite"):
        nearest_distances(np.array([[0.0, np.nan]]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"\(n, 2 or 3\)"):
        nearest_distances(np.zeros((2, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        nearest_distances(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="sorted by x"):
        _kernels.near_flags(np.zeros((1, 3)), np.array([[1.0, 0, 0], [0.0, 0, 0]]), 0.1)
