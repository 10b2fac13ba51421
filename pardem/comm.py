"""Tiny communicator wrapper.

This is the one module outside ``pardem.decomposition`` and ``pardem.io`` that
may import mpi4py.  Everything else asks ``get_comm()`` for an object with
``rank``, ``size``, ``allreduce_sum/max/min``, ``bcast``, ``barrier``,
``exscan_sum``, ``abort``, ``split``/``free`` and ``mpi_comm`` (the mpi4py communicator or None).
``SerialComm`` has the same interface and needs no mpi4py; it is used when
mpi4py cannot be imported or when the environment sets ``PARDEM_SERIAL=1``.
"""

from __future__ import annotations

import os
import sys

import numpy as np


class SerialComm:
    """One rank, no MPI."""

    rank = 0
    size = 1
    mpi_comm = None

    def allreduce_sum(self, x):
        return np.array(x, copy=True) if isinstance(x, np.ndarray) else x

    allreduce_max = allreduce_min = allreduce_sum

    def bcast(self, obj, root=0):
        return obj

    def barrier(self):
        pass

    def exscan_sum(self, n):
        return 0

    def abort(self, code=1):
        sys.stderr.flush()
        os._exit(code)

    def split(self, color: int):
        """The communicator of the ranks with the same ``color``: this one rank."""
        return self

    def free(self):
        pass


class MPIComm:
    """Thin wrapper around an mpi4py communicator (default COMM_WORLD)."""

    def __init__(self, mpi_comm):
        from mpi4py import MPI

        self._MPI = MPI
        self.mpi_comm = mpi_comm
        self.rank = mpi_comm.Get_rank()
        self.size = mpi_comm.Get_size()

    def _allreduce(self, x, op):
        if isinstance(x, np.ndarray):  # buffer path: elementwise, no pickling
            x = np.ascontiguousarray(x)
            out = np.empty_like(x)
            self.mpi_comm.Allreduce(x, out, op=op)
            return out
        return self.mpi_comm.allreduce(x, op=op)

    def allreduce_sum(self, x):
        return self._allreduce(x, self._MPI.SUM)

    def allreduce_max(self, x):
        return self._allreduce(x, self._MPI.MAX)

    def allreduce_min(self, x):
        return self._allreduce(x, self._MPI.MIN)

    def bcast(self, obj, root=0):
        return self.mpi_comm.bcast(obj, root=root)

    def barrier(self):
        self.mpi_comm.Barrier()

    def exscan_sum(self, n):
        """Sum of ``n`` over ranks below this one (0 on rank 0)."""
        r = self.mpi_comm.exscan(int(n), op=self._MPI.SUM)
        return 0 if r is None else r

    def abort(self, code=1):
        sys.stdout.flush()
        sys.stderr.flush()
        self.mpi_comm.Abort(code)

    def split(self, color: int):
        """A wrapper of the sub-communicator of the ranks with the same ``color`` (collective),
        ranks in the order of this one."""
        return MPIComm(self.mpi_comm.Split(int(color), self.rank))

    def free(self):
        """Release a communicator made by :meth:`split`."""
        if self.mpi_comm is not self._MPI.COMM_WORLD:
            self.mpi_comm.Free()


def get_comm(mpi_comm=None):
    """MPIComm over ``mpi_comm`` (default COMM_WORLD), or SerialComm if
    ``PARDEM_SERIAL=1`` or mpi4py is unavailable."""
    if os.environ.get("PARDEM_SERIAL") == "1":
        return SerialComm()
    try:
        from mpi4py import MPI
    except ImportError:
        return SerialComm()
    return MPIComm(MPI.COMM_WORLD if mpi_comm is None else mpi_comm)
