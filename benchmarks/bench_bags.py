"""ROS bags and depth images: reading speed and memory, and what the image forms change in results.

Part 1 — reading. The same 40 VGA RGB-D frames (30 Hz; 16UC1 depth of a tilted floor with
boxes, rgb8 colour, CameraInfo, tf) written by the rosbags writer / the mcap library as a ROS 1
bag (uncompressed and lz4), a rosbag2 .db3 folder, a rosbag2 MCAP folder and an MCAP file, plus
the same clouds as a ROS 1 bag of PointCloud2 (x y z rgb). occlude (``open_frames``: organized
clouds with colour and poses) against the obvious peer pipeline in the same run: rosbags'
``AnyReader`` deserializing every Image / CameraInfo and numpy back-projecting the depth with K
(no pairing, no poses). Median wall and CPU time of 3 passes, one pinned core, interleaved;
peak traced Python memory of one pass (tracemalloc) against one frame's arrays.

Part 2 — results. A simulated run (paper6, seed 0, 60 frames at 320x240) written as its MCAP
PointCloud2 form, a ROS 1 bag and a rosbag2 .db3 folder of images (depth 16UC1 and 32FC1):
``replay-trajectory`` and ``batch`` on each, the largest differences from the MCAP form.

    python benchmarks/bench_bags.py [--part 1|2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

W, H, N, DT = 640, 480, 40, 33_333_333
K = (525.0, 525.0, 319.5, 239.5)


def _scene(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Depth (mm) of a floor seen from 1 m up, tilted 30 degrees, with two boxes; colour."""
    fx, fy, cx, cy = K
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    y = (v - cy) / fy
    tilt = np.radians(30)
    with np.errstate(divide="ignore"):
        z = np.where(np.sin(tilt) + y * np.cos(tilt) > 0.05, 1.0 / (np.sin(tilt) + y * np.cos(tilt)), 0.0)
    z = np.minimum(z, 6.0)
    z[200:300, 250 + k:350 + k] = 1.5
    z[150:260, 420:500] = 2.2
    rng = np.random.default_rng(k)
    depth = np.where(z > 0, np.rint(z * 1000 + rng.normal(0, 2, z.shape)), 0).astype(np.uint16)
    rgb = np.stack([(u * 0.4) % 256, (v * 0.5) % 256, np.full_like(u, 128 + k)], axis=-1).astype(np.uint8)
    return depth, rgb


def write_recordings(folder: Path) -> dict[str, Path]:
    sys.path.insert(0, str(ROOT / "tests" / "io"))
    import conftest as rec  # the tests' independent writers (rosbags, mcap library)

    def images(m):
        out = [("/tf_static", "tf2_msgs/msg/TFMessage", 0, m.tf(0, "base_link", "cam", (0.0, 0.0, 1.0)))]
        for k in range(N):
            t = 10**9 + k * DT
            depth, rgb = _scene(k)
            out += [("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", t, m.camera_info(t, "cam", W, H, K)),
                    ("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo", t, m.camera_info(t, "cam", W, H, K)),
                    ("/camera/depth/image_raw", "sensor_msgs/msg/Image", t, m.image(t, "cam", depth, "16UC1")),
                    ("/camera/rgb/image_raw", "sensor_msgs/msg/Image", t + 1000, m.image(t, "cam", rgb, "rgb8")),
                    ("/tf", "tf2_msgs/msg/TFMessage", t, m.tf(t, "odom", "base_link", (0.01 * k, 0, 0)))]
        return out

    def clouds(m):
        from occlusion_cli.io.rgbd.backproject import backproject
        from occlusion_cli.io.rgbd.camera import CameraModel

        cam = CameraModel(W, H, *K)
        out = []
        for k in range(N):
            t = 10**9 + k * DT
            depth, rgb = _scene(k)
            z = np.where(depth > 0, depth / 1000.0, np.nan)
            pts = backproject(z, cam)
            packed = (rgb.reshape(-1, 3).astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], dtype=np.uint32)) | 0xFF000000
            blob = np.empty((W * H, 4), dtype=np.float32)
            blob[:, :3] = pts
            blob[:, 3] = packed.view(np.float32)
            msg = m.pointcloud2(t, "cam", pts, height=H)
            pf = m.T["sensor_msgs/msg/PointField"]
            msg.fields = [pf(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "rgb"))]
            msg.point_step, msg.row_step, msg.data = 16, 16 * W, blob.view(np.uint8).reshape(-1)
            out.append(("/camera/depth/points", "sensor_msgs/msg/PointCloud2", t, msg))
        return out

    return {
        "ROS 1 bag, images": rec.write(folder / "img.bag", "rosbag1", images),
        "ROS 1 bag lz4, images": rec.write(folder / "img_lz4.bag", "rosbag1", images, compression="lz4"),
        "rosbag2 db3, images": rec.write(folder / "img_db3", "rosbag2-db3", images),
        "rosbag2 mcap, images": rec.write(folder / "img_mcap", "rosbag2-mcap", images),
        "MCAP zstd, images": rec.write(folder / "img.mcap", "mcap", images),
        "ROS 1 bag, PointCloud2": rec.write(folder / "pc2.bag", "rosbag1", clouds),
    }


