"""The occlusion study on a recording whose truth is known by construction: a can standing
alone, a wide box split in the image by a post in front of it, and two blocks touching (which
2 cm segmentation merges). Frames are rendered by the simulator from a fixed path."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.motion.frames import CameraMount
from occlusion_cli.sim.objects import (
    ObjectInstance,
    ObjectMesh,
    Texture,
    box,
    class_names,
    make_object,
)
from occlusion_cli.sim.run import ViewSampling, render_training_views, simulate_run, write_run
from occlusion_cli.sim.scene import PlacedObject, Scene, yaw_pose
from occlusion_cli.sim.sensor import XtionSensor
from occlusion_cli.study.recording import study_recording
from occlusion_cli.study.report import StudyPair, pair_numbers, table_rows
from occlusion_cli.study.truth import load_ground_truth

SENSOR = XtionSensor(width=160, height=120)
NAMES = class_names()
BOX = NAMES.index("cereal_box") + 1
CAN = NAMES.index("coffee_can") + 1


def _block(name: str, lo, hi) -> ObjectInstance:
    v, t = box(lo, hi)
    return ObjectInstance(name, "cereal_box", ObjectMesh(v, t, np.zeros(len(t), np.int32), (Texture((120, 90, 60)),)))


def _scene() -> Scene:
    can = make_object("coffee_can", np.random.default_rng(3), "can")
    return Scene([
        PlacedObject(1, BOX, _block("wide box", (-0.25, -0.03, 0.0), (0.25, 0.03, 0.2)), yaw_pose(0.0, 0.0, 0.0)),
        PlacedObject(2, BOX, _block("post", (-0.03, -0.03, 0.0), (0.03, 0.03, 0.5)), yaw_pose(0.0, -0.35, 0.0)),
        PlacedObject(3, CAN, can, yaw_pose(0.55, -0.1, 0.0)),
        PlacedObject(4, BOX, _block("block a", (-0.05, -0.05, 0.0), (0.05, 0.05, 0.15)), yaw_pose(-0.6, -0.2, 0.0)),
        PlacedObject(5, BOX, _block("block b", (-0.05, -0.05, 0.0), (0.05, 0.05, 0.15)), yaw_pose(-0.4995, -0.2, 0.0)),
    ], NAMES)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The recording (4 frames from one pose) and a can-vs-box model trained on other instances."""
    from occlusion_cli.features.covariance import DescriptorConfig, describe
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import load_model, save_model, training_set_sha256

    root = tmp_path_factory.mktemp("study")
    mount = CameraMount(yaw_rad=0.0)  # looking along the robot's x axis: robot yaw pi/2 looks at +y
    path = np.array([[0.0, -1.6, np.pi / 2]] * 4)
    write_run(simulate_run(_scene(), SENSOR, path[0], seed=2, mount=mount, path=path), root / "run")
    config = DescriptorConfig(features=("x", "y", "z", "nx", "ny", "nz"))
    vectors, names = [], []
    for i, cls in enumerate(["coffee_can", "cereal_box"] * 3):
        obj = make_object(cls, np.random.default_rng(100 + i), f"{cls}_{i}")
        for seg in render_training_views(obj, NAMES, SENSOR, ViewSampling(n_views=6), seed=i, stream=1):
            labels = np.where(seg.finite_mask(), 0, -1)
            _, vec = describe(seg, labels, config, normal_support=labels >= 0)
            vectors.append(vec)
            names.append(cls)
    X, y = np.vstack(vectors), np.array(names)
    save_model(root / "model.npz", LogEuclideanSVC(C=10.0, probability=True).fit(X, y), config,
               training_set_sha256(X, y))
    return root / "run", load_model(root / "model.npz"), root / "model.npz"


def test_each_object_is_found_alone_split_or_merged_as_built(recording):
    run, model, _ = recording
    study = study_recording(run, model, load_ground_truth(run))
    assert study.frames == 4
    status = {}
    for r in study.object_frames:
        status.setdefault(r.instance, set()).add(r.status)
    assert status == {1: {"split"}, 2: {"alone"}, 3: {"alone"}, 4: {"merged"}, 5: {"merged"}}
    with open(run / "ground_truth.csv", newline="") as handle:
        truth = {(int(r["frame"]), int(r["instance_id"])): float(r["visible_fraction"]) for r in csv.DictReader(handle)}
    for r in study.object_frames:
        assert r.visible_fraction == truth[(r.frame, r.instance)]
    can = [r for r in study.object_frames if r.instance == 3]
    assert all(r.visible_fraction == pytest.approx(1.0) and r.completeness > 0.9 for r in can)
    # the can is seen whole and named, in every frame and by fusion; the merged blocks are never
    # named in a view (no segment is mostly one of them), and at most one of them has a track
    assert all(r.named for r in can)
    assert not any(r.named for r in study.object_frames if r.instance in (4, 5))
    final = study.snapshots[-1].per_object
    assert final[3][0] == "coffee_can" and final[3][1] == 4
    assert sum(final[i][0] is not None for i in (4, 5)) <= 1
    assert study.swept_deg[-1] == 0.0  # it never moved


