"""Organized clouds from depth + colour images + CameraInfo, in bags and MCAP files.

Fixtures: images encoded by numpy / Pillow here, messages written by the rosbags writer and
the mcap library (tests/io/conftest.py). Truths: the back-projection computed here by hand,
open3d's ``create_from_rgbd_image`` on the same images, a forward distortion model written
here, and projections of the points into the colour camera computed here.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.errors import BagError, MCAPError
from occlusion_cli.io.frames import open_frames
from occlusion_cli.io.rgbd import RgbdOptions

IMAGE, COMPRESSED, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
W, H = 32, 24
K = (30.0, 28.0, 15.3, 11.7)  # fx fy cx cy
T0, DT = 1_000_000_000, 33_333_333
DEPTH, DINFO = "/camera/depth/image_raw", "/camera/depth/camera_info"
COLOR, CINFO = "/camera/rgb/image_color", "/camera/rgb/camera_info"


def _depth_mm(k: int = 0) -> np.ndarray:
    d = np.random.default_rng(k).integers(400, 4000, (H, W)).astype(np.uint16)
    d[0, :3] = 0
    d[5, 7] = 0
    return d


def _rgb(k: int = 0) -> np.ndarray:
    return np.random.default_rng(100 + k).integers(0, 256, (H, W, 3)).astype(np.uint8)


def hand_backprojection(z_m: np.ndarray, k=K) -> np.ndarray:
    """Points (H*W, 3) float64: pixel (u, v) with depth z -> ((u - cx) z / fx, (v - cy) z / fy, z)."""
    fx, fy, cx, cy = k
    out = np.full((z_m.shape[0] * z_m.shape[1], 3), np.nan)
    for v in range(z_m.shape[0]):
        for u in range(z_m.shape[1]):
            z = z_m[v, u]
            if z > 0 and math.isfinite(z):
                out[v * z_m.shape[1] + u] = ((u - cx) * z / fx, (v - cy) * z / fy, z)
    return out


def _messages(m, depth_msg, *, color=None, n=3, info_k=K, color_info=True, extra=()):
    out = []
    for k in range(n):
        t = T0 + k * DT
        out.append((DINFO, INFO, t, m.camera_info(t, "cam", W, H, info_k)))
        out.append((DEPTH if depth_msg[0] == IMAGE else depth_msg[2], depth_msg[0], t, depth_msg[1](m, t, k)))
        if color is not None:
            if color_info:
                out.append((CINFO, INFO, t + 1000, m.camera_info(t, "cam", W, H, info_k)))
            out.append((COLOR, color[0], t + 2000, color[1](m, t, k)))
    return out + list(extra)


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1", "compressedDepth-16UC1", "png-16UC1"])
def test_back_projection_matches_hand_computation_and_open3d(tmp_path: Path, rosrec, encoding: str) -> None:
    import open3d as o3d

    def depth(m, t, k):
        d = _depth_mm(k)
        if encoding == "16UC1":
            return m.image(t, "cam", d, "16UC1")
        if encoding == "32FC1":
            z = (d / 1000.0).astype(np.float32)
            z[d == 0] = np.nan
            return m.image(t, "cam", z, "32FC1")
        if encoding == "compressedDepth-16UC1":
            return m.compressed(t, "cam", struct.pack("<iff", 0, 0.0, 0.0) + rosrec.png_bytes(d), "16UC1; compressedDepth png")
        return m.compressed(t, "cam", rosrec.png_bytes(d), "16UC1; png compressed mono16")

    kind = (IMAGE, depth) if encoding in ("16UC1", "32FC1") else (COMPRESSED, depth, DEPTH + "/compressed")
    color = (IMAGE, lambda m, t, k: m.image(t, "cam", _rgb(k)[..., ::-1].copy(), "bgr8"))
    path = rosrec.write(tmp_path / "rgbd.bag", "rosbag1", lambda m: _messages(m, kind, color=color))
    with open_frames(path) as source:
        frames = list(source.frames())
    assert len(frames) == 3
    for k, f in enumerate(frames):
        c = f.cloud
        assert c.shape == (H, W) and c.frame_id == "cam" and c.stamp_ns == T0 + k * DT and c.log_time_ns == T0 + k * DT
        ref = hand_backprojection(_depth_mm(k) / 1000.0)
        np.testing.assert_array_equal(np.isnan(c.points), np.isnan(ref))
        assert np.nanmax(np.abs(c.points - ref)) < 1e-6
        np.testing.assert_array_equal(c.colors, _rgb(k).reshape(-1, 3))
        # open3d on the same images
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(_rgb(k)), o3d.geometry.Image(_depth_mm(k)), depth_scale=1000.0, depth_trunc=1e9,
            convert_rgb_to_intensity=False)
        pc = o3d.geometry.PointCloud.create_from_rgbd_image(
            rgbd, o3d.camera.PinholeCameraIntrinsic(W, H, *K), project_valid_depth_only=False)
        o3d_points = np.asarray(pc.points)
        np.testing.assert_array_equal(np.isnan(c.points), np.isnan(o3d_points))
        assert np.nanmax(np.abs(c.points - o3d_points)) < 1e-6
        valid = ~np.isnan(o3d_points[:, 0])
        np.testing.assert_array_equal(c.colors[valid], np.rint(np.asarray(pc.colors)[valid] * 255).astype(np.uint8))


def test_quantised_32fc1_compressed_depth_decodes_by_its_definition(tmp_path: Path, rosrec) -> None:
    z = _depth_mm(0) / 1000.0
    a = 100.0 * (100.0 + 1.0)
    b = 1.0 - a / 10.0
    q = np.where(z > 0, a / np.where(z > 0, z, 1) + b, 0).astype(np.uint16)  # the transport's coding
    decoded = np.where(q > 0, np.float32(a) / (q.astype(np.float32) - np.float32(b)), np.nan)
    data = struct.pack("<iff", 0, a, b) + rosrec.png_bytes(q)
    kind = (COMPRESSED, lambda m, t, k: m.compressed(t, "cam", data, "32FC1; compressedDepth png"),
            DEPTH + "/compressedDepth")
    path = rosrec.write(tmp_path / "q.mcap", "mcap", lambda m: _messages(m, kind, n=1))
    with open_frames(path) as source:
        (cloud,) = list(source)
    assert cloud.colors is None
    assert np.nanmax(np.abs(cloud.points - hand_backprojection(decoded.astype(np.float64)))) < 1e-6


def _forward_plumb_bob(x: np.ndarray, y: np.ndarray, d) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's radial-tangential model, written here from its definition."""
    k1, k2, p1, p2, k3 = d[:5]
    k4, k5, k6 = (list(d[5:8]) + [0, 0, 0])[:3]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


