"""Bad input (issue 20): refused before any work with one line naming the key or option and the rule.

Config rules go through :func:`pardem.config.validate`; command-line rules through
:func:`pardem.cli.main` in-process (``PARDEM_SERIAL=1``), where a traceback would fail the test.
"""
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pardem import config
from pardem.cli import main
from pardem.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "experiments" / "examples" / "rainfall_mould.toml"
SMALL = ["--set", "insert.0.count=20", "--set", "insert.0.batch=20"]


@pytest.fixture(autouse=True)
def _serial(monkeypatch):
    monkeypatch.setenv("PARDEM_SERIAL", "1")


def _raw():
    with open(EXAMPLE, "rb") as fh:
        return tomllib.load(fh)


def _refused(raw, *fragments):
    with pytest.raises(ConfigError) as exc:
        config.validate(raw)
    msg = str(exc.value)
    assert "\n" not in msg
    for f in fragments:
        assert f in msg, msg
    return msg


def _one_line(capsys, code, *fragments):
    """``code`` is 2 and stderr is one ``pardem: error:`` line holding every fragment."""
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("pardem: error: ") and err.count("\n") == 1, err
    for f in fragments:
        assert f in err, err
    return err


# ---------------------------------------------------------------- 3: wall directions
@pytest.mark.parametrize("kind,key,extra", [
    ("plane", "normal", {}),
    ("cylinder", "axis", {"radius": 0.007}),
    ("cone", "axis", {"half_angle_deg": 30.0}),
])
def test_zero_length_wall_direction_refused(kind, key, extra):
    raw = _raw()
    raw["walls"][0] = {"name": "w", "type": kind, "material": "steel", key: [0.0, 0.0, 0.0], **extra}
    _refused(raw, f"walls[0].{key}", "non-zero")


# ---------------------------------------------------------------- 6: regions and bodies in the domain
@pytest.mark.parametrize("region,fragment", [
    ({"kind": "cylinder", "center": [0.0, 0.0], "radius": 0.009, "z": [0.004, 0.028]}, "axis x"),
    ({"kind": "cylinder", "center": [0.0, 0.002], "radius": 0.007, "z": [0.004, 0.028]}, "axis y"),
    ({"kind": "cylinder", "center": [0.0, 0.0], "radius": 0.007, "z": [0.004, 0.035]}, "axis z"),
    ({"kind": "box", "lo": [-0.002, -0.002, -0.002], "hi": [0.002, 0.002, 0.01]}, "axis z"),
    ({"kind": "box", "lo": [-0.002, -0.002, 0.01], "hi": [0.002, 0.009, 0.02]}, "axis y"),
])
def test_insertion_region_outside_domain_refused(region, fragment):
    raw = _raw()
    raw["insert"][0]["region"] = region
    _refused(raw, "insert[0].region", fragment, "inside the domain")


def test_insertion_region_outside_periodic_axis_refused():
    """On a periodic axis the region must lie in the primary box [lo, hi] too (the box spans one period)."""
    raw = _raw()
    raw["domain"]["periodic"] = [True, True, False]
    raw["walls"] = [raw["walls"][0]]
    raw["insert"][0]["region"] = {"kind": "box", "lo": [0.004, -0.008, 0.004], "hi": [0.012, 0.008, 0.02]}
    _refused(raw, "insert[0].region", "axis x", "periodic")
    raw["insert"][0]["region"] = {"kind": "box", "lo": [-0.008, -0.008, 0.004], "hi": [0.008, 0.008, 0.02]}
    config.validate(raw)                       # exactly the box on the periodic axes: accepted


def test_region_that_is_empty_refused_naming_the_key():
    raw = _raw()
    raw["insert"][0]["region"] = {"kind": "box", "lo": [0.0, 0.0, 0.01], "hi": [0.002, -0.002, 0.02]}
    _refused(raw, "insert[0].region.hi", "exceed")
    raw["insert"][0]["region"] = {"kind": "cylinder", "center": [0.0, 0.0], "radius": 0.005, "z": [0.02, 0.01]}
    _refused(raw, "insert[0].region.z")


@pytest.mark.parametrize("position,fragment", [
    ([0.0, 0.0, 0.04], "axis z"),             # centre above the domain
    ([0.0, 0.0, -0.0008], "axis z"),          # centre inside, the body (0.5 mm across z) reaches below lo
    ([0.0074, 0.0, 0.01], "axis x"),          # a paired body reaches 0.75 d along its axis (body x)
])
def test_body_outside_domain_refused(position, fragment):
    raw = _raw()
    raw["insert"] = []
    raw["bodies"] = [{"species": "paired", "positions": [[0.0, 0.0, 0.005], position]}]
    _refused(raw, "bodies[0].positions[1]", fragment)


