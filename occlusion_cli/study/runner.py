"""Run the study: over a user's labeled recordings, or over simulated runs of a recipe.

:func:`study_recordings` scores given recordings (each with an optional standing-still
control); :func:`study_simulated` first simulates, for every seed, the circling run and then
its control (as many frames as the run took for one full circle, from its start pose).
Both write into ``out_dir``::

    study.json              the numbers (per pair and totals), settings, timings
    object_frames.csv       per recording, run, frame and object: visible fraction, segmentation
                            status (alone / merged / split / missed), named, predicted class
    objects.csv             per object: fused class after half and one circle, views, angle
    figures/*.png           single_view_vs_visible, fused_vs_views_and_angle, named_vs_frames
    runs/seed_N/{run,static}/   (simulated only) the recordings themselves
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from occlusion_cli.io.atomic import atomic_write_text
from occlusion_cli.io.text import csv_text, to_json
from occlusion_cli.study.recording import study_recording
from occlusion_cli.study.report import (
    StudyPair,
    object_frame_rows,
    objects_rows,
    pair_numbers,
    table_rows,
    totals,
    write_figures,
)
from occlusion_cli.study.truth import load_ground_truth


@dataclasses.dataclass(frozen=True)
class StudySettings:
    """What the chain runs with: ``segment_params`` (None: the defaults of ``occlude segment``),
    ``fusion`` (None: the defaults of :class:`~occlusion_cli.track.recording.FusionSettings`),
    the truth field and instance table (:mod:`occlusion_cli.study.truth`)."""

    segment_params: Any = None
    fusion: Any = None
    truth_field: str = "label"
    instances: str | os.PathLike[str] | None = None
    figures: bool = True


def _finish(pairs: list[StudyPair], out_dir: Path, settings: StudySettings, extra: dict[str, Any]) -> dict[str, Any]:
    numbers = [pair_numbers(p) for p in pairs]
    columns, rows = table_rows(numbers)
    cols, frame_rows = object_frame_rows(pairs)
    atomic_write_text(out_dir / "object_frames.csv", csv_text(cols, frame_rows))
    cols, obj_rows = objects_rows(pairs)
    atomic_write_text(out_dir / "objects.csv", csv_text(cols, obj_rows))
    figures = [str(p) for p in write_figures(pairs, out_dir / "figures")] if settings.figures else []
    summary = {
        "pairs": numbers,
        "totals": totals(numbers),
        "table": {"columns": columns, "rows": rows},
        "figures": figures,
        "fusion": {"rule": "log" if settings.fusion is None else settings.fusion.rule},
        **extra,
    }
    atomic_write_text(out_dir / "study.json", to_json(summary) + "\n")
    return summary


def study_recordings(
    recordings: Sequence[str | os.PathLike[str]],
    model: Any,
    out_dir: str | os.PathLike[str],
    *,
    statics: Sequence[str | os.PathLike[str] | None] | None = None,
    settings: StudySettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The study of labeled ``recordings`` (and their standing-still ``statics``, same order)."""
    from occlusion_cli.io.atomic import make_output_dir

    settings = settings or StudySettings()
    out = make_output_dir(out_dir)
    statics = list(statics or [None] * len(recordings))
    pairs = []
    for rec, still in zip(recordings, statics, strict=True):
        kw = dict(segment_params=settings.segment_params, fusion=settings.fusion, progress=progress)
        moving = study_recording(rec, model, load_ground_truth(rec, settings.instances, settings.truth_field), **kw)
        static = None if still is None else study_recording(
            still, model, load_ground_truth(still, settings.instances, settings.truth_field), **kw)
        pairs.append(StudyPair(Path(rec).name, moving, static))
    return _finish(pairs, out, settings, {"recordings": [str(r) for r in recordings]})


def study_simulated(
    recipe_path: str | os.PathLike[str],
    seeds: Sequence[int],
    model: Any,
    out_dir: str | os.PathLike[str],
    *,
    steps: int | None = None,
    law: dict[str, Any] | None = None,
    settings: StudySettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Simulate and study ``recipe_path`` (a run recipe) for every seed (see the module doc).

    ``law``: AimingParams fields to change in the recipe's ``[law]``; ``steps``: frames of the
    circling runs (default: the recipe's).
    """
    from occlusion_cli.io.atomic import make_output_dir
    from occlusion_cli.sim.recipe import load_recipe, make_dataset
    from occlusion_cli.study.simulate import simulate_control, with_law

    settings = settings or StudySettings()
    say = progress or (lambda message: None)
    recipe = load_recipe(recipe_path)
    if law:
        recipe = with_law(recipe, **law)
    out = make_output_dir(out_dir)
    pairs = []
    timings: dict[str, float] = {"simulate_s": 0.0, "study_s": 0.0}
    kw = dict(segment_params=settings.segment_params, fusion=settings.fusion, progress=progress)
    for seed in seeds:
        base = out / "runs" / f"seed_{seed}"
        t0 = time.perf_counter()
        say(f"seed {seed}: simulating the circling run")
        make_dataset(recipe, seed, base / "run", steps=steps)
        timings["simulate_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        say(f"seed {seed}: studying the circling run")
        moving = study_recording(base / "run", model, load_ground_truth(base / "run", field=settings.truth_field), **kw)
        timings["study_s"] += time.perf_counter() - t0
        full = moving.frame_at_angle(360.0)
        frames = moving.frames if full is None else full + 1
        t0 = time.perf_counter()
        say(f"seed {seed}: simulating the standing-still control ({frames} frames)")
        simulate_control(recipe, seed, base / "run", frames, base / "static")
        timings["simulate_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        static = study_recording(base / "static", model, load_ground_truth(base / "static", field=settings.truth_field), **kw)
        timings["study_s"] += time.perf_counter() - t0
        pairs.append(StudyPair(f"{recipe.name} seed {seed}", moving, static))
    return _finish(pairs, out, settings, {"recipe": str(recipe_path), "seeds": list(seeds), "law": law or {},
                                          "timings_s": {k: round(v, 1) for k, v in timings.items()}})
