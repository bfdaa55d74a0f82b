"""Model files that are safe to share: a JSON manifest plus numeric arrays, never pickle.

Format (``format = "occlude-covariance-svm"``, ``format_version = 2``; version 1 files, from
before the descriptor's regulariser and blocks existed, still load and predict as they did): a NumPy ``.npz``
archive (a ZIP of ``.npy`` files) read with ``np.load(..., allow_pickle=False)``, so loading a
file can never run code. Entries:

- ``manifest``: uint8 array holding UTF-8 JSON:
  ``format``, ``format_version``, ``created_utc``, ``classes`` (list of str or int),
  ``estimator`` (``type`` and the parameters C, gamma, class_weight, probability, block_sizes,
  block_weight, ...), ``descriptor`` (:meth:`DescriptorConfig.to_dict`: features, blocks,
  normalisation, regulariser, normal settings, resolution floor, min_points; a setting a
  version 1 file does not name takes the value it was trained with,
  :data:`~occlusion_cli.features.covariance.LEGACY_SETTINGS`), ``versions`` (occlude, numpy, scipy, scikit-learn, python),
  ``training_set`` (``sha256``, ``n_samples``, ``class_counts``), ``arrays`` (name -> shape and
  dtype, checked on load) and ``extra`` (free JSON, e.g. the cross-validation report).
- ``support_vectors`` float64 (n_sv, m); ``n_support`` int64 (n_classes,);
  ``dual_coef`` float64 (n_classes - 1, n_sv); ``intercept`` float64 (n_pairs,) — libsvm's
  layout and sign (see :class:`~occlusion_cli.learn.svm.LogEuclideanSVM`);
  ``prob_a``, ``prob_b`` float64 (n_pairs,) when the model has probabilities.

A loaded model predicts with the same arrays and the same numpy code as the model that was
saved, so predictions and probabilities are identical (tested across processes). It loads into
:class:`~occlusion_cli.learn.svm.LogEuclideanSVM`, the fitted classifier without scikit-learn
(the trainer, ``LogEuclideanSVC``, is that class with ``fit``), so a process that only loads and
classifies does not import scikit-learn. A file of
another format version, with inconsistent arrays, or whose descriptor configuration differs
from the one the caller expects raises :class:`ModelFileError`.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import io
import json
import math
import os
import platform
import struct
import zipfile
import zlib
from typing import Any

import numpy as np

from occlusion_cli.errors import ConfigError, ModelFileError
from occlusion_cli.features.covariance import DescriptorConfig
from occlusion_cli.io.atomic import atomic_write_bytes
from occlusion_cli.learn.svm import LogEuclideanSVM, class_pairs

FORMAT_NAME = "occlude-covariance-svm"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
# Cap on the manifest so a hostile file cannot make us parse gigabytes of JSON.
MAX_MANIFEST_BYTES = 16 * 1024 * 1024


@dataclasses.dataclass
class TrainedModel:
    """What a model file holds: the fitted estimator and everything needed to trust it."""

    estimator: LogEuclideanSVM
    descriptor: DescriptorConfig
    training_set: dict[str, Any]
    versions: dict[str, str]
    created_utc: str = ""
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def classes(self) -> list[Any]:
        return self.estimator.classes_.tolist()


def training_set_sha256(X: np.ndarray, y: np.ndarray) -> str:
    """SHA-256 (hex) of a training set: the shape, the vectors as little-endian float64 in row
    order, then the labels as UTF-8 text, one a line. ``X`` (n, m), ``y`` (n,)."""
    X = np.ascontiguousarray(np.asarray(X, dtype="<f8"))
    h = hashlib.sha256()
    h.update(f"{X.shape[0]}x{X.shape[1]}\n".encode())
    h.update(X.tobytes())
    h.update("\n".join(str(v) for v in np.asarray(y).tolist()).encode())
    return h.hexdigest()


def package_versions() -> dict[str, str]:
    """Versions of the packages that shaped the model."""
    import scipy
    import sklearn

    from occlusion_cli import __version__

    return {
        "occlude": __version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "scikit-learn": sklearn.__version__,
        "python": platform.python_version(),
    }


def _jsonable_label(value: Any) -> str | int:
    if isinstance(value, (str, np.str_)):
        return str(value)
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    raise ModelFileError(f"class labels must be strings or integers to be saved, not {type(value).__name__}")


def save_model(
    path: str | os.PathLike[str],
    estimator: LogEuclideanSVM,
    descriptor: DescriptorConfig,
    training_sha256: str,
    *,
    class_counts: dict[str, int] | None = None,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write a fitted ``estimator`` and its ``descriptor`` configuration to ``path`` (atomic).

    ``training_sha256`` comes from :func:`training_set_sha256`; ``extra`` is any JSON
    (for example the cross-validation report).
    """
    if not hasattr(estimator, "support_vectors_"):
        raise ModelFileError(f"{os.fspath(path)}: the estimator is not fitted")
    if estimator.support_vectors_.shape[1] != descriptor.vector_length:
        raise ModelFileError(
            f"{os.fspath(path)}: the estimator expects {estimator.support_vectors_.shape[1]} numbers "
            f"but the descriptor has {descriptor.vector_length}"
        )
    arrays: dict[str, np.ndarray] = {
        "support_vectors": np.asarray(estimator.support_vectors_, dtype=np.float64),
        "n_support": np.asarray(estimator.n_support_, dtype=np.int64),
        "dual_coef": np.asarray(estimator.dual_coef_, dtype=np.float64),
        "intercept": np.asarray(estimator.intercept_, dtype=np.float64),
    }
    if hasattr(estimator, "prob_a_"):
        arrays["prob_a"] = np.asarray(estimator.prob_a_, dtype=np.float64)
        arrays["prob_b"] = np.asarray(estimator.prob_b_, dtype=np.float64)
    class_weight: Any = estimator.class_weight
    if isinstance(class_weight, dict):
        class_weight = [[_jsonable_label(k), float(v)] for k, v in class_weight.items()]
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "classes": [_jsonable_label(c) for c in estimator.classes_.tolist()],
        "estimator": {
            "type": "LogEuclideanSVC",
            "kernel": "rbf on log-Euclidean vectors: exp(-gamma ||log C1 - log C2||_F^2)",
            "C": float(estimator.C),
            "gamma": float(estimator.gamma_),
            "class_weight": class_weight,
            "probability": bool(hasattr(estimator, "prob_a_")),
            "probability_cv": int(estimator.probability_cv),
            "probability_cv_grouped": bool(getattr(estimator, "probability_grouped_", False)),
            "tol": float(estimator.tol),
            "random_state": estimator.random_state,
            "n_features_in": int(estimator.n_features_in_),
            "block_sizes": None if estimator.block_sizes is None else [int(b) for b in estimator.block_sizes],
            "block_weight": float(estimator.block_weight),
        },
        "descriptor": descriptor.to_dict(),
        "versions": package_versions(),
        "training_set": {
            "sha256": str(training_sha256),
            "n_samples": None if class_counts is None else int(sum(class_counts.values())),
            "class_counts": class_counts,
        },
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()},
        "extra": extra or {},
    }
    text = json.dumps(manifest, indent=2, allow_nan=False)
    buffer = io.BytesIO()
    entries: dict[str, Any] = {"manifest": np.frombuffer(text.encode("utf-8"), dtype=np.uint8), **arrays}
    np.savez_compressed(buffer, **entries)
    atomic_write_bytes(path, buffer.getvalue())


