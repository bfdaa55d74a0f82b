"""PCD reading and writing.

Truths used: the real files' published properties (point counts, organized shapes from
../shared/data/README.md, the finite-point count of the milk scene from FINDINGS.md), an
independent decoder written here with ``struct`` and python-lzf directly, open3d's own PCD
reader, PCL's own conversion tool (when installed), hand-built files, and round-trip
properties over random field layouts.
"""

from __future__ import annotations

import math
import random
import shutil
import struct
import subprocess
import tracemalloc
from pathlib import Path

import lzf as clzf
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import PCDError
from occlusion_cli.io.pcd import (
    pose_to_viewpoint,
    read_pcd,
    read_pcd_header,
    viewpoint_to_pose,
    write_pcd,
)

# name -> (points, organized shape or None), from ../shared/data/README.md.
REAL_FILES: dict[str, tuple[int, tuple[int, int] | None]] = {
    "pcl/milk_cartoon_all_small_clorox.pcd": (307200, (480, 640)),
    "pcl/frame_20121214T142255.814212.pcd": (307200, (480, 640)),
    "pcl/office1.pcd": (307200, (480, 640)),
    "pcl/milk_color.pcd": (13704, None),
    "pcl/colored_cloud.pcd": (1000, (1000, 1)),  # WIDTH 1 HEIGHT 1000 in the file
    "pcl/bun0.pcd": (397, None),
    "pcl/curve_close.pcd": (110, None),
    "lidar/velodyne_vlp16_mixed_fields.pcd": (14831, None),
    "lidar/hesai_pandar64.pcd": (93591, None),
    **{
        f"mosd/learn{k}.pcd": (307200, (480, 640))
        for k in (0, 5, 10, 17, 20, 23, 25, 28, 31, 33, 38, 40, 44)
    },
}

_STRUCT = {
    ("F", 4): "f", ("F", 8): "d",
    ("U", 1): "B", ("U", 2): "H", ("U", 4): "I", ("U", 8): "Q",
    ("I", 1): "b", ("I", 2): "h", ("I", 4): "i", ("I", 8): "q",
}  # fmt: skip


# --------------------------------------------------------------------------- an independent decoder


def _raw_header(raw: bytes) -> tuple[dict[str, list[str]], int]:
    """Header keywords -> tokens, and the data offset, parsed line by line."""
    entries: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.index(b"\n", pos)
        line = raw[pos:end].decode("ascii").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        entries[key] = values
        if key == "DATA":
            return entries, pos


def _independent_points(path: Path, indices: list[int]) -> tuple[dict, list[dict[str, tuple]]]:
    """Decode the points at ``indices`` with struct: per point, field name -> tuple of values."""
    raw = path.read_bytes()
    hdr, start = _raw_header(raw)
    names = hdr["FIELDS"]
    sizes = [int(v) for v in hdr["SIZE"]]
    types = hdr["TYPE"]
    counts = [int(v) for v in hdr.get("COUNT", ["1"] * len(names))]
    n = int(hdr["POINTS"][0])
    fmts = [_STRUCT[(t, s)] for t, s in zip(types, sizes, strict=True)]
    out: list[dict[str, tuple]] = []
    encoding = hdr["DATA"][0]
    if encoding == "ascii":
        rows = [r.split() for r in raw[start:].decode("ascii").splitlines() if r.strip()]
        for i in indices:
            tokens, point, col = rows[i], {}, 0
            for name, fmt, c in zip(names, fmts, counts, strict=True):
                # struct round-trips an F4 value through float32, as the file means it.
                conv = float if fmt in "fd" else int
                point[name] = tuple(
                    struct.unpack("<" + fmt, struct.pack("<" + fmt, conv(t)))[0]
                    for t in tokens[col : col + c]
                )
                col += c
            out.append(point)
    elif encoding == "binary":
        step = sum(s * c for s, c in zip(sizes, counts, strict=True))
        for i in indices:
            point, off = {}, start + i * step
            for name, fmt, s, c in zip(names, fmts, sizes, counts, strict=True):
                point[name] = struct.unpack_from("<" + fmt * c, raw, off)
                off += s * c
            out.append(point)
    else:
        csize, usize = struct.unpack_from("<II", raw, start)
        data = clzf.decompress(raw[start + 8 : start + 8 + csize], usize)
        assert len(data) == usize
        for i in indices:
            point, block = {}, 0
            for name, fmt, s, c in zip(names, fmts, sizes, counts, strict=True):
                point[name] = struct.unpack_from("<" + fmt * c, data, block + i * s * c)
                block += n * s * c
            out.append(point)
    return hdr, out


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def _packed_rgb(value: float | int) -> tuple[int, int, int, int]:
    """A 4-byte packed colour (float bits or uint32) -> (r, g, b, a)."""
    bits = struct.unpack("<I", struct.pack("<f", value))[0] if isinstance(value, float) else value
    return (bits >> 16) & 255, (bits >> 8) & 255, bits & 255, bits >> 24


