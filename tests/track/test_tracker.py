"""The tracker on constructed cases: observations made by hand in the world frame, so that the
truth of every case (which object each segment is) is known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlusion_cli.errors import ConfigError
from occlusion_cli.track.observe import FrameObservations, FrameView, Observation, cell_keys
from occlusion_cli.track.tracker import Tracker, TrackerParams

CELL = TrackerParams().cell_m
SENSOR = np.array([0.0, -2.0, 0.3])


def cylinder(cx: float, cy: float, radius: float = 0.05, height: float = 0.12, seed: int = 0) -> np.ndarray:
    """Surface points (N, 3) of an upright cylinder: the half facing the sensor at -y."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-math.pi, 0.0, 400)  # the side toward -y
    z = rng.uniform(0.0, height, 400)
    return np.column_stack([cx + radius * np.cos(angle), cy + radius * np.sin(angle), z])


def box_face(x0: float, x1: float, y: float = 0.0, height: float = 0.2, seed: int = 0) -> np.ndarray:
    """Points (N, 3) on the -y face of a box from x0 to x1."""
    rng = np.random.default_rng(seed)
    n = int(4000 * (x1 - x0))
    return np.column_stack([rng.uniform(x0, x1, n), np.full(n, y) + rng.normal(0, 0.002, n), rng.uniform(0, height, n)])


def observation(frame: int, segment: int, points: np.ndarray, probabilities=None, completeness=1.0) -> Observation:
    return Observation(frame=frame, stamp_ns=frame * 200_000_000, segment_id=segment, n_points=len(points),
                       centroid=points.mean(axis=0), points=points, cells=cell_keys(points, CELL), sensor=SENSOR,
                       probabilities=None if probabilities is None else np.asarray(probabilities, dtype=np.float64),
                       completeness=completeness)


def frame(k: int, *segments: np.ndarray, occluded=(), view=None, probabilities=None) -> FrameObservations:
    obs = [observation(k, i, pts, None if probabilities is None else probabilities[i]) for i, pts in enumerate(segments)]
    return FrameObservations(k, k * 200_000_000, SENSOR, obs, frozenset(occluded), view)


def track_of(assigned, segment: int) -> int:
    (track, _role), = assigned[segment]
    return track


A = (0.0, 0.0)
B = (0.105, 0.0)  # 5 mm from A: touching, as far as 2 cm segmentation goes


def test_two_touching_objects_merged_for_a_few_frames_keep_their_identities():
    tracker = Tracker()
    ids_before, ids_after = set(), set()
    for k in range(4):
        got = tracker.update(frame(k, cylinder(*A, seed=k), cylinder(*B, seed=100 + k)))
        ids_before.add((track_of(got, 0), track_of(got, 1)))
    for k in range(4, 8):  # touching: segmentation returns them as one segment
        merged = np.concatenate([cylinder(*A, seed=k), cylinder(*B, seed=100 + k)])
        got = tracker.update(frame(k, merged))
        assert sorted(t for t, role in got[0]) == sorted(next(iter(ids_before)))
        assert {role for _, role in got[0]} == {"merge"}
    for k in range(8, 12):
        got = tracker.update(frame(k, cylinder(*A, seed=k), cylinder(*B, seed=100 + k)))
        ids_after.add((track_of(got, 0), track_of(got, 1)))
    assert len(ids_before) == 1 and ids_after == ids_before  # the same two tracks throughout
    assert len(tracker.objects()) == 2
    a, b = next(iter(ids_before))
    roles = [v.role for v in tracker.tracks[a].views]
    assert roles == ["alone"] * 4 + ["merge"] * 4 + ["alone"] * 4
    assert not [e for e in tracker.events if e.kind in ("divide", "join", "end")]


