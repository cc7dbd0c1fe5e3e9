"""Process-level resources for the ``img2prog`` command: memory tuning and the cores
this process may use.

glibc's malloc hands large freed blocks back to the OS and faults them in again on the
next allocation; a batched execution that allocates an 8 MB grid per call then spends
most of its time in page faults (``img2prog bench executor``: 16-27k shapes/s with the
default thresholds, 41-68k with them raised).  The command raises them for its own
process; library users can call :func:`keep_freed_memory` or set
``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` themselves.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

__all__ = ["keep_freed_memory", "usable_cores"]

_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
_M_MMAP_THRESHOLD = -3
_KEEP = 1 << 30  # 1 GiB: blocks up to this size come from, and go back to, the heap


def keep_freed_memory() -> bool:
    """Ask glibc to keep freed memory for reuse (no-op elsewhere, or when the user set
    the thresholds in the environment).  Returns whether it changed anything."""
    if any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")):
        return False
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to tune
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _KEEP)) and bool(mallopt(_M_TRIM_THRESHOLD, _KEEP))


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
