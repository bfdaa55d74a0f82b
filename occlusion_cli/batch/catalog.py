"""Which recordings a batch covers, what their content is, and what has been done with them.

Three things live here:

- **Discovery**: turn the command line's inputs (MCAP files, ROS 1 bags, rosbag2 folders or
  ``.db3`` files, folders of PCD frames, single PCD files, glob patterns, list files of one
  path a line) into a list of :class:`Recording`.
- **Hashing**: a real content hash of each recording (BLAKE2b of the file's bytes; for a folder,
  of its sorted frame names with each frame's hash) and a hash of the configuration, so that a
  rerun knows what is already done and notices a changed input, configuration or model.
- **The catalog**: one Parquet table, ``OUT/catalog.parquet``, one row per recording, rewritten
  atomically each time a recording finishes. pandas, polars, DuckDB and pyarrow read it as is.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import glob
import hashlib
import json
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from occlusion_cli.errors import InputError
from occlusion_cli.io.atomic import atomic_write

CATALOG_NAME = "catalog.parquet"
POSES_NAME = "poses.csv"  # a PCD folder's frame stamps and poses (occlusion_cli.io.frames)
RECORDINGS_DIR = "recordings"

# Kinds of recording.
MCAP = "mcap"
ROSBAG1 = "rosbag1"
ROSBAG2 = "rosbag2"
PCD_FOLDER = "pcd_folder"
PCD_FILE = "pcd_file"
#: Kinds read through the recording readers (occlusion_cli.io.recording).
RECORDING_KINDS = (MCAP, ROSBAG1, ROSBAG2)
ROSBAG2_METADATA = "metadata.yaml"

STATUS_OK = "ok"
STATUS_FAILED = "failed"

# Columns that differ between two runs of the same work (when, where, how fast); everything
# else in the catalog is a function of the inputs and the configuration.
VOLATILE_COLUMNS = (
    "started_at",
    "finished_at",
    "seconds_total",
    "seconds_read",
    "seconds_process",
    "seconds_write",
    "run_id",
    "worker",
)

_HASH_CHUNK_BYTES = 1 << 20
_GLOB_CHARS = set("*?[")


@dataclasses.dataclass(frozen=True)
class Recording:
    """One recorded run: an MCAP file, a ROS 1 bag, a rosbag2 folder or ``.db3``, a folder of
    PCD frames, or a single PCD file.

    ``path`` is absolute; ``kind`` is one of ``"mcap"``, ``"rosbag1"``, ``"rosbag2"``,
    ``"pcd_folder"``, ``"pcd_file"``.
    """

    path: str
    kind: str

    @property
    def slug(self) -> str:
        """The recording's output folder name: its stem plus a short hash of its full path, so
        that two runs called ``run1`` in different folders do not collide."""
        stem = Path(self.path).name
        if self.kind in (MCAP, ROSBAG1, PCD_FILE) or (self.kind == ROSBAG2 and not os.path.isdir(self.path)):
            stem = Path(stem).stem
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in stem).strip(".") or "rec"
        digest = hashlib.blake2b(self.path.encode("utf-8"), digest_size=5).hexdigest()
        return f"{safe[:60]}-{digest}"


def _kind_of(path: Path) -> str | None:
    if path.is_dir():
        return ROSBAG2 if (path / ROSBAG2_METADATA).is_file() else PCD_FOLDER
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return MCAP
    if suffix == ".bag":
        return ROSBAG1
    if suffix == ".db3":
        return ROSBAG2
    if suffix == ".pcd":
        return PCD_FILE
    return None


def pcd_frames_in(folder: str | os.PathLike[str]) -> list[Path]:
    """The frames of a PCD folder: its ``*.pcd`` files (not recursive), sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() == ".pcd" and p.is_file())


