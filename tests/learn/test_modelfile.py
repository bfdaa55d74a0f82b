"""Model files: exact round trip in a new process, no pickle, typed errors for bad files."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from occlusion_cli.errors import ModelFileError
from occlusion_cli.features.covariance import DescriptorConfig
from occlusion_cli.features.normals import NormalParams
from occlusion_cli.learn.estimator import LogEuclideanSVC
from occlusion_cli.learn.modelfile import load_model, save_model, training_set_sha256

CONFIG = DescriptorConfig(features="xyz,normals", normalisation="core", normals=NormalParams(radius_m=0.02))


def trained(tmp_path):
    rng = np.random.default_rng(0)
    X = np.r_[rng.normal(0, 1, (30, 21)), rng.normal(0.7, 1, (30, 21)), rng.normal(-0.7, 1, (30, 21))]
    y = np.repeat(["box", "can", "cup"], 30)
    model = LogEuclideanSVC(C=3.0, gamma=0.02, class_weight={"cup": 2.0}).fit(X, y)
    path = tmp_path / "model.npz"
    save_model(path, model, CONFIG, training_set_sha256(X, y), class_counts={"box": 30, "can": 30, "cup": 30})
    return model, path, X


def test_saved_model_predicts_identically_in_a_new_process(tmp_path):
    model, path, X = trained(tmp_path)
    X_test = X + np.random.default_rng(1).normal(0, 0.3, X.shape)
    np.save(tmp_path / "x.npy", X_test)
    script = (
        "import sys, json, numpy as np\n"
        "from occlusion_cli.learn.modelfile import load_model\n"
        "m = load_model(sys.argv[1])\n"
        "X = np.load(sys.argv[2], allow_pickle=False)\n"
        "np.save(sys.argv[3], m.estimator.predict_proba(X))\n"
        "print(json.dumps(m.estimator.predict(X).tolist()))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script, str(path), str(tmp_path / "x.npy"), str(tmp_path / "p.npy")],
        capture_output=True, text=True, check=True,
    )
    assert json.loads(out.stdout) == model.predict(X_test).tolist()
    assert np.array_equal(np.load(tmp_path / "p.npy"), model.predict_proba(X_test))


def test_manifest_carries_what_the_format_promises(tmp_path):
    model, path, X = trained(tmp_path)
    loaded = load_model(path, expect_descriptor=CONFIG)
    assert loaded.descriptor == CONFIG
    assert loaded.classes == ["box", "can", "cup"]
    assert loaded.training_set["sha256"] == training_set_sha256(X, model.classes_[np.repeat([0, 1, 2], 30)])
    assert loaded.training_set["class_counts"] == {"box": 30, "can": 30, "cup": 30}
    assert {"numpy", "scikit-learn", "occlude"} <= set(loaded.versions)
    assert loaded.estimator.class_weight == {"cup": 2.0}
    with zipfile.ZipFile(path) as zf:  # only .npy members: nothing that pickle would read
        assert sorted(zf.namelist()) == sorted(
            f"{k}.npy" for k in ["manifest", "support_vectors", "n_support", "dual_coef", "intercept", "prob_a", "prob_b"]
        )


def test_loading_never_unpickles(tmp_path, monkeypatch):
    _, path, _ = trained(tmp_path)
    calls = []
    original = np.load

    def spy(*args, **kwargs):
        calls.append(kwargs.get("allow_pickle"))
        return original(*args, **kwargs)

    import pickle

    def no_pickle(*args, **kwargs):
        raise AssertionError("load_model unpickled something")

    monkeypatch.setattr(np, "load", spy)
    monkeypatch.setattr(pickle, "load", no_pickle)
    monkeypatch.setattr(pickle, "loads", no_pickle)
    load_model(path)
    assert True not in calls  # numpy never asked to unpickle (the loader parses .npy itself)
    # an archive holding an object array (which would need pickle) is refused cleanly
    bad = tmp_path / "pickled.npz"
    buf = io.BytesIO()
    original_arrays = dict(original(path, allow_pickle=False))
    original_arrays["support_vectors"] = np.array([object()], dtype=object)
    np.savez(buf, **original_arrays)
    bad.write_bytes(buf.getvalue())
    with pytest.raises(ModelFileError, match="pickled.npz"):
        load_model(bad)


def rewrite_manifest(path, out, change):
    arrays = dict(np.load(path, allow_pickle=False))
    manifest = json.loads(arrays["manifest"].tobytes().decode("utf-8"))
    change(manifest)
    arrays["manifest"] = np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8)
    np.savez(out, **arrays)
    return out


def test_other_version_mismatched_config_and_garbage_are_model_file_errors(tmp_path):
    _, path, _ = trained(tmp_path)
    v3 = rewrite_manifest(path, tmp_path / "v3.npz", lambda m: m.update(format_version=3))
    with pytest.raises(ModelFileError, match="format version 3; this occlude reads versions 1, 2"):
        load_model(v3)
    with pytest.raises(ModelFileError, match="normalisation: file 'core', requested 'raw'"):
        load_model(path, expect_descriptor=DescriptorConfig(features="xyz,normals", normalisation="raw",
                                                            normals=NormalParams(radius_m=0.02)))
    lying = rewrite_manifest(path, tmp_path / "lying.npz", lambda m: m.update(classes=["a", "b"]))
    with pytest.raises(ModelFileError, match="inconsistent model"):
        load_model(lying)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(ModelFileError, match="junk.npz"):
        load_model(junk)
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "missing.npz")


@pytest.mark.parametrize("content,hint", [
    (b"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n", "PCD"),
    (b"hello world\nnot a model\n", "not a ZIP archive"),
    (b"", "empty"),
])
def test_a_file_that_is_not_an_npz_is_named_as_such(tmp_path, content, hint):
    """A PCD or text file given as a model: the error says what it is not, and never passes on
    numpy's 'pickled (object) data ... allow_pickle=' hint (loading a pickle is never an option)."""
    path = tmp_path / "frame.pcd"
    path.write_bytes(content)
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    message = str(info.value)
    assert str(path) in message and hint in message and ".npz" in message
    assert "pickle" not in message


