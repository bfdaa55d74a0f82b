"""Observations of a rendered frame: world frame, completeness, occluder pairs, view model.

The scene is built so that the truth is known by construction: a wide box behind a tall post
(which splits the box into two pieces in the image), and a can standing alone to the side.
"""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.segment import segment_cloud
from occlusion_cli.sim.objects import (
    ObjectInstance,
    ObjectMesh,
    Texture,
    box,
    class_names,
    make_object,
)
from occlusion_cli.sim.scene import PlacedObject, Scene, yaw_pose
from occlusion_cli.sim.sensor import XtionSensor, look_at
from occlusion_cli.track.observe import cell_centres, cell_keys, neighbour_keys, observe_frame

SENSOR = XtionSensor(width=160, height=120, dropout=0.0)
EYE = np.array([0.0, -1.6, 0.3])


def _block(name: str, lo, hi) -> ObjectInstance:
    v, t = box(lo, hi)
    return ObjectInstance(name, "cereal_box", ObjectMesh(v, t, np.zeros(len(t), np.int32), (Texture((120, 90, 60)),)))


@pytest.fixture(scope="module")
def observed():
    names = class_names()
    can = make_object("coffee_can", np.random.default_rng(3), "can")
    scene = Scene([
        PlacedObject(1, 5, _block("wide box", (-0.25, -0.03, 0.0), (0.25, 0.03, 0.2)), yaw_pose(0.0, 0.0, 0.0)),
        PlacedObject(2, 5, _block("post", (-0.03, -0.03, 0.0), (0.03, 0.03, 0.5)), yaw_pose(0.0, -0.35, 0.0)),
        PlacedObject(3, 1, can, yaw_pose(0.55, -0.1, 0.0)),
    ], names)
    frame = SENSOR.render(scene, look_at(EYE, np.array([0.1, 0.0, 0.15])), np.random.default_rng(0))
    cloud = frame.cloud
    seg = segment_cloud(cloud)
    truth = cloud.field("label").astype(np.int64)
    owner = {}
    for info in seg.clusters:
        values, counts = np.unique(truth[seg.labels == info.id], return_counts=True)
        owner[info.id] = int(values[np.argmax(counts)])
    return cloud, seg, owner, observe_frame(7, cloud, seg, cell_m=0.02)


def test_segments_are_moved_to_the_world_frame(observed):
    cloud, seg, owner, obs = observed
    assert obs.frame == 7 and obs.sensor == pytest.approx(EYE)
    by_segment = {o.segment_id: o for o in obs.observations}
    assert set(by_segment) == {c.id for c in seg.clusters}
    can = next(o for o in obs.observations if owner[o.segment_id] == 3)
    assert can.centroid[:2] == pytest.approx([0.55, -0.1], abs=0.06)  # the can's visible half
    assert 0.0 <= can.points[:, 2].min() and can.points[:, 2].max() <= 0.19
    # its cells are where its points are
    centres = cell_centres(can.cells, 0.02)
    assert np.abs(centres - can.centroid[:2]).max() < 0.1
    assert set(cell_keys(can.points, 0.02).tolist()) <= set(can.cells.tolist())


def test_the_post_splits_the_box_and_the_pieces_have_an_occluder_between_them(observed):
    _cloud, _seg, owner, obs = observed
    pieces = [o.segment_id for o in obs.observations if owner[o.segment_id] == 1]
    post = next(o.segment_id for o in obs.observations if owner[o.segment_id] == 2)
    can = next(o.segment_id for o in obs.observations if owner[o.segment_id] == 3)
    assert len(pieces) == 2
    assert obs.occluder_between(*pieces)
    assert not obs.occluder_between(pieces[0], post) and not obs.occluder_between(pieces[1], post)
    # box and can: floor between them, nothing nearer
    assert not any(obs.occluder_between(p, can) for p in pieces)


def test_completeness_is_low_where_something_nearer_cuts_the_outline(observed):
    _cloud, _seg, owner, obs = observed
    by_owner: dict[int, list[float]] = {}
    for o in obs.observations:
        by_owner.setdefault(owner[o.segment_id], []).append(o.completeness)
    assert by_owner[3] == [pytest.approx(1.0)]  # the can: free all round
    assert by_owner[2][0] > 0.95  # the post: nearest of all
    assert all(c < 0.9 for c in by_owner[1])  # each box piece: one side against the post


def test_the_view_model_knows_what_the_camera_could_see(observed):
    cloud, _seg, _owner, obs = observed
    view = obs.view
    assert view is not None
    assert view.fx == pytest.approx(SENSOR.fx, rel=1e-3) and view.cy == pytest.approx(SENSOR.cy, abs=0.05)
    assert view.status(np.array([0.55, -0.1, 0.08]), 0.07) == "present"  # the can
    assert view.status(np.array([0.0, 0.0, 0.1]), 0.05) == "occluded"  # the box centre, behind the post
    assert view.status(np.array([-0.5, -0.3, 0.1]), 0.05) == "absent"  # open floor seen beyond
    assert view.status(np.array([0.0, -3.0, 0.1]), 0.05) == "outside"  # behind the camera


def test_unorganized_clouds_have_no_completeness_and_no_view(observed):
    cloud, _seg, _owner, _obs = observed
    flat = cloud.replace(shape=None)
    seg = segment_cloud(flat)
    obs = observe_frame(0, flat, seg, cell_m=0.02)
    assert obs.view is None and obs.occluded_pairs == frozenset()
    assert all(np.isnan(o.completeness) and o.weight_completeness == 1.0 for o in obs.observations)


def test_cell_keys_round_trip_and_neighbours():
    # the first and third points share the cell [0, 0.02) x [-0.02, 0)
    pts = np.array([[0.011, -0.013, 0.0], [-1.999, 3.001, 0.2], [0.019, -0.001, 0.1]])
    keys = cell_keys(pts, 0.02)
    assert len(keys) == 2
    assert sorted(map(tuple, np.round(cell_centres(keys, 0.02), 6))) == [(-1.99, 3.01), (0.01, -0.01)]
    around = cell_centres(neighbour_keys(cell_keys(pts[:1], 0.02)), 0.02)
    assert len(around) == 9 and np.abs(around - [0.01, -0.01]).max() == pytest.approx(0.02)
