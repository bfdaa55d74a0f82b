"""The fitted classifier without scikit-learn (occlusion_cli.learn.svm): the kernel's distances
against scipy's cdist, a loaded model against the estimator that was trained, and a process
that loads a model and classifies a frame, which must not import scikit-learn or scipy."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from sklearn.exceptions import NotFittedError

from occlusion_cli.features.covariance import DescriptorConfig
from occlusion_cli.learn.estimator import LogEuclideanSVC
from occlusion_cli.learn.modelfile import load_model, save_model, training_set_sha256
from occlusion_cli.learn.svm import LogEuclideanSVM, squared_distances

DATASETS = Path(__file__).resolve().parents[2] / "datasets"


def test_squared_distances_are_scipys_cdist_bit_for_bit(kernel_path):
    """The SVM's kernel used cdist(X, Y, "sqeuclidean"); the compiled loop and the numpy
    fallback sum the same terms in the same order, so every decision value keeps its bits."""
    rng = np.random.default_rng(3)
    for n, m, d in [(0, 5, 45), (4, 0, 45), (1, 1, 1), (7, 300, 45), (33, 57, 90), (5, 9, 3)]:
        scale = rng.choice([1e-3, 1.0, 1e3], size=d)
        X = rng.normal(size=(n, d)) * scale
        Y = rng.normal(size=(m, d)) * scale
        got = squared_distances(X, Y)
        assert got.shape == (n, m) and got.dtype == np.float64
        np.testing.assert_array_equal(got, cdist(X, Y, "sqeuclidean"))
    # rows as libsvm's support vectors come: a strided, float32 or list input is converted
    X = rng.normal(size=(6, 90))[:, ::2]
    Y = rng.normal(size=(11, 45)).astype(np.float32)
    np.testing.assert_array_equal(squared_distances(X, Y), cdist(X, Y.astype(np.float64), "sqeuclidean"))


def _trained(tmp_path, probability=True):
    rng = np.random.default_rng(0)
    X = np.r_[rng.normal(0, 1, (25, 21)), rng.normal(0.8, 1, (25, 21)), rng.normal(-0.8, 1, (25, 21))]
    y = np.repeat(["box", "can", "cup"], 25)
    model = LogEuclideanSVC(C=2.0, gamma=0.03, probability=probability, probability_cv=3).fit(X, y)
    path = tmp_path / "model.npz"
    config = DescriptorConfig(features="xyz,normals")
    save_model(path, model, config, training_set_sha256(X, y))
    return model, load_model(path, expect_descriptor=config).estimator, X


def test_a_loaded_model_is_the_numpy_classifier_and_predicts_as_the_trained_one(tmp_path):
    trained, loaded, X = _trained(tmp_path)
    assert type(loaded) is LogEuclideanSVM and not hasattr(loaded, "fit")
    noisy = X + np.random.default_rng(1).normal(0, 0.4, X.shape)
    np.testing.assert_array_equal(loaded.decision_ovo(noisy), trained.decision_ovo(noisy))
    np.testing.assert_array_equal(loaded.predict(noisy), trained.predict(noisy))
    np.testing.assert_array_equal(loaded.predict_proba(noisy), trained.predict_proba(noisy))
    np.testing.assert_array_equal(loaded.decision_function(noisy), trained.decision_function(noisy))
    assert (loaded.C, loaded.gamma_, loaded.probability_cv) == (2.0, 0.03, 3)


def test_a_loaded_model_refuses_bad_input_as_the_trained_one_does(tmp_path):
    """Input that is not a clean float64 array goes through scikit-learn's checks in both
    classes: the same conversions, the same errors (the class name in the width message)."""
    trained, loaded, X = _trained(tmp_path)
    np.testing.assert_array_equal(loaded.predict(X.astype(np.float32)), trained.predict(X.astype(np.float32)))
    np.testing.assert_array_equal(loaded.predict(X.tolist()), trained.predict(X))
    nan = X.copy()
    nan[3, 4] = np.nan
    for bad, message in ((nan, "NaN"), (X[:, :-1], "X has 20 features, but .* is expecting 21 features"),
                         (X[:0], "0 sample"), (X[0], "2D array")):
        for model in (trained, loaded):
            with pytest.raises(ValueError, match=message):
                model.predict(bad)
    _, without_probabilities, _ = _trained(tmp_path, probability=False)
    with pytest.raises(NotFittedError, match="probability=False"):
        without_probabilities.predict_proba(X)
    with pytest.raises(NotFittedError, match="not fitted yet"):
        LogEuclideanSVM(C=1.0).predict(X)



def test_a_loaded_model_clones_into_an_estimator_that_refits_to_the_trained_model(tmp_path):
    """scikit-learn's clone of a loaded model is an unfitted LogEuclideanSVC with the trained
    one's parameters (gamma as the number it resolved to); fitted again on the same vectors it
    predicts as the model that was saved, and get_params agrees with scikit-learn's."""
    from sklearn.base import clone

    trained, loaded, X = _trained(tmp_path)
    assert loaded.get_params() == trained.get_params()  # gamma was given as a number
    fresh = clone(loaded)
    assert type(fresh) is LogEuclideanSVC and not hasattr(fresh, "support_vectors_")
    assert fresh.get_params() == loaded.get_params()
    y = np.repeat(["box", "can", "cup"], 25)
    refitted = fresh.fit(X, y)
    noisy = X + np.random.default_rng(2).normal(0, 0.4, X.shape)
    np.testing.assert_array_equal(refitted.predict(noisy), loaded.predict(noisy))
    np.testing.assert_allclose(refitted.predict_proba(noisy), loaded.predict_proba(noisy), rtol=0, atol=1e-12)
    # the estimator itself still clones as every scikit-learn estimator (its own class, unfitted)
    assert type(clone(trained)) is LogEuclideanSVC and clone(trained).get_params() == trained.get_params()

def test_a_process_that_loads_a_model_and_classifies_imports_neither_scikit_learn_nor_scipy(tmp_path):
    """scikit-learn (with scipy.stats) and scipy's sparse graphs and k-d tree cost about 1.5 s
    of start-up in every `occlude classify` and batch worker; the fitted model and the default
    path on an organized frame need none of them. The frame is the simulator's (paper6, seed 0);
    the model is fitted on random vectors of the default descriptor's length, since only the
    path through the code matters here, not the classes."""
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    make_dataset(load_recipe(DATASETS / "paper6.toml"), 0, tmp_path / "sim", steps=1)
    frame = sorted((tmp_path / "sim").glob("frame_*.pcd"))[0]
    config = DescriptorConfig()
    rng = np.random.default_rng(0)
    X = np.r_[rng.normal(0, 1, (20, config.vector_length)), rng.normal(1, 1, (20, config.vector_length))]
    y = np.repeat(["box", "cylinder"], 20)
    model = LogEuclideanSVC(probability=True, probability_cv=3, block_sizes=config.block_lengths).fit(X, y)
    save_model(tmp_path / "model.npz", model, config, training_set_sha256(X, y))
    script = (
        "import json, sys\n"
        "from occlusion_cli.cli.main import cli\n"
        "try:\n"
        "    cli(sys.argv[1:], standalone_mode=False)\n"
        "finally:\n"
        "    heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('sklearn', 'scipy', 'open3d'))\n"
        "    print(json.dumps(heavy), file=sys.stderr)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", script, "classify", str(tmp_path / "model.npz"), str(frame),
         "--out", str(tmp_path / "out"), "--min-range", "0"],
        capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stderr.strip().splitlines()[-1]) == []
    assert list((tmp_path / "out").glob("*.classified.pcd"))  # the frame went all the way through
