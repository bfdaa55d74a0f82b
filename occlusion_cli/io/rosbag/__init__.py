"""ROS bags: ROS 1 ``.bag`` files and rosbag2 recordings (a folder with ``metadata.yaml`` and
``.db3`` or ``.mcap`` storage, or a lone ``.db3``), read through the ``rosbags`` library.

- :mod:`.ros1`: :class:`Ros1BagContainer` (the bag's index by rosbags; chunks read here,
  decompressed within limits, damage reported per chunk);
- :mod:`.rosbag2`: :class:`Rosbag2Container` (SQLite storage through rosbags; MCAP storage
  through occlude's own MCAP container, file after file);
- :mod:`.summary`: :func:`summarize_bag` (``occlude info``).

Both containers are :class:`~occlusion_cli.io.messages.MessageSource`\\ s: the clouds, poses
and commands come from :class:`~occlusion_cli.io.cloud_reader.CloudReader` over them, as for
MCAP (:func:`occlusion_cli.io.recording.open_cloud_reader` picks the container). Errors are
:class:`~occlusion_cli.errors.BagError` naming the file.
"""

from __future__ import annotations

import os

from occlusion_cli.io.rosbag.ros1 import Ros1BagContainer
from occlusion_cli.io.rosbag.rosbag2 import METADATA_FILE, Rosbag2Container, is_rosbag2_folder

ROSBAG1 = "rosbag1"
ROSBAG2 = "rosbag2"
#: The first line of a ROS 1 bag (format 2.0, the only one rosbag has written since 2010).
BAG_MAGIC = b"#ROSBAG V2.0\n"
#: The first bytes of a SQLite database (rosbag2's .db3 storage).
SQLITE_MAGIC = b"SQLite format 3\x00"


def open_bag(path: str | os.PathLike[str], kind: str) -> Ros1BagContainer | Rosbag2Container:
    """The container of a ROS 1 bag (``kind`` "rosbag1") or rosbag2 recording ("rosbag2")."""
    return Ros1BagContainer(path) if kind == ROSBAG1 else Rosbag2Container(path)


__all__ = [
    "BAG_MAGIC",
    "METADATA_FILE",
    "ROSBAG1",
    "ROSBAG2",
    "SQLITE_MAGIC",
    "Ros1BagContainer",
    "Rosbag2Container",
    "is_rosbag2_folder",
    "open_bag",
]
