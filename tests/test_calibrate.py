"""`pardem calibrate` (pardem/calibrate.py): bad input, the objective, reuse of evaluations, the
Slurm chains (dry run) and an end-to-end calibration of a tiny preset."""
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pardem import calibrate as cal
from pardem.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "uniaxial_tiny.toml"
FIT = "contacts.0.k2,contacts.0.f0"
BOUNDS = "--bounds=2500:5000,-0.004:-0.002"


def _write(path, text):
    path.write_text(text)
    return path


@pytest.fixture
def measured(tmp_path):
    return _write(tmp_path / "flow.csv", "sigma1_kPa,sigma_u_kPa,std_kPa\n4.0,1.2,0.2\n8.0,1.9,0.3\n")


def _main(argv):
    return cal.main(build_parser().parse_args(["calibrate", *argv]))


BAD = [
    (["--measured", "{tmp}/none.csv"], "--measured: no such file"),
    (["--measured", "{tmp}/nocol.csv"], "has no column 'sigma_u_kPa'"),
    (["--measured", "{tmp}/nan.csv"], "line 3: sigma_u_kPa = 'x' is not a number"),
    (["--compression", "{tmp}/none.csv"], "--compression: no such file"),
    (["--compression", "{tmp}/cnocol.csv"], "neither the columns sigma_kPa,porosity nor strain,sigma_kPa"),
    (["--compression", "{tmp}/cnan.csv"], "line 2: porosity = 'abc' is not a number"),
    (["--compression", "{tmp}/chigh.csv"], "above the highest consolidation level 8 kPa"),
    (["--fit", "contacts.0.k2,contacts.0.nokey"], "--fit contacts.0.nokey: no such key"),
    (["--fit", "contacts.0.model"], "holds 'eepa' there, not a number"),
    (["--fit", "contacts.7.k2"], "--fit contacts.7.k2: no such key"),
    (["--bounds=1000:2000"], "1 range(s) for 2 fitted key(s)"),
    (["--bounds=1000-2000,1:2"], "not LO:HI with two numbers"),
    (["--bounds=abc:2000,1:2"], "not LO:HI with two numbers"),
    (["--bounds=5000:3000,-0.004:-0.002"], "empty range"),
    (["--bounds="], "--bounds: give one LO:HI range per fitted key"),
    (["--budget", "0"], "--budget 0"),
    (["--jobs", "0"], "--jobs 0"),
    (["--set", "uniaxial.count=200000"], "cannot be rained into the mould"),
]


