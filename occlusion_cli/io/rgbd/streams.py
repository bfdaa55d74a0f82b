"""Which topics of a recording make one depth camera's clouds: depth, CameraInfo, colour, fields.

A **depth topic** is a ``sensor_msgs/Image`` of encoding 16UC1 (millimetres) or 32FC1 (metres),
or a ``sensor_msgs/CompressedImage`` of them (``compressedDepth``, or a 16-bit PNG), whose name
contains ``depth`` (``/camera/depth/image_raw``, ``/camera/aligned_depth_to_color/image_raw``,
``.../image_raw/compressedDepth``). Named explicitly (``topic=``), the encoding alone decides.
Its partners, by the ROS conventions (``image_transport``, ``image_pipeline``), unless given:

- **CameraInfo**: ``camera_info`` beside the image (``/camera/depth/image_raw`` ->
  ``/camera/depth/camera_info``; a transport suffix ``/compressed``, ``/compressedDepth`` is
  dropped first); else the only CameraInfo topic of the camera's namespace (``/camera``) with
  the image's frame_id.
- **Colour**: an 8-bit colour image (``rgb8 bgr8 rgba8 bgra8``, or a JPEG / PNG
  CompressedImage) in the camera's namespace (the depth topic minus its last two names, e.g.
  ``/camera``); of several, the one whose CameraInfo says it is registered to the depth image
  (same frame, size and calibration), then a raw Image before a compressed one, then by name.
- **Fields**: images on ``<namespace>/fields/<name>`` (single-channel integer or float, the
  depth image's size) become per-point fields ``<name>`` (the simulator writes its
  ground-truth ``label`` there).

The first message of each image topic is read to learn its encoding (one chunk per topic).
"""

from __future__ import annotations

import dataclasses
import posixpath
from collections.abc import Mapping
from typing import Any

from occlusion_cli.io.messages import Channel, MessageSource, Problem, RawMessage, Schema
from occlusion_cli.io.rgbd.images import (
    DEPTH_ENCODINGS,
    FIELD_ENCODINGS,
    is_compressed_depth,
    split_format,
)
from occlusion_cli.io.rgbd.messages import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    IMAGE_TYPES,
    camera_type,
    parse_camera_info,
    parse_compressed_image,
    parse_image,
)

AUTO = "auto"
TRANSPORT_SUFFIXES = ("compressed", "compressedDepth", "theora", "zstd")
FIELDS_NAMESPACE = "fields"
#: Pairing tolerance by default: 20 ms, the TUM RGB-D benchmark's association threshold;
#: below a 30 Hz frame interval (33 ms), so the nearest colour frame is the same capture.
DEFAULT_PAIR_TOLERANCE_NS = 20_000_000
_AUTO_COLOR = ("rgb8", "bgr8", "rgba8", "bgra8")


@dataclasses.dataclass(frozen=True)
class RgbdOptions:
    """How depth images become clouds.

    ``color_topic``: ``"auto"`` (the rules of the module doc), a topic, or None / ``""`` for
    depth alone. ``camera_info_topic``: the depth image's CameraInfo (None: by the rules).
    ``field_topics``: per-point field name -> image topic, added to the ``fields/`` images
    found by the rules. ``pair_tolerance_ns``: how far apart (header stamps) depth, colour,
    field images and CameraInfo may be to pair.
    """

    color_topic: str | None = AUTO
    camera_info_topic: str | None = None
    field_topics: Mapping[str, str] = dataclasses.field(default_factory=dict)
    pair_tolerance_ns: int = DEFAULT_PAIR_TOLERANCE_NS

    def __post_init__(self) -> None:
        if self.pair_tolerance_ns < 0:
            raise ValueError(f"pair tolerance must be >= 0 ns, got {self.pair_tolerance_ns}")


@dataclasses.dataclass(frozen=True)
class ImageTopic:
    """An image topic and what its first message says: ``type`` (IMAGE / COMPRESSED_IMAGE),
    ``encoding`` (ROS encoding; for compressed images the part before ``;``, or "jpeg" /
    "png"), ``depth`` (a depth encoding), ``frame_id``, ``size`` (width, height; None for
    compressed images)."""

    topic: str
    type: str
    encoding: str
    frame_id: str
    size: tuple[int, int] | None
    format: str = ""

    @property
    def is_depth(self) -> bool:
        if self.type == COMPRESSED_IMAGE:
            return is_compressed_depth(self.format) or self.encoding in DEPTH_ENCODINGS
        return self.encoding in DEPTH_ENCODINGS

    @property
    def is_color(self) -> bool:
        if self.type == COMPRESSED_IMAGE:
            return not self.is_depth and self.encoding in ("", *_AUTO_COLOR, "jpeg", "png")
        return self.encoding in _AUTO_COLOR


