"""Pixels of ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` messages, as numpy arrays.

Raw images: any ``step`` (row padding), either byte order, the encodings of
:data:`PIXEL_FORMATS`. Compressed images, as the two ROS transports write them:

- ``compressed_depth_image_transport`` (format ``"16UC1; compressedDepth png"``, older
  ``"16UC1; compressedDepth"``): a 12-byte header (int32 format, float32 depthParam[2]) then a
  PNG. 16UC1 depth is the PNG itself (millimetres); 32FC1 depth was quantised as inverse depth,
  ``q = A / z + B``, and is decoded as ``z = A / (q - B)`` (q = 0: no depth). The ``rvl``
  codec is refused (not implemented).
- ``compressed_image_transport`` (format ``"jpeg"``, ``"png"``, ``"bgr8; jpeg compressed bgr8"``,
  ``"16UC1; png compressed"``...): a plain PNG or JPEG file, decoded by Pillow (a JPEG or PNG
  file holds its colours in RGB order whatever the ROS encoding before the ``;``).

Sizes are checked before any decoding: an image may not claim more than
:data:`MAX_IMAGE_PIXELS` pixels, nor another size than its camera's, so a small corrupt message
cannot make the reader allocate gigabytes. Every failure is a :class:`ValueError` with the reason.
"""

from __future__ import annotations

import io
import struct

import numpy as np

from occlusion_cli.io.rgbd.messages import CompressedImageMessage, ImageMessage

#: No image may claim more pixels than this (a 64-megapixel frame is 8x the largest RGB-D
#: camera's colour image).
MAX_IMAGE_PIXELS = 64 * 2**20

#: ROS encoding -> (numpy dtype code, channels).
PIXEL_FORMATS: dict[str, tuple[str, int]] = {
    "16UC1": ("u2", 1), "32FC1": ("f4", 1), "mono16": ("u2", 1), "mono8": ("u1", 1),
    "8UC1": ("u1", 1), "8SC1": ("i1", 1), "16SC1": ("i2", 1), "32SC1": ("i4", 1), "64FC1": ("f8", 1),
    "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4),
}
DEPTH_ENCODINGS = ("16UC1", "32FC1")
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
#: Single-channel integer or float encodings a per-point field image may have.
FIELD_ENCODINGS = ("8UC1", "8SC1", "16UC1", "16SC1", "32SC1", "32FC1", "64FC1", "mono8", "mono16")

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_JPEG_MAGIC = b"\xff\xd8"
_DEPTH_HEADER = struct.Struct("<iff")  # compressed_depth_image_transport's ConfigHeader


def _check_size(width: int, height: int, expect: tuple[int, int] | None) -> None:
    if width <= 0 or height <= 0:
        raise ValueError(f"image size {width}x{height}")
    if width * height > MAX_IMAGE_PIXELS:
        raise ValueError(f"image claims {width}x{height} pixels, beyond the reader's limit of {MAX_IMAGE_PIXELS}")
    if expect is not None and (width, height) != expect:
        raise ValueError(f"image is {width}x{height}, its camera's is {expect[0]}x{expect[1]}")


def image_pixels(msg: ImageMessage, expect: tuple[int, int] | None = None) -> np.ndarray:
    """The pixels of a raw image: (height, width) or (height, width, channels) in the
    encoding's dtype (native byte order; a copy the caller owns). ``expect`` = (width, height)
    the camera says."""
    fmt = PIXEL_FORMATS.get(msg.encoding)
    if fmt is None:
        supported = ", ".join(PIXEL_FORMATS)
        hint = " (a Bayer image: record the debayered image_color)" if msg.encoding.startswith("bayer") else ""
        raise ValueError(f"unsupported image encoding {msg.encoding!r}{hint}; supported: {supported}")
    _check_size(msg.width, msg.height, expect)
    code, channels = fmt
    dtype = np.dtype(code).newbyteorder(">" if msg.is_bigendian else "<")
    row = msg.width * channels * dtype.itemsize
    if msg.step < row:
        raise ValueError(f"step {msg.step} is shorter than a row of {msg.width} {msg.encoding} pixels ({row} bytes)")
    need = msg.step * (msg.height - 1) + row
    if len(msg.data) < need:
        raise ValueError(f"data holds {len(msg.data)} bytes, a {msg.width}x{msg.height} {msg.encoding} image "
                         f"with step {msg.step} needs {need}")
    flat = np.frombuffer(msg.data, dtype=np.uint8, count=need)
    rows = np.lib.stride_tricks.as_strided(flat, shape=(msg.height, row), strides=(msg.step, 1))
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width, channels)
    pixels = pixels.astype(dtype.newbyteorder("="), copy=False)
    return pixels[..., 0] if channels == 1 else pixels


