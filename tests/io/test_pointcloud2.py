"""PointField layouts -> PointCloud: every datatype, padding, count > 1, big-endian, rgb packing.

Expected values are built point by point with ``struct`` (an independent encoder), never from
the decoder's own output.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.pointcloud2 import (
    FLOAT32,
    FLOAT64,
    INT8,
    INT16,
    INT32,
    UINT8,
    UINT16,
    UINT32,
    PointCloudLayoutError,
    PointField,
    decode_points,
    encode_points,
)

STRUCT_CODES = {INT8: "b", UINT8: "B", INT16: "h", UINT16: "H", INT32: "i", UINT32: "I",
                FLOAT32: "f", FLOAT64: "d"}

# A deliberately awkward layout: gaps between fields, every datatype, a count-3 field and a
# point_step larger than the fields need.
LAYOUT = [
    PointField("x", 0, FLOAT32),
    PointField("y", 4, FLOAT32),
    PointField("z", 8, FLOAT32),
    PointField("i8", 13, INT8),
    PointField("u8", 14, UINT8),
    PointField("i16", 16, INT16),
    PointField("u16", 18, UINT16),
    PointField("i32", 20, INT32),
    PointField("u32", 24, UINT32),
    PointField("f64", 32, FLOAT64),
    PointField("triple", 40, FLOAT32, 3),
]
STEP = 60


def _values(k: int) -> dict[str, object]:
    return {
        "x": 0.5 * k, "y": -1.25 * k, "z": float("nan") if k == 2 else 2.0 + k,
        "i8": -100 + k, "u8": 200 + k, "i16": -30000 + k, "u16": 60000 + k,
        "i32": -2_000_000_000 + k, "u32": 4_000_000_000 + k, "f64": math.pi * k,
        "triple": (k, k + 0.5, -k),
    }


def _pack(values: list[dict[str, object]], order: str, row_pad: int = 0, width: int | None = None) -> bytes:
    out = bytearray()
    width = width or len(values)
    for i, v in enumerate(values):
        rec = bytearray(b"\xee" * STEP)  # padding bytes are garbage on purpose
        for f in LAYOUT:
            code = STRUCT_CODES[f.datatype]
            val = v[f.name]
            vals = val if isinstance(val, tuple) else (val,)
            struct.pack_into(order + code * f.count, rec, f.offset, *vals)
        out += rec
        if (i + 1) % width == 0:
            out += b"\xab" * row_pad
    return bytes(out)


def _check(cloud: PointCloud, values: list[dict[str, object]]) -> None:
    assert cloud.points.dtype == np.float32
    for k, v in enumerate(values):
        for axis, c in enumerate("xyz"):
            expect = np.float32(v[c])
            got = cloud.points[k, axis]
            assert (np.isnan(expect) and np.isnan(got)) or got == expect
        for name in ("i8", "u8", "i16", "u16", "i32", "u32"):
            assert cloud.fields[name][k] == v[name], name
        assert cloud.fields["f64"][k] == v["f64"]
        np.testing.assert_array_equal(cloud.fields["triple"][k], np.float32(v["triple"]))
    assert cloud.fields["u32"].dtype == np.uint32 and cloud.fields["i8"].dtype == np.int8
    assert cloud.fields["triple"].shape == (len(values), 3)


@pytest.mark.parametrize("bigendian", [False, True])
def test_every_datatype_padding_and_count(bigendian: bool) -> None:
    values = [_values(k) for k in range(5)]
    data = _pack(values, ">" if bigendian else "<")
    cloud = decode_points(LAYOUT, data, width=5, height=1, point_step=STEP, is_bigendian=bigendian,
                          stamp_ns=7, frame_id="lidar")
    _check(cloud, values)
    assert cloud.shape is None and cloud.stamp_ns == 7 and cloud.frame_id == "lidar"
    # decoded fields are native-endian copies, not views of the message buffer
    assert cloud.fields["u32"].dtype.byteorder in ("=", "|", "<")


def test_organized_with_row_padding_keeps_shape() -> None:
    values = [_values(k) for k in range(6)]
    data = _pack(values, "<", row_pad=8, width=3)
    cloud = decode_points(LAYOUT, data, width=3, height=2, point_step=STEP, row_step=3 * STEP + 8)
    assert cloud.shape == (2, 3)
    _check(cloud, values)


@pytest.mark.parametrize("as_float", [True, False])
def test_rgb_packed_as_float_or_uint32(as_float: bool) -> None:
    colours = [(255, 0, 10), (1, 2, 3), (128, 64, 32)]
    layout = [PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32), PointField("z", 8, FLOAT32),
              PointField("rgb", 16, FLOAT32 if as_float else UINT32)]
    data = bytearray()
    for r, g, b in colours:
        packed = (r << 16) | (g << 8) | b
        rgb_bytes = struct.pack("<I", packed)
        if as_float:  # PCL's float packing: the same four bytes read as a float
            rgb_bytes = struct.pack("<f", struct.unpack("<f", rgb_bytes)[0])
        data += struct.pack("<fff", 1, 2, 3) + b"\0" * 4 + rgb_bytes
    cloud = decode_points(layout, bytes(data), width=3, height=1, point_step=20)
    np.testing.assert_array_equal(cloud.colors, np.array(colours, np.uint8))
    assert "alpha" not in cloud.fields


def test_rgba_alpha_and_normals_and_padding_field() -> None:
    layout = [PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32), PointField("z", 8, FLOAT32),
              PointField("_", 12, UINT8, 4), PointField("rgba", 16, UINT32),
              PointField("normal_x", 20, FLOAT32), PointField("normal_y", 24, FLOAT32),
              PointField("normal_z", 28, FLOAT32)]
    data = struct.pack(">fff4sIfff", 1, 2, 3, b"pads", (77 << 24) | (10 << 16) | (20 << 8) | 30, 0, 0.6, 0.8)
    cloud = decode_points(layout, data, width=1, height=1, point_step=32, is_bigendian=True)
    assert cloud.colors.tolist() == [[10, 20, 30]]
    assert cloud.fields["alpha"].tolist() == [77]
    np.testing.assert_allclose(cloud.normals, [[0, 0.6, 0.8]], rtol=1e-7)
    assert "_" not in cloud.fields


@pytest.mark.parametrize(
    ("layout", "step", "nbytes", "message"),
    [
        ([PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32), PointField("z", 8, FLOAT32)], 12, 23, "data holds 23 bytes"),
        ([PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32), PointField("z", 10, FLOAT32)], 12, 24, "spans bytes 10-14"),
        ([PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32), PointField("z", 8, 9)], 12, 24, "unknown datatype 9"),
        ([PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32)], 12, 24, "no z field"),
    ],
)
def test_inconsistent_layouts_are_refused(layout, step, nbytes, message) -> None:
    with pytest.raises(PointCloudLayoutError, match=message):
        decode_points(layout, b"\0" * nbytes, width=2, height=1, point_step=step)


def test_absurd_size_is_refused_before_allocating() -> None:
    layout = [PointField(c, 4 * i, FLOAT32) for i, c in enumerate("xyz")]
    with pytest.raises(PointCloudLayoutError):
        decode_points(layout, b"", width=2**31, height=2**31, point_step=12)


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(0, 40),
    organized=st.booleans(),
    with_colors=st.booleans(),
    with_alpha=st.booleans(),
    seed=st.integers(0, 2**31),
)
def test_encode_decode_round_trip(n: int, organized: bool, with_colors: bool, with_alpha: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)).astype(np.float32)
    if n:
        pts[0, 1] = np.nan
    fields = {"label": rng.integers(-5, 5, n).astype(np.int32),
              "hist": rng.random((n, 4)).astype(np.float64),
              "ring": rng.integers(0, 255, n).astype(np.uint8)}
    colors = rng.integers(0, 256, (n, 3)).astype(np.uint8) if with_colors else None
    if with_colors and with_alpha:
        fields["alpha"] = rng.integers(0, 256, n).astype(np.uint8)
    shape = (2, n // 2) if organized and n >= 4 and n % 2 == 0 else None
    cloud = PointCloud(pts, colors=colors, fields=fields, shape=shape)
    layout, step, data = encode_points(cloud)
    height, width = shape if shape else (1, n)
    back = decode_points(layout, data, width=width, height=height, point_step=step)
    np.testing.assert_array_equal(back.points, pts)
    assert back.shape == (shape if shape and shape[0] > 1 else None)
    if with_colors:
        np.testing.assert_array_equal(back.colors, colors)
    for name, values in fields.items():
        np.testing.assert_array_equal(back.fields[name], values)
        assert back.fields[name].dtype == values.dtype


def test_foxglove_numeric_types_match_the_official_schema() -> None:
    """FOXGLOVE_TO_ROS and FOXGLOVE_TYPE_NAMES against foxglove's own enum and ROS's names."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField

    from occlusion_cli.io.pointcloud2 import FOXGLOVE_TO_ROS, FOXGLOVE_TYPE_NAMES

    official = {name: number for name, number in PackedElementField.NumericType.items() if name != "UNKNOWN"}
    assert FOXGLOVE_TYPE_NAMES == official
    ros = {"INT8": INT8, "UINT8": UINT8, "INT16": INT16, "UINT16": UINT16, "INT32": INT32,
           "UINT32": UINT32, "FLOAT32": FLOAT32, "FLOAT64": FLOAT64}
    assert FOXGLOVE_TO_ROS == {official[name]: ros[name] for name in official}


