"""The descriptor cache: reuse, invalidation by content and settings, damaged entries."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.features import covariance
from occlusion_cli.features.covariance import DescriptorConfig
from occlusion_cli.features.normals import NormalParams
from occlusion_cli.io.pcd import write_pcd
from occlusion_cli.learn.cache import DescriptorCache, default_cache_dir
from occlusion_cli.learn.dataset import load_dataset

NORMALS = NormalParams(method="knn", k=8)


def scene(path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.r_[rng.normal([0, 0, 1], 0.02, (150, 3)), rng.normal([0.3, 0, 1], 0.03, (150, 3))]
    cols = rng.integers(0, 256, (300, 3)).astype(np.uint8)
    labels = np.r_[np.full(150, 10), np.full(150, 20)].astype(np.uint32)
    write_pcd(path, PointCloud(pts.astype(np.float32), colors=cols, fields={"label": labels}))


@pytest.fixture
def manifest(tmp_path):
    scene(tmp_path / "a.pcd", 0)
    scene(tmp_path / "b.pcd", 1)
    path = tmp_path / "m.toml"
    path.write_text('[[scene]]\nfile = "a.pcd"\nclass = "x"\n[[scene]]\nfile = "b.pcd"\nclass = "y"\n')
    return path


@pytest.fixture
def normal_calls(monkeypatch):
    """Counts normal estimations (the expensive part the cache exists to avoid)."""
    calls = []
    original = covariance.cloud_normals_at

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(covariance, "cloud_normals_at", counting)
    return calls


def test_second_load_reuses_moments_for_any_descriptor_setting(manifest, tmp_path, normal_calls):
    cache = DescriptorCache(tmp_path / "cache")
    paper = DescriptorConfig(normals=NORMALS)
    first = load_dataset(manifest, paper, cache)
    assert len(normal_calls) == 2 and (cache.hits, cache.misses) == (0, 2)
    again = load_dataset(manifest, paper, cache)
    assert np.array_equal(first.vectors, again.vectors)
    # another feature subset, normalisation, regulariser or block layout: same normals, no new work
    for other in (DescriptorConfig(features="xyz,normals", normalisation="core", normals=NORMALS),
                  DescriptorConfig(features="normals+xyz,normals", regulariser="additive", normals=NORMALS)):
        cached = load_dataset(manifest, other, cache)
        assert np.allclose(cached.vectors, load_dataset(manifest, other).vectors, rtol=0, atol=1e-12)
    assert len(normal_calls) == 2 + 2 * 2  # only the uncached reference loads (2 files each) did
    # other normal settings are other entries
    load_dataset(manifest, DescriptorConfig(normals=NormalParams(method="knn", k=12)), cache)
    assert len(normal_calls) == 8 and cache.misses == 4


def test_an_edited_file_or_a_damaged_entry_is_described_again(manifest, tmp_path, normal_calls):
    cache = DescriptorCache(tmp_path / "cache")
    config = DescriptorConfig(normals=NORMALS)
    before = load_dataset(manifest, config, cache)
    scene(tmp_path / "b.pcd", 5)  # new content under the same name
    after = load_dataset(manifest, config, cache)
    assert cache.misses == 3 and not np.allclose(before.vectors[2:], after.vectors[2:])
    assert np.array_equal(before.vectors[:2], after.vectors[:2])
    for entry in (tmp_path / "cache").rglob("*.npz"):
        entry.write_bytes(b"garbage")
    again = load_dataset(manifest, config, cache)
    assert np.array_equal(again.vectors, after.vectors) and cache.misses == 5


def test_default_location_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("OCCLUDE_CACHE_DIR", str(tmp_path / "here"))
    assert default_cache_dir() == tmp_path / "here"
    monkeypatch.delenv("OCCLUDE_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "occlude"


def test_train_then_evaluate_estimates_normals_once(tmp_path, normal_calls):
    """The commands share the cache: evaluate reuses what train described."""
    import json

    from click.testing import CliRunner

    from occlusion_cli.cli.main import cli

    text = ""
    for i, cls in enumerate(["x", "x", "y", "y"]):
        scene(tmp_path / f"s{i}.pcd", i)
        text += f'[[scene]]\nfile = "s{i}.pcd"\nclass = "{cls}"\n'
    manifest = tmp_path / "four.toml"
    manifest.write_text(text)

    flags = ["--normal-method", "knn", "--normal-k", "8", "--C", "1", "--gamma", "0.1"]
    model = tmp_path / "m.npz"
    r = CliRunner().invoke(cli, ["train", str(manifest), "--model", str(model), *flags])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["cache"]["misses"] == 4
    r = CliRunner().invoke(cli, ["evaluate", str(model), str(manifest), "--out", str(tmp_path / "e")])
    assert r.exit_code == 0, r.output
    assert {k: v for k, v in json.loads(r.stdout)["cache"].items() if k != "dir"} == {"hits": 4, "misses": 0}
    assert len(normal_calls) == 4
    r = CliRunner().invoke(cli, ["evaluate", str(model), str(manifest), "--out", str(tmp_path / "f"), "--no-cache"])
    assert r.exit_code == 0 and len(normal_calls) == 8 and "cache" not in json.loads(r.stdout)