def occlude_pass(path: Path) -> int:
    from occlusion_cli.io.frames import open_frames

    n = 0
    with open_frames(path) as source:
        for cloud in source:
            n += int(np.isfinite(cloud.points[:, 2]).sum())
    return n


def baseline_pass(path: Path) -> int:
    """rosbags' AnyReader: deserialize, back-project depth with K (or view PointCloud2 x y z)."""
    from rosbags.highlevel import AnyReader

    n = 0
    k = None
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            if conn.msgtype.endswith("CameraInfo") and conn.topic.startswith("/camera/depth"):
                k = reader.deserialize(raw, conn.msgtype)
                k = getattr(k, "k", getattr(k, "K", None))
            elif conn.topic == "/camera/depth/image_raw" and k is not None:
                msg = reader.deserialize(raw, conn.msgtype)
                z = np.frombuffer(msg.data, dtype="<u2").reshape(msg.height, msg.width) / 1000.0
                v, u = np.mgrid[0:msg.height, 0:msg.width]
                pts = np.stack([(u - k[2]) * z / k[0], (v - k[5]) * z / k[4], z], axis=-1)
                n += int((pts[..., 2] > 0).sum())
            elif conn.msgtype.endswith("PointCloud2"):
                msg = reader.deserialize(raw, conn.msgtype)
                xyz = np.frombuffer(msg.data, dtype=np.float32).reshape(-1, msg.point_step // 4)[:, :3]
                n += int(np.isfinite(xyz[:, 2]).sum())
    return n


def _timed(fn, path: Path) -> tuple[float, float, int]:
    w, c = time.perf_counter(), time.process_time()
    n = fn(path)
    return time.perf_counter() - w, time.process_time() - c, n


def _peak_mb(fn, path: Path) -> float:
    tracemalloc.start()
    try:
        fn(path)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def _size_mb(path: Path) -> float:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir()) / 1e6
    return path.stat().st_size / 1e6