# --------------------------------------------------------------------------- real files


@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_real_file_reads_like_an_independent_decoding(shared_data, name):
    path = shared_data(name)
    n_expected, shape_expected = REAL_FILES[name]
    cloud = read_pcd(path)
    assert len(cloud) == n_expected
    assert cloud.shape == shape_expected

    rng = random.Random(7)
    indices = sorted({0, n_expected - 1, *rng.sample(range(n_expected), 40)})
    hdr, truth = _independent_points(path, indices)
    names = hdr["FIELDS"]
    types = dict(zip(names, hdr["TYPE"], strict=True))
    sizes = dict(zip(names, (int(s) for s in hdr["SIZE"]), strict=True))

    # Field names and types: everything not mapped to an attribute is in fields, same dtype.
    expected_dtype = np.float32 if sizes["x"] == 4 else np.float64
    assert cloud.points.dtype == expected_dtype
    mapped = {"x", "y", "z", "rgb", "rgba", "normal_x", "normal_y", "normal_z"}
    extra = [f for f in names if f not in mapped]
    assert sorted(set(cloud.fields) - {"alpha"}) == sorted(extra)
    for f in extra:
        dt = cloud.fields[f].dtype
        assert (dt.kind.upper() if dt.kind != "f" else "F", dt.itemsize) == (types[f], sizes[f]), f
    assert ("alpha" in cloud.fields) == ("rgba" in names)
    assert (cloud.colors is not None) == ("rgb" in names or "rgba" in names)
    assert (cloud.normals is not None) == ("normal_x" in names)

    for i, point in zip(indices, truth, strict=True):
        for axis, name_ in enumerate("xyz"):
            assert _same(float(cloud.points[i, axis]), point[name_][0]), (i, name_)
        color_name = "rgba" if "rgba" in names else "rgb" if "rgb" in names else None
        if color_name:
            r, g, b, a = _packed_rgb(point[color_name][0])
            assert tuple(cloud.colors[i]) == (r, g, b), i
            if color_name == "rgba":
                assert cloud.fields["alpha"][i] == a
        if cloud.normals is not None:
            for axis, name_ in enumerate(("normal_x", "normal_y", "normal_z")):
                assert _same(float(cloud.normals[i, axis]), point[name_][0])
        for f in extra:
            assert _same(float(cloud.fields[f][i]), point[f][0]), (i, f)


def test_office1_float_packed_rgb(shared_data):
    """office1 stores rgb as F4 whose bits are 0x00RRGGBB (PCL's float packing)."""
    path = shared_data("pcl/office1.pcd")
    header = read_pcd_header(path)
    assert header.types[header.fields.index("rgb")] == "F"
    cloud = read_pcd(path)
    hdr, truth = _independent_points(path, [1000, 150_000, 200_321])
    for i, point in zip([1000, 150_000, 200_321], truth, strict=True):
        bits = struct.unpack("<I", struct.pack("<f", point["rgb"][0]))[0]
        assert bits >> 24 == 0
        assert tuple(cloud.colors[i]) == ((bits >> 16) & 255, (bits >> 8) & 255, bits & 255)
    # A real photo: colours vary.
    assert len(np.unique(cloud.colors[cloud.finite_mask()], axis=0)) > 1000
    # VIEWPOINT 0 0 0 0 1 0 0 is a half turn about x.
    assert np.allclose(cloud.sensor_pose, np.diag([1.0, -1.0, -1.0, 1.0]))


