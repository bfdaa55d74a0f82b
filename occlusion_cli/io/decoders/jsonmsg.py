"""Decoders for the ``json`` message encoding (Foxglove's JSON schemas).

- :class:`CloudDecoderFactory`: ``foxglove.PointCloud`` (``data`` base64, as Foxglove writes
  it; numeric types as numbers or names) -> :class:`PointCloud`;
- :class:`MessageDecoderFactory`: any JSON message -> dicts and lists.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable
from typing import Any

from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.decoders import foxglove
from occlusion_cli.io.messages import FOXGLOVE_POINTCLOUD, Schema
from occlusion_cli.io.pointcloud2 import FOXGLOVE_TYPE_NAMES, PointCloudLayoutError

ENCODING = "json"


def _loads(data: bytes | memoryview) -> Any:
    return json.loads(bytes(data))


class MessageDecoderFactory:
    """Any JSON message (no schema needed)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        return _loads if message_encoding == ENCODING else None


def decode_cloud(buf: memoryview | bytes) -> PointCloud:
    """A JSON foxglove.PointCloud as a cloud; PointCloudLayoutError for anything malformed."""
    try:
        msg = json.loads(bytes(buf))
        ts = msg.get("timestamp") or {}
        stamp = int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", ts.get("nanosec", 0)))
        pose = msg.get("pose") or {}
        p, o = pose.get("position") or {}, pose.get("orientation") or {}
        items = []
        for f in msg.get("fields", []):
            t = f.get("type", 0)
            t = FOXGLOVE_TYPE_NAMES.get(t, 0) if isinstance(t, str) else int(t)
            items.append((str(f["name"]), int(f.get("offset", 0)), t))
        data = base64.b64decode(msg.get("data", ""), validate=True)
        return foxglove.to_cloud(
            stamp, str(msg.get("frame_id", "")),
            [float(p.get(k, 0.0)) for k in "xyz"],
            [float(o.get(k, 1.0 if k == "w" else 0.0)) for k in "xyzw"],
            int(msg.get("point_stride", 0)), foxglove.fields_of(items), data,
        )
    except PointCloudLayoutError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError, OverflowError) as exc:
        raise PointCloudLayoutError(f"bad JSON foxglove.PointCloud: {exc}") from None


class CloudDecoderFactory:
    """``foxglove.PointCloud`` in JSON."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[memoryview], PointCloud] | None:
        if message_encoding != ENCODING or schema is None or schema.name != FOXGLOVE_POINTCLOUD:
            return None
        return decode_cloud
