"""Keep freed memory mapped: glibc ``malloc`` settings for a DEM run (ARCHITECTURE.md, "Memory at rebuilds").

A neighbour rebuild frees and reallocates most per-body and per-pair arrays (ghost rows dropped
and appended, bodies migrated and sorted, the pair list and its history rebuilt). With glibc's
defaults, arrays above the dynamic ``mmap`` threshold are unmapped when freed and the top of the
heap is trimmed, so every rebuild maps its memory afresh and takes a page fault for each 4 KiB
page it touches (until 2026-12-18 pardem even fixed the threshold at 128 KiB, to return freed
arrays to the system). On a 98 500-sphere rank that was about 40 000 faults per rebuild, a third
of the rebuild's time (benchmarks/HISTORY.md, "Session 7"). Two settings keep the pages:

* ``M_MMAP_THRESHOLD`` fixed at glibc's largest value (32 MiB on 64-bit): blocks up to that size
  come from the heap, and the threshold no longer adapts;
* ``M_TRIM_THRESHOLD`` at 2 GiB: freed memory at the top of the heap is kept for reuse.

The resident size then stays at its high-water mark between rebuilds. The high-water mark per
particle: 868 B against 867 B with the 128 KiB threshold (``bench_throughput.py --memory-only``,
incremental); over 100 forced rebuilds of a 19 700-sphere bed 858 B against 826 B, flat from
rebuild to rebuild. Applied when pardem is imported; ``PARDEM_MALLOC_TUNING=0`` (glibc's defaults)
or a user's own ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` turn it off. Other C
libraries (musl, macOS) are left alone.
"""
from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD = -1            # glibc malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_MAX = 32 * 1024 * 1024      # glibc's upper bound on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX)
TRIM_THRESHOLD = 2 ** 31 - 1               # mallopt takes an int

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Apply the settings above (first call only); True when they are in effect."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if (os.environ.get("PARDEM_MALLOC_TUNING", "1") == "0" or not sys.platform.startswith("linux")
            or "MALLOC_MMAP_THRESHOLD_" in os.environ or "MALLOC_TRIM_THRESHOLD_" in os.environ):
        return False
    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):      # not glibc
            return False
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _applied = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) == 1 and
                    mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1)
    return _applied
