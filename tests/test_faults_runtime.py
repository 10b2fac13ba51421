"""Faults at run time (issue 20): signals on one rank, --overwrite, restarts after SIGKILL and on
fewer ranks, a rank that fails (step loop, output, checkpoint, final state), a full disk, and the
messages of refused restarts. Faults on one rank are injected by tests/fault_driver.py."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from pardem.io.checkpoint import manifest_run_id

import mpi_helper as mh
from pardem.scene import read_state

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / "tests" / "data" / "compaction_small.toml")
PARDEM = [sys.executable, "-m", "pardem.cli"]
DRIVER = [sys.executable, str(ROOT / "tests" / "fault_driver.py")]
SMALL = ["--set", "insert.0.count=150", "--set", "run.log_interval=50"]


def _ck(every):
    return ["--set", f"output.checkpoint_interval={every}"]


def _run(out, *extra, ranks=1, timeout=600):
    cmd = (mh.mpirun_cmd(ranks) if ranks > 1 else []) + PARDEM + ["run", SCENE, "--out", str(out), *SMALL, *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=mh.mpi_env(), cwd=ROOT)


def _start(cmd):
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=mh.mpi_env(),
                            cwd=ROOT, start_new_session=True)


def _read_until(proc, text, lines):
    """Read the process's output until a line containing ``text`` (kept in ``lines``)."""
    for line in proc.stdout:
        lines.append(line)
        if text in line:
            return
    raise AssertionError(f"ended before printing {text!r}:\n{''.join(lines)}")


def _finish(proc, lines, timeout):
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        mh._kill_session(proc)
        raise AssertionError(f"hung: killed after {timeout} s:\n{''.join(lines)}") from None
    return "".join(lines) + out


def _rank_pids(session: int, n: int) -> dict:
    """{rank: pid} of the ranks of an mpirun started in its own session."""
    t0 = time.time()
    while time.time() - t0 < 120:
        ranks = {}
        for pid in mh._session_pids(session):
            try:
                env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            for kv in env:
                if kv.startswith(b"OMPI_COMM_WORLD_RANK="):
                    ranks[int(kv.split(b"=", 1)[1])] = pid
        if len(ranks) == n:
            return ranks
        time.sleep(0.2)
    raise AssertionError("the ranks did not start")


# ------------------------------------------------------------------------------ item 1 (+ 5)
def test_sigint_on_one_rank_checkpoints_all_and_restarts_on_fewer_ranks(tmp_path):
    """kill -INT reaching rank 1 only: both ranks checkpoint and end (75); the restart on one rank
    continues, and its final state reads back although the interrupted run left two state parts."""
    out = tmp_path / "run"
    proc = _start(mh.mpirun_cmd(2) + PARDEM + ["run", SCENE, "--out", str(out), "--steps", "300", *SMALL, *_ck(100)])
    lines = []
    _read_until(proc, "[run] step", lines)           # in the step loop
    os.kill(_rank_pids(proc.pid, 2)[1], signal.SIGINT)
    text = _finish(proc, lines, timeout=120)
    assert proc.returncode == 75, text
    assert "signal on another rank" in text and f"--restart {out}" in text
    assert (out / "checkpoints").is_dir() and not (out / "summary.json").exists()
    r = _run(out, "--steps", "300", "--restart", str(out))
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "summary.json").read_text())["steps"] == 300
    assert len(read_state(out)["id"]) == 150


@pytest.mark.mpi(n=2, timeout=600)
def test_sigint_on_one_rank_stops_a_protocol_on_all_ranks(mpi_tmp_path, capsys, monkeypatch):
    """The silo preset, SIGINT reaching rank 1 in its fill: both ranks checkpoint the stage and end with 75."""
    from pardem import cli
    from pardem.engine import Simulation
    from pardem.io.checkpoint import find_checkpoint
    if mh.world_rank() == 1:
        original, fired = Simulation.run, []

        def run(self, *args, **kwargs):
            out = original(self, *args, **kwargs)
            if self.step_count >= 1000 and not fired:
                fired.append(True)
                os.kill(os.getpid(), signal.SIGINT)
            return out

        monkeypatch.setattr(Simulation, "run", run)
    out = mpi_tmp_path / "silo"
    silo = str(ROOT / "tests" / "data" / "silo_tiny.toml")
    fast = ["--set", "silo.settle_max_time=0.03", "--set", "silo.discharge_time=0.03"]
    assert cli.main(["run", silo, "--out", str(out), *fast]) == 75
    err = capsys.readouterr().err
    if mh.world_rank() == 0:                  # rank 0 prints the message
        assert "received a signal on another rank in stage 'fill'" in err, err
    assert find_checkpoint(str(out)) is not None