@pytest.mark.parametrize("model,d", [("plumb_bob", (0.12, -0.21, 0.002, -0.0015, 0.05)),
                                     ("rational_polynomial", (0.3, -0.1, 0.001, 0.002, 0.01, 0.25, -0.05, 0.02))])
def test_distortion_is_undone_per_pixel(tmp_path: Path, rosrec, model: str, d) -> None:
    fx, fy, cx, cy = K

    def make(m):
        t = T0
        info = m.camera_info(t, "cam", W, H, K, d=d, model=model)
        return [(DINFO, INFO, t, info), (DEPTH, IMAGE, t, m.image(t, "cam", _depth_mm(), "16UC1"))]

    path = rosrec.write(tmp_path / "dist.bag", "rosbag1", make)
    with open_frames(path) as source:
        (cloud,) = list(source)
    p = cloud.points.astype(np.float64)
    ok = np.isfinite(p).all(axis=1)
    assert ok.sum() == (_depth_mm() > 0).sum()
    np.testing.assert_allclose(p[ok, 2], (_depth_mm() / 1000.0).reshape(-1)[ok], atol=1e-6)
    xd, yd = _forward_plumb_bob(p[ok, 0] / p[ok, 2], p[ok, 1] / p[ok, 2], d)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    np.testing.assert_allclose(xd * fx + cx, u.reshape(-1)[ok], atol=1e-4)  # float32 points: ~1e-5 px
    np.testing.assert_allclose(yd * fy + cy, v.reshape(-1)[ok], atol=1e-4)


