"""A simulated run as a ROS 2 MCAP recording, the form a real robot logs.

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
        writer.add_metadata("occlude", meta)
        writer.finish()
