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


# The classes' documented size ranges (occlusion_cli/sim/objects.py, docs/simulator.md).
RANGES = {"coffee_can": {"diameter_m": (0.100, 0.155), "height_m": (0.120, 0.180)},
          "mug": {"diameter_m": (0.075, 0.092), "height_m": (0.085, 0.110)},
          "ball": {"diameter_m": (0.065, 0.220)}}


def _parts_hit(values, lo, hi, k):
    """Which of the k equal parts of [lo, hi) each value falls in."""
    return sorted(int((v - lo) / (hi - lo) * k) for v in values)


@pytest.mark.parametrize("seed", range(6))
def test_stratified_instances_fill_every_part_of_each_range(seed):
    from occlusion_cli.sim.objects import Strata, StratifiedDraws, make_object

    for cls, ranges in RANGES.items():
        k = 5
        strata = Strata(np.random.default_rng([seed, 1]), k)
        objs = [make_object(cls, StratifiedDraws(np.random.default_rng([seed, 2, j]), j, strata)) for j in range(k)]
        for key, (lo, hi) in ranges.items():
            values = [o.params[key] for o in objs]
            assert all(lo <= v < hi for v in values)
            assert _parts_hit(values, lo, hi, k) == list(range(k)), (cls, key, values)


def test_independent_draws_leave_parts_of_a_range_empty():
    # the reason for stratifying: five independent draws mostly miss a fifth of the range
    from occlusion_cli.sim.objects import make_object

    lo, hi = RANGES["coffee_can"]["diameter_m"]
    missing = 0
    for seed in range(40):
        values = [make_object("coffee_can", np.random.default_rng([seed, 2, j])).params["diameter_m"] for j in range(5)]
        missing += _parts_hit(values, lo, hi, 5) != list(range(5))
    assert missing >= 30  # 1 - 5!/5^5 = 96 % of draws miss one


def test_stratified_sizes_stay_uniform_over_draws():
    """Each instance's size is still uniform over the class's range (only the instances'
    joint draw is spread): 300 draws of 4 cans, against the uniform distribution."""
    from scipy.stats import kstest

    from occlusion_cli.sim.objects import Strata, StratifiedDraws, make_object

    lo, hi = RANGES["coffee_can"]["diameter_m"]
    first, every = [], []
    for seed in range(300):
        strata = Strata(np.random.default_rng([seed, 1]), 4)
        d = [make_object("coffee_can", StratifiedDraws(np.random.default_rng([seed, 2, j]), j, strata)).params["diameter_m"]
             for j in range(4)]
        first.append(d[0])
        every += d
    assert kstest(first, "uniform", args=(lo, hi - lo)).pvalue > 0.001  # one instance alone
    assert kstest(every, "uniform", args=(lo, hi - lo)).pvalue > 0.001


def test_a_recipe_draws_its_training_instances_stratified(tmp_path):
    base = {"dataset": {"name": "spread", "kind": "training_views"},
            "objects": {"classes": ["coffee_can", "mug"], "instances_per_class": 4},
            "views": {"n_views": 1}, "sensor": {"width": 80, "height": 60}}
    for draw in ("stratified", "independent", None):
        objects = {**base["objects"], **({"draw": draw} if draw else {})}
        make_dataset(parse_recipe({**base, "objects": objects}), 3, tmp_path / str(draw))
    def sizes(folder):
        with open(folder / "instances.csv", newline="") as handle:
            return [(r["class_name"], json.loads(r["params"])) for r in csv.DictReader(handle)]
    spread = sizes(tmp_path / "stratified")
    for cls in ("coffee_can", "mug"):
        for key, (lo, hi) in RANGES[cls].items():
            assert _parts_hit([p[key] for c, p in spread if c == cls], lo, hi, 4) == [0, 1, 2, 3]
    assert sizes(tmp_path / "independent") == sizes(tmp_path / "None")  # the default
    assert sizes(tmp_path / "independent") != spread
    with pytest.raises(ConfigError, match=r"\[objects\] draw must be one of independent, stratified"):
        parse_recipe({**base, "objects": {**base["objects"], "draw": "sideways"}})
    with pytest.raises(ConfigError, match="is for training views"):
        parse_recipe({"dataset": {"name": "r", "kind": "run"}, "objects": {"classes": ["mug"], "draw": "stratified"}})
