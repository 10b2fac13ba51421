"""Communication of the decomposition (issue 24): counters, neighbour-only exchanges, exact tree sums."""
import math

import numpy as np
import pytest

from pardem.decomposition.counters import (BYTES, COMM_PHASES, GHOST_BUILD, LOG_P_CALLS, MESSAGES, MIGRATION,
                                           P_CALLS, REDUCTIONS, REFRESH, CommCounters)
from test_decomposition import compaction_scene


def test_comm_counters_add_by_phase():
    c = CommCounters()
    c.send(REFRESH, 1040)
    c.send(REFRESH, 520, messages=2)
    c.collective(REDUCTIONS, 16, grows_with_p=False)
    c.collective(GHOST_BUILD, 300, grows_with_p=True, messages=3)
    d = c.as_dict()
    assert set(d) == set(COMM_PHASES)
    assert d["refresh"] == {"messages": 3, "bytes": 1560, "log_p_calls": 0, "p_calls": 0}
    assert d["reductions"] == {"messages": 0, "bytes": 16, "log_p_calls": 1, "p_calls": 0}
    assert d["ghost_build"] == {"messages": 3, "bytes": 300, "log_p_calls": 0, "p_calls": 1}
    assert d["migration"]["messages"] == 0


def test_serial_domain_sends_nothing():
    sim = compaction_scene(100)
    sim.run(steps=30)
    assert not sim.domain.counters.table.any()


def _counted_run(n_ranks_expected, steps=120, n_bodies=400):
    from mpi4py import MPI
    from pardem.decomposition.domain import MPIDomain
    comm = MPI.COMM_WORLD
    assert comm.size == n_ranks_expected
    sim = compaction_scene(n_bodies, domain=MPIDomain(comm, balance_every=3))
    sim.step(2)
    c0 = sim.domain.counters.copy()
    r0 = sim.rebuilds
    sim.step(steps)
    return sim, sim.domain.counters.copy() - c0, sim.rebuilds - r0


@pytest.mark.mpi(n=2, timeout=300)
def test_counters_count_the_ghost_refresh_and_the_rebuild_decision():
    """Every step is one rebuild decision (a max-reduction); every step without a rebuild is one
    ghost refresh, whose bytes are the 13 state doubles of each ghost this rank sends."""
    sim, t, rebuilds = _counted_run(2)
    refreshes = 120 - rebuilds
    assert 0 < rebuilds < 120
    sent = sum(len(ix) for ix in sim.domain.send_idx)
    assert sent > 0
    assert t[REFRESH, MESSAGES] == refreshes            # one neighbour, something to send every time
    assert t[REFRESH, BYTES] > 0 and t[REFRESH, BYTES] % (13 * 8) == 0
    assert t[REDUCTIONS, LOG_P_CALLS] >= 120
    assert t[MIGRATION, MESSAGES] + t[GHOST_BUILD, MESSAGES] >= rebuilds


@pytest.mark.mpi(n=4, timeout=600)
def test_exchanges_are_neighbour_only_typed_and_never_grow_with_p():
    """4 ranks stacked along z (grid 1 x 1 x 4, z not periodic): ranks 0 and 3 share no face, so
    each rank talks to at most its 2 neighbours; ghost refresh, migration and ghost building make
    no collective whose cost grows with P (no Alltoall(v), no allgather, nothing pickled)."""
    from mpi4py import MPI
    from pardem.decomposition.domain import MPIDomain
    comm = MPI.COMM_WORLD
    sim = compaction_scene(400, domain=MPIDomain(comm, grid=(1, 1, 4), balance_every=3), box=(0.008, 0.008, 0.02))
    sim.step(2)
    c0 = sim.domain.counters.copy()
    r0 = sim.rebuilds
    sim.step(150)
    t = sim.domain.counters.copy() - c0
    rebuilds = sim.rebuilds - r0
    expected = {0: [1], 1: [0, 2], 2: [1, 3], 3: [2]}[comm.rank]
    assert list(sim.domain.neighbours) == expected
    assert rebuilds >= 2
    for phase in (REFRESH, MIGRATION, GHOST_BUILD):
        assert t[phase, P_CALLS] == 0, (COMM_PHASES[phase], t)
    assert t[REFRESH, LOG_P_CALLS] == 0 and t[GHOST_BUILD, LOG_P_CALLS] == 0
    assert t[REFRESH, MESSAGES] <= (150 - rebuilds) * len(expected)
    assert t[GHOST_BUILD, MESSAGES] == rebuilds * len(expected)
    assert t[REDUCTIONS, P_CALLS] == 0                  # wall-force sums: a tree, not an Allgather
