"""Make docs/img/mcap_topview.png: a top view drawn from a results MCAP written by occlude.

The real Kinect scene ../shared/data/pcl/milk_cartoon_all_small_clorox.pcd is segmented, the
aiming circle and point are computed by the motion law, everything is written with
:class:`~occlusion_cli.io.mcap.writer.ResultMCAPWriter`, and the picture is drawn only from what
the MCAP holds (the ``/occlude/segments`` cloud and the ``/occlude/scene`` SceneUpdate decoded
with the official Foxglove schema), so it shows what Foxglove gets.

    python docs/img/mcap_topview.py
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from occlusion_cli.io.mcap import MCAPReader  # noqa: E402
from occlusion_cli.io.mcap.writer import AimingOverlay, ResultMCAPWriter  # noqa: E402
from occlusion_cli.io.pcd import read_pcd  # noqa: E402
from occlusion_cli.motion.law import aiming_point  # noqa: E402
from occlusion_cli.segment.pipeline import SegmentParams, segment_cloud  # noqa: E402

SCENE = ROOT.parent / "shared" / "data" / "pcl" / "milk_cartoon_all_small_clorox.pcd"


def _raise(problem: Exception) -> None:
    raise problem


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from occlusion_cli.io.mcap import McapContainer

    cloud = read_pcd(SCENE).replace(frame_id="camera_depth_optical_frame", stamp_ns=1_000_000_000)
    seg = segment_cloud(cloud, SegmentParams(min_range_m=0.0, max_range_m=1.5, tolerance_m=0.05,
                                             min_cluster_size=500))
    objects = cloud.points[seg.labels >= 0].astype(np.float64)
    # CORE's defaults except the range (the objects stand 0.5-0.8 m away): 3 clusters.
    # optical frame (x right, y down, z forward) -> robot-like frame (x forward, y left, z up)
    robot = np.stack([objects[:, 2], -objects[:, 0], -objects[:, 1]], axis=1)
    law = aiming_point(robot)
    floor_y = float(np.median(cloud.points[seg.plane_mask][:, 1]))

    def to_optical(xy: np.ndarray) -> tuple[float, float, float]:
        return (-float(xy[1]), floor_y, float(xy[0]))

    overlay = AimingOverlay(center=to_optical(law.centroid), radius_m=law.r,
                            aiming_point=to_optical(law.aim), normal=(0.0, -1.0, 0.0))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "results.mcap"
        with ResultMCAPWriter(path) as writer:
            writer.write_frame(cloud, seg.labels, aiming=overlay)
        clouds = {m.topic: m.cloud for m in MCAPReader(path).messages()}
        with McapContainer(path) as container:
            (update,) = [SceneUpdate.FromString(bytes(m.data)) for m in container.iter_messages(
                lambda channel, schema: channel.topic == "/occlude/scene", None, None, _raise)]

    shown = clouds["/occlude/segments"]
    keep = np.random.default_rng(0).random(len(shown)) < 0.3
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=100)
    ax.scatter(shown.points[keep, 0], shown.points[keep, 2], c=shown.colors[keep] / 255.0, s=0.3,
               linewidths=0)
    for entity in update.entities:
        for cube in entity.cubes:
            x, z = cube.pose.position.x, cube.pose.position.z
            ax.add_patch(plt.Rectangle((x - cube.size.x / 2, z - cube.size.z / 2), cube.size.x,
                                       cube.size.z, fill=False, lw=1.2,
                                       ec=(cube.color.r, cube.color.g, cube.color.b)))
        for text in entity.texts:
            ax.annotate("segment " + text.text, (text.pose.position.x, text.pose.position.z),
                        fontsize=8, ha="center", va="center")
        for line in entity.lines:
            ring = np.array([[p.x, p.z] for p in line.points] + [[line.points[0].x, line.points[0].z]])
            ax.plot(ring[:, 0], ring[:, 1], color=(line.color.r, line.color.g, line.color.b), lw=1.5,
                    label="aiming circle")
        for sphere, name in zip(entity.spheres, ("centroid C", "aiming point A"), strict=False):
            ax.plot(sphere.pose.position.x, sphere.pose.position.z, "o", ms=7,
                    color=(sphere.color.r, sphere.color.g, sphere.color.b), label=name)
    ax.plot(0, 0, "s", color="tab:blue", ms=7, label="camera (R)")
    ax.set_xlabel("x (m, camera right)")
    ax.set_ylabel("z (m, camera forward)")
    ax.set_title("occlude results MCAP, drawn from /occlude/segments + /occlude/scene", fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlim(-1.6, 1.6)
    ax.set_ylim(-0.7, 2.1)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    out = Path(__file__).with_suffix(".png")
    fig.savefig(out)
    print(out, len(update.entities), "entities")


if __name__ == "__main__":
    main()
