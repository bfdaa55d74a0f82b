"""The camera messages of an RGB-D recording, parsed with bounds checks (ROS 1 and ROS 2 CDR).

``sensor_msgs/Image``, ``sensor_msgs/CompressedImage`` and ``sensor_msgs/CameraInfo`` are read
here, as the PointCloud2 parser reads clouds (:mod:`occlusion_cli.io.decoders.serialized`): the
pixel blob is a view into the message (not copied), every length is checked against the
message, and anything that does not fit raises :class:`ValueError` with the reason. The field
order is the same in ROS 1 and ROS 2 (only the header and the spelling of CameraInfo's ``D K R
P`` differ), so one parser per type serves both encodings.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np

from occlusion_cli.io.decoders.serialized import Cursor
from occlusion_cli.io.messages import Schema, normalize_type
from occlusion_cli.io.pointcloud2 import PointCloudLayoutError

IMAGE = "sensor_msgs/Image"
COMPRESSED_IMAGE = "sensor_msgs/CompressedImage"
CAMERA_INFO = "sensor_msgs/CameraInfo"
IMAGE_TYPES = frozenset({IMAGE, COMPRESSED_IMAGE})
CAMERA_TYPES = IMAGE_TYPES | {CAMERA_INFO}

#: No CameraInfo has more distortion coefficients than this (rational_polynomial has 8,
#: the thin-prism and tilted models 12 and 14).
MAX_DISTORTION_COEFFS = 64


class _Cursor(Cursor):
    """The shared cursor plus float64 arrays (CDR aligns them to 8 bytes)."""

    __slots__ = ()

    def f64s(self, n: int) -> tuple[float, ...]:
        if n == 0:
            return ()
        self._aligned(8)
        end = self.pos + 8 * n
        if end > len(self.buf):
            raise PointCloudLayoutError("message ends early")
        values = struct.unpack_from(f"{self.order}{n}d", self.buf, self.pos)
        self.pos = end
        return tuple(float(v) for v in values)


def _cursor(buf: memoryview, message_encoding: str) -> _Cursor:
    buf = memoryview(buf)
    if message_encoding == "ros1":
        return _Cursor(buf, 0, "<", False)
    if message_encoding == "cdr":
        if len(buf) < 4:
            raise ValueError("message shorter than the CDR header")
        if buf[0] != 0 or buf[1] not in (0, 1):
            raise ValueError(f"unsupported CDR representation 0x{buf[0]:02x}{buf[1]:02x}")
        return _Cursor(buf, 4, "<" if buf[1] == 1 else ">", True)
    raise ValueError(f"message encoding {message_encoding!r} is not ros1 or cdr")


def _header(c: _Cursor, ros1: bool) -> tuple[int, str]:
    if ros1:
        c.u32()  # seq
        sec, nsec = c.u32(), c.u32()
    else:
        sec, nsec = c.i32(), c.u32()
    return sec * 1_000_000_000 + nsec, c.string()


@dataclasses.dataclass
class ImageMessage:
    """A ``sensor_msgs/Image``; ``data`` is a view into the message."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: memoryview


@dataclasses.dataclass
class CompressedImageMessage:
    """A ``sensor_msgs/CompressedImage``; ``data`` is a view into the message."""

    stamp_ns: int
    frame_id: str
    format: str
    data: memoryview


@dataclasses.dataclass(frozen=True)
class CameraInfoMessage:
    """A ``sensor_msgs/CameraInfo``: K (9,), R (9,), P (12,) row-major, D the distortion
    coefficients of ``distortion_model``, the binning and the region of interest
    (x_offset, y_offset, height, width, do_rectify)."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    distortion_model: str
    d: tuple[float, ...]
    k: tuple[float, ...]
    r: tuple[float, ...]
    p: tuple[float, ...]
    binning_x: int
    binning_y: int
    roi: tuple[int, int, int, int, bool]


def parse_image(buf: memoryview, message_encoding: str) -> ImageMessage:
    c = _cursor(buf, message_encoding)
    stamp, frame = _header(c, message_encoding == "ros1")
    height, width = c.u32(), c.u32()
    encoding = c.string()
    is_bigendian = bool(c.u8())
    step = c.u32()
    data = c.blob()
    return ImageMessage(stamp, frame, height, width, encoding, is_bigendian, step, data)


def parse_compressed_image(buf: memoryview, message_encoding: str) -> CompressedImageMessage:
    c = _cursor(buf, message_encoding)
    stamp, frame = _header(c, message_encoding == "ros1")
    fmt = c.string()
    return CompressedImageMessage(stamp, frame, fmt, c.blob())


def parse_camera_info(buf: memoryview, message_encoding: str) -> CameraInfoMessage:
    c = _cursor(buf, message_encoding)
    stamp, frame = _header(c, message_encoding == "ros1")
    height, width = c.u32(), c.u32()
    model = c.string()
    n = c.u32()
    if n > MAX_DISTORTION_COEFFS:
        raise ValueError(f"{n} distortion coefficients is not plausible")
    d = c.f64s(n)
    k, r, p = c.f64s(9), c.f64s(9), c.f64s(12)
    binning_x, binning_y = c.u32(), c.u32()
    roi = (c.u32(), c.u32(), c.u32(), c.u32(), bool(c.u8()))
    return CameraInfoMessage(stamp, frame, height, width, model, d, k, r, p, binning_x, binning_y, roi)


def parse_stamp(buf: memoryview, message_encoding: str) -> tuple[int, str]:
    """(header stamp ns, frame_id) of any message that starts with a ``std_msgs/Header``."""
    return _header(_cursor(buf, message_encoding), message_encoding == "ros1")


def camera_type(schema: Schema | None) -> str | None:
    """IMAGE, COMPRESSED_IMAGE or CAMERA_INFO for a schema of one of them, else None."""
    if schema is None:
        return None
    kind = normalize_type(schema.name)
    return kind if kind in CAMERA_TYPES else None


def parse_error_text(exc: Exception) -> str:
    """The reason of a parse failure, for a damage report."""
    if isinstance(exc, (PointCloudLayoutError, ValueError, struct.error)):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def as_array(data: memoryview | bytes, dtype: np.dtype | str, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only numpy view of ``data`` as ``shape`` of ``dtype``; ValueError on a size mismatch."""
    dt = np.dtype(dtype)
    need = int(np.prod(shape)) * dt.itemsize
    if len(data) < need:
        raise ValueError(f"holds {len(data)} bytes, {need} needed")
    return np.frombuffer(data, dtype=dt, count=int(np.prod(shape))).reshape(shape)


__all__ = [
    "CAMERA_INFO",
    "CAMERA_TYPES",
    "COMPRESSED_IMAGE",
    "IMAGE",
    "IMAGE_TYPES",
    "CameraInfoMessage",
    "CompressedImageMessage",
    "ImageMessage",
    "camera_type",
    "parse_camera_info",
    "parse_compressed_image",
    "parse_image",
    "parse_stamp",
]
