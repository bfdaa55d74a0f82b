"""ASCII PCD data read exactly and in bounded memory (issue 14).

The old fallback parser sized a fixed-width string array by the longest token (a 112 kB file
took 1.2 GB, a 340 kB one failed allocating 22 GiB), every file with 8-byte integer fields took
that path, ``1e400`` became inf while ``3.5e38`` in an F4 field was refused, and ``1_0`` read as
10. Truths: values written by the test, Python's exact ``int``, and tracemalloc's peak.
"""

from __future__ import annotations

import io
import tracemalloc

import numpy as np
import pytest

from occlusion_cli.errors import PCDError
from occlusion_cli.io.pcd import read_pcd

# The documented allowance (docs/errors.md): a reader may use 10x the file's size plus this.
ALLOWANCE = 32 * 2**20


def _pcd(rows: list[str], fields="x y z", size="4 4 4", type_="F F F", count=None) -> bytes:
    n = len(rows)
    count = count or " ".join("1" for _ in fields.split())
    header = (f"VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type_}\nCOUNT {count}\n"
              f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")
    return (header + "\n".join(rows) + "\n").encode()


def _read_measured(data: bytes):
    tracemalloc.start()
    try:
        try:
            out = read_pcd(io.BytesIO(data))
        except PCDError as exc:
            out = exc
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 * len(data) + ALLOWANCE, f"peak {peak} bytes for a {len(data)}-byte file"
    return out


def test_one_long_token_costs_no_more_than_the_file():
    rows = ["1 2 3"] * 20_000 + ["0" * 100_000 + "7 8 9"]  # a 100 kB number: 7
    cloud = _read_measured(_pcd(rows))
    assert not isinstance(cloud, PCDError)
    np.testing.assert_array_equal(cloud.points[-1], [7, 8, 9])
    np.testing.assert_array_equal(cloud.points[:-1], np.tile([1, 2, 3], (20_000, 1)))


def test_long_junk_tokens_are_refused_in_bounded_memory():
    rows = ["1 2 3"] * 50_000 + ["1 " + "9" * 300_000 + "x 3"]  # a 340 kB file
    err = _read_measured(_pcd(rows))
    assert isinstance(err, PCDError) and "ascii point 50001" in str(err) and "'x'" in str(err)


def test_eight_byte_integers_are_exact():
    extremes = [(-(2**63), 2**64 - 1), (2**63 - 1, 0), (-1, 2**53 + 1), (12345678901234567, 9007199254740993)]
    rows = [f"{k}.5 0 0 {i} {u}" for k, (i, u) in enumerate(extremes)] * 5000
    cloud = _read_measured(_pcd(rows, "x y z i u", "4 4 4 8 8", "F F F I U"))
    assert not isinstance(cloud, PCDError)
    assert cloud.fields["i"].dtype == np.int64 and cloud.fields["u"].dtype == np.uint64
    assert cloud.fields["i"][:4].tolist() == [i for i, _ in extremes]  # exact, not via float64
    assert cloud.fields["u"][:4].tolist() == [u for _, u in extremes]
    for bad, what in (("9223372036854775808", "int64"), ("1.5", "int64"), ("1e3", "int64")):
        err = _read_measured(_pcd(["0 0 0 1 1", f"0 0 0 {bad} 1"], "x y z i u", "4 4 4 8 8", "F F F I U"))
        assert isinstance(err, PCDError) and "ascii point 2" in str(err) and what in str(err), err


@pytest.mark.parametrize("field_type, size", [("F", 8), ("F", 4)])
def test_a_number_too_large_is_refused_not_turned_into_inf(field_type, size):
    err = _read_measured(_pcd(["1 2 3", "1e400 2 3"], size=f"{size} {size} {size}", type_="F F F"))
    assert isinstance(err, PCDError) and "ascii point 2" in str(err) and "overflows" in str(err)
    # infinities spelled as such stay allowed, as PCL writes them
    cloud = _read_measured(_pcd(["inf -Infinity nan"], size=f"{size} {size} {size}"))
    assert not isinstance(cloud, PCDError)
    assert np.isposinf(cloud.points[0, 0]) and np.isneginf(cloud.points[0, 1]) and np.isnan(cloud.points[0, 2])


def test_f4_overflow_is_refused_too():
    err = _read_measured(_pcd(["3.5e38 0 0"]))
    assert isinstance(err, PCDError) and "overflows float32" in str(err)


@pytest.mark.parametrize("token", ["1_0", "0x10", "1,5", "½"])
def test_python_only_number_syntax_is_refused(token):
    for type_, size in (("F F F", "4 4 4"), ("I I I", "4 4 4"), ("I I I", "8 8 8")):
        err = _read_measured(_pcd(["1 2 3", f"{token} 2 3"], size=size, type_=type_))
        assert isinstance(err, PCDError) and "ascii point 2" in str(err) and "not a number" in str(err), err


def test_rows_past_points_are_ignored_and_short_data_is_truncated():
    data = _pcd(["1 2 3", "4 5 6"]) + b"garbage that PCL ignores\n"
    cloud = _read_measured(data)
    assert not isinstance(cloud, PCDError) and len(cloud) == 2
    short = _pcd(["1 2 3", "4 5 6"]).replace(b"POINTS 2", b"POINTS 3").replace(b"WIDTH 2", b"WIDTH 3")
    err = _read_measured(short + b"\n" * 10)
    assert isinstance(err, PCDError) and "truncated data: 2 ascii rows" in str(err)
