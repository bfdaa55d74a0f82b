"""Observations of a rendered frame: world frame, completeness, occluder pairs, view model.

The scene is built so that the truth is known by construction: a wide box behind a tall post
(which splits the box into two pieces in the image), and a can standing alone to the side.
"""

from __future__ import annotations

import dataclasses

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


def _pairs_brute_force(labels, depth, plane, centroids, radius, margin):
    """The rule of observe._occluded_pairs written out line by line."""
    finite = np.isfinite(depth) & ~plane
    out = set()
    ids = sorted(centroids)
    for x, a in enumerate(ids):
        for b in ids[x + 1:]:
            if np.linalg.norm(centroids[a] - centroids[b]) > radius:
                continue
            t = min(np.median(depth[labels == a]), np.median(depth[labels == b])) - margin
            occ = finite & (depth < t)
            for lab, oc in ((labels, occ), (labels.T, occ.T)):
                lines = covered = 0
                for r in range(lab.shape[0]):
                    ca, cb = np.flatnonzero(lab[r] == a), np.flatnonzero(lab[r] == b)
                    if len(ca) == 0 or len(cb) == 0:
                        continue
                    if ca[-1] < cb[0]:
                        lo, hi = ca[-1] + 1, cb[0]
                    elif cb[-1] < ca[0]:
                        lo, hi = cb[-1] + 1, ca[0]
                    else:
                        continue
                    if hi <= lo:
                        continue
                    lines += 1
                    covered += oc[r, lo:hi].sum() >= 0.5 * (hi - lo)
                if lines and covered >= 0.5 * lines:
                    out.add((a, b))
                    break
    return frozenset(out)


def test_occluded_pairs_equal_the_rule_written_out(kernel_path):
    from occlusion_cli.track import observe

    rng = np.random.default_rng(5)
    checked = found = 0
    for case in range(30):
        h, w = 40, 50
        labels = np.full((h, w), -1)
        depth = np.full((h, w), 2.0) + rng.normal(0, 0.01, (h, w))
        centroids = {}
        for i in range(4):  # boxes at random places and depths, some overlapping in the image
            r, c = rng.integers(0, h - 8), rng.integers(0, w - 8)
            hh, ww = rng.integers(3, 12), rng.integers(3, 14)
            z = rng.uniform(0.8, 1.8)
            labels[r:r + hh, c:c + ww] = i
            depth[r:r + hh, c:c + ww] = z
            centroids[i] = np.array([c / 50.0, r / 50.0, z])
        for _ in range(2):  # occluders: nearer surfaces that are no segment
            r, c = rng.integers(0, h - 5), rng.integers(0, w - 5)
            depth[r:r + rng.integers(2, 20), c:c + rng.integers(2, 6)] = 0.5
        # and one object cut in two by a post in front of it, in every other case
        if case % 2 == 0:
            labels[5:15, 10:30], depth[5:15, 10:30] = 4, 1.5
            labels[5:15, 20:30] = 5
            centroids[4], centroids[5] = np.array([0.3, 0.2, 1.5]), np.array([0.5, 0.2, 1.5])
            depth[3:18, 18:20] = 0.5
        labels[depth < 0.6] = -1
        depth[(rng.random((h, w)) < 0.05) & (labels < 0)] = np.nan  # segment pixels are valid points
        plane = rng.random((h, w)) < 0.1
        present = {i: c for i, c in centroids.items() if np.any(labels == i)}
        got = observe._occluded_pairs(labels, depth, plane, present)
        assert got == _pairs_brute_force(labels, depth, plane, present, observe.PAIR_RADIUS_M, observe.DEPTH_MARGIN_M)
        checked += 1
        found += len(got)
    assert checked == 30 and found > 5  # the cases exercise the rule


def test_sensor_distance_is_numpys_norm_bit_for_bit(kernel_path):
    from occlusion_cli.track.observe import sensor_distance

    rng = np.random.default_rng(11)
    for dtype in (np.float32, np.float64):
        points = (rng.normal(0, 3, (5000, 3)) * rng.choice([1e-3, 1.0, 1e3], (5000, 1))).astype(dtype)
        points[rng.random(5000) < 0.3, rng.integers(0, 3)] = np.nan  # no return
        points[7] = [np.inf, 0, 1]
        sensor = np.array([0.3, -1.2, 0.05])
        want = np.linalg.norm(points.astype(np.float64) - sensor, axis=1)
        got = sensor_distance(points, sensor)
        assert got.dtype == np.float64
        assert np.array_equal(got, want, equal_nan=True) and np.array_equal(np.isnan(got), np.isnan(want))