def test_vlp16_mixed_field_types(shared_data):
    path = shared_data("lidar/velodyne_vlp16_mixed_fields.pcd")
    header = read_pcd_header(path)
    assert header.encoding == "binary"
    assert header.point_step == 32  # 3*4 + 1 + 1 + 2 + 3*4 + 4
    cloud = read_pcd(path)
    dtypes = {k: v.dtype.str for k, v in cloud.fields.items()}
    assert dtypes == {
        "intensity": "|u1", "return_type": "|u1", "channel": "<u2", "azimuth": "<f4",
        "elevation": "<f4", "distance": "<f4", "time_stamp": "<u4",
    }  # fmt: skip
    # A VLP-16 has 16 channels, and distance is the range of each return.
    assert set(np.unique(cloud.fields["channel"])) <= set(range(16))
    assert len(np.unique(cloud.fields["channel"])) >= 12
    rng = np.linalg.norm(cloud.points.astype(np.float64), axis=1)
    assert np.allclose(rng, cloud.fields["distance"], atol=0.01)


def test_milk_scene_finite_count_matches_findings(shared_data):
    cloud = read_pcd(shared_data("pcl/milk_cartoon_all_small_clorox.pcd"))
    finite = cloud.finite_mask()
    assert finite.sum() == 241_407
    z = cloud.points[finite, 2]
    assert ((z >= 0.8) & (z <= 3.5)).sum() == 97_399


def test_mosd_invalid_points_are_nan_and_label_zero(shared_data):
    cloud = read_pcd(shared_data("mosd/learn0.pcd"))
    labels = cloud.fields["label"]
    invalid = np.isnan(cloud.points[:, 2])
    assert invalid.any()
    assert np.all(labels[invalid] == 0)


@pytest.mark.parametrize("name", ["pcl/office1.pcd", "pcl/milk_color.pcd", "pcl/colored_cloud.pcd"])
def test_open3d_reader_agrees_on_xyz_and_rgb(shared_data, name):
    o3d = pytest.importorskip("open3d")
    path = shared_data(name)
    ours = read_pcd(path)
    theirs = o3d.io.read_point_cloud(
        str(path), remove_nan_points=False, remove_infinite_points=False
    )
    pts = np.asarray(theirs.points)
    assert pts.shape == ours.points.shape
    assert np.array_equal(pts, ours.points.astype(np.float64), equal_nan=True)
    cols = np.asarray(theirs.colors)
    finite = ours.finite_mask()
    assert np.array_equal(np.round(cols[finite] * 255).astype(np.uint8), ours.colors[finite])


# --------------------------------------------------------------------------- hand-built files


def _write(tmp_path: Path, header: str, data: bytes = b"", name: str = "t.pcd") -> Path:
    path = tmp_path / name
    path.write_bytes(header.encode("ascii") + data)
    return path


def test_minimal_old_header_defaults_like_pcl(tmp_path):
    # No VERSION, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT: F4 fields, unorganized.
    path = _write(tmp_path, "FIELDS x y z\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n")
    cloud = read_pcd(path)
    assert cloud.points.dtype == np.float32
    assert cloud.points.tolist() == [[1, 2, 3], [4, 5, 6]]
    assert cloud.shape is None
    assert np.array_equal(cloud.sensor_pose, np.eye(4))


def test_columns_comments_blank_lines_crlf_and_missing_points(tmp_path):
    header = (
        "# a comment\r\n\r\nVERSION .7\r\nCOLUMNS x y z\r\nSIZE 8 8 8\r\nTYPE F F F\r\n"
        "WIDTH 2\r\nHEIGHT 1\r\nDATA ascii\r\n"
    )
    path = _write(tmp_path, header + "0.5 nan -1e-3\r\n\r\n7 8 9\r\n")
    cloud = read_pcd(path)
    assert cloud.points.dtype == np.float64
    assert np.isnan(cloud.points[0, 1]) and cloud.points[0, 2] == -1e-3
    assert cloud.points[1].tolist() == [7, 8, 9]


def test_padding_fields_are_dropped_and_skipped(tmp_path):
    header = (
        "VERSION 0.7\nFIELDS x y z _ intensity\nSIZE 4 4 4 1 2\nTYPE F F F U U\n"
        "COUNT 1 1 1 3 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n"
    )
    data = struct.pack("<fffBBBH", 1, 2, 3, 9, 9, 9, 500) + struct.pack(
        "<fffBBBH", 4, 5, 6, 9, 9, 9, 7
    )
    cloud = read_pcd(_write(tmp_path, header, data))
    assert "_" not in cloud.fields
    assert cloud.fields["intensity"].tolist() == [500, 7]
    assert cloud.points.tolist() == [[1, 2, 3], [4, 5, 6]]


