"""Object tracks from world-frame observations, frame after frame.

A track is one object hypothesis. It keeps the points of its latest views (the surface the
camera saw last) and a footprint: ground-plane cells (side ``cell_m``, default 2 cm, the
clustering tolerance: the resolution at which segmentation tells two objects apart), each
counting how often the track's views covered it; every cell has one *owner*, the track that
covered it most. The latest points say what the next frame, a few degrees on, will see again;
the footprint recognises an object seen again after an occlusion, from another side, because
views from different sides share the footprint but not the visible surface.

Per frame (:meth:`Tracker.update`), for every observation (segment) o:

1. **Link** o to tracks, each with the share of o it accounts for: to a track seen in the last
   ``recent_frames`` frames when ``link_share`` of o's points lie within ``match_m`` of the
   track's latest points (or as much of the track's latest points lie near o's), and, when
   those recent tracks account for less than ``alone_share`` of o, also to confirmed tracks
   owning ``link_share`` of o's cells (a known object seen again, now touching them); with no
   recent track, to the tracks owning ``link_share`` of o's cells; else (no cell of o owned)
   to a track whose cells touch most of o's: the same object, shifted by noise.
2. **Split** (one track, several segments): two or more observations lying mostly (half or
   more) in one track, each at least ``piece_share`` of what the track shows in the frame, are
   either one object split by something in front of it (an occluder lies between them in the
   image: :attr:`~occlusion_cli.track.observe.FrameObservations.occluded_pairs`) or several
   objects that the track had taken for one, because segmentation had merged them when the
   track was started. Without an occluder the track **divides**: the piece on the cells it
   covered most keeps its id and its cells; the other pieces take the cells next to them and
   start child tracks; past views go to the child holding most of their cells, or become
   ``merge`` views when they covered several. With an occluder the pieces on cells the track
   covered more than once are ``split`` views of it; a piece on new ground starts a track of
   its own (so that a neighbour, glimpsed once as part of the track, does not stay in it).
3. **Merge** (one segment, several tracks): an observation linked to several tracks, none
   accounting for ``alone_share`` of it or holding most of another recent track's latest view
   besides the best one's, covers several objects (the paper's Fig. 9). It counts
   as seen for each (no track is missed) but adds no cells and, in fusion, no class evidence.
   Two tracks that were never seen apart (in separate segments without an occluder between
   them) are one object first seen in pieces, and are **joined**. An observation belonging to
   one track but centred farther than ``gate_m`` from it (position gate) also covers something
   not yet tracked: a merge too. When one track accounts for ``alone_share`` of an observation,
   it is that track's view; the part of it on other tracks' cells or points is left out of
   the track's footprint and latest points.
4. **Start**: an observation linked to no track starts a tentative track; ``min_views`` frames
   with a view confirm it.
5. **Misses**: a track without a view in a frame is *hidden* when the frame's view model says
   it was out of view, behind something nearer, or there but not segmented on its own, and
   *missed* when the camera sees a surface beyond where it stood (it is gone). It **resumes**
   when seen again. A tentative track missed ``tentative_misses`` times is dropped (noise); a
   confirmed one missed ``max_misses`` frames in a row **ends** (the object left) and frees its
   cells. Without a view model (unorganized clouds) tracks are never missed.

Every decision is logged in :attr:`Tracker.events` (frame, kind, track ids).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from occlusion_cli.errors import ConfigError
from occlusion_cli.track.observe import (
    FrameObservations,
    Observation,
    cell_centres,
    neighbour_keys,
)

ROLES = ("alone", "split", "merge", "part")
# A track keeps the points of its latest views only (what the next frames overlap, and what
# the overlays draw); its older views keep everything else (class evidence, cells, centroid).
# A view's points are 14 KB: a ten-minute recording's views held 1.5 GB of them.
VIEW_POINTS_KEPT = 10
_NO_POINTS = np.zeros((0, 3))
_NO_POINTS.flags.writeable = False
STATUSES = ("tentative", "active", "hidden", "ended", "joined")


@dataclasses.dataclass(frozen=True)
class TrackerParams:
    """Association and lifecycle settings (lengths in metres, counts in frames).

    - ``cell_m`` (0.02): side of the ground-plane cells, the segmentation tolerance.
    - ``match_m`` (0.02), ``recent_frames`` (3): an observation overlaps a track seen in the
      last ``recent_frames`` frames where its points lie within ``match_m`` of the track's
      latest points (the same surface seen again, a few degrees on).
    - ``link_share`` (0.3): an observation is linked to a track that owns this share of its cells.
    - ``alone_share`` (0.75): ... and belongs to that track alone when it owns this share.
    - ``gate_m`` (0.3): largest ground-plane distance between the centroids of an observation
      and of the track it belongs to alone (the half-length of the largest object, plus noise).
    - ``piece_share`` (0.25), ``min_piece_cells`` (4): a piece of a split track holds at least
      this share of the track's cells seen in the frame, and at least this many cells.
    - ``divide_reach_cells`` (2.5): when a track divides, the smaller pieces take its cells
      within this many cells of themselves; the rest stays with its established part.
    - ``min_views`` (2): frames with an observation that confirm a track.
    - ``tentative_misses`` (2), ``max_misses`` (5): frames in which the track should have been
      seen and was not, after which a tentative track is dropped and a confirmed one ends.
    """

    cell_m: float = 0.02
    match_m: float = 0.02
    recent_frames: int = 3
    link_share: float = 0.3
    alone_share: float = 0.75
    gate_m: float = 0.3
    piece_share: float = 0.25
    min_piece_cells: int = 4
    divide_reach_cells: float = 2.5
    min_views: int = 2
    tentative_misses: int = 2
    max_misses: int = 5

    def __post_init__(self) -> None:
        for name in ("cell_m", "match_m", "gate_m", "divide_reach_cells"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"track: {name} must be a positive number of metres, got {value!r}")
        for name in ("link_share", "alone_share", "piece_share"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value <= 1):
                raise ConfigError(f"track: {name} must be a share within (0, 1], got {value!r}")
        if self.alone_share < self.link_share:
            raise ConfigError("track: alone_share must be at least link_share")
        for name in ("recent_frames", "min_piece_cells", "min_views", "tentative_misses", "max_misses"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"track: {name} must be a whole number >= 1, got {value!r}")


@dataclasses.dataclass(eq=False)
class TrackView:
    """One observation as a view of a track: ``role`` ``"alone"``, ``"split"`` (one of several
    pieces of the track in the frame), ``"merge"`` (the observation covers several tracks) or
    ``"part"`` (this track's part of such an observation, classified on its own);
    ``share``: the piece's share of the track's cells in the frame (split), the track's share of
    the observation (merge), 1 (alone)."""

    observation: Observation
    role: str
    share: float = 1.0

    @property
    def frame(self) -> int:
        return self.observation.frame


@dataclasses.dataclass(eq=False)
class Track:
    """One object hypothesis (see the module doc). ``cells``: cell key -> times covered;
    ``views`` in order, the latest :data:`VIEW_POINTS_KEPT` with their points."""

    track_id: int
    first_frame: int
    last_frame: int
    status: str = "tentative"
    cells: dict[int, int] = dataclasses.field(default_factory=dict)
    views: list[TrackView] = dataclasses.field(default_factory=list)
    misses: int = 0
    last_points: np.ndarray | None = None  # (M, 3) points of its latest alone/split views
    last_seen: int = -(10**9)  # the frame of those
    parent: int | None = None
    joined_into: int | None = None
    # (views list, how many of its first views have had their points dropped): see drop_old_points
    _points_dropped: tuple[list[TrackView], int] | None = dataclasses.field(default=None, init=False, repr=False)
    # (cell_m, the cells' items, their centres and counts): see _footprint
    _footprint_of: tuple[float, list[tuple[int, int]], np.ndarray, np.ndarray] | None = dataclasses.field(
        default=None, init=False, repr=False)
    # (views list, views gathered, the last of them, their heights): see _view_heights
    _heights: tuple[list[TrackView], int, TrackView | None, np.ndarray, np.ndarray] | None = dataclasses.field(
        default=None, init=False, repr=False)
    # (footprint centres, view heights (own, every), centroid, radius): see centroid_and_radius
    _centroid_radius_of: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None = dataclasses.field(
        default=None, init=False, repr=False)

    @property
    def frames_seen(self) -> int:
        """Distinct frames with a view of the track."""
        return len({v.frame for v in self.views})

    @property
    def confirmed(self) -> bool:
        return self.status in ("active", "hidden", "ended")

    def centroid_xy(self, cell_m: float) -> np.ndarray:
        """(2,) count-weighted mean of the cell centres (metres)."""
        return self._centre_of(*self._footprint(cell_m))

    def _footprint(self, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The cells' centres (K, 2) and counts (K,), in the cells' order. Kept while the cells
        (keys, counts and order) stay the same: a hidden track is looked for in every frame."""
        items = list(self.cells.items())
        cached = self._footprint_of
        if cached is not None and cached[0] == cell_m and cached[1] == items:
            return cached[2], cached[3]
        # the dict's own iterators (the items' order), not generators over the items: half the time
        keys = np.fromiter(self.cells.keys(), dtype=np.int64, count=len(items))
        counts = np.fromiter(self.cells.values(), dtype=np.float64, count=len(items))
        centres = cell_centres(keys, cell_m)
        self._footprint_of = (cell_m, items, centres, counts)
        return centres, counts

    @staticmethod
    def _centre_of(centres: np.ndarray, counts: np.ndarray) -> np.ndarray:
        if len(centres) == 0:
            return np.full(2, np.nan)
        return (centres * counts[:, None]).sum(axis=0) / counts.sum()

    def centroid(self, cell_m: float) -> np.ndarray:
        """(3,) footprint centroid, at the mean height of the observations' centroids (of the
        views other than merges, or of every view when all are merges)."""
        return self._centroid(self.centroid_xy(cell_m))

    def centroid_and_radius(self, cell_m: float) -> tuple[np.ndarray, float]:
        """:meth:`centroid`, and the largest distance from the footprint centroid to a cell
        centre (metres), the footprint read once. Kept while the footprint and the views'
        heights stay the same (the very arrays: their caches make new ones on any change): a
        hidden track is looked for in every frame, and recomputing cost more than the look."""
        centres, counts = self._footprint(cell_m)
        heights = self._view_heights()
        cached = self._centroid_radius_of
        if cached is not None and cached[0] is centres and cached[1] is heights[0] and cached[2] is heights[1]:
            return cached[3].copy(), cached[4]
        centre = self._centre_of(centres, counts)
        centroid, radius = self._centroid(centre), self._radius(centres, centre)
        self._centroid_radius_of = (centres, heights[0], heights[1], centroid, radius)
        return centroid.copy(), radius

    def _centroid(self, centre_xy: np.ndarray) -> np.ndarray:
        own, every = self._view_heights()
        z = own if len(own) else every
        return np.append(centre_xy, float(np.mean(z)) if len(z) else 0.0)

    @staticmethod
    def _radius(centres: np.ndarray, centre_xy: np.ndarray) -> float:
        if len(centres) == 0:
            return 0.0
        return float(np.max(np.linalg.norm(centres - centre_xy, axis=1)))

    def drop_old_points(self, keep: int = VIEW_POINTS_KEPT) -> None:
        """Drop the points of every view but the latest ``keep`` (their observations are
        replaced by copies with no points; nothing else of a view changes)."""
        views = self.views
        done = self._points_dropped[1] if self._points_dropped is not None and self._points_dropped[0] is views else 0
        stop = len(views) - keep
        for k in range(done, stop):
            view = views[k]
            if len(view.observation.points):
                views[k] = TrackView(dataclasses.replace(view.observation, points=_NO_POINTS), view.role, view.share)
        self._points_dropped = (views, max(done, stop))

    def _view_heights(self) -> tuple[np.ndarray, np.ndarray]:
        """The heights (z) of the views' centroids: (those of the views other than merges, those
        of every view), in view order. Gathered as views are added, so that a track unseen for
        a while does not walk all its views again in every frame (a ten-minute recording
        gives a track thousands). The tracker only appends views or replaces the list; a new
        list, or one shortened or changed at its last gathered view, is gathered anew."""
        cache = self._heights
        views = self.views
        if cache is None or cache[0] is not views or cache[1] > len(views) or (
                cache[1] and views[cache[1] - 1] is not cache[2]):
            cache = (views, 0, None, np.zeros(0), np.zeros(0))
        _, done, _, own, every = cache
        if done < len(views):
            new = views[done:]
            every = np.concatenate([every, np.array([v.observation.centroid[2] for v in new], dtype=np.float64)])
            own = np.concatenate([own, np.array([v.observation.centroid[2] for v in new if v.role != "merge"],
                                                dtype=np.float64)])
        self._heights = (views, len(views), views[-1] if views else None, own, every)
        return own, every


@dataclasses.dataclass(frozen=True)
class Event:
    """A lifecycle decision: ``kind`` in start, confirm, divide, join, resume, drop, end."""

    frame: int
    kind: str
    tracks: tuple[int, ...]


class Tracker:
    """Associate each frame's observations with tracks (see the module doc)."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self.tracks: dict[int, Track] = {}
        self.events: list[Event] = []
        self._owner: dict[int, int] = {}
        self._apart: dict[tuple[int, int], int] = {}
        self._recent: tuple[list[Track], np.ndarray, np.ndarray] | None = None
        # id(points) -> (points, their _near_index or None until asked, lows, highs): an
        # observation's points become its track's latest points (the same array), which the
        # next frames query again; kept while a tentative or active track's latest points are
        # that array
        self._point_index: dict[int, list[Any]] = {}
        self._covers: dict[int, dict[int, float]] = {}
        self._next_id = 0

    # ---- public -------------------------------------------------------------------------

    def update(self, frame_obs: FrameObservations) -> dict[int, list[tuple[int, str]]]:
        """Associate one frame; returns segment id -> [(track id, role), ...] (a merge lists
        every track it covers)."""
        frame = frame_obs.frame
        obs = frame_obs.observations
        self._recent = None  # the recent tracks and their points' bounding boxes, once per frame
        # the points index of the tracks that can be recent (_recent_tracks), no others'
        latest = {id(t.last_points) for t in self.tracks.values()
                  if t.last_points is not None and t.status in ("tentative", "active")}
        self._point_index = {k: v for k, v in self._point_index.items() if k in latest}
        self._covers = {}  # per observation: the share of each recent track's latest points it covers
        links = [self._links(o, frame) for o in obs]
        links = self._divide_split_tracks(frame_obs, links)
        assigned: dict[int, list[tuple[int, str]]] = {o.segment_id: [] for o in obs}
        alone: dict[int, list[Observation]] = {}
        fringe: dict[int, list[int]] = {}  # per observation: the other tracks it touches
        seen: set[int] = set()
        for o, linked in zip(obs, links, strict=True):
            if not linked:
                track = self._start(o, frame)
                assigned[o.segment_id].append((track.track_id, "alone"))
                seen.add(track.track_id)
                continue
            best = max(linked, key=lambda t: linked[t])
            if self._is_merge(o, linked, best):
                linked = self._join_never_apart(linked, frame)
                best = max(linked, key=lambda t: linked[t])
            if self._is_merge(o, linked, best):
                for t, share in linked.items():
                    self.tracks[t].views.append(TrackView(o, "merge", float(share)))
                    assigned[o.segment_id].append((t, "merge"))
                    seen.add(t)
                continue
            track = self.tracks[best]
            gap = float(np.linalg.norm(o.centroid[:2] - track.centroid_xy(self.params.cell_m)))
            if gap > self.params.gate_m:  # it covers the track and something not yet tracked
                track.views.append(TrackView(o, "merge", float(linked[best])))
                assigned[o.segment_id].append((best, "merge"))
                seen.add(best)
                continue
            alone.setdefault(best, []).append(o)
            fringe[id(o)] = [t for t in linked if t != best]
        for t, pieces in list(alone.items()):
            if len(pieces) > 1:  # pieces with an occluder between them: only established ones are the track's
                track = self.tracks[t]
                keep = [p for p in pieces if self._established(track, p)]
                if not keep:
                    keep = [max(pieces, key=lambda p: len(p.cells))]
                for p in pieces:
                    if p not in keep:
                        self._release(track, p.cells, only_once=True)
                        new = self._start(p, frame)
                        assigned[p.segment_id].append((new.track_id, "alone"))
                        seen.add(new.track_id)
                alone[t] = keep
        for t, pieces in alone.items():
            track = self.tracks[t]
            total = sum(len(p.cells) for p in pieces)
            last = []
            for p in pieces:
                role = "alone" if len(pieces) == 1 else "split"
                track.views.append(TrackView(p, role, len(p.cells) / total if total else 1.0))
                cells, points = self._own_part(p, fringe[id(p)])
                self._cover(track, cells)
                last.append(points)
                assigned[p.segment_id].append((t, role))
            # one piece: its points themselves (their index and bounds are known already)
            track.last_points = last[0] if len(last) == 1 else np.concatenate(last)
            track.last_seen = frame
            seen.add(t)
        self._count_apart(frame_obs, assigned)
        self._lifecycle(frame_obs, seen)
        for track in self.tracks.values():
            track.drop_old_points()
        return assigned

    def run(self, frames: Iterable[FrameObservations]) -> Tracker:
        """:meth:`update` every frame in order; returns self."""
        for frame_obs in frames:
            self.update(frame_obs)
        return self

    def objects(self, include_tentative: bool = False) -> list[Track]:
        """The confirmed tracks (active, hidden or ended; and the tentative ones not dropped,
        with ``include_tentative``), in order of their start."""
        return [t for t in sorted(self.tracks.values(), key=lambda t: t.track_id)
                if t.confirmed or (include_tentative and t.status == "tentative")]

    # ---- association ----------------------------------------------------------------------

    def _links(self, o: Observation, frame: int) -> dict[int, float]:
        """The tracks ``o`` is linked to, each with the share of ``o`` it accounts for: first
        by overlap with the points of the tracks seen in the last ``recent_frames`` frames,
        else by footprint cells, else by touching cells (see the module doc)."""
        p = self.params
        if self._recent is None:  # the same for every observation of the frame
            self._recent = self._recent_tracks(frame)
        recent, recent_lo, recent_hi = self._recent
        linked: dict[int, float] = {}
        if recent:
            # Beyond this gap along any axis no two points are within match_m, whatever the
            # rounding of the distances: such pairs are skipped, and only the points
            # within it of the other's bounding box are queried (the shares are unchanged).
            reach = p.match_m * (1 + 1e-9)
            o_lo, o_hi = self._bounds(o.points)
            apart = np.any(o_lo - recent_hi > reach, axis=1) | np.any(recent_lo - o_hi > reach, axis=1)
            o_index = None
            for k in np.flatnonzero(~apart).tolist():
                t, t_lo, t_hi = recent[k], recent_lo[k], recent_hi[k]
                assert t.last_points is not None
                if o_index is None:
                    o_index = self._near(o.points)
                near_o = _count_near(o.points, self._near(t.last_points), p.match_m, (t_lo - reach, t_hi + reach))
                near_t = _count_near(t.last_points, o_index, p.match_m, (o_lo - reach, o_hi + reach))
                share_of_o = near_o / len(o.points)
                share_of_t = near_t / len(t.last_points)
                if share_of_o >= p.link_share or share_of_t >= p.link_share:
                    linked[t.track_id] = share_of_o
                    self._covers.setdefault(id(o), {})[t.track_id] = share_of_t
        owned = {t: s for t, s in self._shares(o).items() if s >= p.link_share}
        if linked:
            # what the recent tracks do not account for may be a known track seen again (hidden
            # a while, or from its other side) now touching them: add the owners of its cells
            if sum(linked.values()) < p.alone_share:
                for owner, share in owned.items():
                    if owner not in linked and self.tracks[owner].status in ("active", "hidden"):
                        linked[owner] = share
            return linked
        return owned or self._fringe(o)

    def _recent_tracks(self, frame: int) -> tuple[list[Track], np.ndarray, np.ndarray]:
        """The tracks seen in the last ``recent_frames`` frames that have latest points, and
        those points' bounding boxes: lows and highs (T, 3)."""
        recent = [t for t in self.tracks.values() if t.last_points is not None and len(t.last_points)
                  and t.status in ("tentative", "active") and frame - t.last_seen <= self.params.recent_frames]
        bounds = [self._bounds(t.last_points) for t in recent if t.last_points is not None]  # all of them (for mypy)
        lo = np.array([b[0] for b in bounds]).reshape(-1, 3)
        hi = np.array([b[1] for b in bounds]).reshape(-1, 3)
        return recent, lo, hi

    def _index_entry(self, points: np.ndarray) -> list[Any]:
        """The cache entry of ``points`` (see ``_point_index``), made on first use."""
        entry = self._point_index.get(id(points))
        if entry is None or entry[0] is not points:
            entry = [points, None, points.min(axis=0), points.max(axis=0)]
            self._point_index[id(points)] = entry
        return entry

    def _bounds(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lows and highs (3,) of ``points`` (M, 3), computed once per array."""
        entry = self._index_entry(points)
        return entry[2], entry[3]

    def _near(self, points: np.ndarray) -> object:
        """:func:`_near_index` of ``points``, made once per array."""
        entry = self._index_entry(points)
        if entry[1] is None:
            entry[1] = _near_index(points)
        return entry[1]

    def _is_merge(self, o: Observation, linked: dict[int, float], best: int) -> bool:
        """``o`` covers several tracks: none accounts for ``alone_share`` of it, or besides the
        best one it holds most (half) of another recent track's latest view."""
        if len(linked) < 2:
            return False
        if linked[best] < self.params.alone_share:
            return True
        covers = self._covers.get(id(o), {})
        return any(covers.get(t, 0.0) >= 0.5 for t in linked if t != best)

    def _own_part(self, o: Observation, others: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The cells and points of ``o`` that are not the other tracks' it touches (so that a
        track does not grow into its neighbours through a fringe of them)."""
        if not others:
            return o.cells, o.points
        cells = np.array([k for k in o.cells.tolist() if self._owner.get(k) not in others], dtype=np.int64)
        keep = np.ones(len(o.points), dtype=bool)
        for t in others:
            last = self.tracks[t].last_points
            if last is not None and len(last):
                keep &= ~_near_flags(o.points, self._near(last), self.params.match_m)
        points = o.points[keep] if keep.any() else o.points
        return cells, points

    def _shares(self, o: Observation) -> dict[int, float]:
        counts: dict[int, int] = {}
        for key in o.cells.tolist():
            owner = self._owner.get(key)
            if owner is not None:
                counts[owner] = counts.get(owner, 0) + 1
        n = max(len(o.cells), 1)
        return {t: c / n for t, c in counts.items()}

    def _fringe(self, o: Observation) -> dict[int, float]:
        """Tracks whose cells touch most of the cells of an observation that owns none."""
        touching: dict[int, int] = {}
        for key in o.cells.tolist():
            near = {self._owner[k] for k in neighbour_keys(np.array([key])).tolist() if k in self._owner}
            for t in near:
                touching[t] = touching.get(t, 0) + 1
        n = max(len(o.cells), 1)
        return {t: c / n for t, c in touching.items() if c / n >= 0.5}

    def _cover(self, track: Track, cells: np.ndarray) -> None:
        """Count ``cells`` for ``track`` and move their ownership where it now covers them most."""
        for key in cells.tolist():
            count = track.cells.get(key, 0) + 1
            track.cells[key] = count
            owner = self._owner.get(key)
            if owner is None or owner == track.track_id or self.tracks[owner].cells.get(key, 0) < count:
                self._owner[key] = track.track_id

    def _new_track(self, frame: int, parent: int | None = None) -> Track:
        track = Track(self._next_id, frame, frame, parent=parent)
        self.tracks[track.track_id] = track
        self._next_id += 1
        return track

    def _start(self, o: Observation, frame: int) -> Track:
        track = self._new_track(frame)
        track.views.append(TrackView(o, "alone"))
        self._cover(track, o.cells)
        track.last_points, track.last_seen = o.points, frame
        self.events.append(Event(frame, "start", (track.track_id,)))
        return track

    def _divide_split_tracks(self, frame_obs: FrameObservations,
                             links: list[dict[int, float]]) -> list[dict[int, float]]:
        """Divide every track that two observations, with no occluder between them, lie
        mostly in; returns the links with each group's observations pointing at its child."""
        p = self.params
        inside: dict[int, list[int]] = {}
        obs = frame_obs.observations
        for i, linked in enumerate(links):
            if linked:
                t = max(linked, key=lambda k: linked[k])
                if linked[t] >= 0.5:
                    inside.setdefault(t, []).append(i)
        for t, members in inside.items():
            total = sum(len(obs[i].cells) for i in members)
            pieces = [i for i in members if len(obs[i].cells) >= max(p.min_piece_cells, p.piece_share * total)]
            if len(pieces) < 2:
                continue
            groups = _occluder_groups([obs[i] for i in pieces], frame_obs)
            if len(groups) < 2:
                continue
            index_of = {id(obs[i]): i for i in pieces}
            for child, group in self._divide(self.tracks[t], groups, frame_obs.frame):
                for o in group:
                    i = index_of[id(o)]
                    links[i] = {child.track_id: 1.0}
        return links

    def _divide(self, track: Track, groups: list[list[Observation]], frame: int) -> list[tuple[Track, list[Observation]]]:
        """Divide ``track`` into one child per group; returns (child, group) pairs.

        The group lying on the cells the track covered most (its established part) keeps the
        track's id and every cell not next to another group; the others take the cells within
        ``divide_reach_cells`` of their own pieces. A past view goes to the child holding
        most of its cells, or stays with the main child as a ``merge`` view when none holds
        ``0.7`` of them."""
        cell_m = self.params.cell_m
        reach = self.params.divide_reach_cells * cell_m
        groups = sorted(groups, key=lambda g: -sum(track.cells.get(k, 0) for o in g for k in o.cells.tolist()))
        group_cells = [np.unique(np.concatenate([o.cells for o in g])) for g in groups]
        group_centres = [cell_centres(c, cell_m) for c in group_cells]

        def side_of(keys: np.ndarray) -> np.ndarray:
            centres = cell_centres(keys, cell_m)
            dist = np.stack([nearest_distances(centres, c) for c in group_centres])
            nearest = np.argmin(dist, axis=0)
            far = dist[nearest, np.arange(len(keys))] > reach
            nearest[far] = 0  # not next to any smaller piece: the established part
            return nearest

        children = [track] + [self._new_track(frame, parent=track.track_id) for _ in groups[1:]]
        keys = np.fromiter(track.cells, dtype=np.int64, count=len(track.cells))
        counts = dict(track.cells)
        track.cells = {}
        for key, g in zip(keys.tolist(), side_of(keys).tolist(), strict=True):
            children[g].cells[key] = counts[key]
            if self._owner.get(key) == track.track_id:
                self._owner[key] = children[g].track_id
        views, track.views = track.views, []
        # every past view's cells sided at once (each cell's side is its own query), then
        # counted per view: a long track has thousands of views
        sizes = np.array([len(v.observation.cells) for v in views], dtype=np.int64)
        all_cells = np.concatenate([v.observation.cells for v in views]) if views else np.zeros(0, np.int64)
        view_of = np.repeat(np.arange(len(views)), sizes)
        sides = np.bincount(view_of * len(groups) + side_of(all_cells), minlength=len(views) * len(groups))
        for view, side in zip(views, sides.reshape(len(views), len(groups)), strict=True):
            g = int(np.argmax(side))
            if side[g] >= 0.7 * side.sum():
                children[g].views.append(view)
            else:
                children[0].views.append(TrackView(view.observation, "merge", float(side[0] / side.sum())))
        for child in children:
            frames = [v.frame for v in child.views] or [frame]
            child.first_frame, child.last_frame = min(frames), max(frames)
            child.status = "active" if child.frames_seen >= self.params.min_views else "tentative"
            child.misses = 0
            child.last_points, child.last_seen = None, -(10**9)
        self.events.append(Event(frame, "divide", tuple(c.track_id for c in children)))
        return list(zip(children, groups, strict=True))

    def _join_never_apart(self, linked: dict[int, float], frame: int) -> dict[int, float]:
        """Join the tracks of a merge that were never seen apart (one object first seen in
        pieces); returns the links with joined tracks summed into the oldest."""
        ids = sorted(linked)
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                if a in linked and b in linked and self._apart.get((a, b), 0) == 0:
                    self._join(self.tracks[a], self.tracks[b], frame)
                    linked[a] += linked.pop(b)
        return linked

    def _join(self, keep: Track, gone: Track, frame: int) -> None:
        for key, count in gone.cells.items():
            keep.cells[key] = keep.cells.get(key, 0) + count
            if self._owner.get(key) == gone.track_id:
                self._owner[key] = keep.track_id
        keep.views = sorted(keep.views + gone.views, key=lambda v: v.frame)
        keep.first_frame = min(keep.first_frame, gone.first_frame)
        keep.last_frame = max(keep.last_frame, gone.last_frame)
        if keep.frames_seen >= self.params.min_views and keep.status == "tentative":
            keep.status = "active"
        gone.cells, gone.views, gone.status, gone.joined_into = {}, [], "joined", keep.track_id
        for (a, b), n in list(self._apart.items()):
            if gone.track_id in (a, b):
                other = b if a == gone.track_id else a
                if other != keep.track_id:
                    pair = (min(other, keep.track_id), max(other, keep.track_id))
                    self._apart[pair] = self._apart.get(pair, 0) + n
                del self._apart[(a, b)]
        self.events.append(Event(frame, "join", (keep.track_id, gone.track_id)))

    def _count_apart(self, frame_obs: FrameObservations, assigned: dict[int, list[tuple[int, str]]]) -> None:
        """Count, for each pair of tracks seen in separate segments of this frame with no
        occluder between them, one more frame in which they were seen apart."""
        single = [(seg, links[0][0]) for seg, links in assigned.items() if len(links) == 1 and links[0][1] != "merge"]
        for i, (seg_a, ta) in enumerate(single):
            for seg_b, tb in single[i + 1:]:
                if ta != tb and not frame_obs.occluder_between(seg_a, seg_b):
                    pair = (min(ta, tb), max(ta, tb))
                    self._apart[pair] = self._apart.get(pair, 0) + 1

    # ---- lifecycle --------------------------------------------------------------------------

    def _lifecycle(self, frame_obs: FrameObservations, seen: set[int]) -> None:
        p = self.params
        frame = frame_obs.frame
        for track in list(self.tracks.values()):
            if track.status in ("ended", "joined"):
                continue
            if track.track_id in seen:
                if track.status == "hidden":
                    self.events.append(Event(frame, "resume", (track.track_id,)))
                track.last_frame, track.misses = frame, 0
                if track.status == "tentative" and track.frames_seen >= p.min_views:
                    self.events.append(Event(frame, "confirm", (track.track_id,)))
                if track.status != "tentative":
                    track.status = "active"
                elif track.frames_seen >= p.min_views:
                    track.status = "active"
                continue
            view = frame_obs.view
            state = "outside" if view is None else view.status(*track.centroid_and_radius(p.cell_m))
            if state != "absent":  # out of view, behind something, or there but not segmented alone
                if track.status == "active":
                    track.status = "hidden"
                continue
            track.misses += 1
            if track.status == "tentative" and track.misses >= p.tentative_misses:
                self._release(track)
                del self.tracks[track.track_id]
                self.events.append(Event(frame, "drop", (track.track_id,)))
            elif track.status != "tentative" and track.misses >= p.max_misses:
                self._release(track)
                track.status = "ended"
                self.events.append(Event(frame, "end", (track.track_id,)))

    def _release(self, track: Track, cells: np.ndarray | None = None, only_once: bool = False) -> None:
        """Give up ``track``'s ownership of ``cells`` (all by default; with ``only_once``, only
        those it covered a single time)."""
        keys = list(track.cells) if cells is None else cells.tolist()
        for key in keys:
            if only_once and track.cells.get(key, 0) > 1:
                continue
            if self._owner.get(key) == track.track_id:
                del self._owner[key]
            if cells is not None:
                track.cells.pop(key, None)

    def _established(self, track: Track, o: Observation) -> bool:
        """Whether most of ``o``'s cells are ones ``track`` covered more than once before."""
        counts = [track.cells.get(k, 0) for k in o.cells.tolist()]
        return bool(counts) and sum(c >= 2 for c in counts) >= 0.5 * len(counts)


def nearest_distances(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(n,) distance from each point of ``query`` (n, 2 or 3) to the nearest of ``reference``
    (m, same width, m >= 1): a compiled sweep equal to scipy's ``cKDTree(reference).query(query)[0]``
    bit for bit (tests/track/test_near_kernels.py), or that query when the kernels are not built.
    So a batch worker never imports scipy.spatial (it did, 0.26 s and 31 MB, at the first frame
    where the tracker divided, split or merged tracks)."""
    from occlusion_cli import _kernels

    if _kernels.available():
        return _kernels.nearest_distances(query, reference)
    from scipy.spatial import cKDTree

    return np.asarray(cKDTree(reference).query(query)[0], dtype=np.float64)


def _near_flags(query: np.ndarray, index: object, radius: float) -> np.ndarray:
    """(n,) bool: the points of ``query`` (n, 3) within ``radius`` (inclusive) of a point of
    ``index`` (from :func:`_near_index`): what ``cKDTree(query).query_ball_point(points,
    radius)`` finds."""
    if isinstance(index, np.ndarray):
        from occlusion_cli import _kernels

        return _kernels.near_flags(query, index, radius)
    hits = index.query_ball_point(query, radius)  # type: ignore[attr-defined]
    return np.fromiter((len(h) > 0 for h in hits), dtype=bool, count=len(query))


def _near_index(points: np.ndarray) -> object:
    """``points`` (m, 3) made ready for :func:`_count_near` and :func:`_near_flags`: sorted by x
    for the compiled sweep, or a k-d tree when the kernels are not built (the same counts:
    tests/track)."""
    from occlusion_cli import _kernels

    if _kernels.available():
        return _kernels.sorted_by_x(points)
    from scipy.spatial import cKDTree

    return cKDTree(points)


def _count_near(query: np.ndarray, index: object, radius: float, box: tuple[np.ndarray, np.ndarray]) -> int:
    """How many points of ``query`` (n, 3) inside ``box`` (lo, hi: (3,) each, inclusive) lie
    nearer than ``radius`` to a point of ``index`` (from :func:`_near_index`)."""
    if isinstance(index, np.ndarray):
        from occlusion_cli import _kernels

        return _kernels.count_near(query, index, radius, box)
    query = query[_in_box(query, *box)]
    if not len(query):
        return 0
    return int(np.count_nonzero(index.query(query, distance_upper_bound=radius)[0] < radius))  # type: ignore[attr-defined]


def _in_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) bool: the points (N, 3) inside the box ``lo``..``hi`` (inclusive)."""
    return np.all((points >= lo) & (points <= hi), axis=1)


def _occluder_groups(pieces: list[Observation], frame_obs: FrameObservations) -> list[list[Observation]]:
    """Pieces grouped so that pieces with an occluder between them share a group (union-find)."""
    parent = list(range(len(pieces)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(pieces)):
        for j in range(i + 1, len(pieces)):
            if frame_obs.occluder_between(pieces[i].segment_id, pieces[j].segment_id):
                parent[root(i)] = root(j)
    groups: dict[int, list[Observation]] = {}
    for i, piece in enumerate(pieces):
        groups.setdefault(root(i), []).append(piece)
    return list(groups.values())
