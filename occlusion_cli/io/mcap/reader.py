"""MCAP recordings as point clouds: :class:`MCAPReader`, the cloud reader over the container.

Supported point-cloud messages (see docs/mcap.md): ROS 2 ``sensor_msgs/msg/PointCloud2`` (CDR),
ROS 1 ``sensor_msgs/PointCloud2`` (ros1), ``foxglove.PointCloud`` (protobuf or JSON); poses
from tf, odometry and Foxglove frame transforms; commands from Twist(Stamped). Memory is
bounded by the chunks open at once (usually one) plus one message: each cloud owns its
arrays, so nothing of the file stays referenced.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from typing import IO, Any

from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.cloud_reader import CloudReader
from occlusion_cli.io.mcap.container import McapContainer

log = logging.getLogger(__name__)


class MCAPReader(CloudReader):
    """Stream point clouds (with poses) from an MCAP file or seekable binary stream.

    ``source``: a path, an ``IO[bytes]`` or an open :class:`McapContainer`; the other options are :class:`CloudReader`'s
    (topics, types, start_ns, end_ns, every, skip_bad, world_frame, tf_tolerance_ns,
    read_poses). A damaged summary is not fatal: the data section is read in order, with one
    warning (``summary_problem`` says why).
    """

    def __init__(self, source: str | os.PathLike[str] | IO[bytes] | McapContainer, **options: Any) -> None:
        container = source if isinstance(source, McapContainer) else McapContainer(source)
        self.container = container
        if container.summary_problem:
            log.warning("%s: %s; reading the data section in order", container.name, container.summary_problem)
        super().__init__(container, **options)

    @property
    def profile(self) -> str:
        return self.container.profile

    @property
    def summary_problem(self) -> str | None:
        return self.container.summary_problem


def read_mcap_clouds(source: str | os.PathLike[str] | IO[bytes], **options: Any) -> Iterator[PointCloud]:
    """Stream the point clouds of an MCAP file (options as :class:`MCAPReader`)."""
    with MCAPReader(source, **options) as reader:
        yield from reader