def _completeness_pixel_by_pixel(labels, depth, plane, margin, cut_by_other_labels=False):
    """The completeness rule of the module doc, one outline pixel pair at a time."""
    h, w = labels.shape
    free, total = {}, {}
    for r in range(h):
        for c in range(w):
            i = int(labels[r, c])
            if i < 0:
                continue
            for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                rr, cc = r + dr, c + dc
                inside = 0 <= rr < h and 0 <= cc < w
                if inside and labels[rr, cc] == i:
                    continue  # not on the outline
                total[i] = total.get(i, 0) + 1
                blocked = not inside or (np.isfinite(depth[rr, cc]) and not plane[rr, cc]
                                         and depth[rr, cc] < depth[r, c] - margin)
                if cut_by_other_labels and inside and labels[rr, cc] >= 0:
                    blocked = True
                free[i] = free.get(i, 0) + (not blocked)
    return {i: free[i] / total[i] for i in sorted(total)}


def _random_label_image(rng, h=30, w=40):
    labels = np.full((h, w), -1)
    depth = rng.uniform(1.0, 3.0, (h, w))
    for i in range(5):  # boxes anywhere, some on the image border, some overlapping others
        r, c = rng.integers(-3, h - 2), rng.integers(-3, w - 2)
        hh, ww = rng.integers(1, 12), rng.integers(1, 14)
        labels[max(r, 0):r + hh, max(c, 0):c + ww] = i if i != 3 else 7  # ids need not be consecutive
        depth[max(r, 0):r + hh, max(c, 0):c + ww] = rng.uniform(0.8, 2.5)
    depth[(rng.random((h, w)) < 0.1) & (labels < 0)] = np.nan
    plane = (rng.random((h, w)) < 0.15) & (labels < 0)
    return labels, depth, plane


def test_completeness_read_in_each_segments_box_equals_the_rule_pixel_by_pixel(kernel_path):
    from occlusion_cli.track import observe

    rng = np.random.default_rng(8)
    blocked_some = 0
    for case in range(40):
        labels, depth, plane = _random_label_image(rng)
        cut = case % 2 == 1
        got = observe.view_completeness(labels, depth, plane, cut_by_other_labels=cut)
        want = _completeness_pixel_by_pixel(labels, depth, plane, observe.DEPTH_MARGIN_M, cut)
        assert list(got) == list(want) and all(got[i] == want[i] for i in want)  # exactly: same counts
        blocked_some += sum(v < 1 for v in got.values())
    assert blocked_some > 40  # the cases exercise the rule (borders, nearer surfaces, cuts)


def test_label_boxes_and_extents_in_a_box_equal_the_whole_image():
    from occlusion_cli.track import observe

    rng = np.random.default_rng(9)
    for _ in range(20):
        labels, _, _ = _random_label_image(rng)
        boxes = observe.label_boxes(labels)
        assert sorted(boxes) == sorted(int(i) for i in np.unique(labels[labels >= 0]))
        h, w = labels.shape
        for i, (r0, r1, c0, c1) in boxes.items():
            rows, cols = np.nonzero(labels == i)
            assert (r0, r1, c0, c1) == (rows.min(), rows.max(), cols.min(), cols.max())
            mask = labels[r0:r1 + 1, c0:c1 + 1] == i
            for got, want in ((observe._extent_per_line_in_box(mask, r0, c0, h, w), observe._extent_per_line(labels == i)),
                              (observe._extent_per_line_in_box(mask.T, c0, r0, w, h), observe._extent_per_line((labels == i).T))):
                assert all(np.array_equal(g, x) and g.dtype == x.dtype for g, x in zip(got, want, strict=True))
    assert observe.label_boxes(np.full((3, 4), -1)) == {}


def test_the_frames_depth_image_is_kept_with_its_observations(observed):
    cloud, seg, owner, obs = observed
    sensor = np.asarray(cloud.sensor_pose, dtype=np.float64)[:3, 3]
    want = np.linalg.norm(cloud.points.astype(np.float64) - sensor, axis=1).reshape(cloud.shape)
    assert np.array_equal(obs.depth, want, equal_nan=True)
    assert obs.view is not None and np.array_equal(obs.view.depth, want, equal_nan=True)


