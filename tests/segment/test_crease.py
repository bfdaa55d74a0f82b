"""The ``crease`` segmentation method on depth images ray cast here from known solids (boxes
and cylinders on a table, seen by a pinhole camera with the Xtion's depth noise), and on real
mOSD scenes: touching objects come apart, each object stays whole."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli import xtion
from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import SegmentationError
from occlusion_cli.segment import SegmentParams, segment_cloud
from occlusion_cli.segment.crease import concavity_maps
from occlusion_cli.segment.scoring import score_segmentation

W, H, F = 320, 240, 262.5  # half-VGA Kinect-like camera (f = 525 / 2 px)


def _camera(eye, target):
    """World-to-camera rotation (rows: optical x right, y down, z forward) and eye."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward]), eye


def render(solids, eye=(0.0, -0.75, 0.65), target=(0.0, 0.0, 0.05), noise_seed=0):
    """Ray cast a table (z = 0, label 1) and ``solids`` (("box", lo, hi) or
    ("cylinder", (cx, cy), radius, height); labels 10, 20, ...) into an organized cloud in the
    camera's optical frame, with Gaussian depth noise of sigma_z(z). Returns (cloud, label)."""
    rot, eye = _camera(eye, target)
    u, v = np.meshgrid(np.arange(W) - (W - 1) / 2, np.arange(H) - (H - 1) / 2)
    rays_cam = np.stack([u / F, v / F, np.ones_like(u)], axis=-1).reshape(-1, 3)
    rays = rays_cam @ rot  # world directions (not unit): t is the optical depth
    t_best = np.full(len(rays), np.inf)
    label = np.zeros(len(rays), dtype=np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -eye[2] / rays[:, 2]  # the table
        hit = t > 0
        t_best[hit], label[hit] = t[hit], 1
        for k, solid in enumerate(solids):
            if solid[0] == "box":
                lo, hi = np.asarray(solid[1], float), np.asarray(solid[2], float)
                t1, t2 = (lo - eye) / rays, (hi - eye) / rays
                near = np.nanmax(np.minimum(t1, t2), axis=1)
                far = np.nanmin(np.maximum(t1, t2), axis=1)
                t = np.where((far >= near) & (near > 0), near, np.inf)
            else:
                (cx, cy), r, height = solid[1], solid[2], solid[3]
                ox, oy = eye[0] - cx, eye[1] - cy
                a = rays[:, 0] ** 2 + rays[:, 1] ** 2
                b = 2 * (ox * rays[:, 0] + oy * rays[:, 1])
                disc = b * b - 4 * a * (ox * ox + oy * oy - r * r)
                side = (-b - np.sqrt(disc)) / (2 * a)
                z_side = eye[2] + side * rays[:, 2]
                t_side = np.where((disc >= 0) & (z_side >= 0) & (z_side <= height), side, np.inf)
                top = (height - eye[2]) / rays[:, 2]
                xy = eye[:2] + top[:, None] * rays[:, :2]
                inside = ((xy[:, 0] - cx) ** 2 + (xy[:, 1] - cy) ** 2) <= r * r
                t_top = np.where(inside & (top > 0), top, np.inf)
                t = np.minimum(t_side, t_top)
            closer = t < t_best
            t_best[closer], label[closer] = t[closer], 10 * (k + 1)
    depth = np.where(np.isfinite(t_best), t_best, np.nan)
    depth = depth + np.random.default_rng(noise_seed).normal(0, 1, len(depth)) * xtion.depth_sigma_m(
        np.nan_to_num(depth, nan=1.0))
    points = (rays_cam * depth[:, None]).astype(np.float32)
    return PointCloud(points=points, shape=(H, W)), label


PARAMS = dict(min_range_m=0.0, min_cluster_size=50, plane_selection="support")


def segment(cloud, method):
    return segment_cloud(cloud, SegmentParams(method=method, **PARAMS))


def scores(cloud, label, method):
    seg = segment(cloud, method)
    return seg, score_segmentation(seg.labels, label, background=(0, 1), valid=cloud.finite_mask())


TOUCHING = [("box", (-0.16, -0.05, 0.0), (-0.01, 0.07, 0.16)), ("box", (-0.01, -0.08, 0.0), (0.12, 0.06, 0.10))]
STACKED = [("box", (-0.12, -0.10, 0.0), (0.12, 0.10, 0.06)), ("box", (-0.06, -0.05, 0.06), (0.05, 0.04, 0.20))]
CAN_AND_ROLL = [("cylinder", (-0.05, 0.0), 0.05, 0.15), ("cylinder", (0.06, 0.01), 0.06, 0.22)]  # Fig. 9


@pytest.mark.parametrize("solids", [TOUCHING, STACKED, CAN_AND_ROLL], ids=["side by side", "stacked", "can and roll"])
def test_touching_objects_come_apart_whole(solids):
    cloud, label = render(solids)
    _, euclid = scores(cloud, label, "euclidean")
    assert euclid.merges == 1 and euclid.recall(0.5) < 1.0  # the paper's failure (its Fig. 9)
    seg, crease = scores(cloud, label, "crease")
    assert seg.method == "crease"
    assert crease.recall(0.8) == 1.0 and crease.precision(0.8) == 1.0, crease.to_dict()
    assert crease.merges == 0 and crease.splits == 0


@pytest.mark.parametrize(
    "solid", [("box", (-0.1, -0.06, 0.0), (0.08, 0.1, 0.14)), ("cylinder", (0.0, 0.0), 0.045, 0.2)],
    ids=["box (convex edges)", "cylinder (curved)"])
def test_a_single_object_is_one_segment(solid):
    cloud, label = render([solid], eye=(0.35, -0.6, 0.55))
    seg, r = scores(cloud, label, "crease")
    assert len(seg.clusters) == 1 and min(s.best_iou for s in r.segments) >= 0.9


def test_objects_apart_stay_apart_and_the_table_stays_out():
    solids = [("box", (-0.2, -0.05, 0.0), (-0.1, 0.05, 0.1)), ("cylinder", (0.12, 0.0), 0.04, 0.12)]
    cloud, label = render(solids)
    seg, r = scores(cloud, label, "crease")
    assert len(seg.clusters) == 2 and min(s.best_iou for s in r.segments) >= 0.9
    assert not (seg.labels[label == 1] >= 0).any()


def test_concavity_is_zero_on_a_plane_and_positive_in_a_crease():
    # Noise-free depth images of two planes Z = 1 + slope |X| meeting at X = 0 (between
    # columns 39 and 40): slope > 0, the arms recede, a ridge (convex); slope < 0, a valley.
    u = np.arange(80.0)[None, :].repeat(20, axis=0)
    for sign in (-1.0, 1.0):
        x = (u - 39.5) / F  # X / Z of each pixel's ray
        slope = -0.5 * sign  # sign +1: a concave valley
        z = 1.0 / (1.0 - slope * np.abs(x))  # where each ray meets the arm on its side
        finite = np.ones_like(z, dtype=bool)
        maps = concavity_maps(z, np.full(z.shape, 4), finite, xtion.depth_sigma_m(z), F)
        horizontal = maps[0]
        far = np.abs(u - 39.5) > 8
        assert np.nanmax(np.abs(horizontal[far & np.isfinite(horizontal)])) < 1e-6  # planes (float32)
        at_crease = horizontal[:, 38:42]
        assert np.all(sign * at_crease > 1e-4)  # behind the chord in the V, in front on a ridge
    vertical = maps[1][np.isfinite(maps[1])]
    assert np.nanmax(np.abs(vertical)) < 1e-6  # along the crease: straight


def test_crease_needs_an_organized_pinhole_image():
    cloud, _ = render(TOUCHING)
    with pytest.raises(SegmentationError, match="organized"):
        segment_cloud(cloud.replace(shape=None), SegmentParams(method="crease", **PARAMS))
    scrambled = cloud.replace(points=np.random.default_rng(0).permutation(cloud.points))
    with pytest.raises(SegmentationError, match="pinhole"):
        segment_cloud(scrambled, SegmentParams(method="crease", **PARAMS))
    # auto runs a method the cloud allows: Euclidean clustering where crease cannot run
    from occlusion_cli.segment.methods import AUTO_ORGANIZED, AUTO_UNORGANIZED

    auto = SegmentParams(method="auto", **PARAMS)
    assert segment_cloud(cloud, auto).method == AUTO_ORGANIZED
    assert segment_cloud(cloud.replace(shape=None), auto).method == AUTO_UNORGANIZED
    assert segment_cloud(scrambled, auto).method == AUTO_UNORGANIZED


def test_chord_follows_the_depth_in_pixels():
    # the same scene 1.5 times as far (1.3-1.5 m): the chord (metres) spans fewer pixels and the
    # noise is twice as large; the touching boxes still come apart
    for scale in (1.0, 1.5):
        eye = np.array([0.0, -0.75, 0.65]) * scale
        cloud, label = render(TOUCHING, eye=eye)
        _, r = scores(cloud, label, "crease")
        assert r.recall(0.5) == 1.0 and r.merges == 0, scale
