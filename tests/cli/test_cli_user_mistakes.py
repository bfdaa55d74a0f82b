"""Every subcommand against the mistakes real users make.

A missing file, a folder where a file is expected, an empty file, a text file named .pcd, a
PCD given as MODEL, a truncated MCAP, a folder without frames, a poses.csv with a bad row, an
output path under a regular file (the tests run as root, so chmod cannot make a folder
unwritable; ``FILE/sub`` is unwritable for everyone), a zero or negative range / tolerance, a
TOML --config with a typo.

The contract (cli/main.py, docs): exit code 1 (a library error) or 2 (a usage error); exactly
one ``Error:`` line on stderr, naming the file (or option) and the problem; no traceback; and
no output left behind by the failed command. Most cases run through click's CliRunner; the
ones whose point is the real process (stderr lines, logging) run ``python -m occlusion_cli``.

Cases that currently go wrong are ``xfail(strict=True)`` with the bug as the reason, so that
the suite stays green, the list of open bugs is visible in ``pytest -ra``, and a fix turns the
test into an XPASS failure that asks for the marker to be removed.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result

from occlusion_cli.cli.main import cli
from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.pcd import write_pcd

KNN = ["--normal-method", "knn", "--normal-k", "10"]


# --------------------------------------------------------------------------- inputs, made once


def _table_frame(path: Path, seed: int = 0) -> None:
    """A table plane 1 m ahead (camera y down) with a red ball and a blue slab on it."""
    rng = np.random.default_rng(seed)
    g = rng.uniform(-0.4, 0.4, size=(4000, 2))
    table = np.c_[g[:, 0], np.full(len(g), 0.2), 1.0 + g[:, 1]]
    d = rng.normal(size=(400, 3))
    ball = np.array([-0.15, 0.15, 1.0]) + 0.04 * d / np.linalg.norm(d, axis=1, keepdims=True)
    slab = np.array([0.15, 0.185, 1.0]) + rng.uniform(-0.5, 0.5, (400, 3)) * [0.08, 0.08, 0.01]
    colors = np.vstack([np.full((4000, 3), 128), np.tile([220, 40, 40], (400, 1)),
                        np.tile([40, 40, 220], (400, 1))]).astype(np.uint8)
    write_pcd(path, PointCloud(np.vstack([table, ball, slab]).astype(np.float32), colors=colors))


def _object_views(root: Path, seed: int = 0) -> None:
    """DATASET/<class>/<instance>/*.pcd: two classes (ball, slab), 3 instances x 2 views."""
    rng = np.random.default_rng(seed)
    for kind, colour in (("ball", (220, 40, 40)), ("slab", (40, 40, 220))):
        for inst in range(3):
            for view in range(2):
                c = rng.normal([0, 0, 1.0], 0.1)
                if kind == "ball":
                    d = rng.normal(size=(300, 3))
                    pts = c + 0.04 * d / np.linalg.norm(d, axis=1, keepdims=True)
                else:
                    pts = c + rng.uniform(-0.5, 0.5, (300, 3)) * [0.08, 0.08, 0.01]
                cols = np.clip(rng.normal(colour, 8, (300, 3)), 0, 255).astype(np.uint8)
                write_pcd(root / kind / f"{kind}{inst}" / f"v{view}.pcd",
                          PointCloud(pts.astype(np.float32), colors=cols))


TINY_TRAIN_RECIPE = """\
[dataset]
name = "paper6_train"
kind = "training_views"
[objects]
classes = ["coffee_can", "shoe"]
instances_per_class = {instances}
[views]
n_views = 4
distance_m = [1.0, 1.5]
height_m = [0.3, 0.5]
[sensor]
width = {width}
height = {height}
"""


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> dict[str, Path]:
    """Good and bad inputs for every command, made once for the module (read-only)."""
    root = tmp_path_factory.mktemp("mistakes")
    p: dict[str, Path] = {"root": root}
    p["frame"] = root / "frame.pcd"
    _table_frame(p["frame"])
    p["data"] = root / "data"
    _object_views(p["data"])
    p["model"] = root / "model.npz"
    r = CliRunner().invoke(cli, ["train", str(p["data"]), "--model", str(p["model"]), *KNN,
                                 "--C", "1", "--gamma", "0.1"])
    assert r.exit_code == 0, r.output
    p["run"] = root / "run"
    repo = Path(__file__).resolve().parents[2]
    p["recipe"] = repo / "datasets" / "paper6.toml"
    r = CliRunner().invoke(cli, ["simulate", "--recipe", str(p["recipe"]), "--steps", "3", "--width", "64",
                                 "--height", "48", "--mcap", "--record", "bag", "--record", "rosbag2",
                                 "--out", str(p["run"])])
    assert r.exit_code == 0, r.output
    p["mcap"] = p["run"] / "run.mcap"
    p["cut_bag"] = root / "cut.bag"  # a ROS 1 bag cut short: its index is gone
    whole = (p["run"] / "run.bag").read_bytes()
    p["cut_bag"].write_bytes(whole[: len(whole) // 2])
    p["bad_db3"] = root / "bad_db3"  # a rosbag2 folder whose database is cut to a third
    shutil.copytree(p["run"] / "run", p["bad_db3"])
    db3 = p["bad_db3"] / "run.db3"
    db3.write_bytes(db3.read_bytes()[: db3.stat().st_size // 3])
    p["truncated_mcap"] = root / "cut.mcap"  # (a name without the word "truncated")
    p["truncated_mcap"].write_bytes(p["mcap"].read_bytes()[:3000])
    p["missing"] = root / "missing.pcd"
    p["missing_mcap"] = root / "missing.mcap"
    p["dir"] = root / "empty_dir"
    p["dir"].mkdir()
    p["no_frames"] = root / "no_frames"
    (p["no_frames"] / "a" / "b").mkdir(parents=True)
    (p["no_frames"] / "a" / "b" / "README.txt").write_text("notes, no clouds\n")
    p["empty"] = root / "empty.pcd"
    p["empty"].write_bytes(b"")
    p["text_pcd"] = root / "text.pcd"
    p["text_pcd"].write_text("hello world\nthis is not a point cloud\n")
    p["text_mcap"] = root / "text.mcap"
    p["text_mcap"].write_text("not an mcap\n")
    p["file"] = root / "afile.txt"  # a regular file: FILE/sub can never be created
    p["file"].write_text("x\n")
    p["under_file"] = p["file"] / "sub"
    p["bad_data"] = root / "bad_data"  # a dataset with one text file named .pcd among good views
    for src in p["data"].rglob("*.pcd"):
        dst = p["bad_data"] / src.relative_to(p["data"])
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(src.read_bytes())
    (p["bad_data"] / "ball" / "ball0" / "v9.pcd").write_text("hello world\n")
    p["one_class"] = root / "one_class"
    for src in (p["data"] / "ball").rglob("*.pcd"):
        dst = p["one_class"] / src.relative_to(p["data"])
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(src.read_bytes())
    return p


def _run_copy(ws: dict[str, Path], dst: Path, edit: Callable[[list[str]], list[str]] | None = None,
              run_json: Callable[[dict], dict] | None = None) -> Path:
    """A copy of the simulated run folder (frames, poses.csv, run.json; no MCAP), with its
    poses.csv lines passed through ``edit`` and its run.json through ``run_json``."""
    dst.mkdir()
    for src in ws["run"].iterdir():
        if src.suffix in (".pcd", ".csv", ".json"):
            (dst / src.name).write_bytes(src.read_bytes())
    if edit is not None:
        lines = (dst / "poses.csv").read_text().splitlines()
        (dst / "poses.csv").write_text("".join(line + "\n" for line in edit(lines)))
    if run_json is not None:
        settings = json.loads((dst / "run.json").read_text())
        (dst / "run.json").write_text(json.dumps(run_json(settings)))
    return dst


def _set_cell(lines: list[str], row: int, column: str, value: str) -> list[str]:
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    return lines[:row] + [",".join(cells)] + lines[row + 1:]


# --------------------------------------------------------------------------- the contract


def error_lines(stderr: str) -> list[str]:
    """The lines of ``stderr`` that report the failure (click's ``Error: ...``)."""
    return [line for line in stderr.splitlines() if line.startswith("Error:")]


def assert_clean_failure(code: int | None, stderr: str, expected_codes: Sequence[int],
                         mentions: Sequence[str], exception: BaseException | None = None) -> str:
    """Exit code in ``expected_codes``, no traceback, exactly one ``Error:`` line, and that line
    names every string in ``mentions``. Returns the line."""
    assert exception is None or isinstance(exception, SystemExit), (
        f"uncaught {type(exception).__name__}: {exception}")
    assert "Traceback" not in stderr, stderr
    assert code in expected_codes, f"exit code {code}, stderr:\n{stderr}"
    lines = error_lines(stderr)
    assert len(lines) == 1, f"expected one Error: line, stderr:\n{stderr}"
    for text in mentions:
        assert text in lines[0], f"{text!r} not in {lines[0]!r}"
    return lines[0]


def invoke(args: Sequence[str | Path]) -> Result:
    return CliRunner().invoke(cli, [str(a) for a in args])


def run_process(args: Sequence[str | Path], cwd: Path) -> subprocess.CompletedProcess[str]:
    """``python -m occlusion_cli ARGS`` as a real process (real stderr, logging, exit code)."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([sys.executable, "-m", "occlusion_cli", *[str(a) for a in args]],
                          capture_output=True, text=True, timeout=120, cwd=cwd, env=env)


@dataclass(frozen=True)
class Case:
    """One mistake: ``args`` with ``{name}`` placeholders for ``ws`` paths and ``{out}`` /
    ``{out2}`` for fresh output paths; what the Error line must name; what must not exist after."""

    args: tuple[str, ...]
    codes: tuple[int, ...]
    mentions: tuple[str, ...] = ()
    absent: tuple[str, ...] = ("{out}",)
    bug: str | None = None


def case(cmd: str, codes: int | tuple[int, ...], mentions: Sequence[str] = (),
         absent: Sequence[str] = ("{out}",), bug: str | None = None) -> Case:
    return Case(tuple(cmd.split()), codes if isinstance(codes, tuple) else (codes,), tuple(mentions),
                tuple(absent), bug)


def _fill(text: str, paths: dict[str, Path]) -> str:
    return text.format(**{k: str(v) for k, v in paths.items()})


CASES: dict[str, Case] = {
    # info
    "info-missing": case("info {missing}", 1, ["{missing}", "no such file"]),
    "info-dir": case("info {dir}", 1, ["{dir}", "directory"]),
    "info-empty": case("info {empty}", 1, ["{empty}", "empty"]),
    "info-text-pcd": case("info {text_pcd}", 1, ["{text_pcd}", "PCD"]),
    "info-model": case("info {model}", 1, ["{model}"]),
    "info-text-mcap": case("info {text_mcap}", 1, ["{text_mcap}", "MCAP"]),
    # segment
    "segment-missing": case("segment {missing} --out {out}", 2, ["{missing}"]),
    # a folder is a folder of frames (io.frames); an empty one says so
    "segment-dir": case("segment {dir} --out {out}", 1, ["{dir}", "no .pcd"]),
    "segment-empty": case("segment {empty} --out {out}", 1, ["{empty}", "empty"]),
    "segment-text-pcd": case("segment {text_pcd} --out {out}", 1, ["{text_pcd}", "PCD"]),
    "segment-model-as-frame": case("segment {model} --out {out}", 1, ["{model}", ".pcd"]),
    # an MCAP recording is an input like any other (issue 14); a damaged one is an error
    "segment-truncated-mcap": case("segment {truncated_mcap} --out {out}", 1, ["{truncated_mcap}"]),
    "segment-out-is-file": case("segment {frame} --out {file}", 2, ["--out", "{file}"], ()),
    "segment-out-under-file": case("segment {frame} --out {under_file}", 1, ["{under_file}"], ()),
    "segment-tolerance-zero": case("segment {frame} --out {out} --tolerance 0", 2, ["--tolerance"]),
    "segment-tolerance-negative": case("segment {frame} --out {out} --tolerance -0.01", 2, ["--tolerance"]),
    "segment-max-range-zero": case("segment {frame} --out {out} --max-range 0", 2, ["--max-range"]),
    "segment-min-range-negative": case("segment {frame} --out {out} --min-range -1", 2, ["--min-range"]),
    "segment-range-inverted": case("segment {frame} --out {out} --min-range 2 --max-range 1", 2,
                                   ["max_range", "min_range"]),
    "segment-voxel-zero": case("segment {frame} --out {out} --voxel 0", 2, ["--voxel"]),
    "segment-tolerance-nan": case("segment {frame} --out {out} --tolerance nan", 2, ["tolerance", "nan"]),
    "segment-truth-field-missing": case("segment {frame} --out {out} --truth-field label", 1,
                                        ["{frame}", "label"]),
    "segment-background-typo": case("segment {frame} --out {out} --truth-field label --background 5-a", 2,
                                    ["--background", "5-a"]),
    # classify
    "classify-model-missing": case("classify {missing_mcap} {frame} --out {out}", 2, ["{missing_mcap}"]),
    "classify-model-dir": case("classify {dir} {frame} --out {out}", 2, ["{dir}"]),
    "classify-model-empty": case("classify {empty} {frame} --out {out}", 1, ["{empty}", "model"]),
    "classify-pcd-as-model": case("classify {frame} {frame} --out {out}", 1, ["{frame}", "model"]),
    "classify-pcd-as-model-message": case("classify {text_pcd} {frame} --out {out}", 1,
                                          ["{text_pcd}", "npz"]),
    "classify-text-frame": case("classify {model} {text_pcd} --out {out}", 1, ["{text_pcd}"]),
    "classify-frame-dir": case("classify {model} {dir} --out {out}", 1, ["{dir}", "no .pcd"]),
    "classify-out-is-file": case("classify {model} {frame} --out {file}", 2, ["{file}"], ()),
    "classify-out-under-file": case("classify {model} {frame} --out {under_file}", 1, ["{under_file}"], ()),
    "classify-mcap-under-file": case("classify {model} {frame} --out {out} --min-range 0 --mcap "
                                     "{under_file}/results.mcap", 1, ["{file}"]),
    "classify-mcap-is-dir": case("classify {model} {frame} --out {out} --mcap {dir}", 2, ["{dir}"]),
    "classify-tolerance-zero": case("classify {model} {frame} --out {out} --tolerance 0", 2, ["--tolerance"]),
    # describe
    "describe-missing": case("describe {missing} --out {out}", 2, ["{missing}"]),
    "describe-empty-dataset": case("describe {dir} --out {out}", 1, ["{dir}"]),
    "describe-folder-without-frames": case("describe {no_frames} --out {out}", 1, ["{no_frames}"]),
    "describe-text-file": case("describe {file} --out {out}", 1, ["{file}"]),
    "describe-bad-view": case(f"describe {{bad_data}} --out {{out}} {' '.join(KNN)}", 1,
                              ["v9.pcd", "PCD"]),
    "describe-text-frame": case("describe {frame} {text_pcd} --out {out}", 1, ["{text_pcd}"]),
    "describe-out-is-dir": case("describe {data} --out {dir}", 2, ["{dir}"], ()),
    "describe-out-under-file": case(f"describe {{data}} --out {{under_file}}/t.csv {' '.join(KNN)}", 1,
                                    ["{file}"], ()),
    "describe-feature-typo": case("describe {data} --out {out} --features xyz,rbg", 2, ["rbg"]),
    "describe-normal-radius-zero": case("describe {data} --out {out} --normal-radius 0", 2, ["--normal-radius"]),
    "describe-normal-k-too-small": case("describe {data} --out {out} --normal-k 2", 2, ["--normal-k"]),
    "describe-normal-radius-nan": case("describe {data} --out {out} --normal-radius nan", 2, ["nan"]),
    # train
    "train-missing": case("train {missing} --model {out}", 2, ["{missing}"]),
    "train-empty-dataset": case("train {dir} --model {out}", 1, ["{dir}"]),
    "train-folder-without-frames": case("train {no_frames} --model {out}", 1, ["{no_frames}"]),
    "train-one-class": case(f"train {{one_class}} --model {{out}} {' '.join(KNN)} --C 1 --gamma 0.1", 1,
                            ["{one_class}", "two classes"]),
    "train-bad-view": case(f"train {{bad_data}} --model {{out}} {' '.join(KNN)}", 1, ["v9.pcd"]),
    "train-model-is-dir": case("train {data} --model {dir}", 2, ["{dir}"], ()),
    "train-model-under-file": case(f"train {{data}} --model {{under_file}}/m.npz {' '.join(KNN)} --C 1 "
                                   "--gamma 0.1", 1, ["{file}"], ()),
    "train-report-under-file": case(f"train {{data}} --model {{out}} --report {{under_file}}/r.json "
                                    f"{' '.join(KNN)} --C 1 --gamma 0.1", 1, ["{file}"]),
    "train-C-zero": case("train {data} --model {out} --C 0,1", 2, ["--C"]),
    "train-C-text": case("train {data} --model {out} --C one", 2, ["--C"]),
    "train-gamma-negative": case("train {data} --model {out} --gamma -1", 2, ["--gamma"]),
    "train-cv-typo": case("train {data} --model {out} --cv grup", 2, ["--cv"]),
    "train-cv-one-fold": case(f"train {{data}} --model {{out}} --cv 1 {' '.join(KNN)}", 2, ["--cv"]),
    "train-scoring-typo": case(f"train {{data}} --model {{out}} --scoring acuracy {' '.join(KNN)} --C 1 "
                               "--gamma 0.1", 2, ["--scoring", "acuracy"]),
    # evaluate
    "evaluate-model-missing": case("evaluate {missing_mcap} {data} --out {out}", 2, ["{missing_mcap}"]),
    "evaluate-pcd-as-model": case("evaluate {frame} {data} --out {out}", 1, ["{frame}", "model"]),
    "evaluate-dataset-missing": case("evaluate {model} {missing} --out {out}", 2, ["{missing}"]),
    "evaluate-empty-dataset": case("evaluate {model} {dir} --out {out}", 1, ["{dir}"]),
    "evaluate-folder-without-frames": case("evaluate {model} {no_frames} --out {out}", 1, ["{no_frames}"]),
    "evaluate-bad-view": case("evaluate {model} {bad_data} --out {out}", 1, ["v9.pcd"]),
    "evaluate-out-is-file": case("evaluate {model} {data} --out {file}", 2, ["{file}"], ()),
    "evaluate-out-under-file": case("evaluate {model} {data} --out {under_file}", 1, ["{under_file}"], ()),
    "evaluate-k-one": case("evaluate {model} {data} --out {out} --protocol kfold --k 1", 2, ["--k"]),
    # ingest
    "ingest-missing": case("ingest {missing_mcap} --out {out}", 2, ["{missing_mcap}"]),
    "ingest-dir": case("ingest {dir} --out {out}", 2, ["{dir}"]),
    "ingest-pcd-as-recording": case("ingest {frame} --out {out}", 1, ["{frame}", "MCAP"]),
    "ingest-text-mcap": case("ingest {text_mcap} --out {out}", 1, ["{text_mcap}", "MCAP"]),
    "ingest-truncated": case("ingest {truncated_mcap} --out {out}", 1, ["{truncated_mcap}", "truncated"]),
    "ingest-cut-bag": case("ingest {cut_bag} --out {out}", 1, ["{cut_bag}", "truncated", "rosbag reindex"]),
    "ingest-bad-db3": case("ingest {bad_db3} --out {out}", 1, ["{bad_db3}", "SQLite"]),
    "info-cut-bag": case("info {cut_bag}", 1, ["{cut_bag}", "truncated"], ()),
    "info-bad-db3": case("info {bad_db3}", 1, ["{bad_db3}", "SQLite"], ()),
    "segment-cut-bag": case("segment {cut_bag} --out {out}", 1, ["{cut_bag}", "truncated"]),
    "replay-cut-bag": case("replay-trajectory {cut_bag}", 1, ["{cut_bag}", "truncated"], ()),
    "ingest-out-is-file": case("ingest {mcap} --out {file}", 2, ["{file}"], ()),
    "ingest-out-under-file": case("ingest {mcap} --out {under_file}", 1, ["{under_file}"], ()),
    "ingest-unknown-topic": case("ingest {mcap} --out {out} --topic /camera/points", 1,
                                 ["{mcap}", "/camera/points"]),
    "ingest-bad-start": case("ingest {mcap} --out {out} --start soon", 2, ["--start", "soon"]),
    "ingest-start-after-end": case("ingest {mcap} --out {out} --start 5s --end 1s", 2, ["--start", "--end"]),
    "ingest-every-zero": case("ingest {mcap} --out {out} --every 0", 2, ["--every"]),
    "ingest-tf-tolerance-negative": case("ingest {mcap} --out {out} --tf-tolerance-ms -1", 2,
                                         ["--tf-tolerance-ms"]),
    "ingest-tf-tolerance-nan": case("ingest {mcap} --out {out} --tf-tolerance-ms nan", 2, ["--tf-tolerance-ms"]),
    "ingest-tf-tolerance-inf": case("ingest {mcap} --out {out} --tf-tolerance-ms inf", 2, ["--tf-tolerance-ms"]),
    # replay-trajectory
    "replay-missing": case("replay-trajectory {missing}", 2, ["{missing}"], ()),
    "replay-folder-without-frames": case("replay-trajectory {dir}", 1, ["poses.csv"], ()),
    "replay-pcd-file": case("replay-trajectory {frame}", 1, ["{frame}"], ()),
    "replay-text-file": case("replay-trajectory {file}", 1, ["{file}"], ()),
    "replay-text-mcap": case("replay-trajectory {text_mcap}", 1, ["{text_mcap}", "MCAP"], ()),
    "replay-truncated-mcap": case("replay-trajectory {truncated_mcap}", 1, ["{truncated_mcap}", "truncated"],
                                  ()),
    "replay-poses-missing": case("replay-trajectory {run} --poses nope.csv", 1, ["nope.csv"], ()),
    "replay-band-zero": case("replay-trajectory {run} --band 0", 2, ["--band"], ()),
    "replay-max-range-zero": case("replay-trajectory {run} --max-range 0", 2, ["--max-range"], ()),
    "replay-range-inverted": case("replay-trajectory {run} --min-range 3 --max-range 2", 2,
                                  ["--min-range"], ()),
    "replay-tf-tolerance-negative": case("replay-trajectory {run} --tf-tolerance -1", 2, ["--tf-tolerance"], ()),
    "replay-k-v-negative": case("replay-trajectory {run} --k-v -1", 2, ["--k-v"], ()),
    "replay-r0-zero": case("replay-trajectory {run} --r0 0", 2, ["--r0"], ()),
    "replay-camera-height-nan": case("replay-trajectory {run} --camera-height nan", 2, ["--camera-height"], ()),
    "replay-camera-yaw-inf": case("replay-trajectory {run} --camera-yaw-deg inf", 2, ["--camera-yaw-deg"], ()),
    "replay-min-height-nan": case("replay-trajectory {run} --objects height --min-height nan", 2,
                                  ["--min-height"], ()),
    "replay-frames-negative": case("replay-trajectory {run} --frames -1", 2, ["--frames"], ()),
    "replay-frames-text": case("replay-trajectory {run} --frames first", 2, ["--frames"], ()),
    "replay-frames-out-of-range": case("replay-trajectory {run} --frames 99 --figures {out}", 2,
                                       ["--frames", "99"]),
    "replay-table-is-dir": case("replay-trajectory {run} --table {dir}", 2, ["{dir}"], ()),
    "replay-table-under-file": case("replay-trajectory {run} --table {under_file}/t.csv", 1, ["{file}"], ()),
    "replay-figures-is-file": case("replay-trajectory {run} --figures {file}", 2, ["{file}"], ()),
    "replay-figures-under-file": case("replay-trajectory {run} --figures {under_file}", 1, ["{under_file}"],
                                      ()),
    # simulate
    "simulate-recipe-missing": case("simulate --recipe {missing} --out {out}", 2, ["{missing}"]),
    "simulate-recipe-dir": case("simulate --recipe {dir} --out {out}", 2, ["{dir}"]),
    "simulate-recipe-text": case("simulate --recipe {text_pcd} --out {out}", 1, ["{text_pcd}", "TOML"]),
    "simulate-recipe-binary": case("simulate --recipe {frame} --out {out}", 1, ["{frame}", "TOML"]),
    "simulate-out-is-file": case("simulate --recipe {recipe} --out {file}", 2, ["{file}"], ()),
    "simulate-out-under-file": case("simulate --recipe {recipe} --out {under_file} --steps 1 --width 32 "
                                    "--height 24", 1, ["{under_file}"], ()),
    "simulate-steps-zero": case("simulate --recipe {recipe} --out {out} --steps 0", 2, ["--steps"]),
    "simulate-seed-negative": case("simulate --recipe {recipe} --out {out} --seed -1", 2, ["--seed"]),
    # demo (mistakes that stop it before the long part)
    "demo-recipes-missing": case("demo --out {out} --recipes {missing}", 2, ["{missing}"]),
    "demo-recipes-empty": case("demo --out {out} --recipes {dir}", 1, ["paper6_train.toml"]),
    "demo-out-is-file": case("demo --out {file}", 2, ["{file}"], ()),
    "demo-steps-zero": case("demo --out {out} --steps 0", 2, ["--steps"]),
    "demo-seed-negative": case("demo --out {out} --seed -1 --recipes {dir}", 2, ["--seed"]),
    # batch (a failed recording is recorded in the catalog by design: --out may exist then)
    "batch-missing": case("batch {missing_mcap} --model {model} --out {out} --no-progress --workers 1", 1,
                          ["{missing_mcap}"]),
    "batch-folder-without-frames": case("batch {no_frames} --model {model} --out {out} --no-progress "
                                        "--workers 1", 1, ["{no_frames}", ".pcd"]),
    "batch-glob-matches-nothing": case("batch {root}/nothing*.mcap --model {model} --out {out} "
                                       "--no-progress --workers 1", 1, ["nothing*.mcap"]),
    "batch-pcd-as-model": case("batch {frame} --model {frame} --out {out} --no-progress --workers 1", 1,
                               ["{frame}", "model"]),
    "batch-model-missing": case("batch {frame} --model {missing} --out {out}", 2, ["{missing}"]),
    "batch-out-is-file": case("batch {frame} --model {model} --out {file}", 2, ["{file}"], ()),
    "batch-out-under-file": case("batch {frame} --model {model} --out {under_file} --no-progress "
                                 "--workers 1", 1, ["{under_file}"], ()),
    "batch-workers-zero": case("batch {frame} --model {model} --out {out} --workers 0", 2, ["--workers"]),
    "batch-tolerance-negative": case("batch {frame} --model {model} --out {out} --tolerance -1", 2,
                                     ["--tolerance"]),
    "batch-fusion-rule-unknown": case("batch {frame} --model {model} --out {out} --fusion-rule mean", 2,
                                      ["--fusion-rule"]),
}


def _params() -> list:
    out = []
    for name, c in CASES.items():
        marks = [pytest.mark.xfail(strict=True, reason=c.bug)] if c.bug else []
        out.append(pytest.param(c, id=name, marks=marks))
    return out


@pytest.mark.parametrize("mistake", _params())
def test_mistake_gives_one_clear_line(mistake: Case, ws, tmp_path):
    paths = {**ws, "out": tmp_path / "out", "out2": tmp_path / "out2"}
    args = [_fill(a, paths) for a in mistake.args]
    result = invoke(args)
    assert_clean_failure(result.exit_code, result.stderr, mistake.codes,
                         [_fill(m, paths) for m in mistake.mentions], result.exception)
    for rel in mistake.absent:
        target = Path(_fill(rel, paths))
        if mistake.args[0] == "batch" and result.exit_code == 1 and target.is_dir():
            continue  # batch keeps a catalog of failed recordings by design
        assert not target.exists(), f"{target} left behind: {sorted(target.rglob('*')) if target.is_dir() else ''}"


def test_segment_truth_field_rgb_message_does_not_contradict_itself(ws, tmp_path):
    result = invoke(["segment", ws["frame"], "--out", tmp_path / "out", "--truth-field", "rgb"])
    line = assert_clean_failure(result.exit_code, result.stderr, (1, 2), [str(ws["frame"]), "rgb"],
                                result.exception)
    assert "no field 'rgb'" not in line


# --------------------------------------------------------------------------- poses.csv / run.json


POSES_MISTAKES = {
    "stamp-not-a-number": (lambda ls: _set_cell(ls, 2, "stamp_ns", "abc"), ["poses.csv", "row 3", "stamp_ns"]),
    "x-nan": (lambda ls: _set_cell(ls, 2, "x_m", "nan"), ["poses.csv", "row 3"]),
    "yaw-inf": (lambda ls: _set_cell(ls, 3, "yaw_rad", "inf"), ["poses.csv", "row 4"]),
    "short-row": (lambda ls: ls[:2] + [",".join(ls[2].split(",")[:3])] + ls[3:], ["poses.csv", "row 3"]),
    "repeated-stamp": (lambda ls: ls[:2] + [ls[1]] + ls[2:], ["poses.csv", "row 3", "stamp"]),
    "unknown-frame": (lambda ls: _set_cell(ls, 2, "frame", "frame_000099.pcd"), ["poses.csv", "frame_000099.pcd"]),
    "renamed-column": (lambda ls: [ls[0].replace("stamp_ns", "stamp")] + ls[1:], ["poses.csv", "stamp_ns"]),
    "header-only": (lambda ls: ls[:1], ["poses.csv"]),
    "empty-file": (lambda ls: [], ["poses.csv"]),
}


@pytest.mark.parametrize("name", list(POSES_MISTAKES))
def test_replay_with_a_bad_poses_row_names_file_and_row(name, ws, tmp_path):
    edit, mentions = POSES_MISTAKES[name]
    run = _run_copy(ws, tmp_path / "run", edit=edit)
    result = invoke(["replay-trajectory", run])
    assert_clean_failure(result.exit_code, result.stderr, (1,), mentions, result.exception)


def test_replay_with_a_text_frame_names_the_frame(ws, tmp_path):
    run = _run_copy(ws, tmp_path / "run")
    (run / "frame_000001.pcd").write_text("hello world\n")
    result = invoke(["replay-trajectory", run])
    assert_clean_failure(result.exit_code, result.stderr, (1,), ["frame_000001.pcd", "PCD"], result.exception)


def test_replay_with_broken_run_json_names_it(ws, tmp_path):
    run = _run_copy(ws, tmp_path / "run")
    (run / "run.json").write_text("{law: oops")
    result = invoke(["replay-trajectory", run])
    assert_clean_failure(result.exit_code, result.stderr, (1,), ["run.json"], result.exception)


def test_replay_with_a_typo_in_run_json_law_names_it(ws, tmp_path):
    run = _run_copy(ws, tmp_path / "run", run_json=lambda s: {**s, "law": {**s["law"], "k_vv": 0.5}})
    result = invoke(["replay-trajectory", run])
    assert_clean_failure(result.exit_code, result.stderr, (1,), ["run.json", "k_vv"], result.exception)


def test_replay_with_a_bad_value_in_run_json_names_it(ws, tmp_path):
    run = _run_copy(ws, tmp_path / "run", run_json=lambda s: {**s, "law": {**s["law"], "r0_m": -1}})
    result = invoke(["replay-trajectory", run])
    assert_clean_failure(result.exit_code, result.stderr, (1,), ["run.json", "r0_m"], result.exception)


def test_replay_with_a_typo_in_run_json_on_lost_names_it(ws, tmp_path):
    run = _run_copy(ws, tmp_path / "run", run_json=lambda s: {**s, "on_lost": "memry"})
    result = invoke(["replay-trajectory", run])
    assert_clean_failure(result.exit_code, result.stderr, (1,), ["run.json", "memry"], result.exception)


# --------------------------------------------------------------------------- --config


CONFIG_MISTAKES = {
    "key-typo": ("[segment]\ntolerence = 0.02\n", ["{config}", "tolerence"]),
    "table-typo": ("[segmnt]\ntolerance = 0.02\n", ["{config}", "segmnt"]),
    "key-outside-a-table": ("tolerance = 0.02\n", ["{config}", "tolerance"]),
    "not-toml": ("[segment\ntolerance = 0.02\n", ["{config}", "TOML"]),
    "table-is-a-value": ("segment = 3\n", ["{config}", "segment"]),
}


@pytest.mark.parametrize("name", list(CONFIG_MISTAKES))
def test_config_mistake_names_the_config_file(name, ws, tmp_path):
    text, mentions = CONFIG_MISTAKES[name]
    config = tmp_path / "occlude.toml"
    config.write_text(text)
    out = tmp_path / "out"
    result = invoke(["--config", config, "segment", ws["frame"], "--out", out])
    assert_clean_failure(result.exit_code, result.stderr, (1, 2),
                         [m.format(config=config) for m in mentions], result.exception)
    assert not out.exists()


def test_config_missing_file_is_a_usage_error(ws, tmp_path):
    result = invoke(["--config", tmp_path / "nope.toml", "segment", ws["frame"], "--out", tmp_path / "out"])
    assert_clean_failure(result.exit_code, result.stderr, (2,), ["nope.toml"], result.exception)


def test_config_binary_file_is_one_line(ws, tmp_path):
    """A PCD given as --config (binary, not UTF-8): not valid TOML, one line, the real process."""
    proc = run_process(["--config", ws["frame"], "segment", ws["frame"], "--out", tmp_path / "out"], tmp_path)
    assert_clean_failure(proc.returncode, proc.stderr, (1,), [str(ws["frame"]), "TOML"])
    assert not (tmp_path / "out").exists()


def test_config_bad_value_names_the_config_file(ws, tmp_path):
    config = tmp_path / "occlude.toml"
    config.write_text("[segment]\ntolerance = -1.0\n")
    result = invoke(["--config", config, "segment", ws["frame"], "--out", tmp_path / "out"])
    assert_clean_failure(result.exit_code, result.stderr, (1, 2), [str(config), "tolerance"], result.exception)


@pytest.mark.parametrize("table", ["[segment]\nout = \"{out}\"\n", "[train]\nC = \"1,10\"\n"])
def test_config_accepts_option_names_as_shown_in_help(table, ws, tmp_path):
    config = tmp_path / "occlude.toml"
    config.write_text(table.format(out=tmp_path / "out"))
    result = invoke(["--config", config, "segment", ws["frame"], "--min-range", "0"])
    assert "has no option" not in result.stderr, result.stderr


# --------------------------------------------------------------------------- real processes


def test_segment_output_under_a_file_real_process(ws, tmp_path):
    """No traceback reaches a real user's terminal."""
    proc = run_process(["segment", ws["frame"], "--out", ws["under_file"]], tmp_path)
    assert_clean_failure(proc.returncode, proc.stderr, (1,), [str(ws["under_file"])])


def test_usage_error_real_process(ws, tmp_path):
    """Exit code 2 and one Error: line naming the option, from the real process."""
    proc = run_process(["segment", ws["frame"], "--out", tmp_path / "out", "--tolerance", "-0.02"], tmp_path)
    assert_clean_failure(proc.returncode, proc.stderr, (2,), ["--tolerance", "-0.02", "occlude segment --help"])
    assert proc.stdout == "" and not (tmp_path / "out").exists()
    assert len(proc.stderr.splitlines()) == 1, proc.stderr  # no usage block before it


def test_missing_input_is_one_line_real_process(tmp_path):
    """A path that does not exist is a usage error (exit 2): one line naming it, no usage block."""
    missing = tmp_path / "no_such_frame.pcd"
    proc = run_process(["segment", missing, "--out", tmp_path / "out"], tmp_path)
    assert_clean_failure(proc.returncode, proc.stderr, (2,), [str(missing), "does not exist"])
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert not (tmp_path / "out").exists()


def test_text_pcd_real_process(ws, tmp_path):
    proc = run_process(["info", ws["text_pcd"]], tmp_path)
    assert_clean_failure(proc.returncode, proc.stderr, (1,), [str(ws["text_pcd"])])
    assert len(proc.stderr.splitlines()) == 1, proc.stderr


def test_ingest_truncated_mcap_is_one_line_real_process(ws, tmp_path):
    proc = run_process(["ingest", ws["truncated_mcap"], "--out", tmp_path / "out"], tmp_path)
    assert_clean_failure(proc.returncode, proc.stderr, (1,), [str(ws["truncated_mcap"]), "truncated"])
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert not (tmp_path / "out").exists()


def test_info_truncated_mcap_says_so_on_stderr_real_process(ws, tmp_path):
    proc = run_process(["info", ws["truncated_mcap"]], tmp_path)
    assert "Traceback" not in proc.stderr
    assert str(ws["truncated_mcap"]) in proc.stderr and "truncated" in proc.stderr, proc.stderr
    assert proc.returncode == 1  # a damaged file fails, as an unreadable one among several does
    assert [r["path"] for r in json.loads(proc.stdout)] == [str(ws["truncated_mcap"])]  # still described


# --------------------------------------------------------------------------- outputs of failed runs


@pytest.mark.parametrize("command", ["segment", "classify"])
def test_rerun_after_fixing_a_bad_frame_succeeds(command, ws, tmp_path):
    good, bad = tmp_path / "a.pcd", tmp_path / "b.pcd"
    good.write_bytes(ws["frame"].read_bytes())
    bad.write_text("hello world\n")
    model = [ws["model"]] if command == "classify" else []
    args = [command, *model, good, bad, "--out", tmp_path / "out", "--min-range", "0"]
    result = invoke(args)
    assert_clean_failure(result.exit_code, result.stderr, (1,), [str(bad)], result.exception)
    bad.write_bytes(ws["frame"].read_bytes())  # the user fixes the file and runs the same command
    result = invoke(args)
    assert result.exit_code == 0, result.stderr


def test_train_report_on_the_model_path_is_refused(ws, tmp_path):
    model = tmp_path / "m.npz"
    result = invoke(["train", ws["data"], "--model", model, "--report", model, *KNN, "--C", "1", "--gamma", "0.1"])
    assert_clean_failure(result.exit_code, result.stderr, (2,), [str(model)], result.exception)
    assert not model.exists()


def test_classify_mcap_is_not_left_when_a_frame_fails(ws, tmp_path):
    mcap = tmp_path / "results.mcap"
    result = invoke(["classify", ws["model"], ws["frame"], ws["text_pcd"], "--out", tmp_path / "out",
                     "--mcap", mcap, "--min-range", "0"])
    assert_clean_failure(result.exit_code, result.stderr, (1,), [str(ws["text_pcd"])], result.exception)
    assert not mcap.exists() and not list(tmp_path.glob(".results.mcap*"))


def test_evaluate_on_classes_the_model_does_not_know_warns(ws, tmp_path):
    dataset = tmp_path / "other"
    for view in ("v0", "v1"):
        dst = dataset / "mug" / "mug0" / f"{view}.pcd"
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes((ws["data"] / "ball" / "ball0" / f"{view}.pcd").read_bytes())
    proc = run_process(["evaluate", ws["model"], dataset, "--out", tmp_path / "out"], tmp_path)
    assert "Traceback" not in proc.stderr
    assert "mug" in proc.stderr, proc.stderr


# --------------------------------------------------------------------------- recipes and the demo


def _recipe_with(ws, tmp_path: Path, old: str, new: str) -> Path:
    text = ws["recipe"].read_text()
    assert old in text
    path = tmp_path / "recipe.toml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize("old,new,word", [("steps = 120", "stepz = 120", "stepz"),
                                          ("spacing_m = 0.10", "spacing_m = -0.10", "spacing_m")])
def test_simulate_recipe_mistake_names_the_recipe(old, new, word, ws, tmp_path):
    recipe = _recipe_with(ws, tmp_path, old, new)
    out = tmp_path / "out"
    result = invoke(["simulate", "--recipe", recipe, "--out", out, "--steps", "1", "--width", "32",
                     "--height", "24"])
    assert_clean_failure(result.exit_code, result.stderr, (1, 2), [str(recipe), word], result.exception)
    assert not out.exists()


def _tiny_demo_recipes(tmp_path: Path, instances: int, width: int, height: int) -> Path:
    folder = tmp_path / "recipes"
    folder.mkdir()
    (folder / "paper6_train.toml").write_text(
        TINY_TRAIN_RECIPE.format(instances=instances, width=width, height=height))
    return folder  # no paper6.toml: the run recipe is missing


def test_demo_with_missing_run_recipe_leaves_nothing(tmp_path):
    recipes = _tiny_demo_recipes(tmp_path, instances=2, width=96, height=72)
    out = tmp_path / "out"
    result = invoke(["demo", "--out", out, "--recipes", recipes])
    assert_clean_failure(result.exit_code, result.stderr, (1,), ["paper6.toml"], result.exception)
    assert not out.exists() or not any(out.iterdir()), sorted(out.rglob("*"))


def test_demo_with_too_small_training_set_is_one_line(tmp_path):
    recipes = _tiny_demo_recipes(tmp_path, instances=1, width=64, height=48)
    result = invoke(["demo", "--out", tmp_path / "out", "--recipes", recipes])
    assert_clean_failure(result.exit_code, result.stderr, (1,), [], result.exception)
