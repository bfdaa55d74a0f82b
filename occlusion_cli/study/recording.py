"""One labeled recording through the user's chain, scored against its ground truth.

:func:`study_recording` reads the recording like any log (``open_frames``), runs every frame
through :func:`occlusion_cli.pipeline.classify_frame` and the tracker
(:class:`occlusion_cli.track.recording.RecordingTracker`), and only then looks at the labels:

**Per object and frame** (:class:`ObjectFrame`), for the objects in the camera's view (listed
in ground_truth.csv; without one, the objects with labeled points in the frame):

- ``status``: ``alone`` (one segment holds it, and nothing else to speak of), ``merged``
  (a segment holding it also holds another object: at least ``MERGE_SHARE`` of that
  segment's points; the paper's Fig. 9), ``split`` (two or more segments each hold at least
  ``OBJECT_SHARE`` of its points), ``missed`` (no segment holds it: hidden, or too small);
- ``named``: one of its segments that is mostly this object (it holds at least ``MIN_PURITY``
  of the segment's points and no other object holds ``MERGE_SHARE``) was classified as its
  class: a merged segment names no object;
- its visible fraction (:mod:`occlusion_cli.study.truth`) and the completeness the robot itself
  estimated for its main segment.

**Per object, as the run goes on** (:class:`Snapshot`, after every frame): each track (the
tentative ones too: a track is what the robot believes at that frame) is owned by the object
most of its views' points belong to (merge views left out); an
object's track is the one it owns with the most of its points; the object is *named by
fusion* when that track's fused class is its class. An object without a track is not named.

**Angle swept**: the bearing of the sensor about the perceived cluster centre (the mean
position of the tracks at the end of the recording: no ground truth), unwrapped, from the
first frame.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli.errors import InputError, MissingFieldError
from occlusion_cli.study.truth import GroundTruth

if TYPE_CHECKING:
    from occlusion_cli.segment.params import SegmentParams
    from occlusion_cli.track.recording import FusionSettings

STATUSES = ("alone", "merged", "split", "missed")
MIN_PURITY = 0.5  # a segment names an object when at least half of its points are that object's
OBJECT_SHARE = 0.1  # a segment holds an object when it has a tenth of the object's points in the frame
MERGE_SHARE = 0.2  # ... and is a merge when another object has a fifth of the segment's points


@dataclasses.dataclass(frozen=True)
class ObjectFrame:
    """One object in one frame (see the module doc). ``visible_fraction`` NaN until known;
    ``predicted``: the class of its largest own segment (None: none classified);
    ``completeness``: that segment's estimated completeness (NaN: none)."""

    frame: int
    instance: int
    class_name: str
    visible_fraction: float
    status: str
    named: bool
    predicted: str | None
    completeness: float


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """The fused state after frame ``frame``: per instance (label or None, evidence views of
    its track, angle swept around it in degrees), and how many objects are named."""

    frame: int
    per_object: dict[int, tuple[str | None, int, float]]
    named: int


@dataclasses.dataclass
class RecordingStudy:
    """A recording scored (see the module doc). ``sensors`` (T, 2) world x, y; ``swept_deg``
    (T,); ``tracks``: the final confirmed tracks' summaries with their owners."""

    name: str
    classes: list[str]
    instances: dict[int, str]
    object_frames: list[ObjectFrame]
    snapshots: list[Snapshot]
    sensors: np.ndarray
    centre: np.ndarray
    swept_deg: np.ndarray
    tracks: list[dict[str, Any]]
    segments_owned: int
    segments_correct: int
    seconds: float
    events: dict[str, int]

    @property
    def frames(self) -> int:
        return len(self.snapshots)

    def frame_at_angle(self, degrees: float) -> int | None:
        """The first frame at which ``degrees`` have been swept (None: never)."""
        hit = np.flatnonzero(self.swept_deg >= degrees - 1e-9)
        return int(hit[0]) if len(hit) else None

    def named_at(self, frame: int) -> int:
        return self.snapshots[frame].named

    def single_view(self, last_frame: int | None = None) -> tuple[int, int]:
        """(object-frames named, object-frames in view) over frames 0..``last_frame``."""
        rows = [r for r in self.object_frames if last_frame is None or r.frame <= last_frame]
        return sum(r.named for r in rows), len(rows)


def _composition(truth: np.ndarray, clusters: np.ndarray, n_clusters: int, n_labels: int) -> np.ndarray:
    """(n_clusters, n_labels) point counts: cluster x instance label."""
    sel = clusters >= 0
    flat = clusters[sel].astype(np.int64) * n_labels + truth[sel]
    return np.bincount(flat, minlength=n_clusters * n_labels).reshape(n_clusters, n_labels)


