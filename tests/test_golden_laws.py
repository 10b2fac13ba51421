"""Golden final states of small scenes, one per contact law (issue 21).

Recorded with the code before the contact laws became plug-ins (tests/data/golden/*.npz), and
compared bit for bit (``np.array_equal``) ever since: any change to the arithmetic of a law, of
the tangential spring, of rolling friction or of the pair and wall loops shows here.

Each scene is built from a scene-file dictionary (the public route: validation, ``contact_row``),
rains paired spheres and spheres into a closed mould, presses them with a platen, then lifts it:

* ``linear``: one linear row with friction, rolling friction and viscous damping (the hoisted
  single-row pair loop); linear, frictionless-linear and Hertz walls;
* ``hertz_mindlin``: Hertz–Mindlin with friction and rolling friction everywhere (the generic loop);
* ``eepa``: EEPA with n = 1.5, adhesion (f0, kadh) and plasticity, adhesive friction limit, periodic
  in x and y; EEPA walls with Coulomb limit (unloading and adhesive branches when the platen lifts);
* ``mixed``: two powders, EEPA, linear and Hertz rows between them (the generic loop with a
  different law per pair).

Final state compared: positions, velocities, angular momenta, orientations of all bodies (by global
id), the pair keys and contact history, the wall history and the wall forces.

Record again (only when a change is meant to alter trajectories, and say so in the commit):
``python tests/test_golden_laws.py --record``.
"""
import copy
import os
import sys

import numpy as np
import pytest

from pardem.config import validate
from pardem.scene import Scene
from pardem.walls.walls import ConstantVelocity

DATA = os.path.join(os.path.dirname(__file__), "data", "golden")
PRESS_TIME = 1.6e-3      # s: the platen reaches its target (2.8 mm down) and the bed settles under it
LIFT_TIME = 2e-4         # s: then lifts at 0.3 m/s (unloading, adhesive branches, sliding)

_BASE = {
    "simulation": {"gravity": [0.0, 0.0, -200.0], "dt_fraction": 0.2, "seed": 7},
    "domain": {"lo": [-0.004, -0.004, 0.0], "hi": [0.004, 0.004, 0.008]},
    "materials": {"powder": {"density": 2500.0, "youngs_modulus": 5e7, "poisson_ratio": 0.3},
                  "grit": {"density": 2000.0, "youngs_modulus": 3e7, "poisson_ratio": 0.25},
                  "steel": {"density": 7800.0, "youngs_modulus": 2e8, "poisson_ratio": 0.3},
                  "glass": {"density": 2500.0, "youngs_modulus": 1e8, "poisson_ratio": 0.2}},
    "species": {"pair": {"shape": "paired", "diameter": 0.001, "material": "powder"},
                "ball": {"shape": "sphere", "radius": 0.0004, "material": "powder"}},
    "walls": [
        {"name": "floor", "type": "plane", "material": "steel", "point": [0.0, 0.0, 0.0],
         "normal": [0.0, 0.0, 1.0]},
        {"name": "mould", "type": "cylinder", "material": "glass", "point": [0.0, 0.0, 0.0],
         "axis": [0.0, 0.0, 1.0], "radius": 0.0035},
        {"name": "platen", "type": "plane", "material": "steel", "point": [0.0, 0.0, 0.0047],
         "normal": [0.0, 0.0, -1.0], "motion": {"kind": "to_position", "velocity": [0.0, 0.0, -2.0], "target": 0.0028}},
    ],
    "insert": [
        {"species": "pair", "count": 26, "region": {"kind": "cylinder", "center": [0.0, 0.0], "radius": 0.003,
                                                    "z": [0.0006, 0.0044]}, "velocity": [0.3, 0.0, -2.0]},
        {"species": "ball", "count": 22, "region": {"kind": "cylinder", "center": [0.0, 0.0], "radius": 0.003,
                                                    "z": [0.0006, 0.0044]}, "velocity": [0.0, -0.3, -2.0]},
    ],
}


def _contact(a, b, model, **values):
    return {"materials": [a, b], "model": model, **values}


def _linear(a, b, **kw):
    return _contact(a, b, "linear", kn=2e4, restitution=0.5, **kw)


def _eepa(a, b, **kw):
    values = dict(k1=2e6, k2=6e6, f0=-0.002, kadh=5e3, n=1.5, chi=1.5, restitution=0.4)
    values.update(kw)
    return _contact(a, b, "eepa", **values)


