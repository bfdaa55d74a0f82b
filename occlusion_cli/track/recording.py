"""Classified frames of one recording -> object tracks with fused classes.

The one path every command fuses through (the demo, ``occlude classify --fuse``, ``occlude
batch``, the occlusion study)::

    fuser = RecordingTracker(classes, model=model)
    for index, cloud in enumerate(frames):
        found = classify_frame(cloud, model, segment_params)
        fuser.add(index, cloud, found)
    objects = fuser.objects()          # one ObjectSummary per confirmed track

A segment that covers several tracks (touching objects merged by segmentation: the paper's
Fig. 9) says nothing about either as a whole; given the ``model``, the tracker divides it
between them, each point to the track whose footprint (from the views in which the objects
were seen apart) is nearest, and classifies each part as a segment of its own: a ``part``
view of its track, weighted by its completeness with the cut counted as hidden outline.

Frames must share one world frame (``cloud.world_pose``, e.g. from poses.csv or tf, z up);
frames without poses are taken as seen by a camera that did not move, in its own frame turned
level by the first frame's support plane (:func:`~occlusion_cli.track.observe.level_frame`;
a camera optical frame looking horizontally when no plane was found). Positions are reported
in the world frame, or in the clouds' own frame for frames without poses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli.errors import InputError
from occlusion_cli.track.fusion import RULES, ObjectSummary, summarize
from occlusion_cli.track.observe import (
    KEEP_POINTS,
    OPTICAL_LEVEL,
    FrameObservations,
    Observation,
    cell_centres,
    cell_keys,
    level_frame,
    observe_frame,
    sensor_distance,
    view_completeness,
)
from occlusion_cli.track.tracker import Tracker, TrackerParams, TrackView, nearest_distances

if TYPE_CHECKING:
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.pipeline import FrameClassification


@dataclasses.dataclass(frozen=True)
class FusionSettings:
    """How a recording's segments are tracked and fused: ``tracker`` parameters, the fusion
    ``rule`` (``"log"`` or ``"vote"``; see :mod:`occlusion_cli.track.fusion`), and
    ``merge_parts``: classify the parts of a segment that covers several tracks (when the
    tracker has the model; see the module doc)."""

    tracker: TrackerParams = dataclasses.field(default_factory=TrackerParams)
    rule: str = "log"
    merge_parts: bool = True

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            from occlusion_cli.errors import ConfigError

            raise ConfigError(f"fusion rule must be one of {', '.join(RULES)}, got {self.rule!r}")


class RecordingTracker:
    """Track and fuse the classified frames of one recording (see the module doc)."""

    def __init__(self, classes: Sequence[str], settings: FusionSettings | None = None, model: Any = None) -> None:
        self.classes = [str(c) for c in classes]
        self.settings = settings or FusionSettings()
        self.model = model
        self.tracker = Tracker(self.settings.tracker)
        self.frames = 0
        self.posed: bool | None = None  # whether the frames carry world poses (all or none)
        self._level: np.ndarray | None = None  # cloud -> levelled frame, for frames without poses

    def add(self, index: int, cloud: PointCloud, found: FrameClassification) -> tuple[FrameObservations, dict[int, list[tuple[int, str]]]]:
        """Observe and associate one classified frame; returns its observations and, per
        segment id, the tracks it was associated with and how (``alone``/``split``/``merge``).
        Frames with and without world poses cannot be mixed (:class:`InputError`)."""
        posed = cloud.world_pose is not None
        if self.posed is None:
            self.posed = posed
        elif posed != self.posed:
            raise InputError(None, f"frame {index} {'has' if posed else 'has no'} world pose unlike the frames "
                             "before it: frames with and without poses cannot be fused")
        to_world = None
        if not posed:
            if self._level is None:
                self._level = level_frame(found.segmentation)
            to_world = self._level if self._level is not None else OPTICAL_LEVEL
        observed = observe_frame(index, cloud, found.segmentation, cell_m=self.settings.tracker.cell_m,
                                 ids=found.ids, probabilities=found.probabilities, labels=found.labels,
                                 to_world=to_world)
        assigned = self.tracker.update(observed)
        if self.model is not None and self.settings.merge_parts:
            frame_to_world = to_world if to_world is not None else cloud.world_pose
            assert frame_to_world is not None  # posed frames have one, the others get a level frame
            self._classify_merge_parts(index, cloud, found, assigned, frame_to_world, observed.depth)
        self.frames += 1
        return observed, assigned

    def _classify_merge_parts(self, index: int, cloud: PointCloud, found: FrameClassification,
                              assigned: dict[int, list[tuple[int, str]]], to_world: np.ndarray,
                              depth: np.ndarray | None = None) -> None:
        """Divide every segment covering several tracks among them (each point to the track
        whose footprint is nearest, within ``divide_reach_cells``), classify each part as a
        segment of its own, and add it to its track as a ``part`` view. ``depth``: the frame's
        depth image (:attr:`FrameObservations.depth`), if already made."""
        from occlusion_cli.pipeline import classify_parts

        p = self.settings.tracker
        seg = found.segmentation
        part_rows: list[np.ndarray] = []  # each part's points (ascending indices of the cloud)
        owner: list[int] = []
        for seg_id, links in assigned.items():
            if not links or links[0][1] != "merge":
                continue
            tracks = [self.tracker.tracks[t] for t, _ in links if t in self.tracker.tracks and self.tracker.tracks[t].cells]
            if not tracks:
                continue
            index_of = np.flatnonzero(seg.labels == seg_id)
            pts = cloud.points[index_of]
            if not np.isfinite(pts).all():  # its finite points (segmentation's are)
                finite = np.all(np.isfinite(pts), axis=1)
                index_of, pts = index_of[finite], pts[finite]
            # contiguous once, not copied again for each track it is measured against
            world_xy = np.ascontiguousarray((pts.astype(np.float64) @ to_world[:3, :3].T + to_world[:3, 3])[:, :2])
            dist = np.stack([nearest_distances(world_xy, cell_centres(np.fromiter(t.cells, np.int64, len(t.cells)),
                                                                     p.cell_m)) for t in tracks])
            nearest = np.argmin(dist, axis=0)
            near = dist.min(axis=0) <= p.divide_reach_cells * p.cell_m
            for j, track in enumerate(tracks):
                sel = near & (nearest == j)
                if sel.any():
                    part_rows.append(index_of[sel])
                    owner.append(track.track_id)
        if not owner:
            return
        parts = np.full(len(cloud), -1, dtype=np.int64)  # the part of every point, -1 = none
        for part, rows in enumerate(part_rows):
            parts[rows] = part
        ids, probabilities = classify_parts(cloud, parts, self.model, seg.kept, seg.camera, seg.plane_coefficients)
        complete: dict[int, float] = {}
        if cloud.shape is not None:
            if depth is None:
                depth = sensor_distance(cloud.points, np.asarray(cloud.sensor_pose, dtype=np.float64)[:3, 3])
            depth = depth.reshape(cloud.shape)
            complete = view_completeness(parts.reshape(cloud.shape), depth, seg.plane_mask.reshape(cloud.shape),
                                         cut_by_other_labels=True)
        sensor = to_world[:3, :3] @ np.asarray(cloud.sensor_pose, dtype=np.float64)[:3, 3] + to_world[:3, 3]
        for part, prob in zip(np.asarray(ids).tolist(), probabilities, strict=True):
            pts = cloud.points[part_rows[part]].astype(np.float64) @ to_world[:3, :3].T + to_world[:3, 3]
            keep = pts[np.linspace(0, len(pts) - 1, min(KEEP_POINTS, len(pts))).astype(np.int64)]
            obs = Observation(frame=index, stamp_ns=int(cloud.stamp_ns), segment_id=-1 - part, n_points=len(pts),
                              centroid=pts.mean(axis=0), points=keep, cells=cell_keys(pts, p.cell_m), sensor=sensor,
                              probabilities=np.asarray(prob, dtype=np.float64),
                              label=self.classes[int(np.argmax(prob))],
                              completeness=complete.get(part, float("nan")))
            self.tracker.tracks[owner[part]].views.append(TrackView(obs, "part"))

    def frame_to_world(self, cloud: PointCloud) -> np.ndarray:
        """(4, 4) world <- cloud as the tracker uses it: the cloud's world pose, or for frames
        without one the level frame of the recording."""
        if cloud.world_pose is not None:
            return cloud.world_pose
        return self._level if self._level is not None else OPTICAL_LEVEL

    def objects(self, up_to_frame: int | None = None, include_tentative: bool = False) -> list[ObjectSummary]:
        """One summary per confirmed track (and tentative ones, with ``include_tentative``:
        e.g. every object of a single frame), fused from its views up to ``up_to_frame`` (all
        by default), in order of track start. Positions are in the world frame, or the clouds'
        own frame when the frames have no poses."""
        out = []
        for t in self.tracker.objects(include_tentative):
            s = summarize(t, self.classes, self.settings.tracker.cell_m, self.settings.rule, up_to_frame)
            if not self.posed:
                level = self._level if self._level is not None else OPTICAL_LEVEL
                s = dataclasses.replace(s, position=level[:3, :3].T @ s.position)
            out.append(s)
        return out
