"""describe / train / evaluate / classify through the real click group, on data made in tmp_path."""

from __future__ import annotations

import csv
import json

import numpy as np
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.pcd import read_pcd, write_pcd

# the paper's descriptor (45 numbers), with cheap normals
NORMALS = ["--features", "xyz,rgb,normals", "--normal-method", "knn", "--normal-k", "10"]


def ball(rng, centre, radius, n=400):
    d = rng.normal(size=(n, 3))
    return np.asarray(centre) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def slab(rng, centre, size, n=400):
    return np.asarray(centre) + rng.uniform(-0.5, 0.5, size=(n, 3)) * np.asarray(size)


def object_cloud(rng, kind, centre):
    pts = ball(rng, centre, 0.04) if kind == "ball" else slab(rng, centre, [0.08, 0.08, 0.01])
    colour = (220, 40, 40) if kind == "ball" else (40, 40, 220)
    cols = np.clip(rng.normal(colour, 8, size=(len(pts), 3)), 0, 255).astype(np.uint8)
    return pts.astype(np.float32), cols


def make_folder_dataset(root, seed=0):
    rng = np.random.default_rng(seed)
    for kind in ("ball", "slab"):
        for inst in range(3):
            for view in range(3):
                pts, cols = object_cloud(rng, kind, rng.normal([0, 0, 1.0], 0.1))
                write_pcd(root / kind / f"{kind}{inst}" / f"v{view}.pcd", PointCloud(pts, colors=cols))


def make_frame(path, seed=1):
    """A table plane at y = 0.2 (camera y down) with one ball and one slab standing on it."""
    rng = np.random.default_rng(seed)
    g = rng.uniform(-0.4, 0.4, size=(6000, 2))
    table = np.c_[g[:, 0], np.full(len(g), 0.2), 1.0 + g[:, 1]].astype(np.float32)
    table_cols = np.full((len(table), 3), 128, np.uint8)
    b, bc = object_cloud(rng, "ball", [-0.15, 0.15, 1.0])
    s, sc = object_cloud(rng, "slab", [0.15, 0.185, 1.0])
    write_pcd(path, PointCloud(np.vstack([table, b, s]), colors=np.vstack([table_cols, bc, sc])))
    return len(table), len(b)


def run(args):
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    return result