SCENES = {
    "linear": [_linear("powder", "powder", mu=0.5, mu_roll=0.01, gamma_n=5.0, gamma_t=2.0),
               _linear("powder", "steel", mu=0.3, mu_roll=0.005),
               _linear("powder", "glass", kt=0.0)],
    "hertz_mindlin": [_contact("powder", "powder", "hertz_mindlin", restitution=0.5, mu=0.4, mu_roll=0.01),
                      _contact("powder", "steel", "hertz_mindlin", restitution=0.6, mu=0.3, mu_roll=0.005),
                      _contact("powder", "glass", "hertz_mindlin", restitution=0.7, mu=0.2)],
    "eepa": [_eepa("powder", "powder", mu=0.5, mu_roll=0.002),
             _eepa("powder", "steel", mu=0.4, friction_limit="coulomb", kt=1000.0),
             _eepa("powder", "glass", f0=0.0, kadh=0.0, n=1.0, k1=2e4, k2=7e4, mu=0.3)],
    "mixed": [_eepa("powder", "powder", mu=0.5, mu_roll=0.002),
              _linear("powder", "grit", mu=0.4, mu_roll=0.01),
              _contact("grit", "grit", "hertz_mindlin", restitution=0.5, mu=0.3),
              _eepa("powder", "steel", mu=0.3), _linear("grit", "steel", mu=0.3),
              _contact("powder", "glass", "hertz_mindlin", restitution=0.6, mu=0.2),
              _linear("grit", "glass", gamma_n=3.0)],
}


def _config(name):
    raw = copy.deepcopy(_BASE)
    raw["contacts"] = SCENES[name]
    if name == "eepa":
        raw["domain"]["periodic"] = [True, True, False]
    if name == "mixed":
        raw["species"]["ball"]["material"] = "grit"
    return validate(raw)


def run_scene(name):
    """Final state of scene ``name`` after pressing and lifting (arrays by name)."""
    scene = Scene(_config(name))
    sim = scene.sim
    scene.insert_due()
    sim.set_time_step(fraction=0.2)
    sim.run(until=PRESS_TIME)
    sim.walls[sim.wall_index("platen")].motion = ConstantVelocity((0.0, 0.0, 0.3))
    sim.run(until=PRESS_TIME + LIFT_TIME)
    n = sim.n_bodies
    order = np.argsort(sim.body_gid[:n])
    v = sim.verlet
    return {"gid": sim.body_gid[:n][order], "pos": sim.body_pos[:n][order], "vel": sim.body_vel[:n][order],
            "angmom": sim.body_angmom[:n][order], "quat": sim.body_quat[:n][order],
            "pair_key_i": np.asarray(v.key_i[: v.n]), "pair_key_j": np.asarray(v.key_j[: v.n]),
            "pair_history": sim.pair_history[: v.n], "wall_history": sim.wall_history[: sim.n_elem_owned],
            "wall_force": sim.wall_force, "pair_fn": sim.pair_fn[: v.n]}


@pytest.mark.parametrize("name", list(SCENES))
def test_final_state_is_the_recorded_one(name):
    got = run_scene(name)
    want = np.load(os.path.join(DATA, f"{name}.npz"))
    assert sorted(want.files) == sorted(got), name
    touching = int(np.count_nonzero(got["pair_fn"]))
    assert touching > 20, (name, touching)               # the scene has contacts to compare
    for key in want.files:
        assert want[key].shape == got[key].shape, (name, key)
        assert np.array_equal(want[key], got[key]), (name, key)


def _record():
    os.makedirs(DATA, exist_ok=True)
    for name in SCENES:
        got = run_scene(name)
        fn = got["pair_fn"]
        hist = got["pair_history"]
        sliding = hist.shape[1] and int(np.count_nonzero(hist[:, :3].any(axis=1)))
        print(f"{name}: bodies {len(got['gid'])}, touching pairs {np.count_nonzero(fn)}, tensile {np.sum(fn < 0)}, "
              f"history rows {sliding}, wall history rows {int(np.count_nonzero(got['wall_history'].any(axis=2)))}"
              f", wall force {got['wall_force'][:, 2]}")
        np.savez_compressed(os.path.join(DATA, f"{name}.npz"), **got)


if __name__ == "__main__":
    if "--record" in sys.argv:
        _record()
