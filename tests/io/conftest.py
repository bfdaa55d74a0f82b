"""Recordings written by independent writers for the reader tests: ROS 1 bags and rosbag2
folders by the ``rosbags`` writer, MCAP files by the ``mcap`` library, messages serialized by
``rosbags``' type stores (ROS 1 Noetic, ROS 2 Humble). Nothing of occlude writes them.

A test builds its messages with a function ``make(m) -> [(topic, type, log_time_ns, msg)]``
where ``m`` is a :class:`Msgs` for the target ROS version (the same function serves every
container), then ``rosrec.write(path, kind, make)`` with kind one of :data:`KINDS`.
"""

from __future__ import annotations

import io
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

KINDS = ("rosbag1", "rosbag2-db3", "rosbag2-mcap", "mcap")


class Msgs:
    """Message constructors for one ROS version (``ros1`` True: Noetic, else Humble)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if ros1:  # the Noetic store lacks tf2_msgs; its definition is ROS 1's own
            from rosbags.typesys import get_types_from_msg

            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))
        self.T = self.store.types

    def header(self, stamp_ns: int, frame: str) -> Any:
        t = self.T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=t, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=t, frame_id=frame)

    def pointcloud2(self, stamp_ns: int, frame: str, xyz: np.ndarray, height: int = 1) -> Any:
        pf = self.T["sensor_msgs/msg/PointField"]
        data = np.ascontiguousarray(xyz, dtype="<f4").view(np.uint8).reshape(-1)
        width = len(xyz) // height
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp_ns, frame), height=height, width=width,
            fields=[pf(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")],
            is_bigendian=False, point_step=12, row_step=12 * width, data=data, is_dense=False)

    def image(self, stamp_ns: int, frame: str, pixels: np.ndarray, encoding: str) -> Any:
        h, w = pixels.shape[:2]
        data = np.ascontiguousarray(pixels).view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](header=self.header(stamp_ns, frame), height=h, width=w,
                                               encoding=encoding, is_bigendian=0, step=len(data) // h, data=data)

    def compressed(self, stamp_ns: int, frame: str, data: bytes, fmt: str) -> Any:
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(stamp_ns, frame), format=fmt,
                                                         data=np.frombuffer(data, dtype=np.uint8))

    def camera_info(self, stamp_ns: int, frame: str, width: int, height: int, k: Sequence[float],
                    d: Sequence[float] = (0.0,) * 5, model: str = "plumb_bob") -> Any:
        fx, fy, cx, cy = k
        kk = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64)
        pp = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64)
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        arrays = {"D": np.array(d, dtype=np.float64), "K": kk, "R": np.eye(3).reshape(-1), "P": pp}
        if not self.ros1:
            arrays = {k.lower(): v for k, v in arrays.items()}
        return self.T["sensor_msgs/msg/CameraInfo"](header=self.header(stamp_ns, frame), height=height, width=width,
                                                    distortion_model=model, binning_x=0, binning_y=0, roi=roi, **arrays)

    def tf(self, stamp_ns: int, parent: str, child: str, xyz: Sequence[float], yaw: float = 0.0) -> Any:
        T = self.T
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))))
        ts = T["geometry_msgs/msg/TransformStamped"](header=self.header(stamp_ns, parent), child_frame_id=child,
                                                     transform=tr)
        return T["tf2_msgs/msg/TFMessage"](transforms=[ts])

    def twist(self, v: float, omega: float) -> Any:
        V = self.T["geometry_msgs/msg/Vector3"]
        return self.T["geometry_msgs/msg/Twist"](linear=V(x=v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=omega))


def png_bytes(pixels: np.ndarray) -> bytes:
    """A PNG file of ``pixels`` written by Pillow (uint16 -> 16-bit grey)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


Make = Callable[[Msgs], list[tuple[str, str, int, Any]]]


def write(path: Path, kind: str, make: Make, *, chunk_bytes: int | None = None, compression: str | None = None) -> Path:
    """Write ``make``'s messages as a recording of ``kind`` at ``path`` (a file for rosbag1 and
    mcap, a folder for rosbag2); returns the path to open."""
    if kind == "rosbag1":
        from rosbags.rosbag1 import Writer

        m = Msgs(ros1=True)
        path.unlink(missing_ok=True)
        writer = Writer(path)
        if compression:
            writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
        if chunk_bytes:
            writer.chunk_threshold = chunk_bytes
        conns: dict[str, Any] = {}
        with writer:
            for topic, msgtype, t, msg in make(m):
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=m.store)
                writer.write(conns[topic], t, m.store.serialize_ros1(msg, msgtype))
        return path
    if kind.startswith("rosbag2"):
        from rosbags.rosbag2 import StoragePlugin, Writer

        m = Msgs(ros1=False)
        shutil.rmtree(path, ignore_errors=True)
        plugin = StoragePlugin.SQLITE3 if kind == "rosbag2-db3" else StoragePlugin.MCAP
        conns = {}
        with Writer(path, version=8, storage_plugin=plugin) as writer:
            for topic, msgtype, t, msg in make(m):
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=m.store)
                writer.write(conns[topic], t, m.store.serialize_cdr(msg, msgtype))
        return path
    if kind == "mcap":
        from mcap.writer import CompressionType, Writer

        m = Msgs(ros1=False)
        ids: dict[str, int] = {}
        with open(path, "wb") as fh:
            w = Writer(fh, compression=CompressionType.ZSTD, **({"chunk_size": chunk_bytes} if chunk_bytes else {}))
            w.start(profile="ros2", library="tests")
            for topic, msgtype, t, msg in make(m):
                if topic not in ids:
                    text, _ = m.store.generate_msgdef(msgtype, ros_version=2)
                    sid = w.register_schema(msgtype, "ros2msg", text.encode())
                    ids[topic] = w.register_channel(topic, "cdr", sid)
                w.add_message(ids[topic], log_time=t, publish_time=t, data=bytes(m.store.serialize_cdr(msg, msgtype)))
            w.finish()
        return path
    raise ValueError(kind)


class RosRecordings:
    KINDS = KINDS
    Msgs = Msgs
    write = staticmethod(write)
    png_bytes = staticmethod(png_bytes)


@pytest.fixture
def rosrec() -> type[RosRecordings]:
    """The recording writers of this module (see the module doc)."""
    return RosRecordings
