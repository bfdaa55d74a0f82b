"""Fused class beliefs per track: the rules, the per-view weight, and the object summary.

Each view of a track with class probabilities p (k,) carries evidence with weight

    w = completeness * share

``completeness`` (0-1, :mod:`occlusion_cli.track.observe`) is the share of the view's outline
that nothing nearer hides and the image border does not cut, so an object seen whole counts
fully and a sliver behind another object counts little (the classifier was trained on whole
objects: the paper's Fig. 10); ``share`` is 1 for a view of the track alone and the piece's
share for one piece of a track split in the frame. A view covering several tracks (a merge,
the paper's Fig. 9) carries none: its class describes no single object; the track's part of
it, classified on its own (a ``part`` view, :mod:`occlusion_cli.track.recording`), counts by
its completeness, in which the cut between the parts counts as hidden outline.

Rules (``rule``):

- ``"log"`` (default): the class maximising sum_i w_i log p_i (naive Bayes with weighted
  views; probabilities clipped at 1e-6 so one confident wrong view cannot veto). The reported
  ``confidence`` is the winner's share of the weighted geometric mean of the views'
  probabilities, renormalised: the per-view agreement, which does not tend to 1 just because
  many views were fused.
- ``"vote"``: weighted majority of the views' predicted classes, ties to the higher weighted
  mean probability; ``confidence`` = the winner's share of the weighted votes.

The angle swept around an object is 360 degrees minus the largest gap between the bearings,
seen from the track's centroid, of the sensor positions of its evidence views (0 for one view).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from occlusion_cli.errors import ConfigError
from occlusion_cli.track.tracker import Track, TrackView

RULES = ("log", "vote")
PROBABILITY_FLOOR = 1e-6


def view_weight(view: TrackView) -> float:
    """The evidence weight of one view (see the module doc); 0 without probabilities."""
    if view.role == "merge" or view.observation.probabilities is None:
        return 0.0
    return view.observation.weight_completeness * (view.share if view.role == "split" else 1.0)


@dataclasses.dataclass(frozen=True)
class FusedBelief:
    """A fused class belief: ``class_index``/``label`` (None without evidence), ``confidence``
    (0-1), ``posterior`` (k,) (sums to 1; NaN without evidence), ``views`` (views with
    weight > 0) and ``weight`` (their total weight)."""

    class_index: int | None
    label: str | None
    confidence: float
    posterior: np.ndarray
    views: int
    weight: float


def fuse(probabilities: np.ndarray, weights: np.ndarray, classes: Sequence[str], rule: str = "log") -> FusedBelief:
    """Fuse ``probabilities`` (n, k) of n views with ``weights`` (n,) >= 0 by ``rule``."""
    if rule not in RULES:
        raise ConfigError(f"fusion rule must be one of {', '.join(RULES)}, got {rule!r}")
    probs = np.asarray(probabilities, dtype=np.float64).reshape(-1, len(classes))
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != len(probs):
        raise ValueError(f"{len(probs)} probability rows but {len(w)} weights")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("view weights must be finite and >= 0")
    use = w > 0
    k = len(classes)
    if not use.any():
        return FusedBelief(None, None, float("nan"), np.full(k, np.nan), 0, 0.0)
    probs, w = probs[use], w[use]
    total = float(w.sum())
    if rule == "log":
        score = (w[:, None] * np.log(np.clip(probs, PROBABILITY_FLOOR, 1.0))).sum(axis=0) / total
        posterior = np.exp(score - score.max())
        posterior /= posterior.sum()
        best = int(np.argmax(posterior))
        confidence = float(posterior[best])
    else:
        votes = np.bincount(np.argmax(probs, axis=1), weights=w, minlength=k)
        mean_prob = (w[:, None] * probs).sum(axis=0) / total
        best = max(range(k), key=lambda c: (votes[c], mean_prob[c]))
        posterior = votes / votes.sum()
        confidence = float(posterior[best])
    return FusedBelief(best, str(classes[best]), confidence, posterior, int(use.sum()), total)


def angle_swept_deg(sensor_xy: np.ndarray, centre_xy: np.ndarray) -> float:
    """360 minus the largest gap (degrees) between the bearings of ``sensor_xy`` (n, 2) seen from
    ``centre_xy`` (2,); 0 for fewer than two positions."""
    pts = np.asarray(sensor_xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0
    bearings = np.sort(np.arctan2(pts[:, 1] - centre_xy[1], pts[:, 0] - centre_xy[0]))
    gaps = np.diff(np.concatenate([bearings, bearings[:1] + 2 * math.pi]))
    return float(math.degrees(2 * math.pi - gaps.max()))


@dataclasses.dataclass(frozen=True)
class ObjectSummary:
    """What a track says about its object (world frame, metres).

    ``views``: views with class evidence; ``frames``: frames with any view (merges too);
    ``roles``: views per role; ``angle_deg``: angle swept around it by the evidence views.
    """

    track_id: int
    status: str
    first_frame: int
    last_frame: int
    position: np.ndarray
    label: str | None
    confidence: float
    posterior: np.ndarray
    views: int
    frames: int
    roles: dict[str, int]
    angle_deg: float

    def to_dict(self, classes: Sequence[str]) -> dict[str, object]:
        return {
            "track_id": self.track_id,
            "status": self.status,
            "first_frame": self.first_frame,
            "last_frame": self.last_frame,
            "position_m": [round(float(v), 4) for v in self.position],
            "class": self.label,
            "confidence": None if not math.isfinite(self.confidence) else round(self.confidence, 4),
            "probabilities": {c: (None if not math.isfinite(v) else round(float(v), 4))
                              for c, v in zip(classes, self.posterior, strict=True)},
            "views": self.views,
            "frames": self.frames,
            "views_by_role": dict(self.roles),
            "angle_swept_deg": round(self.angle_deg, 1),
        }


def summarize(track: Track, classes: Sequence[str], cell_m: float, rule: str = "log",
              up_to_frame: int | None = None) -> ObjectSummary:
    """The :class:`ObjectSummary` of ``track`` from its views (those up to ``up_to_frame``)."""
    views = [v for v in track.views if up_to_frame is None or v.frame <= up_to_frame]
    weights = np.array([view_weight(v) for v in views])
    k = len(classes)
    probs = np.array([v.observation.probabilities if v.observation.probabilities is not None else np.zeros(k)
                      for v in views]).reshape(-1, k)
    belief = fuse(probs, weights, classes, rule)
    centre = track.centroid_xy(cell_m)
    sensors = np.array([v.observation.sensor[:2] for v, w in zip(views, weights, strict=True) if w > 0])
    roles: dict[str, int] = {}
    for v in views:
        roles[v.role] = roles.get(v.role, 0) + 1
    return ObjectSummary(
        track_id=track.track_id, status=track.status,
        first_frame=min((v.frame for v in views), default=track.first_frame),
        last_frame=max((v.frame for v in views), default=track.last_frame),
        position=track.centroid(cell_m), label=belief.label, confidence=belief.confidence,
        posterior=belief.posterior, views=belief.views, frames=len({v.frame for v in views}), roles=roles,
        angle_deg=angle_swept_deg(sensors, centre) if len(sensors) else 0.0,
    )
