"""The per-recording job: outputs written atomically, failures reported, never raised."""

from __future__ import annotations

import dataclasses
import json
import os

import pyarrow.parquet as pq

from occlusion_cli.batch.catalog import MCAP, PCD_FOLDER, Recording, hash_recording
from occlusion_cli.batch.tasks import (
    FRAME_SUMMARY_PROCESSOR,
    RecordingJob,
    place_folder,
    read_manifest,
    run_recording,
)
from occlusion_cli.io.pcd import read_pcd


def _job(path, out, kind=PCD_FOLDER, processor=FRAME_SUMMARY_PROCESSOR):
    rec = Recording(os.fspath(path), kind)
    input_hash, size = hash_recording(rec)
    return RecordingJob(rec, input_hash, size, "blake2b:cfg", os.fspath(out), {}, processor, "run-1")


def _all_names(root):
    return sorted(p.name for p in root.rglob("*"))


def test_frame_summary_job_writes_complete_folder(tmp_path, make_recordings):
    (folder,), _ = make_recordings(1, frames=3)
    out = tmp_path / "out"
    job = _job(folder, out)
    result = run_recording(job)
    assert result.status == "ok", result.error
    assert result.frames == 3 and result.segments == 0
    final = out / "recordings" / job.slug
    assert sorted(p.name for p in final.iterdir()) == [
        "frames.parquet", "objects.parquet", "recording.json", "segments.parquet",
    ]
    frames = pq.read_table(final / "frames.parquet").to_pylist()
    truth = [read_pcd(p) for p in sorted(folder.glob("*.pcd"))]
    assert [f["n_points"] for f in frames] == [len(c) for c in truth]
    assert [f["stamp_ns"] for f in frames] == [c.stamp_ns for c in truth]
    manifest = read_manifest(final)
    assert manifest["input_hash"] == job.input_hash and manifest["config_hash"] == "blake2b:cfg"
    assert not [n for n in _all_names(out) if ".tmp" in n]


def test_bad_recording_is_reported_not_raised_and_leaves_nothing(tmp_path, make_recordings):
    (folder,), _ = make_recordings(1, frames=2)
    bad = sorted(folder.glob("*.pcd"))[1]
    bad.write_bytes(b"VERSION .7\nFIELDS x y\nthis is not a PCD file\n")
    out = tmp_path / "out"
    result = run_recording(_job(folder, out))
    assert result.status == "failed"
    assert result.error_type == "PCDError"
    assert bad.name in result.error
    assert result.frames == 1  # the first frame was read before the bad one
    assert _all_names(out) == ["recordings"]


def test_missing_mcap_fails_with_its_path(tmp_path):
    path = tmp_path / "gone.mcap"
    path.write_bytes(b"not an mcap at all")
    result = run_recording(_job(path, tmp_path / "out", kind=MCAP))
    assert result.status == "failed"
    assert "gone.mcap" in result.error


def test_place_folder_replaces_an_older_result(tmp_path):
    final = tmp_path / "rec"
    final.mkdir()
    (final / "old.txt").write_text("old")
    new = tmp_path / ".rec.tmp-1"
    new.mkdir()
    (new / "new.txt").write_text("new")
    place_folder(new, final)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]
    assert sorted(p.name for p in final.iterdir()) == ["new.txt"]


def test_manifest_is_json_with_the_job_identity(tmp_path, make_recordings):
    (folder,), _ = make_recordings(1, frames=1)
    job = _job(folder, tmp_path / "out")
    run_recording(job)
    data = json.loads((job.final_dir / "recording.json").read_text())
    assert data["input_path"] == os.fspath(folder)
    assert data["run_id"] == "run-1"
    assert data["frames"] == 1


def test_real_ouster_mcap_gives_one_frame_row_per_cloud(tmp_path, shared_data):
    # ../shared/data/README.md: 2 x sensor_msgs/PointCloud2, organized 2048 x 64.
    path = shared_data("mcap/ouster_os1_64_ros1.mcap")
    result = run_recording(_job(path, tmp_path / "out", kind=MCAP))
    assert result.status == "ok", result.error
    frames = pq.read_table(tmp_path / "out" / "recordings" / Recording(os.fspath(path), MCAP).slug / "frames.parquet")
    assert frames.column("n_points").to_pylist() == [2048 * 64, 2048 * 64]
    stamps = frames.column("stamp_ns").to_pylist()
    assert stamps[0] < stamps[1]


def _tables(final):
    return {name: pq.read_table(final / f"{name}.parquet").to_pylist() for name in ("frames", "segments", "objects")}


def test_reading_ahead_gives_the_same_tables_as_reading_in_turn(tmp_path, make_recordings, synthetic_model):
    from occlusion_cli.batch.synthetic import synthetic_segment_params
    from occlusion_cli.batch.tasks import DEFAULT_PROCESSOR

    (folder,), _ = make_recordings(1, frames=4, seed=5)
    rec = Recording(os.fspath(folder), PCD_FOLDER)
    options = {"model_path": os.fspath(synthetic_model), "model_hash": "x", "segment": synthetic_segment_params()}
    tables = {}
    for depth in (0, 1, 3):
        job = RecordingJob(rec, "h", 0, "c", os.fspath(tmp_path / f"out{depth}"), options, DEFAULT_PROCESSOR, "r",
                           read_ahead=depth)
        result = run_recording(job)
        assert result.status == "ok", result.error
        assert result.frames == 4
        tables[depth] = _tables(job.final_dir)
    assert tables[0]["segments"]  # the chain found objects: the comparison is not of empty tables
    assert tables[1] == tables[0] and tables[3] == tables[0]


def test_a_bad_frame_read_ahead_fails_the_recording_as_when_read_in_turn(tmp_path, make_recordings):
    import threading

    (folder,), _ = make_recordings(1, frames=4)
    bad = sorted(folder.glob("*.pcd"))[2]
    bad.write_bytes(b"VERSION .7\nFIELDS x y\nthis is not a PCD file\n")
    results = []
    for depth in (0, 2):
        job = dataclasses.replace(_job(folder, tmp_path / f"out{depth}"), read_ahead=depth)
        results.append(run_recording(job))
        assert not [n for n in _all_names(tmp_path / f"out{depth}") if ".tmp" in n]
    assert [(r.status, r.error_type, r.error, r.frames) for r in results] == [("failed", "PCDError", results[0].error, 2)] * 2
    assert bad.name in results[0].error
    assert not [t for t in threading.enumerate() if t.name == "occlude-read-ahead"]
