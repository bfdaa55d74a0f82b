"""A simulated run recorded as a robot logs it — a ROS 1 bag and a rosbag2 .db3 folder of depth +
colour images with CameraInfo — goes through `info`, `ingest`, `segment`, `describe`,
`classify`, `replay-trajectory` and `batch` like its MCAP PointCloud2 form, with the same results (depth in 32FC1: to float precision;
16UC1 millimetres: within the quantisation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.io.frames import open_frames

ROOT = Path(__file__).resolve().parents[2]
FORMS = ("run.mcap", "run.bag", "run")  # PointCloud2 MCAP, ROS 1 bag of images, rosbag2 db3 of images


def _invoke(args: list[str]) -> dict:
    result = CliRunner().invoke(cli, ["-q", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """paper6, seed 0, 8 frames of 160x120, written by `occlude simulate` in every form: depth
    as 32FC1 metres and as 16UC1 millimetres."""
    out = {}
    for encoding in ("32FC1", "16UC1"):
        folder = tmp_path_factory.mktemp(f"sim{encoding}")
        _invoke(["simulate", "--recipe", str(ROOT / "datasets" / "paper6.toml"), "--seed", "0", "--out", str(folder),
                 "--steps", "8", "--width", "160", "--height", "120", "--mcap", "--record", "bag",
                 "--record", "rosbag2", "--depth-encoding", encoding, "--overwrite"])
        out[encoding] = folder
    return out


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    from occlusion_cli.batch import synthetic

    path = tmp_path_factory.mktemp("model") / "model.npz"
    synthetic.train_synthetic_model(path, seed=0, n_scenes=6)
    return path


def test_simulated_images_read_back_as_the_point_clouds_within_depth_quantisation(runs) -> None:
    for encoding, folder in runs.items():
        reference = list(open_frames(folder / "run.mcap"))
        for form in FORMS[1:]:
            with open_frames(folder / form) as source:
                assert source.topic == "/camera/depth/image_raw"
                clouds = list(source)
            assert len(clouds) == len(reference) == 8
            for a, b in zip(reference, clouds, strict=True):
                assert (a.stamp_ns, a.frame_id, a.shape) == (b.stamp_ns, b.frame_id, b.shape)
                np.testing.assert_array_equal(np.isfinite(a.points), np.isfinite(b.points))
                ok = np.isfinite(a.points[:, 2])
                pa, pb = a.points[ok].astype(np.float64), b.points[ok].astype(np.float64)
                if encoding == "32FC1":
                    assert np.abs(pa - pb).max() < 1e-6
                else:  # z rounded to the millimetre; x and y move with it along the pixel's ray
                    dz = np.abs(pa[:, 2] - pb[:, 2])
                    assert dz.max() <= 0.5e-3 + 1e-6
                    ray = np.abs(pa[:, :2] / pa[:, 2:3])
                    assert (np.abs(pa[:, :2] - pb[:, :2]) <= ray * dz[:, None] + 1e-6).all()
                np.testing.assert_array_equal(a.colors, b.colors)
                for name in ("label", "class_id", "cluster"):
                    np.testing.assert_array_equal(a.fields[name].astype(np.int64), b.fields[name].astype(np.int64))
                np.testing.assert_allclose(a.world_pose, b.world_pose, atol=1e-12)


def test_info_lists_the_depth_camera_as_a_cloud_source(runs) -> None:
    folder = runs["16UC1"]
    records = _invoke(["info", str(folder / "run.bag"), str(folder / "run"), str(folder / "run.mcap")])
    bag, rosbag2, mcap = records
    assert (bag["format"], rosbag2["format"], rosbag2["storage"]) == ("rosbag1", "rosbag2", "sqlite3")
    for record in (bag, rosbag2):
        assert record["messages"] == sum(t["messages"] for t in record["topics"]) and "problems" not in record
        (source,) = record["cloud_sources"]
        assert source == {"topic": "/camera/depth/image_raw", "kind": "depth image", "encoding": "16UC1",
                          "camera_info": "/camera/depth/camera_info", "color": "/camera/rgb/image_raw",
                          "color_camera_info": "/camera/rgb/camera_info", "rectified": False,
                          "fields": {n: f"/camera/fields/{n}" for n in ("class_id", "cluster", "label")},
                          "width": 160, "height": 120}
    assert mcap["cloud_sources"] == [{"topic": "/camera/depth/points", "kind": "points"}]
    result = CliRunner().invoke(cli, ["info", "--table", str(folder / "run.bag")])
    assert result.exit_code == 0 and "depth image" in result.stdout


def test_ingest_of_the_bag_gives_the_frames_and_poses_of_the_point_cloud_recording(runs, tmp_path) -> None:
    folder = runs["32FC1"]
    from_mcap = _invoke(["ingest", str(folder / "run.mcap"), "--out", str(tmp_path / "a")])
    from_bag = _invoke(["ingest", str(folder / "run.bag"), "--out", str(tmp_path / "b")])
    assert from_mcap["frames"] == from_bag["frames"] == 8 and from_bag["poses"] == 8
    a = (tmp_path / "a" / "poses.csv").read_text().splitlines()
    b = (tmp_path / "b" / "poses.csv").read_text().splitlines()
    assert a == b
    clouds_a, clouds_b = list(open_frames(tmp_path / "a")), list(open_frames(tmp_path / "b"))
    for ca, cb in zip(clouds_a, clouds_b, strict=True):
        ok = np.isfinite(ca.points[:, 2])
        assert np.abs(ca.points[ok] - cb.points[ok]).max() < 1e-6
        np.testing.assert_array_equal(ca.world_pose, cb.world_pose)


def _numbers(tree, path=""):
    """Every number of a JSON tree by its path."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _numbers(v, f"{path}/{k}")
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield path, float(tree)


