"""Simulated runs (closed loop, paths, files, ground truth) and isolated training views."""

from __future__ import annotations

import csv
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.errors import ConfigError
from occlusion_cli.io.pcd import read_pcd
from occlusion_cli.motion.frames import CameraMount, camera_pose_in_robot, transform_points
from occlusion_cli.motion.law import AimingParams, aiming_point
from occlusion_cli.sim.objects import (
    ObjectInstance,
    ObjectMesh,
    Texture,
    box,
    class_names,
    make_object,
)
from occlusion_cli.sim.run import (
    ViewSampling,
    render_training_views,
    simulate_run,
    start_pose_facing,
    write_run,
    write_training_views,
)
from occlusion_cli.sim.scene import PlacedObject, Scene, place_cluster, yaw_pose
from occlusion_cli.sim.sensor import XtionSensor

SMALL = XtionSensor(width=80, height=60)


def _scene(seed: int, n: int = 4) -> Scene:
    rng = np.random.default_rng(seed)
    objs = [make_object(c, rng, f"{c}_{i}") for i, c in enumerate(class_names()[:n])]
    return Scene(place_cluster(objs, rng, class_names(), spacing_m=0.05), class_names())


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _run(seed: int, steps: int = 4, sensor: XtionSensor = SMALL):
    scene = _scene(seed)
    mount = CameraMount()
    return simulate_run(scene, sensor, start_pose_facing(scene, 1.8, -90, mount), seed=seed, n_steps=steps, mount=mount)


def test_same_seed_same_bytes_different_seed_different(tmp_path):
    write_run(_run(3), tmp_path / "a")
    write_run(_run(3), tmp_path / "b")
    write_run(_run(4), tmp_path / "c")
    ha, hb, hc = _hashes(tmp_path / "a"), _hashes(tmp_path / "b"), _hashes(tmp_path / "c")
    assert ha == hb
    assert len(ha) == 4 + 4  # frames + poses, ground truth, instances, run.json
    assert ha["instances.csv"] != hc["instances.csv"]
    assert ha["frame_000000.pcd"] != hc["frame_000000.pcd"]


