"""Classified frames of one recording -> object tracks with fused classes.

The one path every command fuses through (the demo, ``occlude classify --fuse``, ``occlude
batch``, the occlusion study)::

    fuser = RecordingTracker(classes)
    for index, cloud in enumerate(frames):
        found = classify_frame(cloud, model, segment_params)
        fuser.add(index, cloud, found)
    objects = fuser.objects()          # one ObjectSummary per confirmed track

Frames must share one world frame (``cloud.world_pose``, e.g. from poses.csv or tf, z up);
frames without poses are taken as seen by a camera that did not move, in its own frame turned
level by the first frame's support plane (:func:`~occlusion_cli.track.observe.level_frame`;
a camera optical frame looking horizontally when no plane was found). Positions are reported
in the world frame, or in the clouds' own frame for frames without poses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from occlusion_cli.errors import InputError
from occlusion_cli.track.fusion import RULES, ObjectSummary, summarize
from occlusion_cli.track.observe import OPTICAL_LEVEL, FrameObservations, level_frame, observe_frame
from occlusion_cli.track.tracker import Tracker, TrackerParams

if TYPE_CHECKING:
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.pipeline import FrameClassification


@dataclasses.dataclass(frozen=True)
class FusionSettings:
    """How a recording's segments are tracked and fused: ``tracker`` parameters and the
    fusion ``rule`` (``"log"`` or ``"vote"``; see :mod:`occlusion_cli.track.fusion`)."""

    tracker: TrackerParams = dataclasses.field(default_factory=TrackerParams)
    rule: str = "log"

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            from occlusion_cli.errors import ConfigError

            raise ConfigError(f"fusion rule must be one of {', '.join(RULES)}, got {self.rule!r}")


class RecordingTracker:
    """Track and fuse the classified frames of one recording (see the module doc)."""

    def __init__(self, classes: Sequence[str], settings: FusionSettings | None = None) -> None:
        self.classes = [str(c) for c in classes]
        self.settings = settings or FusionSettings()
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
        self.frames += 1
        return observed, assigned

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
