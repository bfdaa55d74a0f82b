"""What-if for recognition: the study over other settings of the aiming-point law.

For each law setting (AimingParams fields changed from the recipe's ``[law]``) and seed, the
circling run is simulated with perception in the loop and studied; a setting *names every
object* at the first frame at which the fused classes of all the scene's objects are right.
Reported per setting: in how many seeds that happens, the median time (s, from the frame
stamps) and distance travelled (m, along the recorded robot poses) until it does, the objects
named at the end of the run, and the angle swept. Settings are ranked by time, then distance;
a seed that never names every object counts as never (infinitely late).
"""

from __future__ import annotations

import csv
import math
import os
import statistics
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.errors import ConfigError


def parse_settings(text: str) -> list[dict[str, float | None]]:
    """``"k_v=0.25;k_v=1,d0_m=0.8"`` -> [{"k_v": 0.25}, {"k_v": 1.0, "d0_m": 0.8}] (``none`` for
    no speed limit); names are AimingParams fields."""
    import dataclasses

    from occlusion_cli.motion.law import AimingParams

    known = {f.name for f in dataclasses.fields(AimingParams)} - {"mode", "centroid", "direction"}
    out = []
    for item in filter(None, (part.strip() for part in text.split(";"))):
        setting: dict[str, float | None] = {}
        for pair in filter(None, (p.strip() for p in item.split(","))):
            name, sep, value = pair.partition("=")
            name = name.strip()
            if not sep or name not in known:
                raise ConfigError(f"what-if setting {pair!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(known))}")
            try:
                setting[name] = None if value.strip().lower() == "none" else float(value)
            except ValueError:
                raise ConfigError(f"what-if setting {pair!r}: {value!r} is not a number") from None
        from occlusion_cli.errors import MotionError

        try:
            AimingParams(**setting)  # type: ignore[arg-type]  # fails now on a bad value
        except MotionError as exc:
            raise ConfigError(f"what-if setting {item!r}: {exc}") from None
        out.append(setting)
    return out


def setting_name(setting: dict[str, Any]) -> str:
    return ",".join(f"{k}={v}" for k, v in setting.items()) or "recipe"


def _travel(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    with open(run_dir / "poses.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows])
    stamps = np.array([int(r["stamp_ns"]) for r in rows], dtype=np.int64)
    distance = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return (stamps - stamps[0]) / 1e9, distance


def what_if(
    recipe_path: str | os.PathLike[str],
    seeds: Sequence[int],
    model: Any,
    out_dir: str | os.PathLike[str],
    settings_list: Sequence[dict[str, Any]],
    *,
    steps: int | None = None,
    study_settings: Any = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the what-if (see the module doc); the recipe's own law is always the first setting."""
    from occlusion_cli.io.atomic import atomic_write_text, make_output_dir
    from occlusion_cli.io.text import to_json
    from occlusion_cli.sim.recipe import load_recipe, make_dataset
    from occlusion_cli.study.recording import study_recording
    from occlusion_cli.study.runner import StudySettings
    from occlusion_cli.study.simulate import with_law
    from occlusion_cli.study.truth import load_ground_truth

    say = progress or (lambda message: None)
    study_settings = study_settings or StudySettings()
    recipe = load_recipe(recipe_path)
    out = make_output_dir(out_dir)
    settings: list[dict[str, Any]] = [{}] + [s for s in settings_list if s]
    results = []
    for setting in settings:
        per_seed: list[dict[str, Any]] = []
        for seed in seeds:
            run_dir = out / "runs" / (setting_name(setting).replace("=", "").replace(",", "_") or "recipe") / f"seed_{seed}"
            say(f"what-if {setting_name(setting)}, seed {seed}")
            make_dataset(with_law(recipe, **setting), seed, run_dir, steps=steps)
            study = study_recording(run_dir, model, load_ground_truth(run_dir, field=study_settings.truth_field),
                                    segment_params=study_settings.segment_params, fusion=study_settings.fusion)
            seconds, distance = _travel(run_dir)
            n = len(study.instances)
            named = np.array([s.named for s in study.snapshots])
            first = np.flatnonzero(named >= n)
            k = int(first[0]) if len(first) else None
            per_seed.append({
                "seed": seed, "objects": n, "named_at_end": int(named[-1]), "max_named": int(named.max()),
                "frame_all_named": k,
                "time_s": None if k is None else round(float(seconds[k]), 2),
                "distance_m": None if k is None else round(float(distance[k]), 3),
                "swept_deg": round(float(study.swept_deg[-1]), 1),
            })
        times = [r["time_s"] if r["time_s"] is not None else math.inf for r in per_seed]
        dists = [r["distance_m"] if r["distance_m"] is not None else math.inf for r in per_seed]
        results.append({
            "setting": setting_name(setting), "law": setting, "seeds": per_seed,
            "all_named": sum(r["frame_all_named"] is not None for r in per_seed),
            "median_time_s": statistics.median(times), "median_distance_m": statistics.median(dists),
            "mean_named_at_end": statistics.mean(r["named_at_end"] / r["objects"] for r in per_seed),
            "mean_swept_deg": statistics.mean(r["swept_deg"] for r in per_seed),
        })
    ranked = sorted(results, key=lambda r: (r["median_time_s"], r["median_distance_m"]))
    summary = {"recipe": str(recipe_path), "seeds": list(seeds), "settings": results,
               "soonest_by_time": ranked[0]["setting"],
               "soonest_by_distance": min(results, key=lambda r: (r["median_distance_m"], r["median_time_s"]))["setting"]}
    atomic_write_text(out / "what_if.json", to_json(summary) + "\n")
    return summary


def what_if_rows(summary: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The what-if table: one row per setting."""

    def num(v: float) -> Any:
        return "never" if not math.isfinite(v) else round(v, 2)

    cols = ["law setting", "seeds naming all", "median time to all (s)", "median distance to all (m)",
            "named at end", "swept deg"]
    rows = [[r["setting"], f"{r['all_named']}/{len(r['seeds'])}", num(r["median_time_s"]), num(r["median_distance_m"]),
             round(r["mean_named_at_end"], 3), round(r["mean_swept_deg"], 1)] for r in summary["settings"]]
    return cols, rows
