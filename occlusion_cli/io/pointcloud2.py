"""PointField layouts (ROS PointCloud2, foxglove.PointCloud) to and from :class:`PointCloud`.

A PointCloud2 message describes its binary blob by a list of ``PointField`` (name, byte offset,
datatype, count), a ``point_step`` (bytes per point, often larger than the fields: padding), a
``row_step`` (bytes per row, at least ``width * point_step``) and ``is_bigendian``. This module
turns such a blob into a :class:`~occlusion_cli.cloud.PointCloud` with one numpy structured
dtype (explicit offsets and itemsize), so decoding is a few vectorised copies and never a loop
over points.

Field mapping follows the PCD reader's conventions:

- ``x y z`` -> ``points`` (float32 when all three are float32, else float64);
- ``rgb`` / ``rgba`` (packed 0xAARRGGBB in a float32 or a uint32, as PCL writes them) ->
  ``colors`` uint8 (N, 3); the alpha byte of ``rgba`` -> ``fields["alpha"]`` uint8 (a layout
  with both is refused);
- ``normal_x normal_y normal_z`` -> ``normals``;
- every other field -> ``fields[name]`` in its own dtype (native byte order), shape (N,) or
  (N, count) when count > 1. Fields named ``_`` are padding (PCL's convention) and dropped.

Organized clouds (height > 1) keep their (height, width) shape.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import OccludeError

# sensor_msgs/PointField datatype constants.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)

#: ROS PointField datatype -> numpy scalar type code (byte order added per message).
ROS_DATATYPES: dict[int, str] = {
    INT8: "i1",
    UINT8: "u1",
    INT16: "i2",
    UINT16: "u2",
    INT32: "i4",
    UINT32: "u4",
    FLOAT32: "f4",
    FLOAT64: "f8",
}
_NUMPY_TO_ROS = {np.dtype(code).newbyteorder("<"): dt for dt, code in ROS_DATATYPES.items()}

#: foxglove.PackedElementField.NumericType -> ROS datatype (Foxglove numbers them differently).
FOXGLOVE_TO_ROS: dict[int, int] = {
    1: UINT8,
    2: INT8,
    3: UINT16,
    4: INT16,
    5: UINT32,
    6: INT32,
    7: FLOAT32,
    8: FLOAT64,
}
ROS_TO_FOXGLOVE: dict[int, int] = {ros: fox for fox, ros in FOXGLOVE_TO_ROS.items()}
#: foxglove.PackedElementField.NumericType names (as the JSON encoding may spell them) -> number.
FOXGLOVE_TYPE_NAMES: dict[str, int] = {
    "UINT8": 1, "INT8": 2, "UINT16": 3, "INT16": 4, "UINT32": 5, "INT32": 6, "FLOAT32": 7, "FLOAT64": 8,
}

# Refuse clouds whose declared size would need absurd allocations (a corrupt header).
MAX_POINTS = 200_000_000


class PointCloudLayoutError(OccludeError):
    """A PointCloud2-style layout is inconsistent (fields past point_step, data length, ...).

    Readers catch it and re-raise it as an :class:`~occlusion_cli.errors.MCAPError` naming the
    file, topic and message index.
    """


@dataclasses.dataclass(frozen=True)
class PointField:
    """One field of a point layout: ``name``, byte ``offset`` in the point, ROS ``datatype``
    (1-8, see :data:`ROS_DATATYPES`) and element ``count``."""

    name: str
    offset: int
    datatype: int
    count: int = 1

    @property
    def itemsize(self) -> int:
        return np.dtype(ROS_DATATYPES[self.datatype]).itemsize


def layout_dtype(fields: Sequence[PointField], point_step: int, is_bigendian: bool) -> np.dtype:
    """The numpy structured dtype of one point: every field at its offset, itemsize point_step.

    Raises :class:`PointCloudLayoutError` for an unknown datatype, a field past point_step,
    a duplicate name or a count of 0.
    """
    order = ">" if is_bigendian else "<"
    names: list[str] = []
    formats: list[object] = []
    offsets: list[int] = []
    seen: set[str] = set()
    if point_step <= 0:
        raise PointCloudLayoutError(f"point_step must be positive, got {point_step}")
    for f in fields:
        if f.datatype not in ROS_DATATYPES:
            raise PointCloudLayoutError(f"field {f.name!r} has unknown datatype {f.datatype}")
        if f.count < 1:
            # ROS drivers sometimes write count=0 meaning 1; PCL treats it as 1 too.
            f = dataclasses.replace(f, count=1)
        if f.name in seen:
            raise PointCloudLayoutError(f"field {f.name!r} appears twice")
        seen.add(f.name)
        end = f.offset + f.itemsize * f.count
        if f.offset < 0 or end > point_step:
            raise PointCloudLayoutError(
                f"field {f.name!r} spans bytes {f.offset}-{end} but point_step is {point_step}"
            )
        if f.name == "_":
            continue
        base = np.dtype(order + ROS_DATATYPES[f.datatype])
        names.append(f.name)
        formats.append(base if f.count == 1 else (base, (f.count,)))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def _native(arr: np.ndarray) -> np.ndarray:
    """A contiguous copy in native byte order (fields must not alias the message buffer)."""
    return np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("="))


def unpack_rgb(packed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split packed 0xAARRGGBB colours (uint32 values, shape (N,)) into (colors (N, 3) uint8,
    alpha (N,) uint8)."""
    # little-endian bytes of 0xAARRGGBB are B, G, R, A: byte copies, not shifted passes
    bgra = packed.astype("<u4", copy=False).view(np.uint8).reshape(len(packed), 4)
    return rgb_of_bgra(bgra), bgra[:, 3].copy()


