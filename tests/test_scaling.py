"""Coarse-grained parameter scaling (docs/physics.md §4): stiffness ∝ s, f0 ∝ s^p, counts ∝ s^-3, T_c ∝ s."""
import copy
import math
import tomllib
from pathlib import Path

import pytest

from pardem import config
from pardem.config import ConfigError
from pardem.scene import Scene

ROOT = Path(__file__).resolve().parents[1]


def _raw():
    with open(ROOT / "tests" / "data" / "compaction_small.toml", "rb") as fh:
        raw = tomllib.load(fh)
    raw["species"]["grain"] = {"shape": "sphere", "radius": 0.0005, "material": "powder"}
    return raw


@pytest.mark.parametrize("p", [1.0, 2.0, 3.0])
def test_parameters_scale_as_spec(p):
    s = 1.875                                   # 2 mm -> 3.75 mm, the study's largest verified size
    raw = _raw()
    base = config.validate(copy.deepcopy(raw))
    raw["scaling"] = {"reference_radius": 0.002, "radius": 0.00375, "adhesion_exponent": p}
    cg = config.validate(raw)
    c0, c1 = base["contacts"][0], cg["contacts"][0]
    for key in ("k1", "k2", "kadh"):
        assert c1[key] == pytest.approx(c0[key] * s, rel=1e-12)
    assert c1["f0"] == pytest.approx(c0["f0"] * s**p, rel=1e-12)
    for key in ("mu", "mu_roll", "restitution", "kt_ratio", "n"):
        assert c1[key] == c0[key]
    assert cg["species"]["grain"]["radius"] == pytest.approx(0.0005 * s)
    assert cg["materials"] == base["materials"]
    assert cg["insert"][0]["count"] == round(base["insert"][0]["count"] / s**3)
    assert cg["scaling"]["factor"] == pytest.approx(s)
    assert "factor = 1.875" in config.to_toml(cg)        # resolved parameters are recorded


def test_critical_time_step_scales_linearly():
    raw = _raw()
    raw["insert"] = []
    raw["bodies"] = [{"species": "grain", "positions": [[0.006, 0.006, 0.005]]}]
    t0 = Scene(config.validate(copy.deepcopy(raw))).sim.critical_time_step()
    raw["scaling"] = {"reference_radius": 0.001, "radius": 0.0015}
    t1 = Scene(config.validate(raw)).sim.critical_time_step()
    assert t1 / t0 == pytest.approx(1.5, rel=1e-12)


def test_unscaled_stiffness_and_adhesion_options():
    raw = _raw()
    raw["scaling"] = {"reference_radius": 0.001, "radius": 0.002, "scale_stiffness": False}
    cg = config.validate(copy.deepcopy(raw))
    assert cg["contacts"][0]["k1"] == 1000.0 and cg["contacts"][0]["f0"] == pytest.approx(-0.0005 * 4)
    raw["scaling"]["scale_adhesion"] = False
    cg = config.validate(raw)
    assert cg["contacts"][0]["k1"] == 1000.0 and cg["contacts"][0]["f0"] == -0.0005
    assert cg["species"]["grain"]["radius"] == pytest.approx(0.001)


@pytest.mark.parametrize("table,fragment", [
    ({"reference_radius": 0.001, "radius": 0.002, "adhesion_exponent": -1.0}, "adhesion_exponent: must be a positive"),
    ({"reference_radius": 0.001, "radius": 0.002, "adhesion_exponent": "two"}, "adhesion_exponent"),
    ({"reference_radius": 0.001, "radius": 0.02}, "particles across"),
    ({"radius": 0.002}, "reference_radius: required"),
])
def test_bad_scaling_refused(table, fragment):
    raw = _raw()
    raw["scaling"] = table
    with pytest.raises(ConfigError, match=fragment):
        config.validate(raw)


def test_reduced_box_study_smoke(tmp_path):
    """experiments/scaling/run_study.py end to end on a tiny periodic box (reference + one scaled run)."""
    import csv
    import importlib.util
    spec = importlib.util.spec_from_file_location("run_study", ROOT / "experiments" / "scaling" / "run_study.py")
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    tiny = ["uniaxial.box_size=[0.026, 0.026]", "uniaxial.count=120", "uniaxial.levels_kPa=[10.0]",
            "uniaxial.settle_max_time=0.15", "uniaxial.relax_time=0.01", "uniaxial.unconfined_max_strain=0.03",
            "uniaxial.mould_height=0.1", "uniaxial.confined_speed=0.05", "uniaxial.unconfined_speed=0.05",
            "uniaxial.fill_stress_kPa=2.0"]
    study.main(["--case", "constant_adhesion", "--sizes", "2,2.5", "--rules", "p2", "--reduced",
                "--out", str(tmp_path), *[x for s in tiny for x in ("--set", s)]])
    base = tmp_path / "constant_adhesion"
    rows = list(csv.DictReader(open(base / "study.csv")))
    assert [(r["radius_mm"], r["rule"]) for r in rows] == [("2.0", "reference"), ("2.5", "p2")]
    assert int(rows[1]["bodies"]) == round(120 / 1.25**3)
    assert float(rows[1]["dt_s"]) == pytest.approx(1.25e-5)
    assert float(rows[0]["sigma_u_error"]) == 0.0 and math.isfinite(float(rows[1]["confined_rms_kPa"]))
    for name in ("speed_accuracy.png", "cost_vs_size.png", "comparison.png", "cost_by_size.csv"):
        assert (base / name).stat().st_size > 0