def _read_list_file(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read the list of recordings: {exc}") from exc
    entries = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        # Relative entries are relative to the list file, so the list can travel with the data.
        entry = line if os.path.isabs(line) else os.path.join(path.parent, line)
        entries.append(entry)
    if not entries:
        raise InputError(path, "the list of recordings is empty")
    return entries


def discover_recordings(inputs: Sequence[str | os.PathLike[str]]) -> list[Recording]:
    """Expand command-line inputs into recordings, in the order given, without duplicates.

    Each input is an ``.mcap`` file, a ROS 1 ``.bag``, a rosbag2 folder (with
    ``metadata.yaml``) or ``.db3``, a folder of ``.pcd`` frames, a ``.pcd`` file, a glob
    pattern (``runs/*.mcap``, ``runs/**/``; expanded here when the shell did not), or a list file
    (any other file: one path per line, ``#`` comments, relative to the list file).
    Raises :class:`InputError` naming the input when it does not exist, a pattern matches
    nothing, or a folder holds no ``.pcd`` file.
    """
    found: dict[str, Recording] = {}

    def add(raw: str, from_list: Path | None = None) -> None:
        path = Path(raw)
        if not path.exists():
            if _GLOB_CHARS & set(raw):
                matches = sorted(glob.glob(raw, recursive=True))
                if not matches:
                    raise InputError(raw, "the pattern matches no file or folder")
                for match in matches:
                    add(match, from_list)
                return
            where = f" (listed in {from_list})" if from_list else ""
            raise InputError(raw, f"no such file or folder{where}")
        kind = _kind_of(path)
        if kind is None:
            if from_list is not None:
                raise InputError(path, f"is neither a recording (.mcap, .bag, .db3), a .pcd nor a folder (listed in {from_list})")
            for entry in _read_list_file(path):
                add(entry, path)
            return
        if kind == PCD_FOLDER and not pcd_frames_in(path):
            raise InputError(path, "the folder holds no .pcd file (a recording folder holds its frames as .pcd files)")
        absolute = os.path.abspath(path)
        found.setdefault(absolute, Recording(absolute, kind))

    for item in inputs:
        add(os.fspath(item))
    if not found:
        raise InputError(None, "no recordings given")
    return list(found.values())


# The content hashes a catalog may hold, by the name that prefixes them ("sha256:<hex>").
# Recordings are hashed with INPUT_HASH: SHA-256 runs on the CPU's SHA extensions where it has
# them (1.6 GB/s here against blake2b's 0.8, about 1 ms of every VGA frame a batch reads);
# catalogs written before hold blake2b hashes, which are still checked with blake2b. Model
# files (small) keep blake2b, so configuration hashes, which include them, do not change.
HASHES: dict[str, Callable[[], Any]] = {"blake2b": lambda: hashlib.blake2b(digest_size=32), "sha256": hashlib.sha256}
INPUT_HASH = "sha256"


def hash_algorithm(content_hash: str) -> str | None:
    """The algorithm named by a ``"<name>:<hex>"`` hash, or None when it is not one of :data:`HASHES`."""
    name = content_hash.split(":", 1)[0]
    return name if name in HASHES else None


def hash_file(path: str | os.PathLike[str], algorithm: str = "blake2b") -> str:
    """``"<algorithm>:<hex>"`` of the file's bytes, read in 1 MiB chunks (constant memory)."""
    digest = HASHES[algorithm]()
    try:
        with open(path, "rb") as handle:
            while chunk := handle.read(_HASH_CHUNK_BYTES):
                digest.update(chunk)
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc
    return f"{algorithm}:{digest.hexdigest()}"


def hash_recording(recording: Recording, algorithm: str = INPUT_HASH) -> tuple[str, int]:
    """Content hash (``"<algorithm>:<hex>"``) and total size in bytes of a recording.

    A folder's hash covers the sorted names of its ``.pcd`` frames and of its ``poses.csv``
    (which sets the frames' stamps and world poses), with each file's own hash, so renaming,
    adding, removing or editing any of them changes it. Other files in the folder do not count.
    A rosbag2 folder's hash covers its ``metadata.yaml`` and storage files the same way.
    """
    if not os.path.isdir(recording.path):
        return hash_file(recording.path, algorithm), os.path.getsize(recording.path)
    digest = HASHES[algorithm]()
    size = 0
    if recording.kind == ROSBAG2:
        members = sorted(p for p in Path(recording.path).iterdir()
                         if p.is_file() and (p.name == ROSBAG2_METADATA or p.suffix.lower() in (".db3", ".mcap", ".zstd")))
    else:
        members = pcd_frames_in(recording.path)
        poses = Path(recording.path) / POSES_NAME
        if poses.is_file():
            members.append(poses)
    for frame in members:
        digest.update(f"{frame.name}\0{hash_file(frame, algorithm)}\n".encode())
        size += frame.stat().st_size
    return f"{algorithm}:{digest.hexdigest()}", size


def config_hash(config: Mapping[str, Any]) -> str:
    """``"blake2b:<hex>"`` of the canonical JSON of ``config`` (sorted keys, no whitespace).

    ``config`` holds everything that changes a recording's outputs: segmentation and descriptor
    parameters, the model file's content hash, the processor, the output format version.
    """
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "blake2b:" + hashlib.blake2b(canonical.encode(), digest_size=32).hexdigest()


@dataclasses.dataclass
class CatalogRow:
    """One recording's entry in the catalog. Times are UTC; durations in seconds."""

    input_path: str
    kind: str
    input_hash: str
    input_bytes: int
    config_hash: str
    status: str
    error_type: str | None
    error: str | None
    output_dir: str | None  # relative to the batch's output folder, POSIX separators
    frames: int
    segments: int
    objects: int
    started_at: _dt.datetime
    finished_at: _dt.datetime
    seconds_total: float
    seconds_read: float
    seconds_process: float
    seconds_write: float
    run_id: str
    worker: str
    occlude_version: str


def catalog_schema():  # -> pyarrow.Schema (pyarrow imported lazily)
    """The catalog's Arrow schema (column order as in :class:`CatalogRow`)."""
    import pyarrow as pa

    ts = pa.timestamp("us", tz="UTC")
    types = {
        "input_bytes": pa.int64(),
        "frames": pa.int64(),
        "segments": pa.int64(),
        "objects": pa.int64(),
        "started_at": ts,
        "finished_at": ts,
        "seconds_total": pa.float64(),
        "seconds_read": pa.float64(),
        "seconds_process": pa.float64(),
        "seconds_write": pa.float64(),
    }
    return pa.schema(
        [
            pa.field(f.name, types.get(f.name, pa.string()), nullable=f.name in ("error_type", "error", "output_dir"))
            for f in dataclasses.fields(CatalogRow)
        ]
    )


class Catalog:
    """The catalog of one batch output folder: load, look up, record (upsert + atomic rewrite).

    Only one process (the batch's parent) writes it. Rows are kept sorted by ``input_path`` so
    that the same work gives the same table.
    """

    def __init__(self, out_dir: str | os.PathLike[str]) -> None:
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / CATALOG_NAME
        self._rows: dict[str, CatalogRow] = {}
        if self.path.exists():
            for row in read_catalog(self.path):
                self._rows[row.input_path] = row

    def __len__(self) -> int:
        return len(self._rows)

    def get(self, input_path: str) -> CatalogRow | None:
        return self._rows.get(input_path)

    def rows(self) -> list[CatalogRow]:
        return [self._rows[k] for k in sorted(self._rows)]

    def record(self, row: CatalogRow) -> None:
        """Add or replace ``row`` (keyed by input path) and rewrite the file atomically."""
        self._rows[row.input_path] = row
        self.write()

    def write(self) -> None:
        import pyarrow.parquet as pq

        table = rows_to_table(self.rows())
        with atomic_write(self.path, "wb") as handle:
            pq.write_table(table, handle)


def rows_to_table(rows: Iterable[CatalogRow]):  # -> pyarrow.Table
    """Catalog rows as an Arrow table with :func:`catalog_schema`."""
    import pyarrow as pa

    schema = catalog_schema()
    rows = list(rows)
    columns = {name: [getattr(r, name) for r in rows] for name in schema.names}
    return pa.Table.from_pydict(columns, schema=schema)


def read_catalog(path: str | os.PathLike[str]) -> list[CatalogRow]:
    """Rows of a catalog file; :class:`InputError` if it is not a catalog this version reads."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable catalog (Parquet): {exc}") from exc
    expected = catalog_schema()
    missing = [n for n in expected.names if n not in table.column_names]
    if missing:
        raise InputError(path, f"not an occlude batch catalog: missing columns {', '.join(missing)}")
    table = table.select(expected.names).cast(expected)
    return [CatalogRow(**record) for record in table.to_pylist()]