def test_body_inside_domain_and_on_periodic_axis_accepted():
    raw = _raw()
    raw["insert"] = []
    raw["bodies"] = [{"species": "paired", "positions": [[0.0, 0.0, -0.0004], [0.007, 0.0, 0.01]]}]
    config.validate(raw)
    raw["domain"]["periodic"] = [True, False, False]
    raw["bodies"] = [{"species": "paired", "positions": [[0.0079, 0.0, 0.01]]}]
    config.validate(raw)                       # periodic x: only the centre must lie in the box
    raw["bodies"] = [{"species": "paired", "positions": [[0.0081, 0.0, 0.01]]}]
    _refused(raw, "bodies[0].positions[0]", "axis x", "periodic")


# ---------------------------------------------------------------- 8: every float finite
@pytest.mark.parametrize("override,fragment", [
    ("simulation.gravity=[0.0, 0.0, nan]", "simulation.gravity"),
    ("insert.0.velocity=[0.0, 0.0, -inf]", "insert[0].velocity"),
    ("contacts.0.mu=nan", "contacts[0].mu"),
    ("contacts.0.f0=-inf", "contacts[0].f0"),
    ("walls.0.point=[0.0, nan, 0.0]", "walls[0].point"),
    ("walls.1.h_range=[nan, 0.03]", "walls[1].h_range"),
    ("species.paired.radius_distribution={kind = 'lognormal', median = 1.0, sigma = nan}",
     "species.paired.radius_distribution"),
])
def test_non_finite_value_refused(override, fragment):
    msg = _refused(config.apply_overrides(_raw(), [override]), fragment)
    assert "finite" in msg or "nan" in msg, msg


def test_non_finite_literal_in_toml_refused(tmp_path, capsys):
    text = EXAMPLE.read_text().replace("gravity = [0.0, 0.0, -9.81]", "gravity = [0.0, 0.0, nan]")
    scene = tmp_path / "nan.toml"
    scene.write_text(text)
    code = main(["run", str(scene), "--out", str(tmp_path / "run"), "--steps", "10"])
    _one_line(capsys, code, "simulation.gravity", "finite")
    assert not (tmp_path / "run").exists()


def test_infinite_h_range_allowed():
    cfg = config.validate(config.apply_overrides(_raw(), ["walls.1.h_range=[-inf, inf]"]))
    assert cfg["walls"][1]["h_range"] == [float("-inf"), float("inf")]
    assert config.validate(tomllib.loads(config.to_toml(cfg))) == cfg


# ---------------------------------------------------------------- 9: --steps / --until
@pytest.mark.parametrize("option,value", [("--steps", "0"), ("--steps", "-5"), ("--until", "-1"),
                                          ("--until", "0"), ("--until", "nan"), ("--until", "inf")])
def test_run_length_options_refused(tmp_path, capsys, option, value):
    code = main(["run", str(EXAMPLE), "--out", str(tmp_path / "run"), option, value, *SMALL])
    _one_line(capsys, code, option, value)
    assert not (tmp_path / "run").exists()


def test_restart_with_steps_not_past_the_checkpoint_refused(tmp_path, capsys):
    """The run length counts from the start of the run: a checkpoint at or past it would run nothing.

    Only the checkpoint's manifest is read before the refusal, so a manifest alone stands in for
    a checkpoint of step 40 (t = 0.2 ms) here."""
    ck = tmp_path / "first" / "checkpoints" / "step0000000040"
    ck.mkdir(parents=True)
    (ck / "manifest.json").write_text(json.dumps({"format_version": 1, "step": 40, "time": 2e-4}))
    for args, option in ((["--steps", "30"], "--steps 30"), (["--steps", "40"], "--steps 40"),
                         (["--until", "1e-4"], "--until 0.0001"), (["--set", "run.until=2e-4"], "run.until"),
                         (["--set", "run.until=nan"], "run.until")):
        code = main(["run", str(EXAMPLE), "--out", str(tmp_path / "again"), "--restart", str(tmp_path / "first"),
                     *args, *SMALL])
        if option == "run.until" and "nan" in args[-1]:
            _one_line(capsys, code, "run.until", "finite")      # refused by validation, before the restart check
        else:
            _one_line(capsys, code, option, "step 40")
        assert not (tmp_path / "again").exists()


@pytest.mark.parametrize("option", ["--steps", "--until"])
def test_run_length_options_refused_for_presets(tmp_path, capsys, option):
    code = main(["run", str(ROOT / "tests" / "data" / "uniaxial_tiny.toml"), "--out", str(tmp_path / "u"),
                 option, "10"])
    _one_line(capsys, code, option, "uniaxial")
    assert not (tmp_path / "u").exists()


