"""Contact laws are declared once (pardem/contact/laws) and everything reads the declaration (issue 21).

An unknown law is refused where it is named (a scene file's ``model``, ``pardem curve --model``,
a parameter row's id) instead of running as another law; the scene-file keys, their defaults and
range checks, the coarse-graining rules and the curve keys are those the law module declares."""
import copy

import numpy as np
import pytest

from pardem import config, scaling
from pardem.contact.laws import BY_ID, BY_NAME, LAWS, UnknownLawError, law_of_row, selector
from pardem.contact.laws.base import P_MODEL, P_MU, REQUIRED
from pardem.contact.models import linear_row
from pardem.engine import Simulation
from pardem.particles.shapes import sphere_template

RAW = {"domain": {"lo": [0, 0, 0], "hi": [0.01, 0.01, 0.01]},
       "materials": {"p": {"density": 2500.0, "youngs_modulus": 1e8}},
       "contacts": [{"materials": ["p", "p"], "model": "eepa", "k1": 1000.0, "k2": 3000.0, "f0": -0.001}],
       "species": {"g": {"shape": "sphere", "radius": 0.0005, "material": "p"}}}


def _refused(raw, key):
    with pytest.raises(config.ConfigError) as exc:
        config.validate(raw)
    msg = str(exc.value)
    assert msg.startswith(key) and "\n" not in msg, msg
    return msg


def test_unknown_law_is_refused_naming_the_key():
    raw = copy.deepcopy(RAW)
    raw["contacts"][0]["model"] = "jkr_typo"
    msg = _refused(raw, "contacts[0].model")
    for law in LAWS:
        assert law.name in msg
    with pytest.raises(config.ConfigError, match=r"^--model: must be one of"):
        config.contact_law("nope", "--model")


def test_row_of_an_unknown_law_is_never_run_as_another_law():
    """Before the registry, a row with an unknown id fell through to EEPA (forces, T_c) silently."""
    row = linear_row(1000.0, 300.0, 0.5)
    row[P_MODEL] = 7.0
    with pytest.raises(UnknownLawError, match="7"):
        law_of_row(row)
    sim = Simulation([0, 0, 0], [0.01, 0.01, 0.01], gravity=(0, 0, 0))
    sim.add_material("p", 2500.0)
    sim.set_contact("p", "p", row)
    sim.add_bodies(sphere_template(0.0005), "p", [[0.003, 0.005, 0.005], [0.0039, 0.005, 0.005]])
    sim.dt = 1e-6                                   # (the old code ran this pair as EEPA)
    with pytest.raises(UnknownLawError):
        sim.run(steps=2)
    with pytest.raises(UnknownLawError):
        sim.critical_time_step()


def test_schema_defaults_and_rules_come_from_the_declaration():
    for law in LAWS:
        schema = config.CONTACT_MODEL[law.name]
        assert list(schema) == [p.name for p in law.params]
        for p in law.params:
            kind, default = schema[p.name]
            assert (default is config.REQ) == (p.default is REQUIRED), (law.name, p.name)
    # a declared rule gives the one-line error, for every law parameter with a sign rule
    for p in BY_NAME["eepa"].params:
        if p.rule in (">0", ">=0", "<=0"):
            raw = copy.deepcopy(RAW)
            raw["contacts"][0][p.name] = {">0": 0.0, ">=0": -1.0, "<=0": 1.0}[p.rule]
            _refused(raw, f"contacts[0].{p.name}")
    raw = copy.deepcopy(RAW)
    raw["contacts"][0]["k2"] = 500.0                 # the law's own cross-parameter rule
    assert "k1" in _refused(raw, "contacts[0].k2")


def test_coarse_graining_follows_each_parameter_rule():
    s, p = 2.0, 2.0
    for law in LAWS:
        entry = {"model": law.name}
        for k, param in enumerate(law.params):
            entry[param.name] = "adhesive" if isinstance(param.rule, tuple) else float(k + 1)
        out = scaling.scale_contact(entry, s, p, scale_stiffness=True, scale_adhesion=True)
        for k, param in enumerate(law.params):
            if isinstance(param.rule, tuple):
                continue
            factor = {"stiffness": s, "adhesion": s**p, "adhesion_energy": s**(p - 1), None: 1.0}[param.scaling]
            assert out[param.name] == (k + 1) * factor, (law.name, param.name)
        kept = scaling.scale_contact(entry, s, p, scale_stiffness=False, scale_adhesion=False)
        assert kept == entry


def test_each_law_builds_its_own_rows_and_selectors():
    cfg = config.validate(copy.deepcopy(RAW))
    for law in LAWS:
        assert BY_ID[law.model_id] is law
        required, optional = law.curve_keys
        values = dict(optional)
        values.update({k: 1e3 for k in required})
        values.update({"k2": 3e3} if "k2" in required else {})
        row = law.curve_row(values)
        assert law_of_row(row) is law
        consts = selector([row], hoist=True)
        assert type(consts) is law.consts and consts.mu == 0.0
        other = row.copy()
        other[P_MU] = 0.3                            # two rows of one law: read per contact
        assert [type(m) for m in selector([row, other], hoist=True)] == [law.consts]
    entry = cfg["contacts"][0]
    row = BY_NAME["eepa"].row(entry, cfg["materials"])
    assert row[P_MODEL] == BY_NAME["eepa"].model_id and np.all(np.isfinite(row))
