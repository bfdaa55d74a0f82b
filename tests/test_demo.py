"""The demo experiment end to end on a short run: files, consistent numbers, real recognition."""

from __future__ import annotations

import csv
import json

from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.demo import DemoSettings, run_demo


def test_short_demo_runs_end_to_end_and_recognises_objects(tmp_path):
    out = tmp_path / "demo"
    summary = run_demo(out, DemoSettings(seed=1, steps=6))
    for name in ("model.npz", "per_frame.csv", "summary.json", "run/poses.csv", "train/instances.csv"):
        assert (out / name).is_file(), name
    assert len(summary["figures"]) >= 3  # Fig. 5, first and best class views, recognition plot
    for fig in summary["figures"]:
        assert open(fig, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    with open(out / "per_frame.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    with open(out / "run" / "poses.csv", newline="") as handle:
        rows0 = next(csv.DictReader(handle))  # the run's start pose
    assert len(rows) == summary["frames"] == 6
    n = summary["objects_total"]
    assert n == 6
    for row in rows:
        assert int(row["segments_correct"]) <= int(row["segments"])
        assert 0 <= int(row["objects_fused"]) <= n
        assert int(row["objects_named"]) <= min(int(row["objects_visible"]), n)
    assert summary["objects_named_from_first_view"] == int(rows[0]["objects_named"])
    # the running fusion, after the last frame, is the summary's fused verdict
    assert int(rows[-1]["objects_fused"]) == summary["objects_named_after_fusing_the_circle"]
    assert 0 <= summary["objects_named_after_fusing_the_circle"] <= n
    # the control: as many frames, all from the start pose of the run, of the same objects
    control = summary["static_control"]
    assert control["frames"] == summary["frames"]
    assert 0 <= control["objects_named_after_fusing_all_frames"] <= n
    with open(out / "static" / "poses.csv", newline="") as handle:
        static_rows = list(csv.DictReader(handle))
    assert len(static_rows) == summary["frames"]
    assert {(r["x_m"], r["y_m"], r["yaw_rad"]) for r in static_rows} == {(rows0["x_m"], rows0["y_m"], rows0["yaw_rad"])}
    # an object is segmented in a frame at most once however many pieces it falls into, and
    # only in frames where the simulator's ground truth has points of it
    with open(out / "run" / "ground_truth.csv", newline="") as handle:
        truth = list(csv.DictReader(handle))
    for obj in summary["objects"]:
        in_view = sum(int(r["instance_id"]) == obj["instance_id"] and int(r["valid_points"]) > 0 for r in truth)
        assert obj["views_named_correctly"] <= obj["views_segmented"] <= in_view
    # six classes: chance is 1/6 of segments; the trained model must do far better
    assert summary["segment_accuracy_over_run"] > 0.5
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["objects_named_after_fusing_the_circle"] == summary["objects_named_after_fusing_the_circle"]


def test_frames_that_do_not_pair_with_poses_are_an_input_error(tmp_path):
    import pytest

    from occlusion_cli.demo import _paired
    from occlusion_cli.errors import InputError

    rows = [{"frame": "a"}, {"frame": "b"}]
    assert [r["frame"] for r, _ in _paired(rows, ["A", "B"], tmp_path)] == ["a", "b"]
    for clouds, what in ((["A"], "fewer frames"), (["A", "B", "C"], "more frames")):
        with pytest.raises(InputError, match=what):
            list(_paired(rows, clouds, tmp_path))


def test_demo_refuses_a_non_empty_folder_without_overwrite(tmp_path):
    (tmp_path / "keep.txt").write_text("precious")
    result = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "--overwrite" in result.output
    assert (tmp_path / "keep.txt").read_text() == "precious"


def test_a_missing_recipe_fails_before_anything_is_written(tmp_path):
    import shutil

    import pytest

    from occlusion_cli.errors import InputError

    recipes = tmp_path / "recipes"
    recipes.mkdir()
    shutil.copy(DemoSettings().recipes_dir / "paper6_train.toml", recipes)  # no paper6.toml
    out = tmp_path / "out"
    with pytest.raises(InputError, match="paper6.toml"):
        run_demo(out, DemoSettings(recipes_dir=recipes, steps=2))
    assert not out.exists() or not any(out.iterdir())