def test_a_track_started_on_a_merged_segment_divides_when_the_objects_separate():
    # first seen merged (the robot's start view), then apart with nothing in between
    tracker = Tracker()
    for k in range(3):
        tracker.update(frame(k, np.concatenate([cylinder(*A, seed=k), cylinder(*B, seed=100 + k)]),
                            probabilities=[[0.1, 0.1, 0.8]]))  # the merge looks like class 2
    assert len(tracker.objects()) == 1
    for k in range(3, 8):
        got = tracker.update(frame(k, cylinder(*A, seed=k), cylinder(*B, seed=100 + k),
                                   probabilities=[[0.7, 0.2, 0.1], [0.2, 0.7, 0.1]]))
        assert track_of(got, 0) != track_of(got, 1)
    assert [e.kind for e in tracker.events].count("divide") == 1
    objects = tracker.objects()
    assert len(objects) == 2
    from occlusion_cli.track.fusion import summarize

    named = {summarize(t, ["can", "mug", "box"], CELL).label for t in objects}
    assert named == {"can", "mug"}  # the merged views no longer speak for either object
    for t in objects:
        assert {v.role for v in t.views if v.frame < 3} <= {"merge"}


def test_an_object_split_by_an_occluder_stays_one_track():
    tracker = Tracker()
    for k in range(4):
        got = tracker.update(frame(k, box_face(-0.15, 0.15, seed=k)))
    whole = track_of(got, 0)
    for k in range(4, 8):  # a bottle in front hides the middle: two pieces, an occluder between
        got = tracker.update(frame(k, box_face(-0.15, -0.03, seed=k), box_face(0.03, 0.15, seed=50 + k),
                                   occluded={(0, 1)}))
        assert got[0] == [(whole, "split")] and got[1] == [(whole, "split")]
    assert len(tracker.objects()) == 1
    assert "divide" not in [e.kind for e in tracker.events]


def test_the_same_pieces_without_an_occluder_between_them_are_two_objects():
    tracker = Tracker()
    for k in range(4):
        tracker.update(frame(k, box_face(-0.15, 0.15, seed=k)))
    got = tracker.update(frame(4, box_face(-0.15, -0.03, seed=4), box_face(0.03, 0.15, seed=54)))
    assert track_of(got, 0) != track_of(got, 1)
    assert [e.kind for e in tracker.events].count("divide") == 1


def test_pieces_first_seen_apart_behind_an_occluder_are_joined_when_seen_whole():
    tracker = Tracker()
    for k in range(3):
        got = tracker.update(frame(k, box_face(-0.15, -0.03, seed=k), box_face(0.03, 0.15, seed=50 + k),
                                   occluded={(0, 1)}))
    assert track_of(got, 0) != track_of(got, 1)  # nothing says yet that they are one object
    got = tracker.update(frame(3, box_face(-0.15, 0.15, seed=3)))
    assert [e.kind for e in tracker.events].count("join") == 1
    assert len(got[0]) == 1 and got[0][0][1] == "alone"
    assert len(tracker.objects()) == 1


def camera_view(depth_m: float) -> FrameView:
    """The camera of SENSOR looking along +y (optical z = world y, x = x, y = -z), seeing a
    surface at ``depth_m`` in every pixel."""
    world_to_cloud = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0.3], [0, 1, 0, 2.0], [0, 0, 0, 1]])
    return FrameView(world_to_cloud, fx=60.0, fy=60.0, cx=39.5, cy=29.5, depth=np.full((60, 80), depth_m))


def test_an_object_hidden_for_a_few_frames_keeps_its_track():
    tracker = Tracker()
    for k in range(4):
        got = tracker.update(frame(k, cylinder(*A, seed=k), cylinder(0.4, 0.0, seed=100 + k), view=camera_view(2.0)))
    hidden = track_of(got, 0)
    for k in range(4, 12):  # something 1 m from the camera hides it, for longer than max_misses
        tracker.update(frame(k, cylinder(0.4, 0.0, seed=100 + k), view=camera_view(1.0)))
        assert tracker.tracks[hidden].status == "hidden"
    got = tracker.update(frame(12, cylinder(*A, seed=12), cylinder(0.4, 0.0, seed=112), view=camera_view(2.0)))
    assert track_of(got, 0) == hidden
    assert tracker.tracks[hidden].status == "active"
    assert any(e.kind == "resume" and e.tracks == (hidden,) for e in tracker.events)
    assert len(tracker.objects()) == 2