# ------------------------------------------------------------------------------ item 2
def test_overwrite_clears_the_old_run_and_sigterm_restart_continues_the_new_one(tmp_path):
    out = tmp_path / "run"
    r = _run(out, "--steps", "500", *_ck(100))            # the old run: checkpoints 300 and 400 kept
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(out / "checkpoints")) == ["step0000000300", "step0000000400"]
    old_ids = {manifest_run_id(str(out / "checkpoints" / k)) for k in os.listdir(out / "checkpoints")}
    # long enough that the SIGTERM below always arrives before the end, however fast the machine
    new = ["--steps", "1000", "--set", "contacts.0.k2=4000", *_ck(100)]
    proc = _start(PARDEM + ["run", SCENE, "--out", str(out), "--overwrite", *SMALL, *new])
    lines = []
    _read_until(proc, "pardem: checkpoint", lines)        # the new run's step-100 checkpoint
    proc.send_signal(signal.SIGTERM)
    text = _finish(proc, lines, timeout=120)
    assert proc.returncode == 75, text
    kept = sorted(os.listdir(out / "checkpoints"))
    kept_ids = {manifest_run_id(str(out / "checkpoints" / k)) for k in kept}
    assert kept and len(kept_ids) == 1 and not kept_ids & old_ids, kept   # the new run's, none of the old
    assert not (out / "summary.json").exists()                      # no stale "completed" summary
    r = _run(out, "--restart", str(out), *new)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["steps"] == 1000
    # SIGKILL right after an --overwrite start: nothing of the finished run is left to be taken for it
    proc = _start(PARDEM + ["run", SCENE, "--out", str(out), "--overwrite", *SMALL, *new])
    lines = []
    _read_until(proc, "pardem: T_c", lines)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "summary.json").exists() and not (out / "checkpoints").exists()


# ------------------------------------------------------------------------------ items 4, 12 (migrations)
def _one_run(out):
    """output.h5, its run series and the XDMF hold the snapshots of steps 0, 50, ..., 300 once each."""
    from pardem.io.reader import list_snapshots, read_series
    steps = list(range(0, 301, 50))
    assert [e["step"] for e in list_snapshots(out / "output.h5")] == steps
    assert read_series(out / "output.h5", "run")["step"].tolist() == steps[1:]
    grids = ET.parse(out / "output.xdmf").getroot().findall(".//Grid[@Name='bodies']/Grid")
    assert len(grids) == len(steps) and len({g.find("Time").get("Value") for g in grids}) == len(steps)


def test_sigkill_then_restart_reads_as_one_run(tmp_path):
    """SIGKILL at step 150 (checkpoint 100, snapshots to 150) on 2 ranks, then --restart on 2 ranks
    (collective HDF5 file) and on 1: each snapshot once; migrations include the checkpoint's."""
    from pardem.io.reader import list_snapshots
    opts = ["--steps", "300", "--set", "output.snapshot_interval=50", *SMALL, *_ck(100)]
    out, again = tmp_path / "run", tmp_path / "again"
    rc, text, _ = mh.run_with_timeout(mh.mpirun_cmd(2) + DRIVER + ["sigkill", "0", "150", "--", "run", SCENE,
                                                                  "--out", str(out), *opts], 300, env=mh.mpi_env())
    assert rc not in (0, None), text
    assert [e["step"] for e in list_snapshots(out / "output.h5")] == [0, 50, 100, 150]
    shutil.copytree(out, again)
    r = _run(out, "--restart", str(out), *opts, ranks=2, timeout=300)
    assert r.returncode == 0, r.stderr
    _one_run(out)
    r = _run(again, "--restart", str(again), *opts, timeout=300)      # one rank: no migrations after it
    assert r.returncode == 0, r.stderr
    _one_run(again)
    saved = json.loads((again / "checkpoints" / "step0000000100" / "manifest.json").read_text())
    migrations = saved["scalars"]["domain_migrations"]
    assert migrations > 0 and json.loads((again / "summary.json").read_text())["migrations"] == migrations
    a, b = read_state(out), read_state(again)
    for k in a:
        assert np.array_equal(a[k], b[k]), k


