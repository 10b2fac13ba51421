"""What a rank sends, counted by phase of the step (no MPI import; integer adds, always on).

:class:`pardem.decomposition.domain.MPIDomain` adds to its :class:`CommCounters` at every MPI
call; :class:`pardem.decomposition.serial.SerialDomain` holds one that stays at zero. The
weak-scaling benchmark (``benchmarks/bench_weak_scaling.py``) reads them per step, so every
claim about how communication grows with the rank count P is a count, not an estimate.

Columns, per phase:

* ``messages``: point-to-point messages this rank sends that carry data (for an ``Alltoallv``:
  the destinations with a non-empty block);
* ``bytes``: payload bytes this rank sends (a pickled object: the pickle's length; a
  collective: this rank's contribution);
* ``log_p_calls``: collectives over all ranks whose cost grows as log P (``Allreduce``,
  ``Bcast``, ``Ibarrier``, the tree reduction of exact sums);
* ``p_calls``: collectives whose cost or buffers grow as P (``Allgather``, ``Alltoall(v)``,
  ``gather``): what has to go for a run on thousands of ranks.
"""
from __future__ import annotations

import numpy as np

COMM_PHASES = ("refresh", "migration", "ghost_build", "balance", "reductions")
COMM_COLUMNS = ("messages", "bytes", "log_p_calls", "p_calls")
REFRESH, MIGRATION, GHOST_BUILD, BALANCE, REDUCTIONS = range(len(COMM_PHASES))
MESSAGES, BYTES, LOG_P_CALLS, P_CALLS = range(len(COMM_COLUMNS))


class CommCounters:
    """Running totals (int64) of what this rank sent, one row per phase of :data:`COMM_PHASES`."""

    def __init__(self):
        self.table = np.zeros((len(COMM_PHASES), len(COMM_COLUMNS)), np.int64)

    def send(self, phase: int, nbytes: int, messages: int = 1) -> None:
        """Point-to-point messages (``messages`` of them, ``nbytes`` in all)."""
        t = self.table
        t[phase, MESSAGES] += messages
        t[phase, BYTES] += nbytes

    def collective(self, phase: int, nbytes: int, grows_with_p: bool, messages: int = 0) -> None:
        """One collective call; ``grows_with_p``: its cost or buffers are O(P), not O(log P)."""
        t = self.table
        t[phase, P_CALLS if grows_with_p else LOG_P_CALLS] += 1
        t[phase, BYTES] += nbytes
        t[phase, MESSAGES] += messages

    def as_dict(self) -> dict:
        """``{phase: {column: count}}`` of the totals so far."""
        return {p: {c: int(self.table[i, j]) for j, c in enumerate(COMM_COLUMNS)}
                for i, p in enumerate(COMM_PHASES)}

    def copy(self) -> np.ndarray:
        return self.table.copy()
