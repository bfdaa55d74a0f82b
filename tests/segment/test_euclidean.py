"""Euclidean clustering against an independent brute-force reference (all pairwise distances,
then connected components by a plain union-find), including exact-tolerance ties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from occlusion_cli.errors import SegmentationError
from occlusion_cli.segment import euclidean
from occlusion_cli.segment.euclidean import euclidean_clusters


def brute_force_labels(
    points: np.ndarray, tol: float, min_size: int = 1, max_size: int | None = None
) -> np.ndarray:
    """Reference: i ~ j iff sum((p_i - p_j)**2) < tol**2 (PCL's strict radius search), chained;
    clusters outside [min_size, max_size] -> -1; numbered by size desc, ties by smallest index."""
    n = len(points)
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    diff = points[:, None, :] - points[None, :, :]
    close = (diff * diff).sum(axis=2) < tol * tol
    for i, j in zip(*np.nonzero(np.triu(close, 1)), strict=True):
        ri, rj = find(int(i)), find(int(j))
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = [find(i) for i in range(n)]
    members: dict[int, list[int]] = {}
    for i, r in enumerate(roots):
        members.setdefault(r, []).append(i)
    groups = [
        g
        for g in members.values()
        if len(g) >= min_size and (max_size is None or len(g) <= max_size)
    ]
    groups.sort(key=lambda g: (-len(g), g[0]))
    labels = np.full(n, -1, dtype=np.int32)
    for k, g in enumerate(groups):
        labels[g] = k
    return labels


@st.composite
def lattice_clouds(draw, max_points: int, extent: int):
    """Points on a 1/64 m lattice (exactly representable, so distances can equal the tolerance
    exactly), with duplicates, and a dyadic tolerance."""
    n = draw(st.integers(1, max_points))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    pts = rng.integers(0, extent, size=(n, 3)) / 64.0
    dup = rng.integers(0, n, size=draw(st.integers(0, n // 4 + 1)))
    pts = np.concatenate([pts, pts[dup]])
    tol = draw(st.sampled_from([1 / 64, 2 / 64, 3 / 64, 5 / 64, 8 / 64]))
    return pts, tol


@pytest.mark.parametrize("regime", ["dense", "sparse"])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_matches_brute_force(regime, data):
    # dense: many points per grid cell (grid path); sparse: spread out (pair-list path).
    extent = 12 if regime == "dense" else 400
    pts, tol = data.draw(lattice_clouds(max_points=250, extent=extent))
    if regime == "sparse":
        pts = pts[np.unique(pts, axis=0, return_index=True)[1]]  # no crowded cells
    min_size = data.draw(st.integers(1, 4))
    max_size = data.draw(st.one_of(st.none(), st.integers(min_size, min_size + 30)))
    got = euclidean_clusters(pts, tol, min_size, max_size)
    want = brute_force_labels(pts, tol, min_size, max_size)
    np.testing.assert_array_equal(got, want)


@pytest.fixture
def monkeypatch_pairs_spy(monkeypatch):
    """Counts calls of the sparse pair-list path so the two regimes provably hit both paths."""
    calls = {"pairs": 0}
    original = euclidean._components_from_pairs

    def spy(*args, **kwargs):
        calls["pairs"] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(euclidean, "_components_from_pairs", spy)
    return calls


def test_both_paths_are_exercised(monkeypatch_pairs_spy):
    rng = np.random.default_rng(3)
    dense = rng.integers(0, 12, size=(300, 3)) / 64.0
    euclidean_clusters(dense, 5 / 64)
    assert monkeypatch_pairs_spy["pairs"] == 0
    sparse = np.unique(rng.integers(0, 400, size=(300, 3)) / 64.0, axis=0)
    euclidean_clusters(sparse, 2 / 64)
    assert monkeypatch_pairs_spy["pairs"] == 1


def test_pair_exactly_at_tolerance_is_not_connected():
    # 3-4-5 triangle scaled by 1/8: distance exactly 0.625 in binary floating point.
    pts = np.array([[0.0, 0.0, 0.0], [0.375, 0.5, 0.0]])
    assert list(euclidean_clusters(pts, 0.625)) == [0, 1]
    assert list(euclidean_clusters(pts, np.nextafter(0.625, 1.0))) == [0, 0]


def test_dense_sheets_exactly_at_tolerance():
    # Two dense facing sheets, each in one grid cell, so the exact (KD-tree) test decides:
    # with the gap equal to the tolerance, points with equal (y, z) are exactly tol apart.
    rng = np.random.default_rng(7)
    yz = rng.integers(0, 120, size=(700, 2)) / 4096.0
    tol = 0.0625
    for gap, joined in [(tol, False), (tol - 1 / 4096, True)]:
        a = np.column_stack([np.zeros(len(yz)), yz])
        b = np.column_stack([np.full(len(yz), gap), yz])
        pts = np.concatenate([a, b])
        got = euclidean_clusters(pts, tol)
        np.testing.assert_array_equal(got, brute_force_labels(pts, tol))
        assert bool(got.max() == 0) is joined


def test_chain_joins_far_ends_and_isolated_points_stay_alone():
    chain = np.array([[0.01 * i, 0.0, 0.0] for i in range(50)])  # steps 1 cm < 1.5 cm
    lonely = np.array([[5.0, 5.0, 5.0], [-5.0, 0.0, 1.0]])
    labels = euclidean_clusters(np.concatenate([chain, lonely]), 0.015)
    assert set(labels[:50]) == {0}
    assert labels[50] != labels[51] and labels[50] >= 1 and labels[51] >= 1


def test_size_limits_and_order():
    # Clusters of 1, 2 and 5 points far apart; sizes 2..4 keep only the pair.
    pts = np.array(
        [[0, 0, 0]] + [[10, 0, 0], [10.001, 0, 0]] + [[20 + 0.001 * i, 0, 0] for i in range(5)],
        dtype=float,
    )
    assert list(euclidean_clusters(pts, 0.01, 2, 4)) == [-1, 0, 0, -1, -1, -1, -1, -1]
    assert list(euclidean_clusters(pts, 0.01)) == [2, 1, 1, 0, 0, 0, 0, 0]
    # Ties by smallest point index: two equal clusters, the later-listed one first in index.
    tie = np.array([[5, 0, 0], [5.001, 0, 0], [0, 0, 0], [0.001, 0, 0]])
    assert list(euclidean_clusters(tie, 0.01)) == [0, 0, 1, 1]


def test_empty_and_invalid_input():
    assert euclidean_clusters(np.zeros((0, 3)), 0.02).shape == (0,)
    with pytest.raises(SegmentationError, match="NaN"):
        euclidean_clusters(np.array([[0.0, np.nan, 1.0]]), 0.02)
    with pytest.raises(SegmentationError, match="tolerance"):
        euclidean_clusters(np.zeros((2, 3)), 0.0)
    with pytest.raises(SegmentationError, match="shape"):
        euclidean_clusters(np.zeros((2, 2)), 0.1)
    with pytest.raises(SegmentationError, match="max_size"):
        euclidean_clusters(np.zeros((2, 3)), 0.1, 5, 2)


def test_far_outlier_stays_alone_and_numpy_stays_quiet():
    """One point at x = 1e30 used to overflow the int64 cell keys: the wrapped key could equal
    a real cell's, pulling the outlier into a cluster, with numpy's cast warning on stderr."""
    import warnings

    rng = np.random.default_rng(5)
    blob = rng.normal(scale=0.004, size=(200, 3))
    other = rng.normal(scale=0.004, size=(150, 3)) + [0.5, 0.0, 0.0]
    for outlier in ([1e30, 0.0, 0.0], [0.0, -1e300, 2.0], [3e17, 3e17, 3e17]):
        pts = np.vstack([blob, other, [outlier]])
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any numpy RuntimeWarning fails the test
            labels = euclidean_clusters(pts, 0.02)
        reference = brute_force_labels(pts[:-1], 0.02)
        np.testing.assert_array_equal(labels[:-1], reference)
        assert labels[-1] not in set(labels[:-1].tolist())  # alone, in its own cluster


@pytest.mark.parametrize("sparse_ids", [False, True])
def test_order_labels_numbers_by_size_then_first_point(sparse_ids, kernel_path):
    """Against a plain count: largest first, ties by the smallest point index, sizes outside
    the limits dropped; with small component ids (tables: the compiled kernel's, or numpy's
    without it) and huge ones (a sort)."""
    from occlusion_cli.segment.labels import order_labels

    rng = np.random.default_rng(12)
    comp = rng.integers(-1, 40, 20000)
    comp[rng.random(len(comp)) < 0.3] = -1
    comp[:500] = 41  # one large component, ties and singletons below
    comp[600:603] = [50, 51, 51]
    if sparse_ids:
        comp = np.where(comp >= 0, comp * 10**12 + 7, -1)
    kept_sizes = {}
    for value in np.unique(comp[comp >= 0]):
        at = np.flatnonzero(comp == value)
        if 2 <= len(at) <= 600:
            kept_sizes[int(value)] = (-len(at), int(at[0]))
    order = sorted(kept_sizes, key=lambda v: kept_sizes[v])
    want = np.full(len(comp), -1, dtype=np.int32)
    for new_id, value in enumerate(order):
        want[comp == value] = new_id
    got = order_labels(comp, 2, 600)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, want)
    # no upper limit, every size kept; and nothing to number
    every = sorted({int(v) for v in comp[comp >= 0]}, key=lambda v: (-(comp == v).sum(), int(np.argmax(comp == v))))
    want_all = np.full(len(comp), -1, dtype=np.int32)
    for new_id, value in enumerate(every):
        want_all[comp == value] = new_id
    np.testing.assert_array_equal(order_labels(comp, 1, None), want_all)
    np.testing.assert_array_equal(order_labels(np.full(5, -1), 1, None), np.full(5, -1, dtype=np.int32))
    # limits that keep nothing
    np.testing.assert_array_equal(order_labels(comp, 2, 0), np.full(len(comp), -1, dtype=np.int32))
    np.testing.assert_array_equal(order_labels(comp, 2, -5), np.full(len(comp), -1, dtype=np.int32))
