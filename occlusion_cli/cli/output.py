"""Writing results: JSON to stdout for machines, aligned tables for people."""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Iterator, Sequence
from typing import Any

import click
import numpy as np

from occlusion_cli.io.text import to_json

__all__ = ["echo_json", "format_table", "to_json"]


def echo_json(value: Any) -> None:
    """Print ``value`` as JSON on stdout, whole or not at all: the text is built first, then
    written with SIGINT and SIGTERM held back (a Ctrl-C during the write takes effect right
    after it), so an interrupted command never leaves half a document on stdout."""
    text = to_json(value) + "\n"
    with _signals_held():
        click.echo(text, nl=False)
        sys.stdout.flush()


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    held = {signal.SIGINT, signal.SIGTERM}
    try:
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    except (AttributeError, ValueError, OSError):  # not the main thread, or no such call
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain aligned text table (numbers right-aligned)."""

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    text_rows = [[cell(v) for v in row] for row in rows]
    widths = [max([len(h)] + [len(r[i]) for r in text_rows]) for i, h in enumerate(headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    for row, raw in zip(text_rows, rows, strict=True):
        lines.append(
            "  ".join(
                c.rjust(w) if isinstance(v, (int, float, np.number)) else c.ljust(w)
                for c, w, v in zip(row, widths, raw, strict=True)
            )
        )
    return "\n".join(lines)
