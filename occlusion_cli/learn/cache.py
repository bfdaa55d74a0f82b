"""A descriptor cache: each dataset file is described once, then reused.

Describing a dataset is almost all normal estimation (radius normals: seconds per VGA scene),
while the grid search, a cross-validation or another descriptor setting needs only the
segments' moments (:class:`~occlusion_cli.features.covariance.SegmentMoments`). The cache
keeps the moments of every file, keyed by

- the SHA-256 of the file's bytes (an edited file is a new entry, never a stale one),
- how its segments are cut (segment file, or scene labels: scheme, ``min_points``, objects),
- the normal settings (or none),
- :data:`CACHE_VERSION` and the installed open3d version (the normals' implementation),

so ``occlude train`` and ``occlude evaluate`` on the same files, with any feature subset,
normalisation, regulariser, blocks, C or gamma, estimate normals once. Entries are small NumPy
archives (about 2 kB per segment) written atomically; one that cannot be read is recomputed
and replaced. Nothing is ever deleted here: remove the folder to clear it.

Where (:func:`default_cache_dir`): ``$OCCLUDE_CACHE_DIR``, else ``$XDG_CACHE_HOME/occlude``,
else ``~/.cache/occlude``; the commands take ``--cache-dir`` and ``--no-cache``.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.features.covariance import SegmentMoments
from occlusion_cli.features.normals import NormalParams

log = logging.getLogger(__name__)

# Bump when the moments of a file would come out differently for the same key.
CACHE_VERSION = 1
_CHUNK = 1 << 20


def default_cache_dir() -> Path:
    """``$OCCLUDE_CACHE_DIR``, else ``$XDG_CACHE_HOME/occlude``, else ``~/.cache/occlude``."""
    env = os.environ.get("OCCLUDE_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "occlude"


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _normals_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    for name in ("open3d-cpu", "open3d"):
        try:
            return f"{name} {version(name)}"
        except PackageNotFoundError:
            continue
    return "open3d unknown"


class DescriptorCache:
    """Moments of dataset files on disk under ``root`` (created when first written).

    ``hits`` and ``misses`` count lookups, for the commands' reports.
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.hits = 0
        self.misses = 0

    def key(self, file_digest: str, cut: dict[str, Any], normals: NormalParams | None) -> str:
        """The entry name of a file's moments (hex SHA-256 of everything they depend on)."""
        spec = {
            "cache_version": CACHE_VERSION,
            "file_sha256": file_digest,
            "cut": cut,
            "normals": None if normals is None else normals.to_dict(),
            "normals_implementation": None if normals is None else _normals_version(),
        }
        return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()

    def _path(self, key: str) -> Path:
        return self.root / "moments" / key[:2] / f"{key}.npz"

    def moments(
        self,
        file: str | os.PathLike[str],
        cut: dict[str, Any],
        normals: NormalParams | None,
        compute: Callable[[], SegmentMoments],
    ) -> SegmentMoments:
        """The moments of ``file`` cut as ``cut`` says (JSON-able) with ``normals``: read from
        the cache, or ``compute()``-d and stored."""
        key = self.key(file_sha256(file), cut, normals)
        path = self._path(key)
        cached = self._read(path, normals)
        if cached is not None:
            self.hits += 1
            return cached
        self.misses += 1
        moments = compute()
        self._write(path, moments, {"file": os.fspath(file), "cut": cut})
        return moments

    def _read(self, path: Path, normals: NormalParams | None) -> SegmentMoments | None:
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as archive:
                return SegmentMoments(
                    ids=archive["ids"].astype(np.int64),
                    counts=archive["counts"].astype(np.int64),
                    covs=archive["covs"].astype(np.float64),
                    max_abs=archive["max_abs"].astype(np.float64),
                    normals=normals,
                    has_colour=archive["has_colour"].astype(bool),
                    # entries written before the heights existed were made without a plane
                    top_heights=(archive["top_heights"].astype(np.float64) if "top_heights" in archive.files
                                 else np.zeros(0)),
                )
        except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            log.debug("descriptor cache entry %s unreadable (%s); recomputing", path, exc)
            return None

    def _write(self, path: Path, moments: SegmentMoments, about: dict[str, Any]) -> None:
        from occlusion_cli.errors import InputError
        from occlusion_cli.io.atomic import atomic_write_bytes

        buffer = io.BytesIO()
        np.savez_compressed(
            buffer, ids=moments.ids, counts=moments.counts, covs=moments.covs, max_abs=moments.max_abs,
            has_colour=np.asarray(moments.has_colour, dtype=bool), top_heights=moments.top_heights,
            about=np.frombuffer(json.dumps(about).encode(), dtype=np.uint8))
        try:
            atomic_write_bytes(path, buffer.getvalue())
        except (OSError, InputError) as exc:  # a cache that cannot be written only costs time
            log.warning("cannot write the descriptor cache under %s (%s); continuing without it",
                        self.root, getattr(exc, "problem", None) or getattr(exc, "strerror", None) or exc)
