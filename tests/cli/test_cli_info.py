"""`occlude info`: JSON and table output on generated and real PCD files, and clean failures."""

from __future__ import annotations

import json
import struct
import subprocess
import sys

import numpy as np
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.pcd import write_pcd


def _invoke(*args: str):
    return CliRunner().invoke(cli, ["info", *args])


def _known_cloud() -> PointCloud:
    # Six points, two of them invalid; finite bounds and depths known by construction.
    points = np.array(
        [
            [0.0, 0.0, 0.5],
            [np.nan, np.nan, np.nan],
            [-1.0, 2.0, 1.0],
            [3.0, -4.0, 2.5],
            [0.0, np.inf, 1.0],
            [1.0, 1.0, 3.0],
        ],
        dtype=np.float32,
    )
    return PointCloud(
        points=points,
        fields={"label": np.arange(6, dtype=np.uint16), "hist": np.zeros((6, 3), np.int8)},
        shape=(2, 3),
    )


def test_json_describes_a_generated_file(tmp_path):
    path = tmp_path / "known.pcd"
    write_pcd(path, _known_cloud(), "binary")
    result = _invoke(str(path))
    assert result.exit_code == 0, result.output
    (record,) = json.loads(result.stdout)
    assert record["format"] == "pcd"
    assert record["encoding"] == "binary"
    assert record["points"] == 6
    assert record["organized"] is True and record["shape"] == [2, 3]
    assert record["fields"] == [
        {"name": "x", "type": "F", "size": 4, "count": 1},
        {"name": "y", "type": "F", "size": 4, "count": 1},
        {"name": "z", "type": "F", "size": 4, "count": 1},
        {"name": "label", "type": "U", "size": 2, "count": 1},
        {"name": "hist", "type": "I", "size": 1, "count": 3},
    ]
    assert record["finite_points"] == 4 and record["nan_points"] == 2
    assert record["bounds_m"] == {"min": [-1.0, -4.0, 0.5], "max": [3.0, 2.0, 3.0]}
    assert record["depth_m"]["min"] == 0.5 and record["depth_m"]["max"] == 3.0
    assert record["depth_m"]["median"] == 1.75  # median of 0.5, 1, 2.5, 3


def test_all_nan_cloud_has_null_bounds(tmp_path):
    path = tmp_path / "nan.pcd"
    write_pcd(path, PointCloud(points=np.full((4, 3), np.nan, np.float32)), "ascii")
    (record,) = json.loads(_invoke(str(path)).stdout)
    assert record["finite_points"] == 0 and record["nan_points"] == 4
    assert record["bounds_m"] is None and record["depth_m"] is None


def test_real_milk_scene_depth_range_shows_close_objects(shared_data):
    path = shared_data("pcl/milk_cartoon_all_small_clorox.pcd")
    result = _invoke(str(path))
    assert result.exit_code == 0, result.output
    (record,) = json.loads(result.stdout)
    assert record["encoding"] == "binary_compressed"
    assert record["shape"] == [480, 640]
    assert record["finite_points"] == 241_407  # FINDINGS.md
    assert record["nan_points"] == 307_200 - 241_407
    # Independent: decompress with python-lzf and take z (third block of the SoA layout).
    import lzf

    raw = path.read_bytes()
    start = raw.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    csize, usize = struct.unpack_from("<II", raw, start)
    data = lzf.decompress(raw[start + 8 : start + 8 + csize], usize)
    z = np.frombuffer(data, "<f4", count=307_200, offset=2 * 307_200 * 4)
    assert record["depth_m"]["min"] == float(np.nanmin(z))
    assert record["depth_m"]["max"] == float(np.nanmax(z))
    # The objects stand at 0.5-0.8 m: the depth range says so.
    assert record["depth_m"]["min"] < 0.8


def test_table_output(tmp_path):
    path = tmp_path / "known.pcd"
    write_pcd(path, _known_cloud())
    result = _invoke("--table", str(path))
    assert result.exit_code == 0, result.output
    text = result.stdout
    assert "binary_compressed" in text
    assert "finite_points" in text and "nan_points" in text
    lines = {line.split()[0]: line.split()[1:] for line in text.splitlines() if line.strip()}
    assert lines["hist"] == ["I", "1", "3"]
    assert lines["finite_points"] == ["4"]
    with np.testing.assert_raises(json.JSONDecodeError):
        json.loads(text)


def test_missing_file_is_one_line_and_exit_1(tmp_path):
    result = _invoke(str(tmp_path / "absent.pcd"))
    assert result.exit_code == 1
    assert result.stderr.strip().count("\n") == 0
    assert "absent.pcd" in result.stderr and "no such file" in result.stderr
    assert result.stdout == ""


def test_bad_file_among_good_ones(tmp_path):
    good = tmp_path / "good.pcd"
    write_pcd(good, _known_cloud())
    bad = tmp_path / "bad.pcd"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    result = _invoke(str(good), str(bad))
    assert result.exit_code == 1
    assert [r["path"] for r in json.loads(result.stdout)] == [str(good)]
    assert len(result.stderr.strip().splitlines()) == 1 and "bad.pcd" in result.stderr


def test_unknown_file_kind(tmp_path):
    other = tmp_path / "notes.txt"
    other.write_text("hello\n")
    result = _invoke(str(other))
    assert result.exit_code == 1
    assert "notes.txt" in result.stderr and ".pcd" in result.stderr


def test_directory_is_one_line_and_exit_1(tmp_path):
    result = _invoke(str(tmp_path))
    assert result.exit_code == 1 and result.stdout == ""
    assert result.stderr.strip().count("\n") == 0 and "is a directory" in result.stderr


def test_no_files_is_a_usage_error():
    assert _invoke().exit_code == 2


def test_subprocess_failure_has_no_traceback(tmp_path):
    bad = tmp_path / "trunc.pcd"
    bad.write_bytes(b"VERSION 0.7\nFIELDS x y z\nPOINTS 1000000\nDATA binary\n" + bytes(12))
    proc = subprocess.run(
        [sys.executable, "-m", "occlusion_cli", "info", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "trunc.pcd" in lines[0] and "truncated" in lines[0]


def test_truncated_mcap_is_described_warned_about_and_exit_1(tmp_path, caplog):
    """Like an unreadable file among good ones: the readable part is still described (JSON on
    stdout, with its "problems"), each problem is a warning line on stderr, exit code 1."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    full = tmp_path / "full.mcap"
    with open(full, "wb") as fh:
        w = Writer(fh, chunk_size=1, compression=CompressionType.NONE)  # one message per chunk
        w.start()
        cid = w.register_channel("/log", "json", 0)
        for t in range(5):
            w.add_message(cid, log_time=t, publish_time=t, data=b'{"k": %d}' % t)
        w.finish()
    with open(full, "rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: chunks[2].chunk_start_offset + 12])  # inside the third chunk
    good = tmp_path / "good.pcd"
    write_pcd(good, _known_cloud())
    with caplog.at_level("WARNING", logger="occlusion_cli.cli.info"):
        result = _invoke(str(cut), str(good))
    assert result.exit_code == 1
    damaged, described = json.loads(result.stdout)
    assert damaged["messages"] == 2 and described["path"] == str(good)
    (problem,) = damaged["problems"]
    assert "truncated" in problem and "/log message #1" in problem
    warnings = [r.getMessage() for r in caplog.records if r.name == "occlusion_cli.cli.info"]
    assert warnings == [f"{cut}: {problem}"]
