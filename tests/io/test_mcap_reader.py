"""Reading MCAP recordings: real Ouster / rosbag2 files, and fixtures written with the mcap
writers for each encoding (ROS 2 CDR, ROS 1, foxglove.PointCloud protobuf and JSON), poses from
tf / odometry with interpolation, commands, topic selection, windows, and every failure mode.

Truths: the mcap support libraries' own decoders, ``struct`` decoding of the raw bytes, and
hand-computed transforms.
"""

from __future__ import annotations

import base64
import json
import math
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.errors import MCAPError
from occlusion_cli.io.mcap import MCAPReader, summarize_mcap
from occlusion_cli.io.transforms import slerp

OUSTER_FIELDS = ["intensity", "t", "reflectivity", "ring", "noise", "range"]

PC2_MSGDEF = """std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool    is_bigendian
uint32  point_step
uint32  row_step
uint8[] data
bool is_dense
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8
string name
uint32 offset
uint8  datatype
uint32 count
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

_HEADER_TIME = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
_VEC_QUAT = """================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
"""
TF_MSGDEF = (
    """geometry_msgs/TransformStamped[] transforms
================================================================================
MSG: geometry_msgs/TransformStamped
std_msgs/Header header
string child_frame_id
Transform transform
================================================================================
MSG: geometry_msgs/Transform
Vector3 translation
Quaternion rotation
"""
    + _VEC_QUAT
    + _HEADER_TIME
)
ODOM_MSGDEF = (
    """std_msgs/Header header
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
================================================================================
MSG: geometry_msgs/PoseWithCovariance
Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/TwistWithCovariance
Twist twist
float64[36] covariance
================================================================================
MSG: geometry_msgs/Twist
Vector3 linear
Vector3 angular
"""
    + _VEC_QUAT
    + _HEADER_TIME
)
TWIST_MSGDEF = "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n" + _VEC_QUAT.replace(
    "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n", ""
).rstrip("=\n") + "\n"

XYZI_FIELDS = [
    {"name": "x", "offset": 0, "datatype": 7, "count": 1},
    {"name": "y", "offset": 4, "datatype": 7, "count": 1},
    {"name": "z", "offset": 8, "datatype": 7, "count": 1},
    {"name": "intensity", "offset": 16, "datatype": 4, "count": 1},  # uint16 after a 4-byte gap
]


def _xyzi_blob(points: np.ndarray, intensity: np.ndarray, bigendian: bool = False, step: int = 20) -> bytes:
    order = ">" if bigendian else "<"
    out = bytearray()
    for p, i in zip(points, intensity, strict=True):
        rec = bytearray(b"\x55" * step)
        struct.pack_into(order + "fff", rec, 0, *p)
        struct.pack_into(order + "H", rec, 16, int(i))
        out += rec
    return bytes(out)


def _pc2(stamp_ns: int, frame: str, blob: bytes, width: int, height: int = 1, step: int = 20,
         bigendian: bool = False, fields=XYZI_FIELDS) -> dict:
    return {
        "header": {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}, "frame_id": frame},
        "height": height, "width": width, "fields": fields, "is_bigendian": bigendian,
        "point_step": step, "row_step": width * step, "data": blob, "is_dense": False,
    }


def _ros1_pc2_bytes(stamp_ns: int, frame: str, blob: bytes, width: int, height: int = 1,
                    step: int = 20, bigendian: bool = False) -> bytes:
    """ROS 1 serialization written by hand (little-endian, no alignment)."""
    out = struct.pack("<III", 0, stamp_ns // 10**9, stamp_ns % 10**9)
    out += struct.pack("<I", len(frame)) + frame.encode()
    out += struct.pack("<III", height, width, len(XYZI_FIELDS))
    for f in XYZI_FIELDS:
        out += struct.pack("<I", len(f["name"])) + f["name"].encode()
        out += struct.pack("<IBI", f["offset"], f["datatype"], f["count"])
    out += struct.pack("<BII", bigendian, step, width * step)
    out += struct.pack("<I", len(blob)) + blob + b"\x00"
    return out


def _cloud_data(k: int, n: int = 7) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(k)
    pts = rng.normal(size=(n, 3)).astype(np.float32)
    pts[k % n] = np.nan
    return pts, rng.integers(0, 65535, n)


def _yaw_quat(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _pose_matrix(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])


def _write_ros2(path: Path, clouds: list[tuple[int, dict]], *, tf=(), tf_static=(), odom=(),
                twist=(), chunk_size: int = 1024 * 1024, compression=None) -> None:
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size,
                   compression=CompressionType.ZSTD if compression is None else compression)
        pc_schema = w.register_msgdef("sensor_msgs/msg/PointCloud2", PC2_MSGDEF)
        tf_schema = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MSGDEF)
        odom_schema = w.register_msgdef("nav_msgs/msg/Odometry", ODOM_MSGDEF)
        twist_schema = w.register_msgdef("geometry_msgs/msg/Twist", TWIST_MSGDEF)
        for t, parent, child, trans, yaw in tf_static:
            w.write_message("/tf_static", tf_schema, {"transforms": [_tf(t, parent, child, trans, yaw)]}, log_time=t)
        events = [(t, "tf", item) for t, *item in tf] + [(t, "odom", item) for t, *item in odom]
        events += [(t, "twist", item) for t, *item in twist] + [(t, "pc", item) for t, item in clouds]
        for t, kind, item in sorted(events, key=lambda e: e[0]):
            if kind == "tf":
                w.write_message("/tf", tf_schema, {"transforms": [_tf(t, *item)]}, log_time=t)
            elif kind == "odom":
                parent, child, trans, yaw = item
                msg = {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": parent},
                       "child_frame_id": child,
                       "pose": {"pose": {"position": dict(zip("xyz", trans, strict=True)), "orientation": _yaw_quat(yaw)},
                                "covariance": [0.0] * 36},
                       "twist": {"twist": {"linear": {"x": 0, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": 0}},
                                 "covariance": [0.0] * 36}}
                w.write_message("/odom", odom_schema, msg, log_time=t)
            elif kind == "twist":
                v, omega = item
                w.write_message("/cmd_vel", twist_schema,
                                {"linear": {"x": v, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": omega}},
                                log_time=t)
            else:
                topic = item.pop("_topic", "/points")
                w.write_message(topic, pc_schema, item, log_time=t)
        w.finish()


def _tf(t: int, parent: str, child: str, trans, yaw: float) -> dict:
    return {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": parent},
            "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", trans, strict=True)), "rotation": _yaw_quat(yaw)}}


# ------------------------------------------------------------------------------------------
# Real recordings
# ------------------------------------------------------------------------------------------


def _raw_cloud_bytes(path: Path, encoding: str) -> list[tuple[object, bytes]]:
    """(decoded message, raw point blob) via the mcap libraries' own decoders."""
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory as D1
    from mcap_ros2.decoder import DecoderFactory as D2

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[D1() if encoding == "ros1" else D2()])
        return [(m, bytes(m.data)) for _, _, _, m in reader.iter_decoded_messages(topics=["/os1_cloud_node/points"])]


