"""An interrupted run can be finished (issue 14): SIGINT during `segment` leaves complete
outputs and a stdout that is one whole JSON document or nothing; `--resume` keeps the outputs
whose settings and input are identical and does the rest; outputs of other settings are not
replaced without --overwrite. Real processes and real signals; the truth is a fresh,
uninterrupted run of the same command.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.batch import synthetic
from occlusion_cli.io.pcd import write_pcd

FLAGS = ["--min-range", "0.5", "--max-range", "3.0"]


def _frames(folder: Path, n: int) -> list[Path]:
    rng = np.random.default_rng(7)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        cloud = synthetic.render_frame(synthetic.random_scene(rng, n_objects=3), rng)
        paths.append(folder / f"f{k:02d}.pcd")
        write_pcd(paths[-1], cloud.replace(fields={}))
    return paths


def _occlude(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "occlusion_cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def _done(args: list[str]) -> tuple[int, str, str]:
    proc = _occlude(*args)
    out, err = proc.communicate(timeout=300)
    return proc.returncode, out, err


def _clusters(entry: dict) -> list:
    return [(c["point_count"], [round(v, 9) for v in c["centroid_m"]]) for c in entry["clusters"]]


@pytest.mark.slow
def test_sigint_then_resume_finishes_the_work(tmp_path):
    frames = _frames(tmp_path / "frames", 10)
    out = tmp_path / "out"
    args = ["segment", *map(str, frames), "--out", str(out), *FLAGS]
    proc = _occlude(*args)
    deadline = time.monotonic() + 120
    while not list(out.glob("*.clusters.pcd")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert "Traceback" not in stderr
    if stdout.strip():  # it finished before the signal: then the document is whole
        json.loads(stdout)
    else:
        assert proc.returncode in (130, -signal.SIGINT), stderr  # 130, or killed by the signal itself
    first = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in out.glob("*.clusters.pcd")}
    assert first and not list(out.glob(".*tmp"))  # complete outputs only, no temporary files

    code, _, err = _done(args)  # a plain rerun refuses the outputs, and says how to go on
    if len(first) < len(frames):
        assert code == 2 and "--resume" in err

    code, stdout, err = _done([*args, "--resume"])
    assert code == 0, err
    report = json.loads(stdout)
    assert [Path(e["path"]).name for e in report["files"]] == [p.name for p in frames]
    for name, (mtime, data) in first.items():  # kept, not rewritten
        assert (out / name).stat().st_mtime_ns == mtime and (out / name).read_bytes() == data
    resumed = {Path(e["output"]).name for e in report["files"] if e.get("resumed")}
    assert resumed == set(first)

    fresh = tmp_path / "fresh"
    code, stdout, _ = _done(["segment", *map(str, frames), "--out", str(fresh), *FLAGS])
    truth = json.loads(stdout)
    assert [_clusters(e) for e in report["files"]] == [_clusters(e) for e in truth["files"]]


def test_resume_refuses_outputs_of_other_settings_or_inputs(tmp_path):
    from click.testing import CliRunner

    from occlusion_cli.cli.main import cli

    frames = _frames(tmp_path / "frames", 2)
    out = tmp_path / "out"

    def run(*extra: str):
        return CliRunner().invoke(cli, ["segment", *map(str, frames), "--out", str(out), *FLAGS, *extra])

    assert run().exit_code == 0
    again = run("--resume")
    assert again.exit_code == 0 and all(e.get("resumed") for e in json.loads(again.stdout)["files"])
    other = run("--resume", "--tolerance", "0.03")
    assert other.exit_code == 2 and "other settings" in other.stderr
    # an input that changed since: the same refusal, by content
    write_pcd(frames[0], synthetic.render_frame(synthetic.random_scene(np.random.default_rng(99)), np.random.default_rng(9)))
    changed = run("--resume")
    assert changed.exit_code == 2 and "other settings or from another input" in changed.stderr
    redo = run("--resume", "--overwrite")
    files = json.loads(redo.stdout)["files"]
    assert redo.exit_code == 0 and [bool(e.get("resumed")) for e in files] == [False, True]


def test_classify_resume_rewrites_the_mcap_with_every_frame(tmp_path):
    from click.testing import CliRunner
    from mcap.reader import make_reader

    from occlusion_cli.cli.main import cli

    model = tmp_path / "model.npz"
    synthetic.train_synthetic_model(model, seed=0, n_scenes=2)
    frames = _frames(tmp_path / "frames", 3)
    out, results = tmp_path / "out", tmp_path / "r.mcap"
    args = ["classify", str(model), *map(str, frames), "--out", str(out), "--mcap", str(results), *FLAGS]
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0, first.output
    (out / "f01.classified.pcd").unlink()  # as if interrupted after two frames
    results.unlink()
    again = CliRunner().invoke(cli, [*args, "--resume"])
    assert again.exit_code == 0, again.output
    a, b = json.loads(first.stdout)["frames"], json.loads(again.stdout)["frames"]
    assert [bool(f.get("resumed")) for f in b] == [True, False, True]
    assert [[s["class"] for s in f["segments"]] for f in a] == [[s["class"] for s in f["segments"]] for f in b]
    with open(results, "rb") as fh:
        counts: dict[str, int] = {}
        for _, channel, _ in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts == {"/occlude/segments": 3, "/occlude/classes": 3, "/occlude/scene": 3}


def test_stdout_is_whole_or_empty_under_repeated_interrupts(tmp_path):
    """Interrupts at spread-out moments of a short run: every time, stdout parses or is empty."""
    frames = _frames(tmp_path / "frames", 3)
    for k, delay in enumerate((0.5, 1.5, 3.0)):
        out = tmp_path / f"out{k}"
        proc = _occlude("segment", *map(str, frames), "--out", str(out), *FLAGS,
                        env={**os.environ, "PYTHONUNBUFFERED": "1"})
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
        assert "Traceback" not in stderr
        if stdout:
            assert len(json.loads(stdout)["files"]) == 3
        else:
            assert proc.returncode in (130, -signal.SIGINT), stderr
