"""The fast path of classify_frame against its exact counterparts: the defaults a user gets,
the batched covariances against the per-segment formula, and model files written with the old
default normals (radius), which must keep describing frames with radius normals."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.features.covariance import (
    DescriptorConfig,
    covariance_of_features,
    describe,
    describe_segmentation,
    feature_matrix,
    segment_covariances,
)
from occlusion_cli.features.normals import NormalParams, cloud_normals
from occlusion_cli.learn.estimator import LogEuclideanSVC
from occlusion_cli.learn.modelfile import load_model, save_model, training_set_sha256
from occlusion_cli.pipeline import classify_frame
from occlusion_cli.segment import SegmentParams, segment_cloud

F, H, W = 300.0, 120, 160
# euclidean-grid and CORE's dominant plane: the fast path of the paper's segmentation, which
# these tests compare with the exact one (the default method, crease, is tested in
# tests/segment/test_crease.py; it splits these frames' box tops, seen at 82 degrees incidence)
PARAMS = SegmentParams(min_range_m=0.3, max_range_m=3.0, min_cluster_size=50, method="euclidean-grid",
                       plane_selection="dominant")


def render(seed: int, kinds: tuple[str, ...] = ("box", "ball")) -> PointCloud:
    """A pinhole image (F, H x W) of a floor 0.4 m below the camera with a box (a front face
    and a top) and a ball standing on it; colours per object, 1 mm depth noise."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    ray = np.stack([(u - W / 2) / F, (v - H / 2) / F, np.ones((H, W))], axis=-1)
    depth = np.full((H, W), np.inf)
    colour = np.zeros((H, W, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = 0.4 / ray[..., 1]  # floor: y = 0.4 (y points down)
    hit = (t > 0) & (t < 4.0)
    depth[hit], colour[hit] = t[hit], (90, 90, 90)
    for k, kind in enumerate(kinds):
        cx, cz = -0.25 + 0.5 * k + rng.uniform(-0.05, 0.05), 1.4 + rng.uniform(-0.1, 0.1)
        size = rng.uniform(0.15, 0.25)
        tint = (200, 60, 40) if kind == "box" else (40, 80, 200)
        if kind == "box":
            for normal, offset in (
                ((0, 0, 1), cz - size / 2),  # front face z = cz - s/2
                ((0, 1, 0), 0.4 - size),  # top face y = 0.4 - s
            ):
                with np.errstate(divide="ignore", invalid="ignore"):
                    tt = offset / (ray @ np.array(normal, float))
                    p = ray * tt[..., None]
                inside = (np.abs(p[..., 0] - cx) <= size / 2) & (p[..., 1] >= 0.4 - size - 1e-9) & (p[..., 1] <= 0.4)
                inside &= (p[..., 2] >= cz - size / 2 - 1e-9) & (p[..., 2] <= cz + size / 2) & (tt > 0)
                closer = inside & (tt < depth)
                depth[closer], colour[closer] = tt[closer], tint
        else:
            centre = np.array([cx, 0.4 - size / 2, cz])
            d = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
            b = d @ centre
            disc = b * b - (centre @ centre - (size / 2) ** 2)
            with np.errstate(invalid="ignore"):
                tt = (b - np.sqrt(disc)) / np.linalg.norm(ray, axis=-1)
            closer = (disc > 0) & (tt > 0) & (tt < depth)
            depth[closer], colour[closer] = tt[closer], tint
    depth = np.where(np.isfinite(depth), depth + rng.normal(0, 0.001, depth.shape), np.nan)
    points = (ray * depth[..., None]).reshape(-1, 3)
    rgb = np.clip(colour.reshape(-1, 3) + rng.normal(0, 6, (H * W, 3)), 0, 255).astype(np.uint8)
    return PointCloud(points.astype(np.float32), colors=rgb, shape=(H, W))


def test_defaults_are_the_fast_path_and_it_segments_as_the_exact_one():
    assert SegmentParams().method == "auto" and SegmentParams().plane_method == "lean"
    assert DescriptorConfig().normals.method == "grid-radius"
    cloud = render(0)
    assert segment_cloud(cloud, SegmentParams(min_range_m=0.3)).method == "crease"  # auto, organized
    fast = segment_cloud(cloud, PARAMS)
    exact = segment_cloud(cloud, SegmentParams(min_range_m=0.3, max_range_m=3.0, min_cluster_size=50,
                                               method="euclidean", plane_method="ransac",
                                               plane_selection="dominant"))
    assert fast.method == "euclidean-grid" and exact.method == "euclidean"
    assert np.array_equal(fast.plane_mask, exact.plane_mask)
    assert np.array_equal(fast.labels, exact.labels)
    assert len(fast.clusters) == 2


@pytest.mark.parametrize("normalisation", ["raw", "core"])
@pytest.mark.parametrize("features", ["xyz,rgb,normals", "xyz,normals", "rgb"])
def test_batched_covariances_equal_the_per_segment_formula(normalisation, features):
    rng = np.random.default_rng(4)
    n = 3000
    points = rng.normal(size=(n, 3)) * [0.1, 0.2, 0.05] + [0.0, 0.0, 1.5]
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[rng.random(n) < 0.05] = np.nan  # points without a normal are dropped
    colors = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    labels = rng.integers(0, 6, n) * 7  # sparse ids 0, 7, ..., 35
    labels[rng.random(n) < 0.2] = -1  # in no segment
    labels[:2] = 42  # a segment of 2 points: too small, left out
    cloud = PointCloud(points, colors=colors)
    config = DescriptorConfig(features=features, normalisation=normalisation)
    ids, covs = segment_covariances(cloud, labels, config, normals=normals, skip_small=True)
    assert ids.tolist() == [0, 7, 14, 21, 28, 35]
    for seg, cov in zip(ids, covs, strict=True):
        idx = np.flatnonzero(labels == seg)
        want = covariance_of_features(feature_matrix(points[idx], colors[idx], normals[idx], config), config)
        np.testing.assert_allclose(cov, want, rtol=1e-9, atol=1e-15)


def _old_model_file(tmp_path, training_clouds):
    """A model trained and saved with the old default normals (radius 0.03 m), its manifest
    as the code before the grid methods wrote it (no depth_change_factor)."""
    old = DescriptorConfig(normals=NormalParams(method="radius", radius_m=0.03, k=30, min_neighbours=3))
    X, y = [], []
    for cloud in training_clouds:
        seg = segment_cloud(cloud, PARAMS)
        ids, vectors = describe_segmentation(cloud, seg, old)
        # name each segment by the colour it wears (red: box, blue: ball)
        for i, v in zip(ids, vectors, strict=True):
            red = cloud.colors[seg.labels == i][:, 0].mean() > 120
            X.append(v)
            y.append("box" if red else "ball")
    est = LogEuclideanSVC(C=10.0, probability=False).fit(np.array(X), np.array(y))
    path = tmp_path / "old.npz"
    save_model(path, est, old, training_set_sha256(np.array(X), np.array(y)))
    with np.load(path, allow_pickle=False) as archive:
        arrays = {k: archive[k] for k in archive.files}
    manifest = json.loads(arrays["manifest"].tobytes().decode())
    manifest["descriptor"]["normals"] = {"method": "radius", "radius_m": 0.03, "k": 30, "min_neighbours": 3}
    arrays["manifest"] = np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    path.write_bytes(buffer.getvalue())
    return path


def test_a_model_made_with_the_old_default_normals_keeps_describing_with_them(tmp_path):
    training = [render(seed) for seed in (1, 2, 3)]
    path = _old_model_file(tmp_path, training)
    model = load_model(path)
    assert model.descriptor.normals.method == "radius"
    assert model.descriptor.normals != DescriptorConfig().normals  # the default moved on
    cloud = render(7)
    found = classify_frame(cloud, model, PARAMS)
    assert len(found.ids) == 2
    # independently: radius normals (open3d, over the filtered cloud) and the descriptor
    seg = found.segmentation
    radius = cloud_normals(cloud, NormalParams(method="radius", radius_m=0.03), seg.kept)
    ids, vectors = describe(cloud, seg.labels, model.descriptor, normals=radius, skip_small=True)
    np.testing.assert_array_equal(found.ids, ids)
    np.testing.assert_allclose(found.vectors, vectors, rtol=1e-9, atol=1e-9)
    # the same frame with the new default normals gives other descriptors
    _, new = describe_segmentation(cloud, seg, DescriptorConfig())
    assert np.linalg.norm(new - vectors, axis=1).min() > 1e-3
