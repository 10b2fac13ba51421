"""Run ``pardem`` with a fault injected on one rank (tests/test_faults_runtime.py).

    python tests/fault_driver.py WHERE RANK [AT] -- run SCENE --out DIR ...

WHERE (what fails, on MPI rank RANK only; every other rank runs normally):
  step        RuntimeError in the step loop (the 2nd chunk)
  keyboard    KeyboardInterrupt in the step loop (the 2nd chunk)
  snapshot    OSError ENOSPC writing the 2nd snapshot
  checkpoint  SystemExit(3) at the first checkpoint
  state       OSError ENOSPC writing the final state part
  sigkill     the process kills itself (SIGKILL) when a chunk starts at step AT

``PARDEM_FAULT_STAMP``: a file that receives the time (time.time()) at which the fault fired.
Nothing here is part of pardem; the patches live in this process only.
"""
from __future__ import annotations

import errno
import os
import signal
import sys
import time


def _fire(exc=None):
    stamp = os.environ.get("PARDEM_FAULT_STAMP")
    if stamp:
        with open(stamp, "w") as fh:
            fh.write(repr(time.time()))
    if exc is not None:
        raise exc


def _nth_call(owner, name, n, make_exc):
    original = getattr(owner, name)
    calls = [0]

    def wrapper(*args, **kwargs):
        calls[0] += 1
        if calls[0] == n:
            _fire(make_exc())
        return original(*args, **kwargs)

    setattr(owner, name, wrapper)


def install(where: str, at: int | None):
    from pardem.engine import Simulation
    if where in ("step", "keyboard"):
        _nth_call(Simulation, "run", 2, (lambda: RuntimeError("injected fault in the step loop")) if where == "step"
                  else KeyboardInterrupt)
    elif where == "snapshot":
        from pardem.io import snapshot
        _nth_call(snapshot.SnapshotWriter, "_write_serial" if _size() == 1 else "_write_mpio", 2,
                  lambda: OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    elif where == "checkpoint":
        from pardem.io import checkpoint
        _nth_call(checkpoint, "write_checkpoint", 1, lambda: SystemExit(3))
    elif where == "state":
        import numpy as np
        original = np.savez

        def savez(file, *args, **kwargs):
            if "state" in str(getattr(file, "name", file)):
                _fire(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
            return original(file, *args, **kwargs)

        np.savez = savez
    elif where == "sigkill":
        original = Simulation.run

        def run(self, *args, **kwargs):
            if self.step_count == at:
                _fire()
                os.kill(os.getpid(), signal.SIGKILL)
            return original(self, *args, **kwargs)

        Simulation.run = run
    else:
        raise SystemExit(f"fault_driver: unknown fault {where!r}")


def _size() -> int:
    return int(os.environ.get("OMPI_COMM_WORLD_SIZE", "1"))


def main(argv):
    split = argv.index("--")
    where, rank = argv[0], int(argv[1])
    at = int(argv[2]) if split > 2 else None
    if int(os.environ.get("OMPI_COMM_WORLD_RANK", "0")) == rank:
        install(where, at)
    from pardem.cli import main as pardem_main
    return pardem_main(argv[split + 1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
