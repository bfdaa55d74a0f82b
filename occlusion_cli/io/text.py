"""Tables and results shared by every layer: strict JSON, CSV (and Parquet) with numpy values.

Not-a-number means "not defined" (nothing was seen, no command was logged): JSON has no NaN,
so it becomes ``null``; in CSV it becomes an empty cell, never the text ``nan``. Floats are
written with ``repr`` so that they read back bit for bit.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np


def plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars turned into Python ones and NaN/inf into None."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def to_json(value: Any, *, sort_keys: bool = False) -> str:
    """Strict JSON (indent 2) of ``value``; see :func:`plain`."""
    return json.dumps(plain(value), indent=2, sort_keys=sort_keys, allow_nan=False)


def csv_cell(value: Any) -> Any:
    """One CSV cell: repr for floats (empty when not finite), int for numpy integers."""
    if isinstance(value, (float, np.floating)):
        return repr(float(value)) if math.isfinite(float(value)) else ""
    if isinstance(value, np.integer):
        return int(value)
    return value


def csv_text(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A CSV table (header, then rows; "\\n" line ends) as text, ready for atomic_write_text."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([csv_cell(v) for v in row])
    return buffer.getvalue()


def write_table(path: str | os.PathLike[str], columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Write a table atomically as CSV, or as Parquet when ``path`` ends in ``.parquet``
    (pyarrow; not-defined values, NaN or None, become nulls; pandas, polars and DuckDB read it)."""
    from occlusion_cli.io.atomic import atomic_write, atomic_write_text

    if str(path).endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        data = {name: pa.array([plain(row[i]) for row in rows], from_pandas=True)
                for i, name in enumerate(columns)}
        with atomic_write(path, "wb") as handle:
            pq.write_table(pa.table(data), handle)
    else:
        atomic_write_text(path, csv_text(columns, rows))