def old_style_descriptor(points: np.ndarray, colours: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The first version's descriptor, written out here independently: numpy's covariance of
    the nine raw features plus the additive floor diag(q^2 / 12) (1 mm, one 8-bit step, 0.001),
    scipy's matrix logarithm, upper triangle with off-diagonals times sqrt(2)."""
    from scipy.linalg import logm

    cov = np.cov(np.c_[points, colours.astype(float), normals], rowvar=False)
    cov += np.diag(np.r_[[1e-3] * 3, [1.0] * 3, [1e-3] * 3] ** 2 / 12)
    log_c = logm(cov).real
    rows, cols = np.triu_indices(9)
    return log_c[rows, cols] * np.where(rows == cols, 1.0, np.sqrt(2.0))


def test_a_version_1_model_file_loads_describes_and_predicts_as_before(tmp_path):
    """A model file as the first version wrote it (format 1, no regulariser or blocks in the
    manifest, trained on additive-floor descriptors) keeps its descriptor and predictions."""
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.features.covariance import describe

    rng = np.random.default_rng(5)

    def segment(kind: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = 300
        pts = rng.normal([0.0, 0.0, 1.0], [0.05, 0.03 + 0.02 * kind, 0.02], (n, 3))
        cols = rng.integers(1, 255, (n, 3)).astype(np.uint8)
        # green within one step of red: a low-variance direction where the two regularisers differ
        cols[:, 1] = cols[:, 0] + rng.choice([-1, 0, 1], p=[0.28, 0.44, 0.28], size=n)
        nrm = rng.normal([0.0, 0.0, -1.0], 0.1 + 0.2 * kind, (n, 3))
        return pts, cols, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)

    segments = [segment(k % 2) for k in range(24)]
    X = np.array([old_style_descriptor(*s) for s in segments])
    y = np.array(["flat", "round"] * 12)
    model = LogEuclideanSVC(C=10.0, gamma="scale").fit(X, y)
    config = DescriptorConfig(regulariser="additive")
    path = tmp_path / "new.npz"
    save_model(path, model, config, training_set_sha256(X, y))

    def as_version_1(manifest: dict) -> None:
        manifest["format_version"] = 1
        for key in ("regulariser", "blocks"):
            del manifest["descriptor"][key]
        for key in ("block_sizes", "block_weight"):
            del manifest["estimator"][key]

    old = rewrite_manifest(path, tmp_path / "old.npz", as_version_1)
    loaded = load_model(old)
    assert loaded.descriptor.regulariser == "additive" and loaded.descriptor.blocks is None
    assert loaded.estimator.block_sizes is None

    test = [segment(k % 2) for k in range(6)]
    cloud = PointCloud(np.vstack([s[0] for s in test]), colors=np.vstack([s[1] for s in test]))
    labels = np.repeat(np.arange(6), 300)
    _, vectors = describe(cloud, labels, loaded.descriptor, normals=np.vstack([s[2] for s in test]))
    expected = np.array([old_style_descriptor(*s) for s in test])
    assert np.allclose(vectors, expected, rtol=0, atol=1e-6)  # eigh vs scipy logm on a cond. 1e5 matrix
    assert loaded.estimator.predict(vectors).tolist() == model.predict(expected).tolist()
    assert np.allclose(loaded.estimator.predict_proba(vectors), model.predict_proba(expected), atol=1e-9)
    # the new default regulariser would describe these segments differently
    _, clipped = describe(cloud, labels, DescriptorConfig(), normals=np.vstack([s[2] for s in test]))
    assert np.abs(clipped - expected).max() > 0.1


def test_block_weighted_model_round_trip(tmp_path):
    """Two blocks (6 + 21 numbers) with block weight 0.1: the file records both and the loaded
    model predicts the same; the kernel is exp(-gamma (d1^2 + w d2^2))."""
    from occlusion_cli.learn.svm import rbf_kernel_sq

    config = DescriptorConfig(features="normals+xyz,normals")
    rng = np.random.default_rng(2)
    X = np.r_[rng.normal(0, 1, (40, 27)), rng.normal(0.5, 1, (40, 27))]
    y = np.repeat(["a", "b"], 40)
    model = LogEuclideanSVC(C=2.0, gamma=0.05, block_sizes=config.block_lengths, block_weight=0.1).fit(X, y)
    path = tmp_path / "blocks.npz"
    save_model(path, model, config, training_set_sha256(X, y))
    loaded = load_model(path, expect_descriptor=config)
    assert loaded.estimator.block_sizes == (6, 21) and loaded.estimator.block_weight == 0.1
    assert np.array_equal(loaded.estimator.decision_ovo(X), model.decision_ovo(X))
    d1 = ((X[:, None, :6] - X[None, :, :6]) ** 2).sum(-1)
    d2 = ((X[:, None, 6:] - X[None, :, 6:]) ** 2).sum(-1)
    weighted = X * np.r_[np.ones(6), np.full(21, np.sqrt(0.1))]
    assert np.allclose(rbf_kernel_sq(weighted, weighted, 0.05), np.exp(-0.05 * (d1 + 0.1 * d2)))
    bad = rewrite_manifest(path, tmp_path / "bad.npz", lambda m: m["estimator"].update(block_sizes=[10, 17]))
    with pytest.raises(ModelFileError, match="block sizes"):
        load_model(bad)