def test_unsupported_camera_models_are_refused_clearly(tmp_path: Path, rosrec) -> None:
    def make(model, d, topic=DEPTH):
        def f(m):
            return [(DINFO, INFO, T0, m.camera_info(T0, "cam", W, H, K, d=d, model=model)),
                    (topic, IMAGE, T0, m.image(T0, "cam", _depth_mm(), "16UC1"))]
        return f

    path = rosrec.write(tmp_path / "fish.bag", "rosbag1", make("equidistant", (0.1, 0.01, 0.0, 0.0)))
    with pytest.raises(BagError, match=r"fish\.bag: /camera/depth/camera_info: distortion model 'equidistant' .*not supported"):
        list(open_frames(path))
    zero = rosrec.write(tmp_path / "zero.bag", "rosbag1", make("equidistant", (0.0,) * 4))
    with open_frames(zero) as source:  # all-zero coefficients: a plain pinhole
        (cloud,) = list(source)
    assert np.nanmax(np.abs(cloud.points - hand_backprojection(_depth_mm() / 1000.0))) < 1e-6


def test_pairing_by_stamp_within_the_tolerance(tmp_path: Path, rosrec) -> None:
    """Colour 5 ms after depth pairs; 25 ms after does not (20 ms tolerance); a missing colour
    leaves its depth frame out; a CameraInfo published once serves every frame."""
    offsets = {0: 5_000_000, 1: -4_000_000, 2: 25_000_000, 3: 5_000_000, 5: 0}

    def make(m):
        out = [(DINFO, INFO, T0 - DT, m.camera_info(T0 - DT, "cam", W, H, K)),
               (CINFO, INFO, T0 - DT, m.camera_info(T0 - DT, "cam", W, H, K))]
        for k in range(6):
            t = T0 + k * DT
            out.append((DEPTH, IMAGE, t, m.image(t, "cam", _depth_mm(k), "16UC1")))
            if k in offsets:
                tc = t + offsets[k]
                out.append((COLOR, IMAGE, tc + 3_000_000, m.image(tc, "cam", np.full((H, W, 3), 10 * k, np.uint8), "rgb8")))
        return sorted(out, key=lambda x: x[2])

    path = rosrec.write(tmp_path / "pair.bag", "rosbag1", make)
    with open_frames(path) as source:
        frames = list(source.frames())
        unpaired = source.reader.unpaired
    assert [f.index for f in frames] == [0, 1, 3, 5]
    for f in frames:
        assert (f.cloud.colors == 10 * f.index).all()
    assert [(u.index, "no colour image" in u.reason) for u in unpaired] == [(2, True), (4, True)]
    with open_frames(path, rgbd=RgbdOptions(pair_tolerance_ns=45_000_000)) as source:
        got = {f.index: int(f.cloud.colors[0, 0]) for f in source.frames()}
    assert got[2] == 20 and got[4] == 30 and len(got) == 6  # frame 4: the nearest colour, frame 3's
    with open_frames(path, rgbd=RgbdOptions(color_topic=None)) as source:
        assert [f.cloud.colors for f in source.frames()] == [None] * 6