def test_an_object_that_is_gone_ends_its_track_and_a_new_one_starts_where_it_was():
    p = TrackerParams()
    tracker = Tracker(p)
    for k in range(4):
        got = tracker.update(frame(k, cylinder(*A, seed=k), cylinder(0.4, 0.0, seed=100 + k), view=camera_view(2.0)))
    gone = track_of(got, 0)
    for k in range(4, 4 + p.max_misses):  # the camera sees the wall 3 m away through where it stood
        tracker.update(frame(k, cylinder(0.4, 0.0, seed=100 + k), view=camera_view(3.0)))
    assert tracker.tracks[gone].status == "ended"
    assert [e.kind for e in tracker.events if e.tracks == (gone,)][-1] == "end"
    got = tracker.update(frame(20, cylinder(*A, seed=20), view=camera_view(2.0)))
    assert track_of(got, 0) != gone


def test_a_segment_seen_once_is_dropped_as_noise():
    tracker = Tracker()
    got = tracker.update(frame(0, cylinder(*A), view=camera_view(2.0)))
    noise = track_of(got, 0)
    for k in range(1, 3):
        tracker.update(frame(k, view=camera_view(3.0)))
    assert noise not in tracker.tracks
    assert [e.kind for e in tracker.events] == ["start", "drop"]
    assert tracker.objects() == []


def test_bad_parameters_are_config_errors():
    for bad in ({"cell_m": 0.0}, {"link_share": 1.5}, {"alone_share": 0.1}, {"max_misses": 0}):
        with pytest.raises(ConfigError):
            TrackerParams(**bad)


def _point_links_every_pair(tracker: Tracker, o, frame_index: int) -> tuple[dict[int, float], dict[int, float]]:
    """The point-overlap links of ``o`` and its covers, every recent track queried with every
    point (the association before pairs were screened by their bounding boxes)."""
    from scipy.spatial import cKDTree

    p = tracker.params
    recent = [t for t in tracker.tracks.values() if t.last_points is not None and t.status in ("tentative", "active")
              and frame_index - t.last_seen <= p.recent_frames]
    linked, covers = {}, {}
    tree = cKDTree(o.points)
    for t in recent:
        share_of_o = float(np.mean(cKDTree(t.last_points).query(o.points, distance_upper_bound=p.match_m)[0] < p.match_m))
        share_of_t = float(np.mean(tree.query(t.last_points, distance_upper_bound=p.match_m)[0] < p.match_m))
        if share_of_o >= p.link_share or share_of_t >= p.link_share:
            linked[t.track_id], covers[t.track_id] = share_of_o, share_of_t
    return linked, covers


def test_links_screened_by_bounding_boxes_equal_every_pair_queried(kernel_path):
    rng = np.random.default_rng(4)
    match = TrackerParams().match_m
    checked = linked_pairs = 0
    for case in range(12):
        tracker = Tracker()
        places = [(rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)) for _ in range(6)]
        for k in range(3):
            tracker.update(frame(k, *[cylinder(x, y, seed=100 * case + 10 * k + i) for i, (x, y) in enumerate(places)]))
        # the next frame: the same objects a little moved, and small pieces exactly match_m
        # (or a hair more or less) beside a track's outermost point, along x
        segments = [cylinder(x + rng.normal(0, 0.01), y + rng.normal(0, 0.01), seed=1000 + case * 10 + i)
                    for i, (x, y) in enumerate(places)]
        last = next(iter(tracker.tracks.values())).last_points
        outermost = last[np.argmax(last[:, 0])]
        for gap in (match, match * (1 + 1e-12), match * (1 - 1e-12), match * (1 + 2e-9)):
            segments.append(np.repeat([outermost + [gap, 0.0, 0.0]], 5, axis=0))
        fo = frame(3, *segments)
        tracker._recent, tracker._covers = None, {}  # as update() starts a frame
        for o in fo.observations:
            want_links, want_covers = _point_links_every_pair(tracker, o, 3)
            got = tracker._links(o, 3)
            got_point_links = {t: s for t, s in got.items() if t in want_links or t in tracker._covers.get(id(o), {})}
            assert got_point_links == want_links  # exactly: same counts over the same totals
            assert tracker._covers.get(id(o), {}) == want_covers
            checked += 1
            linked_pairs += len(want_links)
    assert checked == 12 * 10 and linked_pairs > 60