def _fail(path: str, problem: str) -> ModelFileError:
    return ModelFileError(f"{path}: {problem}")


# The first bytes of a ZIP archive (an .npz) and of a bare .npy array.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"


def _check_magic(name: str) -> None:
    """Refuse a file that is not a ZIP archive by its first bytes, before ``np.load`` sees it:
    numpy takes any file that is neither ZIP nor .npy for a pickle and answers with its
    ``allow_pickle=`` hint, which misleads a user who gave a PCD or a text file as MODEL."""
    try:
        with open(name, "rb") as f:
            head = f.read(64)
    except FileNotFoundError:
        raise _fail(name, "no such model file") from None
    except IsADirectoryError:
        raise _fail(name, "is a directory, not an occlude model file (.npz)") from None
    except OSError as exc:
        raise _fail(name, f"cannot read the model file ({exc.strerror or exc})") from None
    if head.startswith(_ZIP_MAGIC) or head.startswith(_NPY_MAGIC):
        return
    if not head:
        raise _fail(name, "empty file, not an occlude model file (.npz)")
    looks = ""
    text = head.lstrip()
    if (text.startswith(b"#") and b"PCD" in head) or text.startswith(b"VERSION"):
        looks = "; it looks like a PCD point cloud"
    elif head.startswith(b"\x89MCAP"):
        looks = "; it looks like an MCAP recording"
    raise _fail(name, f"not an occlude model file (.npz): not a ZIP archive{looks}")


