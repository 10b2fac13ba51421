"""Parallel HDF5: 2 ranks write one dataset collectively (mpio driver)."""

import numpy as np
import pytest


def _rows(rank):
    return 3 + 2 * rank  # uneven slices on purpose


def _expected(size):
    """Row i = (i, 10 i, writer rank, 0.5 i) for the concatenated slices."""
    owner = np.concatenate([np.full(_rows(r), r) for r in range(size)])
    i = np.arange(owner.size, dtype=float)
    return np.stack([i, 10 * i, owner, 0.5 * i], axis=1)


@pytest.mark.mpi(n=2)
def test_collective_write_and_read_back(mpi_tmp_path):
    import h5py
    from mpi4py import MPI

    from pardem.comm import get_comm

    assert h5py.get_config().mpi, "h5py is not built with MPI (parallel HDF5)"
    comm = get_comm()
    assert comm.size == 2
    n = _rows(comm.rank)
    offset = comm.exscan_sum(n)
    total = comm.allreduce_sum(n)
    expected = _expected(comm.size)
    path = mpi_tmp_path / "collective.h5"
    # every rank must agree on the (shared) file name
    assert comm.bcast(str(path)) == str(path)

    with h5py.File(path, "w", driver="mpio", comm=MPI.COMM_WORLD) as f:
        dset = f.create_dataset("x", shape=(total, 4), dtype="f8")
        with dset.collective:
            dset[offset:offset + n] = expected[offset:offset + n]
        f.attrs["ranks"] = comm.size
    comm.barrier()

    with h5py.File(path, "r", driver="mpio", comm=MPI.COMM_WORLD) as f:
        assert f["x"].shape == (total, 4) and f.attrs["ranks"] == 2
        np.testing.assert_array_equal(f["x"][...], expected)
    comm.barrier()
    if comm.rank == 0:  # and with the plain serial driver
        with h5py.File(path, "r") as f:
            np.testing.assert_array_equal(f["x"][...], expected)
    comm.barrier()