def test_colour_in_another_frame_is_projected_through_tf_or_refused(tmp_path: Path, rosrec) -> None:
    """A colour camera 5 cm to the right, at half resolution: each point takes the colour of
    the colour pixel it projects to (computed here); without the transform the reader refuses."""
    plane = np.full((H, W), 1500, dtype=np.uint16)  # a wall 1.5 m away: nothing hides anything
    kc = (15.0, 14.0, 7.6, 5.9)
    rgb = np.random.default_rng(7).integers(0, 256, (H // 2, W // 2, 3)).astype(np.uint8)

    def make(with_tf):
        def f(m):
            out = [(DINFO, INFO, T0, m.camera_info(T0, "cam", W, H, K)),
                   (CINFO, INFO, T0, m.camera_info(T0, "rgb_cam", W // 2, H // 2, kc)),
                   (DEPTH, IMAGE, T0, m.image(T0, "cam", plane, "16UC1")),
                   (COLOR, IMAGE, T0 + 10, m.image(T0, "rgb_cam", rgb, "rgb8"))]
            if with_tf:  # rgb_cam <- cam: the colour camera sits at x = +5 cm in the depth frame
                out.insert(0, ("/tf_static", TF, T0 - 1, m.tf(T0 - 1, "cam", "rgb_cam", (0.05, 0.0, 0.0))))
            return out
        return f

    path = rosrec.write(tmp_path / "tf.bag", "rosbag1", make(True))
    with open_frames(path) as source:
        (cloud,) = list(source)
    pts = hand_backprojection(plane / 1000.0)
    u = np.rint((pts[:, 0] - 0.05) / pts[:, 2] * kc[0] + kc[2])
    v = np.rint(pts[:, 1] / pts[:, 2] * kc[1] + kc[3])
    seen = (u >= 0) & (u < W // 2) & (v >= 0) & (v < H // 2)
    assert 0.5 < seen.mean() < 1.0
    np.testing.assert_array_equal(np.isfinite(cloud.points[:, 0]), seen)
    np.testing.assert_array_equal(cloud.colors[seen], rgb[v[seen].astype(int), u[seen].astype(int)])
    bare = rosrec.write(tmp_path / "notf.bag", "rosbag1", make(False))
    with pytest.raises(BagError, match=r"notf\.bag: colour /camera/rgb/image_color \(frame rgb_cam\) is not registered "
                                       r"to depth .* no transform .*--color-topic none"):
        list(open_frames(bare))


def test_field_images_become_per_point_fields(tmp_path: Path, rosrec) -> None:
    label = np.random.default_rng(3).integers(-1, 5, (H, W)).astype(np.int32)

    def make(m):
        return [(DINFO, INFO, T0, m.camera_info(T0, "cam", W, H, K)),
                (DEPTH, IMAGE, T0, m.image(T0, "cam", _depth_mm(), "16UC1")),
                ("/camera/fields/cluster", IMAGE, T0 + 5, m.image(T0, "cam", label, "32SC1"))]

    path = rosrec.write(tmp_path / "f.db3bag", "rosbag2-db3", make)
    with open_frames(path) as source:
        (cloud,) = list(source)
    np.testing.assert_array_equal(cloud.fields["cluster"], label.reshape(-1))
    assert cloud.fields["cluster"].dtype == np.int32


def test_bad_images_name_topic_and_index_and_can_be_skipped(tmp_path: Path, rosrec) -> None:
    def make(m):
        out = [(DINFO, INFO, T0, m.camera_info(T0, "cam", W, H, K))]
        for k in range(4):
            t = T0 + k * DT
            img = m.image(t, "cam", _depth_mm(k), "16UC1")
            if k == 1:
                img.data = img.data[:-10]  # shorter than step * height
            if k == 2:
                img.height, img.width = 100_000, 100_000  # claims 10^10 pixels
            out.append((DEPTH, IMAGE, t, img))
        return out

    path = rosrec.write(tmp_path / "bad.mcap", "mcap", make)
    with pytest.raises(MCAPError, match=r"bad\.mcap: /camera/depth/image_raw message #1: bad depth image: data holds"):
        list(open_frames(path))
    with open_frames(path, skip_bad=True) as source:
        frames = list(source.frames())
        skipped = source.skipped
    assert [f.index for f in frames] == [0, 3]
    assert [s.index for s in skipped] == [1, 2] and "beyond the reader's limit" in skipped[1].reason
