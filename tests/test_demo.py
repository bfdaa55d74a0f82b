"""The demo experiment end to end on a short run: files, consistent numbers, real recognition."""

from __future__ import annotations

import csv
import json

import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.demo import DemoSettings, run_demo


@pytest.mark.slow
def test_short_demo_runs_end_to_end_and_recognises_objects(tmp_path):
    out = tmp_path / "demo"
    summary = run_demo(out, DemoSettings(seed=1, steps=8))
    for name in ("model.npz", "per_frame.csv", "object_frames.csv", "summary.json", "run/poses.csv",
                 "train/instances.csv", "static/poses.csv"):
        assert (out / name).is_file(), name
    assert len(summary["figures"]) >= 5  # the study's three, the class views, Fig. 5
    for fig in summary["figures"]:
        assert open(fig, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    study = summary["study"]
    n = summary["objects_total"]
    assert n == 6 and study["objects"] == n
    # 8 frames sweep far less than a circle: the numbers are over all of them
    assert study["full_circle"] is False and study["frames_full"] == 8
    with open(out / "per_frame.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 8
    for row in rows:
        assert 0 <= int(row["objects_named"]) <= int(row["objects_in_view"]) <= n
        assert 0 <= int(row["objects_fused"]) <= n and 0 <= int(row["still_objects_fused"]) <= n
    assert int(rows[-1]["objects_fused"]) == study["fused_circle"][0]
    # the control stood at the run's start pose for as many frames, seeing the same objects
    with open(out / "run" / "poses.csv", newline="") as handle:
        start = next(csv.DictReader(handle))
    with open(out / "static" / "poses.csv", newline="") as handle:
        still = list(csv.DictReader(handle))
    assert len(still) == study["still_frames"] == 8
    assert {(r["x_m"], r["y_m"], r["yaw_rad"]) for r in still} == {(start["x_m"], start["y_m"], start["yaw_rad"])}
    assert (out / "static" / "instances.csv").read_text() == (out / "run" / "instances.csv").read_text()
    # the robot steered by its segmentation, not by the labels
    assert json.loads((out / "run" / "run.json").read_text())["perception"]["method"] == "segmentation"
    # single-view counts agree with the per-object table; a named object-view is one in view
    named, in_view = study["single_view"]
    assert named == sum(o["views_named_correctly"] for o in summary["objects"])
    assert in_view == sum(o["views_in_view"] for o in summary["objects"])
    # six classes: chance is 1/6; the trained model must do far better on the segments it names
    correct, owned = study["segments"]
    assert owned > 0 and correct / owned > 0.5
    assert sum(o["fused_correct"] for o in summary["objects"]) == study["fused_circle"][0]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["study"]["fused_circle"] == list(study["fused_circle"])


def test_demo_refuses_a_non_empty_folder_without_overwrite(tmp_path):
    (tmp_path / "keep.txt").write_text("precious")
    result = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "--overwrite" in result.output
    assert (tmp_path / "keep.txt").read_text() == "precious"


def test_a_missing_recipe_fails_before_anything_is_written(tmp_path):
    import shutil

    from occlusion_cli.errors import InputError

    recipes = tmp_path / "recipes"
    recipes.mkdir()
    shutil.copy(DemoSettings().recipes_dir / "paper6_train.toml", recipes)  # no paper6.toml
    out = tmp_path / "out"
    with pytest.raises(InputError, match="paper6.toml"):
        run_demo(out, DemoSettings(recipes_dir=recipes, steps=2))
    assert not out.exists() or not any(out.iterdir())
