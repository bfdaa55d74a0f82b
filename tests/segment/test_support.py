"""Support-plane selection: the table is found when boxes fill the view (synthetic scene and
crops of real mOSD scenes around their objects), and what goes with it."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli import xtion
from occlusion_cli.segment import SegmentParams, segment_cloud
from occlusion_cli.segment import support as support_module
from occlusion_cli.segment.support import beneath_fraction, select_support_plane


def _grid(lo, hi, step):
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def box_fills_the_view():
    """Camera at the origin looking along +z: a table at z = 1.2 m seen as a thin border, a
    box whose front face (z = 0.9 m) is twice the table's visible area, and the box's sides
    running back to the table. Returns (points, which) with which = 0 table, 1 front, 2 sides."""
    rng = np.random.default_rng(0)
    table = _grid((-0.40, -0.30, 1.2), (0.40, 0.30, 1.2), 0.01)
    table = table[(np.abs(table[:, 0]) > 0.28) | (np.abs(table[:, 1]) > 0.2)]  # around the box
    front = _grid((-0.25, -0.18, 0.9), (0.25, 0.18, 0.9), 0.005)
    sides = np.concatenate([_grid((x, -0.18, 0.9), (x, 0.18, 1.2), 0.01) for x in (-0.25, 0.25)])
    points = np.concatenate([table, front, sides])
    points[:, 2] += rng.normal(0, 0.001, len(points))
    which = np.repeat([0, 1, 2], [len(table), len(front), len(sides)])
    return points, which


def test_the_dominant_plane_is_the_box_face_the_support_rule_finds_the_table():
    points, which = box_fills_the_view()
    assert (which == 1).sum() > 1.5 * (which == 0).sum()
    dominant = select_support_plane(points, "dominant", 0.015, 200, 0)
    support = select_support_plane(points, "support", 0.015, 200, 0)
    assert dominant is not None and support is not None
    np.testing.assert_allclose(dominant.coefficients, [0, 0, -1, 0.9], atol=0.01)
    assert dominant.rule == "dominant" and dominant.removed[which == 1].all()
    np.testing.assert_allclose(support.coefficients, [0, 0, -1, 1.2], atol=0.01)
    assert support.rule == "support" and support.candidates >= 2
    # the table goes, the box stays (its sides down to the noise margin above the table)
    assert support.removed[which == 0].all() and not support.removed[which == 1].any()
    margin = 4 * xtion.depth_sigma_m(1.2)
    high = (which == 2) & (points[:, 2] < 1.2 - margin - 0.004)
    assert not support.removed[high].any()


def test_on_a_frame_larger_than_the_sample_the_table_is_found_and_removed_everywhere():
    """The rule decides on its 30,000-point sample (the dominant plane, the candidates, the
    refit) and removes over every point: the box-fills-the-view scene at twice the density."""
    points, which = box_fills_the_view()
    rng = np.random.default_rng(3)
    dense = np.concatenate([points, points + rng.normal(0, 0.0015, points.shape),
                            points + rng.normal(0, 0.0015, points.shape)])
    dense_which = np.tile(which, 3)
    assert len(dense) > support_module.SAMPLE
    support = select_support_plane(dense, "support", 0.015, 200, 0)
    assert support is not None and support.rule == "support" and support.candidates >= 2
    np.testing.assert_allclose(support.coefficients, [0, 0, -1, 1.2], atol=0.01)
    # every table point goes, though only a sample of them was fitted; the front face stays
    assert support.removed[dense_which == 0].all() and not support.removed[dense_which == 1].any()


def test_with_no_support_the_dominant_planes_inliers_go_among_all_points():
    """A wall seen through a window: the wall is the dominant plane but a fifth of the points
    lie beyond it, and the scatter beyond holds no plane. The fallback removes the dominant
    plane's inliers (closer than plane_distance_m) among all points, sample or not."""
    rng = np.random.default_rng(4)
    wall = _grid((-1.0, -0.75, 2.0), (1.0, 0.75, 2.0), 0.01)
    wall[:, 2] += rng.normal(0, 0.002, len(wall))
    beyond = rng.uniform([-1.0, -0.75, 2.2], [1.0, 0.75, 3.2], (len(wall) // 4, 3))
    points = np.concatenate([wall, beyond])
    assert len(points) > support_module.SAMPLE
    found = select_support_plane(points, "support", 0.015, 200, 0)
    assert found is not None and found.rule == "dominant (no plane with nothing beneath)"
    np.testing.assert_allclose(found.coefficients, [0, 0, -1, 2.0], atol=0.01)
    heights = points @ found.coefficients[:3] + found.coefficients[3]
    np.testing.assert_array_equal(found.removed, np.abs(heights) < 0.015)
    assert found.removed[: len(wall)].mean() > 0.99 and not found.removed[len(wall):].any()


def test_beneath_fraction_counts_the_far_side_only():
    plane = np.array([0.0, 0.0, -1.0, 1.0])  # z = 1, normal towards the sensor
    pts = np.array([[0, 0, 0.5], [0, 0, 0.9], [0, 0, 1.0], [0, 0, 1.2], [0, 0, 1.001]])
    # off the plane (|h| >= 0.015): 0.5, 0.9 (in front), 1.2 (beyond): 1 of 3
    assert beneath_fraction(pts, plane, 0.015) == pytest.approx(1 / 3)


def test_support_removes_what_lies_beneath_and_a_noise_margin_above():
    rng = np.random.default_rng(1)
    table = _grid((-0.5, -0.5, 1.0), (0.5, 0.5, 1.0), 0.01)
    table[:, 2] += rng.normal(0, 0.0005, len(table))
    sigma = float(xtion.depth_sigma_m(1.0))
    probes = np.array([
        [0.0, 0.0, 1.0 - 2.0 * sigma],   # within the noise margin above: removed
        [0.1, 0.0, 1.0 - 6.0 * sigma],   # a handle 12 mm above the table: kept
        [0.2, 0.0, 1.0 + 0.030],         # 3 cm beneath the table: removed (not an object)
    ])  # fmt: skip
    box = _grid((-0.1, -0.1, 0.85), (0.1, 0.1, 0.95), 0.01)  # an object standing on it
    support = select_support_plane(np.concatenate([table, box, probes]), "support", 0.015, 200, 0)
    assert support is not None and support.rule == "support"
    assert support.removed[: len(table)].all() and not support.removed[len(table) : -3].any()
    assert support.removed[-3:].tolist() == [True, False, True]


def test_pipeline_reports_the_rule():
    points, which = box_fills_the_view()
    from occlusion_cli.cloud import PointCloud

    cloud = PointCloud(points=points.astype(np.float32))
    seg = segment_cloud(cloud, SegmentParams(plane_selection="support", min_range_m=0.0))
    assert seg.plane_rule == "support" and seg.summary()["plane_rule"] == "support"
    assert seg.plane_mask[which == 0].all() and not seg.plane_mask[which == 1].any()
    assert SegmentParams().plane_selection == "support"  # the default
    dominant = SegmentParams(min_range_m=0.0, plane_selection="dominant")
    assert segment_cloud(cloud, dominant).plane_rule == "dominant"


# mOSD scenes whose crop around the objects makes RANSAC's dominant plane a box face (found
# by cropping every learn scene; the support rule is tested on all crops of these scenes).
CROPPED_SCENES = [0, 2, 7, 9, 19, 20, 21, 25, 41, 42]


@pytest.mark.slow
def test_support_finds_the_table_in_crops_where_objects_fill_the_view(shared_data):
    from occlusion_cli.io.pcd import read_pcd

    wrong_dominant = 0
    for k in CROPPED_SCENES:
        cloud = read_pcd(shared_data(f"mosd/learn{k}.pcd"))
        h, w = cloud.shape
        label = cloud.field("label").reshape(h, w)
        # the truth: the least-squares plane of all the scene's table points (labels 1-9)
        table_all = cloud.points[(label.reshape(-1) >= 1) & (label.reshape(-1) <= 9)].astype(float)
        centroid = table_all.mean(axis=0)
        normal = np.linalg.eigh((table_all - centroid).T @ (table_all - centroid))[1][:, 0]
        rows, cols = np.nonzero(label >= 10)
        for margin in (0, 10):
            box = (slice(max(rows.min() - margin, 0), rows.max() + margin + 1),
                   slice(max(cols.min() - margin, 0), cols.max() + margin + 1))
            pts = cloud.points.reshape(h, w, 3)[box].reshape(-1, 3).astype(np.float64)
            lab = label[box].reshape(-1)
            ok = np.isfinite(pts[:, 2])
            pts, lab = pts[ok], lab[ok]
            objects = lab >= 10
            for rule in ("dominant", "support"):
                found = select_support_plane(pts, rule, 0.015, 1000, 0)
                assert found is not None
                n, d = found.coefficients[:3], found.coefficients[3]
                # the table plane: normals within 3 degrees, 5 mm apart at the table's centroid
                is_table = abs(n @ normal) > np.cos(np.radians(3)) and abs(n @ centroid + d) < 0.005
                if rule == "support":
                    assert is_table, (k, margin, found.rule)
                    # what is removed is the table: a few object points touching it at most
                    # (0-2.7 % in these crops; the 15 mm band of the dominant rule takes
                    # 3-10 % of the objects of the full cylinder scenes)
                    assert (found.removed & objects).sum() <= 0.05 * objects.sum(), (k, margin)
                else:
                    wrong_dominant += not is_table
    assert wrong_dominant >= 10  # the test scenes are ones where the old rule fails



@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_compiled_passes_count_what_numpy_counts(dtype):
    """The support rule's compiled passes against its numpy formulas: a candidate's count and
    share beneath (on the float64 sample), the fallback's inliers (on a frame with NaN rows
    outside its mask, read as double)."""
    if not support_module._kernels.available():
        pytest.skip("compiled kernels not built")
    rng = np.random.default_rng(4)
    wall = _grid((-1.0, -0.75, 2.0), (1.0, 0.75, 2.0), 0.01)
    wall[:, 2] += rng.normal(0, 0.004, len(wall))
    points = np.concatenate([wall, rng.uniform([-1.0, -0.75, 1.0], [1.0, 0.75, 3.2], (len(wall) // 4, 3))])
    plane = np.array([0.01, -0.02, -1.0, 2.0]) / np.linalg.norm([0.01, -0.02, -1.0])
    height = support_module.heights(points, plane)
    count, beneath = support_module._judged(points, plane, 0.006, 0.015)
    assert count == np.count_nonzero(np.abs(height) < 0.006)
    off = np.abs(height) >= 0.015
    assert beneath == np.count_nonzero(height <= -0.015) / np.count_nonzero(off) == beneath_fraction(points, plane, 0.015)
    frame = points.astype(dtype)
    mask = rng.random(len(frame)) < 0.9
    frame[~mask] = np.nan
    within = support_module._within(frame, plane, 0.015, mask)
    with np.errstate(invalid="ignore"):
        want = (np.abs(support_module.heights(frame.astype(np.float64), plane)) < 0.015) & mask
    np.testing.assert_array_equal(within, want)
    assert within.sum() > 0.5 * len(wall)
