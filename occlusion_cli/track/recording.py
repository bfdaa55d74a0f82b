"""Classified frames of one recording -> object tracks with fused classes.

The one path every command fuses through (the demo, ``occlude classify --fuse``, ``occlude
batch``, the occlusion study)::

    fuser = RecordingTracker(classes)
    for index, cloud in enumerate(frames):
        found = classify_frame(cloud, model, segment_params)
        fuser.add(index, cloud, found)
    objects = fuser.objects()          # one ObjectSummary per confirmed track

Frames must share one world frame (``cloud.world_pose``, e.g. from poses.csv or tf); frames
without poses are taken as seen by a camera that did not move.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

from occlusion_cli.track.fusion import RULES, ObjectSummary, summarize
from occlusion_cli.track.observe import FrameObservations, observe_frame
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

    def add(self, index: int, cloud: PointCloud, found: FrameClassification) -> tuple[FrameObservations, dict[int, list[tuple[int, str]]]]:
        """Observe and associate one classified frame; returns its observations and, per
        segment id, the tracks it was associated with and how (``alone``/``split``/``merge``)."""
        observed = observe_frame(index, cloud, found.segmentation, cell_m=self.settings.tracker.cell_m,
                                 ids=found.ids, probabilities=found.probabilities, labels=found.labels)
        assigned = self.tracker.update(observed)
        self.frames += 1
        return observed, assigned

    def objects(self, up_to_frame: int | None = None) -> list[ObjectSummary]:
        """One summary per confirmed track, fused from its views up to ``up_to_frame`` (all by
        default), in order of track start."""
        return [summarize(t, self.classes, self.settings.tracker.cell_m, self.settings.rule, up_to_frame)
                for t in self.tracker.objects()]