def test_compiled_near_count_is_the_k_d_tree_query_count():
    # The tracker's overlap question, against scipy's cKDTree: random clouds, a view and its
    # noisy copy, and lattices whose points lie exactly the radius apart (or a hair nearer or
    # farther), where the strict "nearer than" decides.
    from scipy.spatial import cKDTree

    from occlusion_cli import _kernels

    rng = np.random.default_rng(8)
    r = TrackerParams().match_m
    cases = []
    for _ in range(40):
        cases.append((rng.random((rng.integers(0, 500), 3)) * rng.choice([0.05, 0.3]), rng.random((300, 3)) * 0.2))
        b = rng.random((400, 3)) * 0.1
        cases.append((b[:250] + rng.normal(0, 0.01, (250, 3)), b))
    for query, reference in cases:
        want = int(np.count_nonzero(cKDTree(reference).query(query, distance_upper_bound=r)[0] < r)) if len(query) else 0
        assert _kernels.count_near(query, _kernels.sorted_by_x(reference), r) == want
    # a lattice of spacing 3r, shifted: each point's nearest lattice point is its own, r * step away
    lattice = np.stack(np.meshgrid(*(np.arange(6) * 3 * r,) * 3), axis=-1).reshape(-1, 3) + 0.37
    shares = {}  # step -> shares of the shifted points counted near, one per shift direction
    at_radius = (np.nextafter(1.0, 0.0), 1.0, np.nextafter(1.0, 2.0))
    for step in (0.5, 1.0 - 1e-9, *at_radius, 1.0 + 1e-9):
        for shift in ([r * step, 0.0, 0.0], [0.0, r * step * 0.6, r * step * 0.8]):
            query = lattice + shift
            tree = cKDTree(lattice)
            want = int(np.count_nonzero(tree.query(query, distance_upper_bound=r)[0] < r))
            assert _kernels.count_near(query, _kernels.sorted_by_x(lattice), r) == want
            shares.setdefault(step, []).append(want / len(query))
            if step in at_radius:  # the boundary is met: every distance is the radius to rounding
                assert np.all(np.abs(tree.query(query)[0] - r) < 1e-15)
    assert shares[0.5] == shares[1.0 - 1e-9] == [1.0, 1.0] and shares[1.0 + 1e-9] == [0.0, 0.0]
    with pytest.raises(ValueError, match="sorted by x"):
        _kernels.count_near(lattice, lattice[::-1].copy(), r)


def test_compiled_near_count_in_a_box_counts_what_the_cut_query_counts():
    # count_near(query, ref, r, box) reads the query in place: the same count as the query cut
    # to the box first (inclusive bounds, NaN rows never inside), with points exactly on each
    # face of the box and a hair outside it.
    from occlusion_cli import _kernels
    from occlusion_cli.track.tracker import _in_box

    rng = np.random.default_rng(12)
    r = TrackerParams().match_m
    counted = 0
    for _ in range(60):
        reference = rng.random((rng.integers(1, 300), 3)) * 0.1
        query = reference[rng.integers(0, len(reference), 200)] + rng.normal(0, 0.01, (200, 3))
        lo, hi = np.sort(rng.random((2, 3)) * 0.1, axis=0)
        on_faces = np.repeat([(lo + hi) / 2], 12, axis=0)
        for axis in range(3):
            for k, bound in enumerate((lo[axis], hi[axis], np.nextafter(lo[axis], -1), np.nextafter(hi[axis], 1))):
                on_faces[4 * axis + k, axis] = bound
        query = np.vstack([query, on_faces, [[np.nan, 0.05, 0.05]]])
        ref = _kernels.sorted_by_x(reference)
        want = _kernels.count_near(query[_in_box(query, lo, hi)], ref, r)
        assert _kernels.count_near(query, ref, r, (lo, hi)) == want
        counted += want
    assert counted > 500  # boxes that hold near points, not only empty ones


