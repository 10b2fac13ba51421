"""Helpers for the ``@pytest.mark.mpi(n=N, timeout=S)`` marker (see conftest.py).

Parent (plain ``pytest``): an mpi-marked test is not run in-process; instead
``mpirun -n N --oversubscribe python -m pytest <nodeid>`` runs it in a fresh
session (new process group/session, killed as a whole on timeout).  The child
has ``PARDEM_MPI_CHILD=1`` and runs the test body on every rank.  In the child,
a failure on one rank calls ``MPI_Abort`` so that the other ranks, possibly
blocked in a collective, do not hang.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

CHILD_ENV = "PARDEM_MPI_CHILD"
TMPDIR_ENV = "PARDEM_MPI_TMPDIR"  # parent-made dir: shared/ for mpi_tmp_path, rank<r>/ basetemps
DEFAULT_TIMEOUT = 300.0
ROOT_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}


def in_mpi_child() -> bool:
    """True when this process is an MPI rank (launched by us or by hand)."""
    return os.environ.get(CHILD_ENV) == "1" or "OMPI_COMM_WORLD_SIZE" in os.environ or "PMI_SIZE" in os.environ


def _env_int(keys, default):
    for key in keys:
        if key in os.environ:
            return int(os.environ[key])
    return default


def world_size() -> int:
    return _env_int(("OMPI_COMM_WORLD_SIZE", "PMI_SIZE"), 1)


def world_rank() -> int:
    return _env_int(("OMPI_COMM_WORLD_RANK", "PMI_RANK"), 0)


def mpirun_cmd(n: int) -> list[str]:
    return [os.environ.get("MPIRUN", "mpirun"), "-n", str(n), "--oversubscribe"]


def mpi_env(**extra) -> dict:
    env = dict(os.environ)
    if os.geteuid() == 0:
        env.update(ROOT_ENV)
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _session_pids(sid: int) -> list[int]:
    """All processes in session ``sid`` (Open MPI puts each rank in its own
    process group, so killpg on mpirun alone would miss the ranks)."""
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid:  # field 6 of stat: session id
                pids.append(int(d))
    return pids


def _kill_session(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)  # mpirun forwards this to its ranks
    except ProcessLookupError:
        pass
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        pass
    for pid in [proc.pid, *_session_pids(proc.pid)]:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait()


def run_with_timeout(cmd, timeout, env=None, cwd=None):
    """Run ``cmd`` in its own session; return (returncode or None on timeout,
    combined stdout+stderr, elapsed seconds).  On timeout the whole session
    (mpirun and every rank) is killed."""
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        _kill_session(proc)
        out, _ = proc.communicate()
        rc = None
    return rc, out.decode(errors="replace"), time.monotonic() - t0


def abort_world(message: str) -> None:
    """Print ``message`` and MPI_Abort(1) when running on more than one rank."""
    if world_size() <= 1:
        return
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    sys.stderr.write(f"[rank {comm.Get_rank()}/{comm.Get_size()}] {message}\n"
                     f"[rank {comm.Get_rank()}/{comm.Get_size()}] calling MPI_Abort(1)\n")
    sys.stderr.flush()
    comm.Abort(1)


def install_excepthook() -> None:
    """Uncaught exception on any rank -> traceback + MPI_Abort (scripts)."""
    previous = sys.excepthook

    def hook(etype, value, tb):
        previous(etype, value, tb)
        abort_world(f"uncaught {etype.__name__}: {value}")

    sys.excepthook = hook
