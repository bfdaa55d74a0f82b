"""The study's numbers, table, files and figures, over one or more (moving, standing-still) pairs.

For every recording pair:

- ``frames_full``: frames until one full circle (360 degrees swept about the perceived
  cluster centre; all frames when the run sweeps less); ``frames_half``: until 180 degrees;
- ``single_view``: object-views named correctly / object-views in view, over those frames;
- ``fused_half``, ``fused_circle``: objects named by fusion after half and one full circle /
  objects in the scene;
- the standing-still control: its single-view accuracy and its objects named by fusion after
  all its frames (as many as ``frames_full``).

Totals add the counts of every pair (accuracy over all objects, not a mean of means).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.study.recording import STATUSES, RecordingStudy, object_table

VISIBLE_EDGES = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0001]
VIEW_BINS = [(1, 1), (2, 3), (4, 7), (8, 15), (16, 31), (32, 63), (64, 10**9)]
ANGLE_EDGES = [0, 1, 30, 60, 90, 135, 180, 270, 360.0001]


@dataclasses.dataclass
class StudyPair:
    """A circling recording and (optionally) its standing-still control."""

    label: str
    moving: RecordingStudy
    static: RecordingStudy | None = None


def _ratio(num: int, den: int) -> float | None:
    return None if den == 0 else num / den


def pair_numbers(pair: StudyPair) -> dict[str, Any]:
    """The numbers of one pair (see the module doc); counts as (named, total)."""
    m = pair.moving
    n = len(m.instances)
    full = m.frame_at_angle(360.0)
    half = m.frame_at_angle(180.0)
    last = m.frames - 1 if full is None else full
    out: dict[str, Any] = {
        "recording": pair.label,
        "objects": n,
        "frames": m.frames,
        "frames_full": last + 1,
        "full_circle": full is not None,
        "frames_half": None if half is None else half + 1,
        "swept_deg": round(float(m.swept_deg[-1]), 1),
        "single_view": m.single_view(last),
        "fused_half": None if half is None else (m.named_at(half), n),
        "fused_circle": (m.named_at(last), n),
        "segments": (m.segments_correct, m.segments_owned),
        "tracks": len(m.tracks),
        "tracking_events": m.events,
    }
    if pair.static is not None:
        s = pair.static
        out["still_frames"] = s.frames
        out["still_single_view"] = s.single_view()
        out["still_fused"] = (s.named_at(s.frames - 1), len(s.instances))
    return out


def totals(numbers: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts summed over pairs, with accuracies."""

    def add(key: str) -> tuple[int, int] | None:
        vals = [r[key] for r in numbers if r.get(key) is not None]
        if not vals:
            return None
        return sum(v[0] for v in vals), sum(v[1] for v in vals)

    out: dict[str, Any] = {"recordings": len(numbers), "objects": sum(r["objects"] for r in numbers)}
    for key in ("single_view", "fused_half", "fused_circle", "still_single_view", "still_fused", "segments"):
        pair = add(key)
        out[key] = None if pair is None else {"named": pair[0], "total": pair[1], "accuracy": _ratio(*pair)}
    out["full_circles"] = sum(bool(r["full_circle"]) for r in numbers)
    out["half_circles"] = sum(r["frames_half"] is not None for r in numbers)
    return out


def _cell(value: tuple[int, int] | None) -> str:
    if value is None or value[1] == 0:
        return "-"
    return f"{value[0] / value[1]:.3f} ({value[0]}/{value[1]})"


def table_rows(numbers: Sequence[dict[str, Any]]) -> tuple[list[str], list[list[Any]]]:
    """Columns and rows of the study table (one row per pair and a total)."""
    columns = ["recording", "objects", "frames (circle)", "swept deg", "single view", "fused: half circle",
               "fused: one circle", "still: single view", "still: fused"]
    rows = []
    for r in numbers:
        rows.append([r["recording"], r["objects"], f"{r['frames_full']}" + ("" if r["full_circle"] else " (<360)"),
                     r["swept_deg"], _cell(r["single_view"]), _cell(r["fused_half"]), _cell(r["fused_circle"]),
                     _cell(r.get("still_single_view")), _cell(r.get("still_fused"))])
    t = totals(numbers)

    def cell(key: str) -> str:
        v = t[key]
        return "-" if v is None else _cell((v["named"], v["total"]))

    rows.append(["total", t["objects"], "", "", cell("single_view"), cell("fused_half"), cell("fused_circle"),
                 cell("still_single_view"), cell("still_fused")])
    return columns, rows


# ---- figures --------------------------------------------------------------------------------


def _single_view_bins(studies: Sequence[RecordingStudy], last: Sequence[int | None]) -> tuple[list[float], list[int], list[list[int]]]:
    acc: list[float] = []
    cnt: list[int] = []
    status_counts = [[0] * len(STATUSES) for _ in VISIBLE_EDGES[:-1]]
    rows = [r for s, k in zip(studies, last, strict=True) for r in s.object_frames if k is None or r.frame <= k]
    vis = np.array([r.visible_fraction for r in rows], dtype=np.float64)
    named = np.array([r.named for r in rows], dtype=bool)
    for b, (lo, hi) in enumerate(zip(VISIBLE_EDGES[:-1], VISIBLE_EDGES[1:], strict=True)):
        sel = (vis >= lo) & (vis < hi)
        cnt.append(int(sel.sum()))
        acc.append(float(named[sel].mean()) if sel.any() else float("nan"))
        for r in np.flatnonzero(sel):
            status_counts[b][STATUSES.index(rows[r].status)] += 1
    return acc, cnt, status_counts


