"""`occlude replay-trajectory` through the real click group."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.motion.law import AimingParams
from occlusion_cli.motion.recording import write_simulation_run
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
    # The geometry columns agree with each other: d = |CR|, A on the circle of radius r about C.
    for row in rows:
        if row["status"] != "ok":
            continue
        f = {k: float(row[k]) for k in ("x", "y", "centroid_x", "centroid_y", "aim_x", "aim_y", "r_m", "d_cr_m")}
        assert f["d_cr_m"] == pytest.approx(np.hypot(f["centroid_x"] - f["x"], f["centroid_y"] - f["y"]), abs=1e-9)
        assert np.hypot(f["aim_x"] - f["centroid_x"], f["aim_y"] - f["centroid_y"]) == pytest.approx(f["r_m"], abs=1e-9)
        assert int(row["inside"]) == int(f["d_cr_m"] <= f["r_m"])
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
    assert not (tmp_path / "f").exists()  # a refused request leaves no empty figures folder
    neg = runner.invoke(cli, ["replay-trajectory", str(tmp_path / "run"), "--r0", "-1"])
    assert neg.exit_code == 2


def test_replay_mcap_recording_like_its_folder(tmp_path):
    from occlusion_cli.motion.frames import CameraMount
    from occlusion_cli.sim.objects import class_names, make_object
    from occlusion_cli.sim.record import write_run_mcap
    from occlusion_cli.sim.run import simulate_run, start_pose_facing, write_run
    from occlusion_cli.sim.scene import Scene, place_cluster
    from occlusion_cli.sim.sensor import XtionSensor

    rng = np.random.default_rng(2)
    objs = [make_object(c, rng, c) for c in ("coffee_can", "ball")]
    scene = Scene(place_cluster(objs, rng, class_names(), spacing_m=0.05), class_names())
    res = simulate_run(scene, XtionSensor(width=160, height=120), start_pose_facing(scene, 1.8, -90, CameraMount()),
                       seed=2, n_steps=15, params=AimingParams(k_w=0.8))
    write_run(res, tmp_path / "run")
    write_run_mcap(res, tmp_path / "alone.mcap")  # no run.json beside it: settings from its metadata
    shutil.copy(tmp_path / "alone.mcap", tmp_path / "run" / "run.mcap")  # as `simulate --mcap` lays it out
    runner = CliRunner()
    outs = {}
    for name, path in (("folder", tmp_path / "run"), ("mcap", tmp_path / "run" / "run.mcap")):
        result = runner.invoke(cli, ["replay-trajectory", str(path), "--k-v", "0.8", "--table", str(tmp_path / f"{name}.csv")])
        assert result.exit_code == 0, result.output
        outs[name] = json.loads(result.stdout)
    mcap = outs["mcap"]
    assert mcap["mcap"]["topic"] == "/camera/depth/points" and mcap["mcap"]["world_frame"] == "odom"
    assert mcap["params"]["k_w"] == 0.8  # from run.json beside run.mcap
    assert mcap["commands"]["compared_frames"] == 15 and mcap["commands"]["omega_max_abs_rps"] < 1e-12
    assert mcap["what_if"]["params"]["k_v"] == 0.8
    assert mcap["what_if"]["steps"] == outs["folder"]["what_if"]["steps"] == 15
    rows = {n: list(csv.DictReader((tmp_path / f"{n}.csv").open())) for n in outs}
    for a, b in zip(rows["mcap"], rows["folder"], strict=True):
        for col in ("v", "omega", "v_logged", "whatif_x", "whatif_y"):
            assert float(a[col]) == pytest.approx(float(b[col]), abs=1e-9)
    # Without the run.json the recording's own metadata gives the gains and the mount.
    alone = json.loads(runner.invoke(cli, ["replay-trajectory", str(tmp_path / "alone.mcap")]).stdout)
    assert alone["mount_source"] == "settings" and alone["params"]["k_w"] == 0.8
    assert alone["commands"]["omega_max_abs_rps"] < 1e-12
    # Bad input: one clean line.
    bad = runner.invoke(cli, ["replay-trajectory", str(tmp_path / "alone.mcap"), "--topic", "/nope"])
    assert bad.exit_code == 1 and "no topic /nope" in bad.output and "Traceback" not in bad.output
    assert len(bad.output.strip().splitlines()) == 1
    wrong = runner.invoke(cli, ["replay-trajectory", str(tmp_path / "alone.mcap"), "--base-frame", "robot"])
    assert wrong.exit_code == 1 and "no frame 'robot'" in wrong.output


def test_replay_table_as_parquet_holds_the_csv_values(tmp_path):
    import pyarrow.parquet as pq

    sim = make_run(tmp_path / "run")
    runner = CliRunner()
    for name in ("t.csv", "t.parquet"):
        result = runner.invoke(cli, ["replay-trajectory", str(tmp_path / "run"), "--table", str(tmp_path / name)])
        assert result.exit_code == 0, result.output
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    table = pq.read_table(tmp_path / "t.parquet").to_pylist()
    assert len(table) == len(rows) == 60 and list(table[0]) == list(rows[0])
    assert [r["v_logged"] for r in table] == [rec.v for rec in sim.records]  # bit for bit
    for row, rec in zip(rows, table, strict=True):
        for key, text in row.items():
            if text == "":  # not defined in CSV is a null in Parquet, never a NaN
                assert rec[key] is None or rec[key] == "", key
            elif isinstance(rec[key], float):
                assert rec[key] == float(text), key
