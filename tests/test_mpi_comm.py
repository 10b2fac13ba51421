"""pardem.comm.MPIComm collectives on 2 ranks."""

import numpy as np
import pytest


@pytest.mark.mpi(n=2)
def test_mpi_comm_collectives():
    from pardem.comm import MPIComm, get_comm

    c = get_comm()
    assert isinstance(c, MPIComm) and c.size == 2 and c.mpi_comm is not None
    r = c.rank
    assert c.allreduce_sum(r + 1) == 3
    assert c.allreduce_max(r + 1) == 2
    assert c.allreduce_min(r + 1.5) == 1.5
    a = np.array([r, 10.0 * r, -r])
    assert np.array_equal(c.allreduce_sum(a), [1, 10, -1])
    assert np.array_equal(c.allreduce_max(a), [1, 10, 0])
    assert np.array_equal(c.allreduce_min(a), [0, 0, -1])
    assert c.bcast({"from": r} if r == 0 else None) == {"from": 0}
    assert c.exscan_sum(5 + r) == (0 if r == 0 else 5)
    c.barrier()


@pytest.mark.mpi(n=2)
def test_split_gives_one_rank_groups_and_free():
    """comm.split(colour): the ranks of one colour (here each rank alone), collectives inside the group only."""
    from pardem.comm import get_comm

    c = get_comm()
    sub = c.split(c.rank)
    assert sub.size == 1 and sub.rank == 0
    assert sub.allreduce_sum(c.rank + 1) == c.rank + 1        # not summed over the other rank
    sub.free()
    same = c.split(0)
    assert same.size == 2 and same.rank == c.rank and same.allreduce_sum(1) == 2
    same.free()
    assert c.allreduce_sum(1) == 2                           # the parent is untouched
