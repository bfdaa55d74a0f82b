"""Simulated runs for the study: the robot circling a recipe's cluster, and the control.

The control stands still: the same scene (the same recipe and seed, so the same instances),
seen from the circling run's start pose for as many frames as the run took to sweep one full
circle, each frame with its own sensor noise. It tells the gain of new viewpoints from the gain
of more frames.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

from occlusion_cli.errors import InputError
from occlusion_cli.io.atomic import atomic_write_text
from occlusion_cli.io.text import csv_text


def read_start_pose(run_dir: Path) -> list[float]:
    """The robot's (x_m, y_m, yaw_rad) in the first row of a run's poses.csv."""
    with open(run_dir / "poses.csv", newline="", encoding="utf-8") as handle:
        first = next(csv.DictReader(handle), None)
    if first is None:
        raise InputError(run_dir / "poses.csv", "no frames")
    return [float(first["x_m"]), float(first["y_m"]), float(first["yaw_rad"])]


def standing_still(run_recipe: Any, pose: list[float], frames: int, path_csv: Path) -> Any:
    """``run_recipe`` with the robot held at ``pose`` for ``frames`` frames (its ``[run] path``
    option; the path is written to ``path_csv``): the same scene, seen from one place."""
    atomic_write_text(path_csv, csv_text(["x_m", "y_m", "yaw_rad"], [pose] * frames))
    tables = {**run_recipe.tables, "run": {**run_recipe.table("run"), "path": str(path_csv.resolve())}}
    tables["run"].pop("steps", None)
    return dataclasses.replace(run_recipe, tables=tables)


def with_law(run_recipe: Any, **law: float | None) -> Any:
    """``run_recipe`` with some ``[law]`` settings (AimingParams fields) changed."""
    tables = {**run_recipe.tables, "law": {**run_recipe.table("law"), **law}}
    return dataclasses.replace(run_recipe, tables=tables)


def simulate_control(run_recipe: Any, seed: int, run_dir: Path, frames: int, out_dir: Path) -> dict[str, Any]:
    """Simulate the standing-still control of the run in ``run_dir`` into ``out_dir``."""
    from occlusion_cli.sim.recipe import make_dataset

    summary = make_dataset(standing_still(run_recipe, read_start_pose(run_dir), frames, out_dir.parent / f"{out_dir.name}_path.csv"),
                           seed, out_dir)
    moving = (run_dir / "instances.csv").read_text(encoding="utf-8")
    if (out_dir / "instances.csv").read_text(encoding="utf-8") != moving:
        raise InputError(out_dir, "the control did not simulate the same objects as the run")
    return summary
