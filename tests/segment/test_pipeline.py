"""segment_cloud on a generated scene with known objects, and on the PCL milk scene against
the clusters found by CORE (the paper authors' C++ engine)."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError
from occlusion_cli.segment import SegmentParams, segment_cloud


def _grid(lo, hi, step=0.01):
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def make_scene():
    """Organized 1-row-padded scene: a wall plane at z = 2 m, three boxes of different sizes
    in front of it, a blob closer than 0.8 m, a 12-point speck, NaN returns.
    Returns (cloud, {name: point indices})."""
    parts = {
        "plane": _grid((-0.6, -0.5, 2.0), (0.6, 0.5, 2.0)),
        "big": _grid((-0.50, -0.1, 1.70), (-0.30, 0.1, 1.85)),
        "mid": _grid((-0.15, -0.1, 1.75), (0.0, 0.05, 1.85)),
        "small": _grid((0.15, -0.1, 1.80), (0.25, 0.0, 1.85)),
        "near": _grid((0.0, 0.3, 0.5), (0.1, 0.4, 0.6)),
        "speck": _grid((0.45, 0.3, 1.5), (0.46, 0.31, 1.52)),
    }
    chunks, index, start = [], {}, 0
    for name, pts in parts.items():
        chunks.append(pts)
        index[name] = np.arange(start, start + len(pts))
        start += len(pts)
    width = 100
    n_nan = (-start) % width + width
    chunks.append(np.full((n_nan, 3), np.nan))
    index["nan"] = np.arange(start, start + n_nan)
    pts = np.concatenate(chunks)
    return PointCloud(points=pts, shape=(len(pts) // width, width)), index


def test_generated_scene_clusters_are_the_objects():
    cloud, idx = make_scene()
    seg = segment_cloud(cloud, SegmentParams(tolerance_m=0.02, min_cluster_size=50))
    assert len(seg.clusters) == 3
    for cluster_id, name in enumerate(["big", "mid", "small"]):  # size order
        np.testing.assert_array_equal(seg.cluster_indices(cluster_id), idx[name])
        info = seg.clusters[cluster_id]
        pts = cloud.points[idx[name]]
        assert info.point_count == len(idx[name])
        np.testing.assert_allclose(info.centroid, pts.mean(axis=0))
        np.testing.assert_allclose(info.bbox_min, pts.min(axis=0))
        np.testing.assert_allclose(info.bbox_max, pts.max(axis=0))
    for name in ("plane", "near", "speck", "nan"):
        assert (seg.labels[idx[name]] == -1).all(), name
    assert seg.plane_mask[idx["plane"]].all() and seg.plane_inlier_count == len(idx["plane"])
    assert not seg.in_range[idx["near"]].any() and not seg.in_range[idx["nan"]].any()
    np.testing.assert_array_equal(seg.kept, seg.in_range & ~seg.plane_mask)
    assert seg.label_image().shape == cloud.shape
    assert seg.labels.dtype == np.int32
    assert abs(abs(seg.plane_coefficients[2]) - 1.0) < 1e-9


def test_near_range_zero_keeps_the_near_blob():
    cloud, idx = make_scene()
    seg = segment_cloud(
        cloud, SegmentParams(min_range_m=0.0, tolerance_m=0.02, min_cluster_size=50)
    )
    assert len(seg.clusters) == 4
    assert len(set(seg.labels[idx["near"]])) == 1 and seg.labels[idx["near"][0]] >= 0


@pytest.mark.parametrize("voxel_m", [0.004, 0.02])
def test_voxel_labels_map_back_to_every_point(voxel_m):
    cloud, idx = make_scene()
    plain = segment_cloud(cloud, SegmentParams(tolerance_m=0.025, min_cluster_size=50))
    voxel = segment_cloud(
        cloud, SegmentParams(tolerance_m=0.025, min_cluster_size=50, voxel_m=voxel_m)
    )
    assert voxel.labels.shape == (len(cloud),)
    # Objects are far apart compared with the voxel size: same partition of the input points.
    np.testing.assert_array_equal(voxel.labels, plain.labels)
    assert [c.point_count for c in voxel.clusters] == [len(idx[n]) for n in ("big", "mid", "small")]


def test_without_plane_removal_the_wall_is_a_cluster():
    cloud, idx = make_scene()
    seg = segment_cloud(
        cloud, SegmentParams(remove_plane=False, tolerance_m=0.02, min_cluster_size=50)
    )
    assert seg.plane_coefficients is None and not seg.plane_mask.any()
    np.testing.assert_array_equal(seg.cluster_indices(0), idx["plane"])


def test_params_are_validated():
    with pytest.raises(ConfigError, match="max_range_m"):
        SegmentParams(min_range_m=2.0, max_range_m=1.0)
    with pytest.raises(ConfigError, match="tolerance_m"):
        SegmentParams(tolerance_m=0.0)
    with pytest.raises(ConfigError, match="max_cluster_size"):
        SegmentParams(min_cluster_size=10, max_cluster_size=5)
    with pytest.raises(ConfigError, match="voxel_m"):
        SegmentParams(voxel_m=float("nan"))


CORE_MILK = dict(  # CORE's pipeline: Euclidean clustering after the dominant plane
    method="euclidean",
    plane_selection="dominant",
    min_range_m=0.0,
    max_range_m=1.5,
    plane_distance_m=0.015,
    tolerance_m=0.05,
    min_cluster_size=500,
    max_cluster_size=75_000,
)


def core_milk_ious(seg, shared_reference) -> tuple[list[float], list[int]]:
    """Per cluster, the best IoU (on organized pixel indices) with one of CORE's clusters, and
    which of CORE's clusters that is."""
    ref = [
        set(
            np.loadtxt(
                shared_reference(f"core_milk/milk_default_c{k}.pixels.txt"), dtype=np.int64
            ).tolist()
        )
        for k in range(3)
    ]
    assert [len(r) for r in ref] == [13_354, 13_272, 10_426]
    ious, which = [], []
    for c in seg.clusters:
        pix = set(seg.cluster_indices(c.id).tolist())
        scores = [len(pix & r) / len(pix | r) for r in ref]
        ious.append(max(scores))
        which.append(int(np.argmax(scores)))
    return ious, which