# ---------------------------------------------------------------- 10: collect
def test_collect_on_a_plain_run_refused(tmp_path, capsys):
    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "summary.json").write_text(json.dumps({"status": "completed"}))
    (plain / "config.resolved.toml").write_text(config.to_toml(config.validate(_raw())))
    code = main(["collect", str(plain)])
    _one_line(capsys, code, str(plain), "not a uniaxial run")
    assert sorted(os.listdir(plain)) == ["config.resolved.toml", "summary.json"]


def test_collect_on_a_missing_directory_refused(tmp_path, capsys):
    code = main(["collect", str(tmp_path / "nowhere")])
    _one_line(capsys, code, str(tmp_path / "nowhere"), "no such directory")
    assert not (tmp_path / "nowhere").exists()


# ---------------------------------------------------------------- 11: one line, not a traceback
def test_out_that_is_a_file_refused(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep me")
    for out in (f, f / "sub"):
        code = main(["run", str(EXAMPLE), "--out", str(out), "--steps", "10", *SMALL])
        _one_line(capsys, code, "--out", str(f), "not a directory")
    assert f.read_text() == "keep me"
    code = main(["run", str(ROOT / "tests" / "data" / "silo_tiny.toml"), "--out", str(f / "silo")])
    _one_line(capsys, code, "--out", "not a directory")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any directory")
def test_out_in_an_unwritable_directory_refused(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        code = main(["run", str(EXAMPLE), "--out", str(ro / "run"), "--steps", "10", *SMALL])
        _one_line(capsys, code, "--out", "not writable")
    finally:
        ro.chmod(0o755)


def test_out_refused_where_the_system_denies_writing(tmp_path, capsys, monkeypatch):
    """The same refusal as root, where only a read-only file system denies writing: ``os.access`` says no."""
    denied = str(tmp_path / "ro")
    os.mkdir(denied)
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode: False if str(path) == denied else real_access(path, mode))
    code = main(["run", str(EXAMPLE), "--out", os.path.join(denied, "run"), "--steps", "10", *SMALL])
    _one_line(capsys, code, "--out", "not writable")
    assert os.listdir(denied) == []


def test_out_that_is_a_file_exits_2_without_traceback(tmp_path):
    f = tmp_path / "afile"
    f.write_text("")
    r = subprocess.run([sys.executable, "-m", "pardem.cli", "run", str(EXAMPLE), "--out", str(f / "run"),
                        "--steps", "10"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr, r.stderr


@pytest.mark.parametrize("override,fragment", [
    ("simulation.seed.x=1", "simulation.seed"),
    ("walls.x.radius=1", "walls.x"),
    ("walls.7.radius=1", "walls.7"),
    ("contacts.0.materials.9=1", "contacts.0.materials.9"),
])
def test_override_into_a_value_that_is_not_a_table_refused(tmp_path, capsys, override, fragment):
    with pytest.raises(ConfigError, match="--set") as exc:
        config.apply_overrides(_raw(), [override])
    assert fragment in str(exc.value)
    code = main(["run", str(EXAMPLE), "--out", str(tmp_path / "run"), "--steps", "10", "--set", override])
    _one_line(capsys, code, "--set", fragment)


CURVE = ["curve", "--model", "linear", "kn=1000"]


@pytest.mark.parametrize("option", ["--out", "--plot"])
def test_curve_into_a_missing_directory_refused(tmp_path, capsys, option):
    paths = {"--out": str(tmp_path / "c.csv"), "--plot": str(tmp_path / "c.png")}
    paths[option] = str(tmp_path / "missing" / "c")
    code = main([*CURVE, "--path", "0,1e-5", "--out", paths["--out"], "--plot", paths["--plot"]])
    _one_line(capsys, code, option, "missing")
    assert sorted(os.listdir(tmp_path)) == []


@pytest.mark.parametrize("path", ["0,nan", "0,inf,0", "0,abc", "0,,1e-5"])
def test_curve_path_with_non_finite_waypoint_refused(tmp_path, capsys, path):
    code = main([*CURVE, "--path", path, "--out", str(tmp_path / "c.csv")])
    _one_line(capsys, code, "--path")
    assert not (tmp_path / "c.csv").exists()


def test_curve_parameter_nan_refused(tmp_path, capsys):
    code = main(["curve", "--model", "eepa", "k1=1000", "k2=3500", "mu=nan", "--path", "0,1e-5",
                 "--out", str(tmp_path / "c.csv")])
    _one_line(capsys, code, "mu")
    assert not (tmp_path / "c.csv").exists()


# ---------------------------------------------------------------- 12: one contact entry per pair
@pytest.mark.parametrize("pair", [["limestone", "steel"], ["steel", "limestone"]])
def test_material_pair_given_twice_refused(pair):
    raw = _raw()
    raw["contacts"].append({"materials": pair, "model": "hertz_mindlin", "restitution": 0.5, "mu": 0.2})
    _refused(raw, "contacts[2].materials", "contacts[1]")