def test_ouster_ros1_and_ros2_give_identical_arrays(shared_data) -> None:
    ros1 = shared_data("mcap/ouster_os1_64_ros1.mcap")
    ros2 = shared_data("mcap/ouster_os1_64_ros2_derived.mcap")
    a = list(MCAPReader(ros1))
    b = list(MCAPReader(ros2))
    assert len(a) == len(b) == 2
    raw = _raw_cloud_bytes(ros1, "ros1")
    for ca, cb, (msg, blob) in zip(a, b, raw, strict=True):
        assert ca.shape == cb.shape == (64, 2048)
        assert ca.field_names() == cb.field_names() == ["x", "y", "z", *OUSTER_FIELDS]
        np.testing.assert_array_equal(ca.points, cb.points)
        for name in OUSTER_FIELDS:
            assert ca.fields[name].dtype == cb.fields[name].dtype
            np.testing.assert_array_equal(ca.fields[name], cb.fields[name])
        assert ca.stamp_ns == cb.stamp_ns == msg.header.stamp.secs * 10**9 + msg.header.stamp.nsecs
        assert ca.frame_id == "os1_lidar"
        # spot values against a manual struct decoding of the library-decoded blob
        step, row_step = msg.point_step, msg.row_step
        assert (step, row_step) == (48, 48 * 2048)
        for row, col in [(0, 0), (0, 2047), (17, 1000), (40, 5), (63, 2047)]:
            off = row * row_step + col * step
            x, y, z, intensity, t, refl, ring, noise, rng = struct.unpack_from("<fff4xfIHBxHxxI", blob, off)
            k = row * 2048 + col
            assert ca.points[k].tolist() == pytest.approx([x, y, z], abs=0, rel=0)
            assert ca.fields["intensity"][k] == np.float32(intensity)
            assert (ca.fields["t"][k], ca.fields["reflectivity"][k], ca.fields["ring"][k],
                    ca.fields["noise"][k], ca.fields["range"][k]) == (t, refl, ring, noise, rng)
        assert set(np.unique(ca.fields["ring"]).tolist()) <= set(range(64))


