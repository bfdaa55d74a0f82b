"""The descriptor setting ``support_height``: one more block, the log of a segment's top height
above the support plane, from frames (the segmentation's plane) and from simulated training
views (their ``views.csv``)."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import DatasetError, DescriptorError
from occlusion_cli.features.covariance import (
    MIN_TOP_HEIGHT_M,
    TOP_PERCENTILE,
    DescriptorConfig,
    describe,
    top_heights,
)
from occlusion_cli.learn.cache import DescriptorCache
from occlusion_cli.learn.dataset import load_dataset

GEOMETRY = ("x", "y", "z", "nx", "ny", "nz")


def test_top_heights_are_numpys_percentile_of_each_segments_heights():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 3))
    points[rng.random(500) < 0.05] = np.nan  # missing points are left out
    label = rng.integers(0, 4, 500)
    label[label == 3] = 2  # label 3 has no point at all
    plane = np.array([0.0, 0.6, 0.8, 0.25])
    got = top_heights(points, label, 4, plane)
    for k in range(3):
        at = (label == k) & np.isfinite(points).all(axis=1)
        heights = points[at] @ plane[:3] + plane[3]
        assert got[k] == pytest.approx(np.percentile(heights, TOP_PERCENTILE), abs=1e-12)
    assert np.isnan(got[3])


def test_the_setting_adds_one_number_and_round_trips_through_the_model_dict():
    plain = DescriptorConfig(features=GEOMETRY)
    tall = DescriptorConfig(features=GEOMETRY, support_height=True)
    assert tall.block_lengths == (*plain.block_lengths, 1)
    assert tall.vector_length == plain.vector_length + 1
    assert DescriptorConfig.from_dict(tall.to_dict()) == tall
    # a model file written before the setting existed keeps its descriptor
    old = plain.to_dict()
    del old["support_height"]
    assert DescriptorConfig.from_dict(old) == plain


def _standing_boxes() -> tuple[PointCloud, np.ndarray, np.ndarray, np.ndarray]:
    """Two boxes' points (uniform in their volumes, tops 0.10 m and 0.25 m above the floor) in
    a camera frame 0.6 m above the floor and pitched 30 degrees down: the cloud, the labels,
    the floor plane in the camera frame and the points' world heights."""
    rng = np.random.default_rng(1)
    world = []
    labels = []
    for k, (x, top) in enumerate(((-0.2, 0.10), (0.2, 0.25))):
        p = rng.uniform([x - 0.05, 1.45, 0.0], [x + 0.05, 1.55, top], size=(400, 3))
        world.append(p)
        labels.append(np.full(400, k))
    w = np.concatenate(world)
    # camera at (0, 0, 0.6) looking along world +y, pitched 30 degrees down; optical z forward,
    # y down: world <- camera rotation columns are the camera axes in the world
    t = math.radians(30.0)
    forward = np.array([0.0, math.cos(t), -math.sin(t)])
    right = np.array([1.0, 0.0, 0.0])
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward], axis=1)
    camera = (w - [0.0, 0.0, 0.6]) @ rotation  # world -> camera
    # the floor (world z = 0) in the camera frame, normal up
    up_in_camera = rotation.T @ np.array([0.0, 0.0, 1.0])
    plane = np.r_[up_in_camera, 0.6]
    return PointCloud(points=camera.astype(np.float32)), np.concatenate(labels), plane, w[:, 2]


def test_a_frames_descriptor_ends_with_the_log_of_each_segments_top_height():
    cloud, labels, plane, world_z = _standing_boxes()
    config = DescriptorConfig(features=("x", "y", "z"), support_height=True)
    ids, vectors = describe(cloud, labels, config, support_plane=plane)
    _, plain = describe(cloud, labels, DescriptorConfig(features=("x", "y", "z")))
    assert np.array_equal(vectors[:, :-1], plain)  # the covariance blocks are unchanged
    for row, k in enumerate(ids):
        truth = np.percentile(world_z[labels == k], TOP_PERCENTILE)  # heights in the world
        assert truth == pytest.approx(0.95 * (0.10, 0.25)[k], abs=0.005)  # uniform in height
        assert vectors[row, -1] == pytest.approx(math.log(truth), abs=1e-6)  # float32 points


