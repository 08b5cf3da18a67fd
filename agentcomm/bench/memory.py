"""Keeping freed memory in the process for the in-process sweep (issue 14).

A sweep step allocates and frees arrays of a few MB (the handed copies of every link of a
batch, their fused views).  glibc's allocator serves blocks that large with ``mmap`` or gives
the top of its heap back to the kernel once a few of them are freed, so the next step faults
the same pages in again and the kernel zeroes them: 30 000 page faults and up to a tenth of
the sweep's CPU time.  :func:`keep_freed_memory` raises both thresholds once per process, so
freed blocks are reused; the memory then stays with the process (the sweep's peak, ~130 MB).
Elsewhere (musl, macOS, Windows) it does nothing.  No results change: only where memory
comes from.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

#: mallopt parameters (glibc malloc.h) and the values set.
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD = 32 * 1024 * 1024   # glibc's largest (HEAP_MAX_SIZE / 2 on 64-bit)
TRIM_THRESHOLD = 1024 * 1024 * 1024

_done = False


def keep_freed_memory() -> bool:
    """Make glibc keep freed blocks of up to 32 MB for reuse; True when it was set."""
    global _done
    if _done:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc: its own allocator keeps its own policy
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    log.debug("allocator keeps freed blocks: %s", _done)
    return _done
