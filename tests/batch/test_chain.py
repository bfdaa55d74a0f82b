"""The segment -> describe -> classify -> fuse chain, checked against the scenes' ground truth."""

from __future__ import annotations

import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from occlusion_cli.batch.catalog import PCD_FOLDER, Recording
from occlusion_cli.batch.chain import objects_rows
from occlusion_cli.batch.synthetic import synthetic_segment_params
from occlusion_cli.batch.tasks import DEFAULT_PROCESSOR, RecordingJob, run_recording
from occlusion_cli.errors import BatchError


def test_objects_rows_report_the_fused_tracks():
    from occlusion_cli.track.fusion import ObjectSummary

    summary = ObjectSummary(track_id=4, status="active", first_frame=1, last_frame=7, position=np.array([0.1, 0.2, 1.5]),
                            label="box", confidence=0.8, posterior=np.array([0.8, 0.2]), views=5, frames=6,
                            roles={"alone": 5, "merge": 1}, angle_deg=12.5)
    (row,) = objects_rows([summary], ["box", "cylinder"], "world")
    assert row["object_id"] == 4 and row["label"] == "box" and row["views"] == 5 and row["n_frames"] == 6
    assert (row["prob_box"], row["prob_cylinder"]) == (0.8, 0.2)
    assert (row["position_x_m"], row["position_z_m"], row["position_frame"]) == (0.1, 1.5, "world")
    assert row["angle_swept_deg"] == 12.5 and row["status"] == "active"


def test_chain_finds_every_object_with_its_class_and_position(tmp_path, make_recordings, synthetic_model):
    (folder,), (scene,) = make_recordings(1, frames=3, seed=3)
    rec = Recording(os.fspath(folder), PCD_FOLDER)
    options = {"model_path": os.fspath(synthetic_model), "model_hash": "x", "segment": synthetic_segment_params()}
    job = RecordingJob(rec, "h", 0, "c", os.fspath(tmp_path / "out"), options, DEFAULT_PROCESSOR, "r")
    result = run_recording(job)
    assert result.status == "ok", result.error
    objects = pq.read_table(job.final_dir / "objects.parquet").to_pylist()
    segments = pq.read_table(job.final_dir / "segments.parquet")
    assert len(objects) == len(scene)
    assert segments.num_rows == 3 * len(scene)
    assert all(len(d) == 45 for d in segments.column("descriptor").to_pylist())
    for truth in scene:
        # The object nearest the true footprint centre has the true class and was seen in
        # every frame; its centroid lies inside the object's footprint.
        dist = [np.hypot(o["position_x_m"] - truth.center_x_m, o["position_z_m"] - truth.center_z_m) for o in objects]
        found = objects[int(np.argmin(dist))]
        assert min(dist) < truth.size_m[0] / 2
        assert found["label"] == truth.kind
        assert found["n_frames"] == 3
        assert found["prob_box"] + found["prob_cylinder"] == pytest.approx(1.0)
    # every segment belongs to the track of its object: one track per object, one segment per frame
    rows = segments.to_pylist()
    assert {r["track_role"] for r in rows} == {"alone"}
    assert len({r["object_id"] for r in rows}) == len(scene)
    for oid in {r["object_id"] for r in rows}:
        assert sorted(r["frame_index"] for r in rows if r["object_id"] == oid) == [0, 1, 2]


def _moving_camera_frames(scene, n_frames, step_m, with_poses):
    """The scene seen by a camera sliding ``step_m`` along x per frame (identity rotation)."""
    from occlusion_cli.batch.synthetic import render_frame

    rng = np.random.default_rng(11)
    for k in range(n_frames):
        cloud = render_frame(scene, rng)
        shift = np.array([k * step_m, 0.0, 0.0])
        pose = np.eye(4)
        pose[:3, 3] = shift  # world <- camera
        cloud = cloud.replace(points=cloud.points - shift.astype(np.float32), world_pose=pose if with_poses else None)
        yield k, cloud


def _context(tmp_path, synthetic_model):
    from types import SimpleNamespace

    options = {"model_path": os.fspath(synthetic_model), "model_hash": "x", "segment": synthetic_segment_params()}
    return SimpleNamespace(options=options, recording=Recording("/moving", PCD_FOLDER), work_dir=tmp_path)


def test_world_poses_fuse_a_moving_cameras_views_into_the_true_objects(tmp_path, synthetic_model):
    from occlusion_cli.batch.chain import process_recording
    from occlusion_cli.batch.synthetic import random_scene

    scene = random_scene(np.random.default_rng(4), n_objects=3)
    tables = process_recording(_moving_camera_frames(scene, 3, 0.15, with_poses=True), _context(tmp_path, synthetic_model))
    objects = tables.objects.to_pylist()
    assert len(objects) == 3
    assert {o["position_frame"] for o in objects} == {"world"}
    for truth in scene:
        dist = [np.hypot(o["position_x_m"] - truth.center_x_m, o["position_z_m"] - truth.center_z_m) for o in objects]
        nearest = objects[int(np.argmin(dist))]
        assert min(dist) < truth.size_m[0] / 2 and nearest["n_frames"] == 3 and nearest["label"] == truth.kind
    # Without poses the same views do not line up (each frame 0.15 m off the last): more objects.
    unposed = process_recording(_moving_camera_frames(scene, 3, 0.15, with_poses=False), _context(tmp_path, synthetic_model))
    assert unposed.objects.num_rows > 3


def test_frames_with_and_without_world_poses_cannot_be_fused(tmp_path, synthetic_model):
    from occlusion_cli.batch.chain import process_recording
    from occlusion_cli.batch.synthetic import random_scene

    scene = random_scene(np.random.default_rng(4), n_objects=2)
    frames = list(_moving_camera_frames(scene, 2, 0.0, with_poses=True))
    frames[1] = (1, frames[1][1].replace(world_pose=None))
    with pytest.raises(BatchError, match="cannot fuse"):
        process_recording(iter(frames), _context(tmp_path, synthetic_model))