# ------------------------------------------------------------------------------ item 7
def test_summary_says_failed_when_one_rank_cannot_write_its_state(tmp_path):
    out = tmp_path / "run"
    rc, text, _ = mh.run_with_timeout(mh.mpirun_cmd(2) + DRIVER + ["state", "1", "--", "run", SCENE, "--out",
                                                                  str(out), "--steps", "100", *SMALL],
                                      300, env=mh.mpi_env())
    assert rc not in (0, None), text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed", summary["status"]
    assert "rank 1" in summary["message"] and "disk full" in summary["message"]
    assert "rank 1" in text and "Traceback" not in text


# ------------------------------------------------------------------------------ a failing rank aborts all
@pytest.mark.parametrize("where, rank, message", [
    ("step", 1, "injected fault in the step loop"),
    ("keyboard", 1, "SIGINT"),
    ("snapshot", 1, "disk full writing"),
    ("checkpoint", 0, "exited with status 3"),
])
def test_a_rank_that_fails_takes_the_others_down(tmp_path, where, rank, message):
    out = tmp_path / "run"
    stamp = tmp_path / "fired"
    cmd = mh.mpirun_cmd(2) + DRIVER + [where, str(rank), "--", "run", SCENE, "--out", str(out), "--steps", "200",
                                       "--set", "output.snapshot_interval=50", *SMALL, *_ck(100)]
    rc, text, _ = mh.run_with_timeout(cmd, 300, env=mh.mpi_env(PARDEM_FAULT_STAMP=stamp))
    ended = time.time()
    assert rc is not None, f"hung:\n{text}"
    assert rc != 0 and stamp.exists(), text
    assert ended - float(stamp.read_text()) < 30, text
    assert message in text and f"error on rank {rank}" in text and "aborting all ranks" in text, text


# ------------------------------------------------------------------------------ item 11 (full disk)
def test_full_disk_names_the_file_and_leaves_output_readable(tmp_path):
    from pardem.io.reader import list_snapshots
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({mounted.stderr.decode().strip()})")
    try:
        out = disk / "run"
        r = _run(out, "--steps", "400", "--set", "output.snapshot_interval=5")
        assert r.returncode == 1, r.stdout + r.stderr
        err = r.stderr.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
        assert f"disk full writing {out}" in err[0], err[0]
        entries = list_snapshots(out / "output.h5")
        assert len(entries) >= 2
        grids = ET.parse(out / "output.xdmf").getroot().findall(".//Grid[@Name='bodies']/Grid")
        assert 2 <= len(grids) <= len(entries)     # the sidecar names only snapshots the file holds
        assert {g.get("Name") for g in grids} <= {f"bodies_{e['index']:06d}" for e in entries}
    finally:
        subprocess.run(["umount", str(disk)], check=False)


# ------------------------------------------------------------------------------ item 12 (messages)
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("fin") / "run"
    r = _run(out, "--steps", "200", *_ck(50))             # checkpoints 100 and 150 kept
    assert r.returncode == 0, r.stderr
    return out


def test_refused_restart_names_the_key_that_differs(finished, tmp_path):
    r = _run(tmp_path / "x", "--restart", str(finished), "--set", "contacts.0.k2=4000")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "different scene" in r.stderr and "contacts.0.k2: 3500.0 in the checkpoint, 4000" in r.stderr


def test_corrupt_newest_checkpoint_names_the_newest_intact_one(finished, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished / "checkpoints", run / "checkpoints")
    part = run / "checkpoints" / "step0000000150" / "rank0.npz"
    part.write_bytes(part.read_bytes()[:100])
    r = _run(tmp_path / "x", "--restart", str(run))
    intact = run / "checkpoints" / "step0000000100"
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "truncated" in r.stderr and f"--restart {intact}" in r.stderr, r.stderr
    # a fresh run into that directory would leave the unfinished run's checkpoints to be restarted
    r = _run(run, "--steps", "50")
    assert r.returncode == 2 and "--restart" in r.stderr and "--overwrite" in r.stderr, r.stderr
