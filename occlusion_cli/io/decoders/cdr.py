"""Decoders for the ``cdr`` message encoding (ROS 2, either byte order).

- :class:`CloudDecoderFactory`: ``sensor_msgs/msg/PointCloud2`` -> :class:`PointCloud`,
  parsed here (the point blob is sliced, not copied, and every length is bounded);
- :class:`MessageDecoderFactory`: any other message with a ``ros2msg`` / ``ros2idl`` schema
  (tf, odometry, twist...) -> a message object, through the ``mcap-ros2-support`` library.

Both follow the mcap library's plug-in convention: ``decoder_for(message_encoding, schema)``
returns a decoding function, or None when the encoding or type is not theirs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from occlusion_cli.io.decoders.serialized import (
    Cursor,
    PointCloud2DecoderFactory,
    PointCloud2Message,
    parse_pointcloud2_body,
)
from occlusion_cli.io.messages import Schema
from occlusion_cli.io.pointcloud2 import PointCloudLayoutError

ENCODING = "cdr"


def parse_pointcloud2(buf: memoryview) -> PointCloud2Message:
    """Parse a CDR-encoded ROS 2 sensor_msgs/msg/PointCloud2 (data is a view into ``buf``)."""
    buf = memoryview(buf)
    if len(buf) < 4:
        raise PointCloudLayoutError("message shorter than the CDR header")
    kind = buf[1]
    if buf[0] != 0 or kind not in (0, 1):
        raise PointCloudLayoutError(f"unsupported CDR representation 0x{buf[0]:02x}{kind:02x}")
    return parse_pointcloud2_body(Cursor(buf, 4, "<" if kind == 1 else ">", True), ros1=False)


class CloudDecoderFactory(PointCloud2DecoderFactory):
    """ROS 2 ``sensor_msgs/msg/PointCloud2`` messages to clouds."""

    encoding = ENCODING
    parse = staticmethod(parse_pointcloud2)


class MessageDecoderFactory:
    """Small ROS 2 messages (tf, odometry, twist) through mcap-ros2-support."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != ENCODING or schema is None:
            return None
        from mcap_ros2.decoder import DecoderFactory

        from occlusion_cli.io.decoders.support import mcap_schema, silenced

        with silenced():
            return DecoderFactory().decoder_for(message_encoding, mcap_schema(schema))
