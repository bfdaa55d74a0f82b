"""Any recording as one cloud reader: MCAP files, ROS 1 bags, rosbag2 folders (or a lone .db3).

:func:`open_cloud_reader` opens the container of the recording's kind and returns the
:class:`~occlusion_cli.io.cloud_reader.CloudReader` for its cloud topic:

- a point-cloud topic (``sensor_msgs/PointCloud2``, ``foxglove.PointCloud``): the container's
  reader (:class:`~occlusion_cli.io.mcap.MCAPReader` for MCAP, a ``CloudReader`` raising
  :class:`~occlusion_cli.errors.BagError` for bags);
- a depth image topic: :class:`~occlusion_cli.io.rgbd.reader.RgbdCloudReader` over the same
  container (organized clouds from depth, colour and CameraInfo).

Which topic, when none is named: the recording's one point-cloud topic; a recording without
one gives its one depth image topic (:func:`occlusion_cli.io.rgbd.streams.depth_topics`), so
a file that has both keeps reading its point clouds, as before images were read.
:func:`cloud_sources` lists both kinds (``occlude info``).
"""

from __future__ import annotations

import os
from typing import IO, Any

from occlusion_cli.errors import BagError, MCAPError, RecordingError
from occlusion_cli.io.cloud_reader import CloudReader, SeveralCloudTopicsError
from occlusion_cli.io.messages import CLOUD_TYPES, MessageSource, normalize_type

MCAP, ROSBAG1, ROSBAG2 = "mcap", "rosbag1", "rosbag2"
RECORDING_KINDS = (MCAP, ROSBAG1, ROSBAG2)


class BagReader(CloudReader):
    """Point clouds, poses and commands of a ROS 1 bag or rosbag2 recording (a
    :class:`CloudReader` over its container; errors are :class:`BagError`)."""

    error_type = BagError


def error_type_of(kind: str) -> type[RecordingError]:
    return MCAPError if kind == MCAP else BagError


def open_container(path: str | os.PathLike[str] | IO[bytes], kind: str) -> MessageSource:
    """The open container of a recording of ``kind`` (one of :data:`RECORDING_KINDS`)."""
    if kind == MCAP:
        from occlusion_cli.io.mcap.container import McapContainer

        return McapContainer(path)
    if not isinstance(path, (str, os.PathLike)):
        raise BagError(str(getattr(path, "name", "") or "<stream>"), "ROS bags are read from files, not streams")
    from occlusion_cli.io.rosbag import open_bag

    return open_bag(path, kind)


def _points_topics(source: MessageSource) -> list[str]:
    channels = source.channels() or {}
    schemas = source.schemas()
    return sorted({c.topic for c in channels.values()
                   if (sc := schemas.get(c.schema_id)) is not None and normalize_type(sc.name) in CLOUD_TYPES})


def cloud_sources(source: MessageSource) -> list[dict[str, Any]]:
    """The recording's cloud sources: ``{"topic", "kind": "points" | "depth image", ...}``;
    depth image sources say which colour, CameraInfo and field topics pair with them (or
    ``"problem"`` when they cannot)."""
    from occlusion_cli.io.rgbd.streams import depth_topics, image_topics, resolve_depth_stream

    out: list[dict[str, Any]] = [{"topic": t, "kind": "points"} for t in _points_topics(source)]
    images = image_topics(source)
    for topic in depth_topics(source, images):
        entry: dict[str, Any] = {"topic": topic, "kind": "depth image", "encoding": images[topic].encoding or images[topic].format}
        try:
            s = resolve_depth_stream(source, topic, images=images)
        except ValueError as exc:
            entry["problem"] = str(exc)
        else:
            entry.update({"camera_info": s.camera_info_topic, "color": s.color.topic if s.color else None,
                          "color_camera_info": s.color_info_topic,
                          "fields": {name: im.topic for name, im in s.fields}, "rectified": s.rectified})
            size = images[topic].size
            if size is not None:
                entry["width"], entry["height"] = size
        out.append(entry)
    return out


def _depth_choice(source: MessageSource, types: set[str] | None) -> list[str]:
    from occlusion_cli.io.rgbd.streams import depth_topics, image_topics

    images = image_topics(source)
    topics = depth_topics(source, images)
    if types is not None:
        topics = [t for t in topics if normalize_type(images[t].type) in types]
    return topics


def open_cloud_reader(path: str | os.PathLike[str] | IO[bytes], kind: str, *, topic: str | None = None,
                      types: list[str] | None = None, rgbd: Any = None, **options: Any) -> CloudReader:
    """The cloud reader of a recording (see the module doc). ``topic``: the cloud topic (a
    point-cloud or a depth image topic; None: the rule above); ``types``: choose by message
    type instead; ``rgbd``: :class:`~occlusion_cli.io.rgbd.RgbdOptions` for depth images;
    ``options``: :class:`CloudReader`'s (start_ns, end_ns, every, skip_bad, world_frame,
    tf_tolerance_ns, read_poses)."""
    from occlusion_cli.io.rgbd.messages import IMAGE_TYPES, camera_type

    source = open_container(path, kind)
    error = error_type_of(kind)
    try:
        depth_topic = None
        channels = source.channels()
        if topic is not None and channels is not None:
            schemas = source.schemas()
            match = [c for c in channels.values() if c.topic == topic]
            if match and camera_type(schemas.get(match[0].schema_id)) in IMAGE_TYPES:
                depth_topic = topic
        elif topic is None and channels is not None:
            wanted = None if types is None else {normalize_type(t) for t in types}
            points = [t for t in _points_topics(source)
                      if wanted is None or normalize_type(_type_of(source, t)) in wanted]
            if not points and (wanted is None or wanted & IMAGE_TYPES):
                depths = _depth_choice(source, None if wanted is None else wanted & IMAGE_TYPES)
                if len(depths) > 1:
                    raise SeveralCloudTopicsError(source.name, depths)
                if depths:
                    depth_topic = depths[0]
    except BaseException:
        source.close()
        raise
    if depth_topic is not None:
        from occlusion_cli.io.rgbd.reader import RgbdCloudReader

        return RgbdCloudReader(source, depth_topic=depth_topic, rgbd=rgbd, error_type=error, **options)
    topics = None if topic is None else [topic]
    if kind == MCAP:
        from occlusion_cli.io.mcap import MCAPReader

        return MCAPReader(source, topics=topics, types=types, **options)  # type: ignore[arg-type]
    return BagReader(source, topics=topics, types=types, **options)


def _type_of(source: MessageSource, topic: str) -> str:
    schemas = source.schemas()
    for c in (source.channels() or {}).values():
        if c.topic == topic and (sc := schemas.get(c.schema_id)) is not None:
            return sc.name
    return ""


__all__ = ["MCAP", "RECORDING_KINDS", "ROSBAG1", "ROSBAG2", "BagReader", "cloud_sources", "error_type_of",
           "open_cloud_reader", "open_container"]