@pytest.mark.parametrize("seed", [0, 1])
def test_milk_scene_matches_core(seed, shared_data, shared_reference):
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data("pcl/milk_cartoon_all_small_clorox.pcd"))
    seg = segment_cloud(cloud, SegmentParams(seed=seed, **CORE_MILK))
    assert len(seg.clusters) == 3
    ious, which = core_milk_ious(seg, shared_reference)
    print(
        f"seed {seed}: cluster sizes {[c.point_count for c in seg.clusters]}, IoU with CORE {ious}"
    )
    assert min(ious) >= 0.97
    assert sorted(which) == [0, 1, 2]  # each of CORE's clusters matched by a different one


def test_range_crop_ignores_the_pcd_viewpoint():
    # PCL's office1.pcd carries VIEWPOINT 0 0 0 0 1 0 0 (180 deg about x) on optical-frame
    # points; the crop must still use the stored z, as PCL's PassThrough does.
    cloud, idx = make_scene()
    flipped = cloud.replace(sensor_pose=np.diag([1.0, -1.0, -1.0, 1.0]))
    params = SegmentParams(tolerance_m=0.02, min_cluster_size=50)
    np.testing.assert_array_equal(
        segment_cloud(flipped, params).labels, segment_cloud(cloud, params).labels
    )
    assert segment_cloud(flipped, params).in_range[idx["big"]].all()


def test_the_range_crop_warning_counts_finite_near_and_far_points():
    from occlusion_cli.segment.pipeline import range_crop_warning

    rng = np.random.default_rng(11)
    points = rng.uniform([-1, -1, 0.1], [1, 1, 5.0], (5000, 3)).astype(np.float32)
    points[rng.random(5000) < 0.3] = np.nan
    points[rng.random(5000) < 0.05, 0] = np.inf  # a non-finite x alone makes the row invalid
    params = SegmentParams(min_range_m=2.0, max_range_m=3.0)
    finite = np.isfinite(points).all(axis=1)
    in_range = finite & (points[:, 2] >= 2.0) & (points[:, 2] <= 3.0)
    near = int((finite & (points[:, 2] < 2.0)).sum())
    far = int((finite & (points[:, 2] > 3.0)).sum())
    message = range_crop_warning(points, in_range, params)
    assert f"kept only {int(in_range.sum()):,} of {int(finite.sum()):,} finite points" in message
    assert (f"{near:,} are nearer" if near >= far else f"{far:,} are farther") in message
    assert range_crop_warning(points, finite, params) == ""
    # the count the crop made is used as given, and the segmentation carries it
    assert range_crop_warning(points, in_range, params, int(finite.sum())) == message
    cloud = PointCloud(points=points)
    seg = segment_cloud(cloud, params)
    assert seg.finite_count == int(finite.sum())
    assert seg.warnings == (message,)
