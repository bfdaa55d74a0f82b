"""`occlude classify RUN --fuse`: objects tracked across a recording's frames, their classes
fused, and the results MCAP showing each track and the aiming circle. The recording is a
simulated walk past a scene built by hand, so where every object stands is known."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from occlusion_cli.cli.main import cli
from occlusion_cli.motion.frames import CameraMount
from occlusion_cli.sim.objects import class_names, make_object
from occlusion_cli.sim.run import simulate_run, write_run
from occlusion_cli.sim.scene import PlacedObject, Scene, yaw_pose
from occlusion_cli.sim.sensor import XtionSensor


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """Three objects apart, seen from a camera sliding along x (5 frames, world poses)."""
    names = class_names()
    rng = np.random.default_rng(5)
    objects = [(1, "coffee_can", (-0.35, 0.0)), (2, "bottle", (0.05, 0.1)), (3, "cereal_box", (0.45, -0.05))]
    scene = Scene([PlacedObject(i, names.index(c) + 1, make_object(c, rng, f"{c}_{i}"), yaw_pose(x, y, 0.3 * i))
                   for i, c, (x, y) in objects], names)
    path = np.array([[-0.2 + 0.1 * k, -1.3, math.pi / 2] for k in range(5)])  # near: the bottle keeps > 100 points
    root = tmp_path_factory.mktemp("walk")
    write_run(simulate_run(scene, XtionSensor(width=160, height=120), path[0], seed=4, mount=CameraMount(yaw_rad=0.0),
                           path=path), root / "run")
    from occlusion_cli.batch.synthetic import train_synthetic_model

    train_synthetic_model(root / "model.npz", seed=0, n_scenes=4)  # box / cylinder: any model will do
    return root / "run", root / "model.npz", objects


def test_fuse_tracks_each_object_across_the_frames_and_the_mcap_shows_the_tracks(walk, tmp_path):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    run, model, objects = walk
    mcap = tmp_path / "fused.mcap"
    result = CliRunner().invoke(cli, ["classify", str(model), str(run), "--fuse", "--mcap", str(mcap)])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    (recording,) = out["recordings"]
    assert recording["frames"] == 5
    tracks = [o for o in recording["objects"] if o["status"] != "tentative"]
    assert len(tracks) == 3
    for _, _, (x, y) in objects:  # one track stands on each object (its footprint centre)
        nearest = min(tracks, key=lambda o: math.hypot(o["position_m"][0] - x, o["position_m"][1] - y))
        assert math.hypot(nearest["position_m"][0] - x, nearest["position_m"][1] - y) < 0.08
        assert nearest["frames"] == 5 and nearest["views"] == 5 and nearest["class"] in ("box", "cylinder")
        assert nearest["angle_swept_deg"] > 3  # the camera moved 0.4 m past it
    # every frame's segments point at those tracks, each track once per frame
    ids = {o["track_id"] for o in tracks}
    for frame in out["frames"]:
        seen = [s["track"] for s in frame["segments"] if "track" in s]
        assert set(seen) <= ids and len(seen) == len(set(seen))
    # the MCAP: per frame one entity per track and the aiming circle of the law
    with open(mcap, "rb") as fh:
        updates = [SceneUpdate.FromString(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/occlude/scene"])]
    assert len(updates) == 5
    for update in updates[1:]:
        names = {e.id for e in update.entities}
        assert {f"track/{i}" for i in ids} <= names and "aiming" in names
        labels = {e.id: {kv.key: kv.value for kv in e.metadata} for e in update.entities}
        assert all(labels[f"track/{i}"]["class"] in ("box", "cylinder") for i in ids)
    # the aiming circle is centred on the centroid of the object points the frame shows (the
    # law's C): checked against the ground-truth labels of the last frame, in the world
    from occlusion_cli.io.frames import iter_frames

    with open(run / "poses.csv", newline="") as handle:
        last = list(csv.DictReader(handle))[-1]
    cloud = next(iter_frames(run / last["frame"]))
    keep = (cloud.field("label") > 0) & cloud.finite_mask()
    world_pts = cloud.points[keep].astype(float) @ cloud.world_pose[:3, :3].T + cloud.world_pose[:3, 3]
    aim = next(e for e in updates[-1].entities if e.id == "aiming")
    centre = next(s for s in aim.spheres if s.size.x < 0.06).pose.position
    world = cloud.world_pose[:3, :3] @ np.array([centre.x, centre.y, centre.z]) + cloud.world_pose[:3, 3]
    assert np.hypot(*(world[:2] - world_pts[:, :2].mean(axis=0))) < 0.02 and abs(world[2]) < 1e-6  # on the ground


def test_fuse_cannot_resume(walk, tmp_path):
    run, model, _ = walk
    result = CliRunner().invoke(cli, ["classify", str(model), str(run), "--fuse", "--resume", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--resume" in result.output


def test_fuse_refuses_frames_with_and_without_poses_before_writing_anything(walk, tmp_path):
    """A poses.csv without the row of one frame would mix frames with and without world poses:
    the whole command fails before its first frame, naming the table and the frame, and leaves
    no per-frame output or MCAP behind (the tracker would only find out at that frame)."""
    import shutil

    run, model, _ = walk
    damaged = tmp_path / "run"
    shutil.copytree(run, damaged)
    lines = (damaged / "poses.csv").read_text().splitlines()
    dropped = next(line for line in lines[1:] if "frame_000003" in line)
    (damaged / "poses.csv").write_text("\n".join(line for line in lines if line != dropped) + "\n")
    out, mcap = tmp_path / "out", tmp_path / "results.mcap"
    result = CliRunner().invoke(cli, ["classify", str(model), str(damaged), "--fuse", "--out", str(out),
                                      "--mcap", str(mcap)])
    assert result.exit_code == 1, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and str(damaged / "poses.csv") in errors[0] and "frame_000003" in errors[0], result.stderr
    assert not mcap.exists() and (not out.exists() or not any(out.iterdir()))
    # without --fuse the frames are classified one by one, poses or not
    assert CliRunner().invoke(cli, ["classify", str(model), str(damaged), "--out", str(out)]).exit_code == 0