def test_the_view_model_is_the_camera_segmentation_fitted_or_a_looser_fit(observed):
    # The view reuses the strict pinhole fit of segmentation (every sampled pixel within 0.05
    # px); a frame that misses it by a few tenths of a pixel still gets a view, fitted to its
    # own points within half a pixel, and one that is no pinhole image gets none.
    from occlusion_cli.features.grid_normals import estimate_intrinsics

    cloud, seg, _owner, obs = observed
    camera = estimate_intrinsics(cloud.points, cloud.shape)
    assert camera is not None and seg.camera == camera  # the segmentation's, not fitted again
    assert (obs.view.fx, obs.view.fy, obs.view.cx, obs.view.cy) == (camera.fx, camera.fy, camera.cx, camera.cy)
    rng = np.random.default_rng(9)
    for shift_px, has_view in ((0.2, True), (2.0, False)):
        points = cloud.points.astype(np.float64).copy()
        points[:, 0] += rng.uniform(-shift_px, shift_px, len(points)) * points[:, 2] / SENSOR.fx
        noisy = cloud.replace(points=points)
        assert estimate_intrinsics(noisy.points, noisy.shape) is None  # not within 0.05 px
        noisy_seg = segment_cloud(noisy)  # no pinhole image: Euclidean clustering, no camera
        assert noisy_seg.camera is None
        view = observe_frame(0, noisy, noisy_seg, cell_m=0.02).view
        assert (view is not None) == has_view
        if has_view:
            assert view.fx == pytest.approx(SENSOR.fx, rel=1e-3) and view.status(np.array([0.55, -0.1, 0.08]), 0.07) == "present"


def test_pairs_near_the_radius_are_decided_by_their_distance(kernel_path):
    # Pairs whose centroids differ by more than PAIR_RADIUS_M along an axis are skipped before
    # their distance is taken: pairs at the radius (along an axis and diagonally, a hair nearer
    # or farther) must still be decided as the rule written out decides them.
    from occlusion_cli.track import observe

    r = observe.PAIR_RADIUS_M
    labels = np.full((20, 30), -1)
    labels[5:15, 2:10], labels[5:15, 20:28] = 0, 1
    depth = np.full((20, 30), 1.5)
    depth[3:17, 12:18] = 0.8  # an occluder between the two in every shared row
    plane = np.zeros((20, 30), dtype=bool)
    found = 0
    for step in (np.nextafter(1.0, 0.0), 1.0, np.nextafter(1.0, 2.0), 1.0 + 1e-12, 1.0 + 2e-9):
        for direction in (np.array([1.0, 0.0, 0.0]), np.array([0.6, 0.0, 0.8]), np.array([0.0, -1.0, 0.0])):
            centroids = {0: np.array([0.1, 0.2, 1.5]), 1: np.array([0.1, 0.2, 1.5]) + r * step * direction}
            got = observe._occluded_pairs(labels, depth, plane, centroids)
            assert got == _pairs_brute_force(labels, depth, plane, centroids, r, observe.DEPTH_MARGIN_M)
            found += len(got)
    assert 0 < found < 15  # some at the radius are in, the farthest are out


def test_a_segments_points_that_are_not_finite_are_left_out(observed):
    # Segmentation labels finite points only, but a caller's labels may cover points without
    # a return: those are left out of the observation (its count, centroid and cells).
    cloud, seg, _owner, obs = observed
    target = obs.observations[0]
    rows = np.flatnonzero(seg.labels == target.segment_id)
    points = cloud.points.astype(np.float64).copy()
    points[rows[::3], 1] = np.nan
    damaged = observe_frame(7, cloud.replace(points=points), seg, cell_m=0.02)
    got = next(o for o in damaged.observations if o.segment_id == target.segment_id)
    finite = np.delete(rows, np.arange(0, len(rows), 3))
    world = points[finite] @ cloud.world_pose[:3, :3].T + cloud.world_pose[:3, 3]
    assert got.n_points == len(finite) == target.n_points - len(rows[::3])
    assert np.array_equal(got.centroid, world.mean(axis=0)) and np.isfinite(got.points).all()
    assert np.array_equal(got.cells, cell_keys(world, 0.02))


