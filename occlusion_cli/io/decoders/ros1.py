"""Decoders for the ``ros1`` message encoding (ROS 1 serialization).

- :class:`CloudDecoderFactory`: ``sensor_msgs/PointCloud2`` -> :class:`PointCloud`, parsed
  here (the point blob is sliced, not copied, and every length is bounded);
- :class:`MessageDecoderFactory`: any other message with a ``ros1msg`` schema (tf, odometry,
  twist...) -> a message object, through the ``mcap-ros1-support`` library.

Both follow the mcap library's plug-in convention: ``decoder_for(message_encoding, schema)``
returns a decoding function, or None when the encoding or type is not theirs.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from occlusion_cli.io.decoders.serialized import (
    Cursor,
    PointCloud2DecoderFactory,
    PointCloud2Message,
    parse_pointcloud2_body,
)
from occlusion_cli.io.messages import Schema

ENCODING = "ros1"


def parse_pointcloud2(buf: memoryview) -> PointCloud2Message:
    """Parse a ROS 1 serialized sensor_msgs/PointCloud2 (data is a view into ``buf``)."""
    return parse_pointcloud2_body(Cursor(memoryview(buf), 0, "<", False), ros1=True)


class CloudDecoderFactory(PointCloud2DecoderFactory):
    """ROS 1 ``sensor_msgs/PointCloud2`` messages to clouds."""

    encoding = ENCODING
    parse = staticmethod(parse_pointcloud2)


class MessageDecoderFactory:
    """Small ROS 1 messages (tf, odometry, twist) through mcap-ros1-support."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != ENCODING or schema is None:
            return None
        return _decoder(schema.name, schema.encoding, schema.data)


@functools.lru_cache(maxsize=128)
def _decoder(name: str, encoding: str, definition: bytes) -> Callable[[bytes], Any] | None:
    # Cached by definition: genpy generates and execs a module per type (about 70 ms), and a
    # bag or a replay opens the same types many times.
    from mcap_ros1.decoder import DecoderFactory

    from occlusion_cli.io.decoders.support import mcap_schema, silenced

    with silenced():
        return DecoderFactory().decoder_for(ENCODING, mcap_schema(Schema(0, name, encoding, definition)))
