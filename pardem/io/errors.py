"""Failures to write output (disk full, no permission, ...), as one line naming what ran out and where."""
from __future__ import annotations

import errno
from contextlib import contextmanager


class OutputError(RuntimeError):
    """An output file could not be written; the message is one line naming the file.

    ``collective``: raised on every rank alike (the ranks agreed on the failure), so they can
    return together; otherwise only the failing rank knows and the job must be aborted."""

    def __init__(self, message: str, collective: bool = False):
        super().__init__(message)
        self.collective = collective


def _is_disk_full(exc: BaseException) -> bool:
    # h5py reports a failed write as OSError without errno, the C library's errno only in its text
    text = str(exc)
    return getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT) or "errno = 28" in text \
        or "No space left" in text or "quota exceeded" in text.lower()


def describe_os_error(exc: BaseException, path: str) -> str:
    """``disk full writing PATH`` for ENOSPC/EDQUOT, else ``cannot write PATH: <reason>`` (one line)."""
    if _is_disk_full(exc):
        return f"disk full writing {path} (no space left on its file system; free space, then --restart)"
    reason = getattr(exc, "strerror", None) or " ".join(str(exc).split())
    return f"cannot write {path}: {reason}"


@contextmanager
def writing(path: str):
    """Turn an OSError raised inside the block into an :class:`OutputError` naming ``path``."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(describe_os_error(exc, path)) from exc
