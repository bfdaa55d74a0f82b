"""Message decoders, one module per message encoding, shared by every recording format.

Each encoding module (:mod:`.ros1`, :mod:`.cdr`, :mod:`.protobuf`, :mod:`.jsonmsg`) has two
factories in the mcap library's plug-in style: ``decoder_for(message_encoding, schema)``
returns a decoding function, or None ("not mine").

- ``CloudDecoderFactory``: serialized point-cloud message -> :class:`~occlusion_cli.cloud.PointCloud`;
- ``MessageDecoderFactory``: any other message (tf, odometry, twist...) -> a message object
  (attributes or dict keys).

:func:`cloud_decoder` and :func:`message_decoder` ask the factories in turn; a reader caches
one decoder per channel. A new encoding (or a recording format whose schemas need another
type system) adds its factories to :data:`CLOUD_FACTORIES` / :data:`MESSAGE_FACTORIES` or
passes its own list.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.decoders import cdr, jsonmsg, protobuf, ros1
from occlusion_cli.io.messages import Channel, Schema

CloudDecoder = Callable[[memoryview], PointCloud]
MessageDecoder = Callable[[bytes], Any]


class CloudDecoderFactory(Protocol):
    def decoder_for(self, message_encoding: str, schema: Schema | None) -> CloudDecoder | None: ...


class MessageDecoderFactory(Protocol):
    def decoder_for(self, message_encoding: str, schema: Schema | None) -> MessageDecoder | None: ...


CLOUD_FACTORIES: list[CloudDecoderFactory] = [
    cdr.CloudDecoderFactory(),
    ros1.CloudDecoderFactory(),
    protobuf.CloudDecoderFactory(),
    jsonmsg.CloudDecoderFactory(),
]
MESSAGE_FACTORIES: list[MessageDecoderFactory] = [
    cdr.MessageDecoderFactory(),
    ros1.MessageDecoderFactory(),
    protobuf.MessageDecoderFactory(),
    jsonmsg.MessageDecoderFactory(),
]

SUPPORTED_CLOUDS = ("ROS 1/2 sensor_msgs/PointCloud2, foxglove.PointCloud (protobuf or json)")


def cloud_decoder(channel: Channel, schema: Schema | None,
                  factories: Sequence[CloudDecoderFactory] | None = None) -> CloudDecoder | str:
    """A function decoding this channel's messages to clouds, or the reason there is none."""
    if schema is None:
        return "channel has no schema"
    for factory in CLOUD_FACTORIES if factories is None else factories:
        try:
            dec = factory.decoder_for(channel.message_encoding, schema)
        except ValueError as exc:
            return str(exc)
        if dec is not None:
            return dec
    return (
        f"unsupported schema {schema.name!r} (schema encoding {schema.encoding!r}, message "
        f"encoding {channel.message_encoding!r}); supported: {SUPPORTED_CLOUDS}"
    )


def message_decoder(channel: Channel, schema: Schema | None,
                    factories: Sequence[MessageDecoderFactory] | None = None) -> MessageDecoder:
    """A function decoding this channel's messages to objects; ValueError when none can (the
    support libraries raise their own types for a bad schema: callers catch Exception)."""
    for factory in MESSAGE_FACTORIES if factories is None else factories:
        dec = factory.decoder_for(channel.message_encoding, schema)
        if dec is not None:
            return dec
    raise ValueError(f"no decoder for message encoding {channel.message_encoding!r}")


def cloud_layout_parser(channel: Channel, schema: Schema | None) -> Callable[[memoryview], Any] | None:
    """For PointCloud2 channels, a parser of a message's header and layout without its points
    (``occlude info``); None for other channels."""
    for factory in (cdr.CloudDecoderFactory(), ros1.CloudDecoderFactory()):
        parse = factory.describe(channel.message_encoding, schema)
        if parse is not None:
            return parse
    return None


__all__ = [
    "CLOUD_FACTORIES",
    "MESSAGE_FACTORIES",
    "CloudDecoder",
    "MessageDecoder",
    "cloud_decoder",
    "cloud_layout_parser",
    "message_decoder",
]
