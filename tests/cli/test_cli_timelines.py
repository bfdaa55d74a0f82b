"""Results that line up with their source: `classify --mcap` and `batch --mcap` on the real
Ouster (ROS 1) and rosbag2 (ROS 2) recordings, and `classify --mcap` on PCD frames with a
poses table, give one result per source cloud with the source message's log time, the cloud's
header stamp and its frame_id, so that Foxglove shows both files on one timeline.

Truth: both files read with the mcap library and its ROS decoders (not occlude's reader); the
poses table the test wrote.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli

OUSTER = "mcap/ouster_os1_64_ros1.mcap"
RESULT_TOPICS = ("/occlude/segments", "/occlude/classes", "/occlude/scene")


@pytest.fixture(scope="module")
def geometry_model(tmp_path_factory) -> Path:
    """A box-vs-cylinder model on xyz + normals (lidar clouds have no colour)."""
    from occlusion_cli.batch import synthetic
    from occlusion_cli.features.covariance import DescriptorConfig, describe, parse_features
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import save_model, training_set_sha256

    rng = np.random.default_rng(0)
    config = DescriptorConfig(features=parse_features("xyz,normals"))
    vectors, names = [], []
    for _ in range(3):
        objects = synthetic.random_scene(rng, n_objects=4)
        cloud = synthetic.render_frame(objects, rng)
        labels = cloud.field("label").astype(np.int64) - 1
        ids, vecs = describe(cloud, labels, config, normal_support=labels >= 0)
        vectors.append(vecs)
        names += [objects[i].kind for i in ids]
    X, y = np.vstack(vectors), np.array(names)
    path = tmp_path_factory.mktemp("model") / "geometry.npz"
    save_model(path, LogEuclideanSVC(random_state=0).fit(X, y), config, training_set_sha256(X, y))
    return path


def _source_clouds(path: Path) -> list[tuple[int, int, str]]:
    """(log time, header stamp, frame_id) of every point cloud of a recording, by the mcap
    library and its ROS decoders."""
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory as Ros1
    from mcap_ros2.decoder import DecoderFactory as Ros2

    out = []
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[Ros1(), Ros2()])
        for schema, _channel, message, decoded in reader.iter_decoded_messages():
            if schema is None or not schema.name.endswith("PointCloud2"):
                continue
            stamp = decoded.header.stamp
            ns = (stamp.secs * 10**9 + stamp.nsecs) if hasattr(stamp, "secs") else stamp.sec * 10**9 + stamp.nanosec
            out.append((message.log_time, ns, decoded.header.frame_id))
    return out


def _results(path: Path) -> dict[str, list[tuple[int, int, str]]]:
    """Per result topic: (log time, message timestamp, frame_id) by the mcap library with the
    official Foxglove protobuf schemas (CRCs checked)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, list[tuple[int, int, str]]] = {t: [] for t in RESULT_TOPICS}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()], validate_crcs=True)
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.topic == "/occlude/scene":
                entities = list(decoded.entities)
                frame = entities[0].frame_id if entities else None
                ts = decoded.deletions[0].timestamp.ToNanoseconds()
            else:
                frame, ts = decoded.frame_id, decoded.timestamp.ToNanoseconds()
            out[channel.topic].append((message.log_time, ts, frame))
    return out


def _check_overlay(results: dict[str, list[tuple[int, int, str]]], source: list[tuple[int, int, str]]) -> None:
    span = (min(s[0] for s in source), max(s[0] for s in source))
    for topic in RESULT_TOPICS:
        got = results[topic]
        assert len(got) == len(source), topic  # one result per source cloud
        assert all(span[0] <= lt <= span[1] for lt, _, _ in got), topic  # inside the source's span
        assert [lt for lt, _, _ in got] == [s[0] for s in source], topic  # the source's log times
        assert [ts for _, ts, _ in got] == [s[1] for s in source], topic  # the clouds' stamps
        frames = [f for _, _, f in got if f is not None]
        assert frames == [s[2] for s, (_, _, f) in zip(source, got, strict=True) if f is not None], topic