def test_count_greater_than_one_binary_and_ascii(tmp_path):
    header = (
        "FIELDS x y z hist\nSIZE 4 4 4 2\nTYPE F F F I\nCOUNT 1 1 1 3\nWIDTH 2\nHEIGHT 1\n"
        "POINTS 2\nDATA {}\n"
    )
    data = struct.pack("<fffhhh", 0, 0, 1, -1, 2, -3) + struct.pack("<fffhhh", 0, 0, 2, 4, -5, 6)
    binary = read_pcd(_write(tmp_path, header.format("binary"), data, "b.pcd"))
    ascii_ = read_pcd(
        _write(tmp_path, header.format("ascii"), b"0 0 1 -1 2 -3\n0 0 2 4 -5 6\n", "a.pcd")
    )
    for cloud in (binary, ascii_):
        assert cloud.fields["hist"].dtype == np.int16
        assert cloud.fields["hist"].tolist() == [[-1, 2, -3], [4, -5, 6]]


def test_viewpoint_maps_to_sensor_pose(tmp_path):
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)  # 90 degrees about z
    header = f"FIELDS x y z\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 1 2 3 {c} 0 0 {s}\nPOINTS 1\nDATA ascii\n"
    cloud = read_pcd(_write(tmp_path, header, b"0 0 0\n"))
    expected = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], dtype=float)
    assert np.allclose(cloud.sensor_pose, expected)
    vp = pose_to_viewpoint(expected)
    assert np.allclose(vp, (1, 2, 3, c, 0, 0, s))
    assert np.allclose(viewpoint_to_pose(vp), expected)


def test_rgb_as_uint_and_rgba_alpha(tmp_path):
    header = "FIELDS x y z rgba\nSIZE 4 4 4 4\nTYPE F F F U\nPOINTS 1\nDATA binary\n"
    data = struct.pack("<fffI", 1, 2, 3, 0x80102030)
    cloud = read_pcd(_write(tmp_path, header, data))
    assert cloud.colors.tolist() == [[0x10, 0x20, 0x30]]
    assert cloud.fields["alpha"].tolist() == [0x80]


@pytest.mark.parametrize("colour", ["rgb", "rgba"])
def test_a_compressed_clouds_arrays_are_its_own_and_writable(tmp_path, colour):
    # the decoded buffer is read-only: every array of the cloud must be a copy out of it
    rng = np.random.default_rng(1)
    n = 50
    cloud = PointCloud(points=rng.normal(size=(n, 3)).astype(np.float32),
                       colors=rng.integers(0, 256, (n, 3), dtype=np.uint8),
                       normals=rng.normal(size=(n, 3)).astype(np.float32),
                       fields={"label": np.arange(n, dtype=np.uint32), **({"alpha": np.full(n, 7, np.uint8)} if colour == "rgba" else {})})
    path = tmp_path / "c.pcd"
    write_pcd(path, cloud, encoding="binary_compressed")
    back = read_pcd(path)
    assert np.array_equal(back.points, cloud.points) and np.array_equal(back.colors, cloud.colors)
    assert read_pcd_header(path).fields[3] == colour
    for a in [back.points, back.colors, back.normals, *back.fields.values()]:
        a[...] = 0  # writable: not a view of the decoded buffer


@pytest.mark.parametrize("encoding", ["binary", "binary_compressed"])
def test_columns_become_points_byte_for_byte_with_or_without_the_kernels(tmp_path, encoding, monkeypatch):
    # the compiled pass that interleaves x, y, z and reorders the colour bytes against numpy's
    # column copies, on bit patterns a float conversion could alter (a signalling NaN, -0.0)
    from occlusion_cli import _kernels

    if not _kernels.available():
        pytest.skip("compiled kernels not built")
    rng = np.random.default_rng(3)
    n = 1001
    bits = rng.integers(0, 2**32, (n, 3), dtype=np.uint64).astype(np.uint32)
    bits[:7] = [[0x7F800001, 0x80000000, 0xFFC00001]] * 7  # sNaN, -0.0, a negative quiet NaN
    cloud = PointCloud(points=bits.view(np.float32), colors=rng.integers(0, 256, (n, 3), dtype=np.uint8))
    path = tmp_path / "c.pcd"
    write_pcd(path, cloud, encoding=encoding)
    compiled = read_pcd(path)
    monkeypatch.setattr(_kernels, "available", lambda: False)
    plain = read_pcd(path)
    assert compiled.points.tobytes() == plain.points.tobytes() == cloud.points.tobytes()
    assert np.array_equal(compiled.colors, plain.colors) and np.array_equal(compiled.colors, cloud.colors)


