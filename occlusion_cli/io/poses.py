"""The poses table: one row per recorded frame, a CSV a user can write by hand.

Columns (header row required, order free, extra columns ignored):

- ``frame``: the frame's file name, relative to the table's folder (e.g. ``000012.pcd``).
- ``stamp_ns``: acquisition time, integer nanoseconds, strictly increasing down the table.
- ``x``, ``y``: robot position in the world frame, metres; ``yaw``: heading, radians (ccw).
- ``v``, ``omega`` (optional): the commands logged at that frame, m/s and rad/s. A cell may be
  empty when nothing was logged for that frame.

The unit-suffixed spellings ``x_m``, ``y_m``, ``yaw_rad``, ``v_mps``, ``omega_rps`` are accepted
as aliases (the simulator writes them). Blank lines and lines starting with ``#`` are skipped. Every bad value is a :class:`PosesError`
naming the file and the row (1-based line number of the CSV).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from occlusion_cli.errors import PosesError
from occlusion_cli.io.atomic import atomic_write_text

REQUIRED = ("frame", "stamp_ns", "x", "y", "yaw")
OPTIONAL = ("v", "omega")
ALIASES = {"x_m": "x", "y_m": "y", "yaw_rad": "yaw", "v_mps": "v", "omega_rps": "omega"}


@dataclasses.dataclass
class PosesTable:
    """A poses table in memory.

    - ``frames``: list of T file names (empty when the table has no ``frame`` column);
      ``stamps_ns``: (T,) int64.
    - ``poses``: (T, 3) float64 (x_m, y_m, yaw_rad), world frame.
    - ``v``, ``omega``: (T,) float64 logged commands (NaN where a cell was empty), or None when
      the column is absent.
    """

    frames: list[str]
    stamps_ns: np.ndarray
    poses: np.ndarray
    v: np.ndarray | None = None
    omega: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        n = len(self.stamps_ns)
        self.frames = list(self.frames)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 3)
        if len(self.frames) not in (0, n) or len(self.poses) != n:
            raise ValueError(f"frames, stamps and poses must have the same length ({n})")
        for name in OPTIONAL:
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.float64).reshape(-1)
                if len(value) != n:
                    raise ValueError(f"{name} must have length {n}")
                setattr(self, name, value)

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def has_commands(self) -> bool:
        return self.v is not None and self.omega is not None


def _number(path: Path, line: int, column: str, text: str, integer: bool = False) -> float | int:
    text = text.strip()
    try:
        value: float | int = int(text) if integer else float(text)
    except ValueError:
        kind = "an integer" if integer else "a number"
        raise PosesError(path, f"row {line}: column {column!r} must be {kind}, got {text!r}") from None
    if not integer and not math.isfinite(value):
        raise PosesError(path, f"row {line}: column {column!r} must be finite, got {text!r}")
    return value


def read_poses(path: str | os.PathLike[str], require_frame: bool = True) -> PosesTable:
    """Read a poses CSV (see the module docstring); :class:`PosesError` on any bad content.

    With ``require_frame=False`` a table without a ``frame`` column is accepted and its
    ``frames`` list is empty (the caller pairs rows with files some other way).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PosesError(path, "no such poses file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PosesError(path, f"cannot read: {exc}") from None
    rows = [
        (number, row)
        for number, row in enumerate(csv.reader(io.StringIO(text)), start=1)
        if row and any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#")
    ]
    if not rows:
        raise PosesError(path, f"empty poses table (need a header with {', '.join(REQUIRED)})")
    header = [ALIASES.get(cell.strip(), cell.strip()) for cell in rows[0][1]]
    duplicated = sorted({h for h in header if header.count(h) > 1 and h in REQUIRED + OPTIONAL})
    if duplicated:
        raise PosesError(path, f"column(s) given twice (alias and name?): {', '.join(duplicated)}")
    needed = REQUIRED if require_frame else REQUIRED[1:]
    has_frame = "frame" in header
    missing = [name for name in needed if name not in header]
    if missing:
        raise PosesError(path, f"missing column(s) {', '.join(missing)} (header: {', '.join(header)})")
    index = {name: header.index(name) for name in REQUIRED + OPTIONAL if name in header}
    frames: list[str] = []
    stamps: list[int] = []
    poses: list[tuple[float, float, float]] = []
    commands: dict[str, list[float]] = {name: [] for name in OPTIONAL if name in index}
    for line, row in rows[1:]:
        if len(row) < len(header):
            raise PosesError(path, f"row {line}: {len(row)} cells, the header has {len(header)}")
        frame = row[index["frame"]].strip() if has_frame else ""
        if has_frame and not frame:
            raise PosesError(path, f"row {line}: empty frame name")
        stamp = int(_number(path, line, "stamp_ns", row[index["stamp_ns"]], integer=True))
        if stamps and stamp <= stamps[-1]:
            raise PosesError(path, f"row {line}: stamp_ns {stamp} is not after the previous row's {stamps[-1]}")
        if has_frame:
            frames.append(frame)
        stamps.append(stamp)
        poses.append(tuple(float(_number(path, line, c, row[index[c]])) for c in ("x", "y", "yaw")))  # type: ignore[arg-type]
        for name, values in commands.items():
            cell = row[index[name]].strip()
            values.append(math.nan if cell == "" else float(_number(path, line, name, cell)))
    if not stamps:
        raise PosesError(path, "the poses table has a header but no rows")
    return PosesTable(
        frames=frames,
        stamps_ns=np.array(stamps, dtype=np.int64),
        poses=np.array(poses, dtype=np.float64),
        v=np.array(commands["v"]) if "v" in commands else None,
        omega=np.array(commands["omega"]) if "omega" in commands else None,
    )


def _cell(value: float) -> str:
    # repr gives the shortest string that reads back to the same float: lossless round trip.
    return "" if math.isnan(value) else repr(float(value))


def _extra_cell(value: str | float) -> str:
    return value if isinstance(value, str) else _cell(value)


def write_poses(
    path: str | os.PathLike[str],
    table: PosesTable,
    extra_columns: Mapping[str, Sequence[str | float]] | None = None,
) -> None:
    """Write ``table`` as CSV atomically (floats written losslessly).

    ``extra_columns``: more columns after the table's own, name -> one cell per row (floats
    written losslessly, strings as they are); :func:`read_poses` ignores them.
    """
    extra = dict(extra_columns or {})
    for name, cells in extra.items():
        if len(cells) != len(table):
            raise ValueError(f"extra column {name!r} has {len(cells)} cells for {len(table)} rows")
    named = bool(table.frames)
    header = list(REQUIRED if named else REQUIRED[1:]) + [name for name in OPTIONAL if getattr(table, name) is not None]
    header += list(extra)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for i in range(len(table)):
        row = ([table.frames[i]] if named else []) + [str(int(table.stamps_ns[i]))]
        row += [_cell(v) for v in table.poses[i]]
        for name in OPTIONAL:
            values = getattr(table, name)
            if values is not None:
                row.append(_cell(values[i]))
        row += [_extra_cell(cells[i]) for cells in extra.values()]
        writer.writerow(row)
    atomic_write_text(path, buffer.getvalue())
