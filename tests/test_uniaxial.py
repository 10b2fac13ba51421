"""Uniaxial tester protocol (docs/physics.md §6.1) on a tiny preset: stages, flow function, plots, bad input."""
import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pardem.config import ConfigError
from pardem.protocols.uniaxial import FLOW_CLASSES, expand, flow_class, flow_index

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
    # cohesive powder: the stronger consolidation gives the stronger sample (docs/physics.md §6.1, flow function)
    assert ff[1]["sigma_u_kPa"] > ff[0]["sigma_u_kPa"]
    assert 0.3 < summary["fill_porosity"] < 0.8
    assert (out / "flow_function.csv").read_text().startswith("sigma1_kPa,sigma_u_kPa")
    for name in ("confined_stress_strain", "porosity_stress", "unconfined_stress_strain", "flow_function",
                 "unconfined_coordination", "normalised_strength"):
        assert (out / "plots" / f"{name}.png").stat().st_size > 5000
    assert "[confined_0]" in r.stdout and "steps/s" in r.stdout and "ETA" in r.stdout
    # Jenike's flow index per level, in the summary, the CSV and the printed lines
    for row in ff:
        assert row["flow_index_ffc"] == pytest.approx(row["sigma1_kPa"] / row["sigma_u_kPa"])
        assert row["flow_class"] in {name for _, name in FLOW_CLASSES}
        assert f"ff_c = {row['flow_index_ffc']:.2f} ({row['flow_class']})" in r.stdout
    assert "flow_index_ffc,flow_class" in (out / "flow_function.csv").read_text().splitlines()[0]


def test_flow_index_classes():
    """ff_c = σ1/σ_u and Jenike's classes, bounds 1, 2, 4, 10 (docs/physics.md §6.1)."""
    assert flow_index(30.0, 10.0) == 3.0 and flow_index(5.0, 0.0) == math.inf
    cases = {0.5: "not flowing", 1.0: "very cohesive", 1.99: "very cohesive", 2.0: "cohesive",
             3.9: "cohesive", 4.0: "easy-flowing", 9.9: "easy-flowing", 10.0: "free-flowing",
             math.inf: "free-flowing"}
    assert {f: flow_class(f) for f in cases} == cases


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
    # the engine's own instability path (the energy audit, on by default, stops such a run earlier
    # with status 65: tests/test_energy_audit.py)
    out = tmp_path / "unstable"
    r = _pardem("run", str(TINY), "--out", str(out), "--set", "simulation.dt_fraction=1.6",
                "--set", "simulation.energy_audit=false")
    assert r.returncode == 1
    assert "unstable at step" in r.stderr and "overlap" in r.stderr and "1.6 T_c" in r.stderr
    assert (out / "loading_series.csv").exists() and (out / "summary.json").exists()


