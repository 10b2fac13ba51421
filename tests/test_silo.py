"""Silo discharge protocol (docs/physics.md §6.3) on a tiny silo, and its bad-input rules."""
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pardem.config import ConfigError
from pardem.protocols.silo import beverloo, expand, flow_rate

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "silo_tiny.toml"


def _raw():
    with open(TINY, "rb") as fh:
        return tomllib.load(fh)


def test_beverloo_and_flow_rate_formulas():
    # W = C rho_b sqrt(g) (D0 - k d)^(5/2)
    assert beverloo(1500.0, 0.01, 0.002) == pytest.approx(0.58 * 1500 * 9.81**0.5 * 0.007**2.5, rel=1e-12)
    import numpy as np
    t = np.linspace(0, 1, 41)
    m = np.clip(t - 0.1, 0, 0.8)            # steady 1 kg/s from 0.1 s to 0.9 s, then stopped
    assert flow_rate(t, m) == pytest.approx(1.0, rel=1e-9)


def _run_tiny(out, *sets):
    """`pardem run` of the tiny silo with ``--set`` values; returns its summary."""
    args = [a for kv in sets for a in ("--set", kv)]
    r = subprocess.run([sys.executable, "-m", "pardem.cli", "run", str(TINY), "--out", str(out), *args],
                       capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "summary.json").read_text())


def test_tiny_silo_discharges(tmp_path):
    out = tmp_path / "silo"
    s = _run_tiny(out, "output.snapshot_interval=4000")
    assert s["discharged_bodies"] > 50 and not s["arched"]
    # the flat bottom keeps a dead zone: if the flow ended, nothing is left over the orifice
    assert not s["flow_stopped"] or s["bodies_over_orifice"] == 0
    assert s["flow_rate_kg_s"] > 0 and 1000 < s["bulk_density_kg_m3"] < 2000
    # order of magnitude against Beverloo (the full validation with tolerances is the experiment)
    assert 0.3 < s["flow_rate_kg_s"] / s["beverloo_kg_s"] < 3
    assert (out / "plots" / "discharge.png").stat().st_size > 5000
    assert (out / "plots" / "snapshot.png").stat().st_size > 5000         # slab pictures of the discharge
    from pardem.io.reader import read_snapshot
    import h5py
    with h5py.File(out / "output.h5", "r") as f:                          # ParaView snapshots (+ XDMF)
        names = sorted(k for k in f["snapshots"].keys())
    assert len(names) >= 3 and (out / "output.xdmf").exists()
    first, last = read_snapshot(str(out / "output.h5"), 0), read_snapshot(str(out / "output.h5"), -1)
    assert len(last["id"]) < len(first["id"])                               # discharged bodies are gone


def test_surcharge_consolidates_then_releases(tmp_path):
    """A top surcharge pushes the settled fill to the set stress, then the lid is taken away and the bed
    settles again before the gate opens (``surcharge_release``, default on)."""
    out = tmp_path / "surcharge"
    s = _run_tiny(out, "silo.surcharge_kPa=0.5", "silo.surcharge_speed=0.05", "silo.discharge_time=0.05")
    names = [st["name"] for st in s["stages"]]
    assert names == ["fill", "surcharge", "release", "discharge"], names
    assert s["stages"][1]["reason"] == "condition"                 # the lid reached its force
    # the lid stops where the bed pushed back with 0.5 kPa and holds its position until the stage's next
    # check; the bed relaxes meanwhile, so the stress at release lies between 0 and the surcharge
    assert 0.0 < s["lid_stress_at_release_Pa"] < 1.3 * 500.0
    import csv
    rows = list(csv.DictReader(open(out / "series.csv")))
    released = int(next(r["step"] for r in rows if r["stage"] == "release"))   # its first row: before a step
    after = [r for r in rows if r["stage"] in ("release", "discharge") and int(r["step"]) > released]
    assert after and all(float(r["lid_force_N"]) == 0.0 for r in after)
    assert s["bottom_stress_at_open_Pa"] > 0


def test_jammed_orifice_is_an_arch(tmp_path):
    """D0/d = 2: spheres jam over the orifice; the stop is an arch, with bodies over the orifice."""
    s = _run_tiny(tmp_path / "jam", "silo.orifice_diameter=0.004")
    assert s["flow_stopped"] and s["arched"] and s["bodies_over_orifice"] > 0
    assert s["discharged_bodies"] < 30


@pytest.mark.parametrize("key,value,fragment", [
    ("orifice_diameter", 0.001, "smaller than one particle"),
    ("hopper_half_angle_deg", 95.0, "(0, 90)"),
    ("count", 100000, "do not fit"),
    ("orifce_diameter", 0.01, "unknown key"),
])
def test_bad_silo_refused(key, value, fragment):
    raw = _raw()
    raw["silo"]["fill_height"] = 0.03          # the bin's fill region (m)
    raw["silo"][key] = value
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        expand(raw)


def test_hopper_geometry_builds():
    raw = _raw()
    raw["silo"]["hopper_half_angle_deg"] = 30.0
    cfg, silo = expand(raw)
    names = [w["name"] for w in cfg["walls"]]
    assert "hopper" in names and "gate" in names and silo["hopper_height"] > 0


def test_scaled_silo_counts_and_sizes_once():
    # [scaling]: count at R0 -> count s^-3 particles of s d, the insert scaled once (not twice)
    raw = _raw()
    raw["scaling"] = {"reference_radius": 0.001, "radius": 0.002}
    raw["silo"]["count"] = 2400
    raw["silo"]["orifice_diameter"] = 0.012
    cfg, silo = expand(raw)
    assert silo["count"] == 300 and cfg["insert"][0]["count"] == 300
    assert silo["particle_diameter"] == pytest.approx(0.004)
    assert cfg["species"]["glass"]["radius"] == pytest.approx(0.002)
    raw["silo"]["orifice_diameter"] = 0.003               # larger than d = 2 mm, smaller than the scaled 4 mm
    with pytest.raises(ConfigError, match="smaller than one particle"):
        expand(raw)


def test_slab_volumes_exact():
    import math
    import numpy as np
    from pardem.protocols.silo import slab_volumes
    # half a unit sphere above its centre; two spheres cut by many slabs sum to their volumes
    assert slab_volumes([0.0], [1.0], [0.0, 1.0])[0] == pytest.approx(2 * math.pi / 3, rel=1e-12)
    v = slab_volumes([0.0, 0.5], [1.0, 0.2], np.linspace(-2, 2, 9))
    assert v.sum() == pytest.approx(4 / 3 * math.pi * (1 + 0.2**3), rel=1e-12)