def load_model(
    path: str | os.PathLike[str], expect_descriptor: DescriptorConfig | None = None
) -> TrainedModel:
    """Read a model file written by :func:`save_model`, checking everything it claims.

    ``expect_descriptor``: when given, the file's descriptor configuration must equal it.
    Raises :class:`ModelFileError` (naming ``path``, one line) for anything else: an
    unreadable or corrupt archive, a manifest that is too large (checked before it is
    decompressed), not JSON, nested too deeply or of the wrong shape (every value's type is
    checked), another format or format version, arrays that are not plain little-endian
    float64 / int64 numbers of the shapes the manifest lists, or a descriptor mismatch.
    """
    name = os.fspath(path)
    _check_magic(name)
    manifest, arrays = _read_archive(name)
    _check_manifest(name, manifest)
    try:
        descriptor = DescriptorConfig.from_dict(manifest["descriptor"])
    except (KeyError, TypeError, ValueError, AttributeError, ConfigError) as exc:
        raise _fail(name, f"bad descriptor configuration ({exc})") from None
    if expect_descriptor is not None and descriptor != expect_descriptor:
        mine, theirs = expect_descriptor.to_dict(), descriptor.to_dict()
        diff = sorted(k for k in mine if mine[k] != theirs.get(k))
        raise _fail(
            name,
            "descriptor configuration differs from the one requested ("
            + "; ".join(f"{k}: file {theirs.get(k)!r}, requested {mine[k]!r}" for k in diff) + ")",
        )
    estimator = _rebuild_estimator(name, manifest, arrays, descriptor)
    return TrainedModel(
        estimator=estimator,
        descriptor=descriptor,
        training_set=dict(manifest.get("training_set") or {}),
        versions=dict(manifest.get("versions") or {}),
        created_utc=str(manifest.get("created_utc", "")),
        extra=dict(manifest.get("extra") or {}),
    )


# Arrays a model file may hold, and their dtypes (numpy's names, as the manifest lists them).
_ARRAY_DTYPES = {
    "support_vectors": "float64", "n_support": "int64", "dual_coef": "float64",
    "intercept": "float64", "prob_a": "float64", "prob_b": "float64",
}
# No array of a model is larger than this (a million 45-number support vectors is 360 MB).
MAX_ARRAY_BYTES = 512 * 2**20
_NPY_HEADER_LIMIT = 10_000  # numpy's own default limit for .npy headers


