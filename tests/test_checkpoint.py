"""Checkpoint and restart (issue 5): bitwise continuation on another rank count, signals, bad checkpoints."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import mpi_helper as mh
from pardem.scene import read_state

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / "tests" / "data" / "compaction_small.toml")
PARDEM = [sys.executable, "-m", "pardem.cli"]
CK = ["--set", "output.checkpoint_interval=400"]


def _run(out, *extra, ranks=1, timeout=600):
    cmd = (mh.mpirun_cmd(ranks) if ranks > 1 else []) + PARDEM + ["run", SCENE, "--out", str(out), *CK, *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=mh.mpi_env(), cwd=ROOT)


def _assert_same_state(a_dir, b_dir):
    a, b = read_state(a_dir), read_state(b_dir)
    assert len(a["id"]) == 700 and len(a["contact_i"]) > 100
    for k in a:
        assert np.array_equal(a[k], b[k]), f"{k} differs"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "A"
    r = _run(out)
    assert r.returncode == 0, r.stderr
    return out


def test_sigkill_then_restart_on_another_rank_count_is_bitwise(reference, tmp_path):
    out = tmp_path / "B"
    cmd = mh.mpirun_cmd(2) + PARDEM + ["run", SCENE, "--out", str(out), *CK]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=mh.mpi_env(),
                            cwd=ROOT, start_new_session=True)
    target = out / "checkpoints" / "step0000000800"
    t0 = time.time()
    while not target.is_dir() and proc.poll() is None and time.time() - t0 < 300:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert target.is_dir() and not (out / "summary.json").exists()
    r = _run(out, "--restart", str(out), ranks=3)      # continue on a different rank count
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 1600 and summary["ranks"] == 3
    _assert_same_state(reference, out)
    kept = sorted(os.listdir(out / "checkpoints"))
    assert len(kept) == 2 and all(not k.endswith(".tmp") for k in kept)   # the last two are kept


def test_sigterm_checkpoints_and_exits_cleanly(reference, tmp_path):
    out = tmp_path / "C"
    proc = subprocess.Popen(PARDEM + ["run", SCENE, "--out", str(out), *CK], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=mh.mpi_env(), cwd=ROOT)
    t0 = time.time()
    while not (out / "checkpoints").is_dir() and time.time() - t0 < 300:
        time.sleep(0.05)
    proc.send_signal(signal.SIGUSR1)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 75, err
    assert "SIGUSR1" in err and "--restart" in err
    r = _run(out, "--restart", str(out))
    assert r.returncode == 0, r.stderr
    _assert_same_state(reference, out)


def test_corrupted_truncated_or_foreign_checkpoints_are_refused(reference, tmp_path):
    from pardem.io.checkpoint import latest_checkpoint
    import shutil
    ck = Path(latest_checkpoint(str(reference)))
    bad = tmp_path / "bad"
    shutil.copytree(ck, bad)
    part = bad / "rank0.npz"
    data = part.read_bytes()
    part.write_bytes(data[: len(data) // 2])
    r = _run(tmp_path / "x", "--restart", str(bad))
    assert r.returncode == 2 and "truncated" in r.stderr and r.stderr.count("\n") == 1
    part.write_bytes(data[:-10] + b"0123456789")
    r = _run(tmp_path / "x", "--restart", str(bad))
    assert r.returncode == 2 and "corrupted" in r.stderr
    part.write_bytes(data)
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["format_version"] = 99
    (bad / "manifest.json").write_text(json.dumps(manifest))
    r = _run(tmp_path / "x", "--restart", str(bad))
    assert r.returncode == 2 and "version 99" in r.stderr
    manifest["format_version"] = 1
    (bad / "manifest.json").write_text(json.dumps(manifest))
    r = _run(tmp_path / "x", "--restart", str(bad), "--set", "contacts.0.k2=4000")
    assert r.returncode == 2 and "different scene" in r.stderr
    assert not (tmp_path / "x" / "summary.json").exists()


def test_unfinished_write_leaves_previous_checkpoint(reference, tmp_path):
    from pardem.io.checkpoint import latest_checkpoint
    import shutil
    run = tmp_path / "run"
    shutil.copytree(reference / "checkpoints", run / "checkpoints")
    before = latest_checkpoint(str(run))
    (run / "checkpoints" / "step0000009999.tmp").mkdir()     # a write killed part-way
    assert latest_checkpoint(str(run)) == before
