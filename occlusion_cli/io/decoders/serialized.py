"""ROS serialized messages (ROS 1 and ROS 2 CDR) read with bounds checks, and the
``sensor_msgs/PointCloud2`` parser both encodings share.

The parser slices the point blob out of the message without copying it (the blob is then
decoded by :func:`occlusion_cli.io.pointcloud2.decode_points`, which copies into arrays the
cloud owns), bounds every length against the message, and raises
:class:`~occlusion_cli.io.pointcloud2.PointCloudLayoutError` for anything that does not fit.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Callable

from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.messages import POINTCLOUD2, Schema, normalize_type
from occlusion_cli.io.pointcloud2 import PointCloudLayoutError, PointField, decode_points

# No real PointCloud2 has more fields than this; a corrupt count must not loop for long.
MAX_POINT_FIELDS = 10_000


@dataclasses.dataclass
class PointCloud2Message:
    """The parts of a ``sensor_msgs/PointCloud2``; ``data`` is a view into the message."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    fields: list[PointField]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview

    def to_cloud(self) -> PointCloud:
        return decode_points(
            self.fields,
            self.data,
            width=self.width,
            height=self.height,
            point_step=self.point_step,
            row_step=self.row_step,
            is_bigendian=self.is_bigendian,
            stamp_ns=self.stamp_ns,
            frame_id=self.frame_id,
        )


class Cursor:
    """Bounds-checked reading of a serialized message (ROS 1 or CDR, either byte order).

    ``align``: CDR aligns each primitive to its size, counted from ``origin`` (after the
    4-byte encapsulation header); ROS 1 packs without alignment.
    """

    __slots__ = ("buf", "pos", "order", "origin", "align")

    def __init__(self, buf: memoryview, pos: int, order: str, align: bool) -> None:
        self.buf, self.pos, self.order, self.origin, self.align = buf, pos, order, pos, align

    def _aligned(self, n: int) -> None:
        if self.align:
            self.pos += (-(self.pos - self.origin)) % n

    def u8(self) -> int:
        if self.pos + 1 > len(self.buf):
            raise PointCloudLayoutError("message ends early")
        v = self.buf[self.pos]
        self.pos += 1
        return int(v)

    def u32(self) -> int:
        self._aligned(4)
        if self.pos + 4 > len(self.buf):
            raise PointCloudLayoutError("message ends early")
        (v,) = struct.unpack_from(self.order + "I", self.buf, self.pos)
        self.pos += 4
        return int(v)

    def i32(self) -> int:
        v = self.u32()
        return v - (1 << 32) if v >= 1 << 31 else v

    def blob(self) -> memoryview:
        n = self.u32()
        if self.pos + n > len(self.buf):
            raise PointCloudLayoutError(f"a {n}-byte array runs past the message end")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def string(self) -> str:
        raw = bytes(self.blob())
        if self.align and raw.endswith(b"\x00"):  # CDR strings carry their terminator
            raw = raw[:-1]
        return raw.decode("utf-8", "replace")


def parse_pointcloud2_body(c: Cursor, ros1: bool) -> PointCloud2Message:
    """Parse a PointCloud2 from ``c`` (ROS 1 headers carry a seq and unsigned seconds)."""
    if ros1:
        c.u32()  # seq
        sec, nsec = c.u32(), c.u32()
    else:
        sec, nsec = c.i32(), c.u32()
    frame_id = c.string()
    height, width = c.u32(), c.u32()
    nfields = c.u32()
    if nfields > MAX_POINT_FIELDS:
        raise PointCloudLayoutError(f"{nfields} point fields is not plausible")
    fields = []
    for _ in range(nfields):
        name = c.string()
        offset = c.u32()
        datatype = c.u8()
        count = c.u32()
        fields.append(PointField(name, offset, datatype, count))
    is_bigendian = bool(c.u8())
    point_step, row_step = c.u32(), c.u32()
    data = c.blob()
    return PointCloud2Message(sec * 1_000_000_000 + nsec, frame_id, height, width, fields,
                              is_bigendian, point_step, row_step, data)


class PointCloud2DecoderFactory:
    """``sensor_msgs/PointCloud2`` messages of one serialization to clouds (the mcap plug-in
    convention: ``decoder_for`` returns a decoding function, or None when the encoding or the
    type is not this factory's). Subclasses name the encoding and its parser."""

    encoding: str

    @staticmethod
    def parse(buf: memoryview) -> PointCloud2Message:
        raise NotImplementedError

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[memoryview], PointCloud] | None:
        if message_encoding != self.encoding or schema is None or normalize_type(schema.name) != POINTCLOUD2:
            return None
        parse = self.parse
        return lambda data: parse(data).to_cloud()

    def describe(self, message_encoding: str, schema: Schema | None) -> Callable[[memoryview], PointCloud2Message] | None:
        """A parser of the message without its points (``occlude info``)."""
        if self.decoder_for(message_encoding, schema) is None:
            return None
        return self.parse