@dataclasses.dataclass(frozen=True)
class DepthStream:
    """The topics of one depth camera (see the module doc) and the choices made."""

    depth: ImageTopic
    camera_info_topic: str
    color: ImageTopic | None
    color_info_topic: str | None
    fields: tuple[tuple[str, ImageTopic], ...]
    rectified: bool
    notes: tuple[str, ...] = ()

    @property
    def topics(self) -> list[str]:
        out = [self.depth.topic, self.camera_info_topic]
        if self.color is not None:
            out.append(self.color.topic)
            if self.color_info_topic:
                out.append(self.color_info_topic)
        out += [t.topic for _, t in self.fields]
        return out


def base_topic(topic: str) -> str:
    """The image topic without an image_transport suffix (``.../image_raw/compressed`` -> ``.../image_raw``)."""
    head, tail = posixpath.split(topic)
    return head if tail in TRANSPORT_SUFFIXES and head not in ("", "/") else topic


def camera_namespace(topic: str) -> str:
    """``/camera/depth/image_raw`` -> ``/camera``; ``/depth/image`` -> ``/``."""
    return posixpath.dirname(posixpath.dirname(base_topic(topic))) or "/"


def _in_namespace(topic: str, ns: str) -> bool:
    return ns == "/" or topic.startswith(ns.rstrip("/") + "/")


def is_rectified(topic: str) -> bool:
    """Whether the image topic holds rectified images (``image_rect``, ``image_rect_raw``...)."""
    return posixpath.basename(base_topic(topic)).startswith("image_rect")


def _ignore(problem: Problem) -> None:
    pass


def first_message(source: MessageSource, topic: str) -> RawMessage | None:
    """The first message of ``topic`` (None when it has none or it cannot be read), its data
    copied out of the container's buffer."""
    stream = source.iter_messages(lambda ch, sc: ch.topic == topic, None, None, _ignore)
    try:
        for raw in stream:
            return dataclasses.replace(raw, data=memoryview(bytes(raw.data)))
    except Exception:  # damage is reported when the topic is read for real
        return None
    finally:
        close = getattr(stream, "close", None)
        if close is not None:
            close()
    return None


def _channel_types(source: MessageSource) -> dict[str, tuple[Channel, Schema | None]]:
    channels = source.channels() or {}
    schemas = source.schemas()
    return {ch.topic: (ch, schemas.get(ch.schema_id)) for ch in channels.values()}


def describe_image_topic(source: MessageSource, topic: str, channel: Channel, schema: Schema | None) -> ImageTopic | None:
    kind = camera_type(schema)
    if kind not in IMAGE_TYPES:
        return None
    raw = first_message(source, topic)
    if raw is None:
        return ImageTopic(topic, kind or "", "", "", None)
    try:
        if kind == IMAGE:
            m = parse_image(raw.data, channel.message_encoding)
            return ImageTopic(topic, kind, m.encoding, m.frame_id.lstrip("/"), (m.width, m.height))
        c = parse_compressed_image(raw.data, channel.message_encoding)
        encoding, transport = split_format(c.format)
        if not encoding:
            encoding = "png" if "png" in transport else "jpeg" if ("jpeg" in transport or "jpg" in transport) else ""
        return ImageTopic(topic, kind, encoding, c.frame_id.lstrip("/"), None, c.format)
    except Exception:
        return ImageTopic(topic, kind or "", "", "", None)


def image_topics(source: MessageSource) -> dict[str, ImageTopic]:
    """Every Image / CompressedImage topic of the recording, described by its first message."""
    out: dict[str, ImageTopic] = {}
    for topic, (ch, schema) in sorted(_channel_types(source).items()):
        described = describe_image_topic(source, topic, ch, schema)
        if described is not None:
            out[topic] = described
    return out


def depth_topics(source: MessageSource, images: dict[str, ImageTopic] | None = None) -> list[str]:
    """The recording's depth image topics found by the rules of the module doc."""
    images = image_topics(source) if images is None else images
    return sorted(t for t, im in images.items() if im.is_depth and "depth" in t.lower())


def camera_info_topics(source: MessageSource) -> list[str]:
    return sorted(t for t, (_, sc) in _channel_types(source).items() if camera_type(sc) == CAMERA_INFO)


def _info_frame(source: MessageSource, topic: str) -> tuple[str, Any] | None:
    """(frame_id, parsed CameraInfo) of the first message of a CameraInfo topic."""
    types = _channel_types(source)
    if topic not in types:
        return None
    raw = first_message(source, topic)
    if raw is None:
        return None
    try:
        info = parse_camera_info(raw.data, types[topic][0].message_encoding)
    except Exception:
        return None
    return info.frame_id.lstrip("/"), info


