"""Recipes: every datasets/*.toml parses and makes its dataset; occlusion levels are ordered."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.errors import ConfigError, InputError
from occlusion_cli.sim.objects import class_names
from occlusion_cli.sim.recipe import class_table, load_recipe, make_dataset, parse_recipe

DATASETS = Path(__file__).resolve().parents[2] / "datasets"
# Simulator recipes: the TOML files of datasets/ with a [dataset] table (datasets/ also holds
# data tables of other kinds, e.g. mosd_learn_objects.toml).
RECIPES = [p for p in sorted(DATASETS.glob("*.toml")) if "[dataset]" in p.read_text(encoding="utf-8")]


def test_the_required_recipes_exist():
    names = {p.stem for p in RECIPES}
    assert {"paper6", "paper6_train", "clutter_low", "clutter_medium", "clutter_high"} <= names
    paper = load_recipe(DATASETS / "paper6.toml")
    classes = paper.table("objects")["classes"]
    assert len(classes) == 6
    assert {"coffee_can", "paper_towel_roll", "shoe", "space_shuttle"} <= set(classes)


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.stem)
def test_every_recipe_parses(path):
    recipe = load_recipe(path)
    assert recipe.name == path.stem
    assert recipe.description
    # built-in class ids are stable across datasets
    assert class_table(recipe)[:8] == class_names()


def _levels(tmp_path: Path, seed: int) -> dict[str, float]:
    out = {}
    for level in ("low", "medium", "high"):
        recipe = load_recipe(DATASETS / f"clutter_{level}.toml")
        summary = make_dataset(recipe, seed, tmp_path / level, steps=8,
                               sensor_overrides={"width": 160, "height": 120})
        out[level] = summary["visible_fraction"]["mean"]
    return out


def test_occlusion_levels_are_ordered(tmp_path):
    """Measured visible fractions: low > medium > high clutter (8 frames each)."""
    levels = _levels(tmp_path, 0)
    assert levels["low"] > levels["medium"] > levels["high"]
    assert levels["low"] > 0.85 and levels["high"] < 0.75
    rows = list(csv.DictReader(open(tmp_path / "high" / "ground_truth.csv", newline="")))
    frac = np.array([float(r["visible_fraction"]) for r in rows])
    assert np.all((frac >= 0) & (frac <= 1))
    meta = json.loads((tmp_path / "high" / "run.json").read_text())
    assert meta["dataset"] == "clutter_high" and meta["seed"] == 0 and meta["frames"] == 8


def test_training_recipe_makes_the_class_folders(tmp_path):
    data = {
        "dataset": {"name": "tiny", "kind": "training_views", "description": "t"},
        "objects": {"classes": ["ball", "bottle"], "instances_per_class": 2},
        "views": {"n_views": 2},
        "sensor": {"width": 160, "height": 120},
    }
    summary = make_dataset(parse_recipe(data), 1, tmp_path)
    dirs = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.glob("*/*") if p.is_dir())
    assert dirs == ["ball/ball_000", "ball/ball_001", "bottle/bottle_000", "bottle/bottle_001"]
    assert summary["views"] == len(list(tmp_path.rglob("*.pcd"))) >= 6


def test_same_seed_different_dataset_names_draw_different_instances(tmp_path):
    base = {"objects": {"classes": ["mug"], "instances_per_class": 1}, "views": {"n_views": 1},
            "sensor": {"width": 80, "height": 60}}
    a = make_dataset(parse_recipe({**base, "dataset": {"name": "a", "kind": "training_views"}}), 0, tmp_path / "a")
    b = make_dataset(parse_recipe({**base, "dataset": {"name": "b", "kind": "training_views"}}), 0, tmp_path / "b")
    assert a["instances"] == b["instances"] == 1
    ia = (tmp_path / "a" / "instances.csv").read_text()
    ib = (tmp_path / "b" / "instances.csv").read_text()
    assert ia != ib


def test_bad_recipes(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[dataset\nname=")
    with pytest.raises(InputError, match="bad.toml"):
        load_recipe(bad)
    with pytest.raises(InputError, match="not found"):
        load_recipe(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="kind"):
        parse_recipe({"dataset": {"name": "x", "kind": "movie"}})
    with pytest.raises(ConfigError, match="unknown object class"):
        parse_recipe({"dataset": {"name": "x", "kind": "run"}, "objects": {"classes": ["teapot"]}})
    with pytest.raises(ConfigError, match="unknown recipe tables"):
        parse_recipe({"dataset": {"name": "x", "kind": "run"}, "lights": {}})
    run = {"dataset": {"name": "x", "kind": "run"}, "objects": {"classes": ["ball"]}}
    with pytest.raises(ConfigError, match=r"\[sensor\] unknown keys"):
        make_dataset(parse_recipe({**run, "sensor": {"fov": 3}}), 0, tmp_path / "o")
    with pytest.raises(ConfigError, match=r"\[run\] unknown keys"):
        make_dataset(parse_recipe({**run, "run": {"laps": 3}}), 0, tmp_path / "o")
    # values of the wrong type or out of range: one ConfigError naming the recipe and the key
    views = {"dataset": {"name": "v", "kind": "training_views"}, "objects": {"classes": ["ball"]}}
    for recipe, message in (
        ({**run, "run": {"steps": "many"}}, r"\[run\] steps must be a whole number"),
        ({**run, "run": {"steps": 2.5}}, r"\[run\] steps must be a whole number"),
        ({**run, "run": {"rate_hz": "fast"}}, r"\[run\] rate_hz must be a number"),
        ({**run, "run": {"start_distance_m": "far"}}, r"\[run\] start_distance_m must be a number"),
        ({**run, "mount": {"yaw_deg": "left"}}, r"\[mount\] yaw_deg must be a number"),
        ({**run, "law": {"k_v": -1.0}}, r"\[law\] AimingParams.k_v"),
        ({**views, "views": {"n_views": "x"}}, r"\[views\] n_views must be a whole number"),
        ({**views, "views": {"n_views": 0}}, r"\[views\] n_views must be a whole number"),
        ({**views, "views": {"distance_m": [2.0, 1.0]}}, r"\[views\] distance_m must be a range"),
    ):
        with pytest.raises(ConfigError, match=message) as info:
            make_dataset(parse_recipe(recipe, tmp_path / "r.toml"), 0, tmp_path / "o")
        assert str(info.value).startswith(str(tmp_path / "r.toml") + ": ")
    with pytest.raises(ConfigError, match=r"^recipe 'x': a run needs rate_hz > 0"):
        make_dataset(parse_recipe({**run, "run": {"rate_hz": -1.0}}), 0, tmp_path / "o")


def test_run_along_a_given_path(tmp_path):
    (tmp_path / "path.csv").write_text("x_m,y_m,yaw_rad\n" + "".join(f"{0.1 * k},-1.6,0.0\n" for k in range(4)))
    recipe_file = tmp_path / "along.toml"
    recipe_file.write_text(
        '[dataset]\nname = "along"\nkind = "run"\n[objects]\nclasses = ["ball", "mug"]\n'
        '[sensor]\nwidth = 80\nheight = 60\n[run]\npath = "path.csv"\nrate_hz = 2.0\n'
    )
    summary = make_dataset(load_recipe(recipe_file), 0, tmp_path / "out")
    assert summary["frames"] == 4
    rows = list(csv.DictReader(open(tmp_path / "out" / "poses.csv", newline="")))
    assert [float(r["x_m"]) for r in rows] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert [float(r["v_mps"]) for r in rows[:3]] == pytest.approx([0.2, 0.2, 0.2])  # 0.1 m at 2 Hz
    assert {r["status"] for r in rows} == {"path"}
    (tmp_path / "path.csv").write_text("x_m,y_m,yaw_rad\n1,two,0\n")
    with pytest.raises(InputError, match="row 2"):
        make_dataset(load_recipe(recipe_file), 0, tmp_path / "out2")
