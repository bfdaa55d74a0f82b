"""Damaged and hostile model files (issue 14): every one is a ModelFileError naming the file,
one line in the CLI, never a BadZipFile / zlib.error / TypeError / RecursionError /
MemoryError traceback, and a manifest is refused by its declared size before it is
decompressed.

Truths: the files are made here with zipfile and numpy's .npy writer; a file that still loads
after damage must predict exactly as the intact one.
"""

from __future__ import annotations

import io
import json
import random
import subprocess
import sys
import tracemalloc
import zipfile

import numpy as np
import pytest

from occlusion_cli.errors import ModelFileError
from occlusion_cli.features.covariance import DescriptorConfig
from occlusion_cli.learn.estimator import LogEuclideanSVC
from occlusion_cli.learn.modelfile import load_model, save_model, training_set_sha256


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    rng = np.random.default_rng(0)
    config = DescriptorConfig()
    X = np.r_[rng.normal(0, 1, (20, config.vector_length)), rng.normal(0.8, 1, (20, config.vector_length))]
    y = np.repeat(["box", "cylinder"], 20)
    path = tmp_path_factory.mktemp("model") / "model.npz"
    save_model(path, LogEuclideanSVC(probability=True, probability_cv=3, random_state=0).fit(X, y), config,
               training_set_sha256(X, y), class_counts={"box": 20, "cylinder": 20})
    return path, X


def _members(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, array, allow_pickle=True)
    return buf.getvalue()


def _zip(path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)


def _manifest(members: dict[str, bytes]) -> dict:
    raw = np.lib.format.read_array(io.BytesIO(members["manifest.npy"]))
    return json.loads(raw.tobytes().decode())


def _with_manifest(members: dict[str, bytes], manifest_text: str) -> dict[str, bytes]:
    return {**members, "manifest.npy": _npy(np.frombuffer(manifest_text.encode(), dtype=np.uint8))}


def test_single_byte_damage_is_a_model_file_error_or_harmless(model_file, tmp_path):
    path, X = model_file
    reference = load_model(path).estimator.predict_proba(X)
    raw = path.read_bytes()
    rng = random.Random(14)
    damaged = tmp_path / "damaged.npz"
    outcomes = {"error": 0, "harmless": 0}
    for _ in range(400):
        data = bytearray(raw)
        data[rng.randrange(len(data))] ^= rng.randrange(1, 256)
        damaged.write_bytes(bytes(data))
        try:
            model = load_model(damaged)
        except ModelFileError as exc:
            assert str(exc).startswith(str(damaged)) and "\n" not in str(exc)
            outcomes["error"] += 1
            continue
        # a byte the loader does not depend on (a zip timestamp, padding): same predictions
        np.testing.assert_array_equal(model.estimator.predict_proba(X), reference)
        outcomes["harmless"] += 1
    assert outcomes["error"] > 300, outcomes


