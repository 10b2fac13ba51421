"""The mpi marker itself, MPI failure handling, and `pardem info` under mpirun."""

import json
import os
import shutil
import sys
import textwrap
from pathlib import Path

import mpi_helper as mh

TESTS = Path(__file__).resolve().parent


def test_failing_rank_exits_nonzero_without_hang(tmp_path):
    """Rank 1 raises while rank 0 waits in a barrier: without the abort hook this
    hangs forever (rank 1 blocks in MPI_Finalize); with it, mpirun fails fast."""
    script = tmp_path / "boom.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(TESTS)!r})
        import mpi_helper
        mpi_helper.install_excepthook()
        from mpi4py import MPI
        if MPI.COMM_WORLD.rank == 1:
            raise RuntimeError("boom on rank 1")
        MPI.COMM_WORLD.Barrier()
    """))
    rc, out, elapsed = mh.run_with_timeout(mh.mpirun_cmd(2) + [sys.executable, str(script)], 60, env=mh.mpi_env())
    assert rc is not None, f"hung (killed after 60 s):\n{out}"
    assert rc != 0, out
    assert "boom on rank 1" in out and "MPI_Abort" in out, out


def test_marker_pass_fail_timeout(tmp_path):
    """Run a throwaway test file through this conftest: a passing 2-rank test, one
    failing on rank 1 only (rank 0 blocked in a barrier), one that hangs."""
    for name in ("conftest.py", "mpi_helper.py"):
        shutil.copy(TESTS / name, tmp_path / name)
    (tmp_path / "test_gen.py").write_text(textwrap.dedent("""
        import time
        import pytest

        @pytest.mark.mpi(n=2)
        def test_ok(mpi_tmp_path):
            from mpi4py import MPI
            c = MPI.COMM_WORLD
            assert c.size == 2
            (mpi_tmp_path / f"r{c.rank}").write_text("x")
            c.Barrier()
            assert sorted(p.name for p in mpi_tmp_path.iterdir()) == ["r0", "r1"]

        @pytest.mark.mpi(n=2, timeout=60)
        def test_rank1_raises():
            from mpi4py import MPI
            if MPI.COMM_WORLD.rank == 1:
                raise RuntimeError("boom on rank 1")
            MPI.COMM_WORLD.Barrier()

        @pytest.mark.mpi(n=2, timeout=5)
        def test_hangs():
            print("HANGING-CHILD", flush=True)
            time.sleep(600)
    """))
    env = {k: v for k, v in os.environ.items() if k != mh.CHILD_ENV}
    rc, out, elapsed = mh.run_with_timeout(
        [sys.executable, "-m", "pytest", "-rA", "-p", "no:cacheprovider", "test_gen.py"], 200, env=env, cwd=tmp_path)
    assert rc == 1, out  # 1 = some tests failed
    assert "PASSED test_gen.py::test_ok" in out, out
    assert "FAILED test_gen.py::test_rank1_raises" in out, out
    assert "FAILED test_gen.py::test_hangs" in out, out
    assert "boom on rank 1" in out and "calling MPI_Abort" in out, out  # child output is shown
    assert "timed out after 5 s" in out and "HANGING-CHILD" in out, out
    assert elapsed < 60, f"took {elapsed:.0f} s: a failing rank was not aborted promptly\n{out}"
    assert not _procs_in(tmp_path), f"processes survived the timeout kill: {_procs_in(tmp_path)}"


def _procs_in(cwd):
    """pids whose working directory is ``cwd`` (mpirun and its ranks run there)."""
    pids = []
    for d in filter(str.isdigit, os.listdir("/proc")):
        try:
            if os.readlink(f"/proc/{d}/cwd") == str(cwd):
                pids.append(int(d))
        except OSError:
            pass
    return pids


def test_pardem_info_under_mpirun():
    exe = Path(sys.executable).with_name("pardem")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "pardem.cli"]
    rc, out, _ = mh.run_with_timeout(mh.mpirun_cmd(2) + cmd + ["info", "--json"], 120, env=mh.mpi_env())
    assert rc == 0, out
    info = json.loads(out[out.index("{"):out.rindex("}") + 1])  # rank 0 prints once
    assert out.count('"ranks"') == 1, out
    assert info["ranks"] == 2 and info["comm"] == "MPIComm"
    assert info["parallel_hdf5"] is True, info
    assert info["mpi_library"].startswith(("Open MPI", "MPICH", "Intel")) and "\x00" not in info["mpi_library"], info
