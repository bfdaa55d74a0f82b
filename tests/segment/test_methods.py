"""The segmentation-method registry: what a method receives, how its output is used, how
names are checked and resolved (``auto``, organized-only methods)."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError, SegmentationError
from occlusion_cli.segment import SegmentParams, segment_cloud
from occlusion_cli.segment import methods as registry
from occlusion_cli.segment.euclidean import euclidean_clusters


def make_scene():
    """Organized (rows of 80): a wall at z = 2 m, two boxes in front of it, NaN padding.
    Returns (cloud, {name: point indices})."""

    def grid(lo, hi, step=0.01):
        axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi, strict=True)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)

    parts = {
        "plane": grid((-0.5, -0.4, 2.0), (0.5, 0.4, 2.0)),
        "big": grid((-0.40, -0.1, 1.75), (-0.25, 0.1, 1.85)),
        "small": grid((0.10, -0.1, 1.80), (0.20, 0.0, 1.85)),
    }
    chunks, index, start = [], {}, 0
    for name, pts in parts.items():
        chunks.append(pts)
        index[name] = np.arange(start, start + len(pts))
        start += len(pts)
    n_nan = (-start) % 80 + 80
    chunks.append(np.full((n_nan, 3), np.nan))
    index["nan"] = np.arange(start, start + n_nan)
    pts = np.concatenate(chunks)
    return PointCloud(points=pts, shape=(len(pts) // 80, 80)), index


@pytest.fixture
def probe():
    """A temporary organized-only method that records its input and labels every kept point
    by its image row (so the result is known independently of any clustering)."""
    seen: list[registry.MethodInput] = []

    def by_row(inp: registry.MethodInput) -> np.ndarray:
        seen.append(inp)
        assert inp.shape is not None
        rows = np.arange(len(inp.points)) // inp.shape[1]
        out = rows.astype(np.int64)
        out[~inp.kept] = -1
        return out

    registry.register_method("probe-rows", by_row, organized_only=True, summary="test")
    yield seen
    del registry._REGISTRY["probe-rows"]


def test_euclidean_is_registered_first_and_auto_is_the_default():
    assert registry.method_names()[0] == "euclidean"
    assert SegmentParams().method == "auto"  # euclidean-grid on organized clouds, else euclidean
    assert not registry.get_method("euclidean").organized_only


def test_euclidean_method_equals_euclidean_clusters_on_the_kept_points():
    cloud, _ = make_scene()
    params = SegmentParams(tolerance_m=0.02, min_cluster_size=50, method="euclidean")
    seg = segment_cloud(cloud, params)
    assert seg.method == "euclidean" and seg.summary()["method"] == "euclidean"
    kept = np.flatnonzero(seg.kept)
    expected = np.full(len(cloud), -1, dtype=np.int32)
    expected[kept] = euclidean_clusters(cloud.points[kept], 0.02, min_size=50)
    np.testing.assert_array_equal(seg.labels, expected)


def test_a_method_receives_the_organized_image_and_the_kept_mask(probe):
    cloud, idx = make_scene()
    seg = segment_cloud(cloud, SegmentParams(method="probe-rows", min_cluster_size=1))
    (inp,) = probe
    assert seg.method == "probe-rows"
    assert inp.shape == cloud.shape and inp.points.shape == (len(cloud), 3)
    np.testing.assert_array_equal(inp.points[:10], cloud.points[:10])
    np.testing.assert_array_equal(inp.kept, seg.in_range & ~seg.plane_mask)
    assert not inp.kept[idx["plane"]].any() and not inp.kept[idx["nan"]].any()
    np.testing.assert_array_equal(inp.plane, seg.plane_coefficients)
    # Labels: the pipeline only renumbers by size, so two kept points share a label iff they
    # share an image row.
    kept = np.flatnonzero(inp.kept)
    rows = kept // cloud.shape[1]
    same_row = rows[:, None] == rows[None, :]
    same_label = seg.labels[kept][:, None] == seg.labels[kept][None, :]
    np.testing.assert_array_equal(same_row, same_label)


def test_organized_only_methods_refuse_unorganized_clouds_and_voxel_grids(probe):
    cloud, _ = make_scene()
    flat = cloud.replace(shape=None)
    with pytest.raises(SegmentationError, match="organized"):
        segment_cloud(flat, SegmentParams(method="probe-rows"))
    with pytest.raises(ConfigError, match="voxel"):
        SegmentParams(method="probe-rows", voxel_m=0.01)


def test_auto_runs_a_method_the_cloud_allows():
    cloud, _ = make_scene()  # organized, but not a camera's image (a lattice of points)
    params = SegmentParams(method="auto", tolerance_m=0.02, min_cluster_size=50)
    assert registry.AUTO_ORGANIZED == "crease" and registry.AUTO_UNORGANIZED == "euclidean"
    # an image of points that no pinhole camera made (a grid cut into rows): the organized
    # methods decline it (tests/test_fast_path.py has a camera image, where auto runs them)
    for name in (registry.AUTO_ORGANIZED, "euclidean-grid"):
        assert not registry.get_method(name).can_run(
            registry.MethodInput(stored_points=cloud.points.astype(float), kept=cloud.finite_mask(), shape=cloud.shape,
                                 params=params))
    assert segment_cloud(cloud, params).method == registry.AUTO_UNORGANIZED
    assert segment_cloud(cloud.replace(shape=None), params).method == registry.AUTO_UNORGANIZED
    voxel = SegmentParams(method="auto", tolerance_m=0.02, min_cluster_size=50, voxel_m=0.01)
    assert segment_cloud(cloud, voxel).method == registry.AUTO_UNORGANIZED


def test_unknown_and_duplicate_names_are_refused():
    with pytest.raises(ConfigError, match="unknown method 'nope'.*euclidean"):
        SegmentParams(method="nope")
    with pytest.raises(ValueError, match="already registered"):
        registry.register_method("euclidean", "x:y", organized_only=False, summary="")
    with pytest.raises(ValueError, match="bad"):
        registry.register_method("auto", "x:y", organized_only=False, summary="")


def test_a_method_returning_the_wrong_shape_is_an_error():
    registry.register_method(
        "broken", lambda inp: np.zeros(3, dtype=np.int64), organized_only=False, summary=""
    )
    try:
        cloud, _ = make_scene()
        with pytest.raises(SegmentationError, match="broken.*returned"):
            segment_cloud(cloud, SegmentParams(method="broken"))
    finally:
        del registry._REGISTRY["broken"]


def test_a_method_that_cannot_run_reports_what_ran_instead():
    # an organized cloud that no pinhole camera made (e.g. a lidar scan): euclidean-grid falls
    # back to exact Euclidean clustering, auto too, and both say so
    cloud, _ = make_scene()
    for method in ("euclidean-grid", "auto"):
        seg = segment_cloud(cloud, SegmentParams(method=method, tolerance_m=0.02, min_cluster_size=50))
        assert seg.method == "euclidean", method
    exact = segment_cloud(cloud, SegmentParams(method="euclidean", tolerance_m=0.02, min_cluster_size=50))
    grid = segment_cloud(cloud, SegmentParams(method="euclidean-grid", tolerance_m=0.02, min_cluster_size=50))
    np.testing.assert_array_equal(grid.labels, exact.labels)
