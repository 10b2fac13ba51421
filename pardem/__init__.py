"""pardem: MPI-parallel DEM for cohesive powders (see README.md, ARCHITECTURE.md)."""

__version__ = "0.1.0"


def _fixed_mmap_threshold(threshold: int = 128 * 1024) -> bool:
    """Keep glibc's mmap threshold fixed at ``threshold`` bytes (its default start value).

    glibc raises the threshold each time a large mmapped block is freed, so after the first
    neighbour rebuild the per-pair arrays of later rebuilds come from the heap, whose freed
    pages are not returned: the resident size then grows by up to a third over the live arrays
    (benchmarks/README.md, "Memory"). A fixed threshold keeps large arrays mmapped, so freed
    ones go back to the system. Skipped where the user set ``MALLOC_MMAP_THRESHOLD_`` or where
    the C library is not glibc. Returns True if applied."""
    import os
    import sys
    if not sys.platform.startswith("linux") or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(-3, int(threshold)))      # M_MMAP_THRESHOLD = -3 (malloc.h)
    except (OSError, AttributeError):
        return False


_fixed_mmap_threshold()
