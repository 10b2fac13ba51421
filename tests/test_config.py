"""Bad input is refused before any step with a one-line message naming the key and the rule."""
import copy
import tomllib
from pathlib import Path

import pytest

from pardem import config
from pardem.config import ConfigError
from pardem.insertion import InsertionError
from pardem.scene import Scene

EXAMPLE = Path(__file__).resolve().parents[1] / "experiments" / "examples" / "rainfall_mould.toml"


def _raw():
    with open(EXAMPLE, "rb") as fh:
        return tomllib.load(fh)


def _refused(raw, *fragments):
    with pytest.raises((ConfigError, InsertionError)) as exc:
        Scene(config.validate(raw))
    msg = str(exc.value)
    assert "\n" not in msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_example_is_valid_and_round_trips():
    cfg = config.validate(_raw())
    again = config.validate(tomllib.loads(config.to_toml(cfg)))
    assert again == cfg


def test_unknown_key():
    raw = _raw()
    raw["contacts"][0]["k3"] = 1.0
    _refused(raw, "contacts[0].k3", "unknown key")


def test_unknown_top_level_key():
    raw = _raw()
    raw["simulaton"] = {}
    _refused(raw, "simulaton", "unknown")


def test_missing_required_value():
    raw = _raw()
    del raw["contacts"][0]["k1"]
    _refused(raw, "contacts[0].k1", "required")


def test_k2_below_k1():
    raw = _raw()
    raw["contacts"][0]["k2"] = 500.0
    _refused(raw, "contacts[0].k2", "k1")


def test_positive_f0():
    raw = _raw()
    raw["contacts"][0]["f0"] = 0.003
    _refused(raw, "contacts[0].f0", "<= 0")


@pytest.mark.parametrize("path,value,fragment", [
    (("contacts", 0, "k1"), -1.0, "contacts[0].k1"),
    (("materials", "limestone", "density"), -5.0, "materials.limestone.density"),
    (("species", "paired", "diameter"), -0.001, "species.paired.diameter"),
    (("contacts", 0, "mu"), -0.1, "contacts[0].mu"),
    (("contacts", 0, "restitution"), 0.0, "contacts[0].restitution"),
    (("contacts", 0, "restitution"), 1.5, "contacts[0].restitution"),
])
def test_out_of_range(path, value, fragment):
    raw = _raw()
    node = raw
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    _refused(raw, fragment)


def test_balance_by_choices():
    raw = _raw()
    raw["decomposition"] = {"balance_by": "time"}
    assert config.validate(raw)["decomposition"]["balance_by"] == "time"
    raw["decomposition"] = {"balance_by": "speed"}
    _refused(raw, "decomposition.balance_by", "'time'", "'speed'")


def test_wrong_type():
    raw = _raw()
    raw["contacts"][0]["k1"] = "stiff"
    _refused(raw, "contacts[0].k1", "number")


def test_initial_overlap_refused():
    raw = _raw()
    raw["insert"] = []
    raw["bodies"] = [{"species": "paired", "positions": [[0, 0, 0.005], [0, 0, 0.0055]]}]
    _refused(raw, "overlap", "allow_initial_overlap")
    raw["simulation"]["allow_initial_overlap"] = True
    Scene(config.validate(raw))


def test_insertion_region_too_small():
    raw = _raw()
    raw["insert"][0]["count"] = 100000
    raw["insert"][0]["batch"] = 100000
    _refused(raw, "insert[0]", "100000")


def test_missing_contact_model():
    raw = _raw()
    del raw["contacts"][1]
    _refused(raw, "no contact model", "limestone", "steel")


def test_overrides():
    raw = config.apply_overrides(_raw(), ["contacts.0.k2=5000", "run.until=0.01", "walls.1.radius=0.008"])
    cfg = config.validate(raw)
    assert cfg["contacts"][0]["k2"] == 5000
    assert cfg["run"]["until"] == 0.01
    assert cfg["walls"][1]["radius"] == 0.008
    with pytest.raises(ConfigError, match="expected key.path=value"):
        config.apply_overrides(_raw(), ["nonsense"])


def test_integer_and_float_spellings_are_the_same_physics():
    """`--set contacts.0.k2=3500` and `k2 = 3500.0` resolve alike, so a restart with either is accepted."""
    from pardem.config import config_fingerprint
    path = Path(__file__).resolve().parent / "data" / "compaction_small.toml"
    as_float = config.validate(config.load_raw(str(path), ["contacts.0.mu=1.0", "simulation.gravity=[0.0, 0.0, -9.0]"]))
    as_int = config.validate(config.load_raw(str(path), ["contacts.0.mu=1", "simulation.gravity=[0, 0, -9]"]))
    assert isinstance(as_int["contacts"][0]["mu"], float)
    assert config_fingerprint(as_int) == config_fingerprint(as_float)
