"""Glue to the mcap support libraries' decoder factories (mcap-ros1/ros2/protobuf-support)."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from typing import Any

from occlusion_cli.io.messages import Schema


def mcap_schema(schema: Schema) -> Any:
    """The mcap library's Schema record of ``schema`` (what its decoder factories take)."""
    from mcap.records import Schema as McapSchema

    return McapSchema(id=schema.id, name=schema.name, encoding=schema.encoding, data=schema.data)


@contextlib.contextmanager
def silenced() -> Iterator[None]:
    """Swallow what a support library prints (the ROS ones print parse problems of a bad
    schema): the library must not print, stdout carries the CLI's JSON. The exception they
    raise is reported instead."""
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        yield
