"""Dataset layouts: segment folders and labelled scene manifests, built in tmp_path."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import DatasetError
from occlusion_cli.features.covariance import DescriptorConfig, describe
from occlusion_cli.features.normals import NormalParams
from occlusion_cli.io.pcd import write_pcd
from occlusion_cli.learn.dataset import load_dataset, mosd_object_ids

CFG = DescriptorConfig(normals=NormalParams(method="knn", k=8))


def blob(seed: int, centre, n: int = 200, colour=(200, 30, 30)) -> PointCloud:
    rng = np.random.default_rng(seed)
    pts = rng.normal(centre, 0.02, size=(n, 3)).astype(np.float32)
    cols = np.clip(rng.normal(colour, 10, size=(n, 3)), 0, 255).astype(np.uint8)
    return PointCloud(pts, colors=cols)


def test_mosd_labels_map_parts_to_objects():
    labels = np.array([0, 1, 9, 10, 11, 12, 20, 35, 119], dtype=np.uint32)
    assert mosd_object_ids(labels).tolist() == [-1, -1, -1, 1, 1, 1, 2, 3, 11]


def test_segment_folders_give_one_sample_per_file(tmp_path):
    for cls, colour in [("apple", (200, 20, 20)), ("lime", (20, 200, 20))]:
        for inst in range(2):
            for view in range(2):
                write_pcd(tmp_path / cls / f"{cls}_{inst}" / f"view{view}.pcd",
                          blob(inst * 10 + view, [0, 0, 1], colour=colour))
    table = load_dataset(tmp_path, CFG)
    assert len(table) == 8 and table.vectors.shape == (8, 45)
    assert table.class_counts() == {"apple": 4, "lime": 4}
    assert sorted(set(table.groups.tolist())) == ["apple/apple_0", "apple/apple_1", "lime/lime_0", "lime/lime_1"]
    # the sample is the descriptor of the whole file, as describe() computes it directly
    cloud = blob(0, [0, 0, 1], colour=(200, 20, 20))
    _, vec = describe(cloud, np.zeros(len(cloud), int), CFG)
    i = list(table.instances).index("apple/apple_0/view0")
    assert np.allclose(table.vectors[i], vec[0], atol=1e-5)  # float32 file round trip


def test_scene_manifest_with_classes_per_scene_and_per_object(tmp_path):
    a, b, c = blob(1, [0, 0, 1]), blob(2, [0.5, 0, 1]), blob(3, [0, 0.5, 1], n=20)
    pts = np.vstack([a.points, b.points, c.points, [[np.nan] * 3]])
    cols = np.vstack([a.colors, b.colors, c.colors, [[0, 0, 0]]])
    labels = np.r_[np.full(200, 10), np.full(100, 21), np.full(100, 22), np.full(20, 30), 0].astype(np.uint32)
    write_pcd(tmp_path / "scenes" / "s1.pcd", PointCloud(pts, colors=cols, fields={"label": labels}))
    manifest = tmp_path / "data.toml"
    manifest.write_text(
        'object_labels = "mosd"\nmin_points = 50\n'
        '[[scene]]\nfile = "scenes/s1.pcd"\nclass = "thing"\n'
        '[[scene]]\nfile = "scenes/s1.pcd"\nobjects = { "2" = "other" }\n'
    )
    table = load_dataset(manifest, CFG)
    # scene 1: objects 1 and 2 (object 2 = labels 21 + 22 together); object 3 has 20 < 50 points
    assert table.instances.tolist() == ["s1:1", "s1:2", "s1:2"]
    assert table.classes.tolist() == ["thing", "thing", "other"]
    assert table.groups.tolist() == ["s1", "s1", "s1"]
    bad = tmp_path / "bad.toml"
    bad.write_text('[[scene]]\nfile = "scenes/s1.pcd"\nobjects = { "7" = "x" }\n')
    with pytest.raises(DatasetError, match=r"bad.toml: 'scenes/s1.pcd' has no objects \[7\]"):
        load_dataset(bad, CFG)
    bad.write_text('[[scene]]\nfile = "scenes/s1.pcd"\n')
    with pytest.raises(DatasetError, match="exactly one of 'class' or 'objects'"):
        load_dataset(bad, CFG)
    bad.write_text("scene = [\n")
    with pytest.raises(DatasetError, match="not valid TOML"):
        load_dataset(bad, CFG)


def test_bad_folder_layouts_are_dataset_errors(tmp_path):
    with pytest.raises(DatasetError, match="no class folders"):
        load_dataset(tmp_path, CFG)
    write_pcd(tmp_path / "apple" / "loose.pcd", blob(0, [0, 0, 1]))
    with pytest.raises(DatasetError, match="instance folder"):
        load_dataset(tmp_path, CFG)
    with pytest.raises(DatasetError, match="not a dataset"):
        load_dataset(tmp_path / "nothing.txt", CFG)