def test_view_status_is_the_rule_written_out_with_numpys_median():
    # FrameView.status takes the median of the (at most 3 x 3, finite) depths around the
    # projected point in plain Python: the same answers as numpy's median, on a depth image
    # with holes, at the image border, and with point distances right at the decision limits.
    from occlusion_cli.track.observe import DEPTH_MARGIN_M, FrameView

    rng = np.random.default_rng(31)
    h, w = 30, 40
    depth = rng.uniform(0.8, 3.0, (h, w)).round(3)  # ties: even-sized windows average equal values
    depth[rng.random((h, w)) < 0.25] = np.nan
    view = FrameView(np.eye(4), fx=35.0, fy=35.0, cx=19.5, cy=14.5, depth=depth)

    def written_out(point, radius):
        p = np.asarray(point, dtype=np.float64)
        if p[2] <= 0:
            return "outside"
        col, row = int(round(35.0 * p[0] / p[2] + 19.5)), int(round(35.0 * p[1] / p[2] + 14.5))
        if not (0 <= row < h and 0 <= col < w):
            return "outside"
        window = depth[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2]
        window = window[np.isfinite(window)]
        if len(window) == 0:
            return "outside"
        surface, distance = float(np.median(window)), float(np.linalg.norm(p))
        if surface < distance - radius - DEPTH_MARGIN_M:
            return "occluded"
        if surface > distance + radius + DEPTH_MARGIN_M:
            return "absent"
        return "present"

    seen = set()
    for _ in range(3000):
        row, col = rng.integers(-2, h + 2), rng.integers(-2, w + 2)
        direction = np.array([(col - 19.5) / 35.0, (row - 14.5) / 35.0, 1.0])
        direction /= np.linalg.norm(direction)
        point = direction * rng.uniform(0.5, 3.5)
        radius = rng.choice([0.0, 0.05, 0.1])
        if rng.random() < 0.3:  # right at a limit: distance = the window's median -+ (radius + margin)
            window = depth[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2]
            window = window[np.isfinite(window)]
            if len(window):
                point = direction * (float(np.median(window)) + rng.choice([-1, 1]) * (radius + DEPTH_MARGIN_M))
        want = written_out(point, radius)
        assert view.status(point, radius) == want
        seen.add(want)
    assert seen == {"outside", "occluded", "absent", "present"}


def test_compiled_cell_keys_are_numpys_floor_cast_and_unique():
    # The footprint's cells: one compiled pass (a bitmap of the cells' box, or a sort when the
    # points spread far) must give numpy's keys exactly: points on cell edges (exact multiples
    # of the cell and a hair either side), negative coordinates, spreads up to kilometres,
    # float32 input; and numpy's answer where the kernel declines (NaN, out of the key range).
    from occlusion_cli import _kernels
    from occlusion_cli.track import observe

    if not _kernels.available():
        pytest.skip("compiled kernels not built")

    def numpy_keys(points, cell):
        ij = np.floor(np.asarray(points, dtype=np.float64)[:, :2] / cell).astype(np.int64) + observe._OFFSET
        return np.unique(ij[:, 0] * observe._STRIDE + ij[:, 1])

    rng = np.random.default_rng(23)
    paths = set()
    for case in range(200):
        cell = rng.choice([0.02, 0.05, 0.013])
        n = int(rng.integers(1, 3000))
        spread = rng.choice([0.05, 0.5, 5.0, 3000.0])
        pts = rng.uniform(-spread, spread, (n, 3)) + rng.uniform(-3, 3, 3)
        if case % 3 == 0:  # on the cells' edges
            edges = rng.integers(-40, 40, (n, 2)) * cell
            pts[:, :2] = np.where(rng.random((n, 2)) < 0.3, edges,
                                  np.where(rng.random((n, 2)) < 0.5, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)))
        if case % 5 == 0:
            pts = pts.astype(np.float32)
        got = _kernels.cell_keys(pts, cell, observe._OFFSET, observe._STRIDE)
        assert got is not None and np.array_equal(got, numpy_keys(pts, cell)), case
        assert np.array_equal(observe.cell_keys(pts, cell), numpy_keys(pts, cell))
        span = np.ptp(np.floor(np.asarray(pts, np.float64)[:, :2] / cell), axis=0) + 1
        paths.add("bitmap" if span[0] * span[1] <= 8 * n + 4096 else "sort")
    assert paths == {"bitmap", "sort"}
    far = np.array([[0.0, 0.0], [1e5, 0.0]])  # beyond the keys' range at 2 cm: numpy answers
    bad = np.array([[0.0, 0.0], [np.nan, 1.0]])
    for pts in (far, bad):
        assert _kernels.cell_keys(pts, 0.02, observe._OFFSET, observe._STRIDE) is None
    assert np.array_equal(observe.cell_keys(far, 0.02), numpy_keys(far, 0.02))
    assert len(_kernels.cell_keys(np.zeros((0, 3)), 0.02, observe._OFFSET, observe._STRIDE)) == 0