def test_two_ranks_levels_side_by_side_equal_one_rank(tiny_run, tmp_path):
    """`mpirun -n 2 pardem run PRESET` (what make run does): the fill and loading on both ranks, then
    one level per rank; every level's results equal the 1-rank run's exactly (rank invariance)."""
    import mpi_helper as mh
    out = tmp_path / "two"
    r = subprocess.run(mh.mpirun_cmd(2) + [sys.executable, "-m", "pardem.cli", "run", str(TINY), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=900, env=mh.mpi_env())
    assert r.returncode == 0, r.stderr
    assert "level 0 on rank 0; level 1 on rank 1" in r.stdout
    assert json.loads((out / "summary.json").read_text())["ranks"] == 2
    for k in (0, 1):
        one = json.loads((tiny_run[0] / f"level_{k}" / "result.json").read_text())
        two = json.loads((out / f"level_{k}" / "result.json").read_text())
        for key in ("sigma_u_kPa", "porosity_after_unloading", "coordination_at_peak", "strain_at_peak",
                    "stress_drop_after_peak", "coordination_drop_after_peak"):
            assert two[key] == one[key], (k, key)
        assert [s["steps"] for s in two["stages"]] == [s["steps"] for s in one["stages"]]


@pytest.mark.parametrize("levels,ranks,expected", [
    (5, 2, [[([0], [0, 2]), ([1], [1, 3])], [([0, 1], [4])]]),
    (2, 2, [[([0], [0]), ([1], [1])]]),
    (1, 4, [[([0, 1, 2, 3], [0])]]),
    (3, 1, [[([0], [0, 1, 2])]]),
    (2, 5, [[([0, 1, 2], [0]), ([3, 4], [1])]]),
])
def test_level_schedule(levels, ranks, expected):
    """Whole rounds of one level per rank, then the rest on equal shares of the ranks; every rank in
    exactly one group of each phase and every level run once."""
    from pardem.protocols.uniaxial import level_schedule
    phases = level_schedule(levels, ranks)
    assert phases == expected
    for phase in phases:
        assert sorted(r for ranks_, _ in phase for r in ranks_) == list(range(ranks))
    assert sorted(p for phase in phases for _, ps in phase for p in ps) == list(range(levels))
    assert level_schedule(levels, ranks, parallel=False) == [[(list(range(ranks)), list(range(levels)))]]


def test_stop_well_past_peak_confirmed_by_coordination(tiny_run):
    """The unconfined stage ends at a 10 % stress drop with Z below its peak value, or at the strain limit."""
    raw = _raw()
    limit = raw["uniaxial"].get("unconfined_max_strain", 0.08)
    for k in (0, 1):
        res = json.loads((tiny_run[0] / f"level_{k}" / "result.json").read_text())
        series = [l.split(",") for l in (tiny_run[0] / f"level_{k}" / "series.csv").read_text().splitlines()]
        head, rows = series[0], [r for r in series[1:] if r[series[0].index("stage")] == "unconfined"]
        strain = [float(r[head.index("strain")]) for r in rows]
        if strain[-1] < limit - 1e-3:      # ended by the criterion: dropped and confirmed
            assert res["stress_drop_after_peak"] >= 0.1 and res["coordination_drop_after_peak"] > 0
        sig = [float(r[head.index("sigma_top_kPa")]) for r in rows]
        assert 0.95 * res["sigma_u_kPa"] <= max(sig) <= res["sigma_u_kPa"]     # sampled less often


def test_measured_overlay_and_bad_measured_files(tiny_run, tmp_path):
    """`pardem collect DIR --measured CSV` draws measured points over the flow function; a file without
    the columns, with a non-number or missing is refused with one line naming it, before anything is written."""
    import shutil
    run = tmp_path / "run"
    shutil.copytree(tiny_run[0], run)
    good = tmp_path / "measured.csv"
    good.write_text("sigma1_kPa,sigma_u_kPa,std_kPa\n4.0,1.1,0.1\n8.0,1.6,0.2\n")
    before = (run / "plots" / "flow_function.png").read_bytes()
    r = _pardem("collect", str(run), "--measured", str(good))
    assert r.returncode == 0, r.stderr
    assert (run / "plots" / "flow_function.png").read_bytes() != before      # redrawn with the overlay
    bad_col = tmp_path / "bad_col.csv"
    bad_col.write_text("sigma1,sigma_u\n4,1\n")
    bad_val = tmp_path / "bad_val.csv"
    bad_val.write_text("sigma1_kPa,sigma_u_kPa\n4.0,abc\n")
    csv_before = (run / "flow_function.csv").read_text()
    for path, fragment in ((bad_col, "has no column 'sigma1_kPa'"), (bad_val, "line 2: sigma_u_kPa = 'abc'"),
                           (tmp_path / "none.csv", "no such file")):
        r = _pardem("collect", str(run), "--measured", str(path))
        assert r.returncode == 2 and "--measured" in r.stderr and fragment in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    assert (run / "flow_function.csv").read_text() == csv_before
    raw = _raw()
    raw["uniaxial"]["measured_data"] = str(bad_col)
    with pytest.raises(ConfigError, match=r"uniaxial.measured_data: .* has no column"):
        expand(raw)


def test_run_wall_time_follows_the_level_schedule():
    from pardem.protocols.uniaxial import run_wall_time
    # 2 ranks, 5 levels: ranks 0 and 1 run levels (0, 2) and (1, 3) side by side, then level 4 on both
    assert run_wall_time(10.0, [1.0, 2.0, 3.0, 4.0, 5.0], 2, True) == 10.0 + max(1 + 3, 2 + 4) + 5
    assert run_wall_time(10.0, [1.0, 2.0, 3.0, 4.0, 5.0], 2, False) == 25.0
    assert run_wall_time(10.0, [1.0, None], 1, True) == 11.0        # a level of older code: no time recorded