@pytest.mark.parametrize("change,fragment", BAD)
def test_bad_input_refused_with_one_line_before_any_run(tmp_path, measured, capsys, change, fragment):
    _write(tmp_path / "nocol.csv", "sigma1_kPa,sigma_u\n4,1\n")
    _write(tmp_path / "nan.csv", "sigma1_kPa,sigma_u_kPa\n4,1\n8,x\n")
    _write(tmp_path / "cnocol.csv", "stress,eta\n4,0.5\n")
    _write(tmp_path / "cnan.csv", "sigma_kPa,porosity\n4,abc\n")
    _write(tmp_path / "chigh.csv", "sigma_kPa,porosity\n4,0.5\n20,0.45\n")
    opts = {"--measured": str(measured), "--fit": FIT, "--bounds": BOUNDS.split("=", 1)[1],
            "--out": str(tmp_path / "cal")}
    extra = []
    change = [c.replace("{tmp}", str(tmp_path)) for c in change]
    for i, c in enumerate(change):                # --key value and --key=value replace the defaults
        key = c.split("=", 1)[0]
        if key in opts:
            opts[key] = c.split("=", 1)[1] if "=" in c else change[i + 1]
        elif c.startswith("--") and "=" not in c:
            extra += [c, change[i + 1]]
    argv = [f"{k}={v}" for k, v in opts.items()]
    rc = _main([str(TINY), *argv, *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pardem: error:") and fragment in lines[0], err
    assert not (tmp_path / "cal").exists()                 # refused before anything is written or run


def test_objective_on_known_data():
    meas = {"sigma1_kPa": np.array([4.0, 8.0]), "sigma_u_kPa": np.array([1.0, 2.0]), "std_kPa": np.array([0.1, 0.4])}
    # relative errors +0.1 and -0.2, weights (1/0.1)^2 = 100 and (2/0.4)^2 = 25
    f = cal.flow_errors([1.1, 1.6], meas)
    assert f["errors"] == pytest.approx([0.1, -0.2])
    assert f["rms"] == pytest.approx(math.sqrt((100 * 0.01 + 25 * 0.04) / 125))
    no_std = {k: v for k, v in meas.items() if k != "std_kPa"}
    assert cal.flow_errors([1.1, 1.6], no_std)["rms"] == pytest.approx(math.sqrt((0.01 + 0.04) / 2))
    # a level without a result counts as a relative error of 1
    assert cal.flow_errors([1.0, float("nan")], no_std)["errors"] == pytest.approx([0.0, 1.0])
    # porosity against stress: the simulated curve is read at the measured stresses (its rising envelope)
    loading = {"sigma_kPa": np.array([1.0, 2.0, 1.5, 4.0, 8.0]), "porosity": np.array([0.6, 0.55, 0.9, 0.5, 0.4]),
               "strain": np.array([0.01, 0.02, 0.03, 0.04, 0.05])}
    comp = {"form": "porosity", "x": np.array([2.0, 6.0]), "y": np.array([0.5, 0.5])}
    c = cal.compression_errors(loading, comp)          # a flat curve: errors relative to its porosity
    assert c["errors"] == pytest.approx([0.1, -0.1])
    assert c["rms"] == pytest.approx(0.1)
    comp = {"form": "porosity", "x": np.array([2.0, 6.0]), "y": np.array([0.5, 0.4])}
    assert cal.compression_errors(loading, comp)["errors"] == pytest.approx([0.5, 0.5])   # / the range 0.1
    # stress against strain, normalised by the largest measured stress
    comp = {"form": "stress", "x": np.array([0.02, 0.05]), "y": np.array([2.0, 10.0])}
    assert cal.compression_errors(loading, comp)["errors"] == pytest.approx([0.0, -0.2])
    total = cal.objective([1.1, 1.6], meas, loading, comp)
    assert total["objective"] == pytest.approx(f["rms"] ** 2 + 0.2**2 / 2)
    assert total["rms_compression"] == pytest.approx(math.sqrt(0.02))
    assert cal.objective([1.0, 2.0], meas)["objective"] == 0.0


def test_bounds_and_fit_parsing():
    raw = {"contacts": [{"k2": 3500.0, "f0": -0.003, "model": "eepa"}]}
    assert cal.parse_fit(raw, " contacts.0.k2 , contacts.0.f0", "p.toml") == ["contacts.0.k2", "contacts.0.f0"]
    assert cal.parse_bounds("1e3:5e3, -0.004:-0.001", ["a", "b"]) == [(1000.0, 5000.0), (-0.004, -0.001)]
    with pytest.raises(cal.CalibrationError, match="named twice"):
        cal.parse_fit(raw, "contacts.0.k2,contacts.0.k2", "p.toml")


# ---------------------------------------------------------------- the search on a model instead of runs

TRUE = {"contacts.0.k2": 3500.0, "contacts.0.f0": -0.003}


def _model_sigma_u(params, seed, levels):
    """A stand-in for the uniaxial run: σ_u = 1000 |f0| / 3 + 0.1 (k2 / 3500) σ1, with ±1 % seed noise."""
    a = 1000 * abs(params["contacts.0.f0"]) / 3
    b = 0.1 * params["contacts.0.k2"] / 3500
    return [(a + b * s1) * (1 + 0.01 * math.sin(seed)) for s1 in levels]


class ModelRunner:
    """Records each evaluation it is asked to make; ``stop_after`` new ones, it is 'interrupted'."""

    def __init__(self, stop_after=None):
        self.made = []
        self.stop_after = stop_after

    def run(self, evals):
        from pardem.protocols.stages import Interrupted
        for ev in evals:
            if ev.load() is not None:
                continue
            if self.stop_after is not None and len(self.made) >= self.stop_after:
                raise Interrupted("stopped", "")
            self.made.append((tuple(ev.params.values()), ev.seed))
            ev.record(_model_sigma_u(ev.params, ev.seed, ev.setup.levels), cal.read_loading(ev.dir))


def _model_setup(tmp_path, budget=8):
    levels = [4.0, 8.0]
    su = _model_sigma_u(TRUE, 0, levels)
    tmp_path.mkdir(parents=True, exist_ok=True)
    flow = _write(tmp_path / "model_flow.csv", "sigma1_kPa,sigma_u_kPa\n" + "".join(
        f"{s1},{v}\n" for s1, v in zip(levels, su)))
    return cal.Setup(str(TINY), str(flow), None, FIT, "2500:5000,-0.0042:-0.0024", str(tmp_path / "cal"),
                     budget=budget, seeds=3)


def test_search_recovers_a_model_optimum_and_an_interrupted_search_continues(tmp_path):
    """The whole calibration on a cheap model: it finds the known optimum (bounds not centred on it),
    repeats the best point with 3 seeds, and a calibration interrupted twice makes exactly the
    evaluations of an uninterrupted one, with the same result."""
    setup = _model_setup(tmp_path / "a")
    whole = ModelRunner()
    res = cal.calibrate(setup, whole, log=lambda *_: None)
    assert len(whole.made) == 10 and res["seeds"] == [2024, 2025, 2026]
    for k, (lo, hi) in zip(setup.keys, setup.bounds):
        assert abs(res["best"][k] - TRUE[k]) < 0.15 * (hi - lo), (k, res["best"])
        assert 0 < res["uncertainty_half_width"][k] < (hi - lo)
    assert res["objective_sd"] > 0 and len(res["sigma_u_kPa_sd"]) == 2
    rows = (tmp_path / "a" / "cal" / "evaluations.csv").read_text().splitlines()
    assert len(rows) == 11 and [r.split(",")[1] for r in rows[1:]].count("seed") == 2
    for name in ("flow_function", "convergence", "objective_pairs"):
        assert (tmp_path / "a" / "cal" / "plots" / f"{name}.png").stat().st_size > 5000

    from pardem.protocols.stages import Interrupted
    setup = _model_setup(tmp_path / "b")
    made = []
    for stop in (3, 5):
        part = ModelRunner(stop_after=stop)
        with pytest.raises(Interrupted):
            cal.calibrate(setup, part, log=lambda *_: None)
        made += part.made
    rest = ModelRunner()
    again = cal.calibrate(setup, rest, log=lambda *_: None)
    assert made + rest.made == whole.made                    # nothing made twice, nothing skipped
    assert again["best"] == res["best"] and again["objective_mean"] == res["objective_mean"]


# ---------------------------------------------------------------- end to end on the tiny preset

@pytest.fixture(scope="module")
def tiny_calibration(tmp_path_factory):
    """Budget 3 (2 design points + 1 Bayesian step), one seed, two levels, 2 workers; 200 paired
    spheres and a faster platen than the tiny preset's, to keep the three runs short."""
    tmp = tmp_path_factory.mktemp("cal")
    flow = _write(tmp / "flow.csv", "sigma1_kPa,sigma_u_kPa,std_kPa\n4.0,1.2,0.2\n8.0,1.9,0.3\n")
    comp = _write(tmp / "comp.csv", "sigma_kPa,porosity\n2.0,0.55\n6.0,0.5\n")
    out = tmp / "cal"
    argv = ["calibrate", str(TINY), "--measured", str(flow), "--compression", str(comp), "--fit", FIT, BOUNDS,
            "--out", str(out), "--budget", "3", "--initial", "2", "--seeds", "1", "--jobs", "2",
            "--set", "uniaxial.count=200", "--set", "uniaxial.confined_speed=0.01"]
    r = subprocess.run([sys.executable, "-m", "pardem.cli", *argv], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, argv, r


def test_end_to_end_tiny(tiny_calibration):
    out, _, r = tiny_calibration
    res = json.loads((out / "calibration.json").read_text())
    assert set(res["best"]) == {"contacts.0.k2", "contacts.0.f0"}
    assert 2500 <= res["best"]["contacts.0.k2"] <= 5000 and -0.004 <= res["best"]["contacts.0.f0"] <= -0.002
    assert res["levels_kPa"] == [4.0, 8.0] and len(res["sigma_u_kPa_mean"]) == 2
    assert res["evaluations"] == 3 and res["seeds"] == [2024]
    rows = (out / "evaluations.csv").read_text().splitlines()
    assert rows[0].startswith("index,phase,seed,contacts.0.k2,contacts.0.f0,objective,rms_flow,rms_compression")
    assert [row.split(",")[1] for row in rows[1:]] == ["initial", "initial", "search"]
    for row in rows[1:]:
        d = out / row.split(",")[-1]
        obj = json.loads((d / "objective.json").read_text())
        assert obj["objective"] == pytest.approx(obj["rms_flow"] ** 2 + obj["rms_compression"] ** 2)
        assert (d / "level_0" / "result.json").exists() and (d / "level_1" / "result.json").exists()
        # the run used the candidate's parameters, the measured levels and the seed
        toml = (d / "config.resolved.toml").read_text()
        assert "levels_kPa = [4.0, 8.0]" in toml
    for name in ("flow_function", "compression", "convergence", "objective_pairs"):
        assert (out / "plots" / f"{name}.png").stat().st_size > 5000
    assert "pardem: best contacts.0.k2 = " in r.stdout


def test_rerun_reuses_evaluations_and_continues_a_part(tiny_calibration, tmp_path, monkeypatch):
    """A rerun runs nothing that finished; an evaluation cut short (objective and one level gone)
    runs only that level again."""
    src, argv, _ = tiny_calibration
    out = tmp_path / "cal"
    shutil.copytree(src, out)
    before = json.loads((out / "calibration.json").read_text())
    started = []
    real = subprocess.Popen

    def spy(cmd, *a, **kw):
        if "pardem.cli" in cmd:                  # (other libraries may start processes of their own)
            started.append(cmd)
        return real(cmd, *a, **kw)
    monkeypatch.setattr(cal.subprocess, "Popen", spy)
    argv = [a if a != str(src) else str(out) for a in argv[1:]]
    assert _main(argv) == 0
    assert started == []
    assert json.loads((out / "calibration.json").read_text())["best"] == before["best"]
    first = out / (out / "evaluations.csv").read_text().splitlines()[1].split(",")[-1]
    (first / "objective.json").unlink()
    shutil.rmtree(first / "level_1")
    assert _main(argv) == 0
    assert len(started) == 1 and "--level" in started[0] and started[0][started[0].index("--level") + 1] == "1"
    assert str(first) in started[0]
    assert (first / "level_1" / "result.json").exists()
    assert json.loads((out / "calibration.json").read_text())["best"] == before["best"]


def test_slurm_dry_run_prints_one_chain_per_design_point(tmp_path, measured, capsys):
    prof = _write(tmp_path / "site.toml", 'partition = "batch"\n')
    out = tmp_path / "cal"
    rc = _main([str(TINY), "--measured", str(measured), "--fit", FIT, BOUNDS, "--out", str(out), "--budget", "4",
                "--initial", "2", "--slurm", "--profile", str(prof), "--dry-run"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    heads = re.findall(r"^### pardem submit --dry-run: (\w+): (.*) < script$", cap.out, flags=re.M)
    assert [h[0] for h in heads] == ["fill", "levels", "collect"] * 2
    dirs = [re.search(r"PARDEM_RUN_DIR=(\S+)", cmd).group(1) for _, cmd in heads]
    assert dirs[0] == dirs[1] == dirs[2] != dirs[3] and os.path.dirname(dirs[0]) == str((out / "evals").resolve())
    assert "--array=0-1" in heads[1][1] and "--dependency=afterok:<fill>" in heads[1][1]
    assert "--dependency=afterany:<levels>" in heads[2][1]
    assert "contacts.0.k2=" in cap.out and "'uniaxial.levels_kPa=[4.0, 8.0]'" in cap.out
    assert "simulation.seed=2024" in cap.out and "nothing submitted" in cap.err
    assert not (out / "evals").exists()
