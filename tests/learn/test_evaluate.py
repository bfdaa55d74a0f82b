"""Metrics by hand, protocols on synthetic groups, and leave-one-scene-out on real mOSD scenes."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.features.covariance import DescriptorConfig
from occlusion_cli.features.normals import NormalParams
from occlusion_cli.learn.dataset import DescriptorTable, load_dataset
from occlusion_cli.learn.evaluate import (
    classification_metrics,
    cross_validate,
    evaluate_model,
    write_confusion_csv,
    write_confusion_png,
)

BOX_SCENES = [0, 5, 10]  # mOSD learn 0-16: boxes
CYLINDER_SCENES = [33, 38, 40, 44]  # mOSD learn 33-44: cylindric objects


def test_metrics_by_hand():
    y_true = ["a", "a", "a", "b", "b", "c"]
    y_pred = ["a", "a", "b", "b", "c", "c"]
    m = classification_metrics(np.array(y_true), np.array(y_pred))
    assert m["confusion_matrix"] == [[2, 1, 0], [0, 1, 1], [0, 0, 1]]
    assert m["accuracy"] == pytest.approx(4 / 6)
    assert m["per_class"]["a"] == {"precision": 1.0, "recall": pytest.approx(2 / 3), "f1": pytest.approx(0.8), "support": 3}
    assert m["per_class"]["b"]["precision"] == pytest.approx(0.5)
    assert m["balanced_accuracy"] == pytest.approx((2 / 3 + 1 / 2 + 1) / 3)
    assert m["majority_baseline"] == pytest.approx(0.5)


def leaky_table(seed: int = 0) -> DescriptorTable:
    """Each group is one 'object' whose samples are near-duplicates; classes barely differ
    between objects. k-fold sees every object in training, leave-one-group-out does not."""
    rng = np.random.default_rng(seed)
    vecs, classes, groups = [], [], []
    for g in range(12):
        centre = rng.normal(0, 1, 6)
        for _ in range(8):
            vecs.append(centre + rng.normal(0, 0.01, 6))
            classes.append("even" if g % 2 == 0 else "odd")
            groups.append(f"obj{g}")
    n = len(vecs)
    return DescriptorTable(np.asarray(vecs), np.asarray(classes), np.asarray(groups),
                           np.array([f"s{i}" for i in range(n)]), np.array(["mem"] * n))


def test_held_out_lists_the_classes_the_model_never_saw():
    """A model of even/odd scored on a table where a third of the segments are 'mug': 'mug' is
    reported as unknown, its segments are all errors, and the known classes are not listed."""
    from occlusion_cli.learn.estimator import LogEuclideanSVC

    table = leaky_table()
    model = LogEuclideanSVC(C=100.0, gamma=1.0, probability=False).fit(table.vectors, table.classes)
    classes = table.classes.copy().astype("<U4")
    classes[::3] = "mug"
    other = DescriptorTable(table.vectors, classes, table.groups, table.instances, table.sources)
    report = evaluate_model(model, other)
    assert report["unknown_classes"] == ["mug"]
    assert report["per_class"]["mug"]["recall"] == 0.0
    assert evaluate_model(model, table)["unknown_classes"] == []


def test_grouped_protocol_exposes_what_kfold_hides(tmp_path):
    table = leaky_table()
    kfold = cross_validate(table, "kfold", C=100.0, gamma=1.0)
    grouped = cross_validate(table, "group", C=100.0, gamma=1.0)
    assert kfold["accuracy"] > 0.95  # memorised near-duplicates
    assert grouped["accuracy"] < 0.8  # labels are random per object: no real signal
    assert grouped["n_folds"] == 12 and grouped["protocol"] == "leave-one-group-out"
    write_confusion_csv(grouped, tmp_path / "cm.csv")
    lines = (tmp_path / "cm.csv").read_text().splitlines()
    assert lines[0] == "true\\predicted,even,odd"
    assert sum(int(v) for line in lines[1:] for v in line.split(",")[1:]) == 96
    write_confusion_png(grouped, tmp_path / "cm.png")
    assert (tmp_path / "cm.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def mosd_manifest(tmp_path, shared_data) -> str:
    lines = ['object_labels = "mosd"']
    for scenes, cls in [(BOX_SCENES, "box"), (CYLINDER_SCENES, "cylinder")]:
        for s in scenes:
            lines += ["[[scene]]", f'file = "{shared_data(f"mosd/learn{s}.pcd")}"', f'class = "{cls}"']
    path = tmp_path / "mosd.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@pytest.mark.shared_data
@pytest.mark.slow
def test_mosd_boxes_against_cylinders_leave_one_scene_out(tmp_path, shared_data):
    manifest = mosd_manifest(tmp_path, shared_data)
    results = {}
    for name, features in [("with colour", "xyz,rgb,normals"), ("without colour", "xyz,normals")]:
        config = DescriptorConfig(features=features, normals=NormalParams(method="hybrid", radius_m=0.03, k=30))
        table = load_dataset(manifest, config)
        assert table.class_counts() == {"box": 6, "cylinder": 15}  # ground-truth objects of these scenes
        report = cross_validate(table, "group")  # nested grid search inside each training part
        results[name] = report
        print(f"\nmOSD box vs cylinder, leave-one-scene-out ({name}): accuracy {report['accuracy']:.3f}, "
              f"balanced {report['balanced_accuracy']:.3f}, majority baseline {report['majority_baseline']:.3f}, "
              f"{report['n_folds']} scenes")
    for report in results.values():
        assert report["n_folds"] == 7
        assert report["accuracy"] > report["majority_baseline"] + 0.1
        assert report["balanced_accuracy"] > 0.75  # chance is 0.5


def repeated_objects_table(seed: int = 0) -> DescriptorTable:
    """Six physical objects (random centres, class by parity), each seen in four of eight
    scenes: leave-one-scene-out still sees every object in training, leaving one object out
    does not (and then there is no signal: the classes do not differ between objects)."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 1, (6, 6))
    vecs, classes, scenes, physical = [], [], [], []
    for s in range(8):
        for obj in rng.choice(6, size=3, replace=False):
            vecs.append(centres[obj] + rng.normal(0, 0.02, 6))
            classes.append("even" if obj % 2 == 0 else "odd")
            scenes.append(f"scene{s}")
            physical.append(f"object{obj}")
    n = len(vecs)
    return DescriptorTable(np.asarray(vecs), np.asarray(classes), np.asarray(scenes),
                           np.array([f"seg{i}" for i in range(n)]), np.array(["mem"] * n), np.asarray(physical))


