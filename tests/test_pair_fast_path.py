"""The hoisted single-row pair loop gives the per-row loop's results bit for bit (issues 9, 21).

``pair_forces`` is one loop compiled per law selector: with one row's constants hoisted (the
engine's choice when every pair present uses that row, ``pair_law``) or reading each pair's row
and law from ``params`` (``selector(rows, hoist=False)``). Both must give the same bits:
forces, torques, history, overlaps, normal forces and statistics are compared with
``np.array_equal`` on a compacted bed with many touching pairs, in every branch (virgin loading,
unloading, adhesive; sliding and sticking; rolling friction), for every law."""
import numpy as np
import pytest

from pardem.contact.forces import N_STATS, pair_forces, pair_law
from pardem.contact.laws import selector
from pardem.contact.models import eepa_row, hertz_row, linear_row
from pardem.engine import Simulation
from pardem.insertion import BoxRegion, insert_random
from pardem.particles.shapes import paired_sphere_template, sphere_template
from pardem.walls.walls import ConstantVelocity, Wall

D = 1e-3
ROWS = {
    "eepa_n1_rolling": eepa_row(1000.0, 3500.0, -0.002, 0.0, mu=0.5, mu_roll=0.001),
    "eepa_n1.5_kadh_coulomb": eepa_row(3e4, 1e5, -0.001, 50.0, n=1.5, chi=1.5, mu=0.4, mu_roll=0.002,
                                       friction_limit="coulomb"),
    "linear_rolling": linear_row(2000.0, 2000.0 * 2 / 7, 0.5, mu=0.5, mu_roll=0.01),
    "linear_frictionless": linear_row(2000.0, 0.0, 0.5),
    "hertz_rolling": hertz_row(3e7, 1.2e7, 0.5, mu=0.4, mu_roll=0.005),
}


def _compacted(row, paired, n=200):
    lx = ly = 0.008
    lz = 0.016
    sim = Simulation([0, 0, 0], [lx, ly, lz], periodic=(True, True, False), gravity=(0, 0, -9.81), seed=1)
    sim.add_material("p", 2500.0)
    sim.add_material("w", 7800.0)
    sim.set_contact("p", "p", row)
    sim.set_contact("p", "w", linear_row(2000.0, 500.0, 0.5, mu=0.3))
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    sim.add_wall(Wall("top", "plane", "w", point=(0, 0, lz - 0.0005), normal=(0, 0, -1),
                      motion=ConstantVelocity((0, 0, -0.4))))
    tmpl = paired_sphere_template(D) if paired else sphere_template(0.5 * D)
    com, quat = insert_random(np.random.default_rng(5), BoxRegion((0, 0, 0.0005), (lx, ly, lz - 0.001)), tmpl, n)
    sim.add_bodies(tmpl, "p", com, quat=quat, vel=[0, 0, -0.5])
    sim.set_time_step(fraction=0.2)
    solid = float(np.sum(sim.body_mass[:sim.n_bodies])) / 2500.0
    h_dense = solid / (0.6 * lx * ly)                # platen height at a solid fraction of 0.6
    sim.run(steps=int((lz - 0.0005 - h_dense) / (0.4 * sim.dt)))
    return sim


def _evaluate(sim, law):
    v = sim.verlet
    hist = sim.pair_history.copy()
    force = np.zeros_like(sim.body_force)
    torque = np.zeros_like(sim.body_torque)
    overlap = np.zeros(v.n)
    fn = np.zeros(v.n)
    stats = np.zeros(N_STATS)
    pair_forces(law, v.pair_i, v.pair_j, v.pair_shift, v.n, sim._box_len, sim.n_elem_owned,
                sim.elem_pos, sim.elem_radius, sim.elem_body, sim.elem_material,
                sim.body_pos, sim.body_vel, sim.body_omega, sim.body_mass, sim.body_inertia_scalar,
                sim.mat_row, sim.params, hist, sim.dt, force, torque, overlap, fn, stats,
                sim._pp_spheres)
    return force, torque, hist, overlap, fn, stats


@pytest.mark.parametrize("paired", [True, False], ids=["paired", "spheres"])
@pytest.mark.parametrize("name", list(ROWS))
def test_hoisted_pair_loop_is_bitwise_the_generic_loop(name, paired):
    sim = _compacted(ROWS[name], paired)
    assert hasattr(sim._pair_law, "_fields"), "the scene should take the hoisted loop (one row's consts)"
    per_row = selector(list(sim.params), hoist=False)
    assert isinstance(per_row, tuple) and not hasattr(per_row, "_fields")
    tensile = False
    for stage in ("loaded", "unloading"):
        if stage == "unloading":             # the platen goes back up: unloading and adhesive branches
            sim.walls[1].motion = ConstantVelocity((0, 0, 0.4))
            sim.run(steps=100)
        generic = _evaluate(sim, per_row)
        hoisted = _evaluate(sim, sim._pair_law)
        touching = int(generic[5][1])
        # the frictionless pairs relax apart when the platen lifts: fewer contacts left (74 seen)
        assert touching > (100 if stage == "loaded" else 50), (stage, touching)
        for label, a, b in zip(("force", "torque", "history", "overlap", "fn", "stats"), generic, hoisted):
            assert np.array_equal(a, b), (stage, label)
        tensile |= bool(np.any(generic[4] < 0))
    if name.startswith("eepa"):
        assert tensile, "no adhesive (tensile) contact was exercised"


def test_hoisted_only_for_one_row():
    e = eepa_row(1000.0, 3500.0, -0.001, 0.0)
    lin = linear_row(1.0, 1.0, 0.5)
    params = np.array([lin, e, e.copy()])
    hoisted = pair_law(params, [1, 2])
    assert type(hoisted).__name__ == "EepaConsts" and hoisted.k1 == 1000.0
    assert type(pair_law(np.array([hertz_row(1e9, 1e9, 0.5)]), [0])).__name__ == "HertzConsts"
    mixed = pair_law(params, [0, 1])                # two rows: every law of params, read per pair
    assert [type(m).__name__ for m in mixed] == ["LinearConsts", "EepaConsts"]
    assert [type(m).__name__ for m in pair_law(params, [])] == ["LinearConsts", "EepaConsts"]
    assert [type(m).__name__ for m in pair_law(params, [1, 1], hoist=False)] == ["LinearConsts", "EepaConsts"]
