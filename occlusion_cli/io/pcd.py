"""Reading and writing PCL's PCD files (ascii, binary and binary_compressed) as PointClouds.

The format follows PCL's ``pcd_io.cpp`` (v0.7): a text header (``VERSION``, ``FIELDS``,
``SIZE``, ``TYPE``, ``COUNT``, ``WIDTH``, ``HEIGHT``, ``VIEWPOINT``, ``POINTS``, ``DATA``) and
then the data, as text rows (``ascii``), packed little-endian records (``binary``, one record
per point: array of structures) or LZF-compressed columns (``binary_compressed``: uint32
compressed size, uint32 uncompressed size, then LZF data that expands to every field's values
for all points, one field after another).

Mapping to :class:`~occlusion_cli.cloud.PointCloud` (see docs/pcd.md):

- ``x y z`` -> ``points`` (float32 when all three are F4, else float64);
- ``rgb`` / ``rgba`` (F4 float-packed or U4, 0xAARRGGBB) -> ``colors`` uint8 (N, 3); the alpha
  byte of ``rgba`` goes to ``fields["alpha"]`` (uint8) so that it round-trips;
- ``normal_x normal_y normal_z`` -> ``normals``;
- every other field -> ``fields[name]`` in its source dtype, shape (N,) or (N, COUNT);
- fields named ``_`` (PCL's padding) are dropped;
- ``HEIGHT > 1`` -> ``shape = (HEIGHT, WIDTH)``; ``VIEWPOINT tx ty tz qw qx qy qz`` ->
  ``sensor_pose`` (4, 4).

Every problem with a file raises :class:`~occlusion_cli.errors.PCDError` naming the file. Sizes
are checked against the file's length before anything is allocated, so a header that claims
10^12 points fails at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import re
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, BinaryIO, Literal

import numpy as np

from occlusion_cli import _kernels
from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import PCDError
from occlusion_cli.io import lzf
from occlusion_cli.io.atomic import atomic_write
from occlusion_cli.io.pointcloud2 import rgb_of_bgra
from occlusion_cli.io.transforms import matrix_to_quaternion, quaternion_to_matrix

Encoding = Literal["ascii", "binary", "binary_compressed"]
ENCODINGS: tuple[str, ...] = ("ascii", "binary", "binary_compressed")

# A header longer than this is not a PCD header (it protects against random bytes without
# newlines); real headers are a few hundred bytes.
MAX_HEADER_BYTES = 1 << 20

_KEYWORDS = (
    "VERSION",
    "FIELDS",
    "COLUMNS",
    "SIZE",
    "TYPE",
    "COUNT",
    "WIDTH",
    "HEIGHT",
    "VIEWPOINT",
    "POINTS",
    "DATA",
)

# (TYPE, SIZE) -> numpy dtype, exactly the combinations PCL's getFieldType accepts.
_DTYPES: dict[tuple[str, int], np.dtype] = {
    ("I", 1): np.dtype("i1"),
    ("I", 2): np.dtype("<i2"),
    ("I", 4): np.dtype("<i4"),
    ("I", 8): np.dtype("<i8"),
    ("U", 1): np.dtype("u1"),
    ("U", 2): np.dtype("<u2"),
    ("U", 4): np.dtype("<u4"),
    ("U", 8): np.dtype("<u8"),
    ("F", 4): np.dtype("<f4"),
    ("F", 8): np.dtype("<f8"),
}

_PAD = "_"
_NORMALS = ("normal_x", "normal_y", "normal_z")
_IDENTITY_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class PCDHeader:
    """A parsed PCD header.

    ``fields``/``sizes``/``types``/``counts`` are parallel tuples in file order (padding
    fields ``_`` included). ``viewpoint`` is PCL's (tx, ty, tz, qw, qx, qy, qz).
    ``header_length`` is the byte offset where the data starts. ``comments``: the text of
    the header's ``#`` lines (without the ``#``), in order. For binary_compressed files
    ``compressed_size``/``uncompressed_size`` are the two uint32 after the header (None for
    other encodings, or when the file ends before them).
    """

    version: str
    fields: tuple[str, ...]
    sizes: tuple[int, ...]
    types: tuple[str, ...]
    counts: tuple[int, ...]
    width: int
    height: int
    viewpoint: tuple[float, ...]
    points: int
    encoding: str
    header_length: int
    compressed_size: int | None = None
    uncompressed_size: int | None = None
    comments: tuple[str, ...] = ()

    @property
    def point_step(self) -> int:
        """Bytes per point in the binary (AoS) layout, padding included."""
        return sum(s * c for s, c in zip(self.sizes, self.counts, strict=True))

    @property
    def dtypes(self) -> tuple[np.dtype, ...]:
        """The numpy dtype of each field (little-endian)."""
        return tuple(_DTYPES[(t, s)] for t, s in zip(self.types, self.sizes, strict=True))

    @property
    def is_organized(self) -> bool:
        return self.height > 1

    def field_table(self) -> list[dict[str, object]]:
        """One dict per field (padding excluded): name, type, size, count."""
        return [
            {"name": n, "type": t, "size": s, "count": c}
            for n, t, s, c in zip(self.fields, self.types, self.sizes, self.counts, strict=True)
            if n != _PAD
        ]


# --------------------------------------------------------------------------- header


def _int_value(path: Path, key: str, token: str) -> int:
    if not re.fullmatch(r"[+]?\d+", token):
        raise PCDError(path, f"{key} value {token!r} is not a non-negative integer")
    return int(token)


def _parse_header(path: Path, prefix: bytes, file_size: int) -> PCDHeader:
    """Parse the header at the start of ``prefix`` (the file's first bytes)."""
    if file_size == 0 or not prefix:
        raise PCDError(path, "empty file (not a PCD file)")
    entries: dict[str, list[str]] = {}
    pos = 0
    header_length = -1
    first_keyword_seen = False
    comments: list[str] = []
    while pos < len(prefix):
        end = prefix.find(b"\n", pos)
        if end < 0:
            break
        raw_line = prefix[pos:end]
        line_start = pos
        pos = end + 1
        try:
            line = raw_line.decode("ascii")
        except UnicodeDecodeError:
            raise PCDError(
                path, f"header line at byte {line_start} is not ASCII text (not a PCD file?)"
            ) from None
        tokens = line.split()
        if tokens and tokens[0].startswith("#"):
            comments.append(line.strip()[1:].strip())
            continue
        if not tokens:
            continue
        key = tokens[0].upper()
        if key not in _KEYWORDS:
            what = "an unknown header line" if first_keyword_seen else "not a PCD header"
            raise PCDError(path, f"{what}: {line.strip()[:60]!r}")
        first_keyword_seen = True
        if key == "COLUMNS":  # pre-0.7 spelling of FIELDS
            key = "FIELDS"
        if key in entries:
            raise PCDError(path, f"header has {key} twice")
        entries[key] = tokens[1:]
        if key == "DATA":
            header_length = pos
            break
    if header_length < 0:
        if not first_keyword_seen:
            raise PCDError(path, "not a PCD file (no PCD header found)")
        if len(prefix) >= MAX_HEADER_BYTES:
            raise PCDError(path, f"no DATA line in the first {MAX_HEADER_BYTES} bytes")
        raise PCDError(path, "header ends without a DATA line (truncated or not a PCD file)")

    names = entries.get("FIELDS")
    if not names:
        raise PCDError(path, "header has no FIELDS")
    n_fields = len(names)
    seen: set[str] = set()
    for name in names:
        if name != _PAD and name in seen:
            raise PCDError(path, f"field {name!r} appears twice in FIELDS")
        seen.add(name)

    def per_field(key: str, default: list[str] | None) -> list[str]:
        values = entries.get(key)
        if values is None:
            if default is None:
                raise PCDError(path, f"header has no {key}")
            return default
        if len(values) != n_fields:
            raise PCDError(path, f"{key} has {len(values)} entries but FIELDS has {n_fields}")
        return values

    # PCL defaults missing SIZE/TYPE to F4 (old files) and missing COUNT to 1.
    sizes = [_int_value(path, "SIZE", v) for v in per_field("SIZE", ["4"] * n_fields)]
    types = [v.upper() for v in per_field("TYPE", ["F"] * n_fields)]
    counts = [_int_value(path, "COUNT", v) for v in per_field("COUNT", ["1"] * n_fields)]
    for name, t, s in zip(names, types, sizes, strict=True):
        if t not in ("F", "I", "U"):
            raise PCDError(path, f"field {name!r} has unknown TYPE {t!r} (expected F, I or U)")
        if (t, s) not in _DTYPES:
            allowed = "4 or 8" if t == "F" else "1, 2, 4 or 8"
            raise PCDError(path, f"field {name!r} has TYPE {t} with SIZE {s} (allowed: {allowed})")

    def single_int(key: str) -> int | None:
        values = entries.get(key)
        if values is None:
            return None
        if len(values) != 1:
            raise PCDError(path, f"{key} must have one value, got {' '.join(values)!r}")
        return _int_value(path, key, values[0])

    width = single_int("WIDTH")
    height = single_int("HEIGHT")
    points = single_int("POINTS")
    if points is None:
        # PCL requires POINTS; we accept its absence when WIDTH gives the count.
        if width is None:
            raise PCDError(path, "header has neither POINTS nor WIDTH")
        points = width * (1 if height is None else height)
    if width is None and height is None:
        width, height = points, 1
    elif height is None:
        height = 1
    elif width is None:
        raise PCDError(path, f"header gives HEIGHT {height} but no WIDTH")
    assert width is not None and height is not None
    if width * height != points:
        raise PCDError(path, f"POINTS {points} != WIDTH {width} x HEIGHT {height}")

    viewpoint: tuple[float, ...] = _IDENTITY_VIEWPOINT
    if "VIEWPOINT" in entries:
        vp = entries["VIEWPOINT"]
        if len(vp) != 7:
            raise PCDError(path, f"VIEWPOINT needs 7 values (tx ty tz qw qx qy qz), got {len(vp)}")
        try:
            viewpoint = tuple(float(v) for v in vp)
        except ValueError:
            raise PCDError(path, f"VIEWPOINT has a non-numeric value: {' '.join(vp)!r}") from None
        if not all(math.isfinite(v) for v in viewpoint):
            raise PCDError(path, f"VIEWPOINT is not finite: {' '.join(vp)!r}")
        if not any(viewpoint[3:]):
            raise PCDError(path, "VIEWPOINT quaternion (qw qx qy qz) is zero")

    data = entries["DATA"]
    if len(data) != 1 or data[0].lower() not in ENCODINGS:
        raise PCDError(
            path,
            f"unknown DATA encoding {' '.join(data)!r} (expected one of {', '.join(ENCODINGS)})",
        )
    encoding = data[0].lower()

    version_tokens = entries.get("VERSION", [])
    version = version_tokens[0] if version_tokens else ""

    # PCL drops fields whose COUNT is 0 (they occupy no bytes).
    keep = [i for i in range(n_fields) if counts[i] > 0]
    compressed_size = uncompressed_size = None
    if encoding == "binary_compressed" and len(prefix) >= header_length + 8:
        compressed_size, uncompressed_size = (
            int(v) for v in np.frombuffer(prefix, "<u4", count=2, offset=header_length)
        )
    return PCDHeader(
        version=version,
        fields=tuple(names[i] for i in keep),
        sizes=tuple(sizes[i] for i in keep),
        types=tuple(types[i] for i in keep),
        counts=tuple(counts[i] for i in keep),
        width=width,
        height=height,
        viewpoint=viewpoint,
        points=points,
        encoding=encoding,
        header_length=header_length,
        compressed_size=compressed_size,
        uncompressed_size=uncompressed_size,
        comments=tuple(comments),
    )


def _open(path: str | os.PathLike[str] | IO[bytes]) -> tuple[Path, BinaryIO, int, bool]:
    """(name, handle, size, whether we own the handle) of a path or a binary stream."""
    if not isinstance(path, (str, os.PathLike)):
        name = Path(str(getattr(path, "name", "") or "<stream>"))
        try:
            start = path.tell()
            size = path.seek(0, io.SEEK_END) - start
            path.seek(start)
        except (OSError, io.UnsupportedOperation):
            raise PCDError(name, "the stream is not seekable (give a file or a BytesIO)") from None
        return name, path, size, False  # type: ignore[return-value]
    p = Path(path)
    try:
        handle = open(p, "rb")
    except FileNotFoundError:
        raise PCDError(p, "no such file") from None
    except IsADirectoryError:
        raise PCDError(p, "is a directory, not a PCD file") from None
    except OSError as exc:
        raise PCDError(p, f"cannot open: {exc.strerror or exc}") from None
    size = os.fstat(handle.fileno()).st_size
    return p, handle, size, True


@contextlib.contextmanager
def _opened(path: str | os.PathLike[str] | IO[bytes]) -> Iterator[tuple[Path, BinaryIO, int]]:
    name, handle, size, owned = _open(path)
    start = handle.tell() if not owned else 0
    try:
        yield name, handle, size
    finally:
        if owned:
            handle.close()
        else:
            handle.seek(start)


def read_pcd_header(path: str | os.PathLike[str] | IO[bytes]) -> PCDHeader:
    """Parse only the header of the PCD file at ``path`` (a path or a seekable binary
    stream; reads at most 1 MiB)."""
    with _opened(path) as (p, handle, size):
        prefix = handle.read(MAX_HEADER_BYTES)
    header = _parse_header(p, prefix, size)
    _check_data_length(p, header, size - header.header_length)
    return header


def _check_data_length(path: Path, header: PCDHeader, available: int) -> None:
    """PCDError when the binary data the header announces cannot fit in the ``available``
    bytes after it (a truncated file), checked before anything is allocated or read."""
    if header.encoding == "binary":
        needed = header.points * header.point_step
        if needed > available:
            raise PCDError(
                path,
                f"truncated data: {header.points} points of {header.point_step} bytes need "
                f"{needed} bytes, the file has {available} after the header",
            )
    elif header.encoding == "binary_compressed":
        if available < 8:
            raise PCDError(path, "truncated data: binary_compressed file ends before its size words")
        if header.compressed_size is not None and header.compressed_size > available - 8:
            raise PCDError(
                path,
                f"truncated data: {header.compressed_size} compressed bytes announced, the file has "
                f"{available - 8} after the header",
            )


# --------------------------------------------------------------------------- reading


def read_pcd(path: str | os.PathLike[str] | IO[bytes]) -> PointCloud:
    """Read the PCD file at ``path`` (a path or a seekable binary stream, read from its
    current position) into a :class:`PointCloud` (mapping: see module doc).

    Raises :class:`PCDError` naming the file for anything malformed: not a PCD header, bad
    TYPE/SIZE, POINTS != WIDTH x HEIGHT, truncated data, corrupt LZF data, ascii rows with
    the wrong number of values, or a cloud without x y z.
    """
    with _opened(path) as (p, handle, size):
        origin = handle.tell()
        prefix = handle.read(MAX_HEADER_BYTES)
        header = _parse_header(p, prefix, size)
        handle.seek(origin + header.header_length)
        available = size - header.header_length
        _check_data_length(p, header, available)
        if header.encoding == "binary":
            columns = _read_binary(p, header, handle)
        elif header.encoding == "binary_compressed":
            columns = _read_compressed(p, header, handle, available)
        else:
            columns = _read_ascii(p, header, handle, available)
    return _to_cloud(p, header, columns)


def _read_exact(path: Path, handle: BinaryIO, n: int, what: str) -> bytes:
    data = handle.read(n)
    if len(data) != n:
        raise PCDError(path, f"truncated {what}: expected {n} bytes, file has {len(data)}")
    return data


def _read_binary(path: Path, header: PCDHeader, handle: BinaryIO) -> dict[str, np.ndarray]:
    n = header.points
    raw = _read_exact(path, handle, n * header.point_step, "binary data")  # length checked already
    record = np.dtype(
        {
            "names": [f"f{i}" for i in range(len(header.fields))],
            "formats": [
                (dt, (c,)) if c > 1 else dt
                for dt, c in zip(header.dtypes, header.counts, strict=True)
            ],
            "offsets": list(
                np.cumsum([0] + [s * c for s, c in zip(header.sizes, header.counts, strict=True)])[
                    :-1
                ]
            ),
            "itemsize": header.point_step,
        }
    )
    table = np.frombuffer(raw, dtype=record, count=n)
    columns: dict[str, np.ndarray] = {}
    for i, name in enumerate(header.fields):
        if name != _PAD:
            columns[name] = np.ascontiguousarray(table[f"f{i}"])  # a writable copy
    return columns


def _read_compressed(
    path: Path, header: PCDHeader, handle: BinaryIO, available: int
) -> dict[str, np.ndarray]:
    n = header.points
    compressed_size, uncompressed_size = (
        int(v) for v in np.frombuffer(_read_exact(path, handle, 8, "size words"), "<u4")
    )
    # PCL's layout holds the non-padding fields only, one after another.
    fields = [
        (name, dt, c)
        for name, dt, c in zip(header.fields, header.dtypes, header.counts, strict=True)
        if name != _PAD
    ]
    step = sum(dt.itemsize * c for _, dt, c in fields)
    expected = n * step
    if uncompressed_size != expected:
        raise PCDError(
            path,
            f"binary_compressed data claims {uncompressed_size} uncompressed bytes, but "
            f"{n} points of {step} bytes need {expected}",
        )
    if compressed_size > available - 8:
        raise PCDError(
            path,
            f"truncated data: {compressed_size} compressed bytes announced, the file has "
            f"{available - 8} after the header",
        )
    blob = _read_exact(path, handle, compressed_size, "compressed data")
    try:
        raw = lzf.decompress(blob, expected)
    except lzf.LZFError as exc:
        raise PCDError(path, f"corrupt LZF data: {exc}") from None
    columns: dict[str, np.ndarray] = {}
    offset = 0
    for name, dt, c in fields:
        values = np.frombuffer(raw, dtype=dt, count=n * c, offset=offset)
        offset += n * c * dt.itemsize
        values = values.reshape(n, c) if c > 1 else values
        # read-only views of what _to_cloud copies into the cloud's own arrays; copies of the rest
        columns[name] = values if name in _COPIED_BY_TO_CLOUD else values.copy()
    return columns


# Bytes that can occur in ascii PCD data: digits, signs, the decimal point and exponent, white
# space, and the letters of nan / inf / infinity. Anything else (1_0, 0x10, a stray comma) is
# refused with the row that holds it; Python's own int() and float() would accept 1_0 as 10.
_ASCII_DATA_BYTES = b"0123456789+-.eE \t\n\r\v\fnNaAiIfFtTyY"
_ASCII_STRAY = re.compile(rb"[^0-9+\-.eE \t\n\r\v\fnNaAiIfFtTyY]")
_INF_WORDS = frozenset({"inf", "infinity"})
# ascii data is parsed in blocks of about this many bytes, into arrays sized by the header:
# memory is the file's bytes, the output arrays and one block.
_ASCII_BLOCK_BYTES = 1 << 20


def _read_ascii(
    path: Path, header: PCDHeader, handle: BinaryIO, available: int
) -> dict[str, np.ndarray]:
    """The columns of ascii data. Values are parsed by numpy's C parser, in blocks: floats and
    integers of up to 4 bytes through float64 (exact for them), 8-byte integers as integers
    (exact); a finite-looking value that overflows (1e400, or 3.5e38 in an F4 field), a
    non-integer in an integer field, a wrong number of values or any stray character is a
    PCDError naming the point."""
    n = header.points
    per_row = sum(header.counts)
    # Each value needs at least one character and one separator: check before reading.
    if n * per_row * 2 > available + 1:
        raise PCDError(
            path,
            f"truncated data: {n} ascii rows of {per_row} values cannot fit in the "
            f"{available} bytes after the header",
        )
    raw = handle.read(available)
    while (stray := _ASCII_STRAY.search(raw)) is not None:
        row, token = _ascii_token_at(raw, stray.start())
        if row > n:  # past the last point: PCL ignores what follows, and so do we
            raw = raw[: raw.rfind(b"\n", 0, stray.start()) + 1]
            continue
        byte = raw[stray.start()]
        what = f"non-ASCII byte 0x{byte:02x}" if byte >= 0x80 else f"character {chr(byte)!r}"
        raise PCDError(path, f"ascii point {row}: {token[:40]!r} is not a number ({what})")
    # One parse column per value; the kind each is parsed as, and the field it belongs to.
    parse: list[tuple[str, str]] = []
    fields: list[tuple[str, np.dtype, int, int]] = []  # name, dtype, count, first column
    for name, dt, c in zip(header.fields, header.dtypes, header.counts, strict=True):
        kind = "<f8" if dt.kind == "f" or dt.itemsize <= 4 else ("<i8" if dt.kind == "i" else "<u8")
        fields.append((name, dt, c, len(parse)))
        parse += [(f"c{len(parse) + k}", kind) for k in range(c)]
    record = np.dtype(parse)
    columns = {
        name: np.empty((n, c) if c > 1 else n, dtype=dt) for name, dt, c, _ in fields if name != _PAD
    }
    filled = 0
    for block in _ascii_blocks(raw):
        if filled >= n:
            break  # PCL ignores anything past POINTS rows
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # an empty block warns; that is fine
                rows = np.loadtxt(io.StringIO(block), dtype=record, comments=None, ndmin=1,
                                  max_rows=n - filled)
        except ValueError:
            _raise_ascii_error(path, header, block, filled)
            raise  # _raise_ascii_error always raises; this keeps the type checker sure of it
        take = min(len(rows), n - filled)
        for name, dt, c, first in fields:
            if name == _PAD:
                continue
            values = np.stack([rows[f"c{first + k}"][:take] for k in range(c)], axis=1)
            converted = _convert_ascii(path, name, values, dt, block, filled, first)
            columns[name][filled : filled + take] = converted if c > 1 else converted[:, 0]
        filled += take
        del rows, block
    if filled < n:
        raise PCDError(path, f"truncated data: {filled} ascii rows, header says {n} points")
    return columns


def _ascii_blocks(raw: bytes) -> Iterator[str]:
    """Successive blocks of whole lines of ``raw`` (ASCII checked), as text."""
    pos = 0
    while pos < len(raw):
        end = raw.find(b"\n", min(pos + _ASCII_BLOCK_BYTES, len(raw)))
        end = len(raw) if end < 0 else end + 1
        yield raw[pos:end].decode("ascii")
        pos = end


def _ascii_rows(block: str) -> Iterator[list[str]]:
    """The non-blank rows of a block of ascii data, split into tokens, one at a time."""
    for line in io.StringIO(block):
        tokens = line.split()
        if tokens:
            yield tokens


def _row_tokens(block: str, k: int) -> list[str]:
    """The tokens of the k-th (0-based) non-blank row of a block."""
    for j, tokens in enumerate(_ascii_rows(block)):
        if j == k:
            return tokens
    raise IndexError(k)


def _ascii_token_at(raw: bytes, pos: int) -> tuple[int, str]:
    """(1-based point number, token) of the byte at ``pos`` of the ascii data."""
    line_start = raw.rfind(b"\n", 0, pos) + 1
    row = 1
    scan = 0
    while scan < line_start:  # count the non-blank lines before this one, without splitting all
        nl = raw.find(b"\n", scan, line_start)
        if nl < 0:
            break
        row += bool(raw[scan:nl].strip())
        scan = nl + 1
    start = pos
    while start > line_start and not chr(raw[start - 1]).isspace():
        start -= 1
    end = pos
    while end < len(raw) and not chr(raw[end]).isspace():
        end += 1
    return row, raw[start:end].decode("ascii", "replace")


def _raise_ascii_error(path: Path, header: PCDHeader, block: str, before: int) -> None:
    """Name the first row of ``block`` (after ``before`` earlier rows) that numpy refused."""
    per_row = sum(header.counts)
    kinds = [dt for dt, c in zip(header.dtypes, header.counts, strict=True) for _ in range(c)]
    names = [name for name, c in zip(header.fields, header.counts, strict=True) for _ in range(c)]
    for k, tokens in enumerate(_ascii_rows(block)):
        if before + k >= header.points:
            break
        row = before + k + 1
        if len(tokens) != per_row:
            raise PCDError(path, f"ascii point {row} has {len(tokens)} values, expected {per_row}")
        for token, dt, name in zip(tokens, kinds, names, strict=True):
            if not _ascii_value_ok(token, dt):
                raise PCDError(path, f"ascii point {row}: field {name!r} value {token[:40]!r} is "
                               f"not a valid {dt.name}")
    raise PCDError(path, "ascii data could not be parsed")


def _ascii_value_ok(token: str, dt: np.dtype) -> bool:
    try:
        if dt.kind == "f" or dt.itemsize <= 4:
            float(token)
            return True
        info = np.iinfo(dt)
        return int(info.min) <= int(token) <= int(info.max)
    except ValueError:
        return False


def _convert_ascii(path: Path, name: str, values: np.ndarray, dt: np.dtype, block: str, before: int,
                   first: int) -> np.ndarray:
    """Parsed values (rows, count; the field's values start at column ``first``) -> ``dt``,
    refusing silent overflow, non-integers in integer fields and values outside the type's
    range."""
    if values.dtype.kind == "f":
        inf_rows = np.flatnonzero(np.isinf(values).any(axis=1))
        if len(inf_rows):
            _check_inf_tokens(path, name, inf_rows, block, before, slice(first, first + values.shape[1]))
        if dt.kind == "f":
            return _narrow_float(path, name, values, dt, before)
        with np.errstate(invalid="ignore"):
            not_int = ~np.isfinite(values) | (values != np.floor(values))
        info = np.iinfo(dt)
        outside = ~not_int & ((values < info.min) | (values > info.max))
        for bad, problem in ((not_int, f"is not a valid {dt.name}"), (outside, f"is outside {dt.name}'s range")):
            if bad.any():
                row, col = (int(v) for v in np.argwhere(bad)[0])
                token = _row_tokens(block, row)[first + col]
                raise PCDError(path, f"ascii point {before + row + 1}: field {name!r} value {token[:40]!r} {problem}")
        return values.astype(dt)
    return values.astype(dt)  # 8-byte integers, parsed exactly in their own type


def _check_inf_tokens(path: Path, name: str, rows: np.ndarray, block: str, before: int, cols: slice) -> None:
    """An infinity must be spelled ``inf`` / ``infinity``: 1e400 overflows, it is no infinity."""
    wanted = set(rows.tolist())
    for k, tokens in enumerate(_ascii_rows(block)):
        if k > rows[-1]:
            return
        if k not in wanted:
            continue
        for token in tokens[cols]:
            if _is_overflow(token):
                raise PCDError(path, f"ascii point {before + k + 1}: field {name!r} value {token[:40]!r} "
                               "overflows float64")


def _is_overflow(token: str) -> bool:
    """A number that is not spelled as an infinity but reads as one."""
    if token.lstrip("+-").lower() in _INF_WORDS:
        return False
    try:
        return math.isinf(float(token))
    except ValueError:
        return False


def _narrow_float(path: Path, name: str, values: np.ndarray, dt: np.dtype, before: int = 0) -> np.ndarray:
    """float64 -> ``dt``, refusing finite values that overflow to infinity (no silent inf)."""
    with np.errstate(over="ignore"):
        out = values.astype(dt)
    overflow = np.isinf(out) & np.isfinite(values)
    if overflow.any():
        row = int(np.argwhere(overflow)[0][0])
        raise PCDError(path, f"ascii point {before + row + 1}: field {name!r} value overflows {dt.name}")
    return out


def viewpoint_to_pose(viewpoint: tuple[float, ...]) -> np.ndarray:
    """PCL's VIEWPOINT (tx, ty, tz, qw, qx, qy, qz) -> (4, 4) pose matrix.

    The quaternion is normalised; a zero quaternion raises ValueError.
    """
    tx, ty, tz, qw, qx, qy, qz = viewpoint
    if qw * qw + qx * qx + qy * qy + qz * qz == 0.0:
        raise ValueError("VIEWPOINT quaternion is zero")
    pose = np.eye(4)
    pose[:3, :3] = quaternion_to_matrix((qx, qy, qz, qw))
    pose[:3, 3] = (tx, ty, tz)
    return pose


def pose_to_viewpoint(pose: np.ndarray) -> tuple[float, ...]:
    """(4, 4) rigid pose -> PCL's VIEWPOINT (tx, ty, tz, qw, qx, qy, qz), qw >= 0.

    Raises ValueError if the rotation part is not orthonormal (VIEWPOINT stores rigid poses
    only).
    """
    pose = np.asarray(pose, dtype=np.float64)
    rot = pose[:3, :3]
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise ValueError("sensor_pose is not a rigid transform")
    qx, qy, qz, qw = matrix_to_quaternion(rot)
    t = pose[:3, 3]
    return (float(t[0]), float(t[1]), float(t[2]), qw, qx, qy, qz)


def _color_bytes(path: Path, name: str, values: np.ndarray) -> np.ndarray:
    """(N,) 4-byte rgb/rgba values -> (N, 4) uint8 in memory order B, G, R, A."""
    if values.ndim != 1 or values.dtype.itemsize != 4:
        raise PCDError(path, f"field {name!r} must be one 4-byte value per point (F4 or U4)")
    return np.ascontiguousarray(values).view(np.uint8).reshape(-1, 4)


# Columns that _to_cloud only reads (into new points, colours and normals arrays).
_COPIED_BY_TO_CLOUD = frozenset({"x", "y", "z", "rgb", "rgba", *_NORMALS})


def _to_cloud(path: Path, header: PCDHeader, columns: dict[str, np.ndarray]) -> PointCloud:
    missing = [c for c in ("x", "y", "z") if c not in columns]
    if missing:
        raise PCDError(
            path, f"no {' '.join(missing)} field (fields: {' '.join(columns) or 'none'})"
        )
    xyz = [columns.pop(c) for c in ("x", "y", "z")]
    if any(a.ndim != 1 for a in xyz):
        raise PCDError(path, "x, y and z must have COUNT 1")
    dtype = np.float32 if all(a.dtype == np.float32 for a in xyz) else np.float64
    colors = None
    fields: dict[str, np.ndarray] = {}
    if "rgb" in columns and "rgba" in columns:
        raise PCDError(path, "has both rgb and rgba fields")
    colour = next((name for name in ("rgb", "rgba") if name in columns), None)
    bgra = None if colour is None else _color_bytes(path, colour, columns.pop(colour))
    if dtype == np.float32 and _kernels.available():
        # float32 columns (every PCL frame) and the colour: one compiled pass, the same bytes
        points, colors = _kernels.columns_xyz_rgb(xyz[0], xyz[1], xyz[2], bgra)
    else:
        points = np.empty((header.points, 3), dtype=dtype)
        with np.errstate(invalid="ignore"):  # a signalling NaN widened to float64 is just NaN
            for i, a in enumerate(xyz):
                points[:, i] = a
        colors = None if bgra is None else rgb_of_bgra(bgra)
    if colour == "rgba":
        assert bgra is not None
        if "alpha" in columns:
            raise PCDError(path, "has both rgba and an alpha field")
        fields["alpha"] = bgra[:, 3].copy()

    normals = None
    present = [c for c in _NORMALS if c in columns]
    if present:
        if len(present) != 3:
            absent = [c for c in _NORMALS if c not in columns]
            raise PCDError(path, f"has {' '.join(present)} but not {' '.join(absent)}")
        parts = [columns.pop(c) for c in _NORMALS]
        if any(a.ndim != 1 for a in parts):
            raise PCDError(path, "normal_x, normal_y and normal_z must have COUNT 1")
        ndtype = np.float32 if all(a.dtype == np.float32 for a in parts) else np.float64
        with np.errstate(invalid="ignore"):
            normals = np.stack(parts, axis=1).astype(ndtype, copy=False)

    fields.update(columns)
    try:
        pose = viewpoint_to_pose(header.viewpoint)
    except ValueError as exc:
        raise PCDError(path, str(exc)) from None
    return PointCloud(
        points=points,
        colors=colors,
        normals=normals,
        fields=fields,
        shape=(header.height, header.width) if header.height > 1 else None,
        sensor_pose=pose,
    )


# --------------------------------------------------------------------------- writing


def _pcd_type(path: Path, name: str, dt: np.dtype) -> tuple[str, int]:
    if dt.kind == "f" and dt.itemsize in (4, 8):
        return "F", dt.itemsize
    if dt.kind == "i" and dt.itemsize in (1, 2, 4, 8):
        return "I", dt.itemsize
    if dt.kind == "u" and dt.itemsize in (1, 2, 4, 8):
        return "U", dt.itemsize
    raise PCDError(
        path,
        f"field {name!r} has dtype {dt} which PCD cannot store "
        "(use float32/64 or (u)int8/16/32/64)",
    )


def _layout(path: Path, cloud: PointCloud, encoding: str) -> list[tuple[str, np.ndarray, str]]:
    """Fields to write as (name, values of shape (N, count) little-endian, TYPE)."""
    n = len(cloud)
    out: list[tuple[str, np.ndarray, str]] = []

    def add(name: str, values: np.ndarray) -> None:
        values = np.asarray(values)
        if values.dtype == np.bool_:
            values = values.astype(np.uint8)
        if values.ndim == 1:
            values = values.reshape(n, 1)
        if values.shape[1] == 0:
            raise PCDError(path, f"field {name!r} has zero values per point")
        pcd_type, _ = _pcd_type(path, name, values.dtype)
        out.append(
            (
                name,
                np.ascontiguousarray(values.astype(values.dtype.newbyteorder("<"))),
                pcd_type,
            )
        )

    for i, axis in enumerate("xyz"):
        add(axis, cloud.points[:, i])
    fields = dict(cloud.fields)
    if cloud.colors is not None:
        alpha = fields.get("alpha")
        bgra = np.zeros((n, 4), dtype=np.uint8)
        bgra[:, 0] = cloud.colors[:, 2]
        bgra[:, 1] = cloud.colors[:, 1]
        bgra[:, 2] = cloud.colors[:, 0]
        if alpha is not None and alpha.dtype == np.uint8 and alpha.ndim == 1:
            del fields["alpha"]
            bgra[:, 3] = alpha
            add("rgba", bgra.view("<u4")[:, 0])
        else:
            # PCL's PointXYZRGB: float-packed F4 in binary; ascii writes it as U4 text because
            # some packed colours are NaN floats (as PCL's writer does).
            packed = bgra.view("<u4")[:, 0]
            if encoding == "ascii":
                add("rgb", packed)
            else:
                add("rgb", packed.view("<f4"))
    if cloud.normals is not None:
        for i, name in enumerate(_NORMALS):
            add(name, cloud.normals[:, i])
    for name, values in fields.items():
        if not name or any(ch.isspace() for ch in name) or not name.isascii():
            raise PCDError(path, f"field name {name!r} cannot be written to a PCD header")
        if name == _PAD:
            raise PCDError(path, "field name '_' is PCL's padding and would be dropped on read")
        add(name, values)
    return out


def _header_text(
    cloud: PointCloud, layout: list[tuple[str, np.ndarray, str]], encoding: str, path: Path,
    comments: Sequence[str] = (),
) -> str:
    n = len(cloud)
    height, width = cloud.shape if cloud.shape is not None else (1, n)
    try:
        vp = pose_to_viewpoint(cloud.sensor_pose)
    except ValueError as exc:
        raise PCDError(path, f"cannot write VIEWPOINT: {exc}") from None
    lines = [
        "# .PCD v0.7 - Point Cloud Data file format",
        *(f"# {c}" for c in comments),
        "VERSION 0.7",
        "FIELDS " + " ".join(name for name, _, _ in layout),
        "SIZE " + " ".join(str(v.dtype.itemsize) for _, v, _ in layout),
        "TYPE " + " ".join(t for _, _, t in layout),
        "COUNT " + " ".join(str(v.shape[1]) for _, v, _ in layout),
        f"WIDTH {width}",
        f"HEIGHT {height}",
        "VIEWPOINT " + " ".join(_format_float(v) for v in vp),
        f"POINTS {n}",
        f"DATA {encoding}",
    ]
    return "\n".join(lines) + "\n"


def _format_float(value: float) -> str:
    if value == int(value) and abs(value) < 1e15:
        return str(int(value))
    return repr(float(value))


def write_pcd(
    path: str | os.PathLike[str],
    cloud: PointCloud,
    encoding: Encoding | str = "binary_compressed",
    field_order: Sequence[str] | None = None,
    *,
    comments: Sequence[str] = (),
) -> None:
    """Write ``cloud`` to ``path`` as PCD v0.7, atomically (temp file, then rename).

    Fields written: x y z in the points' dtype; ``rgba`` (U4) when the cloud has colours and
    a uint8 ``fields["alpha"]``, else ``rgb`` (float-packed F4, as PCL's PointXYZRGB);
    normal_x/y/z; then every entry of ``fields`` (COUNT = its second dimension). WIDTH and
    HEIGHT come from ``cloud.shape`` (unorganized: WIDTH N, HEIGHT 1); VIEWPOINT from
    ``cloud.sensor_pose``. ``encoding`` is "binary_compressed" (LZF, as PCL), "binary" or
    "ascii" (floats written with enough digits to read back bit for bit; NaN as ``nan``).
    ``field_order`` (PCD field names, e.g. the FIELDS of the file the cloud was read from):
    those fields come first, in that order, the others after them in the order above; names
    the cloud does not have are ignored. A labeled copy of a file thus keeps its layout, with
    the new fields appended.
    ``comments``: extra ``#`` header lines (one line of ASCII text each; PCL ignores them,
    :func:`read_pcd_header` returns them).
    """
    p = Path(path)
    if encoding not in ENCODINGS:
        raise PCDError(
            p, f"unknown PCD encoding {encoding!r} (expected one of {', '.join(ENCODINGS)})"
        )
    layout = _layout(p, cloud, encoding)
    if field_order is not None:
        rank = {name: i for i, name in enumerate(dict.fromkeys(field_order))}
        layout.sort(key=lambda entry: rank.get(entry[0], len(rank)))  # stable: others keep order
    for c in comments:
        if not c.isascii() or "\n" in c or "\r" in c:
            raise PCDError(p, "a header comment must be one line of ASCII text")
    header = _header_text(cloud, layout, encoding, p, comments).encode("ascii")
    with atomic_write(p, "wb") as handle:
        handle.write(header)
        if encoding == "binary":
            handle.write(_aos_bytes(layout, len(cloud)))
        elif encoding == "binary_compressed":
            soa = b"".join(values.tobytes() for _, values, _ in layout)
            if len(soa) >= 1 << 32:
                raise PCDError(
                    p, f"{len(soa)} bytes exceed binary_compressed's 4 GiB limit; use binary"
                )
            packed = lzf.compress(soa)
            handle.write(np.array([len(packed), len(soa)], dtype="<u4").tobytes())
            handle.write(packed)
        else:
            _write_ascii(handle, layout, len(cloud))


def _aos_bytes(layout: list[tuple[str, np.ndarray, str]], n: int) -> bytes:
    record = np.dtype(
        {
            "names": [f"f{i}" for i in range(len(layout))],
            "formats": [
                (v.dtype, (v.shape[1],)) if v.shape[1] > 1 else v.dtype for _, v, _ in layout
            ],
        }
    )
    table = np.empty(n, dtype=record)
    for i, (_, values, _) in enumerate(layout):
        table[f"f{i}"] = values if values.shape[1] > 1 else values[:, 0]
    return table.tobytes()


def _write_ascii(handle: IO[bytes], layout: list[tuple[str, np.ndarray, str]], n: int) -> None:
    columns: list[list[str]] = []
    for _, values, _ in layout:
        for k in range(values.shape[1]):
            col = values[:, k]
            if col.dtype.kind == "f":
                # repr of the value as a Python float (float64) is exact for float32 and
                # float64, so reading back gives the same bits (NaN payloads excepted).
                columns.append([repr(v) for v in col.astype(np.float64).tolist()])
            else:
                columns.append([str(v) for v in col.tolist()])
    if n == 0:
        return
    chunk = 65536
    for start in range(0, n, chunk):
        rows = zip(*(c[start : start + chunk] for c in columns), strict=True)
        handle.write(("\n".join(" ".join(r) for r in rows) + "\n").encode("ascii"))
