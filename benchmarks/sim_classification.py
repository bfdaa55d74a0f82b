"""Normal methods compared on the simulator's unseen instances: train on one draw of objects,
classify views of objects never seen in training.

For each training-view recipe (``datasets/paper6_train.toml``, ``datasets/objects8_train.toml``)
the training set is the recipe made with seed 0, the test sets the same recipe with seeds 1 and
2: instances are drawn per (seed, dataset), so no test object is a training object. C and gamma
are chosen by a grid search with group 5-fold over the training *instances* (no test data);
accuracy is over every test view. Seeds stay in 0-99 (1000 and above are reserved).
An accuracy table, how the errors fall on the test instances (how many instances have any,
and the five with the most), and the error rate against how far a test instance's shape lies
outside the shapes of its class's training instances (``instances.csv``: 5 instances drawn at
random span about two thirds of a parameter's range, and what lies beyond is extrapolation),
run by hand and quoted in docs/performance.md (a few minutes):

    python benchmarks/sim_classification.py [--normals radius,hybrid,grid,grid-segment] [--test-seeds 1,2] [--train-draw stratified]

``--train-draw stratified`` draws the training instances of each class together, spread over
the class's ranges (``[objects] draw`` of the recipes), the test instances as before.
``--test-seeds`` draws other test instances (the choice of the default normals was made on
seeds 1 and 2; later seeds are data it never saw). With two or more normal settings, each is
compared with the first view by view: how many views only the first gets right, how many only
the other, and the exact McNemar test's two-sided p (the binomial test on those discordant
views), since two settings' accuracies on the same views are not independent samples.
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from mosd_classification import normal_setting, normals_label  # noqa: E402

from occlusion_cli.cli.output import format_table  # noqa: E402
from occlusion_cli.features.covariance import DescriptorConfig  # noqa: E402
from occlusion_cli.learn.dataset import load_segment_folders  # noqa: E402
from occlusion_cli.learn.estimator import grid_search  # noqa: E402
from occlusion_cli.sim.recipe import DRAWS, load_recipe, make_dataset  # noqa: E402

RECIPES = ("paper6_train", "objects8_train")
TRAIN_SEED = 0
TEST_SEEDS = (1, 2)


def parse_test_seeds(text: str) -> tuple[int, ...]:
    """``--test-seeds``: distinct seeds in 1-99 (0 is the training draw; 1000 and above are
    reserved by the recipes)."""
    try:
        seeds = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or any(not 1 <= s <= 99 for s in seeds):
        raise argparse.ArgumentTypeError(f"test seeds must be distinct and in 1-99, got {text!r}")
    return seeds


def shape_parameters(folder: Path) -> dict[str, tuple[str, dict[str, float]]]:
    """instance name -> (class, its shape parameters), from the dataset's ``instances.csv``."""
    with open(folder / "instances.csv", newline="", encoding="utf-8") as handle:
        return {row["instance_name"]: (row["class_name"], {k: float(v) for k, v in json.loads(row["params"]).items()
                                                           if isinstance(v, (int, float))})
                for row in csv.DictReader(handle)}


def beyond_training(train: dict[str, tuple[str, dict[str, float]]]) -> Callable[[str, dict[str, float]], float]:
    """How far an instance's shape lies outside the span of its class's training instances:
    the largest excess over all its parameters, in units of that parameter's training span
    (0 inside the span). A classifier interpolates between the shapes it was shown; five
    instances drawn at random cover about two thirds of a parameter's range."""
    spans: dict[str, dict[str, tuple[float, float]]] = {}
    for cls, params in train.values():
        for key, value in params.items():
            lo, hi = spans.setdefault(cls, {}).get(key, (value, value))
            spans[cls][key] = (min(lo, value), max(hi, value))

    def excess(cls: str, params: dict[str, float]) -> float:
        worst = 0.0
        for key, value in params.items():
            lo, hi = spans[cls][key]
            width = max(hi - lo, 1e-9)
            worst = max(worst, (lo - value) / width, (value - hi) / width)
        return worst

    return excess


# how far outside the training span (beyond_training), in bands
SPAN_BANDS = ((0.0, "inside"), (0.5, "up to 0.5 span outside"), (math.inf, "more than 0.5 span outside"))


