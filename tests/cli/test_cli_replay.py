"""`occlude replay-trajectory` through the real click group."""

from __future__ import annotations

import csv
import json

import numpy as np
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.motion.law import AimingParams
from occlusion_cli.motion.replay import write_simulation_run
from occlusion_cli.motion.simulate import simulate
from occlusion_cli.motion.visibility import FieldOfView


def make_run(path):
    rng = np.random.default_rng(1)
    obj = np.c_[rng.uniform(-0.2, 0.2, (80, 2)) + [2.0, -1.0], rng.uniform(0.05, 0.3, 80)]
    sim = simulate(obj, (2.0, -3.2, 0.0), AimingParams(), n_steps=60, fov=FieldOfView())
    write_simulation_run(sim, path)
    return sim


def test_replay_what_if_table_and_figures(tmp_path):
    sim = make_run(tmp_path / "run")
    runner = CliRunner()
    args = ["replay-trajectory", str(tmp_path / "run"), "--k-v", "0.8", "--table", str(tmp_path / "t.csv"),
            "--figures", str(tmp_path / "fig"), "--frames", "0,30"]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["frames"] == 60 and out["commands"]["compared_frames"] == 60
    assert out["commands"]["v_max_abs_mps"] < 1e-9
    assert out["what_if"]["params"]["k_v"] == 0.8 and out["recorded"]["steps"] == 60
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    assert len(rows) == 60
    assert float(rows[5]["v_logged"]) == sim.records[5].v
    assert rows[5]["whatif_x"] != ""
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == ["frame_000000.png", "frame_000030.png", "trajectories.png"]
    # No silent overwrite.
    again = runner.invoke(cli, args)
    assert again.exit_code == 2 and "--overwrite" in again.output


def test_bad_inputs_are_one_line_errors(tmp_path):
    runner = CliRunner()
    (tmp_path / "empty").mkdir()
    result = runner.invoke(cli, ["replay-trajectory", str(tmp_path / "empty")])
    assert result.exit_code == 1 and "no such poses file" in result.output
    make_run(tmp_path / "run")
    bad = runner.invoke(cli, ["replay-trajectory", str(tmp_path / "run"), "--frames", "0,999", "--figures", str(tmp_path / "f")])
    assert bad.exit_code == 2 and "out of range" in bad.output
    neg = runner.invoke(cli, ["replay-trajectory", str(tmp_path / "run"), "--r0", "-1"])
    assert neg.exit_code == 2
