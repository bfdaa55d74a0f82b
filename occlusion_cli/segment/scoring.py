"""Scoring a segmentation against per-point ground-truth labels (e.g. mOSD's ``label`` field).

Every ground-truth *segment* (a truth value not in the background set) is compared with every
cluster by IoU over point indices: |C & G| / |C | G|, where C and G are sets of input points
(cluster points lying on the background count in the union, so a cluster that swallows part
of the table scores lower). Per segment: the best IoU and the cluster reaching it. A segment
is *found* at threshold t when some cluster has IoU >= t with it.

- recall@t = found segments / segments; precision@t = clusters with IoU >= t to some segment /
  clusters; F1@t = 2 P R / (P + R) (0 when both are 0).
- merge: a cluster that holds most (> 50 %) of the points of two or more segments.
- split: a segment that holds most (> 50 %) of the points of two or more clusters.

mOSD labels every geometrically disjoint part of an object separately (10 k + j = part j of
object k; see the dataset's README): for model-free geometric segmentation the truth segment
is the label itself (the default). ``merge_parts=True`` scores per object instead
(label // 10 for labels >= 10), as a model-based method would be scored.

Points without valid coordinates (NaN) are not part of any truth segment when ``valid`` is
given (the CLI and the benchmark pass the cloud's finite mask): ground truth that labels
invalid pixels as an object would otherwise hold a segment nothing can find.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from occlusion_cli.errors import ConfigError

THRESHOLDS = (0.5, 0.8)


def parse_label_set(spec: str) -> frozenset[int]:
    """``"0-9"`` / ``"0,1,5-9"`` -> the set of integer labels (inclusive ranges)."""
    out: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        match = re.fullmatch(r"(-?\d+)\s*(?:-\s*(-?\d+))?", part)
        if match is None:
            raise ConfigError(f"label set {spec!r}: {part!r} is not an integer or a range a-b")
        lo = int(match.group(1))
        hi = int(match.group(2)) if match.group(2) is not None else lo
        if hi < lo:
            raise ConfigError(f"label set {spec!r}: range {part!r} is empty")
        if hi - lo > 1_000_000:
            raise ConfigError(f"label set {spec!r}: range {part!r} is too large")
        out.update(range(lo, hi + 1))
    return frozenset(out)


@dataclasses.dataclass(frozen=True)
class SegmentScore:
    """One ground-truth segment: its ``truth`` value, ``point_count``, ``best_iou`` and the
    ``best_cluster`` id reaching it (-1 when no cluster overlaps it)."""

    truth: int
    point_count: int
    best_iou: float
    best_cluster: int


@dataclasses.dataclass(frozen=True)
class ScoreReport:
    """Scores of one segmentation (or, from :func:`combine_reports`, of several)."""

    segments: list[SegmentScore]
    n_clusters: int
    found: dict[float, int]
    matched_clusters: dict[float, int]
    merges: int
    splits: int

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    def recall(self, threshold: float) -> float:
        return self.found[threshold] / self.n_segments if self.n_segments else float("nan")

    def precision(self, threshold: float) -> float:
        return (
            self.matched_clusters[threshold] / self.n_clusters if self.n_clusters else float("nan")
        )

    def f1(self, threshold: float) -> float:
        p, r = self.precision(threshold), self.recall(threshold)
        if not (np.isfinite(p) and np.isfinite(r)):
            return float("nan")
        return 0.0 if p + r == 0 else 2 * p * r / (p + r)

    def to_dict(self, with_segments: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {
            "segments": self.n_segments,
            "clusters": self.n_clusters,
            "mean_best_iou": float(np.mean([s.best_iou for s in self.segments]))
            if self.segments
            else None,
        }
        for t in THRESHOLDS:
            key = f"iou{int(round(t * 100))}"
            out[key] = {
                "found": self.found[t],
                "recall": self.recall(t),
                "precision": self.precision(t),
                "f1": self.f1(t),
            }
        out["merges"] = self.merges
        out["splits"] = self.splits
        if with_segments:
            out["per_segment"] = [dataclasses.asdict(s) for s in self.segments]
        return out


def score_segmentation(
    labels: np.ndarray,
    truth: np.ndarray,
    background: Iterable[int] = (),
    merge_parts: bool = False,
    valid: np.ndarray | None = None,
) -> ScoreReport:
    """Score cluster ``labels`` (int (N,), -1 = none) against ``truth`` (int (N,)).

    Truth values in ``background`` (e.g. mOSD's 0-9: invalid points and the table) are not
    segments. ``valid`` (bool (N,), e.g. ``cloud.finite_mask()``): points without valid
    coordinates belong to no truth segment whatever their label (no segmentation can find
    them), and to no cluster. See the module doc for the definitions.
    """
    labels = np.asarray(labels)
    truth = np.asarray(truth)
    if labels.shape != truth.shape or labels.ndim != 1:
        raise ValueError(f"labels {labels.shape} and truth {truth.shape} must both have shape (N,)")
    truth = truth.astype(np.int64)
    labels = labels.astype(np.int64)
    bg = np.isin(truth, np.fromiter(background, dtype=np.int64))
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != labels.shape:
            raise ValueError(f"valid {valid.shape} must have the shape of labels {labels.shape}")
        bg |= ~valid
        labels = np.where(valid, labels, -1)
    if merge_parts:
        truth = np.where(truth >= 10, truth // 10, truth)
    seg_values, seg_index = np.unique(
        np.where(bg, np.iinfo(np.int64).min, truth), return_inverse=True
    )
    seg_index = seg_index.ravel()
    has_bg = bool(bg.any())
    # Segment index s in 0..S-1 for foreground points, -1 for background.
    if has_bg:
        seg_values = seg_values[1:]
        seg_index = seg_index - 1
    n_seg = len(seg_values)
    n_clu = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    seg_sizes = np.bincount(seg_index[seg_index >= 0], minlength=n_seg)
    clu_sizes = np.bincount(labels[labels >= 0], minlength=n_clu)
    both = (seg_index >= 0) & (labels >= 0)
    inter = np.zeros((n_clu, n_seg), dtype=np.int64)
    np.add.at(inter, (labels[both], seg_index[both]), 1)
    union = clu_sizes[:, None] + seg_sizes[None, :] - inter
    iou = np.divide(inter, union, out=np.zeros(inter.shape), where=union > 0)

    segments = []
    for s in range(n_seg):
        if n_clu and inter[:, s].max() > 0:
            c = int(np.argmax(iou[:, s]))
            segments.append(
                SegmentScore(int(seg_values[s]), int(seg_sizes[s]), float(iou[c, s]), c)
            )
        else:
            segments.append(SegmentScore(int(seg_values[s]), int(seg_sizes[s]), 0.0, -1))
    found = {t: int((iou >= t).any(axis=0).sum()) if n_clu else 0 for t in THRESHOLDS}
    matched = {t: int((iou >= t).any(axis=1).sum()) if n_seg else 0 for t in THRESHOLDS}
    # "most of": strictly more than half.
    holds_most_of_segment = 2 * inter > seg_sizes[None, :]
    merges = int((holds_most_of_segment.sum(axis=1) >= 2).sum()) if n_seg else 0
    cluster_mostly_in = 2 * inter > clu_sizes[:, None]
    splits = int((cluster_mostly_in.sum(axis=0) >= 2).sum()) if n_clu else 0
    return ScoreReport(segments, n_clu, found, matched, merges, splits)


def combine_reports(reports: Sequence[ScoreReport]) -> ScoreReport:
    """Pool several reports (per-file) into one: counts are summed, so recall and precision
    are over all segments and clusters of all files (micro averages)."""
    return ScoreReport(
        segments=[s for r in reports for s in r.segments],
        n_clusters=sum(r.n_clusters for r in reports),
        found={t: sum(r.found[t] for r in reports) for t in THRESHOLDS},
        matched_clusters={t: sum(r.matched_clusters[t] for r in reports) for t in THRESHOLDS},
        merges=sum(r.merges for r in reports),
        splits=sum(r.splits for r in reports),
    )
