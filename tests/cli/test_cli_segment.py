"""`occlude segment`: labeled PCD output, JSON summary, ground-truth scores, config and flags,
refusal to overwrite, and the PCL milk scene against CORE's clusters."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.pcd import read_pcd, write_pcd


def _grid(lo, hi, step=0.01):
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _scene_file(path):
    """A labeled scene: table plane (label 1) at z = 1.5 m, three boxes (labels 20, 30, 40)
    in front of it, NaN returns (label 0), organized as rows of 50. Returns the truth labels."""
    parts = [
        (1, _grid((-0.4, -0.3, 1.5), (0.4, 0.3, 1.5))),
        (20, _grid((-0.35, -0.1, 1.3), (-0.2, 0.1, 1.42))),
        (30, _grid((-0.05, -0.1, 1.35), (0.05, 0.0, 1.42))),
        (40, _grid((0.15, -0.1, 1.38), (0.22, -0.04, 1.44))),
    ]
    pts = np.concatenate([p for _, p in parts])
    labels = np.concatenate([np.full(len(p), v, dtype=np.uint32) for v, p in parts])
    pad = (-len(pts)) % 50
    pts = np.concatenate([pts, np.full((pad, 3), np.nan)]).astype(np.float32)
    labels = np.concatenate([labels, np.zeros(pad, dtype=np.uint32)])
    cloud = PointCloud(points=pts, fields={"label": labels}, shape=(len(pts) // 50, 50))
    write_pcd(path, cloud, encoding="binary")
    return labels


def _run(*args: str):
    return CliRunner().invoke(cli, list(args))


def test_segment_writes_labeled_clouds_and_scores(tmp_path):
    src = tmp_path / "scene.pcd"
    truth = _scene_file(src)
    out = tmp_path / "out"
    result = _run(
        "segment", str(src), "--out", str(out), "--min-size", "50",
        "--truth-field", "label", "--background", "0-9",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    (entry,) = summary["files"]
    sizes = {v: int((truth == v).sum()) for v in (20, 30, 40)}
    assert [c["point_count"] for c in entry["clusters"]] == sorted(sizes.values(), reverse=True)
    assert summary["overall_score"]["iou80"]["recall"] == 1.0
    assert summary["overall_score"]["merges"] == 0 and summary["overall_score"]["splits"] == 0
    assert set(entry["timings_s"]) >= {"read", "crop", "plane", "cluster", "write", "total"}

    labeled = read_pcd(out / "scene.clusters.pcd")
    assert labeled.shape == (len(truth) // 50, 50)
    np.testing.assert_array_equal(labeled.field("label"), truth)  # input fields kept
    cluster = labeled.field("cluster")
    assert cluster.dtype == np.int32
    assert (cluster[truth < 10] == -1).all()
    for v in (20, 30, 40):  # one cluster per object, all its points
        assert len(set(cluster[truth == v])) == 1 and cluster[truth == v][0] >= 0
    # Centroid reported = mean of that object's points.
    c0 = entry["clusters"][0]
    obj = next(v for v in sizes if sizes[v] == c0["point_count"])
    np.testing.assert_allclose(
        c0["centroid_m"],
        read_pcd(src).points[truth == obj].astype(np.float64).mean(axis=0),
        atol=1e-7,
    )


def test_refuses_to_overwrite(tmp_path):
    src = tmp_path / "scene.pcd"
    _scene_file(src)
    out = tmp_path / "out"
    assert _run("segment", str(src), "--out", str(out)).exit_code == 0
    again = _run("segment", str(src), "--out", str(out))
    assert again.exit_code == 2 and "exists" in again.output and "--overwrite" in again.output
    assert _run("segment", str(src), "--out", str(out), "--overwrite").exit_code == 0


def test_config_applies_and_flags_override(tmp_path):
    src = tmp_path / "scene.pcd"
    _scene_file(src)
    config = tmp_path / "occlude.toml"
    config.write_text("[segment]\nmin-size = 100000\nmax-size = 0\n")
    from_config = _run("--config", str(config), "segment", str(src), "--out", str(tmp_path / "a"))
    assert from_config.exit_code == 0, from_config.output
    assert json.loads(from_config.stdout)["params"]["min_cluster_size"] == 100000
    assert json.loads(from_config.stdout)["files"][0]["clusters"] == []
    flagged = _run(
        "--config",
        str(config),
        "segment",
        str(src),
        "--out",
        str(tmp_path / "b"),
        "--min-size",
        "50",
    )
    assert flagged.exit_code == 0, flagged.output
    assert len(json.loads(flagged.stdout)["files"][0]["clusters"]) == 3


def test_bad_inputs_fail_cleanly(tmp_path):
    src = tmp_path / "scene.pcd"
    _scene_file(src)
    missing = _run("segment", str(src), "--out", str(tmp_path / "o"), "--truth-field", "nope")
    assert missing.exit_code == 1 and "nope" in missing.output and "scene.pcd" in missing.output
    assert "Traceback" not in missing.output
    swapped = _run(
        "segment", str(src), "--out", str(tmp_path / "o"), "--min-range", "2", "--max-range", "1"
    )
    assert swapped.exit_code == 2 and "max_range_m" in swapped.output
    bad_bg = _run(
        "segment",
        str(src),
        "--out",
        str(tmp_path / "o"),
        "--truth-field",
        "label",
        "--background",
        "x",
    )
    assert bad_bg.exit_code == 2


def test_milk_scene_matches_core_via_cli(tmp_path, shared_data, shared_reference):
    src = shared_data("pcl/milk_cartoon_all_small_clorox.pcd")
    result = _run(
        "segment", str(src), "--out", str(tmp_path),
        "--min-range", "0", "--max-range", "1.5", "--plane-distance", "0.015",
        "--tolerance", "0.05", "--min-size", "500", "--max-size", "75000",
        "--method", "euclidean", "--plane-selection", "dominant",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert len(json.loads(result.stdout)["files"][0]["clusters"]) == 3
    cluster = read_pcd(tmp_path / "milk_cartoon_all_small_clorox.clusters.pcd").field("cluster")
    ref = [
        np.loadtxt(shared_reference(f"core_milk/milk_default_c{k}.pixels.txt"), dtype=np.int64)
        for k in range(3)
    ]
    ious = []
    for k in range(3):
        ours = set(np.flatnonzero(cluster == k).tolist())
        ious.append(max(len(ours & set(r.tolist())) / len(ours | set(r.tolist())) for r in ref))
    print(f"CLI clusters vs CORE, IoU: {ious}")
    assert min(ious) >= 0.97


def test_segment_method_flag_and_config_and_json(tmp_path):
    src = tmp_path / "scene.pcd"
    _scene_file(src)
    result = _run("segment", str(src), "--out", str(tmp_path / "a"), "--min-size", "50",
                  "--method", "auto")  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["params"]["method"] == "auto"
    (entry,) = summary["files"]
    from occlusion_cli.segment.methods import AUTO_UNORGANIZED

    # the scene file is organized but no camera's image: auto runs what it allows
    assert entry["method"] == AUTO_UNORGANIZED
    config = tmp_path / "c.toml"
    config.write_text('[segment]\nmethod = "euclidean"\nmin-size = 50\n')
    result = _run("--config", str(config), "segment", str(src), "--out", str(tmp_path / "b"))
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["files"][0]["method"] == "euclidean"
    bad = _run("segment", str(src), "--out", str(tmp_path / "c"), "--method", "nope")
    assert bad.exit_code == 2 and "nope" in bad.output


def test_labeled_output_keeps_the_input_field_order(tmp_path):
    # mOSD's files start with the label: FIELDS label x y z rgba
    src = tmp_path / "scene.pcd"
    truth = _scene_file(src)
    cloud = read_pcd(src)
    n = len(cloud)
    colored = cloud.replace(colors=np.full((n, 3), 7, dtype=np.uint8)).with_fields(
        alpha=np.full(n, 255, dtype=np.uint8)
    )
    write_pcd(src, colored, encoding="binary", field_order=["label", "x", "y", "z", "rgba"])
    from occlusion_cli.io.pcd import read_pcd_header

    assert read_pcd_header(src).fields == ("label", "x", "y", "z", "rgba")
    out = tmp_path / "out"
    result = _run("segment", str(src), "--out", str(out), "--min-size", "50")
    assert result.exit_code == 0, result.output
    target = out / "scene.clusters.pcd"
    assert read_pcd_header(target).fields == ("label", "x", "y", "z", "rgba", "cluster")
    back = read_pcd(target)
    np.testing.assert_array_equal(back.field("label"), truth)
    np.testing.assert_array_equal(back.colors, colored.colors)


def test_range_crop_warning_names_the_option(tmp_path, caplog):
    src = tmp_path / "scene.pcd"
    _scene_file(src)  # everything lies at 1.3-1.5 m
    result = _run("segment", str(src), "--out", str(tmp_path / "o"), "--min-range", "1.45",
                  "--min-size", "50")  # fmt: skip
    assert result.exit_code == 0, result.output
    (warning,) = json.loads(result.stdout)["files"][0]["warnings"]
    assert "--min-range" in warning and "min_range_m = 1.45 m" in warning
    logged = [r for r in caplog.records if r.levelname == "WARNING"]
    assert len(logged) == 1 and "range crop kept only" in logged[0].getMessage()
    assert "--min-range" in logged[0].getMessage() and str(src) in logged[0].getMessage()
    caplog.clear()
    quiet = _run("segment", str(src), "--out", str(tmp_path / "q"), "--min-size", "50")
    assert json.loads(quiet.stdout)["files"][0]["warnings"] == []
    assert not [r for r in caplog.records if "range crop" in r.getMessage()]
    far = _run("segment", str(src), "--out", str(tmp_path / "f"), "--min-range", "0",
               "--max-range", "1.3", "--min-size", "50")  # fmt: skip
    (warning,) = json.loads(far.stdout)["files"][0]["warnings"]
    assert "--max-range" in warning


def test_an_existing_cluster_field_is_said_once_an_input(tmp_path, caplog):
    """Frames that carry a 'cluster' field already (an earlier run's output given as input)
    get it replaced; the warning comes once for the input, not once a frame."""
    run = tmp_path / "run"
    run.mkdir()
    for i in range(3):
        _scene_file(run / f"frame_{i}.pcd")
        cloud = read_pcd(run / f"frame_{i}.pcd")
        write_pcd(run / f"frame_{i}.pcd", cloud.with_fields(cluster=np.zeros(len(cloud.points), dtype=np.int32)))
    result = _run("segment", str(run), "--out", str(tmp_path / "out"), "--min-size", "50")
    assert result.exit_code == 0, result.output
    said = [r.getMessage() for r in caplog.records if "existing 'cluster' field" in r.getMessage()]
    assert len(said) == 1 and "frame_0.pcd" in said[0], said
    back = read_pcd(tmp_path / "out" / "frame_2.clusters.pcd")
    assert back.field("cluster").max() >= 2  # replaced by this run's clusters, not the zeros