def _read_archive(name: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The manifest (parsed JSON) and the arrays of a model archive, every size checked
    before anything is decompressed or allocated; ModelFileError for anything wrong."""
    try:
        with zipfile.ZipFile(name) as archive:
            members = {info.filename: info for info in archive.infolist()}
            if "manifest.npy" not in members:
                raise _fail(name, "not an occlude model file (no manifest)")
            raw = _npy_member(name, archive, members["manifest.npy"], "manifest", MAX_MANIFEST_BYTES,
                              expect_dtype="uint8")
            if raw.ndim != 1:
                raise _fail(name, "the manifest is not a UTF-8 JSON byte array")
            try:
                manifest = json.loads(raw.tobytes().decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise _fail(name, f"the manifest is not valid JSON ({exc})") from None
            except RecursionError:
                raise _fail(name, "the manifest is not a model manifest (JSON nested too deeply)") from None
            if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
                raise _fail(name, f"not an occlude model file (format is not {FORMAT_NAME!r})")
            version = manifest.get("format_version")
            if type(version) is not int or version not in READABLE_VERSIONS:
                raise _fail(name, f"model format version {version!r}; this occlude reads versions "
                            f"{', '.join(map(str, READABLE_VERSIONS))}")
            declared = manifest.get("arrays")
            if not isinstance(declared, dict):
                raise _fail(name, "the manifest does not list its arrays")
            arrays: dict[str, np.ndarray] = {}
            for key, spec in declared.items():
                if key not in _ARRAY_DTYPES:
                    raise _fail(name, f"the manifest lists an unknown array {str(key)[:40]!r}")
                shape, dtype = _array_spec(name, key, spec)
                info = members.get(f"{key}.npy")
                if info is None:
                    raise _fail(name, f"array {key!r} is listed but missing")
                arr = _npy_member(name, archive, info, f"array {key!r}", MAX_ARRAY_BYTES, expect_dtype=dtype)
                if list(arr.shape) != shape:
                    raise _fail(name, f"array {key!r} has shape {arr.shape} {arr.dtype}, manifest says {shape} {dtype}")
                arrays[key] = arr
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError, RuntimeError,
            struct.error, OverflowError) as exc:
        # corrupt deflate data, a bad CRC, a truncated archive, an unsupported compression, a
        # flag bit that says "encrypted" (zipfile's RuntimeError)
        kind = "zlib.error" if isinstance(exc, zlib.error) else type(exc).__name__
        raise _fail(name, f"corrupt model file ({kind}: {str(exc)[:120]})") from None
    return manifest, arrays


def _array_spec(name: str, key: str, spec: Any) -> tuple[list[int], str]:
    """The (shape, dtype) the manifest lists for array ``key``, type-checked."""
    shape = spec.get("shape") if isinstance(spec, dict) else None
    dtype = spec.get("dtype") if isinstance(spec, dict) else None
    if (not isinstance(shape, list) or len(shape) > 2
            or not all(type(v) is int and 0 <= v < 2**40 for v in shape) or dtype != _ARRAY_DTYPES[key]):
        raise _fail(name, f"the manifest's entry for array {key!r} is not a shape and dtype "
                    f"{_ARRAY_DTYPES[key]} ({str(spec)[:80]})")
    return shape, dtype


def _npy_member(name: str, archive: zipfile.ZipFile, info: zipfile.ZipInfo, what: str, limit: int,
                *, expect_dtype: str) -> np.ndarray:
    """One ``.npy`` member as an array, refusing before decompression a member that claims
    more than ``limit`` bytes, and before allocation a header whose shape and dtype do not
    match the bytes (a "1 TiB" header), an unexpected dtype (complex, strings, objects) or
    Fortran order."""
    if info.file_size > limit + _NPY_HEADER_LIMIT + 128:
        raise _fail(name, f"{what} claims {info.file_size} bytes uncompressed, more than the "
                    f"{limit // 2**20} MiB a model file holds")
    pieces, total = [], 0
    with archive.open(info) as member:  # in pieces: a read of the claimed size would allocate it
        while total <= info.file_size:
            piece = member.read(min(1 << 20, info.file_size + 1 - total))
            if not piece:
                break
            pieces.append(piece)
            total += len(piece)
    data = b"".join(pieces)
    if len(data) != info.file_size:  # (zipfile checks the CRC only when the sizes agree)
        raise _fail(name, f"{what} holds {len(data)} bytes, the archive says {info.file_size}: corrupt model file")
    buffer = io.BytesIO(data)
    try:
        major, _minor = np.lib.format.read_magic(buffer)
        if major == 1:
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(buffer, max_header_size=_NPY_HEADER_LIMIT)
        elif major in (2, 3):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(buffer, max_header_size=_NPY_HEADER_LIMIT)
        else:
            raise ValueError(f"unknown .npy format version {major}")
    except (ValueError, SyntaxError, TypeError) as exc:
        raise _fail(name, f"{what} is not a plain numpy array ({str(exc)[:100]})") from None
    if dtype != np.dtype(expect_dtype).newbyteorder("<") or fortran:
        raise _fail(name, f"{what} is {dtype} {'(Fortran order) ' if fortran else ''}where the format "
                    f"stores little-endian {expect_dtype}")
    count = int(np.prod(shape, dtype=object)) if shape else 1
    offset = buffer.tell()
    if count * dtype.itemsize != len(data) - offset:
        raise _fail(name, f"{what} header says {shape} {dtype} ({count * dtype.itemsize} bytes), "
                    f"the member holds {len(data) - offset}")
    return np.frombuffer(data, dtype=dtype, count=count, offset=offset).reshape(shape).astype(expect_dtype)


def _check_manifest(name: str, m: dict[str, Any]) -> None:
    """Type-check every manifest value the loader uses (so that a list where a table
    belongs or a string where a number belongs is a clear error, not a TypeError)."""

    def number(v: Any) -> bool:
        return type(v) in (int, float) and math.isfinite(v)

    def label(v: Any) -> bool:
        return type(v) in (str, int)

    problems = []
    classes = m.get("classes")
    if not isinstance(classes, list) or not all(label(c) for c in classes):
        problems.append("classes must be a list of strings or integers")
    est = m.get("estimator")
    if not isinstance(est, dict):
        problems.append("estimator must be a table")
    else:
        if not isinstance(est.get("type"), str):
            problems.append("estimator.type must be a string")
        for key in ("C", "gamma"):
            if not number(est.get(key)):
                problems.append(f"estimator.{key} must be a finite number")
        if "tol" in est and not number(est["tol"]):
            problems.append("estimator.tol must be a finite number")
        if "probability" in est and type(est["probability"]) is not bool:
            problems.append("estimator.probability must be true or false")
        if "probability_cv" in est and type(est["probability_cv"]) is not int:
            problems.append("estimator.probability_cv must be an integer")
        if est.get("random_state") is not None and type(est.get("random_state")) is not int:
            problems.append("estimator.random_state must be an integer or null")
        weight = est.get("class_weight")
        if not (weight is None or weight == "balanced" or (
                isinstance(weight, list)
                and all(isinstance(w, list) and len(w) == 2 and label(w[0]) and number(w[1]) for w in weight))):
            problems.append("estimator.class_weight must be null, \"balanced\" or [label, weight] pairs")
    desc = m.get("descriptor")
    if not isinstance(desc, dict):
        problems.append("descriptor must be a table")
    else:
        features = desc.get("features", "")
        if not (isinstance(features, str) or (isinstance(features, list) and all(isinstance(f, str) for f in features))):
            problems.append("descriptor.features must be a string or a list of strings")
        if "normals" in desc and not (isinstance(desc["normals"], dict) and all(
                v is None or type(v) in (str, int, float, bool) for v in desc["normals"].values())):
            problems.append("descriptor.normals must be a table of settings")
        for key in ("position_resolution_m", "normal_resolution", "colour_resolution"):
            if key in desc and not number(desc[key]):
                problems.append(f"descriptor.{key} must be a finite number")
        if "min_points" in desc and type(desc["min_points"]) is not int:
            problems.append("descriptor.min_points must be an integer")
        if "normalisation" in desc and not isinstance(desc["normalisation"], str):
            problems.append("descriptor.normalisation must be a string")
    for key in ("training_set", "versions", "extra"):
        if m.get(key) is not None and not isinstance(m.get(key), dict):
            problems.append(f"{key} must be a table")
    if "created_utc" in m and not isinstance(m["created_utc"], str):
        problems.append("created_utc must be a string")
    if problems:
        raise _fail(name, "bad manifest: " + "; ".join(problems))


def _rebuild_estimator(
    name: str, manifest: dict[str, Any], arrays: dict[str, np.ndarray], descriptor: DescriptorConfig
) -> LogEuclideanSVM:
    try:
        params = manifest["estimator"]
        classes = manifest["classes"]
        if params.get("type") != "LogEuclideanSVC":
            raise _fail(name, f"unknown estimator type {params.get('type')!r}")
        for key in ("support_vectors", "n_support", "dual_coef", "intercept"):
            if key not in arrays:
                raise _fail(name, f"array {key!r} is missing")
        sv, n_support = arrays["support_vectors"], arrays["n_support"]
        dual, intercept = arrays["dual_coef"], arrays["intercept"]
        k = len(classes)
        n_pairs = len(class_pairs(k))
        problems = []
        if k < 2 or len({str(c) for c in classes}) != k:
            problems.append("classes must be at least two distinct labels")
        if sv.ndim != 2 or sv.shape[1] != descriptor.vector_length:
            problems.append(f"support vectors must have {descriptor.vector_length} columns")
        if n_support.shape != (k,) or int(n_support.sum()) != len(sv) or np.any(n_support < 0):
            problems.append("n_support does not match the classes and support vectors")
        if dual.shape != (k - 1, len(sv)) or intercept.shape != (n_pairs,):
            problems.append("dual_coef / intercept shapes do not match the classes")
        has_prob = bool(params.get("probability"))
        if has_prob and (arrays.get("prob_a", np.empty(0)).shape != (n_pairs,)
                         or arrays.get("prob_b", np.empty(0)).shape != (n_pairs,)):
            problems.append("prob_a / prob_b missing or of the wrong shape")
        if not all(np.all(np.isfinite(a)) for a in arrays.values() if a.dtype.kind == "f"):
            problems.append("arrays contain NaN or inf")
        gamma = float(params["gamma"])
        if not (np.isfinite(gamma) and gamma > 0):
            problems.append(f"gamma must be positive, got {gamma}")
        block_sizes = params.get("block_sizes")
        block_weight = float(params.get("block_weight", 1.0))
        if block_sizes is not None:
            block_sizes = tuple(int(b) for b in block_sizes)
            if block_sizes != descriptor.block_lengths:
                problems.append(f"block sizes {list(block_sizes)} do not match the descriptor's "
                                f"{list(descriptor.block_lengths)}")
        if not (np.isfinite(block_weight) and block_weight >= 0):
            problems.append(f"block_weight must be >= 0, got {block_weight}")
        if problems:
            raise _fail(name, "inconsistent model: " + "; ".join(problems))
        class_weight = params.get("class_weight")
        if isinstance(class_weight, list):
            class_weight = {label: float(w) for label, w in class_weight}
        est = LogEuclideanSVM(
            C=float(params["C"]),
            gamma=gamma,
            class_weight=class_weight,
            probability=has_prob,
            probability_cv=int(params.get("probability_cv", 5)),
            tol=float(params.get("tol", 1e-3)),
            random_state=params.get("random_state"),
            block_sizes=block_sizes,
            block_weight=block_weight,
        )
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise _fail(name, f"bad estimator description ({exc})") from None
    est.classes_ = np.asarray(classes)
    est.gamma_ = gamma
    est.n_features_in_ = int(sv.shape[1])
    est.support_vectors_ = sv
    est.n_support_ = n_support
    est.dual_coef_ = dual
    est.intercept_ = intercept
    if has_prob:
        est.prob_a_ = arrays["prob_a"]
        est.prob_b_ = arrays["prob_b"]
        est.probability_grouped_ = bool(params.get("probability_cv_grouped", False))
    return est