def _evidence_bins(studies: Sequence[RecordingStudy], last: Sequence[int | None]) -> tuple[Any, Any]:
    views, angles, right = [], [], []
    for s, k in zip(studies, last, strict=True):
        for snap in s.snapshots[: None if k is None else k + 1]:
            for inst, (label, n_views, angle) in snap.per_object.items():
                views.append(n_views)
                angles.append(angle)
                right.append(label == s.instances[inst])
    v, a, ok = np.array(views), np.array(angles), np.array(right, dtype=bool)
    names, acc_v, n_v = [], [], []
    for lo, hi in VIEW_BINS:
        sel = (v >= lo) & (v <= hi)
        names.append(f"{lo}" if lo == hi else (f"{lo}+" if hi > 10**8 else f"{lo}-{hi}"))
        acc_v.append(float(ok[sel].mean()) if sel.any() else float("nan"))
        n_v.append(int(sel.sum()))
    names_a, acc_a, n_a = [], [], []
    for a_lo, a_hi in zip(ANGLE_EDGES[:-1], ANGLE_EDGES[1:], strict=True):
        sel = (a >= a_lo) & (a < a_hi) & (v > 0)
        names_a.append(f"{a_lo:.0f}-{min(a_hi, 360):.0f}" if a_lo else "0")
        acc_a.append(float(ok[sel].mean()) if sel.any() else float("nan"))
        n_a.append(int(sel.sum()))
    return (names, acc_v, n_v), (names_a, acc_a, n_a)


def write_figures(pairs: Sequence[StudyPair], fig_dir: Path) -> list[Path]:
    """The three figures of the study (see :mod:`occlusion_cli.viz.study`); returns their paths."""
    from occlusion_cli.viz.study import (
        plot_fused_vs_evidence,
        plot_named_vs_frames,
        plot_single_view_vs_visible,
    )

    moving = [p.moving for p in pairs]
    lasts: list[int | None] = [m.frame_at_angle(360.0) for m in moving]
    statics = [p.static for p in pairs if p.static is not None]
    kinds: dict[str, tuple[list[RecordingStudy], list[int | None]]] = {"circling": (moving, lasts)}
    if statics:
        kinds["standing still"] = (statics, [None] * len(statics))
    accuracy, counts, status_total = {}, {}, np.zeros((len(VISIBLE_EDGES) - 1, len(STATUSES)))
    by_views, by_angle = {}, {}
    for label, (studies, last) in kinds.items():
        acc, cnt, status = _single_view_bins(studies, last)
        accuracy[label], counts[label] = acc, cnt
        status_total += np.array(status)
        by_views[label], by_angle[label] = _evidence_bins(studies, last)
    shares = status_total / np.maximum(status_total.sum(axis=1, keepdims=True), 1)
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    path = fig_dir / "single_view_vs_visible.png"
    plot_single_view_vs_visible(path, VISIBLE_EDGES[:-1] + [1.0], accuracy, counts,
                                {s: list(shares[:, i]) for i, s in enumerate(STATUSES)})
    written.append(path)
    path = fig_dir / "fused_vs_views_and_angle.png"
    plot_fused_vs_evidence(path, by_views, {"circling": by_angle["circling"]})
    written.append(path)
    curves = {}
    for label, (studies, last) in kinds.items():
        length = min((len(s.snapshots) if k is None else k + 1) for s, k in zip(studies, last, strict=True))
        share = np.zeros(length)
        for s in studies:
            share += np.array([snap.named / len(s.instances) for snap in s.snapshots[:length]])
        curves[label] = list(share / len(studies))
    half = [m.frame_at_angle(180.0) for m in moving]
    marks = {}
    if all(h is not None for h in half):
        marks["half circle"] = int(np.median([h for h in half if h is not None]))
    path = fig_dir / "named_vs_frames.png"
    plot_named_vs_frames(path, curves, marks)
    written.append(path)
    return written


# ---- files ----------------------------------------------------------------------------------


def object_frame_rows(pairs: Sequence[StudyPair]) -> tuple[list[str], list[list[Any]]]:
    """The per object and frame CSV: recording, run kind, frame, instance, class, visible
    fraction, segmentation status, named, predicted class, completeness."""
    cols = ["recording", "run", "frame", "instance_id", "class_name", "visible_fraction", "status", "named",
            "predicted", "completeness"]
    rows = []
    for p in pairs:
        for kind, study in (("circling", p.moving), ("standing_still", p.static)):
            if study is None:
                continue
            for r in study.object_frames:
                rows.append([p.label, kind, r.frame, r.instance, r.class_name, round(r.visible_fraction, 4), r.status,
                             int(r.named), r.predicted or "", "" if not np.isfinite(r.completeness) else round(r.completeness, 4)])
    return cols, rows


def objects_rows(pairs: Sequence[StudyPair]) -> tuple[list[str], list[list[Any]]]:
    """Per object: its fused class after half and one full circle, views, angle swept, and the
    control's verdict."""
    cols = ["recording", "instance_id", "class_name", "fused_half", "fused_circle", "named_circle", "views",
            "angle_swept_deg", "still_fused", "still_named"]
    rows = []
    for p in pairs:
        m = p.moving
        full, half = m.frame_at_angle(360.0), m.frame_at_angle(180.0)
        circle = object_table(m, full)
        halfway = {o["instance_id"]: o for o in object_table(m, half)} if half is not None else {}
        still = {o["instance_id"]: o for o in object_table(p.static)} if p.static is not None else {}
        for o in circle:
            i = o["instance_id"]
            rows.append([p.label, i, o["class"], (halfway.get(i) or {}).get("fused_class") or "", o["fused_class"] or "",
                         int(o["named"]), o["views"], o["angle_swept_deg"], (still.get(i) or {}).get("fused_class") or "",
                         "" if i not in still else int(still[i]["named"])])
    return cols, rows
