"""Normal methods compared on the simulator's unseen instances: train on one draw of objects,
classify views of objects never seen in training.

For each training-view recipe (``datasets/paper6_train.toml``, ``datasets/objects8_train.toml``)
the training set is the recipe made with seed 0, the test sets the same recipe with seeds 1 and
2: instances are drawn per (seed, dataset), so no test object is a training object. C and gamma
are chosen by a grid search with group 5-fold over the training *instances* (no test data);
accuracy is over every test view. Seeds stay in 0-99 (1000 and above are reserved).
An accuracy table, run by hand and quoted in docs/performance.md (a few minutes):

    python benchmarks/sim_classification.py [--normals radius,hybrid,grid,grid-segment]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from mosd_classification import normal_setting, normals_label  # noqa: E402

from occlusion_cli.cli.output import format_table  # noqa: E402
from occlusion_cli.features.covariance import DescriptorConfig  # noqa: E402
from occlusion_cli.learn.dataset import load_segment_folders  # noqa: E402
from occlusion_cli.learn.estimator import grid_search  # noqa: E402
from occlusion_cli.sim.recipe import load_recipe, make_dataset  # noqa: E402

RECIPES = ("paper6_train", "objects8_train")
TRAIN_SEED = 0
TEST_SEEDS = (1, 2)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--normals", default="radius,hybrid,grid,grid-segment")
    parser.add_argument("--features", default="xyz,rgb,normals;xyz,normals")
    parser.add_argument("--recipes", default=",".join(RECIPES))
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.recipes.split(","):
            recipe = load_recipe(HERE.parent / "datasets" / f"{name}.toml")
            folders = {}
            for seed in (TRAIN_SEED, *TEST_SEEDS):
                folders[seed] = Path(tmp) / f"{name}_{seed}"
                make_dataset(recipe, seed, folders[seed])
            for features in args.features.split(";"):
                for method in args.normals.split(","):
                    normals = normal_setting(method)
                    config = DescriptorConfig(features=features, normals=normals)
                    start = time.perf_counter()
                    train = load_segment_folders(folders[TRAIN_SEED], config)
                    tests = [load_segment_folders(folders[s], config) for s in TEST_SEEDS]
                    described = time.perf_counter() - start
                    model, report = grid_search(train.vectors, train.classes, train.groups, probability=False,
                                                block_sizes=config.block_lengths)
                    correct = sum(int((model.predict(t.vectors) == t.classes).sum()) for t in tests)
                    n_test = sum(len(t) for t in tests)
                    n_inst = sum(len(set(t.groups.tolist())) for t in tests)
                    rows.append([name, features, normals_label(normals), len(train), n_test, n_inst,
                                 round(correct / n_test, 3), n_test - correct, round(described, 1)])
                    print(format_table(["recipe", "features", "normals", "train views", "test views",
                                        "test instances", "accuracy", "errors", "describe s"], rows[-1:]),
                          file=sys.stderr, flush=True)
    print(f"simulator, unseen instances: train seed {TRAIN_SEED}, test seeds {', '.join(map(str, TEST_SEEDS))}; "
          "C, gamma by group 5-fold over training instances")
    print(format_table(["recipe", "features", "normals", "train views", "test views", "test instances",
                        "accuracy", "errors", "describe s"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