def test_object_protocol_exposes_what_leave_one_scene_out_hides():
    table = repeated_objects_table()
    scenes = cross_validate(table, "group", C=100.0, gamma=1.0)
    objects = cross_validate(table, "object", C=100.0, gamma=1.0)
    assert scenes["accuracy"] > 0.95  # every test object was seen in another scene
    assert objects["accuracy"] < 0.75
    assert objects["protocol"] == "leave-one-object-out" and objects["n_folds"] == 6
    assert all(len(f["test_units"]) == 1 for f in objects["folds"])
    # each physical object is held out once, with every one of its segments
    held_out = [f["test_units"][0] for f in objects["folds"]]
    assert sorted(held_out) == sorted(set(table.physical.tolist()))
    for fold in objects["folds"]:
        assert fold["test_size"] == int(np.sum(table.physical == fold["test_units"][0]))
    # intervals over units and calibration of the held-out probabilities are reported
    iv = objects["intervals"]
    assert iv["n_units"] == 6 and iv["accuracy_wilson_95"][0] <= objects["accuracy"] <= iv["accuracy_wilson_95"][1]
    assert objects["calibration"]["n"] == len(table)
    assert all("probabilities" in p for p in objects["predictions"])
    # an unnamed object cannot be split by object
    unnamed = DescriptorTable(table.vectors, table.classes, table.groups, table.instances, table.sources)
    with pytest.raises(ValueError, match="physical"):
        cross_validate(unnamed, "object")


def test_manifest_physical_names_reach_the_table(tmp_path):
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.io.pcd import write_pcd

    rng = np.random.default_rng(0)
    pts = np.r_[rng.normal([0, 0, 1], 0.02, (100, 3)), rng.normal([0.3, 0, 1], 0.02, (100, 3))]
    labels = np.r_[np.full(100, 10), np.full(100, 20)].astype(np.uint32)
    write_pcd(tmp_path / "s.pcd", PointCloud(pts.astype(np.float32), colors=np.zeros((200, 3), np.uint8),
                                             fields={"label": labels}))
    (tmp_path / "m.toml").write_text('[[scene]]\nfile = "s.pcd"\nclass = "box"\nphysical = { "2" = "red box" }\n')
    table = load_dataset(tmp_path / "m.toml", DescriptorConfig(features="xyz"))
    assert table.physical.tolist() == ["", "red box"]


def test_extra_training_never_brings_a_tested_object_back():
    """Exact copies of every segment as extra training data: under the object protocol a
    fold must drop the copies of the object it tests (else it would score ~1 by memory)."""
    table = repeated_objects_table()
    copies = DescriptorTable(table.vectors.copy(), table.classes, table.groups,
                             np.array([f"{i}~0" for i in table.instances]), table.sources, table.physical)
    plain = cross_validate(table, "object", C=100.0, gamma=1.0, probability=False)
    extra = cross_validate(table, "object", C=100.0, gamma=1.0, probability=False, extra_training=copies)
    assert extra["accuracy"] == pytest.approx(plain["accuracy"])  # duplicates of training rows change nothing
    for fold in extra["folds"]:
        tested = fold["test_units"][0]
        assert fold["extra_training_rows"] == int(np.sum(copies.physical != tested))
    # k-fold: a copy follows its source segment (instance before '~')
    kfold = cross_validate(table, "kfold", C=100.0, gamma=1.0, probability=False, extra_training=copies)
    assert all(f["extra_training_rows"] == len(table) - f["test_size"] for f in kfold["folds"])
