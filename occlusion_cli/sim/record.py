"""A simulated run as a recording, the forms a real robot logs: a ROS 2 MCAP of point clouds
(:func:`write_run_mcap`, below), and ROS 1 bags, rosbag2 folders or MCAP files of depth +
colour images (:func:`write_run_recording`, at the end).

Topics (CDR, profile ros2; frames: ``odom`` world, ``base_link`` robot, ``camera_optical``):

- ``/camera/depth/points`` — ``sensor_msgs/msg/PointCloud2``: the organized frame in the camera
  optical frame, fields x y z (float32), rgb (packed), ``label`` (uint32 instance id) and
  ``class_id`` (uint16);
- ``/odom`` — ``nav_msgs/msg/Odometry``: the robot pose (odom -> base_link) and the commanded
  twist of that frame;
- ``/cmd_vel`` — ``geometry_msgs/msg/Twist``: the command computed from that frame;
- ``/tf`` — ``tf2_msgs/msg/TFMessage``: odom -> base_link per frame;
- ``/tf_static`` — base_link -> camera_optical (the :class:`CameraMount`).

Messages are written in time order with log time = stamp; the file is written to a temporary
name and renamed, and holds nothing that depends on the wall clock (same run, same bytes).
The class table goes into a metadata record ``occlude`` (``class_names``: JSON list, index =
class id - 1; ``instances``: JSON object instance id -> class name), with the run's settings
(``mount``, and for closed-loop runs ``law`` and ``on_lost``; JSON), which
``occlude replay-trajectory`` reads.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import numpy as np

from occlusion_cli.io.atomic import atomic_write
from occlusion_cli.io.pcd import pose_to_viewpoint
from occlusion_cli.io.pointcloud2 import encode_points
from occlusion_cli.io.transforms import planar_pose
from occlusion_cli.motion.frames import camera_pose_in_robot
from occlusion_cli.sim.run import RunResult

CLOUD_TOPIC = "/camera/depth/points"
WORLD_FRAME, ROBOT_FRAME, CAMERA_FRAME = "odom", "base_link", "camera_optical"

_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"

POINTCLOUD2_MSGDEF = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n"
    "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n"
    + _SEP + "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n"
    "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\n"
    "uint8 datatype\nuint32 count\n"
    + _SEP + _HEADER + _SEP + _TIME
)
TWIST_MSGDEF = "Vector3 linear\nVector3 angular\n" + _SEP + _VECTOR3
TF_MSGDEF = (
    "geometry_msgs/TransformStamped[] transforms\n"
    + _SEP + "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
    "Transform transform\n"
    + _SEP + "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    + _SEP + _VECTOR3 + _SEP + _QUATERNION + _SEP + _HEADER + _SEP + _TIME
)
ODOMETRY_MSGDEF = (
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist\n"
    + _SEP + "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n"
    + _SEP + "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
    + _SEP + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    + _SEP + "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n"
    + _SEP + "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n"
    + _SEP + _VECTOR3 + _SEP + _QUATERNION + _SEP + _HEADER + _SEP + _TIME
)


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _transform(pose: np.ndarray) -> tuple[dict[str, float], dict[str, float]]:
    tx, ty, tz, qw, qx, qy, qz = pose_to_viewpoint(pose)
    return {"x": tx, "y": ty, "z": tz}, {"x": qx, "y": qy, "z": qz, "w": qw}


def write_run_mcap(result: RunResult, path: str | os.PathLike[str]) -> None:
    """Write ``result`` as a ROS 2 MCAP recording at ``path`` (see module doc)."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    with atomic_write(path, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        pc_schema = writer.register_msgdef("sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF)
        tf_schema = writer.register_msgdef("tf2_msgs/msg/TFMessage", TF_MSGDEF)
        odom_schema = writer.register_msgdef("nav_msgs/msg/Odometry", ODOMETRY_MSGDEF)
        twist_schema = writer.register_msgdef("geometry_msgs/msg/Twist", TWIST_MSGDEF)
        start = result.steps[0].stamp_ns if result.steps else 0
        trans, rot = _transform(camera_pose_in_robot(result.mount))
        writer.write_message("/tf_static", tf_schema, {"transforms": [{
            "header": {"stamp": _stamp(start), "frame_id": ROBOT_FRAME}, "child_frame_id": CAMERA_FRAME,
            "transform": {"translation": trans, "rotation": rot}}]}, log_time=start, publish_time=start)
        zeros = [0.0] * 36
        for s in result.steps:
            t = s.stamp_ns
            trans, rot = _transform(planar_pose(*s.pose))
            writer.write_message("/tf", tf_schema, {"transforms": [{
                "header": {"stamp": _stamp(t), "frame_id": WORLD_FRAME}, "child_frame_id": ROBOT_FRAME,
                "transform": {"translation": trans, "rotation": rot}}]}, log_time=t, publish_time=t)
            twist = {"linear": {"x": s.v_mps, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": s.omega_rps}}
            writer.write_message("/odom", odom_schema, {
                "header": {"stamp": _stamp(t), "frame_id": WORLD_FRAME}, "child_frame_id": ROBOT_FRAME,
                "pose": {"pose": {"position": trans, "orientation": rot}, "covariance": zeros},
                "twist": {"twist": twist, "covariance": zeros}}, log_time=t, publish_time=t)
            writer.write_message("/cmd_vel", twist_schema, twist, log_time=t, publish_time=t)
            cloud = s.frame.cloud
            fields, step, data = encode_points(cloud)
            height, width = cloud.shape or (1, len(cloud))
            writer.write_message(CLOUD_TOPIC, pc_schema, {
                "header": {"stamp": _stamp(t), "frame_id": CAMERA_FRAME},
                "height": height, "width": width,
                "fields": [{"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count} for f in fields],
                "is_bigendian": False, "point_step": step, "row_step": step * width, "data": data,
                "is_dense": bool(cloud.finite_mask().all())}, log_time=t, publish_time=t)
        writer.add_metadata("occlude", run_metadata(result))
        writer.finish()


def run_metadata(result: RunResult) -> dict[str, str]:
    """The metadata record ``occlude`` of a run's MCAP (see the module doc)."""
    meta: dict[str, Any] = {
        "class_names": json.dumps(list(result.scene.class_names)),
        "instances": json.dumps({str(o.instance_id): o.obj.class_name for o in result.scene.objects}),
        # the run's own settings, so that a lone .mcap replays with the gains that made it
        "mount": json.dumps(dataclasses.asdict(result.mount)),
    }
    if result.params is not None:
        meta["law"] = json.dumps(dataclasses.asdict(result.params))
    if result.on_lost is not None:
        meta["on_lost"] = result.on_lost
    return meta


# --------------------------------------------------------------------------------------------
# The same run as a ROS 1 bag, a rosbag2 recording or an MCAP of depth + colour images
# --------------------------------------------------------------------------------------------

#: Recording kinds :func:`write_run_recording` writes.
RECORDING_KINDS = ("rosbag1", "rosbag2", "rosbag2-mcap", "mcap")
#: What ``occlude simulate --record`` writes: name -> (kind, path in OUT); each replays with
#: the run.json beside it (an MCAP also carries its settings).
SIMULATE_RECORDINGS = {"bag": ("rosbag1", "run.bag"), "rosbag2": ("rosbag2", "run"),
                       "mcap-images": ("mcap", "run_images.mcap")}
DEPTH_TOPIC, DEPTH_INFO_TOPIC = "/camera/depth/image_raw", "/camera/depth/camera_info"
COLOR_TOPIC, COLOR_INFO_TOPIC = "/camera/rgb/image_raw", "/camera/rgb/camera_info"
#: Per-point fields written as images ``/camera/fields/<name>`` (their ROS encodings).
FIELD_IMAGES = {"label": "32SC1", "class_id": "16UC1", "cluster": "32SC1"}
_FIELD_DTYPES = {"32SC1": np.int32, "16UC1": np.uint16}


class _Messages:
    """Message objects of one ROS version, from rosbags' type store (Noetic or Humble)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if ros1:  # the Noetic store lacks tf2_msgs; the definition is ROS 1's own
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))
        self.T = self.store.types

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        data = self.store.serialize_ros1(msg, msgtype) if self.ros1 else self.store.serialize_cdr(msg, msgtype)
        return bytes(data)

    def header(self, ns: int, frame: str) -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        extra = {"seq": 0} if self.ros1 else {}
        return self.T["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id=frame)

    def vector(self, x: float, y: float, z: float) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def transform(self, ns: int, parent: str, child: str, pose: np.ndarray) -> Any:
        trans, rot = _transform(pose)
        q = self.T["geometry_msgs/msg/Quaternion"](x=rot["x"], y=rot["y"], z=rot["z"], w=rot["w"])
        tr = self.T["geometry_msgs/msg/Transform"](translation=self.vector(trans["x"], trans["y"], trans["z"]), rotation=q)
        return self.T["geometry_msgs/msg/TransformStamped"](header=self.header(ns, parent), child_frame_id=child, transform=tr)

    def tf(self, items: list[Any]) -> Any:
        return self.T["tf2_msgs/msg/TFMessage"](transforms=items)

    def twist(self, v: float, omega: float) -> Any:
        return self.T["geometry_msgs/msg/Twist"](linear=self.vector(v, 0, 0), angular=self.vector(0, 0, omega))

    def odometry(self, ns: int, pose: np.ndarray, v: float, omega: float) -> Any:
        T = self.T
        t = self.transform(ns, WORLD_FRAME, ROBOT_FRAME, pose).transform
        p = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=t.translation.x, y=t.translation.y,
                                                                               z=t.translation.z), orientation=t.rotation)
        zeros = np.zeros(36)
        return T["nav_msgs/msg/Odometry"](
            header=self.header(ns, WORLD_FRAME), child_frame_id=ROBOT_FRAME,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=zeros),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=self.twist(v, omega), covariance=zeros))

    def image(self, ns: int, pixels: np.ndarray, encoding: str) -> Any:
        h, w = pixels.shape[:2]
        data = np.ascontiguousarray(pixels).view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](header=self.header(ns, CAMERA_FRAME), height=h, width=w, encoding=encoding,
                                               is_bigendian=0, step=len(data) // h, data=data)

    def camera_info(self, ns: int, sensor: Any) -> Any:
        fx, fy, cx, cy = sensor.fx, sensor.fy, sensor.cx, sensor.cy
        arrays = {"D": np.zeros(5), "K": np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), "R": np.eye(3).reshape(-1),
                  "P": np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0])}
        if not self.ros1:
            arrays = {k.lower(): v for k, v in arrays.items()}
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.T["sensor_msgs/msg/CameraInfo"](header=self.header(ns, CAMERA_FRAME), height=sensor.height,
                                                    width=sensor.width, distortion_model="plumb_bob", binning_x=0,
                                                    binning_y=0, roi=roi, **arrays)

    def pointcloud2(self, ns: int, cloud: Any) -> Any:
        fields, step, data = encode_points(cloud)
        height, width = cloud.shape or (1, len(cloud))
        pf = self.T["sensor_msgs/msg/PointField"]
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, CAMERA_FRAME), height=height, width=width,
            fields=[pf(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in fields],
            is_bigendian=False, point_step=step, row_step=step * width, data=np.frombuffer(data, dtype=np.uint8),
            is_dense=bool(cloud.finite_mask().all()))


def depth_image(cloud: Any, encoding: str = "16UC1") -> np.ndarray:
    """The depth image (H, W) of an organized optical-frame cloud: its points' z, as 16UC1
    millimetres (rounded; 0 = no return) or 32FC1 metres (NaN = no return)."""
    if cloud.shape is None:
        raise ValueError("a depth image needs an organized cloud")
    height, width = cloud.shape
    z = np.asarray(cloud.points[:, 2], dtype=np.float64).reshape(height, width)
    if encoding == "32FC1":
        return z.astype(np.float32)
    if encoding != "16UC1":
        raise ValueError(f"depth encoding must be 16UC1 or 32FC1, got {encoding!r}")
    mm = np.where(np.isfinite(z), np.rint(z * 1000.0), 0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def _run_messages(result: RunResult, m: _Messages, images: bool, depth_encoding: str) -> list[tuple[str, str, int, Any]]:
    """(topic, type, log time, message) of the run, in time order (see :func:`write_run_recording`)."""
    start = result.steps[0].stamp_ns if result.steps else 0
    out: list[tuple[str, str, int, Any]] = [
        ("/tf_static", "tf2_msgs/msg/TFMessage", start,
         m.tf([m.transform(start, ROBOT_FRAME, CAMERA_FRAME, camera_pose_in_robot(result.mount))]))]
    for s in result.steps:
        t = s.stamp_ns
        pose = planar_pose(*s.pose)
        out.append(("/tf", "tf2_msgs/msg/TFMessage", t, m.tf([m.transform(t, WORLD_FRAME, ROBOT_FRAME, pose)])))
        out.append(("/odom", "nav_msgs/msg/Odometry", t, m.odometry(t, pose, s.v_mps, s.omega_rps)))
        out.append(("/cmd_vel", "geometry_msgs/msg/Twist", t, m.twist(s.v_mps, s.omega_rps)))
        cloud = s.frame.cloud
        if not images:
            out.append((CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2", t, m.pointcloud2(t, cloud)))
            continue
        assert cloud.shape is not None and cloud.colors is not None  # the sensor renders organized colour frames
        height, width = cloud.shape
        for topic in (DEPTH_INFO_TOPIC, COLOR_INFO_TOPIC):
            out.append((topic, "sensor_msgs/msg/CameraInfo", t, m.camera_info(t, result.sensor)))
        out.append((DEPTH_TOPIC, "sensor_msgs/msg/Image", t, m.image(t, depth_image(cloud, depth_encoding), depth_encoding)))
        out.append((COLOR_TOPIC, "sensor_msgs/msg/Image", t, m.image(t, cloud.colors.reshape(height, width, 3), "rgb8")))
        for name, encoding in FIELD_IMAGES.items():
            if name in cloud.fields:
                values = np.asarray(cloud.fields[name]).astype(_FIELD_DTYPES[encoding]).reshape(height, width)
                out.append((f"/camera/fields/{name}", "sensor_msgs/msg/Image", t, m.image(t, values, encoding)))
    return out


def write_run_recording(result: RunResult, path: str | os.PathLike[str], kind: str = "rosbag1", *,
                        images: bool = True, depth_encoding: str = "16UC1") -> None:
    """Write ``result`` as a ROS recording, by the rosbags writer (bags) or the mcap library.

    ``kind``: ``rosbag1`` (a ``.bag`` file), ``rosbag2`` (a folder with ``metadata.yaml`` and a
    ``.db3``), ``rosbag2-mcap`` (the same with MCAP storage) or ``mcap`` (an MCAP file, profile
    ros2). ``images`` (default): the camera as a depth camera driver records it —
    ``/camera/depth/image_raw`` (``depth_encoding`` 16UC1 millimetres, or 32FC1 metres),
    ``/camera/rgb/image_raw`` (rgb8, registered: same frame, size and calibration), both
    ``camera_info`` (the sensor's pinhole K, no distortion), and the per-pixel ``label``,
    ``class_id`` and ``cluster`` of the frames on ``/camera/fields/<name>``; else the
    PointCloud2 of :func:`write_run_mcap`. Both: ``/tf``, ``/tf_static``, ``/odom``, ``/cmd_vel``
    as :func:`write_run_mcap` writes them. An MCAP holds the run's settings in its metadata
    record; a bag does not, and ``occlude replay-trajectory`` reads them from ``run.json``
    beside it (``run.bag`` or the folder ``run``).
    Written under a temporary name and renamed when complete.
    """
    import shutil
    from pathlib import Path

    if kind not in RECORDING_KINDS:
        raise ValueError(f"recording kind must be one of {RECORDING_KINDS}, got {kind!r}")
    target = Path(path)
    m = _Messages(ros1=kind == "rosbag1")
    messages = _run_messages(result, m, images, depth_encoding)
    tmp = target.with_name(f".{target.name}.tmp")
    if tmp.is_dir():
        shutil.rmtree(tmp)
    elif tmp.exists():
        tmp.unlink()
    try:
        if kind == "rosbag1":
            from rosbags.rosbag1 import Writer as Ros1Writer

            connections: dict[str, Any] = {}
            with Ros1Writer(tmp) as w1:
                for topic, msgtype, t, msg in messages:
                    if topic not in connections:
                        connections[topic] = w1.add_connection(topic, msgtype, typestore=m.store)
                    w1.write(connections[topic], t, m.serialize(msg, msgtype))
        elif kind.startswith("rosbag2"):
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Ros2Writer

            plugin = StoragePlugin.MCAP if kind == "rosbag2-mcap" else StoragePlugin.SQLITE3
            connections = {}
            with Ros2Writer(tmp, version=8, storage_plugin=plugin) as w2:
                for topic, msgtype, t, msg in messages:
                    if topic not in connections:
                        connections[topic] = w2.add_connection(topic, msgtype, typestore=m.store)
                    w2.write(connections[topic], t, m.serialize(msg, msgtype))
            # rosbag2 names the storage file after the folder: name it after the final folder
            for f in tmp.iterdir():
                if f.name.startswith(tmp.name):
                    f.rename(tmp / (target.name + f.name[len(tmp.name):]))
            meta = tmp / "metadata.yaml"
            meta.write_text(meta.read_text().replace(tmp.name, target.name))
        else:
            from mcap.writer import CompressionType, Writer

            ids: dict[str, int] = {}
            with open(tmp, "wb") as fh:
                w = Writer(fh, compression=CompressionType.ZSTD)
                w.start(profile="ros2", library="occlude")
                for topic, msgtype, t, msg in messages:
                    if topic not in ids:
                        definition, _ = m.store.generate_msgdef(msgtype, ros_version=2)
                        ids[topic] = w.register_channel(topic, "cdr", w.register_schema(msgtype, "ros2msg", definition.encode()))
                    w.add_message(ids[topic], log_time=t, publish_time=t, data=m.serialize(msg, msgtype))
                w.add_metadata("occlude", run_metadata(result))
                w.finish()
        if target.is_dir():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()
        raise
