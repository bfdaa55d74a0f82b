"""Train the paper's classifier on simulated isolated views; classify unseen instances.

Documented accuracy (docs/simulator.md): on unoccluded views of instances never seen in
training (4 training instances x 6 views per class, 2 test instances x 4 views), the
log-Euclidean SVM with C = 10, gamma "scale" and the geometric features (x y z + normals)
scores at least 0.80 on the six paper6 classes; measured 0.958 (46 of 48) for this draw and
0.875-0.979 over three other draws of the
instances. With all nine features it scores only 0.58-0.73: colour varies within each class
by design (every can has its own label colour), so colour does not carry over to new
instances -- the same effect FINDINGS.md reports for real mOSD objects.
"""

from __future__ import annotations

import csv
from pathlib import Path

from occlusion_cli.features.covariance import DescriptorConfig
from occlusion_cli.learn.dataset import load_segment_folders
from occlusion_cli.learn.estimator import LogEuclideanSVC
from occlusion_cli.sim.recipe import make_dataset, parse_recipe

CLASSES = ["coffee_can", "paper_towel_roll", "shoe", "space_shuttle", "mug", "bottle"]
MIN_ACCURACY = 0.80


def _views(name: str, instances: int, views: int, out: Path) -> None:
    recipe = parse_recipe({
        "dataset": {"name": name, "kind": "training_views"},
        "objects": {"classes": CLASSES, "instances_per_class": instances},
        "views": {"n_views": views},
        "sensor": {"width": 320, "height": 240},
    })
    make_dataset(recipe, 0, out)


def test_classifier_trained_on_simulated_views_recognises_unseen_instances(tmp_path):
    _views("sim_train", 4, 6, tmp_path / "train")
    _views("sim_test", 2, 4, tmp_path / "test")
    # the test instances are new objects: no (class, size parameters) pair is shared
    def params(folder: Path) -> set[tuple[str, str]]:
        with open(folder / "instances.csv", newline="") as f:
            return {(r["class_name"], r["params"]) for r in csv.DictReader(f)}
    assert not params(tmp_path / "train") & params(tmp_path / "test")

    config = DescriptorConfig(features=("x", "y", "z", "nx", "ny", "nz"))
    train = load_segment_folders(tmp_path / "train", config)
    test = load_segment_folders(tmp_path / "test", config)
    assert set(train.classes) == set(test.classes) == set(CLASSES)
    model = LogEuclideanSVC(C=10.0, probability=False).fit(train.vectors, train.classes)
    accuracy = float((model.predict(test.vectors) == test.classes).mean())
    assert accuracy >= MIN_ACCURACY, accuracy
    # and well above chance (1/6), so the simulated classes are really distinguishable
    assert accuracy > 3 / len(CLASSES)
