"""Process-wide settings that the `occlude` command (and each batch worker) applies to itself.

Only the owner of a process should change them, so the library never calls this on import;
the command line does at start, the batch pool's initializer does in each worker, and a
program that uses the library for many frames may call :func:`keep_freed_memory` itself.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["keep_freed_memory"]

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# Frame-sized arrays (a VGA frame's points in float64 are 7.4 MB) stay in the heap below this,
_MMAP_THRESHOLD_BYTES = 64 << 20
# and freed memory goes back to the system only when this much lies free at the heap's top.
_TRIM_THRESHOLD_BYTES = 256 << 20

_applied = False


def keep_freed_memory() -> bool:
    """Keep freed memory for the next frame instead of returning it to the system.

    Each frame allocates and frees tens of frame-sized arrays; by default glibc gives large
    ones back (mmap, or a trim of the heap top) and the next frame's arrays fault fresh, zeroed
    pages in again: 2,000-2,600 page faults a VGA frame, up to 8 ms of a 48 ms frame
    (docs/performance.md). Raising the mmap and trim thresholds makes them reuse the heap; the
    peak memory is the same, it is only released later. glibc (Linux) only; elsewhere, and if
    the call fails, nothing changes. Returns whether the setting is in effect.
    """
    global _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _applied = bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES))
    return _applied
