"""Discovery of recordings, content and configuration hashes, and the catalog table."""

from __future__ import annotations

import datetime as dt
import hashlib
import os

import pyarrow.parquet as pq
import pytest

from occlusion_cli.batch.catalog import (
    MCAP,
    PCD_FILE,
    PCD_FOLDER,
    Catalog,
    CatalogRow,
    Recording,
    config_hash,
    discover_recordings,
    hash_file,
    hash_recording,
)
from occlusion_cli.errors import InputError


def _folder(path, frames):
    path.mkdir(parents=True)
    for name, data in frames.items():
        (path / name).write_bytes(data)
    return path


def test_discover_every_kind_of_input_in_order_without_duplicates(tmp_path):
    a = _folder(tmp_path / "runs" / "a", {"f0.pcd": b"x", "notes.txt": b"y"})
    b = _folder(tmp_path / "runs" / "b", {"f0.pcd": b"z"})
    mcap = tmp_path / "drive.mcap"
    mcap.write_bytes(b"m")
    single = tmp_path / "one.pcd"
    single.write_bytes(b"p")
    listing = tmp_path / "list.txt"
    listing.write_text("# recordings of Tuesday\n\ndrive.mcap\n" + os.fspath(b) + "\n")
    found = discover_recordings([os.fspath(tmp_path / "runs" / "*"), listing, single, a])
    assert found == [
        Recording(os.fspath(a), PCD_FOLDER),
        Recording(os.fspath(b), PCD_FOLDER),
        Recording(os.fspath(mcap), MCAP),
        Recording(os.fspath(single), PCD_FILE),
    ]


@pytest.mark.parametrize(
    "make, problem",
    [
        (lambda p: p / "missing.mcap", "no such file"),
        (lambda p: _folder(p / "empty", {"x.txt": b""}), "holds no .pcd"),
        (lambda p: p / "nothing*" / "x", "matches no file"),
    ],
)
def test_bad_inputs_name_the_input(tmp_path, make, problem):
    path = make(tmp_path)
    with pytest.raises(InputError, match=problem) as info:
        discover_recordings([os.fspath(path)])
    assert os.fspath(path) in str(info.value)


def test_list_file_entry_that_does_not_exist_names_the_list(tmp_path):
    listing = tmp_path / "list.txt"
    listing.write_text("gone.mcap\n")
    with pytest.raises(InputError, match="listed in .*list.txt"):
        discover_recordings([listing])


def test_hash_file_is_blake2b_or_sha256_of_the_bytes(tmp_path):
    data = os.urandom(3 * 1024 * 1024 + 17)  # crosses the 1 MiB read chunks
    path = tmp_path / "r.mcap"
    path.write_bytes(data)
    assert hash_file(path) == "blake2b:" + hashlib.blake2b(data, digest_size=32).hexdigest()
    assert hash_file(path, "sha256") == "sha256:" + hashlib.sha256(data).hexdigest()
    # a recording file is hashed with SHA-256 (model files, part of the configuration, keep blake2b)
    assert hash_recording(Recording(os.fspath(path), MCAP)) == (hash_file(path, "sha256"), len(data))


def test_folder_hash_covers_names_and_contents_of_frames_and_poses_only(tmp_path):
    folder = _folder(tmp_path / "run", {"f0.pcd": b"aaa", "f1.pcd": b"bbb"})
    rec = Recording(os.fspath(folder), PCD_FOLDER)
    h0, size = hash_recording(rec)
    assert size == 6
    (folder / "readme.txt").write_text("not a frame")
    assert hash_recording(rec)[0] == h0
    (folder / "f1.pcd").write_bytes(b"bbc")
    h1 = hash_recording(rec)[0]
    assert h1 != h0
    (folder / "f1.pcd").rename(folder / "f2.pcd")
    h2 = hash_recording(rec)[0]
    assert h2 not in (h0, h1)
    (folder / "poses.csv").write_text("frame,stamp_ns,x,y,yaw\n")  # poses belong to the frames
    assert hash_recording(rec)[0] not in (h0, h1, h2)


def test_config_hash_ignores_key_order_and_sees_every_value():
    a = {"segment": {"tolerance_m": 0.02, "seed": 0}, "model_hash": "blake2b:00"}
    b = {"model_hash": "blake2b:00", "segment": {"seed": 0, "tolerance_m": 0.02}}
    assert config_hash(a) == config_hash(b)
    assert config_hash(a) != config_hash({**a, "model_hash": "blake2b:01"})
    assert config_hash(a) != config_hash({**a, "segment": {"tolerance_m": 0.021, "seed": 0}})


def test_slugs_of_same_named_runs_in_different_folders_differ(tmp_path):
    r1 = Recording(os.fspath(tmp_path / "day1" / "run"), PCD_FOLDER)
    r2 = Recording(os.fspath(tmp_path / "day2" / "run"), PCD_FOLDER)
    assert r1.slug != r2.slug
    assert r1.slug.startswith("run-") and r2.slug.startswith("run-")
    assert Recording("/x/drive 1.mcap", MCAP).slug.startswith("drive_1-")


def _row(path: str, status: str = "ok", frames: int = 3) -> CatalogRow:
    now = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.timezone.utc)
    return CatalogRow(
        input_path=path, kind=PCD_FOLDER, input_hash="blake2b:aa", input_bytes=10, config_hash="blake2b:cc",
        status=status, error_type=None if status == "ok" else "PCDError", error=None if status == "ok" else "bad",
        output_dir="recordings/x" if status == "ok" else None, frames=frames, segments=2 * frames, objects=1,
        started_at=now, finished_at=now, seconds_total=1.5, seconds_read=0.5, seconds_process=0.75,
        seconds_write=0.25, run_id="r1", worker="host:1", occlude_version="0.1.0",
    )


def test_catalog_upserts_one_row_per_input_and_reads_back(tmp_path):
    catalog = Catalog(tmp_path)
    catalog.record(_row("/b"))
    catalog.record(_row("/a", status="failed"))
    catalog.record(_row("/b", frames=7))  # the same input again replaces its row
    table = pq.read_table(tmp_path / "catalog.parquet")
    assert table.column("input_path").to_pylist() == ["/a", "/b"]
    assert table.column("frames").to_pylist() == [3, 7]
    assert table.column("status").to_pylist() == ["failed", "ok"]
    reopened = Catalog(tmp_path)
    assert reopened.rows() == [_row("/a", status="failed"), _row("/b", frames=7)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["catalog.parquet"]  # no temp files


def test_a_file_that_is_not_a_catalog_is_an_input_error(tmp_path):
    (tmp_path / "catalog.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(InputError, match="catalog.parquet"):
        Catalog(tmp_path)