def mcnemar_p(only_first: int, only_other: int) -> float:
    """Exact two-sided McNemar p: under no difference each discordant view is a fair coin."""
    n = only_first + only_other
    if n == 0:
        return 1.0
    k = min(only_first, only_other)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--normals", default="radius,hybrid,grid,grid-segment")
    parser.add_argument("--features", default="xyz,rgb,normals;xyz,normals")
    parser.add_argument("--recipes", default=",".join(RECIPES))
    parser.add_argument("--test-seeds", type=parse_test_seeds, default=TEST_SEEDS,
                        help="seeds of the test draws (default 1,2)")
    parser.add_argument("--train-draw", choices=DRAWS, default=None,
                        help="how the training instances are drawn (default: as the recipe says; the "
                        "test instances always as the recipe says)")
    args = parser.parse_args()
    seeds = args.test_seeds
    rows = []
    instance_rows: list[list[object]] = []
    span_rows: list[list[object]] = []
    # (recipe, features) -> [(normals label, sources of the test views, right or wrong each)]
    verdicts: dict[tuple[str, str], list[tuple[str, np.ndarray, np.ndarray]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.recipes.split(","):
            recipe = load_recipe(HERE.parent / "datasets" / f"{name}.toml")
            folders = {}
            for seed in (TRAIN_SEED, *seeds):
                folders[seed] = Path(tmp) / f"{name}_{seed}"
                drawn = recipe
                if seed == TRAIN_SEED and args.train_draw is not None:  # the test draws stay the recipe's
                    drawn = dataclasses.replace(recipe, tables={
                        **recipe.tables, "objects": {**recipe.table("objects"), "draw": args.train_draw}})
                make_dataset(drawn, seed, folders[seed])
            shapes = {seed: shape_parameters(folder) for seed, folder in folders.items()}
            excess = beyond_training(shapes[TRAIN_SEED])
            for features in args.features.split(";"):
                for method in args.normals.split(","):
                    normals = normal_setting(method)
                    config = DescriptorConfig(features=features, normals=normals)
                    start = time.perf_counter()
                    train = load_segment_folders(folders[TRAIN_SEED], config)
                    tests = [load_segment_folders(folders[s], config) for s in seeds]
                    described = time.perf_counter() - start
                    model, report = grid_search(train.vectors, train.classes, train.groups, probability=False,
                                                block_sizes=config.block_lengths)
                    right = [model.predict(t.vectors) == t.classes for t in tests]
                    correct = sum(int(r.sum()) for r in right)
                    n_test = sum(len(t) for t in tests)
                    n_inst = sum(len(set(t.groups.tolist())) for t in tests)
                    label = normals_label(normals)
                    verdicts.setdefault((name, features), []).append(
                        (label, np.concatenate([t.sources for t in tests]), np.concatenate(right)))
                    # which test instances the errors fall on (seed, instance): a few hard
                    # instances, or errors spread over many
                    views: collections.Counter[tuple[int, str]] = collections.Counter()
                    wrong: collections.Counter[tuple[int, str]] = collections.Counter()
                    for seed, t, r in zip(seeds, tests, right, strict=True):
                        for group, ok in zip(t.groups.tolist(), r.tolist(), strict=True):
                            views[seed, group] += 1
                            wrong[seed, group] += not ok
                    hard = sorted(((wrong[k], views[k], *k) for k in views if wrong[k]), reverse=True)
                    # errors against how far each test instance lies outside its class's
                    # training instances' span: interpolation, or extrapolation
                    banded: dict[str, list[int]] = {band: [0, 0] for _, band in SPAN_BANDS}
                    for (seed, group), n_views in views.items():
                        cls, params = shapes[seed][group.split("/")[-1]]
                        band = next(b for limit, b in SPAN_BANDS if excess(cls, params) <= limit)
                        banded[band][0] += wrong[seed, group]
                        banded[band][1] += n_views
                    span_rows.append([name, features, label, *(
                        f"{e} / {v} ({100 * e / v:.2f} %)" if v else "-" for e, v in banded.values())])
                    instance_rows.append([name, features, label, len(hard), n_inst,
                                          sum(w for w, *_ in hard[:5]),
                                          ", ".join(f"{g} (seed {seed}) {w}/{v}" for w, v, seed, g in hard[:5])])
                    rows.append([name, features, label, len(train), n_test, n_inst,
                                 round(correct / n_test, 3), n_test - correct,
                                 "/".join(str(int((~r).sum())) for r in right), round(described, 1)])
                    print(format_table(HEADERS, rows[-1:]), file=sys.stderr, flush=True)
    print(f"simulator, unseen instances: train seed {TRAIN_SEED}"
          f"{f' ({args.train_draw} draw)' if args.train_draw else ''}, test seeds {', '.join(map(str, seeds))}; "
          "C, gamma by group 5-fold over training instances")
    print(format_table(HEADERS, rows))
    print()
    print("test instances with errors (views of one instance share its shape)")
    print(format_table(["recipe", "features", "normals", "instances with errors", "test instances",
                        "errors on the worst 5", "worst 5: errors / views"], instance_rows))
    print()
    print("test views wrong / test views, by how far the instance's shape lies outside its class's training "
          "instances (in units of their span, the worst parameter)")
    print(format_table(["recipe", "features", "normals", *(band for _, band in SPAN_BANDS)], span_rows))
    pairs = []
    for (name, features), settings in verdicts.items():
        first_label, first_sources, first_right = settings[0]
        for label, sources, right in settings[1:]:
            if not np.array_equal(sources, first_sources):  # the same views, in the same order
                raise RuntimeError(f"{name}: the test views differ between {first_label} and {label}")
            only_first = int((first_right & ~right).sum())
            only_other = int((right & ~first_right).sum())
            pairs.append([name, features, first_label, label, only_first, only_other,
                          f"{mcnemar_p(only_first, only_other):.3f}"])
    if pairs:
        print()
        print("view by view against the first normals (exact McNemar)")
        print(format_table(["recipe", "features", "first", "other", "only first right", "only other right",
                            "p (two-sided)"], pairs))
    return 0


HEADERS = ["recipe", "features", "normals", "train views", "test views", "test instances", "accuracy",
           "errors", "errors by seed", "describe s"]


if __name__ == "__main__":
    sys.exit(main())