def test_without_a_support_plane_the_setting_is_an_error_not_a_guess():
    cloud, labels, _, _ = _standing_boxes()
    config = DescriptorConfig(features=("x", "y", "z"), support_height=True)
    with pytest.raises(DescriptorError, match="support"):
        describe(cloud, labels, config)
    # a frame with no segment needs no plane: nothing to describe
    ids, vectors = describe(cloud, np.full(len(cloud), -1), config)
    assert len(ids) == 0 and vectors.shape == (0, config.vector_length)


def test_heights_below_the_floor_are_floored_before_the_log():
    cloud, labels, plane, _ = _standing_boxes()
    sunk = plane.copy()
    sunk[3] -= 0.5  # a plane above both boxes: every height negative
    config = DescriptorConfig(features=("x", "y", "z"), support_height=True)
    _, vectors = describe(cloud, labels, config, support_plane=sunk)
    assert np.all(vectors[:, -1] == math.log(MIN_TOP_HEIGHT_M))


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    from occlusion_cli.sim.objects import class_names, make_object
    from occlusion_cli.sim.run import ViewSampling, write_training_views
    from occlusion_cli.sim.sensor import XtionSensor

    root = tmp_path_factory.mktemp("views")
    rng = np.random.default_rng(3)
    objs = [make_object("mug", rng, "mug_000"), make_object("paper_towel_roll", rng, "roll_000")]
    write_training_views(objs, class_names(), XtionSensor(width=160, height=120), ViewSampling(n_views=3), 4, root)
    return root, objs


def test_training_views_heights_are_the_objects_heights_above_the_floor(views):
    """The last number of each view's descriptor is the log of its points' top height in the
    world (the camera pose of views.csv moving the points; the object stands on z = 0)."""
    from occlusion_cli.io.pcd import read_pcd, viewpoint_to_pose
    from occlusion_cli.motion.frames import transform_points

    root, objs = views
    table = load_dataset(root, DescriptorConfig(features=GEOMETRY, support_height=True))
    with open(root / "views.csv", newline="") as handle:
        poses = {r["view"]: viewpoint_to_pose(tuple(float(r[k]) for k in ("tx", "ty", "tz", "qw", "qx", "qy", "qz")))
                 for r in csv.DictReader(handle)}
    assert len(table) == len(poses) == 6
    for source, vector, cls in zip(table.sources, table.vectors, table.classes, strict=True):
        cloud = read_pcd(source)
        view = source[len(str(root)) + 1:]
        world_z = transform_points(poses[view], cloud.points[cloud.finite_mask()].astype(np.float64))[:, 2]
        assert vector[-1] == pytest.approx(math.log(np.percentile(world_z, TOP_PERCENTILE)), abs=1e-6)
        height = next(o for o in objs if o.class_name == cls).mesh.extent_m[2]
        assert math.exp(vector[-1]) == pytest.approx(height, abs=0.02)  # the top seen, within 2 cm


def test_the_cache_keeps_the_heights(views, tmp_path):
    root, _ = views
    config = DescriptorConfig(features=GEOMETRY, support_height=True)
    cache = DescriptorCache(tmp_path / "cache")
    first = load_dataset(root, config, cache)
    again = load_dataset(root, config, cache)
    assert cache.hits == len(first) and np.array_equal(first.vectors, again.vectors)
    # the same files described without the height share nothing with those entries
    assert load_dataset(root, DescriptorConfig(features=GEOMETRY), cache).vectors.shape[1] == first.vectors.shape[1] - 1


def test_a_dataset_without_views_csv_names_the_file_it_cannot_describe(views, tmp_path):
    import shutil

    root, _ = views
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    (copy / "views.csv").unlink()
    with pytest.raises(DatasetError, match="support plane") as info:
        load_dataset(copy, DescriptorConfig(features=GEOMETRY, support_height=True))
    assert "view_" in str(info.value)
    # a damaged row names the table and its line
    rows = (root / "views.csv").read_text().splitlines()
    (copy / "views.csv").write_text("\n".join([rows[0], rows[1].replace(rows[1].split(",")[3], "x", 1), *rows[2:]]))
    with pytest.raises(DatasetError, match=r"views\.csv.*line 2"):
        load_dataset(copy, DescriptorConfig(features=GEOMETRY, support_height=True))
    (copy / "views.csv").write_bytes(b"view,tx\n\xff\xfe\x00garbage\n")  # not text at all
    with pytest.raises(DatasetError, match=r"views\.csv.*cannot read"):
        load_dataset(copy, DescriptorConfig(features=GEOMETRY))
