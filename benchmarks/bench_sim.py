"""Rendering speed of the simulated Xtion: frames per second at 640 x 480 and 320 x 240.

Scene: the paper6 cluster (six procedural objects on the floor, seed 0) seen from the robot's
camera on the circle. For each resolution, medians of N frames (each frame a new pose on the
circle and new noise) of:

- ``raycast``: open3d ``RaycastingScene.cast_rays`` alone on the same rays (the floor of what
  any ray-cast simulator pays; the baseline measured in the same run);
- ``render``: the full sensor model (ray cast, noise, quantisation, colour, labels) without the
  per-object visibility ratios;
- ``render+vis``: the same plus the visible-fraction ground truth (each object re-cast alone
  inside its image box), what ``occlude simulate`` does per frame;
- ``write``: writing the frame as binary_compressed PCD.

    python benchmarks/bench_sim.py [--frames 15]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from occlusion_cli.cli.output import format_table
from occlusion_cli.io.pcd import write_pcd
from occlusion_cli.motion.frames import CameraMount, camera_pose_in_world
from occlusion_cli.sim.objects import class_names, make_object
from occlusion_cli.sim.run import frame_rng, start_pose_facing
from occlusion_cli.sim.scene import Scene, place_cluster
from occlusion_cli.sim.sensor import XtionSensor

CLASSES = ["coffee_can", "paper_towel_roll", "shoe", "space_shuttle", "mug", "bottle"]


def paper6_scene() -> Scene:
    rng = np.random.default_rng(0)
    objs = [make_object(c, rng, f"{c}_000") for c in CLASSES]
    return Scene(place_cluster(objs, rng, class_names(), spacing_m=0.10, touch_fraction=0.15), class_names())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=15)
    args = ap.parse_args()
    scene = paper6_scene()
    mount = CameraMount()
    scene.raycaster()  # build the ray-casting structure once, outside the timings
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for width, height in ((640, 480), (320, 240)):
            sensor = XtionSensor(width=width, height=height)
            times: dict[str, list[float]] = {"raycast": [], "render": [], "render+vis": [], "write": []}
            points = []
            for k in range(args.frames + 1):  # frame 0 warms caches and is dropped
                pose = start_pose_facing(scene, 1.5, -90 + 360 * k / args.frames, mount)
                cam = camera_pose_in_world(pose, mount)
                rays = sensor._rays(cam, sensor._directions()[0])
                t0 = time.perf_counter()
                scene.raycaster().cast(rays)
                t1 = time.perf_counter()
                sensor.render(scene, cam, frame_rng(0, k), visibility=False)
                t2 = time.perf_counter()
                frame = sensor.render(scene, cam, frame_rng(0, k), visibility=True)
                t3 = time.perf_counter()
                write_pcd(Path(tmp) / f"f{k}.pcd", frame.cloud)
                t4 = time.perf_counter()
                if k:
                    times["raycast"].append(t1 - t0)
                    times["render"].append(t2 - t1)
                    times["render+vis"].append(t3 - t2)
                    times["write"].append(t4 - t3)
                    points.append(int(frame.cloud.finite_mask().sum()))
            base = statistics.median(times["raycast"])
            for name, ts in times.items():
                med = statistics.median(ts)
                rows.append([f"{width}x{height}", name, med * 1000, 1.0 / med, med / base])
            rows.append([f"{width}x{height}", "valid points", float(statistics.median(points)), "", ""])
    print(f"simulated Xtion, paper6 scene, median of {args.frames} frames")
    print(format_table(["resolution", "stage", "ms/frame", "frames/s", "x raycast"], rows))


if __name__ == "__main__":
    main()
