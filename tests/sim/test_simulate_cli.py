"""`occlude simulate` through the real click group."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from click.testing import CliRunner

from occlusion_cli.cli.main import cli

RECIPE = """
[dataset]
name = "cli_tiny"
kind = "run"
description = "two objects"
[objects]
classes = ["coffee_can", "ball"]
[sensor]
width = 80
height = 60
[run]
steps = 3
"""


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_simulate_writes_a_run_and_reports_json(tmp_path):
    recipe = tmp_path / "tiny.toml"
    recipe.write_text(RECIPE)
    runner = CliRunner()
    out = tmp_path / "run"
    result = runner.invoke(cli, ["simulate", "--recipe", str(recipe), "--seed", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["frames"] == 3 and summary["dataset"] == "cli_tiny" and summary["seed"] == 2
    assert sorted(p.name for p in out.glob("*.pcd")) == ["frame_000000.pcd", "frame_000001.pcd", "frame_000002.pcd"]
    first = _digest(out)
    # not overwritten without --overwrite (usage error, exit 2)
    again = runner.invoke(cli, ["simulate", "--recipe", str(recipe), "--seed", "2", "--out", str(out)])
    assert again.exit_code == 2 and "--overwrite" in again.output
    # with --overwrite and fewer frames: same seed, same bytes, and no stale frame left
    again = runner.invoke(cli, ["simulate", "--recipe", str(recipe), "--seed", "2", "--out", str(out),
                                "--overwrite", "--steps", "2"])
    assert again.exit_code == 0, again.output
    second = _digest(out)
    assert "frame_000002.pcd" not in second
    assert second["frame_000001.pcd"] == first["frame_000001.pcd"]
    other = tmp_path / "other"
    third = runner.invoke(cli, ["simulate", "--recipe", str(recipe), "--seed", "3", "--out", str(other)])
    assert third.exit_code == 0, third.output
    assert _digest(other)["instances.csv"] != first["instances.csv"]


def test_simulate_bad_recipe_is_one_clean_line(tmp_path):
    recipe = tmp_path / "bad.toml"
    recipe.write_text('[dataset]\nname = "x"\nkind = "run"\n[objects]\nclasses = ["teapot"]\n')
    result = CliRunner().invoke(cli, ["simulate", "--recipe", str(recipe), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1
    assert "teapot" in result.output and "Traceback" not in result.output
    # a value of the wrong type is a clean line naming the recipe and the key, not a traceback
    recipe.write_text(RECIPE.replace("steps = 3", 'steps = "three"'))
    result = CliRunner().invoke(cli, ["simulate", "--recipe", str(recipe), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "bad.toml" in result.output and "[run] steps must be a whole number" in result.output