def test_the_table_counts_what_the_rows_say(recording):
    run, model, _ = recording
    moving = study_recording(run, model, load_ground_truth(run))
    numbers = pair_numbers(StudyPair("r", moving, moving))
    assert numbers["full_circle"] is False and numbers["frames_half"] is None
    assert numbers["frames_full"] == 4  # no circle: every frame counts
    assert numbers["single_view"] == (sum(r.named for r in moving.object_frames), len(moving.object_frames))
    assert numbers["fused_circle"] == (moving.snapshots[-1].named, 5)
    assert numbers["still_fused"] == numbers["fused_circle"]
    columns, rows = table_rows([numbers])
    assert rows[-1][0] == "total" and len(rows[-1]) == len(columns)


def test_without_ground_truth_csv_the_visible_fraction_is_estimated_from_the_labels(recording, tmp_path):
    import shutil

    run, model, _ = recording
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    (copy / "ground_truth.csv").unlink()
    study = study_recording(copy, model, load_ground_truth(copy))
    by_object: dict[int, list[float]] = {}
    for r in study.object_frames:
        by_object.setdefault(r.instance, []).append(r.visible_fraction)
    for values in by_object.values():  # the object's best frame is 1 by definition, the rest close to it
        assert max(values) == pytest.approx(1.0) and min(values) > 0.8


def test_occlude_study_on_recordings_writes_the_table_and_files(recording, tmp_path):
    run, _, model_file = recording
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["study", str(run), "--static", str(run), "--model", str(model_file),
                                      "--out", str(out), "--no-figures"])
    assert result.exit_code == 0, result.output
    assert "fused: one circle" in result.output and "total" in result.output
    summary = json.loads((out / "study.json").read_text())
    assert summary["totals"]["objects"] == 5 and summary["totals"]["still_fused"]["total"] == 5
    with open(out / "object_frames.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * 4 * 5 and {r["run"] for r in rows} == {"circling", "standing_still"}


@pytest.mark.parametrize("args, message", [
    ([], "give labeled recordings"),
    (["--simulate", "datasets/paper6.toml", "{run}"], "not both"),
    (["--simulate", "datasets/paper6.toml", "--seeds", "999-1001"], "--held-out"),
    (["{run}", "--law", "k_v=1"], "--simulate"),
    (["{run}", "--static", "{run}", "--static", "{run}"], "one per RUN"),
    (["--simulate", "datasets/paper6.toml", "--what-if", "k_q=1"], "k_q"),
    (["--simulate", "datasets/paper6.toml", "--seeds", "5-2"], "--seeds"),
])
def test_study_usage_mistakes_are_usage_errors(recording, tmp_path, args, message):
    from occlusion_cli.demo import DEFAULT_RECIPES

    run, _, model_file = recording
    args = [a.replace("{run}", str(run)).replace("datasets/", f"{DEFAULT_RECIPES}/") for a in args]
    result = CliRunner().invoke(cli, ["study", *args, "--model", str(model_file), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert message in result.output


def test_a_recording_without_instance_classes_names_itself(recording, tmp_path):
    import shutil

    run, _, model_file = recording
    copy = tmp_path / "bare"
    shutil.copytree(run, copy)
    (copy / "instances.csv").unlink()
    result = CliRunner().invoke(cli, ["study", str(copy), "--model", str(model_file), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1
    assert str(copy) in result.output and "--instances" in result.output


def test_what_if_settings_parse_and_refuse_unknown_names():
    from occlusion_cli.errors import ConfigError
    from occlusion_cli.study.whatif import parse_settings

    assert parse_settings("k_v=0.25; k_w=2,d0_m=1.3 ;v_max_mps=none") == [
        {"k_v": 0.25}, {"k_w": 2.0, "d0_m": 1.3}, {"v_max_mps": None}]
    for bad in ("mode=literal", "k_v", "k_v=fast", "k_v=-1"):
        with pytest.raises(ConfigError):
            parse_settings(bad)