def _run(args: list[str]) -> dict:
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["ouster", "rosbag2"])
def test_classify_and_batch_results_overlay_the_recording(which, shared_data, rosbag2_mcap, geometry_model, tmp_path):
    recording = shared_data(OUSTER) if which == "ouster" else rosbag2_mcap
    source = _source_clouds(recording)
    assert len(source) == (2 if which == "ouster" else 263)
    # rosbag2's header stamps are simulated time, the Ouster's 55 days off its log times:
    # the results must follow the log times, not the stamps
    assert all(lt != ts for lt, ts, _ in source)

    # The timeline does not depend on what segmentation finds: on the 263 rosbag2 clouds a
    # short range and no plane fit keep the test fast; every finite point is still written.
    crop = [] if which == "ouster" else ["--min-range", "0", "--max-range", "0.35"]
    out = tmp_path / "classified.mcap"
    report = _run(["classify", str(geometry_model), str(recording), "--mcap", str(out), *crop])
    assert len(report["frames"]) == len(source)
    assert [f["source"]["log_time_ns"] for f in report["frames"]] == [s[0] for s in source]
    _check_overlay(_results(out), source)

    batch_out = tmp_path / "batch"
    _run(["batch", str(recording), "--model", str(geometry_model), "--out", str(batch_out), "--mcap",
          "--workers", "1", "--no-progress", *crop])
    (annotated,) = batch_out.rglob("annotated.mcap")
    _check_overlay(_results(annotated), source)


def test_pcd_frames_with_poses_keep_their_stamps_and_frame(tmp_path, geometry_model):
    from occlusion_cli.batch import synthetic
    from occlusion_cli.io.pcd import write_pcd

    rng = np.random.default_rng(3)
    frames = tmp_path / "frames"
    frames.mkdir()
    stamps = [1_700_000_000_000_000_000 + k * 33_000_000 for k in range(3)]
    log_times = [s + 5_000 for s in stamps]  # the source recording's log times (ingest writes them)
    rows = []
    for k, stamp in enumerate(stamps):
        cloud = synthetic.render_frame(synthetic.random_scene(rng, n_objects=2), rng)
        write_pcd(frames / f"{k:06d}.pcd", cloud.replace(fields={}))
        rows.append(f"{k:06d}.pcd,{stamp},{0.1 * k},0,0,{log_times[k]},camera_depth_optical_frame")
    (frames / "poses.csv").write_text("frame,stamp_ns,x,y,yaw,log_time_ns,cloud_frame\n" + "\n".join(rows) + "\n")
    out = tmp_path / "r.mcap"
    files = [str(p) for p in sorted(frames.glob("*.pcd"))]
    _run(["classify", str(geometry_model), *files, "--mcap", str(out), "--min-range", "0"])
    source = [(lt, s, "camera_depth_optical_frame") for lt, s in zip(log_times, stamps, strict=True)]
    _check_overlay(_results(out), source)
    # a folder without log times: the stamps are the timeline
    (frames / "poses.csv").write_text("frame,stamp_ns,x,y,yaw\n" + "\n".join(
        f"{k:06d}.pcd,{s},0,0,0" for k, s in enumerate(stamps)) + "\n")
    out2 = tmp_path / "r2.mcap"
    _run(["classify", str(geometry_model), str(frames), "--mcap", str(out2), "--min-range", "0"])
    got = _results(out2)["/occlude/segments"]
    assert [(lt, ts) for lt, ts, _ in got] == [(s, s) for s in stamps]


def test_segment_and_describe_take_a_recording(tmp_path, shared_data):
    """`ingest --help` promised that every command works on the .mcap directly; `segment` and
    `describe` used to refuse it ("not a PCD file?")."""
    recording = shared_data("mcap/ouster_os1_64_ros2_derived.mcap")
    source = _source_clouds(recording)
    flags = ["--min-range", "0", "--max-range", "3"]
    report = _run(["segment", str(recording), "--out", str(tmp_path / "seg"), *flags])
    names = sorted(p.name for p in (tmp_path / "seg").iterdir())
    assert names == ["ouster_os1_64_ros2_derived_000000.clusters.pcd", "ouster_os1_64_ros2_derived_000001.clusters.pcd"]
    assert [(f["source"]["topic"], f["source"]["index"]) for f in report["files"]] == [
        ("/os1_cloud_node/points", 0), ("/os1_cloud_node/points", 1)]
    assert [(f["source"]["log_time_ns"], f["source"]["stamp_ns"], f["source"]["frame_id"])
            for f in report["files"]] == source
    from occlusion_cli.io.pcd import read_pcd

    labeled = read_pcd(tmp_path / "seg" / names[0])
    assert labeled.shape == (64, 2048) and "cluster" in labeled.fields and "ring" in labeled.fields
    table = tmp_path / "d.csv"
    described = _run(["describe", str(recording), "--out", str(table), "--features", "xyz,normals", *flags])
    assert [f["frame"] for f in described["frames"]] == ["/os1_cloud_node/points#0", "/os1_cloud_node/points#1"]
    groups = {line.split(",")[2] for line in table.read_text().splitlines()[1:]}
    assert groups <= {"ouster_os1_64_ros2_derived_000000", "ouster_os1_64_ros2_derived_000001"}