def test_segment_describe_and_classify_take_the_bags(runs, model, tmp_path) -> None:
    folder = runs["32FC1"]
    per_form = {}
    for form in FORMS:
        name = form.replace(".", "_")
        seg = _invoke(["segment", str(folder / form), "--out", str(tmp_path / f"seg_{name}")])
        desc = _invoke(["describe", str(folder / form), "--out", str(tmp_path / f"{name}.csv")])
        cls = _invoke(["classify", str(model), str(folder / form), "--out", str(tmp_path / f"cls_{name}")])
        per_form[form] = (
            [len(f["clusters"]) for f in seg["files"]],
            desc["segments"] if "segments" in desc else (tmp_path / f"{name}.csv").read_text().count("\n"),
            [[s["class"] for s in f["segments"]] for f in cls["frames"]],
        )
        assert len(seg["files"]) == 8
    assert per_form["run.bag"] == per_form["run"] == per_form["run.mcap"]
    assert sum(per_form["run.mcap"][0]) > 10


@pytest.mark.slow
def test_replay_and_batch_give_the_results_of_the_point_cloud_recording(runs, model, tmp_path) -> None:
    # replay-trajectory: the law recomputed on every frame, compared with the logged commands
    for encoding, folder in runs.items():
        reference = dict(_numbers(_invoke(["replay-trajectory", str(folder / "run.mcap")])))
        for form in FORMS[1:]:
            got = dict(_numbers(_invoke(["replay-trajectory", str(folder / form)])))
            assert got.keys() == reference.keys()
            worst = max(abs(got[k] - reference[k]) for k in got)
            # 32FC1: float rounding only; 16UC1: commands within 2e-3, circle metrics within 1 cm
            assert worst < (1e-6 if encoding == "32FC1" else 1e-2), (encoding, form, worst)
            assert got["/commands/compared_frames"] == reference["/commands/compared_frames"] == 8
    # batch: segments, classes and fused objects per recording
    folder = runs["32FC1"]
    out = tmp_path / "batch"
    summary = _invoke(["batch", *(str(folder / f) for f in FORMS), "--model", str(model), "--out", str(out),
                       "--workers", "1", "--no-progress"])
    assert summary["failed"] == 0
    catalog = {Path(r["input_path"]).name: r for r in pq.read_table(out / "catalog.parquet").to_pylist()}
    tables = {name: {t: pq.read_table(out / "recordings" / Path(row["output_dir"]).name / f"{t}.parquet").to_pydict()
                     for t in ("frames", "segments", "objects")} for name, row in catalog.items()}
    reference = tables["run.mcap"]
    assert len(reference["segments"]["segment_id"]) > 10 and len(reference["objects"]["label"]) > 0
    for form in FORMS[1:]:
        got = tables[form]
        for table in ("frames", "segments", "objects"):
            assert got[table].keys() == reference[table].keys()
            for column, values in reference[table].items():
                if column == "descriptor":  # log of near-zero eigenvalues: see the classes instead
                    continue
                theirs = got[table][column]
                if values and isinstance(values[0], float):
                    # positions to float rounding; class probabilities within 0.02: a near-singular
                    # descriptor turns rounding into up to 0.011 (60-frame run, bench_bags.py)
                    tolerance = 0.02 if column.startswith("prob_") or column == "confidence" else 1e-6
                    np.testing.assert_allclose(theirs, values, atol=tolerance, err_msg=f"{form} {table}.{column}")
                else:
                    assert theirs == values, f"{form} {table}.{column}"