def test_rgb_and_rgba_together_are_refused() -> None:
    # PointCloud has one colour attribute; keeping the second raw in fields is impossible
    # (fields may not shadow attributes), so the layout is refused as the PCD reader does.
    fields = [PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32), PointField("z", 8, FLOAT32),
              PointField("rgb", 12, UINT32), PointField("rgba", 16, UINT32)]
    blob = struct.pack("<fffII", 1.0, 2.0, 3.0, 0x00102030, 0x80405060)
    with pytest.raises(PointCloudLayoutError, match="'rgb' and 'rgba' both present"):
        decode_points(fields, blob, width=1, height=1, point_step=20)


@pytest.mark.parametrize("colour", [None, "rgb", "rgba"])
@pytest.mark.parametrize("row_pad", [0, 12])
def test_compiled_gather_gives_numpys_arrays_bit_for_bit(colour, row_pad, monkeypatch) -> None:
    """The common layout (little-endian float32 x, y, z, one packed colour) is decoded in one
    compiled pass: the same points (NaN payloads and signalling NaNs bit for bit), colours,
    alpha and other fields as the numpy path, with the coordinates in any order and at any
    offset, padded records and padded rows."""
    from occlusion_cli import _kernels
    from occlusion_cli.io import pointcloud2

    if not _kernels.available():
        pytest.skip("compiled kernels not built")
    rng = np.random.default_rng(5 if colour is None else len(colour) + row_pad)
    fields = [PointField("z", 0, FLOAT32), PointField("label", 4, UINT16), PointField("x", 8, FLOAT32),
              PointField("y", 13, FLOAT32)]  # y not 4-aligned
    if colour:
        fields.append(PointField(colour, 20, FLOAT32 if colour == "rgb" else UINT32))
    step, width, height = 28, 37, 5
    n = width * height
    data = bytearray(rng.integers(0, 256, (width * step + row_pad) * height, dtype=np.uint8).tobytes())
    bits = [0x7FC00000, 0x7FA00001, 0xFFC01234, 0x00000001, 0x80000000]  # quiet, signalling NaN, denormal, -0
    for i in range(0, n, 7):  # some coordinates with special bit patterns
        rec = (i // width) * (width * step + row_pad) + (i % width) * step
        struct.pack_into("<I", data, rec + 8, bits[i % len(bits)])
    kw = dict(width=width, height=height, point_step=step, row_step=width * step + row_pad)
    calls = []
    real = _kernels.gather_xyz_rgb
    monkeypatch.setattr(_kernels, "gather_xyz_rgb", lambda *a: calls.append(1) or real(*a))
    fast = decode_points(fields, bytes(data), **kw)
    assert calls, "the compiled path was not taken"
    monkeypatch.setattr(pointcloud2, "_gathered", lambda *a: None)
    slow = decode_points(fields, bytes(data), **kw)
    assert fast.points.dtype == slow.points.dtype == np.float32
    assert fast.points.tobytes() == slow.points.tobytes() and fast.points.flags.c_contiguous
    if colour:
        assert fast.colors.tobytes() == slow.colors.tobytes() and fast.colors.shape == (n, 3)
    else:
        assert fast.colors is None and slow.colors is None
    assert sorted(fast.fields) == sorted(slow.fields)
    for name in fast.fields:
        assert fast.fields[name].tobytes() == slow.fields[name].tobytes(), name
    assert fast.shape == slow.shape == (height, width)


def test_layouts_the_compiled_gather_does_not_take_still_decode() -> None:
    """float64 or big-endian coordinates decode through numpy; a colour of another size is
    refused there as before."""
    rec = struct.pack("<ddd", 1.0, 2.0, 3.0)
    cloud = decode_points([PointField("x", 0, FLOAT64), PointField("y", 8, FLOAT64), PointField("z", 16, FLOAT64)],
                          rec, width=1, height=1, point_step=24)
    assert cloud.points.dtype == np.float64 and cloud.points.tolist() == [[1.0, 2.0, 3.0]]
    xyz = [PointField("x", 0, FLOAT32), PointField("y", 4, FLOAT32), PointField("z", 8, FLOAT32)]
    cloud = decode_points(xyz, struct.pack(">fff", 1.0, 2.0, 3.0), width=1, height=1, point_step=12,
                          is_bigendian=True)
    assert cloud.points.tolist() == [[1.0, 2.0, 3.0]]
    with pytest.raises(PointCloudLayoutError, match="4-byte"):
        decode_points([*xyz, PointField("rgb", 12, FLOAT64)], bytes(20), width=1, height=1, point_step=20)