def test_writer_layout_is_what_pcl_expects(tmp_path):
    """Decode our own files with the independent decoder (struct + python-lzf)."""
    cloud = PointCloud(
        points=np.array([[1, 2, 3], [4, 5, 6]], dtype=np.float32),
        colors=np.array([[255, 0, 1], [2, 3, 4]], dtype=np.uint8),
        fields={
            "label": np.array([7, 8], dtype=np.uint32),
            "h": np.array([[1, 2], [3, 4]], np.int8),
        },
    )
    for encoding in ("binary", "binary_compressed", "ascii"):
        path = tmp_path / f"{encoding}.pcd"
        write_pcd(path, cloud, encoding)
        hdr, points = _independent_points(path, [0, 1])
        assert hdr["FIELDS"] == ["x", "y", "z", "rgb", "label", "h"]
        assert hdr["COUNT"] == ["1", "1", "1", "1", "1", "2"]
        assert hdr["DATA"] == [encoding]
        assert points[1]["x"] == (4.0,) and points[1]["label"] == (8,) and points[1]["h"] == (3, 4)
        assert _packed_rgb(points[0]["rgb"][0])[:3] == (255, 0, 1)
        # PCL writes ascii rgb as U (packed colours can be NaN floats), F4 in binary.
        assert hdr["TYPE"][3] == ("U" if encoding == "ascii" else "F")


# --------------------------------------------------------------------------- round trips


_DTYPES = ["i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f4", "f8"]


