"""pytest plumbing: the ``mpi`` marker.

    @pytest.mark.mpi(n=2)                 # run under mpirun -n 2
    @pytest.mark.mpi(n=4, timeout=600)    # custom timeout in seconds (default 300)
    def test_something(mpi_tmp_path): ...

Plain ``pytest`` relaunches each mpi-marked test in a subprocess
``mpirun -n N --oversubscribe python -m pytest <nodeid>``; the test passes only
if every rank passes.  ``mpi_tmp_path`` is one directory shared by all ranks.
See tests/mpi_helper.py.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

import mpi_helper as mh


def pytest_configure(config):
    config.addinivalue_line("markers", "mpi(n=2, timeout=300): run under mpirun -n N (tests/conftest.py)")
    if mh.in_mpi_child():
        mh.install_excepthook()
        root = os.environ.get(mh.TMPDIR_ENV)
        if root and not config.option.basetemp:  # ranks must not share pytest's tmp_path machinery
            config.option.basetemp = os.path.join(root, f"rank{mh.world_rank()}")


def _marker_args(marker):
    n = int(marker.kwargs.get("n", marker.args[0] if marker.args else 2))
    timeout = float(marker.kwargs.get("timeout", mh.DEFAULT_TIMEOUT))
    return n, timeout


_MPI_ROOT = pytest.StashKey[str]()


@pytest.fixture(autouse=True)
def _mpi_parent_dir(request, tmp_path_factory):
    """Parent side of an mpi test: a fresh dir (under pytest's basetemp) for the ranks."""
    if request.node.get_closest_marker("mpi") is not None and not mh.in_mpi_child():
        root = tmp_path_factory.mktemp("mpi")
        (root / "shared").mkdir()
        request.node.stash[_MPI_ROOT] = str(root)


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    marker = pyfuncitem.get_closest_marker("mpi")
    if marker is None or mh.in_mpi_child():
        return None  # not an MPI test, or we are a rank: run the body normally
    n, timeout = _marker_args(marker)
    config = pyfuncitem.config
    root = pyfuncitem.stash[_MPI_ROOT]
    extra = {mh.CHILD_ENV: 1, mh.TMPDIR_ENV: root, "PYTHONUNBUFFERED": 1}
    # -s: rank output goes straight to mpirun, so a hang or MPI_Abort still shows it
    cmd = mh.mpirun_cmd(n) + [sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider",
                              "-o", "addopts=", f"--rootdir={config.rootpath}", pyfuncitem.nodeid]
    rc, out, elapsed = mh.run_with_timeout(cmd, timeout, env=mh.mpi_env(**extra), cwd=config.rootpath)
    if rc == 0:
        return True
    why = (f"timed out after {timeout:g} s (killed mpirun and all ranks)" if rc is None
           else f"failed on at least one of {n} ranks (mpirun exit {rc}, {elapsed:.1f} s)")
    pytest.fail(f"MPI test {why}; files kept in {root}\n$ {' '.join(cmd)}\n{out}", pytrace=False)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.failed and mh.in_mpi_child() and mh.world_size() > 1:
        capman = item.config.pluginmanager.getplugin("capturemanager")
        with capman.global_and_fixture_disabled():
            text = report.longreprtext
            for title, content in report.sections:
                text += f"\n--- {title} ---\n{content}"
            mh.abort_world(f"{item.nodeid} failed during {report.when}:\n{text}")


@pytest.fixture
def mpi_tmp_path(request):
    """A directory shared by all ranks of an MPI test (not under MPI: tmp_path)."""
    if not mh.in_mpi_child():
        return request.getfixturevalue("tmp_path")
    if os.environ.get(mh.TMPDIR_ENV):
        return Path(os.environ[mh.TMPDIR_ENV], "shared")
    from mpi4py import MPI  # launched by hand: rank 0 picks, everyone agrees

    comm = MPI.COMM_WORLD
    return Path(comm.bcast(tempfile.mkdtemp(prefix="pardem-mpi-") if comm.rank == 0 else None))
