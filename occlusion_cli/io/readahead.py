"""Reading frames ahead of their processing, on a second thread.

Reading a frame is mostly work that releases the GIL: zstd or LZF decompression, the CRC of a
chunk, the compiled column and record passes, file reads. A thread that reads the next frames
while the current one is classified therefore overlaps the two on a second CPU (a simulated
VGA recording: 6-10 ms of a frame's 30). On one CPU it gains nothing and costs little (the
reader waits on a full queue), so :func:`default_depth` turns it on only where the reader has
a CPU the processing thread is not pinned to. ``cpus`` pins the reader thread alone (Linux
affinity is per thread): a batch worker pinned to its own CPU reads on the CPUs no worker
holds. The frame commands (``segment``, ``classify``) read their inputs through it too
(:func:`occlusion_cli.cli.frame_inputs.iter_input_frames`).

:class:`ReadAhead` keeps the source's order and its errors: the items come out as the source
yields them, and an exception the source raises is raised by the consumer's ``next`` at the
same place in the sequence (after the items before it), with its own traceback. The source
is iterated, and closed, on the reader thread only.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Collection, Iterable, Iterator
from typing import Generic, TypeVar

__all__ = ["DEFAULT_DEPTH", "ReadAhead", "default_depth"]

T = TypeVar("T")

#: Frames read ahead by default: one to hand over while the next is read (a VGA frame is
#: 5-10 MB in memory, so a few are cheap).
DEFAULT_DEPTH = 2
# How often a reader blocked on a full queue looks whether the consumer has gone.
_POLL_S = 0.05


def default_depth(reader_cpus: Collection[int] | None = None) -> int:
    """:data:`DEFAULT_DEPTH` where reading ahead can overlap, else 0 (off): with
    ``reader_cpus`` (the CPUs the reader would be pinned to), when there is one; without, when
    the calling thread may run on more than one CPU."""
    if reader_cpus is not None:
        return DEFAULT_DEPTH if len(reader_cpus) else 0
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cpus = os.cpu_count() or 1
    return DEFAULT_DEPTH if cpus > 1 else 0


class _Raised:
    """An exception of the source, carried to the consumer."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


_END = object()


class ReadAhead(Generic[T], Iterator[T]):
    """Iterate ``source`` on a daemon thread, at most ``depth`` (>= 1) items ahead of the
    consumer (see the module doc), the thread pinned to ``cpus`` when given (non-empty; where
    the platform has CPU affinity). Use as a context manager, or call :meth:`close`, so that a
    consumer that stops early also stops (and closes) the source."""

    def __init__(self, source: Iterable[T], depth: int = DEFAULT_DEPTH, cpus: Collection[int] | None = None) -> None:
        if depth < 1:
            raise ValueError(f"read-ahead depth must be >= 1, got {depth}")
        self._cpus = set(cpus) if cpus else None
        self._queue: queue.Queue[object] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(target=self._read, args=(source,), name="occlude-read-ahead", daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        """Hand ``item`` over; False when the consumer closed first."""
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _read(self, source: Iterable[T]) -> None:
        if self._cpus is not None and hasattr(os, "sched_setaffinity"):
            try:  # this thread only (Linux affinity is per thread)
                os.sched_setaffinity(0, self._cpus)
            except OSError:  # a CPU taken away meanwhile: read wherever the thread runs
                pass
        iterator: Iterator[T] | None = None
        try:
            iterator = iter(source)
            while not self._stop.is_set():
                if not self._put(next(iterator)):
                    return
        except StopIteration:
            self._put(_END)
        except BaseException as exc:  # noqa: BLE001 - every error goes to the consumer, whose next raises it
            self._put(_Raised(exc))
        finally:
            close = getattr(iterator, "close", None)
            if close is not None:  # a generator's cleanup (its open files) runs here, where it ran
                try:
                    close()
                except Exception:  # noqa: BLE001 - the consumer has its result or its error already
                    pass

    def __iter__(self) -> ReadAhead[T]:
        return self

    def __next__(self) -> T:
        if self._done:
            raise StopIteration
        item = self._queue.get()
        if item is _END:
            self._done = True
            self._thread.join()
            raise StopIteration
        if isinstance(item, _Raised):
            self._done = True
            self._thread.join()
            raise item.exc
        return item  # type: ignore[return-value]

    def close(self) -> None:
        """Stop reading and wait for the reader to finish (it closes the source)."""
        self._done = True
        self._stop.set()
        while self._thread.is_alive():
            try:  # make room for a reader blocked on a full queue
                self._queue.get_nowait()
            except queue.Empty:
                pass
            self._thread.join(timeout=_POLL_S)

    def __enter__(self) -> ReadAhead[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