def _track_owners(tracks: list[Any], composition: dict[tuple[int, int], dict[int, int]]) -> dict[int, tuple[int | None, dict[int, int]]]:
    """track id -> (owning instance or None, instance -> points over its non-merge views)."""
    out = {}
    for track in tracks:
        counts: dict[int, int] = {}
        for view in track.views:
            if view.role == "merge":
                continue
            for inst, n in composition.get((view.observation.frame, view.observation.segment_id), {}).items():
                counts[inst] = counts.get(inst, 0) + n
        owner = max(counts, key=lambda i: counts[i]) if counts else None
        out[track.track_id] = (owner, counts)
    return out


def _primary_tracks(owners: dict[int, tuple[int | None, dict[int, int]]]) -> dict[int, int]:
    """instance -> the track it owns with the most of its points."""
    best: dict[int, tuple[int, int]] = {}
    for track_id, (owner, counts) in owners.items():
        if owner is None:
            continue
        if owner not in best or counts[owner] > best[owner][0]:
            best[owner] = (counts[owner], track_id)
    return {inst: track_id for inst, (_, track_id) in best.items()}


def study_recording(
    recording: str | os.PathLike[str],
    model: Any,
    truth: GroundTruth,
    *,
    segment_params: SegmentParams | None = None,
    fusion: FusionSettings | None = None,
    max_frames: int | None = None,
    progress: Callable[[str], None] | None = None,
    frame_hook: Callable[..., None] | None = None,
) -> RecordingStudy:
    """Run ``recording`` through the chain and score it (see the module doc).

    ``model``: a :class:`~occlusion_cli.learn.modelfile.TrainedModel`; ``max_frames``: stop
    after this many frames; ``frame_hook(k, cloud, found, rows)``, if given, sees every frame
    with its :class:`~occlusion_cli.pipeline.FrameClassification` and its
    :class:`ObjectFrame` rows (e.g. to draw a figure of it). A frame without the truth field
    is an :class:`InputError`.
    """
    from occlusion_cli.io.frames import open_frames
    from occlusion_cli.pipeline import classify_frame
    from occlusion_cli.track.fusion import summarize
    from occlusion_cli.track.recording import RecordingTracker

    start = time.perf_counter()
    path = Path(recording)
    classes = [str(c) for c in model.estimator.classes_.tolist()]
    tracker = RecordingTracker(classes, fusion, model=model)
    cell_m, rule = tracker.settings.tracker.cell_m, tracker.settings.rule
    instances = dict(truth.instances)
    n_labels = max(instances) + 1
    composition: dict[tuple[int, int], dict[int, int]] = {}
    rows: list[ObjectFrame] = []
    proxy: dict[tuple[int, int], float] = {}
    snapshots: list[Snapshot] = []
    sensors = []
    owned = correct = 0
    with open_frames(path) as source:
        for k, cloud in enumerate(source):
            if max_frames is not None and k >= max_frames:
                break
            try:
                labels = cloud.field(truth.field).astype(np.int64)
            except MissingFieldError:
                raise InputError(path, f"frame {k} has no '{truth.field}' field (the per-point instance labels)") from None
            labels = np.where((labels > 0) & (labels < n_labels) & cloud.finite_mask(), labels, 0)
            found = classify_frame(cloud, model, segment_params)
            observed, _assigned = tracker.add(k, cloud, found)
            sensors.append(observed.sensor[:2])
            seg = found.segmentation
            comp = _composition(labels, seg.labels, len(seg.clusters), n_labels)
            for info in seg.clusters:
                composition[(k, info.id)] = {int(i): int(n) for i, n in enumerate(comp[info.id]) if i > 0 and n > 0}
            label_of = dict(zip(found.ids.tolist(), [str(c) for c in found.labels], strict=True))
            complete = {o.segment_id: o.completeness for o in observed.observations}
            # segment accuracy: segments that are mostly one object
            for seg_id, cls in label_of.items():
                row = comp[seg_id]
                total = row.sum()
                inst = int(np.argmax(row[1:])) + 1 if total else 0
                if total and row[inst] >= MIN_PURITY * total:
                    owned += 1
                    correct += cls == instances.get(inst)
            # per object in view
            points_of = np.bincount(labels, minlength=n_labels)
            in_view = ([i for (f, i) in truth.visible if f == k] if truth.visible is not None
                       else [i for i in instances if points_of[i] > 0])
            first_row = len(rows)
            for inst in sorted(set(in_view) & set(instances)):
                n_obj = points_of[inst]
                holders = [c for c in range(len(seg.clusters)) if n_obj and comp[c, inst] >= max(1, OBJECT_SHARE * n_obj)]
                merged = any(comp[c].sum() and np.any(np.delete(comp[c], [0, inst]) >= MERGE_SHARE * comp[c].sum())
                             for c in holders)
                status = "missed" if not holders else "merged" if merged else "split" if len(holders) > 1 else "alone"
                own = [c for c in holders if c in label_of and comp[c, inst] >= MIN_PURITY * comp[c].sum()
                       and not np.any(np.delete(comp[c], [0, inst]) >= MERGE_SHARE * comp[c].sum())]
                named = any(label_of[c] == instances[inst] for c in own)
                main = max(own, key=lambda c: comp[c, inst]) if own else None
                if truth.visible is not None:
                    visible = truth.visible.get((k, inst), float("nan"))
                else:
                    visible = float("nan")
                    if n_obj:
                        rng = np.linalg.norm(cloud.points[labels == inst].astype(np.float64), axis=1)
                        proxy[(k, inst)] = float(n_obj) * float(np.median(rng)) ** 2
                rows.append(ObjectFrame(k, inst, instances[inst], visible, status, bool(named),
                                        None if main is None else label_of[main],
                                        float("nan") if main is None else complete.get(main, float("nan"))))
            if frame_hook is not None:
                frame_hook(k, cloud, found, rows[first_row:])
            # the fused state after this frame
            objects = tracker.tracker.objects(include_tentative=True)  # the belief as it stands
            owners = _track_owners(objects, composition)
            primary = _primary_tracks(owners)
            by_id = {t.track_id: t for t in objects}
            per_object: dict[int, tuple[str | None, int, float]] = {}
            for inst in instances:
                if inst in primary:
                    s = summarize(by_id[primary[inst]], classes, cell_m, rule)
                    per_object[inst] = (s.label, s.views, s.angle_deg)
                else:
                    per_object[inst] = (None, 0, 0.0)
            snapshots.append(Snapshot(k, per_object, sum(per_object[i][0] == instances[i] for i in instances)))
            if progress is not None and k % 20 == 0:
                progress(f"{path.name}: frame {k}")
    if not snapshots:
        raise InputError(path, "the recording holds no frames")
    if truth.visible is None and proxy:  # the labels-only estimate, normalised per object
        best: dict[int, float] = {}
        for (_, inst), v in proxy.items():
            best[inst] = max(best.get(inst, 0.0), v)
        rows = [dataclasses.replace(r, visible_fraction=proxy[(r.frame, r.instance)] / best[r.instance])
                if (r.frame, r.instance) in proxy else dataclasses.replace(r, visible_fraction=0.0) for r in rows]
    final = tracker.tracker.objects()
    owners = _track_owners(final, composition)
    summaries = tracker.objects()
    positions = np.array([s.position[:2] for s in summaries]).reshape(-1, 2)
    sensor_xy = np.array(sensors).reshape(-1, 2)
    centre = positions.mean(axis=0) if len(positions) else sensor_xy.mean(axis=0)
    bearing = np.unwrap(np.arctan2(sensor_xy[:, 1] - centre[1], sensor_xy[:, 0] - centre[0]))
    swept = np.abs(np.degrees(bearing - bearing[0]))
    track_rows = []
    for s in summaries:
        owner, counts = owners[s.track_id]
        total = sum(counts.values())
        track_rows.append({**s.to_dict(classes), "owner": owner, "owner_class": instances.get(owner) if owner else None,
                           "owner_share": round(counts[owner] / total, 3) if owner else None})
    events: dict[str, int] = {}
    for e in tracker.tracker.events:
        events[e.kind] = events.get(e.kind, 0) + 1
    return RecordingStudy(path.name, classes, instances, rows, snapshots, sensor_xy, centre, np.maximum.accumulate(swept),
                          track_rows, owned, correct, time.perf_counter() - start, events)


def object_table(study: RecordingStudy, frame: int | None = None) -> list[dict[str, Any]]:
    """Per instance, after ``frame`` (default the last): class, fused class, views, angle swept
    around it, and whether it is named."""
    snap = study.snapshots[-1 if frame is None else frame]
    out = []
    for inst in sorted(study.instances):
        label, views, angle = snap.per_object[inst]
        out.append({"instance_id": inst, "class": study.instances[inst], "fused_class": label, "views": views,
                    "angle_swept_deg": round(angle, 1), "named": label == study.instances[inst]})
    return out


def angle_or_none(value: float) -> float | None:
    return None if not math.isfinite(value) else round(value, 1)