def info_topic_for(source: MessageSource, image: ImageTopic, infos: list[str]) -> str | None:
    """The CameraInfo topic of an image topic, by the rules of the module doc."""
    sibling = posixpath.join(posixpath.dirname(base_topic(image.topic)), "camera_info")
    if sibling in infos:
        return sibling
    ns = camera_namespace(image.topic)
    same_frame = [t for t in infos if _in_namespace(t, ns) and (f := _info_frame(source, t)) is not None
                  and f[0] == image.frame_id]
    return same_frame[0] if len(same_frame) == 1 else None


def resolve_depth_stream(source: MessageSource, depth_topic: str, options: RgbdOptions | None = None,
                         images: dict[str, ImageTopic] | None = None) -> DepthStream:
    """The topics that make ``depth_topic``'s clouds; ValueError saying what is missing."""
    from occlusion_cli.io.rgbd.camera import CameraModel

    options = options or RgbdOptions()
    types = _channel_types(source)
    if depth_topic not in types:
        raise ValueError(f"no topic {depth_topic}")
    images = image_topics(source) if images is None else images
    depth = images.get(depth_topic)
    if depth is None:
        schema = types[depth_topic][1]
        raise ValueError(f"{depth_topic} is not an image topic (type {schema.name if schema else 'unknown'})")
    if not depth.is_depth and depth.encoding:
        raise ValueError(f"{depth_topic} holds {depth.encoding or depth.format!r} images, not depth "
                         f"({', '.join(DEPTH_ENCODINGS)}, or compressedDepth)")
    infos = camera_info_topics(source)
    notes: list[str] = []
    info_topic = options.camera_info_topic or info_topic_for(source, depth, infos)
    if info_topic is None:
        raise ValueError(f"no CameraInfo for depth {depth_topic} (looked for "
                         f"{posixpath.join(posixpath.dirname(base_topic(depth_topic)), 'camera_info')}; "
                         f"CameraInfo topics: {', '.join(infos) or 'none'}); name one")
    if info_topic not in types or camera_type(types[info_topic][1]) != CAMERA_INFO:
        raise ValueError(f"{info_topic} is not a sensor_msgs/CameraInfo topic")
    ns = camera_namespace(depth_topic)
    fields: dict[str, ImageTopic] = {}
    for t, im in images.items():
        head, name = posixpath.split(base_topic(t))
        if head == posixpath.join(ns, FIELDS_NAMESPACE) and im.encoding in FIELD_ENCODINGS:
            fields[name] = im
    for name, t in options.field_topics.items():
        if t not in images:
            raise ValueError(f"field image topic {t} ({name}) is not an image topic of the recording")
        fields[name] = images[t]
    color: ImageTopic | None = None
    color_info: str | None = None
    if options.color_topic == AUTO:
        skip = {base_topic(depth_topic), *(base_topic(t.topic) for t in fields.values())}
        candidates = [im for t, im in images.items() if im.is_color and _in_namespace(t, ns) and base_topic(t) not in skip]
        if candidates:
            depth_info = _info_frame(source, info_topic)
            depth_model = None
            if depth_info is not None:
                try:
                    depth_model = CameraModel.from_camera_info(depth_info[1], rectified=is_rectified(depth_topic))
                except ValueError:
                    depth_model = None

            def rank(im: ImageTopic) -> tuple[int, int, str]:
                registered = 1
                ci = info_topic_for(source, im, infos)
                got = _info_frame(source, ci) if ci else None
                if got is not None and depth_model is not None and got[0] == depth.frame_id:
                    try:
                        registered = 0 if CameraModel.from_camera_info(got[1], rectified=is_rectified(im.topic)).same_as(depth_model) else 1
                    except ValueError:
                        registered = 1
                return (registered, 0 if im.type == IMAGE else 1, im.topic)

            candidates.sort(key=rank)
            color = candidates[0]
            if len(candidates) > 1:
                notes.append(f"colour from {color.topic} (of {', '.join(c.topic for c in candidates)})")
    elif options.color_topic:
        if options.color_topic not in images:
            raise ValueError(f"colour topic {options.color_topic} is not an image topic of the recording")
        color = images[options.color_topic]
    if color is not None:
        color_info = info_topic_for(source, color, infos)
    return DepthStream(depth, info_topic, color, color_info, tuple(sorted(fields.items())),
                       is_rectified(depth_topic), tuple(notes))


__all__ = [
    "AUTO",
    "DEFAULT_PAIR_TOLERANCE_NS",
    "DepthStream",
    "ImageTopic",
    "RgbdOptions",
    "base_topic",
    "camera_info_topics",
    "camera_namespace",
    "depth_topics",
    "image_topics",
    "is_rectified",
    "resolve_depth_stream",
]