@st.composite
def _clouds(draw):
    n = draw(st.integers(0, 30))
    # PCD marks organized clouds by HEIGHT > 1: a single-row cloud reads back unorganized.
    widths = [d for d in range(1, n // 2 + 1) if n % d == 0]
    shape = None
    if widths and draw(st.booleans()):
        width = draw(st.sampled_from(widths))
        shape = (n // width, width)
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    pdtype = draw(st.sampled_from([np.float32, np.float64]))
    points = rng.normal(size=(n, 3)).astype(pdtype)
    if n:
        points[rng.random(n) < 0.3] = np.nan
        points[0, 0] = -0.0
    colors = rng.integers(0, 256, size=(n, 3), dtype=np.uint8) if draw(st.booleans()) else None
    normals = rng.normal(size=(n, 3)).astype(pdtype) if draw(st.booleans()) else None
    fields = {}
    if colors is not None and draw(st.booleans()):
        fields["alpha"] = rng.integers(0, 256, size=n, dtype=np.uint8)
    for k in range(draw(st.integers(0, 4))):
        dt = np.dtype(draw(st.sampled_from(_DTYPES)))
        count = draw(st.integers(1, 3))
        size = (n,) if count == 1 else (n, count)
        if dt.kind == "f":
            values = (rng.normal(size=size) * 10.0 ** rng.integers(-30, 30, size=size)).astype(dt)
            if values.size:
                values.flat[0] = np.nan
        else:
            info = np.iinfo(dt)
            values = rng.integers(info.min, info.max, size=size, dtype=dt, endpoint=True)
        fields[f"f{k}_{dt.str[1:]}"] = values
    pose = viewpoint_to_pose(tuple(rng.normal(size=7)))
    return PointCloud(points=points, colors=colors, normals=normals, fields=fields, shape=shape,
                      sensor_pose=pose)  # fmt: skip


def _assert_identical(a: PointCloud, b: PointCloud, bits: bool, approx: bool = False) -> None:
    """Same arrays: byte for byte (``bits``), value for value, or to 1e-6 (``approx``)."""

    def eq(x, y):
        assert x.dtype == y.dtype and x.shape == y.shape
        if approx and x.dtype.kind == "f":
            assert np.allclose(x, y, rtol=1e-6, atol=1e-12, equal_nan=True)
        elif bits or x.dtype.kind != "f":
            assert x.tobytes() == y.tobytes()
        else:
            assert np.array_equal(x, y, equal_nan=True)
            assert np.array_equal(np.signbit(x[~np.isnan(x)]), np.signbit(y[~np.isnan(y)]))

    eq(a.points, b.points)
    assert (a.colors is None) == (b.colors is None)
    if a.colors is not None:
        eq(a.colors, b.colors)
    assert (a.normals is None) == (b.normals is None)
    if a.normals is not None:
        eq(a.normals, b.normals)
    assert sorted(a.fields) == sorted(b.fields)
    for k in a.fields:
        eq(a.fields[k], b.fields[k])
    assert a.shape == b.shape
    assert np.allclose(a.sensor_pose, b.sensor_pose, atol=1e-12)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(cloud=_clouds())
def test_round_trip_every_encoding(tmp_path, cloud):
    for encoding in ("binary", "binary_compressed", "ascii"):
        path = tmp_path / f"rt_{encoding}.pcd"
        write_pcd(path, cloud, encoding)
        back = read_pcd(path)
        # binary encodings keep every bit (NaN payloads too); ascii keeps every value.
        _assert_identical(cloud, back, bits=encoding != "ascii")


def test_round_trip_real_frame_bit_exact(shared_data, tmp_path):
    cloud = read_pcd(shared_data("mosd/learn5.pcd"))
    for encoding in ("binary", "binary_compressed"):
        path = tmp_path / f"learn5_{encoding}.pcd"
        write_pcd(path, cloud, encoding)
        _assert_identical(cloud, read_pcd(path), bits=True)


def test_write_is_atomic_and_leaves_no_temp_files(tmp_path):
    cloud = PointCloud(points=np.zeros((3, 3), np.float32), fields={"c": np.array([1 + 1j] * 3)})
    target = tmp_path / "out.pcd"
    with pytest.raises(PCDError, match="complex"):
        write_pcd(target, cloud)
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_what_pcd_cannot_hold(tmp_path):
    base = PointCloud(points=np.zeros((2, 3), np.float32))
    with pytest.raises(PCDError, match="encoding"):
        write_pcd(tmp_path / "a.pcd", base, "zip")
    with pytest.raises(PCDError, match="padding"):
        write_pcd(tmp_path / "a.pcd", base.with_fields(_=np.zeros(2)))
    with pytest.raises(PCDError, match="cannot be written"):
        write_pcd(tmp_path / "a.pcd", base.with_fields(**{"a b": np.zeros(2)}))
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(PCDError, match="VIEWPOINT"):
        write_pcd(tmp_path / "a.pcd", base.replace(sensor_pose=scaled))


# --------------------------------------------------------------------------- PCL's own tools


@pytest.mark.skipif(
    shutil.which("pcl_convert_pcd_ascii_binary") is None,
    reason="PCL's pcl_convert_pcd_ascii_binary is not installed (Debian package pcl-tools)",
)
@pytest.mark.parametrize("ours", ["binary", "binary_compressed", "ascii"])
def test_pcl_reads_what_we_write_and_we_read_what_pcl_writes(tmp_path, ours):
    rng = np.random.default_rng(3)
    n = 12 * 10
    points = rng.normal(size=(n, 3)).astype(np.float32)
    points[::7] = np.nan
    cloud = PointCloud(
        points=points,
        colors=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        normals=rng.normal(size=(n, 3)).astype(np.float32),
        fields={
            "label": rng.integers(0, 1000, n, dtype=np.uint32),
            "ring": rng.integers(0, 64, n, dtype=np.uint16),
            "t": rng.normal(size=n),
        },
        shape=(12, 10),
    )
    src = tmp_path / "ours.pcd"
    write_pcd(src, cloud, ours)
    for code, name in ((0, "ascii"), (1, "binary"), (2, "binary_compressed")):
        dst = tmp_path / f"pcl_{name}.pcd"
        proc = subprocess.run(
            ["pcl_convert_pcd_ascii_binary", str(src), str(dst), str(code)],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert proc.returncode == 0 and dst.exists(), proc.stdout + proc.stderr
        assert read_pcd_header(dst).encoding == name
        back = read_pcd(dst)
        # PCL writes ascii floats with 8 significant digits: equal to that precision.
        _assert_identical(cloud, back, bits=ours != "ascii", approx=name == "ascii")


# --------------------------------------------------------------------------- bad files


_GOOD_HEADER = (
    "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
    "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {enc}\n"
)


def _compressed_payload(n: int) -> bytes:
    soa = np.arange(3 * n, dtype="<f4").tobytes()
    packed = clzf.compress(soa, len(soa) + 64)
    return struct.pack("<II", len(packed), len(soa)) + packed


@pytest.mark.parametrize(
    "content, problem",
    [
        (b"", "empty"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(100), "not ASCII|not a PCD"),
        (b"hello world\nthis is text\n", "not a PCD header"),
        (_GOOD_HEADER.format(n=4, enc="binary").encode() + bytes(40), "truncated"),
        (_GOOD_HEADER.format(n=4, enc="binary_compressed").encode() + b"\x01\x00", "truncated"),
        (
            _GOOD_HEADER.format(n=4, enc="binary_compressed").encode() + _compressed_payload(4)[:-5],
            "truncated",
        ),
        (_GOOD_HEADER.format(n=2, enc="ascii").replace("POINTS 2", "POINTS 3").encode(), "POINTS 3 != WIDTH 2"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("TYPE F F F", "TYPE F F Q").encode(), "unknown TYPE 'Q'"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("SIZE 4 4 4", "SIZE 4 4 3").encode(), "SIZE 3"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("SIZE 4 4 4", "SIZE 4 4 2").encode(), "SIZE 2"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("SIZE 4 4 4", "SIZE 4 4").encode(), "SIZE has 2"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("COUNT 1 1 1", "COUNT 1 1 x").encode(), "COUNT value"),
        (_GOOD_HEADER.format(n=1, enc="zip").encode(), "unknown DATA"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0").encode(), "VIEWPOINT"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0 0 0 0 0").encode(), "quaternion"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("DATA ascii\n", "").encode(), "DATA"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("FIELDS x y z\n", "").encode(), "FIELDS|SIZE has"),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("WIDTH 1\n", "BOGUS 1\n").encode(), "unknown header line"),
        (_GOOD_HEADER.format(n=2, enc="ascii").encode() + b"1 2 3\n44 55\n", "point 2 has 2 values"),
        (_GOOD_HEADER.format(n=2, enc="ascii").encode() + b"1 2 3\n4 5 6 7\n", "point 2 has 4 values"),
        (_GOOD_HEADER.format(n=2, enc="ascii").encode() + b"1 2 3\n4 five 6\n", "'five'"),
        (_GOOD_HEADER.format(n=3, enc="ascii").encode() + b"1 2 3\n4 5 6\n", "truncated"),
        (_GOOD_HEADER.format(n=1, enc="ascii").encode() + b"1 2 1e40\n", "overflows float32"),
        (
            _GOOD_HEADER.format(n=1, enc="ascii").replace("TYPE F F F", "TYPE F F U").encode() + b"1 2 3.5\n",
            "'3.5' is not a valid uint32",
        ),
        (
            _GOOD_HEADER.format(n=1, enc="ascii").replace("TYPE F F F", "TYPE F F I").encode() + b"1 2 -3000000000\n",
            "out of range|outside",
        ),
        (
            _GOOD_HEADER.format(n=1, enc="ascii").replace("FIELDS x y z", "FIELDS x y q").encode() + b"1 2 3\n",
            "no z field",
        ),
        (_GOOD_HEADER.format(n=1, enc="ascii").replace("FIELDS x y z", "FIELDS x y x").encode(), "twice"),
    ],
)  # fmt: skip
def test_bad_files_raise_pcd_error_naming_the_file(tmp_path, content, problem):
    path = tmp_path / "bad.pcd"
    path.write_bytes(content)
    with pytest.raises(PCDError, match=problem) as info:
        read_pcd(path)
    assert str(path) in str(info.value)
    assert info.value.path == str(path)


def test_corrupt_lzf_block_is_a_pcd_error(tmp_path):
    payload = bytearray(_compressed_payload(2000))
    # Point a back-reference far before the start of the output.
    payload[8] = 0xFF
    payload[9] = 0xFF
    path = _write(tmp_path, _GOOD_HEADER.format(n=2000, enc="binary_compressed"), bytes(payload))
    with pytest.raises(PCDError, match="corrupt LZF data: back-reference at input byte 0 reaches before "
                                       "the start of the output") as info:
        read_pcd(path)
    assert str(info.value).removeprefix(f"{path}: ").count("corrupt") == 1  # said once, with the fault and where


def test_uncompressed_size_disagreeing_with_header_is_a_pcd_error(tmp_path):
    payload = bytearray(_compressed_payload(10))
    payload[4:8] = struct.pack("<I", 10 * 12 + 4)
    path = _write(tmp_path, _GOOD_HEADER.format(n=10, enc="binary_compressed"), bytes(payload))
    with pytest.raises(PCDError, match="uncompressed"):
        read_pcd(path)


@pytest.mark.parametrize("encoding", ["binary", "ascii", "binary_compressed"])
def test_huge_point_claims_fail_fast_without_allocating(tmp_path, encoding):
    n = 10**12
    header = _GOOD_HEADER.format(n=n, enc=encoding)
    payload = _compressed_payload(4) if encoding == "binary_compressed" else b"1 2 3\n" * 4
    path = _write(tmp_path, header, payload)
    tracemalloc.start()
    try:
        with pytest.raises(PCDError, match="truncated|uncompressed"):
            read_pcd(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2**20


def test_plausible_compressed_claim_beyond_lzf_ratio_fails_fast(tmp_path):
    # 50M points x 12 bytes = 600 MB fits in a uint32, but 20 compressed bytes cannot hold it.
    n = 50_000_000
    payload = struct.pack("<II", 20, n * 12) + bytes(20)
    path = _write(tmp_path, _GOOD_HEADER.format(n=n, enc="binary_compressed"), payload)
    tracemalloc.start()
    try:
        with pytest.raises(PCDError, match="cannot expand"):
            read_pcd(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2**20


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(PCDError, match="no such file"):
        read_pcd(tmp_path / "nope.pcd")
    with pytest.raises(PCDError, match="directory"):
        read_pcd(tmp_path)


def test_random_bytes_are_a_pcd_error(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "random.pcd"
    for _ in range(20):
        path.write_bytes(rng.integers(0, 256, 500, dtype=np.uint8).tobytes())
        with pytest.raises(PCDError):
            read_pcd(path)


@pytest.fixture(scope="module")
def small_files(tmp_path_factory):
    """One small valid file per encoding, as bytes."""
    rng = np.random.default_rng(1)
    cloud = PointCloud(
        points=rng.normal(size=(20, 3)).astype(np.float32),
        colors=rng.integers(0, 256, (20, 3), dtype=np.uint8),
        fields={"label": np.arange(20, dtype=np.uint16), "alpha": np.full(20, 9, np.uint8)},
        shape=(4, 5),
    )
    out = {}
    for encoding in ("ascii", "binary", "binary_compressed"):
        path = tmp_path_factory.mktemp("small") / f"{encoding}.pcd"
        write_pcd(path, cloud, encoding)
        out[encoding] = path.read_bytes()
    return out


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    encoding=st.sampled_from(["ascii", "binary", "binary_compressed"]),
    cut=st.integers(0, 2000),
    flips=st.lists(st.tuples(st.integers(0, 2000), st.integers(0, 255)), max_size=4),
)
def test_damaged_files_read_or_raise_pcd_error_never_crash(
    tmp_path, small_files, encoding, cut, flips
):
    data = bytearray(small_files[encoding])
    for pos, value in flips:
        if pos < len(data):
            data[pos] = value
    data = data[: max(0, len(data) - cut)] if cut % 3 else data
    path = tmp_path / "damaged.pcd"
    path.write_bytes(bytes(data))
    try:
        cloud = read_pcd(path)
    except PCDError as exc:
        assert str(path) in str(exc)
    else:
        assert isinstance(cloud, PointCloud)


@pytest.mark.parametrize("encoding", ["binary", "binary_compressed"])
def test_header_check_finds_truncated_data_without_reading_it(tmp_path, encoding):
    """read_pcd_header alone (what commands use to check every input before writing any
    output) already refuses a file whose data was cut short."""
    from occlusion_cli.io.pcd import read_pcd_header

    rng = np.random.default_rng(0)
    path = tmp_path / "cut.pcd"
    write_pcd(path, PointCloud(rng.normal(size=(500, 3)).astype(np.float32)), encoding=encoding)
    whole = path.read_bytes()
    read_pcd_header(path)  # the intact file passes
    path.write_bytes(whole[: len(whole) - 40])
    with pytest.raises(PCDError, match="truncated data") as info:
        read_pcd_header(path)
    assert str(path) in str(info.value)
