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
    sim = compaction_scene(300, domain=MPIDomain(comm, grid=(1, 1, 4), balance_every=3), box=(0.008, 0.008, 0.02))
    sim.step(2)
    c0 = sim.domain.counters.copy()
    r0 = sim.rebuilds
    sim.step(100)
    t = sim.domain.counters.copy() - c0
    rebuilds = sim.rebuilds - r0
    expected = {0: [1], 1: [0, 2], 2: [1, 3], 3: [2]}[comm.rank]
    assert list(sim.domain.neighbours) == expected
    assert rebuilds >= 2
    for phase in (REFRESH, MIGRATION, GHOST_BUILD):
        assert t[phase, P_CALLS] == 0, (COMM_PHASES[phase], t)
    assert t[REFRESH, LOG_P_CALLS] == 0 and t[GHOST_BUILD, LOG_P_CALLS] == 0
    assert t[REFRESH, MESSAGES] <= (100 - rebuilds) * len(expected)
    assert t[GHOST_BUILD, MESSAGES] == rebuilds * len(expected)
    assert t[REDUCTIONS, P_CALLS] == 0                  # wall-force sums: a tree, not an Allgather


def _tree_total(chunks, rng):
    """Merge the records of ``chunks`` (lists of terms) in a random tree, as MPI may."""
    from pardem.exact_sum import (EXPANSION_SIZE, RECORD_SIZE, TREE_WIDTH, expansion_of, merge_records,
                                  record_totals, records_from_partials)
    recs = []
    for terms in chunks:
        partials = np.zeros((1, EXPANSION_SIZE))
        count = np.array([expansion_of(np.asarray(terms, float), partials[0])])
        rec = np.empty((1, RECORD_SIZE))
        records_from_partials(partials, count, rec)
        recs.append(rec)
    scratch = np.empty(2 * TREE_WIDTH + 4)
    while len(recs) > 1:
        i, j = rng.choice(len(recs), 2, replace=False)
        merge_records(recs[i], recs[j], scratch)
        recs.pop(i)
    out = np.empty(1)
    record_totals(recs[0], out, scratch)
    return out[0]


def test_tree_merge_of_exact_records_is_the_correctly_rounded_sum_in_any_order():
    """Merging fixed-size records in any tree gives math.fsum of all terms, bit for bit: sums that
    cancel, terms 600 binades apart, exact zeros of either sign; a non-finite term gives the plain sum."""
    rng = np.random.default_rng(11)
    cases = [rng.normal(0, 1, 200) * 10.0 ** rng.integers(-12, 12, 200),
             np.array([1e300, 1.0, -1e300, 1e-300, 3.0, -1e-300, 2.0 ** -60] * 5),
             np.concatenate([rng.normal(0, 1, 50), -rng.normal(0, 1, 50)]),
             np.array([0.1] * 37 + [-0.3] * 11)]
    for terms in cases:
        want = math.fsum(terms)
        for trial in range(6):
            cuts = np.sort(rng.choice(np.arange(1, len(terms)), rng.integers(1, 12), replace=False))
            chunks = np.split(rng.permutation(terms), cuts)
            got = _tree_total(chunks, rng)
            assert got == want and math.copysign(1, got) == math.copysign(1, want), (got, want)
    assert math.copysign(1, _tree_total([[-0.0], [], [-0.0, -0.0]], rng)) == -1.0   # IEEE: -0 + -0
    assert math.copysign(1, _tree_total([[-0.0], [1.0, -1.0]], rng)) == 1.0
    assert _tree_total([[], []], rng) == 0.0
    assert math.isnan(_tree_total([[math.inf], [-math.inf, 1.0]], rng))
    assert _tree_total([[math.inf], [1.0]], rng) == math.inf


@pytest.mark.mpi(n=3, timeout=300)
def test_exact_sums_over_ranks_equal_one_rank():
    """MPIDomain.exact_sums / exact_sum on 3 ranks: the one-rank totals of the same terms, bit for bit."""
    from mpi4py import MPI
    from pardem.decomposition.domain import MPIDomain
    from pardem.decomposition.serial import SerialDomain
    from pardem.exact_sum import EXPANSION_SIZE, expansion_of
    comm = MPI.COMM_WORLD
    rng = np.random.default_rng(5)
    terms = rng.normal(0, 1, (4, 300)) * 10.0 ** rng.integers(-8, 8, (4, 300))
    terms[3] = np.concatenate([terms[2, :150], -terms[2, :150]])          # an exact zero
    mine = np.array_split(np.arange(300), comm.size)[comm.rank]

    def expansions(cols):
        p = np.zeros((4, EXPANSION_SIZE))
        c = np.array([expansion_of(terms[k, cols], p[k]) for k in range(4)])
        return p, c
    dom = MPIDomain(comm)
    got = dom.exact_sums(*expansions(mine))
    want = SerialDomain().exact_sums(*expansions(np.arange(300)))
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
    assert dom.exact_sum(terms[0, mine]) == math.fsum(terms[0])
    assert dom.counters.as_dict()["reductions"]["p_calls"] == 0
