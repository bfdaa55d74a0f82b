"""Augmented copies of labelled segments: what each kind keeps, by hand."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.features.covariance import DescriptorConfig, describe
from occlusion_cli.io.pcd import write_pcd
from occlusion_cli.learn.augment import AugmentParams, augmented_table, copy_masks, depth_sigma_m


def test_partial_copies_keep_the_top_or_one_side():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-0.1, 0.1, 1000), rng.uniform(-0.1, 0.1, 1000), np.full(1000, 1.0)]
    masks = copy_masks(pts, AugmentParams(partial_views=3, subsampled_views=1), rng)
    kinds = [k for k, _ in masks]
    assert kinds == ["partial", "partial", "partial", "subsampled"]
    top = masks[0][1]
    assert 0.4 <= top.mean() <= 0.85
    assert pts[top, 1].max() <= pts[~top, 1].min()  # camera y points down: the top is kept
    side = masks[1][1]
    assert pts[side, 0].max() <= pts[~side, 0].min() or pts[side, 0].min() >= pts[~side, 0].max()
    assert 0.2 <= masks[3][1].mean() <= 0.6
    assert depth_sigma_m(np.array([0.4]))[0] == pytest.approx(0.0012)


def test_augmented_table_copies_describe_the_kept_points(tmp_path):
    rng = np.random.default_rng(1)
    pts = np.r_[rng.normal([0, 0, 1], 0.03, (400, 3)), rng.normal([0.3, 0, 1], 0.03, (400, 3))]
    cols = rng.integers(0, 256, (800, 3)).astype(np.uint8)
    labels = np.r_[np.full(400, 10), np.full(400, 20)].astype(np.uint32)
    write_pcd(tmp_path / "s.pcd", PointCloud(pts, colors=cols, fields={"label": labels}))
    (tmp_path / "m.toml").write_text('[[scene]]\nfile = "s.pcd"\nclass = "x"\nphysical = { "1" = "a", "2" = "b" }\n')
    config = DescriptorConfig(features="xyz,rgb")
    table = augmented_table(tmp_path / "m.toml", config, AugmentParams(partial_views=2, noise_views=1))
    assert table.instances.tolist() == ["s:1~0", "s:1~1", "s:1~2", "s:2~0", "s:2~1", "s:2~2"]
    assert table.physical.tolist() == ["a"] * 3 + ["b"] * 3 and set(table.classes) == {"x"}
    # the first copy of object 1 is the top part: find the y cut that reproduces its descriptor
    ys = np.sort(pts[:400, 1])
    found = False
    for cut in ys[100:360]:
        keep = np.where((labels == 10) & (pts[:, 1] <= cut), 0, -1)
        _, vec = describe(PointCloud(pts, colors=cols), keep, config)
        if np.allclose(vec[0], table.vectors[0], atol=1e-9):
            found = True
            break
    assert found
    # depth noise moves points: its copy differs from the original object
    _, original = describe(PointCloud(pts, colors=cols), np.where(labels == 10, 0, -1), config)
    assert not np.allclose(table.vectors[2], original[0])