def test_compiled_label_index_is_each_labels_pixels_box_and_numpys_median():
    # One pass for the frame's segments: each label's pixels in raster order, its box and the
    # median depth there must be what label_boxes, a mask and np.median give (odd and even
    # counts, ties, single pixels, labels without pixels, NaN depths, labels beyond k ignored).
    from occlusion_cli import _kernels
    from occlusion_cli.track.observe import label_boxes

    if not _kernels.available():
        pytest.skip("compiled kernels not built")
    rng = np.random.default_rng(29)
    for case in range(60):
        h, w = int(rng.integers(1, 40)), int(rng.integers(1, 50))
        k = int(rng.integers(1, 8))
        labels = rng.integers(-2, k + 2, (h, w)).astype(np.int32)  # k and k + 1: beyond k, ignored
        depth = rng.choice([0.5, 1.0, 1.5, 2.0], (h, w)) if case % 2 else rng.uniform(0.5, 3.0, (h, w))
        if case % 4 == 0:
            depth[rng.random((h, w)) < 0.05] = np.nan
        starts, boxes, pixels, medians = _kernels.label_index(labels, depth, k)
        want_boxes = label_boxes(labels)
        for i in range(k):
            flat = np.flatnonzero(labels.reshape(-1) == i)
            assert np.array_equal(pixels[starts[i]:starts[i + 1]], flat)
            if len(flat) == 0:
                assert tuple(boxes[i]) == (-1, -1, -1, -1) and np.isnan(medians[i])
                continue
            assert tuple(boxes[i]) == want_boxes[i]
            want = float(np.median(depth.reshape(-1)[flat]))
            assert (np.isnan(medians[i]) and np.isnan(want)) or medians[i] == want
        assert starts[k] == len(pixels) == np.count_nonzero((labels >= 0) & (labels < k))


def test_observations_are_the_same_without_the_compiled_kernels(observed, monkeypatch):
    # An install without the kernels observes a frame with numpy alone (boxes and masks,
    # np.median, np.unique, the pair rule per pair): every field must be the same.
    from occlusion_cli import _kernels

    cloud, seg, _owner, compiled = observed
    if not _kernels.available():
        pytest.skip("compiled kernels not built")
    monkeypatch.setattr(_kernels, "available", lambda: False)
    plain = observe_frame(7, cloud, seg, cell_m=0.02)
    assert plain.occluded_pairs == compiled.occluded_pairs and len(plain.observations) == len(compiled.observations)
    assert np.array_equal(plain.depth, compiled.depth, equal_nan=True)
    for a, b in zip(plain.observations, compiled.observations, strict=True):
        assert (a.segment_id, a.n_points, a.completeness) == (b.segment_id, b.n_points, b.completeness)
        for name in ("centroid", "points", "cells", "sensor"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_the_frames_camera_is_fitted_once_for_segments_normals_and_view(observed, monkeypatch):
    # segmentation fits the pinhole camera, and the grid normals of the descriptors and the
    # tracker's view take it from the Segmentation instead of asking again
    from occlusion_cli.features import grid_normals
    from occlusion_cli.features.covariance import DescriptorConfig, describe_segmentation

    cloud = observed[0]
    calls = []
    fit = grid_normals.estimate_intrinsics
    monkeypatch.setattr(grid_normals, "estimate_intrinsics", lambda *a: calls.append(1) or fit(*a))
    seg = segment_cloud(cloud)
    assert seg.method == "crease" and seg.camera is not None and len(calls) == 1
    _, vectors = describe_segmentation(cloud, seg, DescriptorConfig())
    obs = observe_frame(7, cloud, seg, cell_m=0.02)
    assert len(calls) == 1 and len(vectors) and obs.view is not None and obs.view.fx == seg.camera.fx
    # without the segmentation's camera the same normals and view are fitted
    bare = dataclasses.replace(seg, camera=None)
    np.testing.assert_array_equal(describe_segmentation(cloud, bare, DescriptorConfig())[1], vectors)
    assert observe_frame(7, cloud, bare, cell_m=0.02).view.fx == obs.view.fx and len(calls) == 3