def test_track_centroid_height_follows_its_views_as_they_are_added_and_replaced():
    # The heights of a track's views are gathered as views are added (not walked again in every
    # frame it is unseen): the centroid must stay numpy's mean of the views' heights, bit for
    # bit, through appended views, merges, a replaced view list and one shortened in place.
    from occlusion_cli.track.observe import cell_centres
    from occlusion_cli.track.tracker import Track, TrackView

    rng = np.random.default_rng(21)
    cell = TrackerParams().cell_m
    track = Track(0, 0, 0, cells={int(k): 1 for k in cell_keys(cylinder(0.0, 0.0), cell)})

    def written_out() -> float:
        z = [v.observation.centroid[2] for v in track.views if v.role != "merge"] or \
            [v.observation.centroid[2] for v in track.views]
        return float(np.mean(z)) if z else 0.0

    def view(k: int, role: str) -> TrackView:
        pts = cylinder(0.0, 0.0, seed=k) + [0.0, 0.0, rng.uniform(-0.05, 0.05)]
        return TrackView(observation(k, 0, pts), role)

    assert track.centroid(cell)[2] == written_out() == 0.0  # no view yet
    for k in range(1, 60):
        if k < 4:
            track.views.append(view(k, "merge"))  # only merges: their heights count
        else:
            track.views.append(view(k, rng.choice(["alone", "split", "merge", "part"])))
        if k == 30:
            track.views = track.views[10:]  # replaced by a new list
        if k == 45:
            del track.views[5:]  # shortened in place
        if k == 50:
            del track.views[-3:]  # shortened in place and grown back before the next question
            track.views += [view(100 + j, "alone") for j in range(3)]
        for ask in range(3):  # asked again with nothing changed: the kept answer, a copy
            if ask == 2:  # the footprint changes with no new view (the answer is kept while both stay)
                some = next(iter(track.cells))
                if k % 4 == 0:
                    track.cells[some + 1 + k] = 2  # a new cell
                elif k % 4 == 1:
                    track.cells[some] += 1  # a count
                elif k % 4 == 2 and len(track.cells) > 3:
                    track.cells.pop(some)
                else:
                    track.cells = dict(track.cells)  # replaced by an equal dict
            centre, radius = track.centroid_and_radius(cell)
            assert track.centroid(cell)[2] == centre[2] == written_out()
            keys = np.fromiter(track.cells, dtype=np.int64, count=len(track.cells))
            counts = np.fromiter(track.cells.values(), dtype=np.float64, count=len(track.cells))
            centres = cell_centres(keys, cell)
            assert np.array_equal(centre[:2], (centres * counts[:, None]).sum(axis=0) / counts.sum())
            assert radius == float(np.max(np.linalg.norm(centres - centre[:2], axis=1))) > 0
            centre[:] = np.nan  # a caller writing into its answer does not change the next one


