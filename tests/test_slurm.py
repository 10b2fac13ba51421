"""Slurm job scripts and ``pardem submit`` (issue 8), on a real one-node Slurm cluster.

The module fixture installs Slurm if needed (tests/slurm_fixture.py), starts munged, slurmctld and
slurmd under a temporary directory, submits every workflow at once (so that the jobs and the
reference runs share the two cores instead of running one after another), and stops the daemons
afterwards. The tests then wait for their own jobs:

* uniaxial: fill → level array → collect gives the flow function of a direct ``pardem run``;
* requeue: a ``run`` job with a 1-minute limit gets USR1, checkpoints (status 75), requeues itself,
  resumes with --restart and ends bitwise equal to an uninterrupted run;
* scaling: the array over a sweep and its collect CSV.

The cheap checks (profile refusals, dry run, scaling collect) need no cluster.
"""
from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from slurm_fixture import LocalSlurm, ensure_installed

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "uniaxial_tiny.toml"
COMPACTION = ROOT / "tests" / "data" / "compaction_small.toml"
LARGE_SILO = ROOT / "experiments" / "silo" / "large_cluster.toml"
PARDEM = [sys.executable, "-m", "pardem.cli"]
# the requeue run: ~60 s of work on one core, against a 1-minute limit with USR1 20 s before it
# (slurmctld checks every 30 s, so the signal comes 10-40 s after the start)
# 100 000 steps take about 60 s of CPU on an idle core here (2026-12-14 engine): longer than the
# 40 s before the time-limit signal, so the job is always signalled and requeued at least once.
REQUEUE_STEPS = 100000
REQUEUE_SETS = [f"run.steps={REQUEUE_STEPS}", "run.log_interval=5000", "walls.1.motion.velocity=[0.0,0.0,-0.01]"]
SCALING_SWEEP = ["insert.0.count=300,600", "run.steps=300"]


def _sets(items):
    return [w for s in items for w in ("--set", s)]


def _env(extra=None):
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    if os.geteuid() == 0:
        env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    env.update(extra or {})
    return env


def _submit(cluster, cwd, *args):
    r = subprocess.run([*PARDEM, "submit", *args], cwd=cwd, capture_output=True, text=True,
                       env=_env(cluster.env if cluster else None), timeout=300)
    return r


def _profile(path, **kw):
    lines = [f"{k} = {json.dumps(v)}" for k, v in kw.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------- no cluster needed

def test_refusals_are_one_line_and_submit_nothing(tmp_path):
    good = _profile(tmp_path / "good.toml", partition="debug")
    cases = [
        (["bogus", str(COMPACTION), "--profile", str(good)], "unknown workflow 'bogus'"),
        (["run", str(COMPACTION)], "'partition' is required"),
        (["run", str(COMPACTION), "--profile", str(_profile(tmp_path / "np.toml", qos="high"))],
         "'partition' is required"),
        (["run", str(COMPACTION), "--profile", str(_profile(tmp_path / "uk.toml", partition="x", walltime="1:00:00"))],
         "unknown key 'walltime'"),
        (["run", str(COMPACTION), "--profile", str(_profile(tmp_path / "t.toml", partition="x", time_limit="90"))],
         "time_limit"),
        (["run", str(COMPACTION), "--profile", str(_profile(tmp_path / "s.toml", partition="x",
                                                            time_limit="00:01:00", signal_seconds=60))],
         "signal_seconds"),
        (["run", str(COMPACTION), "--profile", str(_profile(tmp_path / "r.toml", partition="x", nodes=0))],
         "nodes = 0"),
        (["uniaxial", str(COMPACTION), "--profile", str(good)], "not a uniaxial preset"),
        (["run", str(COMPACTION), "--profile", str(good), "--set", "run.stepz=5"], "stepz"),
        (["scaling", str(COMPACTION), "--profile", str(good)], "--sweep"),
    ]
    # a fake sbatch on PATH records any call: nothing may be submitted when the input is refused
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "sbatch").write_text(f"#!/bin/sh\necho called >> {tmp_path}/sbatch_calls\necho 1\n")
    (fake / "sbatch").chmod(0o755)
    for args, fragment in cases:
        r = subprocess.run([*PARDEM, "submit", *args], cwd=tmp_path, capture_output=True, text=True,
                           env=_env({"PATH": f"{fake}:{os.environ['PATH']}"}), timeout=120)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("pardem: error:") and fragment in lines[0], (args, r.stderr)
    assert not (tmp_path / "sbatch_calls").exists()
    assert not (tmp_path / "runs").exists()


