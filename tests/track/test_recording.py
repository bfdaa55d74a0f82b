"""RecordingTracker on rendered frames: a can and a box seen apart, then touching (segmentation
merges them); the merged segment is divided between their tracks and each part classified."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.pipeline import classify_frame
from occlusion_cli.segment.params import SegmentParams
from occlusion_cli.sim.objects import (
    ObjectInstance,
    ObjectMesh,
    Texture,
    box,
    class_names,
    make_object,
)
from occlusion_cli.sim.run import ViewSampling, render_training_views
from occlusion_cli.sim.scene import PlacedObject, Scene, yaw_pose
from occlusion_cli.sim.sensor import XtionSensor, look_at
from occlusion_cli.track.recording import RecordingTracker

SENSOR = XtionSensor(width=160, height=120, dropout=0.0)
# Euclidean clustering merges touching objects whatever the default method does: the case
# under test is the tracker's, not the segmentation's.
MERGING = SegmentParams(method="euclidean")
NAMES = class_names()
BOX = NAMES.index("cereal_box") + 1
CAN = NAMES.index("coffee_can") + 1


def _box() -> ObjectInstance:
    v, t = box((-0.1, -0.04, 0.0), (0.1, 0.04, 0.26))
    return ObjectInstance("box", "cereal_box", ObjectMesh(v, t, np.zeros(len(t), np.int32), (Texture((200, 150, 60)),)))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from occlusion_cli.features.covariance import DescriptorConfig, describe
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import load_model, save_model, training_set_sha256

    config = DescriptorConfig(features=("x", "y", "z", "nx", "ny", "nz"))
    vectors, names = [], []
    for i, cls in enumerate(["coffee_can", "cereal_box"] * 3):
        obj = make_object(cls, np.random.default_rng(200 + i), f"{cls}_{i}")
        for seg in render_training_views(obj, NAMES, SENSOR, ViewSampling(n_views=6, partial_views=1), seed=i, stream=1):
            labels = np.where(seg.finite_mask(), 0, -1)
            _, vec = describe(seg, labels, config, normal_support=labels >= 0)
            vectors.append(vec)
            names.append(cls)
    X, y = np.vstack(vectors), np.array(names)
    path = tmp_path_factory.mktemp("model") / "m.npz"
    save_model(path, LogEuclideanSVC(C=10.0, probability=True).fit(X, y), config, training_set_sha256(X, y))
    return load_model(path)


def _frames(gap_m: float, n: int, start: int):
    """``n`` frames of the can beside the box, ``gap_m`` between them, camera 1.4 m away."""
    can = make_object("coffee_can", np.random.default_rng(9), "can")
    radius = float(can.mesh.extent_m[0]) / 2
    scene = Scene([PlacedObject(1, BOX, _box(), yaw_pose(0.0, 0.0, 0.0)),
                   PlacedObject(2, CAN, can, yaw_pose(-0.1 - gap_m - radius, 0.0, 0.0))], NAMES)
    for k in range(start, start + n):
        eye = np.array([0.02 * k - 0.1, -1.4, 0.35])
        yield SENSOR.render(scene, look_at(eye, np.array([-0.05, 0.0, 0.12])), np.random.default_rng(k), stamp_ns=k).cloud


def test_a_merged_segment_is_divided_between_its_tracks_and_each_part_classified(model):
    classes = [str(c) for c in model.estimator.classes_]
    fuser = RecordingTracker(classes, model=model)
    truth = {}
    for k, cloud in enumerate(list(_frames(0.04, 3, 0)) + list(_frames(0.0005, 3, 3))):
        found = classify_frame(cloud, model, MERGING)
        _, assigned = fuser.add(k, cloud, found)
        label = cloud.field("label").astype(int)
        for seg_id, links in assigned.items():
            owners = set(np.unique(label[(found.segmentation.labels == seg_id) & (label > 0)]).tolist())
            truth[(k, seg_id)] = (owners, links)
    # apart: two segments, one track each; touching: one segment, a merge of the same two tracks
    apart = {k: [v for (f, _), v in truth.items() if f == k] for k in range(3)}
    tracks = {}
    for k in range(3):
        assert len(apart[k]) == 2
        for owners, links in apart[k]:
            (owner,) = owners
            tracks.setdefault(owner, set()).add(links[0][0])
    assert all(len(ids) == 1 for ids in tracks.values()) and len(tracks) == 2
    box_track, can_track = next(iter(tracks[1])), next(iter(tracks[2]))
    for k in range(3, 6):
        (merged,) = [v for (f, _), v in truth.items() if f == k]
        owners, links = merged
        assert owners == {1, 2}
        assert sorted(t for t, _ in links) == sorted([box_track, can_track]) and {r for _, r in links} == {"merge"}
    # each track has a part view in each merged frame, classified on its own
    for track_id, cls in ((box_track, "cereal_box"), (can_track, "coffee_can")):
        parts = [v for v in fuser.tracker.tracks[track_id].views if v.role == "part"]
        assert [v.frame for v in parts] == [3, 4, 5]
        assert all(v.observation.probabilities is not None and 0 < v.observation.completeness < 1 for v in parts)
        assert sum(v.observation.label == cls for v in parts) >= 2
    named = {o.track_id: o.label for o in fuser.objects()}
    assert named[box_track] == "cereal_box" and named[can_track] == "coffee_can"


def test_without_a_model_merged_segments_only_count_as_seen(model):
    classes = [str(c) for c in model.estimator.classes_]
    fuser = RecordingTracker(classes)
    for k, cloud in enumerate(list(_frames(0.04, 3, 0)) + list(_frames(0.0005, 2, 3))):
        fuser.add(k, cloud, classify_frame(cloud, model, MERGING))
    roles = {v.role for t in fuser.tracker.objects() for v in t.views}
    assert roles == {"alone", "merge"}
