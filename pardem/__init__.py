"""pardem: MPI-parallel DEM for cohesive powders (see README.md, ARCHITECTURE.md)."""

__version__ = "0.1.0"


from pardem.allocator import keep_freed_memory  # noqa: E402  (glibc malloc settings, before big arrays)

keep_freed_memory()


def _content_keyed_numba_cache() -> str | None:
    """Point Numba's on-disk cache at a directory named by a hash of all pardem sources.

    Numba revalidates a cached kernel only against the file that defines it, not against the
    files of the kernels it inlines (``wall_overlap`` in ``walls/geometry.py`` is compiled into
    ``contact/forces.py``'s wall loop), so an edit of one module could leave stale machine code
    in another's cache. With the cache keyed by the content of every source file, any change
    compiles afresh (a cold compile, ~35 s) and an unchanged tree starts from its cache. Skipped
    where the user set ``NUMBA_CACHE_DIR``. Returns the directory used."""
    import hashlib
    import os
    import sys
    if "NUMBA_CACHE_DIR" in os.environ:
        return None
    here = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for root, dirs, files in os.walk(here):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(f for f in files if f.endswith(".py")):
            path = os.path.join(root, name)
            h.update(os.path.relpath(path, here).encode())
            with open(path, "rb") as fh:
                h.update(fh.read())
    key = f"numba-{h.hexdigest()[:16]}"
    cache = os.path.join(here, "__pycache__", key)
    try:
        os.makedirs(cache, exist_ok=True)
        if not os.access(cache, os.W_OK):
            raise OSError
    except OSError:                       # a read-only install: the user's cache directory
        cache = os.path.join(os.path.expanduser("~"), ".cache", "pardem", key)
    os.environ["NUMBA_CACHE_DIR"] = cache
    if "numba" in sys.modules:            # numba imported first: its config was read already
        sys.modules["numba"].config.CACHE_DIR = cache
    return cache


_content_keyed_numba_cache()
