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
    v2 = rewrite_manifest(path, tmp_path / "v2.npz", lambda m: m.update(format_version=2))
    with pytest.raises(ModelFileError, match="format version 2"):
        load_model(v2)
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
