"""User meshes by file: the scanned YCB meshes and glTF dishes from ../shared/data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from occlusion_cli.errors import InputError
from occlusion_cli.motion.frames import transform_points
from occlusion_cli.sim.meshes import load_mesh_object
from occlusion_cli.sim.scene import PlacedObject, Scene, yaw_pose
from occlusion_cli.sim.sensor import XtionSensor, look_at

CAN = "meshes/ycb/YcbMasterChefCan/textured_simple_reoriented.obj"
# The YCB master chef can (a coffee can) is 10.2 cm in diameter and 14.0 cm tall
# (Calli et al., "The YCB object and model set", 2015).
CAN_DIAMETER_M = 0.102
CAN_HEIGHT_M = 0.140


@pytest.mark.shared_data
def test_scanned_ycb_coffee_can_renders_with_the_right_dimensions(shared_data):
    can = load_mesh_object(shared_data(CAN), "ycb_can")
    scene = Scene([PlacedObject(1, 1, can, yaw_pose(0.0, 0.0, 0.3))], ["ycb_can"])
    sensor = XtionSensor(dropout=0.0)  # VGA: 1.7 mm pixels at 1 m
    eye = np.array([-1.0, 0.0, 0.45])
    pose = look_at(eye, np.array([0.0, 0.0, 0.07]))
    cloud = sensor.render(scene, pose, np.random.default_rng(0)).cloud
    keep = (cloud.fields["label"] == 1) & cloud.finite_mask()
    assert keep.sum() > 3000
    world = transform_points(cloud.world_pose, cloud.points[keep])
    # height: from the floor to the lid (seen from above the can)
    assert world[:, 2].max() == pytest.approx(CAN_HEIGHT_M, abs=0.004)
    assert world[:, 2].min() < 0.01
    # width across the line of sight: a cylinder of radius R seen from distance D spans
    # 2 R sqrt(1 - (R / D)^2), within 0.1 mm of the diameter here
    assert np.ptp(world[:, 1]) == pytest.approx(CAN_DIAMETER_M, abs=0.006)
    # every point lies on or within the can's cylinder (plus the sensor noise)
    radial = np.hypot(world[:, 0], world[:, 1])
    assert np.quantile(radial, 0.99) < CAN_DIAMETER_M / 2 + 0.006


@pytest.mark.shared_data
def test_gltf_is_turned_z_up(shared_data):
    path = shared_data("meshes/dishes/evo_bowl.gltf")
    # the glTF file itself states its vertex bounds (y is up in glTF)
    gltf = json.loads(path.read_text())
    acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    size = np.array(acc["max"]) - np.array(acc["min"])
    bowl = load_mesh_object(path, "bowl")
    ext = bowl.mesh.extent_m
    assert ext[2] == pytest.approx(size[1], abs=1e-5)  # file's y -> our z
    assert sorted(ext[:2]) == pytest.approx(sorted([size[0], size[2]]), abs=1e-5)
    assert bowl.mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)


@pytest.mark.shared_data
def test_texture_colours_come_from_the_file(shared_data):
    banana = load_mesh_object(shared_data("meshes/ycb/YcbBanana/textured_simple_reoriented.obj"), "banana")
    mean = banana.mesh.face_colors.astype(float).mean(axis=0)
    assert mean[0] > 120 and mean[1] > 100 and mean[2] < 60  # yellow


@pytest.mark.shared_data
def test_scale_converts_units(shared_data):
    mm = load_mesh_object(shared_data(CAN), "can", scale=1000.0)
    assert mm.mesh.extent_m[2] == pytest.approx(1000 * CAN_HEIGHT_M, rel=0.01)


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_mesh_object(tmp_path / "missing.obj", "x")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="suffix"):
        load_mesh_object(tmp_path / "notes.txt", "x")
    (tmp_path / "empty.obj").write_text("# nothing here\n")
    with pytest.raises(InputError, match="no triangles"):
        load_mesh_object(tmp_path / "empty.obj", "x")


def test_a_written_obj_round_trips(tmp_path):
    # a 0.2 x 0.1 x 0.05 m box written by hand, 1 m above the origin
    v = np.array([[x, y, z] for x in (0, 0.2) for y in (0, 0.1) for z in (1.0, 1.05)])
    faces = [(1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2),
             (3, 4, 8), (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4)]
    text = "".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join(f"f {a} {b} {c}\n" for a, b, c in faces)
    (tmp_path / "box.obj").write_text(text)
    obj = load_mesh_object(tmp_path / "box.obj", "box", color=(10, 20, 30))
    assert obj.mesh.extent_m == pytest.approx([0.2, 0.1, 0.05])
    assert obj.mesh.vertices.min(axis=0) == pytest.approx([-0.1, -0.05, 0.0])
    assert obj.mesh.face_colors is None and obj.mesh.textures[0].base == (10, 20, 30)