def _open_pillow(data: bytes, expect: tuple[int, int] | None):  # -> PIL.Image.Image
    from PIL import Image

    if data[:8] == _PNG_MAGIC:
        if len(data) < 24:
            raise ValueError("PNG data ends inside its header")
        width, height = struct.unpack(">II", data[16:24])  # IHDR, read before decoding
        _check_size(width, height, expect)
    elif data[:2] != _JPEG_MAGIC:
        raise ValueError("data is neither PNG nor JPEG")
    kind = "PNG" if data[:8] == _PNG_MAGIC else "JPEG"
    try:
        image = Image.open(io.BytesIO(data))
        _check_size(image.size[0], image.size[1], expect)
        image.load()
    except ValueError:
        raise
    except Exception as exc:  # Pillow raises OSError, SyntaxError, zlib.error... for damage
        raise ValueError(f"cannot decode the {kind} data: {exc}") from None
    return image


def _pillow_array(data: bytes, expect: tuple[int, int] | None) -> np.ndarray:
    image = _open_pillow(data, expect)
    if image.mode in ("I;16", "I;16L", "I;16B", "I;16N"):
        return np.asarray(image).astype(np.uint16)
    if image.mode in ("L", "RGB", "RGBA"):
        return np.asarray(image)
    if image.mode in ("P", "LA", "PA", "1"):
        return np.asarray(image.convert("RGBA" if "A" in image.mode else "RGB"))
    raise ValueError(f"unsupported decoded image mode {image.mode!r}")


def split_format(fmt: str) -> tuple[str, str]:
    """(ROS encoding before the ``;`` or "", the transport part after it) of a CompressedImage format."""
    head, sep, tail = fmt.partition(";")
    if not sep:
        return "", head.strip()
    return head.strip(), tail.strip()


def is_compressed_depth(fmt: str) -> bool:
    return "compressedDepth" in fmt


def compressed_pixels(msg: CompressedImageMessage, expect: tuple[int, int] | None = None) -> tuple[np.ndarray, str]:
    """(pixels, ROS encoding) of a compressed image. Depth from ``compressedDepth`` comes back
    as 16UC1 (uint16 mm) or 32FC1 (float32 m, NaN = no depth); PNG / JPEG files as mono8,
    rgb8, rgba8 or 16UC1 (a 16-bit grey PNG)."""
    encoding, transport = split_format(msg.format)
    data = bytes(msg.data)
    if is_compressed_depth(msg.format):
        if "rvl" in transport:
            raise ValueError(f"compressedDepth codec 'rvl' (format {msg.format!r}) is not supported; record png")
        if encoding not in DEPTH_ENCODINGS:
            raise ValueError(f"compressedDepth image of encoding {encoding!r}; expected 16UC1 or 32FC1")
        if len(data) <= _DEPTH_HEADER.size:
            raise ValueError(f"compressedDepth data of {len(data)} bytes holds no image")
        _fmt, quant_a, quant_b = _DEPTH_HEADER.unpack_from(data)
        inner = _pillow_array(data[_DEPTH_HEADER.size:], expect)
        if inner.dtype != np.uint16 or inner.ndim != 2:
            raise ValueError("compressedDepth PNG is not a 16-bit single-channel image")
        if encoding == "16UC1":
            return inner, "16UC1"
        if not (np.isfinite(quant_a) and np.isfinite(quant_b)) or quant_a == 0:
            raise ValueError(f"compressedDepth quantisation parameters A={quant_a}, B={quant_b} are not usable")
        q = inner.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(inner != 0, np.float32(quant_a) / (q - np.float32(quant_b)), np.float32(np.nan))
        return depth.astype(np.float32), "32FC1"
    pixels = _pillow_array(data, expect)
    if pixels.dtype == np.uint16:
        return pixels, encoding if encoding in ("16UC1", "mono16") else "16UC1"
    if pixels.ndim == 2:
        return pixels, "mono8"
    return pixels, "rgb8" if pixels.shape[2] == 3 else "rgba8"


def to_rgb8(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour image in ``encoding``."""
    if encoding not in COLOR_ENCODINGS:
        raise ValueError(f"colour image of encoding {encoding!r}; supported: {', '.join(COLOR_ENCODINGS)}")
    if encoding == "mono8":
        return np.repeat(pixels[..., None], 3, axis=2)
    rgb = pixels[..., :3]
    if encoding.startswith("bgr"):
        rgb = rgb[..., ::-1]
    return np.ascontiguousarray(rgb)


def depth_metres(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """(H, W) float64 depth in metres along the optical axis; NaN where the image holds no
    depth (16UC1: 0; 32FC1: 0, NaN, +-inf or negative)."""
    if encoding == "16UC1":
        depth = pixels.astype(np.float64) * 1e-3
        depth[pixels == 0] = np.nan
        return depth
    if encoding == "32FC1":
        depth = pixels.astype(np.float64)
        depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
        return depth
    raise ValueError(f"depth image of encoding {encoding!r}; expected 16UC1 (mm) or 32FC1 (m)")


__all__ = [
    "COLOR_ENCODINGS",
    "DEPTH_ENCODINGS",
    "FIELD_ENCODINGS",
    "MAX_IMAGE_PIXELS",
    "PIXEL_FORMATS",
    "compressed_pixels",
    "depth_metres",
    "image_pixels",
    "is_compressed_depth",
    "split_format",
    "to_rgb8",
]