def test_describe_train_evaluate_classify(tmp_path):
    data = tmp_path / "data"
    make_folder_dataset(data)
    table = tmp_path / "table.csv"
    r = run(["describe", str(data), "--out", str(table), *NORMALS])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["n_segments"] == 18 and summary["class_counts"] == {"ball": 9, "slab": 9}
    rows = list(csv.reader(table.open()))
    assert rows[0][:6] == ["id", "class", "group", "instance", "source", "physical"] and len(rows[0]) == 6 + 45
    assert len(rows) == 19 and all(np.isfinite(float(v)) for v in rows[1][6:])
    # nothing is overwritten without --overwrite
    r = run(["describe", str(data), "--out", str(table), *NORMALS])
    assert r.exit_code == 2 and "--overwrite" in r.output

    model = tmp_path / "model.npz"
    report_file = tmp_path / "cv.json"
    r = run(["train", str(data), "--model", str(model), "--report", str(report_file), *NORMALS,
             "--C", "1,10", "--gamma", "0.01,0.1"])
    assert r.exit_code == 0, r.output
    report = json.loads(r.stdout)
    assert report["protocol"] == {"kind": "leave-one-group-out", "n_splits": 6}
    assert report["search_space"]["C"] == [1.0, 10.0] and len(report["results"]) == 4
    assert report["best_score"] > 0.9  # red spheres vs blue slabs are easy
    assert json.loads(report_file.read_text())["best_params"] == report["best_params"]

    test_data = tmp_path / "test"
    make_folder_dataset(test_data, seed=7)
    out = tmp_path / "eval"
    r = run(["evaluate", str(model), str(test_data), "--out", str(out)])
    assert r.exit_code == 0, r.output
    metrics = json.loads(r.stdout)
    assert metrics["accuracy"] > 0.9 and metrics["per_class"]["ball"]["support"] == 9
    assert (out / "confusion.png").exists() and (out / "confusion.csv").read_text().startswith("true\\predicted")
    r = run(["evaluate", str(model), str(test_data), "--out", str(out), "--protocol", "group", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["protocol"] == "leave-one-group-out"

    frame = tmp_path / "frame.pcd"
    n_table, n_ball = make_frame(frame)
    results_mcap = tmp_path / "cls" / "results.mcap"
    r = run(["classify", str(model), str(frame), "--out", str(tmp_path / "cls"), "--min-range", "0",
             "--tolerance", "0.02", "--min-size", "100", "--mcap", str(results_mcap)])
    assert r.exit_code == 0, r.output
    result = json.loads(r.stdout)
    segs = result["frames"][0]["segments"]
    assert len(segs) == 2
    by_x = sorted(segs, key=lambda s: s["centroid_m"][0])
    assert [s["class"] for s in by_x] == ["ball", "slab"]
    assert all(0.5 < s["probability"] <= 1 for s in segs)
    labelled = read_pcd(tmp_path / "cls" / "frame.classified.pcd")
    cls = labelled.field("class")
    assert (cls[n_table:n_table + n_ball] == result["classes"].index("ball")).mean() > 0.95
    assert set(np.unique(labelled.field("cluster")[:n_table]).tolist()) <= {-1}
    # the same results for Foxglove: one SceneUpdate whose text labels name the predicted classes
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    with open(results_mcap, "rb") as fh:
        updates = [SceneUpdate.FromString(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/occlude/scene"])]
    assert len(updates) == 1
    texts = sorted(t.text for e in updates[0].entities for t in e.texts)
    assert texts == sorted(f"{s['id']}: {s['class']} {s['probability']:.2f}" for s in segs)
    # a colour model on a frame without colours: one line naming the frame
    grey = tmp_path / "grey.pcd"
    write_pcd(grey, PointCloud(read_pcd(frame).points))
    r = CliRunner().invoke(cli, ["classify", str(model), str(grey), "--out", str(tmp_path / "cls"), "--min-range", "0"])
    assert r.exit_code == 1 and "grey.pcd" in r.output and "colour" in r.output and "Traceback" not in r.output


def test_missing_and_garbage_model_files_fail_cleanly(tmp_path):
    r = run(["evaluate", str(tmp_path / "missing.npz"), str(tmp_path), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "missing.npz" in r.output  # click: path does not exist
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    r = CliRunner().invoke(cli, ["classify", str(bad), str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "bad.npz" in r.output and "Traceback" not in r.output


def test_describe_frames_segments_them_like_segment(tmp_path):
    from occlusion_cli.features.spd import expm_sym, unvectorize

    frame = tmp_path / "frame.pcd"
    make_frame(frame)
    seg_flags = ["--min-range", "0", "--tolerance", "0.02", "--min-size", "100"]
    r = run(["segment", str(frame), "--out", str(tmp_path / "seg"), *seg_flags])
    assert r.exit_code == 0, r.output
    labelled = read_pcd(tmp_path / "seg" / "frame.clusters.pcd")
    cluster = labelled.field("cluster")
    n_clusters = len(json.loads(r.stdout)["files"][0]["clusters"])
    assert n_clusters == 2

    table = tmp_path / "frame.csv"
    r = run(["describe", str(frame), "--out", str(table), *NORMALS, *seg_flags])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["n_segments"] == 2 and summary["frames"][0]["n_clusters"] == 2
    rows = list(csv.DictReader(table.open()))
    assert [row["instance"] for row in rows] == ["frame:0", "frame:1"]
    assert all(row["class"] == "" and row["group"] == "frame" and row["source"] == str(frame) for row in rows)
    # The row of cluster k is the descriptor of the points `segment` labels k: its position and
    # colour blocks are numpy's covariance of those points (the clip regulariser leaves a
    # segment that varies more than 1 mm / one 8-bit step in every direction as it is).
    for k, row in enumerate(rows):
        cov = expm_sym(unvectorize(np.array([float(row[f"v{i}"]) for i in range(45)])))
        members = cluster == k
        xyz = labelled.points[members].astype(np.float64)
        rgb = labelled.colors[members].astype(np.float64)
        np.testing.assert_allclose(cov[:3, :3], np.cov(xyz, rowvar=False), rtol=1e-6)
        np.testing.assert_allclose(cov[3:6, 3:6], np.cov(rgb, rowvar=False), rtol=1e-6)

    # the segmentation options act: no cluster this large, an empty table with its header
    r = run(["describe", str(frame), "--out", str(table), "--overwrite", *NORMALS, *seg_flags, "--min-size", "100000",
             "--max-size", "0"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["n_segments"] == 0
    assert table.read_text().splitlines()[0].startswith("id,class,group,instance,source,physical,v0,")
    assert len(table.read_text().splitlines()) == 1


def test_describe_refuses_what_it_cannot_do(tmp_path):
    data = tmp_path / "data"
    make_folder_dataset(data)
    frame = tmp_path / "frame.pcd"
    make_frame(frame)
    out = str(tmp_path / "t.csv")
    r = run(["describe", str(data), "--out", out, "--min-range", "0"])
    assert r.exit_code == 2 and "--min-range" in r.output and "frames" in r.output
    r = run(["describe", str(data), str(frame), "--out", out])
    assert r.exit_code == 2 and "not both" in r.output
    grey = tmp_path / "grey.pcd"
    write_pcd(grey, PointCloud(read_pcd(frame).points))  # no colours, the paper's features use them
    r = CliRunner().invoke(cli, ["describe", str(grey), "--out", out, "--min-range", "0",
                                 "--features", "xyz,rgb,normals"])
    assert r.exit_code == 1 and "grey.pcd" in r.output and "colour" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "t.csv").exists()


def test_classify_refuses_two_frames_with_one_output(tmp_path):
    for sub in ("a", "b"):
        make_frame(tmp_path / sub / "frame.pcd")
    model = tmp_path / "model.npz"
    model.write_bytes(b"not read: the outputs are checked first")
    r = run(["classify", str(model), str(tmp_path / "a" / "frame.pcd"), str(tmp_path / "b" / "frame.pcd"),
             "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "would both be written" in r.output
    assert not (tmp_path / "out").exists()


def test_default_descriptor_trained_and_evaluated_by_physical_object(tmp_path):
    """Scenes that repeat four physical objects (two balls, two slabs), named in the manifest:
    train's default search keeps each object on one side (grouped_by physical objects), the
    model file records the new settings, and evaluate --protocol object reports intervals,
    calibration and a reliability diagram."""
    rng = np.random.default_rng(3)
    objects = [("ball", "ball_a", 0.03), ("ball", "ball_b", 0.05), ("slab", "slab_a", 0.06), ("slab", "slab_b", 0.09)]
    text = 'object_labels = "mosd"\n'
    for s in range(4):
        pts, cols, labels, names = [], [], [], {}
        for k, (kind, name, size) in enumerate(objects):
            if (s + k) % 4 == 3:  # each scene shows three of the four objects
                continue
            centre = [-0.3 + 0.2 * k, 0.0, 1.0]
            p = ball(rng, centre, size) if kind == "ball" else slab(rng, centre, [size, size, 0.01])
            pts.append(p)
            cols.append(np.full((len(p), 3), 120, np.uint8))
            labels.append(np.full(len(p), 10 * (k + 1), np.uint32))
            names[str(k + 1)] = name
        write_pcd(tmp_path / f"s{s}.pcd", PointCloud(np.vstack(pts).astype(np.float32), colors=np.vstack(cols),
                                                     fields={"label": np.concatenate(labels)}))
        physical = ", ".join(f'"{k}" = "{v}"' for k, v in names.items())
        classes = ", ".join(f'"{k}" = "{objects[int(k) - 1][0]}"' for k in names)
        text += f'[[scene]]\nfile = "s{s}.pcd"\nobjects = {{ {classes} }}\nphysical = {{ {physical} }}\n'
    manifest = tmp_path / "m.toml"
    manifest.write_text(text)
    model = tmp_path / "m.npz"
    r = run(["train", str(manifest), "--model", str(model), "--normal-method", "knn", "--normal-k", "10",
             "--C", "1,100", "--gamma", "0.01,1", "--block-weights", "0,1"])
    assert r.exit_code == 0, r.output
    report = json.loads(r.stdout)
    assert report["grouped_by"] == "physical objects" and report["n_physical_objects"] == 4
    assert report["protocol"] == {"kind": "leave-one-group-out", "n_splits": 4}
    assert set(report["best_params"]) == {"C", "gamma", "block_weight"}
    with np.load(model, allow_pickle=False) as archive:
        manifest_json = json.loads(archive["manifest"].tobytes().decode())
    assert manifest_json["format_version"] == 2
    assert manifest_json["descriptor"]["regulariser"] == "clip"
    assert manifest_json["descriptor"]["blocks"] == [["nx", "ny", "nz"], ["x", "y", "z", "nx", "ny", "nz"]]
    assert manifest_json["estimator"]["block_sizes"] == [6, 21]
    assert manifest_json["estimator"]["block_weight"] == report["best_params"]["block_weight"]
    assert manifest_json["estimator"]["probability_cv_grouped"] is True
    out = tmp_path / "eval"
    r = run(["evaluate", str(model), str(manifest), "--out", str(out), "--protocol", "object"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["protocol"] == "leave-one-object-out" and summary["intervals"]["n_units"] == 4
    assert 0.0 <= summary["calibration"]["brier"] <= 2.0
    assert (out / "reliability.png").read_bytes()[:4] == b"\x89PNG"


def test_gamma_as_multiples_of_the_scale_gamma(tmp_path):
    """--gamma-scale 1: the model's gamma is scikit-learn's "scale" of the training vectors,
    1 / (n_features * var), computed here from the descriptor table; --gamma with it is refused."""
    data = tmp_path / "data"
    make_folder_dataset(data)
    table = tmp_path / "table.csv"
    knn = NORMALS[2:]
    assert run(["describe", str(data), "--out", str(table), "--features", "xyz,normals", *knn]).exit_code == 0
    rows = list(csv.reader(table.open()))
    X = np.array([[float(v) for v in row[6:]] for row in rows[1:]])
    model = tmp_path / "m.npz"
    report = tmp_path / "r.json"
    r = run(["train", str(data), "--model", str(model), "--report", str(report), "--features", "xyz,normals",
             *knn, "--cv", "group", "--C", "10", "--gamma-scale", "1"])
    assert r.exit_code == 0, r.output
    chosen = json.loads(report.read_text())
    assert np.isclose(chosen["best_params"]["gamma"], 1.0 / (X.shape[1] * X.var()), rtol=1e-6)
    r = run(["train", str(data), "--model", str(tmp_path / "m2.npz"), "--gamma", "0.1", "--gamma-scale", "1"])
    assert r.exit_code == 2 and "--gamma-scale" in r.output


def organized_frame(path, h=120, w=160, f=150.0):
    """An organized pinhole frame: a floor (camera y down, 0.25 m below) and a box on it."""
    v, u = np.mgrid[0:h, 0:w]
    ray = np.stack([(u - (w - 1) / 2) / f, (v - (h - 1) / 2) / f, np.ones((h, w))], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ray[..., 1] > 1e-6, 0.25 / ray[..., 1], np.inf)
        # the box's front face z = 0.9, |x| <= 0.08, 0.1 <= y <= 0.25
        tb = 0.9 / ray[..., 2]
    pb = ray * tb[..., None]
    front = (np.abs(pb[..., 0]) <= 0.08) & (pb[..., 1] >= 0.1) & (pb[..., 1] <= 0.25)
    t = np.where(front & (tb < t), tb, t)
    t = np.where(t < 3.0, t, np.nan)
    rng = np.random.default_rng(0)
    pts = (ray * (t * (1 + rng.normal(0, 0.001, t.shape)))[..., None]).reshape(-1, 3).astype(np.float32)
    write_pcd(path, PointCloud(pts, shape=(h, w)))


def test_describe_grid_radius_without_lattice_equals_radius_normals(tmp_path):
    """--normal-method grid-radius --normal-sample 0 --normal-centre-step 1 finds radius normals'
    neighbourhood through the image: the descriptors equal those made with open3d's radius
    normals."""
    frame = tmp_path / "frame.pcd"
    organized_frame(frame)
    rows = {}
    for name, opts in (("radius", ["--normal-method", "radius"]),
                       ("grid-radius", ["--normal-method", "grid-radius", "--normal-sample", "0",
                                        "--normal-centre-step", "1"]),
                       ("sampled", ["--normal-method", "grid-radius", "--normal-centre-step", "2",
                                    "--normal-share-within", "inf"])):
        out = tmp_path / f"{name}.csv"
        r = run(["describe", str(frame), "--out", str(out), "--min-range", "0", "--features", "xyz,normals",
                 "--min-size", "50", *opts])
        assert r.exit_code == 0, r.output
        rows[name] = np.array([[float(v) for v in row[6:]] for row in list(csv.reader(out.open()))[1:]])
    assert len(rows["radius"]) >= 1
    assert np.allclose(rows["grid-radius"], rows["radius"], atol=1e-6)
    # the lattice and shared block normals are another (nearby) descriptor
    assert rows["sampled"].shape == rows["radius"].shape
    assert not np.allclose(rows["sampled"], rows["radius"], atol=1e-6)


def test_train_with_support_height_searches_its_weight_and_classify_uses_the_frames_plane(tmp_path):
    """--support-height: training views with views.csv train a model whose descriptor says so;
    its block weight is searched over the height's own grid; classify describes a frame with
    the plane it segmented; a folder without views.csv is one clear error."""
    from occlusion_cli.learn.estimator import SUPPORT_HEIGHT_BLOCK_WEIGHTS
    from occlusion_cli.sim.objects import class_names, make_object
    from occlusion_cli.sim.run import ViewSampling, write_training_views
    from occlusion_cli.sim.sensor import XtionSensor

    data = tmp_path / "views"
    rng = np.random.default_rng(8)
    objs = [make_object(c, rng, f"{c}_{j:03d}") for c in ("mug", "paper_towel_roll") for j in range(2)]
    write_training_views(objs, class_names(), XtionSensor(width=160, height=120), ViewSampling(n_views=3), 2, data)
    model, report = tmp_path / "m.npz", tmp_path / "r.json"
    geometry = ["--features", "xyz,normals", "--normal-method", "grid-segment"]
    r = run(["train", str(data), "--model", str(model), "--report", str(report), *geometry, "--support-height",
             "--cv", "group", "--C", "10", "--gamma-scale", "1"])
    assert r.exit_code == 0, r.output
    chosen = json.loads(report.read_text())
    assert chosen["descriptor"]["support_height"] is True
    assert sorted({row["block_weight"] for row in chosen["results"]}) == list(SUPPORT_HEIGHT_BLOCK_WEIGHTS)
    frame = tmp_path / "frame.pcd"
    make_frame(frame)
    r = run(["classify", str(model), str(frame), "--out", str(tmp_path / "cls"), "--min-range", "0"])
    assert r.exit_code == 0, r.output
    (data / "views.csv").unlink()
    r = CliRunner().invoke(cli, ["train", str(data), "--model", str(tmp_path / "m2.npz"), *geometry,
                                 "--support-height"])
    assert r.exit_code == 1 and "support plane" in r.output and "view_000.pcd" in r.output
    assert len(r.output.strip().splitlines()) == 1 and not (tmp_path / "m2.npz").exists()