def test_logged_commands_are_the_law_on_what_the_users_segmentation_finds(tmp_path):
    """The robot steers by perception: replaying each written frame (float32 points) with the
    mount and segmenting it as `occlude segment` does (default SegmentParams) gives the stored
    cluster field and the logged command: ground truth is not in the loop."""
    from occlusion_cli.segment import segment_cloud

    mount = CameraMount()
    write_run(_run(5, steps=6, sensor=XtionSensor(width=160, height=120)), tmp_path)
    with open(tmp_path / "poses.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6
    assert json.loads((tmp_path / "run.json").read_text())["perception"]["method"] == "segmentation"
    differs = 0
    for row in rows:
        cloud = read_pcd(tmp_path / row["frame"])
        labels = segment_cloud(cloud).labels
        np.testing.assert_array_equal(cloud.fields["cluster"], labels)
        keep = (labels >= 0) & cloud.finite_mask()
        differs += int(np.any(keep != ((cloud.fields["label"] > 0) & cloud.finite_mask())))
        pts = transform_points(camera_pose_in_robot(mount), cloud.points[keep])
        law = aiming_point(pts, AimingParams())
        assert float(row["v_mps"]) == pytest.approx(law.v, abs=1e-12)
        assert float(row["omega_rps"]) == pytest.approx(law.omega, abs=1e-12)
        assert int(row["object_points"]) == keep.sum()
    assert differs > 0  # perception is not the ground truth (clusters drop thin parts, floor noise...)


def test_the_ground_truth_loop_stays_available_for_comparison(tmp_path):
    scene = _scene(5)
    mount = CameraMount()
    res = simulate_run(scene, XtionSensor(width=160, height=120), start_pose_facing(scene, 1.8, -90, mount), seed=5,
                       n_steps=4, mount=mount, perception="truth")
    write_run(res, tmp_path)
    with open(tmp_path / "poses.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        cloud = read_pcd(tmp_path / row["frame"])
        keep = (cloud.fields["label"] > 0) & cloud.finite_mask()
        np.testing.assert_array_equal(cloud.fields["cluster"] >= 0, keep)
        law = aiming_point(transform_points(camera_pose_in_robot(mount), cloud.points[keep]), AimingParams())
        assert float(row["omega_rps"]) == pytest.approx(law.omega, abs=1e-12)
    assert json.loads((tmp_path / "run.json").read_text())["perception"] == {"method": "truth", "segment": None}
    with pytest.raises(ConfigError, match="perception"):
        simulate_run(scene, SMALL, start_pose_facing(scene, 1.8, -90, mount), seed=5, n_steps=1, perception="oracle")


def test_closed_loop_circles_the_cluster():
    scene = _scene(6)
    mount = CameraMount()
    # 160 x 120: at 80 x 60 a far object has fewer points than segmentation's 100-point minimum
    res = simulate_run(scene, XtionSensor(width=160, height=120), start_pose_facing(scene, 1.8, -90, mount), seed=6,
                       n_steps=60, rate_hz=5.0, mount=mount)
    poses = np.array([s.pose for s in res.steps])
    c = scene.center_xy
    angles = np.unwrap(np.arctan2(poses[:, 1] - c[1], poses[:, 0] - c[0]))
    assert angles[-1] - angles[0] > math.radians(120)  # counter-clockwise around the cluster
    assert np.all(np.diff(angles[5:]) > 0)
    # objects stay beyond the Xtion's near limit, so it keeps seeing them
    verts = np.concatenate([o.world_vertices()[:, :2] for o in scene.objects])
    closest = min(np.min(np.hypot(*(verts - p[:2]).T)) for p in poses)
    assert closest > 0.8
    assert all(s.object_points > 0 for s in res.steps)
    # the camera pose of each frame is the mount on the robot pose
    for s in res.steps[:3]:
        cam = s.frame.cloud.world_pose
        assert cam[:2, 3] == pytest.approx(s.pose[:2])
        assert cam[2, 3] == pytest.approx(mount.height_m)


def _wall_object() -> ObjectInstance:
    v, t = box((-0.02, -0.6, 0.0), (0.02, 0.6, 1.0))
    return ObjectInstance("wall", "cereal_box", ObjectMesh(v, t, np.zeros(len(t), np.int32), (Texture((90, 90, 90)),)))


def test_ground_truth_visible_fraction(tmp_path):
    rng = np.random.default_rng(0)
    can = make_object("coffee_can", rng, "can")
    ball = make_object("ball", rng, "ball")
    names = class_names()
    # the can alone in the open; the ball behind a wall, as seen from the camera on the -x side
    scene = Scene([
        PlacedObject(1, 1, can, yaw_pose(0.0, 0.6, 0.0)),
        PlacedObject(2, 5, _wall_object(), yaw_pose(0.0, -0.4, 0.0)),
        PlacedObject(3, 8, ball, yaw_pose(0.4, -0.4, 0.0)),
    ], names)
    path = np.array([[-1.5, 0.1 * k, 0.0] for k in range(3)])  # yaw 0: camera looks to +y... turned below
    mount = CameraMount(yaw_rad=0.0)  # camera along the robot's x axis, toward the objects
    res = simulate_run(scene, XtionSensor(width=160, height=120), path[0], seed=1, mount=mount, path=path)
    write_run(res, tmp_path)
    with open(tmp_path / "ground_truth.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by = {(int(r["frame"]), int(r["instance_id"])): r for r in rows}
    for k in range(3):
        assert float(by[(k, 1)]["visible_fraction"]) == pytest.approx(1.0)
        assert float(by[(k, 3)]["visible_fraction"]) == 0.0  # fully behind the wall
        assert int(by[(k, 3)]["alone_pixels"]) > 50
        assert int(by[(k, 3)]["valid_points"]) == 0
    # the path was followed exactly
    assert np.array([s.pose for s in res.steps]) == pytest.approx(path)
    assert res.steps[0].v_mps == pytest.approx(0.1 * 5.0)  # 0.1 m per step at 5 Hz


def test_training_views_layout_and_floor_removed(tmp_path):
    rng = np.random.default_rng(2)
    objs = [make_object("mug", rng, "mug_000"), make_object("shoe", rng, "shoe_000")]
    sampling = ViewSampling(n_views=4)
    summary = write_training_views(objs, class_names(), XtionSensor(width=160, height=120), sampling, 7, tmp_path)
    files = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.pcd"))
    assert files == [f"{c}/{c}_000/view_{k:03d}.pcd" for c in ("mug", "shoe") for k in range(4)]
    assert summary["views"] == 8
    seg = read_pcd(tmp_path / "mug" / "mug_000" / "view_000.pcd")
    # organized (the sensor's image, for grid normals), NaN wherever the object is not
    assert seg.shape == (120, 160)
    assert np.array_equal(seg.finite_mask(), seg.fields["label"] == 1) and seg.finite_mask().sum() >= 50
    # no floor left: in the world frame every point lies within the mug's own bounding box
    segs = render_training_views(objs[0], class_names(), XtionSensor(width=160, height=120), sampling, 7, 1)
    ext = objs[0].mesh.extent_m
    v = objs[0].mesh.vertices
    for s in segs:
        w = transform_points(s.world_pose, s.points[s.finite_mask()])
        assert np.all(w >= v.min(axis=0) - 0.03) and np.all(w <= v.max(axis=0) + 0.03)
        assert np.ptp(w[:, 2]) > 0.6 * ext[2]


def test_training_views_record_each_views_camera_pose(tmp_path):
    """views.csv names every view file with its camera pose: the stored points, moved by it,
    stand on the floor (world z = 0) inside the object's own bounding box at the origin."""
    from occlusion_cli.io.pcd import viewpoint_to_pose

    rng = np.random.default_rng(5)
    objs = [make_object("coffee_can", rng, "coffee_can_000"), make_object("ball", rng, "ball_000")]
    sampling = ViewSampling(n_views=3, partial_views=1)
    write_training_views(objs, class_names(), XtionSensor(width=160, height=120), sampling, 3, tmp_path)
    with open(tmp_path / "views.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    files = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.pcd"))
    assert sorted(r["view"] for r in rows) == files and len(files) == 12  # 3 views + 3 partial copies each
    lows = {}
    for r in rows:
        obj = objs[[o.name for o in objs].index(r["instance_name"])]
        assert r["view"].startswith(f"{obj.class_name}/{obj.name}/") and r["class_name"] == obj.class_name
        pose = viewpoint_to_pose(tuple(float(r[k]) for k in ("tx", "ty", "tz", "qw", "qx", "qy", "qz")))
        cloud = read_pcd(tmp_path / r["view"])
        w = transform_points(pose, cloud.points[cloud.finite_mask()].astype(np.float64))
        v = obj.mesh.vertices
        assert np.all(w >= v.min(axis=0) - 0.02) and np.all(w <= v.max(axis=0) + 0.02)
        assert 0.25 < pose[2, 3] < 0.75  # the camera at the sampled heights (0.25-0.7 m)
        lows.setdefault(obj.name, []).append(w[:, 2].min())
    # the can's bottom rim is seen from above in its whole views: its lowest points on the floor
    assert min(lows["coffee_can_000"]) < 0.02


def test_run_folder_reads_back_through_the_common_entry_point(tmp_path):
    """The run folder is a real-log folder: io.frames yields its clouds with the camera pose."""
    from occlusion_cli.io.frames import open_frames
    from occlusion_cli.io.transforms import read_poses

    res = _run(8, steps=3)
    write_run(res, tmp_path)
    table = read_poses(tmp_path / "poses.csv")
    assert table.frames == [f"frame_{k:06d}.pcd" for k in range(3)]
    assert table.poses == pytest.approx(np.array([s.pose for s in res.steps]))
    assert table.v == pytest.approx([s.v_mps for s in res.steps])
    clouds = list(open_frames(tmp_path))
    assert len(clouds) == 3
    for cloud, step in zip(clouds, res.steps, strict=True):
        assert cloud.stamp_ns == step.stamp_ns
        assert cloud.world_pose == pytest.approx(step.frame.cloud.world_pose, abs=1e-9)
        assert np.array_equal(cloud.fields["label"], step.frame.cloud.fields["label"])


def test_on_lost_rule_drives_the_run_and_is_recorded(tmp_path):
    """A camera looking away from the cluster sees nothing: under "stop" the robot must stand
    still, and run.json must name the rule the run used (null for a followed path)."""
    import json

    scene = _scene(5, n=2)
    mount = CameraMount()
    away = start_pose_facing(scene, 1.8, -90, mount)
    away[2] += math.pi  # camera now looks away from the cluster
    res = simulate_run(scene, SMALL, away, seed=5, n_steps=3, mount=mount, on_lost="stop")
    assert [s.status for s in res.steps] == ["lost"] * 3
    assert all(s.v_mps == 0.0 and s.omega_rps == 0.0 for s in res.steps)
    assert np.array([s.pose for s in res.steps]) == pytest.approx(np.tile(away, (3, 1)))
    write_run(res, tmp_path / "stop")
    assert json.loads((tmp_path / "stop" / "run.json").read_text())["on_lost"] == "stop"
    path = np.tile(away, (2, 1))
    write_run(simulate_run(scene, SMALL, away, seed=5, mount=mount, path=path), tmp_path / "path")
    meta = json.loads((tmp_path / "path" / "run.json").read_text())
    assert meta["on_lost"] is None and meta["law"] is None
