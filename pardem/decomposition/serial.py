"""The one-rank domain: the decomposition interface with nothing to exchange.

:class:`pardem.engine.Simulation` talks to its domain only through this
interface; :class:`pardem.decomposition.domain.MPIDomain` implements the same
methods with mpi4py. On one rank, periodic images are found by the
minimum-image neighbour search, exactly as they are for ghosts on many ranks.
"""
from __future__ import annotations

import numpy as np

from pardem.decomposition.counters import CommCounters
from pardem.exact_sum import exact_sum_local, fsum_expansions, fsum_gathered


class SerialDomain:
    """Single-rank domain (no ghosts, reductions are local)."""

    rank = 0
    size = 1
    migrations = 0
    comm_time_s = 0.0           # no communication on one rank

    def __init__(self):
        self.counters = CommCounters()   # stays at zero: nothing is sent

    def configure(self, sim, halo: float):
        self.halo = halo
        self.cuts = [np.array([sim.box_lo[a], sim.box_hi[a]]) for a in range(3)]
        self.grid = (1, 1, 1)

    def owns(self, com) -> np.ndarray:
        return np.ones(len(com), dtype=bool)

    def before_rebuild(self, sim):
        pass

    def migrate(self, sim, key_i, key_j, hist):
        return key_i, key_j, hist

    def build_ghosts(self, sim):
        pass

    def refresh_ghosts(self, sim):
        pass

    # reductions ------------------------------------------------------
    def max(self, x):
        return x

    def min(self, x):
        return x

    def sum(self, x):
        return x

    def exact_sum(self, values) -> float:
        return fsum_expansions([exact_sum_local(values)])

    def exact_sums(self, partials: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """Totals of several quantities whose local expansions are ``partials[k, :counts[k]]``."""
        out = np.empty(partials.shape[0])
        fsum_gathered(partials[None], counts[None], out, np.empty(partials.shape[1]))
        return out

    def allgather(self, obj) -> list:
        return [obj]

    def work_per_rank(self, sim) -> list:
        return [sim.n_bodies]

    def load_report(self, sim) -> dict:
        """One rank: balanced by definition (same keys as the MPI domain's report)."""
        return {"balance_by": None, "balance_every": 0, "balances": 0, "bodies_max_over_mean": 1.0,
                "pairs_max_over_mean": 1.0, "work_max_over_mean": 1.0, "compute_time_max_over_mean": 1.0,
                "compute_time_s": [round(float(sim.wall_time_s), 3)], "comm_time_s": [0.0]}
