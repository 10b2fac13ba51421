"""The command line: `pardem curve` (docs/physics.md §2.3 calibration) and `pardem run` (scene files)."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _pardem(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pardem.cli", *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=600)


def test_curve_command_matches_branch_table(tmp_path):
    out = tmp_path / "curve.csv"
    png = tmp_path / "curve.png"
    r = _pardem("curve", "--model", "eepa", "k1=1000", "k2=3500", "f0=-0.003", "kadh=0", "n=1", "mu=0.5",
                "--path", "0,2e-5,5e-6,3e-5,0", "--points", "200", "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data.dtype.names == ("overlap", "force", "friction_limit", "branch")
    assert len(data) == 1 + 4 * 200
    d, f = data["overlap"], data["force"]
    # loading 0 -> 2e-5 on the virgin line f0 + k1 δ; δ_p = (1 - k1/k2) δ_max
    load = slice(1, 201)
    np.testing.assert_allclose(f[load], -0.003 + 1000 * d[load], rtol=1e-12)
    dp = (1 - 1000 / 3500) * 2e-5
    unl = (d > dp) & (np.arange(len(d)) > 200) & (np.arange(len(d)) <= 400)
    np.testing.assert_allclose(f[unl], -0.003 + 3500 * (d[unl] - dp), rtol=1e-12)
    idx = np.arange(len(d))
    assert (data["branch"][(idx > 200) & (idx <= 400) & (d < dp)] == 2).all()
    np.testing.assert_allclose(data["friction_limit"][load], 0.5 * 1000 * d[load], rtol=1e-12)
    assert png.stat().st_size > 1000


def test_curve_command_refuses_bad_parameters(tmp_path):
    r = _pardem("curve", "--model", "eepa", "k1=1000", "k2=300", "--path", "0,1e-5", "--out", str(tmp_path / "c.csv"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "k2" in r.stderr and "k1" in r.stderr
    r = _pardem("curve", "--model", "eepa", "k1=1000", "k2=3500", "stiff=2", "--path", "0,1e-5",
                "--out", str(tmp_path / "c.csv"))
    assert r.returncode == 2 and "stiff" in r.stderr


def test_run_command_writes_summary_and_resolved_config(tmp_path):
    out = tmp_path / "run"
    r = _pardem("run", "experiments/examples/rainfall_mould.toml", "--out", str(out), "--steps", "300",
                "--set", "insert.0.count=60", "--set", "insert.0.batch=60")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 300 and summary["bodies"] == 60 and summary["ranks"] == 1
    assert summary["simulated_time_s"] > 0 and summary["rebuilds"] >= 1
    assert "count = 60" in (out / "config.resolved.toml").read_text()
    # an existing run is not overwritten without --overwrite
    again = _pardem("run", "experiments/examples/rainfall_mould.toml", "--out", str(out), "--steps", "10")
    assert again.returncode == 2 and "--overwrite" in again.stderr


def test_run_warns_before_the_first_step_when_the_time_step_is_too_large(tmp_path):
    from pardem.stability import DT_WARN
    args = ["run", "experiments/examples/rainfall_mould.toml", "--steps", "10", "--set", "insert.0.count=20",
            "--set", "insert.0.batch=20"]
    r = _pardem(*args, "--out", str(tmp_path / "big"), "--set", f"simulation.dt_fraction={DT_WARN + 0.05}")
    assert r.returncode == 0, r.stderr
    assert f"T_c (> {DT_WARN} T_c): expect wrong results" in r.stderr
    r = _pardem(*args, "--out", str(tmp_path / "ok"), "--set", f"simulation.dt_fraction={DT_WARN}")
    assert r.returncode == 0 and "expect wrong results" not in r.stderr, r.stderr


def test_run_command_bad_config_is_one_line(tmp_path):
    r = _pardem("run", "experiments/examples/rainfall_mould.toml", "--out", str(tmp_path / "x"),
                "--set", "contacts.0.k2=10")
    assert r.returncode == 2
    assert r.stderr.startswith("pardem: error: contacts[0].k2") and r.stderr.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_check_command_reports_time_step_and_inertial_number():
    r = _pardem("check", "tests/data/uniaxial_tiny.toml", "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["bodies"] == 250 and rep["dt_fraction_of_tc"] == 0.25 and rep["dt_verdict"] == "ok"
    assert {s["stage"] for s in rep["stages"]} == {"confined", "unconfined"}
    assert all(s["inertial_number"] > 0 for s in rep["stages"]) and rep["estimated_wall_time_s"] > 0
    r = _pardem("check", "tests/data/uniaxial_tiny.toml", "--set", "simulation.dt_fraction=0.6")
    assert r.returncode == 0 and "too large" in r.stdout


def test_run_writes_snapshots_matching_final_state(tmp_path):
    from pardem.io import list_snapshots, read_snapshot
    from pardem.scene import read_state
    out = tmp_path / "snap"
    r = _pardem("run", "tests/data/compaction_small.toml", "--out", str(out), "--steps", "400",
                "--set", "output.snapshot_interval=200")
    assert r.returncode == 0, r.stderr
    assert len(list_snapshots(out / "output.h5")) == 3            # steps 0, 200, 400
    snap, state = read_snapshot(out / "output.h5", -1), read_state(out)
    assert np.array_equal(snap["id"], state["id"]) and np.array_equal(snap["position"], state["position"])
    assert (out / "output.xdmf").exists()
