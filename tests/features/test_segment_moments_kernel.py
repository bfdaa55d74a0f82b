"""The compiled per-segment moments (``_kernels.segment_moments``), which read the descriptor
features of a frame's segment points in place, against a plain numpy computation per label
and against ``label_scatter`` of the gathered features (which it must reproduce exactly)."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli import _kernels

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="compiled kernels not built")


def _frame(rng: np.random.Generator, n: int, dtype: type):
    points = rng.normal(0.0, 1.5, (n, 3)).astype(dtype)
    points[rng.random(n) < 0.05] = np.nan  # missing returns
    points[rng.random(n) < 0.02, 1] = np.inf
    colors = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    return points, colors


def _numpy_moments(features: np.ndarray, labels: np.ndarray, n_labels: int):
    count = np.zeros(n_labels, dtype=np.int64)
    mean = np.zeros((n_labels, features.shape[1]))
    scatter = np.zeros((n_labels, features.shape[1], features.shape[1]))
    max_abs = np.zeros((n_labels, 3))
    valid = np.all(np.isfinite(features), axis=1)
    for label in range(n_labels):
        rows = features[valid & (labels == label)]
        count[label] = len(rows)
        if len(rows):
            mean[label] = rows.mean(axis=0)
            centred = rows - mean[label]
            scatter[label] = centred.T @ centred
            max_abs[label] = np.abs(rows[:, :3]).max(axis=0)
    return count, mean, scatter, max_abs


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("with_colours", [True, False])
@pytest.mark.parametrize("with_normals", [True, False])
def test_moments_equal_numpy_and_the_gathered_label_scatter(dtype, with_colours, with_normals, moment_vectors):
    rng = np.random.default_rng(7)
    n, n_labels = 5000, 6
    points, colors = _frame(rng, n, dtype)
    index = np.sort(rng.choice(n, 3000, replace=False))
    labels = rng.integers(-1, n_labels - 1, len(index))  # label n_labels - 1 stays empty
    normals = rng.normal(size=(len(index), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[rng.random(len(index)) < 0.1] = np.nan  # no normal estimated there

    columns = [points[index].astype(np.float64)]
    if with_colours:
        columns.append(colors[index].astype(np.float64))
    if with_normals:
        columns.append(normals)
    features = np.concatenate(columns, axis=1)

    count, mean, scatter, max_abs = _kernels.segment_moments(
        points, colors if with_colours else None, normals if with_normals else None, index, labels, n_labels)
    want = _numpy_moments(features, labels, n_labels)
    np.testing.assert_array_equal(count, want[0])
    assert count[-1] == 0 and np.all(max_abs[-1] == 0)
    for got, expected in zip((mean, scatter, max_abs), want[1:], strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    # bit for bit what the gathered features give (the descriptors must not change)
    ref_count, ref_mean, ref_scatter = _kernels.label_scatter(features, labels, n_labels)
    np.testing.assert_array_equal(count, ref_count)
    np.testing.assert_array_equal(mean, ref_mean)
    np.testing.assert_array_equal(scatter, ref_scatter)


def test_bad_shapes_are_refused():
    points = np.zeros((10, 3))
    with pytest.raises(ValueError, match="index"):
        _kernels.segment_moments(points, None, None, np.array([0, 10]), np.array([0, 0]), 1)
    with pytest.raises(ValueError, match="labels"):
        _kernels.segment_moments(points, None, None, np.array([0, 1]), np.array([0]), 1)
    with pytest.raises(ValueError, match="normals"):
        _kernels.segment_moments(points, None, np.zeros((3, 3)), np.array([0, 1]), np.array([0, 0]), 1)
    with pytest.raises(ValueError, match="colors"):
        _kernels.segment_moments(points, np.zeros((9, 3), np.uint8), None, np.array([0]), np.array([0]), 1)


@pytest.mark.shared_data
@pytest.mark.parametrize("frame", ["pcl/frame_20121214T142255.814212.pcd", "mosd/learn33.pcd"])
def test_moments_of_a_real_frame_are_the_gathered_label_scatter(shared_data, frame, moment_vectors):
    """A real frame's segments with their grid normals (as describe computes them): the moments
    read in place are label_scatter of the gathered features, bit for bit, in both passes."""
    from occlusion_cli.features.normals import NormalParams, cloud_normals_at
    from occlusion_cli.io.pcd import read_pcd
    from occlusion_cli.segment import SegmentParams, segment_cloud

    cloud = read_pcd(shared_data(frame))
    seg = segment_cloud(cloud, SegmentParams(min_range_m=0.0, max_range_m=3.5))
    index = np.flatnonzero(seg.labels >= 0)
    normals = cloud_normals_at(cloud, NormalParams(method="grid-radius"), seg.kept, index, seg.labels)
    normals[::97] = np.nan  # rows the kernel must leave out (a real frame's segments have few)
    ids, labels = np.unique(seg.labels[index], return_inverse=True)
    assert len(ids) >= 3
    features = np.concatenate([cloud.points[index].astype(np.float64), cloud.colors[index].astype(np.float64),
                               normals], axis=1)
    count, mean, scatter, _ = _kernels.segment_moments(cloud.points, cloud.colors, normals, index, labels, len(ids))
    ref_count, ref_mean, ref_scatter = _kernels.label_scatter(features, labels, len(ids))
    np.testing.assert_array_equal(count, ref_count)
    np.testing.assert_array_equal(mean, ref_mean)
    np.testing.assert_array_equal(scatter, ref_scatter)