def test_dry_run_prints_filled_scripts(tmp_path):
    prof = _profile(tmp_path / "site.toml", partition="batch", account="proj7", qos="normal", nodes=2,
                    ranks_per_node=64, time_limit="1-02:00:00", signal_seconds=600,
                    modules=["openmpi/4.1", "hdf5/1.14-mpi"], extra_sbatch=["--mem=0", "#SBATCH --exclusive"])
    for args, labels in [(["uniaxial", str(TINY)], ["fill", "levels", "collect"]),
                         (["run", str(COMPACTION), "--set", "run.steps=10"], ["run"]),
                         (["run", str(LARGE_SILO)], ["run"]),           # a silo preset: the cluster example
                         (["scaling", str(COMPACTION), "--sweep", "insert.0.count=100,200",
                           "--sweep", "decomposition.balance_every=0,5", "--sweep", "ranks=32,128"],
                          ["array", "collect"])]:
        r = _submit(None, tmp_path, *args, "--profile", str(prof), "--dry-run")
        assert r.returncode == 0, r.stderr
        out = r.stdout
        assert not re.search(r"\{\{[A-Z_]+\}\}", out)                # every placeholder filled
        scripts = re.split(r"^### pardem submit --dry-run: (\w+): (.*) < script\n", out, flags=re.M)
        found = scripts[1::3]
        assert found == labels, out[:2000]
        for label, cmd, text in zip(scripts[1::3], scripts[2::3], scripts[3::3]):
            text = re.split(r"^### pardem submit --dry-run: ", text, flags=re.M)[0]
            assert text.startswith("#!/bin/bash")
            for line in ("#SBATCH --partition=batch", "#SBATCH --account=proj7", "#SBATCH --qos=normal",
                         "#SBATCH --mem=0", "#SBATCH --exclusive", "PARDEM_MODULES=(openmpi/4.1 hdf5/1.14-mpi)"):
                assert line in text, (label, line)
            if label != "collect":
                for line in ("#SBATCH --nodes=2", "#SBATCH --ntasks-per-node=64", "#SBATCH --time=26:00:00",
                             "#SBATCH --signal=B:USR1@600", "#SBATCH --requeue", "trap pardem_on_signal USR1",
                             "scontrol requeue"):
                    assert line in text, (label, line)
            syntax = subprocess.run(["bash", "-n"], input=text, capture_output=True, text=True)
            assert syntax.returncode == 0, (label, syntax.stderr)
            if label == "levels":
                assert "--array=0-1" in cmd and "--dependency=afterok:<fill>" in cmd and "PARDEM_RUN_DIR=" in cmd
            if label == "collect" and args[0] == "uniaxial":
                assert "--dependency=afterany:<levels>" in cmd
            if label == "array":
                assert "--array=0-7" in cmd
    assert "ranks=128" in out and not (tmp_path / "runs").exists()
    r = _submit(None, tmp_path, "scaling", str(COMPACTION), "--sweep", "ranks=256", "--profile", str(prof),
                "--dry-run")
    assert r.returncode == 2 and "more than the 128 ranks" in r.stderr


