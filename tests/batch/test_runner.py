"""The runner: skip what is done, detect changed inputs / configuration / model, keep going
after a failure, clean up after a killed run, one batch per output folder."""

from __future__ import annotations

import os
import shutil

import pyarrow.parquet as pq
import pytest

from occlusion_cli.batch.backends import SerialBackend
from occlusion_cli.batch.runner import BatchConfig, locked_output, run_batch
from occlusion_cli.batch.tasks import FRAME_SUMMARY_PROCESSOR
from occlusion_cli.errors import BatchError, InputError


@pytest.fixture
def model_file(tmp_path):
    # frame_summary ignores the model, but its content is part of the configuration hash.
    path = tmp_path / "model.npz"
    path.write_bytes(b"model version 1")
    return path


def _config(model_file, **kw):
    return BatchConfig(model_path=os.fspath(model_file), processor=FRAME_SUMMARY_PROCESSOR, **kw)


def _catalog(out):
    return {row["input_path"]: row for row in pq.read_table(out / "catalog.parquet").to_pylist()}


def _leftovers(out):
    return [p for p in out.rglob("*") if ".tmp" in p.name or ".old-" in p.name]


def test_rerun_skips_done_recordings_and_leaves_their_outputs_alone(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(3, frames=2)
    out = tmp_path / "out"
    first = run_batch(folders, out, _config(model_file), SerialBackend())
    assert (first.processed, first.skipped, first.failed, first.frames) == (3, 0, 0, 6)
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet") if p.name != "catalog.parquet"}
    second = run_batch(folders, out, _config(model_file), SerialBackend())
    assert (second.processed, second.skipped, second.failed, second.frames) == (0, 3, 0, 0)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    rows = _catalog(out)
    assert sorted(rows) == sorted(os.fspath(f) for f in folders)
    assert {r["run_id"] for r in rows.values()} == {first.run_id}


def test_changed_configuration_model_or_input_is_detected(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(2, frames=1)
    out = tmp_path / "out"
    run_batch(folders, out, _config(model_file), SerialBackend())
    with pytest.raises(BatchError, match="configuration or the model changed.*--overwrite"):
        run_batch(folders, out, _config(model_file, fusion_rule="vote"), SerialBackend())
    model_file.write_bytes(b"model version 2")
    with pytest.raises(BatchError, match="2 recording"):
        run_batch(folders, out, _config(model_file), SerialBackend())
    redone = run_batch(folders, out, _config(model_file), SerialBackend(), overwrite=True)
    assert (redone.processed, redone.skipped) == (2, 0)
    assert {r["config_hash"] for r in _catalog(out).values()} == {redone.config_hash}
    frame = sorted(folders[1].glob("*.pcd"))[0]
    frame.write_bytes(frame.read_bytes() + b"\n")  # same frames, different bytes
    with pytest.raises(BatchError, match="run1.*content changed"):
        run_batch(folders, out, _config(model_file), SerialBackend())


def test_a_catalog_of_older_blake2b_input_hashes_is_still_honoured(tmp_path, make_recordings, model_file,
                                                                   monkeypatch):
    """Catalogs written before inputs were hashed with SHA-256 hold blake2b hashes: a re-run
    checks them with blake2b (done recordings are skipped, edited ones are found), and a
    recording processed again gets a SHA-256 entry."""
    import hashlib

    from occlusion_cli.batch import runner

    folders, _ = make_recordings(2, frames=1)
    out = tmp_path / "out"
    monkeypatch.setattr(runner, "INPUT_HASH", "blake2b")  # what the older version wrote
    run_batch(folders, out, _config(model_file), SerialBackend())
    monkeypatch.undo()
    assert {r["input_hash"].split(":")[0] for r in _catalog(out).values()} == {"blake2b"}
    again = run_batch(folders, out, _config(model_file), SerialBackend())
    assert (again.processed, again.skipped) == (0, 2)
    frame = sorted(folders[1].glob("*.pcd"))[0]
    frame.write_bytes(frame.read_bytes() + b"\n")
    with pytest.raises(BatchError, match="run1.*content changed"):
        run_batch(folders, out, _config(model_file), SerialBackend())
    redone = run_batch(folders, out, _config(model_file), SerialBackend(), overwrite=True)
    assert (redone.processed, redone.skipped) == (1, 1)
    rows = _catalog(out)
    assert rows[os.fspath(folders[0])]["input_hash"].startswith("blake2b:")
    new = rows[os.fspath(folders[1])]["input_hash"]
    # a folder's hash: each frame's own hash with its name, in name order
    frames = sorted(folders[1].glob("*.pcd"))
    want = hashlib.sha256()
    for f in frames:
        want.update(f"{f.name}\0sha256:{hashlib.sha256(f.read_bytes()).hexdigest()}\n".encode())
    assert new == "sha256:" + want.hexdigest()


def test_moving_the_model_file_is_not_a_change(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(1, frames=1)
    out = tmp_path / "out"
    run_batch(folders, out, _config(model_file), SerialBackend())
    moved = tmp_path / "elsewhere.npz"
    shutil.copy(model_file, moved)
    assert run_batch(folders, out, _config(moved), SerialBackend()).skipped == 1


def test_a_failing_recording_is_recorded_and_retried_without_stopping_the_others(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(3, frames=2)
    bad = sorted(folders[1].glob("*.pcd"))[0]
    good_bytes = bad.read_bytes()
    bad.write_bytes(good_bytes[:200])  # truncated
    out = tmp_path / "out"
    summary = run_batch(folders, out, _config(model_file), SerialBackend())
    assert (summary.processed, summary.failed) == (2, 1)
    assert summary.failures[0]["input_path"] == os.fspath(folders[1])
    row = _catalog(out)[os.fspath(folders[1])]
    assert row["status"] == "failed" and row["error_type"] == "PCDError"
    assert bad.name in row["error"] and row["output_dir"] is None
    bad.write_bytes(good_bytes)
    again = run_batch(folders, out, _config(model_file), SerialBackend())
    assert (again.processed, again.skipped, again.failed) == (1, 2, 0)
    assert all(r["status"] == "ok" for r in _catalog(out).values())


def test_leftovers_of_a_killed_run_are_cleaned_or_restored(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(2, frames=1)
    out = tmp_path / "out"
    run_batch(folders, out, _config(model_file), SerialBackend())
    recordings = out / "recordings"
    done = sorted(recordings.iterdir())
    # A half-written recording, a catalog temp file, and a folder caught between two renames.
    (recordings / f".{done[0].name}.tmp-dead").mkdir()
    (recordings / f".{done[0].name}.tmp-dead" / "frames.parquet").write_bytes(b"half")
    (out / ".catalog.parquet.abc.tmp").write_bytes(b"half")
    os.replace(done[1], recordings / f".{done[1].name}.old-1234")
    summary = run_batch(folders, out, _config(model_file), SerialBackend())
    assert summary.skipped == 2  # the restored folder is valid again
    assert _leftovers(out) == []
    assert sorted(recordings.iterdir()) == done


def test_a_folder_between_renames_is_restored_even_if_its_name_holds_the_marks(tmp_path, model_file):
    # Recordings may be called anything; a slug holding ".tmp-" or ".old-" must not confuse
    # the clean-up into deleting (or misnaming) the only valid copy of its results.
    import numpy as np

    from occlusion_cli.batch.synthetic import random_scene, write_pcd_recording

    scene = random_scene(np.random.default_rng(0), n_objects=2)
    folders = [write_pcd_recording(tmp_path / name, scene, 1, seed=0) for name in ("day.tmp-1", "day.old-2")]
    out = tmp_path / "out"
    run_batch(folders, out, _config(model_file), SerialBackend())
    recordings = out / "recordings"
    done = sorted(recordings.iterdir())
    for final in done:  # both killed between the two renames of place_folder
        os.replace(final, recordings / f".{final.name}.old-0badcafe")
    summary = run_batch(folders, out, _config(model_file), SerialBackend())
    assert (summary.skipped, summary.processed) == (2, 0)
    assert sorted(recordings.iterdir()) == done  # nothing hidden (".<slug>.<mark>-...") left


def test_a_done_recording_whose_folder_vanished_is_processed_again(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(2, frames=1)
    out = tmp_path / "out"
    run_batch(folders, out, _config(model_file), SerialBackend())
    shutil.rmtree(next((out / "recordings").iterdir()))
    summary = run_batch(folders, out, _config(model_file), SerialBackend())
    assert (summary.processed, summary.skipped) == (1, 1)


def test_one_batch_at_a_time_per_output_folder(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(1, frames=1)
    out = tmp_path / "out"
    with locked_output(out), pytest.raises(BatchError, match="another batch is running"):
        run_batch(folders, out, _config(model_file), SerialBackend())


def test_missing_model_or_input_fails_before_anything_is_written(tmp_path, make_recordings, model_file):
    folders, _ = make_recordings(1, frames=1)
    out = tmp_path / "out"
    with pytest.raises(InputError, match="no such model"):
        run_batch(folders, out, BatchConfig(model_path=os.fspath(tmp_path / "none.npz")), SerialBackend())
    with pytest.raises(InputError, match="no such file"):
        run_batch([tmp_path / "nope"], out, _config(model_file), SerialBackend())
    assert not out.exists()


def test_real_chain_rejects_a_file_that_is_not_a_model(tmp_path, make_recordings, model_file):
    from occlusion_cli.errors import ModelFileError

    folders, _ = make_recordings(1, frames=1)
    with pytest.raises(ModelFileError, match="model.npz"):
        run_batch(folders, tmp_path / "out", BatchConfig(model_path=os.fspath(model_file)), SerialBackend())


def test_frame_estimates_for_progress(tmp_path, make_recordings, shared_data):
    from occlusion_cli.batch.catalog import MCAP, PCD_FOLDER, Recording
    from occlusion_cli.batch.runner import estimate_frames

    (folder,), _ = make_recordings(1, frames=3)
    assert estimate_frames(Recording(os.fspath(folder), PCD_FOLDER)) == 3
    mcap = shared_data("mcap/ouster_os1_64_ros1.mcap")  # README: 2 PointCloud2 messages
    assert estimate_frames(Recording(os.fspath(mcap), MCAP)) == 2
    assert estimate_frames(Recording(os.fspath(mcap), MCAP), topic="/no/such/topic") == 0


def test_frame_estimate_counts_foxglove_point_clouds_too(tmp_path, make_recordings):
    # The MCAP reader yields foxglove.PointCloud messages as frames; the estimate must count
    # them. The annotated MCAP holds one such cloud per frame on each of two topics (so without
    # --topic the reader refuses it; the estimate still counts every point-cloud topic).
    import numpy as np

    from occlusion_cli.batch.catalog import MCAP, Recording
    from occlusion_cli.batch.runner import estimate_frames
    from occlusion_cli.io.frames import iter_frames
    from occlusion_cli.io.mcap.writer import ResultMCAPWriter

    (folder,), _ = make_recordings(1, frames=3)
    path = tmp_path / "annotated.mcap"
    with ResultMCAPWriter(path, class_names=["box", "cylinder"], background_label=-1) as writer:
        for cloud in iter_frames(folder):
            writer.write_frame(cloud, np.zeros(len(cloud), dtype=np.int32), segment_classes={0: "box"}, segment_scores={0: 0.9})
    recording = Recording(os.fspath(path), MCAP)
    assert estimate_frames(recording, topic="/occlude/segments") == len(list(iter_frames(path, topic="/occlude/segments"))) == 3
    assert estimate_frames(recording) == 6