def test_ouster_cloud_gets_tf_static_pose(shared_data) -> None:
    cloud = next(iter(MCAPReader(shared_data("mcap/ouster_os1_64_ros1.mcap"))))
    # tf_static: os1_sensor <- os1_lidar, translation z 0.03618, quaternion (0, 0, 1, 0) = 180 deg yaw
    expected = _pose_matrix(0.0, 0.0, 0.03618, math.pi)
    np.testing.assert_allclose(cloud.world_pose, expected, atol=1e-12)


def test_rosbag2_bag_streams_all_clouds_in_bounded_memory(rosbag2_mcap) -> None:
    bag = rosbag2_mcap
    size = bag.stat().st_size
    tracemalloc.start()
    try:
        count, points, first, last = 0, 0, None, None
        for msg in MCAPReader(bag).messages():
            count += 1
            points += len(msg.cloud)
            if first is None:
                first = msg.cloud
            last = msg.cloud
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == 263
    assert peak < size / 20, f"peak {peak / 1e6:.1f} MB for a {size / 1e6:.0f} MB file"
    # first and last cloud agree with the mcap-ros2-support decoder
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(bag, "rb") as fh:
        decoded = [m for *_, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert len(decoded) == 263
    assert points == sum(m.width * m.height for m in decoded)
    for cloud, msg in ((first, decoded[0]), (last, decoded[-1])):
        ref = np.frombuffer(msg.data, dtype=np.float32).reshape(-1, msg.point_step // 4)[:, :3]
        np.testing.assert_array_equal(cloud.points, ref)
        assert cloud.frame_id == msg.header.frame_id
        assert cloud.shape is None


# ------------------------------------------------------------------------------------------
# Fixtures in each encoding
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bigendian", [False, True])
def test_ros2_padded_and_bigendian_read_back_exactly(tmp_path: Path, bigendian: bool) -> None:
    path = tmp_path / "r2.mcap"
    data = [_cloud_data(k) for k in range(3)]
    clouds = [(10**9 * (k + 1), _pc2(10**9 * (k + 1) + 5, "cam", _xyzi_blob(p, i, bigendian), len(p), bigendian=bigendian))
              for k, (p, i) in enumerate(data)]
    _write_ros2(path, clouds)
    got = list(MCAPReader(path))
    assert len(got) == 3
    for cloud, (pts, inten), k in zip(got, data, range(3), strict=True):
        np.testing.assert_array_equal(cloud.points, pts)
        np.testing.assert_array_equal(cloud.fields["intensity"], inten.astype(np.uint16))
        assert cloud.stamp_ns == 10**9 * (k + 1) + 5 and cloud.frame_id == "cam"
        assert cloud.world_pose is None


def test_ros2_organized_cloud_stays_organized(tmp_path: Path) -> None:
    pts, inten = _cloud_data(0, n=12)
    path = tmp_path / "org.mcap"
    _write_ros2(path, [(1, _pc2(1, "cam", _xyzi_blob(pts, inten), width=4, height=3))])
    (cloud,) = MCAPReader(path)
    assert cloud.shape == (3, 4)
    np.testing.assert_array_equal(cloud.points, pts)


@pytest.mark.parametrize("bigendian", [False, True])
def test_ros1_fixture_reads_back_exactly(tmp_path: Path, bigendian: bool) -> None:
    from mcap.writer import Writer

    path = tmp_path / "r1.mcap"
    data = [_cloud_data(k) for k in range(2)]
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1", library="test")
        sid = w.register_schema("sensor_msgs/PointCloud2", "ros1msg", PC2_MSGDEF.replace("builtin_interfaces/Time stamp", "time stamp").encode())
        cid = w.register_channel("/velodyne_points", "ros1", sid)
        for k, (p, i) in enumerate(data):
            blob = _xyzi_blob(p, i, bigendian)
            w.add_message(cid, log_time=100 + k, publish_time=100 + k, data=_ros1_pc2_bytes(1_500_000_000 * 10**9 + k, "velodyne", blob, len(p), bigendian=bigendian))
        w.finish()
    got = list(MCAPReader(path))
    for cloud, (pts, inten), k in zip(got, data, range(2), strict=True):
        np.testing.assert_array_equal(cloud.points, pts)
        np.testing.assert_array_equal(cloud.fields["intensity"], inten.astype(np.uint16))
        assert cloud.stamp_ns == 1_500_000_000 * 10**9 + k and cloud.frame_id == "velodyne"
    assert len(got) == 2


def _fox_fields_json() -> list[dict]:
    # foxglove NumericType numbers: FLOAT32 = 7, UINT16 = 3
    return [{"name": "x", "offset": 0, "type": 7}, {"name": "y", "offset": 4, "type": 7},
            {"name": "z", "offset": 8, "type": 7}, {"name": "intensity", "offset": 16, "type": 3}]


def test_foxglove_protobuf_fixture_reads_back(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as FoxPointCloud
    from mcap_protobuf.writer import Writer

    path = tmp_path / "fox.mcap"
    pts, inten = _cloud_data(3)
    with open(path, "wb") as fh, Writer(fh) as w:
        for k, (tx, yaw) in enumerate([(0.0, 0.0), (2.0, math.pi / 2)]):
            msg = FoxPointCloud(frame_id="base", point_stride=20, data=_xyzi_blob(pts, inten))
            msg.timestamp.FromNanoseconds(10**9 + k)
            msg.pose.position.x = tx
            q = _yaw_quat(yaw)
            msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = q["x"], q["y"], q["z"], q["w"]
            for f in _fox_fields_json():
                pf = msg.fields.add()
                pf.name, pf.offset, pf.type = f["name"], f["offset"], f["type"]
            w.write_message("/fox", msg, log_time=10**9 + k, publish_time=10**9 + k)
    plain, posed = list(MCAPReader(path))
    np.testing.assert_array_equal(plain.points, pts)
    np.testing.assert_array_equal(plain.fields["intensity"], inten.astype(np.uint16))
    assert plain.stamp_ns == 10**9 and plain.frame_id == "base"
    # the second cloud's points are relative to a pose (x + 2 m, yaw 90 deg): (x, y) -> (2 - y, x)
    expected = np.stack([2.0 - pts[:, 1], pts[:, 0], pts[:, 2]], axis=1)
    np.testing.assert_allclose(posed.points, expected, atol=1e-6)
    np.testing.assert_allclose(posed.sensor_pose, _pose_matrix(2.0, 0, 0, math.pi / 2), atol=1e-12)


def test_foxglove_json_fixture_reads_back(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "fox_json.mcap"
    pts, inten = _cloud_data(4)
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("foxglove.PointCloud", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/fox_json", "json", sid)
        msg = {"timestamp": {"sec": 3, "nsec": 7}, "frame_id": "map",
               "pose": {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
               "point_stride": 20, "fields": _fox_fields_json(),
               "data": base64.b64encode(_xyzi_blob(pts, inten)).decode()}
        w.add_message(cid, log_time=5, publish_time=5, data=json.dumps(msg).encode())
        w.finish()
    (cloud,) = MCAPReader(path)
    np.testing.assert_array_equal(cloud.points, pts)
    np.testing.assert_array_equal(cloud.fields["intensity"], inten.astype(np.uint16))
    assert cloud.stamp_ns == 3 * 10**9 + 7 and cloud.frame_id == "map"


# ------------------------------------------------------------------------------------------
# Poses and commands
# ------------------------------------------------------------------------------------------


def _posed_run(path: Path) -> None:
    pts, inten = _cloud_data(5)
    blob = _xyzi_blob(pts, inten)
    s = 10**9
    _write_ros2(
        path,
        [(2 * s, _pc2(2 * s, "camera", blob, len(pts))), (5 * s, _pc2(5 * s, "camera", blob, len(pts))),
         (3 * s, _pc2(3 * s, "base_link", blob, len(pts)))],
        tf_static=[(0, "base_link", "camera", (0.1, 0.0, 0.5), math.pi / 2)],
        tf=[(1 * s, "map", "odom", (10.0, 0.0, 0.0), 0.0), (4 * s, "map", "odom", (10.0, 0.0, 0.0), 0.0)],
        odom=[(1 * s, "odom", "base_link", (0.0, 0.0, 0.0), 0.0), (3 * s, "odom", "base_link", (2.0, 0.0, 0.0), math.pi / 2)],
        twist=[(3 * s // 2, 0.3, 0.1), (5 * s // 2, 0.4, -0.2)],
    )


def test_tf_chain_is_interpolated_at_the_cloud_stamp(tmp_path: Path) -> None:
    path = tmp_path / "posed.mcap"
    _posed_run(path)
    reader = MCAPReader(path)
    first, base, late = list(reader)  # log-time order: 2 s, 3 s, 5 s
    # t = 2 s is halfway between the odometry samples: base at (1, 0, 0) with yaw 45 deg.
    t_map_odom = _pose_matrix(10.0, 0, 0, 0)
    t_odom_base = _pose_matrix(1.0, 0.0, 0.0, math.pi / 4)
    t_base_cam = _pose_matrix(0.1, 0.0, 0.5, math.pi / 2)
    np.testing.assert_allclose(first.world_pose, t_map_odom @ t_odom_base @ t_base_cam, atol=1e-9)
    # t = 5 s is past the last odometry sample: not resolvable, no extrapolation
    assert late.world_pose is None
    # t = 3 s falls exactly on the last odometry sample
    np.testing.assert_allclose(base.world_pose, t_map_odom @ _pose_matrix(2.0, 0, 0, math.pi / 2), atol=1e-9)
    # commands: zero-order hold of the last Twist
    assert reader.commands.at(2 * 10**9) == pytest.approx((0.3, 0.1))
    assert reader.commands.at(3 * 10**9) == pytest.approx((0.4, -0.2))
    assert reader.commands.at(10**9) is None


def test_world_frame_choice_and_tolerance(tmp_path: Path) -> None:
    path = tmp_path / "posed.mcap"
    _posed_run(path)
    first, _, late = MCAPReader(path, world_frame="odom", tf_tolerance_ns=2 * 10**9)
    np.testing.assert_allclose(first.world_pose, _pose_matrix(1.0, 0, 0, math.pi / 4) @ _pose_matrix(0.1, 0, 0.5, math.pi / 2), atol=1e-9)
    assert late.world_pose is not None  # within the 2 s tolerance of the last sample


def test_slerp_matches_the_half_angle() -> None:
    q0 = np.array([0, 0, 0, 1.0])
    q1 = np.array([0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])  # 90 deg about z
    q = slerp(q0, q1, 1 / 3)
    assert q == pytest.approx([0, 0, math.sin(math.pi / 12), math.cos(math.pi / 12)])
    # the short way round when the second quaternion has the opposite sign
    assert slerp(q0, -q1, 1 / 3) == pytest.approx(q)


# ------------------------------------------------------------------------------------------
# Selection: topics, types, windows, every Nth
# ------------------------------------------------------------------------------------------


def _two_topic_run(path: Path) -> None:
    pts, inten = _cloud_data(1)
    blob = _xyzi_blob(pts, inten)
    clouds = []
    for k in range(10):
        clouds.append((1000 + 10 * k, _pc2(1000 + 10 * k, "a", blob, len(pts)) | {"_topic": "/a"}))
        clouds.append((1005 + 10 * k, _pc2(1005 + 10 * k, "b", blob, len(pts)) | {"_topic": "/b"}))
    _write_ros2(path, clouds, chunk_size=300)


def test_topic_window_and_every(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    _two_topic_run(path)
    everything = list(MCAPReader(path).messages())
    assert [m.topic for m in everything] == ["/a", "/b"] * 10
    only_b = list(MCAPReader(path, topics=["/b"]).messages())
    assert [m.index for m in only_b] == list(range(10)) and {m.topic for m in only_b} == {"/b"}
    by_type = list(MCAPReader(path, types=["sensor_msgs/PointCloud2"]).messages())
    assert len(by_type) == 20
    window = list(MCAPReader(path, topics=["/a"], start_ns=1020, end_ns=1060).messages())
    assert [m.log_time_ns for m in window] == [1020, 1030, 1040, 1050]
    assert [m.index for m in window] == [2, 3, 4, 5]  # indexes count from the file start
    every3 = list(MCAPReader(path, topics=["/a"], every=3).messages())
    assert [m.index for m in every3] == [0, 3, 6, 9]


def test_summary_lists_topics_fields_and_span(tmp_path: Path) -> None:
    path = tmp_path / "posed.mcap"
    _posed_run(path)
    info = summarize_mcap(path)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/points"]["messages"] == 3 and topics["/odom"]["messages"] == 2
    assert topics["/points"]["type"] == "sensor_msgs/msg/PointCloud2"
    assert [f["name"] for f in topics["/points"]["fields"]] == ["x", "y", "z", "intensity"]
    assert topics["/points"]["fields"][3] == {"name": "intensity", "offset": 16, "datatype": "uint16", "count": 1}
    assert (topics["/points"]["width"], topics["/points"]["height"], topics["/points"]["point_step"]) == (7, 1, 20)
    assert info["point_cloud_topics"] == ["/points"]
    assert info["start_ns"] == 0 and info["end_ns"] == 5 * 10**9 and info["duration_s"] == 5.0


# ------------------------------------------------------------------------------------------
# Failures: truncated file, corrupt chunk, unknown schema, wrong data length
# ------------------------------------------------------------------------------------------


def test_truncated_file_names_topic_and_index(tmp_path: Path, shared_data) -> None:
    src = shared_data("mcap/ouster_os1_64_ros2_derived.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src[:2_000_000])  # inside the second chunk, which holds cloud #1
    with pytest.raises(MCAPError, match=r"cut\.mcap: /os1_cloud_node/points message #1: truncated"):
        list(MCAPReader(cut))
    reader = MCAPReader(cut, skip_bad=True)
    clouds = list(reader)
    assert len(clouds) == 1 and clouds[0].shape == (64, 2048)
    assert len(reader.skipped) == 1 and reader.skipped[0].topic == "/os1_cloud_node/points"
    assert reader.skipped[0].index == 1


def test_corrupt_chunk_names_topic_and_index_and_can_be_skipped(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap.writer import CompressionType

    path = tmp_path / "bad_chunk.mcap"
    data = [_cloud_data(k, n=50) for k in range(4)]
    _write_ros2(path, [(10 + k, _pc2(10 + k, "cam", _xyzi_blob(p, i), len(p))) for k, (p, i) in enumerate(data)],
                chunk_size=500, compression=CompressionType.NONE)
    raw = bytearray(path.read_bytes())
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    target = [c for c in chunks if c.message_start_time == 12][0]  # the chunk of cloud #2
    raw[target.chunk_start_offset + target.chunk_length - 200] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(MCAPError, match=r"/points message #2: corrupt chunk .*CRC"):
        list(MCAPReader(path))
    reader = MCAPReader(path, skip_bad=True)
    got = list(reader.messages())
    assert [m.index for m in got] == [0, 1, 3]
    np.testing.assert_array_equal(got[2].cloud.points, data[3][0])
    assert [(s.topic, s.index) for s in reader.skipped] == [("/points", 2)]


def test_truncated_file_logs_its_pose_problem_below_warning(tmp_path: Path, caplog) -> None:
    """The pose pass meets the truncation first: it records it (pose_problems) at debug level,
    and the cloud pass raises it; a user sees the problem once, as the error."""
    import logging

    path = tmp_path / "posed.mcap"
    _posed_run(path)
    cut = tmp_path / "cut.mcap"
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[0]
    cut.write_bytes(path.read_bytes()[: chunk.chunk_start_offset + chunk.chunk_length // 2])  # inside a chunk
    reader = MCAPReader(cut)
    with caplog.at_level(logging.DEBUG, logger="occlusion_cli.io"), pytest.raises(MCAPError, match="truncated"):
        list(reader)
    assert len(reader.pose_problems) == 1 and "truncated" in reader.pose_problems[0].reason
    assert [r.levelno for r in caplog.records if "pose data" in r.getMessage()] == [logging.DEBUG]
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_unusable_pose_message_is_warned_once_after_the_clouds(tmp_path: Path, caplog) -> None:
    """A garbage /tf message costs a pose, not the run: the clouds all stream, then one WARNING
    names the topic and message index."""
    import logging

    from mcap_ros2.writer import Writer

    pts, inten = _cloud_data(3)
    path = tmp_path / "bad_tf.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        pc_schema = w.register_msgdef("sensor_msgs/msg/PointCloud2", PC2_MSGDEF)
        tf_schema = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MSGDEF)
        w.write_message("/tf", tf_schema, {"transforms": [_tf(1, "map", "cam", (1.0, 0.0, 0.0), 0.0)]}, log_time=1)
        # message #1 of /tf: two bytes, not a CDR TFMessage (the writer's own channel id)
        w._writer.add_message(channel_id=w._channel_ids["/tf"], log_time=2, publish_time=2, data=b"\x00\x01")
        for t in (3, 4):
            w.write_message("/points", pc_schema, _pc2(t, "cam", _xyzi_blob(pts, inten), len(pts)), log_time=t)
        w.finish()
    reader = MCAPReader(path, tf_tolerance_ns=10)
    with caplog.at_level(logging.DEBUG, logger="occlusion_cli.io"):
        clouds = list(reader)
    assert len(clouds) == 2
    assert [(p.topic, p.index) for p in reader.pose_problems] == [("/tf", 1)]
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "/tf message #1" in warnings[0], warnings


def test_unknown_schema_and_unknown_topic(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "custom.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema("my_msgs/msg/Blob", "ros2msg", b"uint8[] data")
        cid = w.register_channel("/blob", "cdr", sid)
        for k in range(3):
            w.add_message(cid, log_time=k, publish_time=k, data=b"\x00\x01\x00\x00\x00\x00\x00\x00")
        w.finish()
    assert list(MCAPReader(path)) == []  # not a cloud topic, so not read by default
    with pytest.raises(MCAPError, match=r"/blob message #0: unsupported schema 'my_msgs/msg/Blob'"):
        list(MCAPReader(path, topics=["/blob"]))
    reader = MCAPReader(path, topics=["/blob"], skip_bad=True)
    assert list(reader) == [] and [s.index for s in reader.skipped] == [0, 1, 2]
    with pytest.raises(MCAPError, match=r"no topic /nope \(topics: /blob\)"):
        MCAPReader(path, topics=["/nope"])


def test_data_length_mismatch_names_topic_and_index(tmp_path: Path) -> None:
    path = tmp_path / "short.mcap"
    pts, inten = _cloud_data(0)
    good = _xyzi_blob(pts, inten)
    _write_ros2(path, [(1, _pc2(1, "c", good, len(pts))), (2, _pc2(2, "c", good[:-20], len(pts))),
                       (3, _pc2(3, "c", good, len(pts)))])
    with pytest.raises(MCAPError, match=r"short\.mcap: /points message #1: bad point cloud: data holds 120 bytes but height\*row_step = 1\*140"):
        list(MCAPReader(path))
    reader = MCAPReader(path, skip_bad=True)
    assert len(list(reader)) == 2
    assert [(s.topic, s.index) for s in reader.skipped] == [("/points", 1)]


def test_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello world, not mcap")
    with pytest.raises(MCAPError, match="not an MCAP file"):
        MCAPReader(path)


def test_damaged_files_give_mcap_errors_only(tmp_path: Path) -> None:
    """Seeded random damage (flipped bytes, cuts) anywhere past the magic: reading raises only
    MCAPError, and with skip_bad reading a file that opens never raises at all."""
    import random

    base = tmp_path / "base.mcap"
    _posed_run(base)
    raw = base.read_bytes()
    rng = random.Random(1234)
    damaged = tmp_path / "damaged.mcap"
    outcomes = {"ok": 0, "error": 0}
    for _ in range(300):
        data = bytearray(raw)
        if rng.random() < 0.3:
            data = data[: rng.randrange(8, len(data))]
        else:
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(8, len(data))] = rng.randrange(256)
        damaged.write_bytes(bytes(data))
        try:
            list(MCAPReader(damaged))
            summarize_mcap(damaged)
            outcomes["ok"] += 1
        except MCAPError as exc:
            assert str(exc).startswith(str(damaged))
            outcomes["error"] += 1
        try:
            reader = MCAPReader(damaged, skip_bad=True)
        except MCAPError:
            continue
        list(reader)
    assert outcomes["error"] > 30 and outcomes["ok"] > 30  # both kinds of damage were exercised


# ------------------------------------------------------------------------------------------
# foxglove JSON recordings: FrameTransform(s) poses, info, chunks without message indexes
# ------------------------------------------------------------------------------------------


def _fox_json_cloud(stamp_ns: int, frame: str, pts: np.ndarray, inten: np.ndarray) -> bytes:
    return json.dumps({
        "timestamp": {"sec": stamp_ns // 10**9, "nsec": stamp_ns % 10**9}, "frame_id": frame,
        "pose": {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
        "point_stride": 20, "fields": _fox_fields_json(),
        "data": base64.b64encode(_xyzi_blob(pts, inten)).decode(),
    }).encode()


def _fox_transform(stamp_ns: int, parent: str, child: str, trans, yaw: float) -> dict:
    return {"timestamp": {"sec": stamp_ns // 10**9, "nsec": stamp_ns % 10**9},
            "parent_frame_id": parent, "child_frame_id": child,
            "translation": dict(zip("xyz", trans, strict=True)), "rotation": _yaw_quat(yaw)}


def _write_fox_json(path: Path, stamps: list[int], *, transforms=(), batched=(), **writer_options) -> list[np.ndarray]:
    """foxglove.PointCloud clouds on /fox (frame "base") at ``stamps``, foxglove.FrameTransform
    messages on /tf_single and foxglove.FrameTransforms on /tf_many; returns the points."""
    from mcap.writer import Writer

    written = []
    with open(path, "wb") as fh:
        w = Writer(fh, **writer_options)
        w.start()
        cloud_ch = w.register_channel("/fox", "json", w.register_schema("foxglove.PointCloud", "jsonschema", b"{}"))
        one_ch = w.register_channel("/tf_single", "json", w.register_schema("foxglove.FrameTransform", "jsonschema", b"{}"))
        many_ch = w.register_channel("/tf_many", "json", w.register_schema("foxglove.FrameTransforms", "jsonschema", b"{}"))
        for tr in transforms:
            w.add_message(one_ch, log_time=tr[0], publish_time=tr[0], data=json.dumps(_fox_transform(*tr)).encode())
        for group in batched:
            msg = {"transforms": [_fox_transform(*tr) for tr in group]}
            w.add_message(many_ch, log_time=group[0][0], publish_time=group[0][0], data=json.dumps(msg).encode())
        for k, t in enumerate(stamps):
            pts, inten = _cloud_data(k)
            written.append(pts)
            w.add_message(cloud_ch, log_time=t, publish_time=t, data=_fox_json_cloud(t, "base", pts, inten))
        w.finish()
    return written


def test_foxglove_frame_transforms_give_world_poses(tmp_path: Path) -> None:
    path = tmp_path / "fox_tf.mcap"
    s = 10**9
    # map <- odom from one FrameTransforms message; odom <- base from single FrameTransform
    # messages written out of time order (the buffer must sort them).
    _write_fox_json(
        path, [2 * s],
        transforms=[(3 * s, "odom", "base", (4.0, 0.0, 0.0), math.pi / 2), (1 * s, "odom", "base", (0.0, 0.0, 0.0), 0.0)],
        batched=[[(0, "map", "odom", (0.0, 5.0, 0.0), 0.0), (4 * s, "map", "odom", (0.0, 5.0, 0.0), 0.0)]],
    )
    (cloud,) = MCAPReader(path)
    # halfway between the odom <- base samples: (2, 0, 0), yaw 45 deg; then map <- odom (0, 5, 0)
    np.testing.assert_allclose(cloud.world_pose, _pose_matrix(2.0, 5.0, 0.0, math.pi / 4), atol=1e-9)


def test_summary_of_a_foxglove_cloud_topic(tmp_path: Path) -> None:
    path = tmp_path / "fox_info.mcap"
    _write_fox_json(path, [10, 20, 30])
    topics = {t["topic"]: t for t in summarize_mcap(path)["topics"]}
    fox = topics["/fox"]
    assert fox["messages"] == 3 and fox["points"] == 7 and fox["frame_id"] == "base"
    assert [f["name"] for f in fox["fields"]] == ["x", "y", "z", "intensity"]


def test_window_over_chunks_without_message_indexes_keeps_file_indexes(tmp_path: Path) -> None:
    """A chunk index without message indexes cannot say how many messages a skipped chunk
    holds: the reader must read it to count, so indexes still count from the file start."""
    from mcap.writer import CompressionType, IndexType

    stamps = [100 * (k + 1) for k in range(6)]
    for index_types in (IndexType.ALL, IndexType.CHUNK):
        path = tmp_path / f"fox_{index_types.name}.mcap"
        written = _write_fox_json(path, stamps, chunk_size=200, compression=CompressionType.NONE,
                                  index_types=index_types)
        got = list(MCAPReader(path, start_ns=400).messages())
        assert [m.index for m in got] == [3, 4, 5], index_types
        np.testing.assert_array_equal(got[0].cloud.points, written[3])


def test_named_topic_absent_from_a_file_without_summary(tmp_path: Path, shared_data) -> None:
    src = shared_data("mcap/ouster_os1_64_ros2_derived.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src[:2_000_000])  # no summary: topics are only known by reading
    with pytest.raises(MCAPError, match=r"cut\.mcap: no messages on topic /nope"):
        list(MCAPReader(cut, topics=["/nope"], skip_bad=True))


def test_single_cloud_topic_choice(tmp_path: Path) -> None:
    from occlusion_cli.io.frames import open_frames
    from occlusion_cli.io.mcap import SeveralCloudTopicsError

    path = tmp_path / "two.mcap"
    _two_topic_run(path)
    with pytest.raises(SeveralCloudTopicsError, match=r"2 point-cloud topics \(/a, /b\)") as caught:
        MCAPReader(path).use_single_cloud_topic()
    assert caught.value.topics == ["/a", "/b"]
    with pytest.raises(SeveralCloudTopicsError):
        open_frames(path)
    reader = MCAPReader(path, topics=["/b"])
    assert reader.use_single_cloud_topic() == "/b"
    assert {m.topic for m in reader.messages()} == {"/b"}
    with open_frames(path, topic="/a") as source:
        assert source.topic == "/a" and len(list(source)) == 10