def part1(repeats: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        recordings = write_recordings(Path(tmp))
        occlude_pass(recordings["ROS 1 bag, images"])  # imports outside the timings
        baseline_pass(recordings["ROS 1 bag, images"])
        print(f"{N} frames {W}x{H}; one frame's cloud arrays: {W * H * (12 + 3) / 1e6:.1f} MB (float32 xyz + rgb)")
        head = (f"{'recording':<24} {'MB':>6} {'MB/frame':>8} {'occlude s':>9} {'cpu s':>6} {'rosbags s':>9} "
                f"{'cpu s':>6} {'ratio':>5} {'peak MB occ':>11} {'peak MB rb':>10}")
        print(head)
        print("-" * len(head))
        for name, path in recordings.items():
            occ, base = [], []
            for _ in range(repeats):  # interleaved
                occ.append(_timed(occlude_pass, path))
                base.append(_timed(baseline_pass, path))
            assert occ[0][2] == base[0][2], (name, occ[0][2], base[0][2])
            ow, oc = statistics.median(t[0] for t in occ), statistics.median(t[1] for t in occ)
            bw, bc = statistics.median(t[0] for t in base), statistics.median(t[1] for t in base)
            print(f"{name:<24} {_size_mb(path):>6.1f} {_size_mb(path) / N:>8.2f} {ow:>9.3f} {oc:>6.3f} {bw:>9.3f} "
                  f"{bc:>6.3f} {bw / ow:>5.2f} {_peak_mb(occlude_pass, path):>11.1f} {_peak_mb(baseline_pass, path):>10.1f}")


def _numbers(tree, path=""):
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _numbers(v, f"{path}/{k}")
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield path, float(tree)


def _tables(out: Path, row: dict) -> dict:
    import pyarrow.parquet as pq

    folder = out / "recordings" / Path(row["output_dir"]).name
    return {t: pq.read_table(folder / f"{t}.parquet").to_pydict() for t in ("segments", "objects")}


def _dmax(ref: dict, got: dict, table: str, cols: list[str]) -> float:
    """Largest |difference| of the columns between two tables of the same length (NaN otherwise)."""
    if len(ref[table][cols[0]]) != len(got[table][cols[0]]):
        return float("nan")
    return max(float(np.max(np.abs(np.array(ref[table][c], float) - np.array(got[table][c], float)))) for c in cols)


def part2() -> None:
    import pyarrow.parquet as pq
    from click.testing import CliRunner

    from occlusion_cli.batch import synthetic
    from occlusion_cli.cli.main import cli
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    def run(args):
        result = CliRunner().invoke(cli, ["-q", *args])
        assert result.exit_code == 0, result.output
        return json.loads(result.stdout)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        model = root / "model.npz"
        synthetic.train_synthetic_model(model, seed=0, n_scenes=6)
        print("run: paper6 seed 0, 60 frames 320x240; differences from its MCAP PointCloud2 form (max |diff|)")
        print(f"{'form':<26} {'replay cmd rad/s':>16} {'replay circle m':>15} {'segments':>9} {'seg pos m':>10} "
              f"{'probs':>8} {'objects':>8} {'obj pos m':>10} {'labels differ':>13}")
        for encoding in ("32FC1", "16UC1"):
            folder = root / encoding
            make_dataset(load_recipe(ROOT / "datasets" / "paper6.toml"), 0, folder, steps=60,
                         sensor_overrides={"width": 320, "height": 240}, mcap=True, recordings=("bag", "rosbag2"),
                         depth_encoding=encoding)
            ref_replay = dict(_numbers(run(["replay-trajectory", str(folder / "run.mcap")])))
            out = root / f"batch{encoding}"
            run(["batch", str(folder / "run.mcap"), str(folder / "run.bag"), str(folder / "run"), "--model", str(model),
                 "--out", str(out), "--workers", "1", "--no-progress"])
            rows = {Path(r["input_path"]).name: r for r in pq.read_table(out / "catalog.parquet").to_pylist()}
            ref = _tables(out, rows["run.mcap"])
            for form in ("run.bag", "run"):
                rep = dict(_numbers(run(["replay-trajectory", str(folder / form)])))
                cmd = max(abs(rep[k] - ref_replay[k]) for k in rep if k.startswith("/commands/") and "frames" not in k)
                circ = max(abs(rep[k] - ref_replay[k]) for k in rep if k.startswith("/recorded/") and k.endswith("_m")
                           or "center_xy" in k)
                got = _tables(out, rows[form])
                nseg = (len(ref["segments"]["segment_id"]), len(got["segments"]["segment_id"]))
                nobj = (len(ref["objects"]["label"]), len(got["objects"]["label"]))
                labels = sum(a != b for a, b in zip(ref["objects"]["label"], got["objects"]["label"], strict=False))
                label = "ROS 1 bag" if form == "run.bag" else "rosbag2 db3"
                print(f"{label + ' ' + encoding:<26} {cmd:>16.2e} {circ:>15.2e} {f'{nseg[0]}/{nseg[1]}':>9} "
                      f"{_dmax(ref, got, 'segments', ['position_x_m', 'position_y_m', 'position_z_m']):>10.2e} "
                      f"{_dmax(ref, got, 'segments', ['prob_box', 'prob_cylinder']):>8.1e} {f'{nobj[0]}/{nobj[1]}':>8} "
                      f"{_dmax(ref, got, 'objects', ['position_x_m', 'position_y_m', 'position_z_m']):>10.2e} {labels:>13}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", type=int, choices=(1, 2), default=None)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    if args.part in (None, 1):
        part1(args.repeats)
    if args.part in (None, 2):
        part2()


if __name__ == "__main__":
    main()