def rgb_of_bgra(bgra: np.ndarray) -> np.ndarray:
    """(N, 4) uint8 B, G, R, A -> a C-contiguous (N, 3) R, G, B, column by column: 5x a copy
    of the reversed view (``bgra[:, 2::-1]``) on a VGA frame; a fancy-indexed gather would
    leave a non-contiguous array that every kernel then copies."""
    rgb = np.empty((len(bgra), 3), dtype=np.uint8)
    for k in range(3):
        rgb[:, k] = bgra[:, 2 - k]
    return rgb


def pack_rgb(colors: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
    """Pack colours (N, 3) uint8 (and alpha (N,) uint8, default 255) into uint32 0xAARRGGBB."""
    c = colors.astype(np.uint32)
    a = np.full(len(c), 255, np.uint32) if alpha is None else alpha.astype(np.uint32)
    return (a << 24) | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


def _gathered(records: np.ndarray, layout: Any, names: set[str], is_bigendian: bool
              ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, str | None] | None:
    """The points (n, 3) float32, colours, alpha and the colour field's name of the common
    layout (little-endian float32 x, y, z and at most one 4-byte packed colour, contiguous
    records, on a little-endian machine) from one compiled pass, or None: the numpy path then
    decodes (and refuses) what this does not take. The same bytes either way (tested)."""
    from occlusion_cli import _kernels

    if is_bigendian or sys.byteorder != "little" or not records.flags.c_contiguous or not _kernels.available():
        return None
    if any(layout[c][0] != np.dtype("<f4") for c in "xyz"):
        return None
    key = "rgb" if "rgb" in names else "rgba" if "rgba" in names else None
    if key is not None and (layout[key][0].shape != () or layout[key][0].itemsize != 4):
        return None
    points, colors, alpha = _kernels.gather_xyz_rgb(
        records, layout["x"][1], layout["y"][1], layout["z"][1], None if key is None else layout[key][1])
    return points, colors, alpha, key


def decode_points(
    fields: Sequence[PointField],
    data: bytes | bytearray | memoryview,
    *,
    width: int,
    height: int,
    point_step: int,
    row_step: int | None = None,
    is_bigendian: bool = False,
    stamp_ns: int = 0,
    frame_id: str = "",
) -> PointCloud:
    """Decode a PointCloud2 blob into a :class:`PointCloud` (see the module doc for the mapping).

    ``data`` must hold exactly ``row_step * height`` bytes (``row_step`` defaults to
    ``width * point_step``; rows may be padded beyond that). The result owns its arrays: the
    message buffer can be released afterwards. A cloud with ``height > 1`` is organized with
    shape (height, width).
    """
    width, height, point_step = int(width), int(height), int(point_step)
    row_step = width * point_step if row_step is None else int(row_step)
    if width < 0 or height < 0:
        raise PointCloudLayoutError(f"negative size {width}x{height}")
    if width * height > MAX_POINTS:
        raise PointCloudLayoutError(f"{width}x{height} points is beyond the supported size")
    dtype = layout_dtype(fields, point_step, is_bigendian)
    names = set(dtype.names or ())
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise PointCloudLayoutError(f"no {'/'.join(missing)} field (fields: {sorted(names)})")
    if row_step < width * point_step:
        raise PointCloudLayoutError(
            f"row_step {row_step} is smaller than width*point_step = {width}*{point_step}"
        )
    buf = memoryview(data).cast("B")
    expected = row_step * height
    if len(buf) != expected:
        raise PointCloudLayoutError(
            f"data holds {len(buf)} bytes but height*row_step = {height}*{row_step} = {expected}"
            f" (width {width}, point_step {point_step})"
        )
    if row_step == width * point_step:
        records = np.frombuffer(buf, dtype=dtype, count=width * height)
    else:
        rows = np.frombuffer(buf, dtype=np.uint8).reshape(height, row_step)[:, : width * point_step]
        records = np.frombuffer(np.ascontiguousarray(rows).data, dtype=dtype, count=width * height)
    n = width * height
    layout = dtype.fields
    assert layout is not None  # a structured dtype always has fields

    for c in "xyz":
        if layout[c][0].shape != ():
            raise PointCloudLayoutError(f"field {c!r} must have count 1")
    colors = None
    extra: dict[str, np.ndarray] = {}
    if {"rgb", "rgba"} <= names:
        # PointCloud holds one colour attribute (and the PCD reader refuses the same layout).
        raise PointCloudLayoutError("fields 'rgb' and 'rgba' both present: expected one packed colour")
    gathered = _gathered(records, layout, names, is_bigendian)
    if gathered is not None:  # the common layout, in one compiled pass: the same arrays
        points, colors, alpha, key = gathered
        if key == "rgba" and alpha is not None:
            extra["alpha"] = alpha
    else:
        coord_dtypes = {layout[c][0].base.newbyteorder("=") for c in "xyz"}
        pdt = np.float32 if coord_dtypes == {np.dtype(np.float32)} else np.float64
        points = np.empty((n, 3), dtype=pdt)
        with np.errstate(invalid="ignore"):  # a signalling NaN widened to float64 is just NaN
            for i, c in enumerate("xyz"):
                points[:, i] = records[c]
        for key in ("rgb", "rgba"):
            if key not in names:
                continue
            base = layout[key][0]
            if base.shape != () or base.itemsize != 4:
                raise PointCloudLayoutError(f"field {key!r} must be one 4-byte value (packed colour)")
            # Reinterpret the four bytes as an integer in the message's byte order: the float
            # packing PCL uses is a bit pattern, not a number.
            raw = np.ascontiguousarray(records[key])
            packed = raw.view(raw.dtype.byteorder + "u4").astype(np.uint32)
            colors, alpha = unpack_rgb(packed)
            if key == "rgba":
                extra["alpha"] = alpha
    normals = None
    if {"normal_x", "normal_y", "normal_z"} <= names:
        common = np.result_type(*(layout[f"normal_{a}"][0].base for a in "xyz"))
        normals = np.empty((n, 3), dtype=np.float32 if common == np.float32 else np.float64)
        with np.errstate(invalid="ignore"):
            for i, a in enumerate("xyz"):
                normals[:, i] = records[f"normal_{a}"]
    handled = {"x", "y", "z", "rgb", "rgba"}
    if normals is not None:
        handled |= {"normal_x", "normal_y", "normal_z"}
    for name in dtype.names or ():
        if name in handled:
            continue
        if name in ("normal_x", "normal_y", "normal_z"):
            name_out = name + "_"  # an incomplete normal triple cannot be an attribute
        else:
            name_out = name
        extra[name_out] = _native(records[name])
    return PointCloud(
        points=points,
        colors=colors,
        normals=normals,
        fields=extra,
        shape=(height, width) if height > 1 else None,
        stamp_ns=stamp_ns,
        frame_id=frame_id,
    )


def encode_points(
    cloud: PointCloud, field_names: Sequence[str] | None = None
) -> tuple[list[PointField], int, bytes]:
    """Lay a cloud out as a little-endian PointCloud2 blob: (fields, point_step, data bytes).

    ``x y z`` are float32 (float64 when the cloud's points are float64), colours become a
    packed uint32 ``rgba`` field (0xAARRGGBB) when the cloud has a uint8 ``alpha`` field, else
    ``rgb`` (0xFFRRGGBB, which Foxglove and PCL read as 0xRRGGBB), normals
    ``normal_x/y/z``, then the chosen ``fields`` (default: all) with count > 1 for (N, k)
    arrays. Datatypes that ROS lacks (int64, bool) are refused.
    """
    n = len(cloud)
    pdt = np.dtype("<f8") if cloud.points.dtype == np.float64 else np.dtype("<f4")
    columns: list[tuple[str, np.dtype, int, np.ndarray]] = [
        (c, pdt, 1, cloud.points[:, i]) for i, c in enumerate("xyz")
    ]
    alpha = cloud.fields.get("alpha")
    keep_alpha = alpha is not None and alpha.dtype == np.uint8 and alpha.ndim == 1
    if cloud.colors is not None:
        # As the PCD writer: "rgba" carries a uint8 alpha field, else "rgb" with alpha 255.
        columns.append(
            ("rgba" if keep_alpha else "rgb", np.dtype("<u4"), 1,
             pack_rgb(cloud.colors, alpha if keep_alpha else None))
        )
    if cloud.normals is not None:
        ndt = np.dtype("<f8") if cloud.normals.dtype == np.float64 else np.dtype("<f4")
        for i, a in enumerate("xyz"):
            columns.append((f"normal_{a}", ndt, 1, cloud.normals[:, i]))
    names = list(cloud.fields) if field_names is None else list(field_names)
    for name in names:
        arr = cloud.field(name)
        if name == "alpha" and cloud.colors is not None and keep_alpha:
            continue
        base = arr.dtype.newbyteorder("<")
        if base == np.dtype(bool):
            base, arr = np.dtype("u1"), arr.astype(np.uint8)
        if base not in _NUMPY_TO_ROS:
            raise PointCloudLayoutError(f"field {name!r} has dtype {arr.dtype}, which PointField lacks")
        columns.append((name, base, 1 if arr.ndim == 1 else arr.shape[1], arr))
    fields: list[PointField] = []
    offset = 0
    formats = []
    for name, dt, count, _ in columns:
        # Align each field to its own size, as C structs (and PCL) do.
        offset = -(-offset // dt.itemsize) * dt.itemsize
        fields.append(PointField(name, offset, _NUMPY_TO_ROS[dt], count))
        formats.append(dt if count == 1 else (dt, (count,)))
        offset += dt.itemsize * count
    point_step = -(-offset // 4) * 4
    dtype = np.dtype(
        {
            "names": [c[0] for c in columns],
            "formats": formats,
            "offsets": [f.offset for f in fields],
            "itemsize": point_step,
        }
    )
    out = np.zeros(n, dtype=dtype)
    for name, _, _, arr in columns:
        out[name] = arr
    return fields, point_step, out.tobytes()