def test_scaling_collect_reports_missing_tasks(tmp_path):
    lst = tmp_path / "sweep.txt"
    lst.write_text("# comment\ninsert.0.count=100\n\ninsert.0.count=200 ranks=2\n")
    d = tmp_path / "42_0"
    d.mkdir()
    (d / "summary.json").write_text(json.dumps({"status": "completed", "ranks": 1, "bodies": 100, "steps": 50,
                                                "wall_time_s": 2.0, "rebuilds": 3}))
    out = tmp_path / "s.csv"
    cmd = [sys.executable, "-m", "pardem.submit", "scaling-collect", "--list", str(lst), "--base", str(tmp_path),
           "--array-job", "42", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 1 and "tasks [1]" in r.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 1 and rows[0]["overrides"] == "insert.0.count=100" and float(rows[0]["steps_per_s"]) == 25
    (tmp_path / "42_1").mkdir()
    (tmp_path / "42_1" / "summary.json").write_text((d / "summary.json").read_text())
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert [r["task"] for r in csv.DictReader(out.open())] == ["0", "1"]


# ---------------------------------------------------------------- on a one-node Slurm cluster

@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    why = ensure_installed()
    if why:
        pytest.skip(why)
    c = LocalSlurm(tmp_path_factory.mktemp("slurm"))
    try:
        c.start()
        yield c
    finally:
        c.stop()


class Launched:
    """Everything submitted or started at once by the ``launched`` fixture."""

    def __init__(self, cluster, work):
        self.cluster, self.work = cluster, work
        self.t0 = time.monotonic()
        self.ids, self.refs, self.submit_out = {}, {}, {}

    def reference(self, name, args):
        out = self.work / "ref" / name
        log = open(self.work / f"ref_{name}.log", "w")
        self.refs[name] = (subprocess.Popen([*PARDEM, "run", *args, "--out", str(out)], cwd=self.work,
                                            stdout=log, stderr=subprocess.STDOUT, env=_env()), out)
        log.close()

    def wait_reference(self, name, timeout):
        p, out = self.refs[name]
        p.wait(timeout=timeout)
        assert p.returncode == 0, (self.work / f"ref_{name}.log").read_text()[-3000:]
        return out

    def job_log(self, name, job):
        return (self.work / "runs" / name / f"slurm-{job}.out").read_text()


@pytest.fixture(scope="module")
def launched(cluster, tmp_path_factory):
    work = tmp_path_factory.mktemp("submit")
    L = Launched(cluster, work)
    profile = _profile(work / "requeue.toml", partition="debug", time_limit="00:01:00", signal_seconds=20)
    r = _submit(cluster, work, "run", str(COMPACTION), "--profile", str(profile), "--name", "requeue",
                *_sets(REQUEUE_SETS))
    assert r.returncode == 0, r.stderr
    L.ids["run"] = r.stdout.split()[-1]
    profile = _profile(work / "site.toml", partition="debug", time_limit="00:20:00", signal_seconds=60)
    r = _submit(cluster, work, "uniaxial", str(TINY), "--profile", str(profile))
    assert r.returncode == 0, r.stderr
    L.ids["fill"], L.ids["levels"], L.ids["collect"] = r.stdout.split()[-3:]
    L.submit_out["uniaxial"] = r.stdout
    r = _submit(cluster, work, "scaling", str(COMPACTION), "--profile", str(profile), "--name", "scaling",
                *[w for s in SCALING_SWEEP for w in ("--sweep", s)])
    assert r.returncode == 0, r.stderr
    L.ids["array"], L.ids["scaling_collect"] = r.stdout.split()[-2:]
    L.reference("requeue", [str(COMPACTION), *_sets(REQUEUE_SETS)])
    L.reference("uniaxial", [str(TINY)])
    return L


def _states(cluster, ids, timeout):
    try:
        return cluster.wait(ids, timeout=timeout)
    except TimeoutError as exc:
        pytest.fail(str(exc)[-6000:])


@pytest.mark.timeout(1200)
def test_uniaxial_chain_matches_direct_run(launched):
    L, c = launched, launched.cluster
    states = _states(c, [L.ids["fill"], L.ids["levels"], L.ids["collect"]], timeout=1000)
    run_dir = L.work / "runs" / "uniaxial_tiny" / L.ids["fill"]
    full = [p.read_text() for p in sorted((L.work / "runs" / "uniaxial_tiny").glob("slurm-*.out"))]
    logs = "\n".join(t[-2000:] for t in full)               # tails, for the failure message only
    assert set(states.values()) == {"COMPLETED"}, f"{states}\n{logs}"
    assert len(states) == 4                                   # fill, two array tasks, collect
    assert f"results in {run_dir}" in L.submit_out["uniaxial"]
    # Debian's Slurm has PMIx: no mpirun fallback. The launcher line is near the top of each log,
    # before the progress lines, so search whole logs (a tail can miss it).
    assert any("launcher: srun -n 1 --mpi=pmix" in t for t in full), logs
    ref = L.wait_reference("uniaxial", timeout=900)
    got = list(csv.DictReader((run_dir / "flow_function.csv").open()))
    want = list(csv.DictReader((ref / "flow_function.csv").open()))
    assert len(got) == len(want) == 2
    assert [float(r["sigma_u_kPa"]) for r in got] == pytest.approx([float(r["sigma_u_kPa"]) for r in want], rel=1e-6)
    for k in range(2):   # full precision, per level
        a = json.loads((run_dir / f"level_{k}" / "result.json").read_text())
        b = json.loads((ref / f"level_{k}" / "result.json").read_text())
        assert a["sigma_u_kPa"] == pytest.approx(b["sigma_u_kPa"], rel=1e-6)
        assert a["sigma1_kPa"] == pytest.approx(b["sigma1_kPa"], rel=1e-6)
    assert (run_dir / "plots" / "flow_function.png").exists()


@pytest.mark.timeout(600)
def test_collect_job_fails_naming_missing_levels(launched):
    """The collect job after a failed level (or a failed fill) exits non-zero and says what is missing."""
    import shutil
    from pardem.submit import load_profile, render, template_values
    L, c = launched, launched.cluster
    _states(c, [L.ids["collect"]], timeout=1000)
    full = L.work / "runs" / "uniaxial_tiny" / L.ids["fill"]
    partial, nofill = L.work / "partial", L.work / "nofill"
    shutil.copytree(full, partial)
    (partial / "level_1" / "result.json").unlink()
    nofill.mkdir()
    prof = load_profile(_profile(L.work / "collect.toml", partition="debug", time_limit="00:10:00"))
    script = render("uniaxial_collect.sbatch", template_values(prof, "collectcheck", TINY, [], L.work))
    ids = []
    for d in (partial, nofill):
        r = subprocess.run(["sbatch", "--parsable", f"--export=ALL,PARDEM_RUN_DIR={d}"], input=script, text=True,
                           capture_output=True, cwd=L.work, env=_env(c.env), timeout=60)
        assert r.returncode == 0, r.stderr
        ids.append(r.stdout.strip().split(";")[0])
    states = _states(c, ids, timeout=300)
    assert states == {ids[0]: "FAILED", ids[1]: "FAILED"}, states
    log = (L.work / f"slurm-{ids[0]}.out").read_text()
    assert "levels [1] have no result" in log and "the flow function is incomplete" in log, log
    assert "holds no fill" in (L.work / f"slurm-{ids[1]}.out").read_text()
    assert c.jobs(ids[0])[0]["ExitCode"] == "1:0"


@pytest.mark.timeout(1200)
def test_time_limit_signal_checkpoint_requeue_resume(launched):
    L, c = launched, launched.cluster
    jid = L.ids["run"]
    states = _states(c, [jid], timeout=900)
    log = L.job_log("requeue", jid)
    assert states == {jid: "COMPLETED"}, log[-4000:]
    job = c.jobs(jid)[0]
    assert int(job["Restarts"]) >= 1, ("the run finished before the time-limit signal: this machine is faster "
                                       "than the test assumes; raise run.steps in REQUEUE_SETS\n" + log[-4000:])
    assert "received USR1" in log and "step exited with status 75" in log and "requeueing job" in log, log[-4000:]
    assert re.search(r"--restart \S+", log), log[-4000:]
    run_dir = L.work / "runs" / "requeue" / jid
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["steps"] == REQUEUE_STEPS and summary["restarted_from"]
    from pardem.scene import read_state
    ref = L.wait_reference("requeue", timeout=600)
    _assert_same_state(read_state(str(run_dir)), read_state(str(ref)))


def _assert_same_state(a, b):
    """Bodies bitwise equal; contacts: the same pairs with the same history, bitwise.

    After a restart the first neighbour build uses twice the skin (Simulation.restore_state), so
    until the next rebuild the pair list also holds pairs that never touch, with zero history; a
    settled bed may not rebuild again before the end, so those extra rows can reach the final
    state. They must be all zero; every other row must match the uninterrupted run exactly."""
    assert a.keys() == b.keys()
    for k in ("id", "position", "velocity", "angular_velocity", "angular_momentum", "orientation"):
        assert np.array_equal(a[k], b[k]), k
    pa = {(i, j): h for i, j, h in zip(a["contact_i"], a["contact_j"], a["contact_history"])}
    pb = {(i, j): h for i, j, h in zip(b["contact_i"], b["contact_j"], b["contact_history"])}
    touching_a = {k for k, h in pa.items() if np.any(h != 0)}
    touching_b = {k for k, h in pb.items() if np.any(h != 0)}
    assert touching_a == touching_b and len(touching_a) > 100
    assert all(np.array_equal(pa[k], pb[k]) for k in touching_a)
    for extra in (set(pa) ^ set(pb)):
        assert not np.any((pa.get(extra) if extra in pa else pb[extra]) != 0), extra


@pytest.mark.timeout(1200)
def test_scaling_array_and_collect(launched):
    L, c = launched, launched.cluster
    states = _states(c, [L.ids["array"], L.ids["scaling_collect"]], timeout=900)
    base = L.work / "runs" / "scaling"
    logs = "\n".join(p.read_text()[-1500:] for p in sorted(base.glob("slurm-*.out")))
    assert set(states.values()) == {"COMPLETED"} and len(states) == 3, f"{states}\n{logs}"
    rows = list(csv.DictReader((base / f"{L.ids['array']}_scaling.csv").open()))
    assert [r["overrides"] for r in rows] == ["insert.0.count=300 run.steps=300", "insert.0.count=600 run.steps=300"]
    assert [int(r["bodies"]) for r in rows] == [300, 600] and all(int(r["steps"]) == 300 for r in rows)