def test_divide_sends_each_past_view_where_most_of_its_cells_lie():
    # _divide sides all past views' cells at once: each view must still go to the child that
    # holds 0.7 of its cells (nearest piece within divide_reach_cells, else the established
    # one), or stay with the main child as a merge view of its share, as a brute-force count
    # of every view on its own says.
    from occlusion_cli.track.observe import cell_centres
    from occlusion_cli.track.tracker import TrackView

    rng = np.random.default_rng(41)
    p = TrackerParams()
    outcomes = set()
    for case in range(6):
        tracker = Tracker(p)
        pieces = [cylinder(x, 0.0, seed=case * 10 + i) for i, x in enumerate((0.0, 0.11, 0.3)[:2 + case % 2])]
        track = tracker._new_track(0)
        views = []
        for k in range(40 + 30 * case):  # views of one piece, of several, and shifted ones
            chosen = [pieces[i] for i in range(len(pieces)) if rng.random() < 0.6] or [pieces[0]]
            pts = np.concatenate(chosen) + [rng.normal(0, 0.01), rng.normal(0, 0.01), 0.0]
            views.append(TrackView(observation(k, 0, pts), "alone"))
        views.append(TrackView(Observation(frame=99, stamp_ns=0, segment_id=0, n_points=0, centroid=np.zeros(3),
                                           points=np.zeros((0, 3)), cells=np.zeros(0, np.int64), sensor=SENSOR),
                               "alone"))  # a view without cells
        track.views = list(views)
        tracker._cover(track, np.unique(np.concatenate([v.observation.cells for v in views])))
        groups = [[observation(200, i, piece)] for i, piece in enumerate(pieces)]
        order = sorted(range(len(groups)), key=lambda i: -sum(track.cells.get(k, 0) for k in groups[i][0].cells.tolist()))
        group_centres = [cell_centres(groups[i][0].cells, p.cell_m) for i in order]
        children = [c for c, _ in tracker._divide(track, groups, 200)]
        placed = {id(v.observation): (k, v) for k, child in enumerate(children) for v in child.views}
        assert len(placed) == len(views)
        for view in views:
            centres = cell_centres(view.observation.cells, p.cell_m)
            dist = np.stack([np.sqrt(((centres[:, None, :] - g[None, :, :]) ** 2).sum(axis=2)).min(axis=1) for g in group_centres]) \
                if len(centres) else np.zeros((len(groups), 0))
            side = np.argmin(dist, axis=0)
            side[dist[side, np.arange(len(centres))] > p.divide_reach_cells * p.cell_m] = 0
            counts = np.bincount(side, minlength=len(groups))
            g = int(np.argmax(counts))
            child, got = placed[id(view.observation)]
            if counts[g] >= 0.7 * counts.sum():
                assert (child, got.role) == (g, "alone")
            else:
                assert (child, got.role) == (0, "merge") and got.share == float(counts[0] / counts.sum())
            outcomes.add((min(child, 1), got.role))
    assert outcomes == {(0, "alone"), (1, "alone"), (0, "merge")}  # every way a view can go


def test_a_track_keeps_the_points_of_its_latest_views_only(monkeypatch):
    # Old views' points are dropped (a long recording held gigabytes of them); nothing the
    # tracker decides depends on them: the same assignments, events and fused summaries as a
    # tracker that keeps every point.
    from occlusion_cli.track.fusion import summarize
    from occlusion_cli.track.tracker import VIEW_POINTS_KEPT, Track

    def frames():
        for k in range(40):  # two cans, one hidden behind the other for a while, a box walking by
            segments = [cylinder(0.0, 0.0, seed=k)]
            if not 12 <= k < 20:
                segments.append(cylinder(0.3, 0.05, seed=100 + k))
            segments.append(box_face(-0.4 + 0.01 * k, -0.2 + 0.01 * k, y=0.3, seed=200 + k))
            yield frame(k, *segments, probabilities=[[0.6, 0.3, 0.1]] * len(segments))

    def run():
        tracker = Tracker()
        assigned = [sorted(tracker.update(f).items()) for f in frames()]
        summaries = [summarize(t, ["can", "mug", "box"], CELL) for t in tracker.objects(include_tentative=True)]
        return tracker, assigned, [repr(e) for e in tracker.events], [repr(s) for s in summaries]

    dropped = run()
    for track in dropped[0].tracks.values():
        with_points = [len(v.observation.points) > 0 for v in track.views]
        assert with_points == [False] * max(len(with_points) - VIEW_POINTS_KEPT, 0) + [True] * min(len(with_points), VIEW_POINTS_KEPT)
    assert max(len(t.views) for t in dropped[0].tracks.values()) > 2 * VIEW_POINTS_KEPT  # some were dropped
    monkeypatch.setattr(Track, "drop_old_points", lambda self, keep=VIEW_POINTS_KEPT: None)
    kept = run()
    assert all(len(v.observation.points) for t in kept[0].tracks.values() for v in t.views)
    assert dropped[1:] == kept[1:]
