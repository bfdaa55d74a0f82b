"""Fixtures for the batch tests: a trained box-vs-cylinder model and synthetic recordings
(folders of PCD frames of boxes and cylinders on a floor, with known ground truth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.batch import synthetic


@pytest.fixture(scope="session")
def synthetic_model(tmp_path_factory) -> Path:
    """A model file trained with the learn API on ground-truth segments of random scenes."""
    path = tmp_path_factory.mktemp("model") / "boxes_cylinders.npz"
    classes = synthetic.train_synthetic_model(path, seed=0, n_scenes=6)
    assert classes == ["box", "cylinder"]
    return path


@pytest.fixture
def make_recordings(tmp_path):
    """``make_recordings(n, frames=3, seed=0)`` -> (list of folders, list of scenes)."""

    def make(n: int, frames: int = 3, seed: int = 0, root: Path | None = None):
        rng = np.random.default_rng(seed)
        root = root or tmp_path / "runs"
        folders, scenes = [], []
        for i in range(n):
            scene = synthetic.random_scene(rng, n_objects=3)
            folders.append(synthetic.write_pcd_recording(root / f"run{i}", scene, frames, seed=seed * 100 + i))
            scenes.append(scene)
        return folders, scenes

    return make
