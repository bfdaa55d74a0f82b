"""Decoders for the ``protobuf`` message encoding (Foxglove's schemas, any FileDescriptorSet).

- :class:`CloudDecoderFactory`: ``foxglove.PointCloud`` -> :class:`PointCloud`;
- :class:`MessageDecoderFactory`: any protobuf message (``foxglove.FrameTransform(s)``...)
  -> a message object, through ``mcap-protobuf-support``.

``decoder_for(message_encoding, schema)`` returns a decoding function, or None when the
encoding or type is not theirs; a schema whose descriptor cannot be loaded raises ValueError.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.decoders import foxglove
from occlusion_cli.io.messages import FOXGLOVE_POINTCLOUD, Schema
from occlusion_cli.io.pointcloud2 import PointCloudLayoutError

ENCODING = "protobuf"


class MessageDecoderFactory:
    """Protobuf messages through mcap-protobuf-support (one decoder per schema)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != ENCODING or schema is None:
            return None
        from mcap_protobuf.decoder import DecoderFactory

        from occlusion_cli.io.decoders.support import mcap_schema

        try:
            dec = DecoderFactory().decoder_for(message_encoding, mcap_schema(schema))
        except Exception as exc:  # protobuf raises many types for a bad descriptor set
            raise ValueError(f"unreadable protobuf schema: {exc}") from None
        if dec is None:
            raise ValueError("no protobuf decoder for this schema")
        return dec


class CloudDecoderFactory:
    """``foxglove.PointCloud`` in protobuf."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[memoryview], PointCloud] | None:
        if message_encoding != ENCODING or schema is None or schema.name != FOXGLOVE_POINTCLOUD:
            return None
        decode_message = MessageDecoderFactory().decoder_for(message_encoding, schema)
        assert decode_message is not None

        def decode(data: memoryview) -> PointCloud:
            try:
                m = decode_message(bytes(data))
            except Exception as exc:  # protobuf's DecodeError and friends
                raise PointCloudLayoutError(f"protobuf decode failed: {exc}") from None
            return foxglove.to_cloud(
                m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos, m.frame_id,
                [m.pose.position.x, m.pose.position.y, m.pose.position.z],
                [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w],
                m.point_stride, foxglove.fields_of((f.name, f.offset, f.type) for f in m.fields), m.data,
            )

        return decode