def test_a_manifest_that_decompresses_to_gigabytes_is_refused_before_decompressing(model_file, tmp_path):
    path, _ = model_file
    members = _members(path)
    text = json.dumps(_manifest(members))
    bomb = tmp_path / "bomb.npz"
    _zip(bomb, _with_manifest(members, text + " " * (64 * 2**20)))  # 64 MiB of valid JSON space
    assert bomb.stat().st_size < 200_000
    tracemalloc.start()
    try:
        with pytest.raises(ModelFileError, match="manifest claims .* bytes uncompressed"):
            load_model(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 * 2**20, peak


@pytest.mark.parametrize("change, message", [
    (lambda m: m.update(estimator=[1, 2]), "estimator must be a table"),
    (lambda m: m["estimator"].update(C="big"), "estimator.C must be a finite number"),
    (lambda m: m["estimator"].update(gamma=None), "estimator.gamma must be a finite number"),
    (lambda m: m.update(classes="box"), "classes must be a list"),
    (lambda m: m.update(descriptor=["xyz"]), "descriptor must be a table"),
    (lambda m: m["descriptor"].update(normals=[1]), "descriptor.normals must be a table"),
    (lambda m: m["descriptor"].update(min_points="3"), "descriptor.min_points must be an integer"),
    (lambda m: m.update(arrays={"support_vectors": [1, 2]}), "not a shape and dtype"),
    (lambda m: m["arrays"]["support_vectors"].update(shape="big"), "not a shape and dtype"),
    (lambda m: m.update(format_version="1"), "model format version '1'"),
    (lambda m: m.update(versions=7), "versions must be a table"),
    (lambda m: m["estimator"].update(class_weight={"box": 1}), "class_weight must be"),
])
def test_wrong_typed_manifest_values_are_named(model_file, tmp_path, change, message):
    path, _ = model_file
    members = _members(path)
    manifest = _manifest(members)
    change(manifest)
    bad = tmp_path / "typed.npz"
    _zip(bad, _with_manifest(members, json.dumps(manifest)))
    with pytest.raises(ModelFileError, match=message) as info:
        load_model(bad)
    assert str(info.value).startswith(str(bad))


def test_a_manifest_nested_100k_deep_is_refused(model_file, tmp_path):
    path, _ = model_file
    members = _members(path)
    text = json.dumps(_manifest(members))[:-1] + ', "extra": ' + "[" * 100_000 + "]" * 100_000 + "}"
    bad = tmp_path / "deep.npz"
    _zip(bad, _with_manifest(members, text))
    with pytest.raises(ModelFileError, match="nested too deeply"):
        load_model(bad)


@pytest.mark.parametrize("what", ["tib-header", "complex", "strings", "objects", "big-endian", "fortran"])
def test_arrays_that_are_not_plain_numbers_are_refused(model_file, tmp_path, what):
    path, _ = model_file
    members = _members(path)
    sv = np.lib.format.read_array(io.BytesIO(members["support_vectors.npy"]))
    if what == "tib-header":  # claims 2**37 x 1 float64 = 1 TiB, holds a few kB
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (2**37, 1)})
        data = header.getvalue() + sv.tobytes()
    elif what == "complex":
        data = _npy(sv.astype(np.complex128))
    elif what == "strings":
        data = _npy(sv.astype(str))
    elif what == "objects":
        data = _npy(sv.astype(object))
    elif what == "big-endian":
        data = _npy(sv.astype(">f8"))
    else:
        data = _npy(np.asfortranarray(sv))
    bad = tmp_path / f"{what}.npz"
    _zip(bad, {**members, "support_vectors.npy": data})
    tracemalloc.start()
    try:
        with pytest.raises(ModelFileError) as info:
            load_model(bad)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(info.value).startswith(str(bad)) and peak < 8 * 2**20


def test_cli_commands_say_one_line_for_a_corrupt_model(model_file, tmp_path):
    """classify, evaluate and batch on a model with a corrupt deflate stream (it used to end
    in a zlib.error traceback)."""
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.io.pcd import write_pcd

    path, _ = model_file
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("support_vectors.npy")
    raw[info.header_offset + 30 + len(info.filename) + 20] ^= 0xFF  # inside its deflate data
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(bytes(raw))
    frame = tmp_path / "frame.pcd"
    write_pcd(frame, PointCloud(points=np.random.default_rng(0).normal(size=(50, 3)) + [0, 0, 1.5]))
    dataset = tmp_path / "data" / "box" / "a"
    dataset.mkdir(parents=True)
    write_pcd(dataset / "s.pcd", PointCloud(points=np.random.default_rng(1).normal(size=(50, 3))))
    for args in (["classify", str(bad), str(frame), "--out", str(tmp_path / "c")],
                 ["evaluate", str(bad), str(tmp_path / "data"), "--out", str(tmp_path / "e")],
                 ["batch", str(frame), "--model", str(bad), "--out", str(tmp_path / "b"), "--workers", "1",
                  "--no-progress"]):
        proc = subprocess.run([sys.executable, "-m", "occlusion_cli", *args], capture_output=True, text=True,
                              timeout=120)
        errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("Error:")]
        assert proc.returncode == 1 and "Traceback" not in proc.stderr, (args[0], proc.stderr)
        assert len(errors) == 1 and str(bad) in errors[0], (args[0], proc.stderr)
