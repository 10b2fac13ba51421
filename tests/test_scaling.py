"""Coarse-grained parameter scaling (SPEC §4): stiffness ∝ s, f0 ∝ s^p, counts ∝ s^-3, T_c ∝ s."""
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
