"""Uniaxial tester protocol (SPEC §6.1) on a tiny preset: stages, flow function, plots, bad input."""
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pardem.config import ConfigError
from pardem.protocols.uniaxial import expand

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "uniaxial_tiny.toml"


def _raw():
    with open(TINY, "rb") as fh:
        return tomllib.load(fh)


def _pardem(*args):
    return subprocess.run([sys.executable, "-m", "pardem.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=900)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("uni") / "run"
    r = _pardem("run", str(TINY), "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out, r


def test_flow_function_results_and_plots(tiny_run):
    out, r = tiny_run
    summary = json.loads((out / "summary.json").read_text())
    ff = summary["flow_function"]
    assert [round(x["sigma1_kPa"]) for x in ff] == [4, 8]
    for row in ff:
        assert row["sigma1_kPa"] >= row["sigma1_kPa"] and row["sigma_u_kPa"] > 0
        assert 0.3 < row["porosity_after_unloading"] < 0.7 and row["coordination_at_peak"] > 2
        assert 0 < row["strain_at_peak"] < 0.06
    # cohesive powder: the stronger consolidation gives the stronger sample (SPEC §6.1, flow function)
    assert ff[1]["sigma_u_kPa"] > ff[0]["sigma_u_kPa"]
    assert 0.3 < summary["fill_porosity"] < 0.8
    assert (out / "flow_function.csv").read_text().startswith("sigma1_kPa,sigma_u_kPa")
    for name in ("confined_stress_strain", "porosity_stress", "unconfined_stress_strain", "flow_function",
                 "unconfined_coordination", "normalised_strength"):
        assert (out / "plots" / f"{name}.png").stat().st_size > 5000
    assert "[confined_0]" in r.stdout and "steps/s" in r.stdout and "ETA" in r.stdout


def test_levels_as_separate_jobs_and_collect(tiny_run, tmp_path):
    """--fill-only, then --level K per job, then collect: the same flow function as one job."""
    out = tmp_path / "split"
    assert _pardem("run", str(TINY), "--out", str(out), "--fill-only").returncode == 0
    assert _pardem("run", str(TINY), "--out", str(out), "--level", "1").returncode == 0
    r = _pardem("collect", str(out))
    assert r.returncode == 1 and "levels [0]" in r.stderr            # level 0 not run yet: reported
    assert _pardem("run", str(TINY), "--out", str(out), "--level", "0").returncode == 0
    r = _pardem("collect", str(out))
    assert r.returncode == 0, r.stderr
    one = json.loads((tiny_run[0] / "summary.json").read_text())["flow_function"]
    split = [l.split(",") for l in (out / "flow_function.csv").read_text().splitlines()[1:]]
    assert [float(s[1]) for s in split] == pytest.approx([x["sigma_u_kPa"] for x in one], rel=1e-5)


def test_unreached_level_ends_with_message_and_keeps_data(tmp_path):
    out = tmp_path / "unreached"
    r = _pardem("run", str(TINY), "--out", str(out), "--set", "uniaxial.levels_kPa=[4.0, 500.0]",
                "--set", "uniaxial.stage_max_time=0.5")
    assert r.returncode == 0, r.stderr
    assert "did not reach [500.0] kPa" in r.stderr and "time budget" in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["flow_function"]) == 1
    assert (out / "plots" / "confined_stress_strain.png").exists()


@pytest.mark.parametrize("change,fragment", [
    (("uniaxial", "mould_diamter", 0.01), "uniaxial.mould_diamter: unknown key"),
    (("uniaxial", "mould_diameter", 0.004), "smaller than five particle"),
    (("uniaxial", "count", 200000), "cannot be rained into the mould"),
    (("uniaxial", "species", "powder"), "unknown species"),
    (("domain", None, {"lo": [0, 0, 0], "hi": [1, 1, 1]}), "domain: not allowed"),
])
def test_bad_presets_refused(change, fragment):
    raw = _raw()
    table, key, value = change
    if key is None:
        raw[table] = value
    else:
        raw[table][key] = value
    with pytest.raises(ConfigError, match=fragment):
        expand(raw)


def test_unstable_run_keeps_data_and_names_the_cause(tmp_path):
    out = tmp_path / "unstable"
    r = _pardem("run", str(TINY), "--out", str(out), "--set", "simulation.dt_fraction=1.6")
    assert r.returncode == 1
    assert "unstable at step" in r.stderr and "overlap" in r.stderr and "1.6 T_c" in r.stderr
    assert (out / "loading_series.csv").exists() and (out / "summary.json").exists()


def test_two_ranks_exit_zero_and_same_levels(tmp_path):
    """`mpirun -n 2 pardem run PRESET` (what make run does) succeeds on every rank."""
    import mpi_helper as mh
    out = tmp_path / "two"
    r = subprocess.run(mh.mpirun_cmd(2) + [sys.executable, "-m", "pardem.cli", "run", str(TINY), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=900, env=mh.mpi_env())
    assert r.returncode == 0, r.stderr
    assert len(json.loads((out / "summary.json").read_text())["flow_function"]) == 2
