"""`occlude batch`: killed with a real signal and resumed, JSON summary and exit codes, the
annotated MCAP, and the Dask local-cluster switch."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from occlusion_cli.batch import synthetic
from occlusion_cli.cli.main import cli

SEGMENT_FLAGS = ["--min-range", "0.5", "--max-range", "3.0"]


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("model") / "model.npz"
    synthetic.train_synthetic_model(path, seed=0, n_scenes=6)
    return path


def _recordings(root: Path, n: int, frames: int, seed: int = 0) -> list[Path]:
    rng = np.random.default_rng(seed)
    return [
        synthetic.write_pcd_recording(root / f"run{i}", synthetic.random_scene(rng), frames, seed=i)
        for i in range(n)
    ]


def _catalog_rows(out: Path) -> list[dict]:
    try:
        return pq.read_table(out / "catalog.parquet").to_pylist()
    except (FileNotFoundError, OSError):
        return []


def _leftovers(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if ".tmp" in p.name or ".old-" in p.name]


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killed_batch_resumes_and_processes_every_recording_exactly_once(tmp_path, model, signum):
    folders = _recordings(tmp_path / "runs", n=3, frames=1)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "occlusion_cli", "batch", *map(os.fspath, folders), "--model", os.fspath(model),
           "--out", os.fspath(out), "--workers", "1", "--no-progress", *SEGMENT_FLAGS]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not _catalog_rows(out):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no recording finished in time"
        time.sleep(0.02)
    proc.send_signal(signum)
    proc.communicate(timeout=60)
    if signum == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM  # stopped cleanly: workers stopped, temp files removed
        assert _leftovers(out) == []
    else:
        assert proc.returncode == -signal.SIGKILL
    before = {r["input_path"]: r for r in _catalog_rows(out)}
    assert 1 <= len(before) < len(folders), "the kill should land partway through"
    assert all(r["status"] == "ok" for r in before.values())

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    summary = json.loads(rerun.stdout)
    assert summary["skipped"] == len(before)
    assert summary["processed"] == len(folders) - len(before)

    rows = _catalog_rows(out)
    assert sorted(r["input_path"] for r in rows) == sorted(os.fspath(f) for f in folders)  # once each
    assert all(r["status"] == "ok" and r["frames"] == 1 for r in rows)
    for row in rows:
        first_run = before.get(row["input_path"])
        # Done before the kill: untouched by the rerun. Otherwise: done by the rerun.
        assert row["run_id"] == (first_run["run_id"] if first_run else summary["run_id"])
        manifest = json.loads((out / row["output_dir"] / "recording.json").read_text())
        assert manifest["run_id"] == row["run_id"]
        assert pq.read_table(out / row["output_dir"] / "frames.parquet").num_rows == 1
    assert _leftovers(out) == []
    assert len(list((out / "recordings").iterdir())) == len(folders)


def test_failed_recording_gives_exit_1_json_summary_and_annotated_mcaps(tmp_path, model, caplog):
    _recordings(tmp_path / "runs", n=2, frames=1)
    bad = tmp_path / "runs" / "broken"
    bad.mkdir()
    (bad / "frame_0000.pcd").write_bytes(b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4\n")
    listing = tmp_path / "runs.txt"
    listing.write_text("\n".join(["# two good runs and a broken one", "runs/run0", "runs/run1", "runs/broken"]) + "\n")
    out = tmp_path / "out"
    result = CliRunner().invoke(
        cli, ["batch", os.fspath(listing), "--model", os.fspath(model), "--out", os.fspath(out),
              "--workers", "1", "--mcap", "--no-progress", *SEGMENT_FLAGS],
    )
    assert result.exit_code == 1, result.output
    summary = json.loads(result.stdout)
    assert (summary["recordings"], summary["processed"], summary["failed"]) == (3, 2, 1)
    assert summary["failures"][0]["input_path"] == os.fspath(bad)
    assert "frame_0000.pcd" in summary["failures"][0]["error"]
    assert f"{bad}" in caplog.text  # the failure is also logged on stderr

    from mcap.reader import make_reader

    for row in pq.read_table(out / "catalog.parquet").to_pylist():
        if row["status"] != "ok":
            continue
        with open(out / row["output_dir"] / "annotated.mcap", "rb") as handle:
            topics = {c.topic for c in make_reader(handle).get_summary().channels.values()}
        assert {"/occlude/segments", "/occlude/classes", "/occlude/scene"} <= topics


def test_local_cluster_switch_runs_on_dask(tmp_path, model, monkeypatch):
    from occlusion_cli.batch import backends

    class InProcessCluster(backends.DaskBackend):  # threads, not processes: keeps the test quick
        def __init__(self, scheduler=None, workers=2, processes=True):
            super().__init__(scheduler, workers, processes=False)

    monkeypatch.setattr(backends, "DaskBackend", InProcessCluster)
    folders = _recordings(tmp_path / "runs", n=2, frames=1)
    out = tmp_path / "out"
    args = ["batch", *map(os.fspath, folders), "--model", os.fspath(model), "--out", os.fspath(out),
            "--local-cluster", "--workers", "2", "--read-ahead", "0", *SEGMENT_FLAGS]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert (summary["backend"], summary["processed"]) == ("dask", 2)
    assert "2/2 recordings" in result.stderr  # plain progress lines when stderr is not a terminal


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--scheduler", "tcp://h:1", "--local-cluster"], "either --scheduler or --local-cluster"),
        (["--scheduler", "h:1"], "tcp://host:8786"),
        (["--workers", "0"], "--workers"),
        (["--read-ahead", "-1"], "--read-ahead"),
    ],
)
def test_bad_flags_are_usage_errors(tmp_path, extra, message):
    model = tmp_path / "m.npz"
    model.write_bytes(b"x")
    result = CliRunner().invoke(cli, ["batch", os.fspath(tmp_path), "--model", os.fspath(model), "--out", os.fspath(tmp_path / "o"), *extra])
    assert result.exit_code == 2
    assert message in result.output


class _Stream:
    def __init__(self, tty: bool) -> None:
        self.text, self.tty = "", tty

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return self.tty


class _Result:
    def __init__(self, slug: str, frames: int, status: str = "ok") -> None:
        self.slug, self.frames, self.status, self.input_path = slug, frames, status, f"/runs/{slug}"
        self.error, self.error_type = None, None if status == "ok" else "PCDError"


def test_progress_reports_rate_and_time_left():
    from occlusion_cli.cli.batch import BatchProgress

    stream = _Stream(tty=False)
    progress = BatchProgress(stream)
    progress.start(recordings=5, to_run=4, frames_total=20)
    progress._t0 = time.monotonic() - 10.0  # 10 s into the batch
    progress.frames("a", 3)
    progress.recording_done(_Result("b", 2))
    # 5 frames in 10 s = 0.5 frames/s; 15 frames left -> 30 s.
    text = progress.status_text()
    assert "1/4 recordings" in text and "5/20 frames" in text and "0.50 frames/s" in text
    assert "left 0:00:30" in text
    lines = stream.text.splitlines()
    assert lines[0].startswith("batch: 5 recording(s), 1 already done, 4 to process (20 frames)")
    assert "\r" not in stream.text and lines[-1].endswith("/runs/b: ok")


def test_progress_redraws_one_line_on_a_terminal():
    from occlusion_cli.cli.batch import BatchProgress

    stream = _Stream(tty=True)
    progress = BatchProgress(stream)
    progress.start(recordings=2, to_run=2, frames_total=None)
    progress.recording_done(_Result("a", 4, status="failed"))
    progress.finish(None)
    assert "\r\x1b[K[" in stream.text  # the bar, redrawn in place
    assert "/runs/a: FAILED (PCDError)" in stream.text
    assert "left " in stream.text and stream.text.endswith("\n")
