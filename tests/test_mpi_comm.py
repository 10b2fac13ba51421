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
