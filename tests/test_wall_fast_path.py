"""The wall loop over the wall list gives the all-pairs results bit for bit (issues 9, 21).

``wall_forces_listed`` (the engine's wall loop over the candidate list of ``build_wall_list``)
and ``wall_forces`` (the same loop over every owned element against every wall) must agree: the
list leaves out only element–wall pairs that are apart. On a hopper (cylinder above a cone,
a floor plate with an orifice and a finite disk, a disk lid above) filled with
paired spheres and spheres, body forces, torques, wall history, the exact wall-force expansions,
wall contact counts and statistics are compared with ``np.array_equal``, for every assignment of
the linear, Hertz–Mindlin and EEPA laws to the wall types, with and without contact history."""
import math

import numpy as np
import pytest

from pardem.contact.forces import N_STATS, build_wall_list, wall_forces, wall_forces_listed
from pardem.contact.models import eepa_row, hertz_row, linear_row
from pardem.engine import Simulation
from pardem.insertion import CylinderRegion, insert_random
from pardem.particles.shapes import paired_sphere_template, sphere_template
from pardem.walls.walls import Wall

D = 1e-3
R_MOULD = 0.004
Z_TOP = 0.018


def _rows(history):
    """Wall rows: with history, friction (sliding and sticking), rolling friction and EEPA;
    without, frictionless linear and Hertz rows (no wall contact needs history)."""
    if history:
        return {"linear": linear_row(3000.0, 3000.0 * 2 / 7, 0.5, mu=0.3, mu_roll=0.01, gamma_n=5.0, gamma_t=2.0),
                "hertz": hertz_row(2e7, 8e6, 0.6, mu=0.2, mu_roll=0.005),
                "eepa": eepa_row(5e4, 1.5e5, -0.002, 200.0, n=1.5, chi=1.5, mu=0.4, mu_roll=0.002, kt=1000.0)}
    return {"linear": linear_row(3000.0, 0.0, 0.5, gamma_n=5.0), "hertz": hertz_row(2e7, 8e6, 0.6)}


def _outward(com):
    """Initial velocities (m/s): 0.5 radially outwards (the mould is hit), 0.6 up or down (the lid)."""
    com = np.asarray(com)
    rho = np.maximum(np.hypot(com[:, 0], com[:, 1]), 1e-6)
    vz = np.where(np.arange(len(com)) % 3 == 0, 0.6, -0.6)
    return np.stack([0.5 * com[:, 0] / rho, 0.5 * com[:, 1] / rho, vz], axis=1)


def _hopper(models, history):
    """Paired spheres and spheres poured into a hopper; ``models`` maps the wall kinds
    (plane, cylinder, cone) to the names of their laws in :func:`_rows`."""
    rows = _rows(history)
    sim = Simulation([-0.006, -0.006, -0.004], [0.006, 0.006, 0.02], gravity=(0, 0, -9.81), seed=3)
    sim.add_material("p", 2500.0)
    sim.add_material("q", 2000.0)
    for kind in ("plane", "cylinder", "cone"):
        sim.add_material(kind, 7800.0)
    pp = linear_row(3000.0, 3000.0 * 2 / 7, 0.5, mu=0.3)
    for a, b in (("p", "p"), ("p", "q"), ("q", "q")):
        sim.set_contact(a, b, pp)
    for kind in ("plane", "cylinder", "cone"):
        for m in ("p", "q"):
            sim.set_contact(m, kind, rows[models[kind]])
    # cone: apex 3 mm below the floor, 45°, up to z = 1 mm (radius 4 mm); the cylinder above
    sim.add_wall(Wall("cone", "cone", "cone", point=(0, 0, -0.003), axis=(0, 0, 1), half_angle=math.pi / 4,
                      h_range=(0.003, 0.004)))
    sim.add_wall(Wall("mould", "cylinder", "cylinder", point=(0, 0, 0), axis=(0, 0, 1), radius=R_MOULD,
                      h_range=(0.001, 0.019)))
    sim.add_wall(Wall("floor", "plane", "plane", point=(0, 0, 0), normal=(0, 0, 1), hole_radius=0.0004,
                      disk_radius=0.0029))
    sim.add_wall(Wall("lid", "plane", "plane", point=(0, 0, Z_TOP), normal=(0, 0, -1), disk_radius=R_MOULD))
    region = CylinderRegion((0, 0), R_MOULD - 0.8 * D, 0.003, Z_TOP - 0.8 * D)
    rng = np.random.default_rng(7)
    paired = paired_sphere_template(D)
    com, quat = insert_random(rng, region, paired, 120)
    sim.add_bodies(paired, "p", com, quat=quat, vel=_outward(com))
    sphere = sphere_template(0.4 * D)
    pos = np.asarray(sim.elem_pos[:sim.n_elem_owned])
    rad = np.asarray(sim.elem_radius[:sim.n_elem_owned])
    com2, quat2 = insert_random(rng, region, sphere, 30, existing_pos=pos, existing_radius=rad)
    sim.add_bodies(sphere, "q", com2, quat=quat2, vel=_outward(com2))
    sim.set_time_step(fraction=0.2)
    assert sim.uses_wall_history == history
    return sim


def _press(sim):
    """Press every wall into the bed by a rigid shift: many contacts on each, the orifice rim too."""
    m = sim.n_elem_owned
    top = float(np.max(sim.elem_pos[:m, 2] + sim.elem_radius[:m]))
    sim.wall_shift[0] += (0.0, 0.0, 0.0003)
    sim.wall_shift[1] += (0.0003, 0.0, 0.0)
    sim.wall_shift[2] += (0.0, 0.0, 0.0003)
    sim.wall_shift[3] += (0.0, 0.0, top - 0.0007 - Z_TOP)


def _evaluate(sim, listed, totals=True):
    """One wall-force evaluation on copies of the state: the oracle over all element–wall pairs
    or the engine's loop over a wall list built now."""
    m = sim.n_elem_owned
    nw = len(sim.walls)
    hist = sim.wall_history.copy()
    force = sim.body_force.copy()              # pair forces and gravity already in: order matters
    torque = sim.body_torque.copy()
    partials = np.zeros_like(sim.wall_partials)
    count = np.zeros(3 * nw, np.int64)
    contacts = np.zeros(nw, np.int64)
    stats = np.zeros(N_STATS)
    common = (sim.elem_pos, sim.elem_radius, sim.elem_body, sim.elem_material,
              sim.body_pos, sim.body_vel, sim.body_omega, sim.body_mass, sim.body_inertia_scalar,
              sim.wall_type, sim.wall_geom, sim.wall_shift, sim.wall_vel, sim.wall_active, sim.wall_material,
              sim.mat_row, sim.params, hist, sim.dt, force, torque, partials, count, contacts, stats)
    if listed:
        le = np.zeros(m * nw, np.int64)
        lw = np.zeros(m * nw, np.int64)
        n = build_wall_list(m, sim.elem_pos, sim.elem_radius, sim.wall_type, sim.wall_geom, sim.wall_shift,
                            2.0 * sim.skin, le, lw, hist)
        wall_forces_listed(sim._wall_law, le, lw, n, *common, totals)
    else:
        wall_forces(sim._wall_law, m, *common)
        if not totals:
            partials[:] = 0.0
            count[:] = 0
    return {"force": force, "torque": torque, "history": hist, "partials": partials, "count": count,
            "contacts": contacts, "stats": stats}


def _assert_same(sim, stage):
    for totals in (True, False):
        generic = _evaluate(sim, False, totals)
        flat = _evaluate(sim, True, totals)
        for key in generic:
            assert np.array_equal(generic[key], flat[key]), (stage, totals, key)
    return generic


# cyclic: every wall kind meets every law once
ASSIGNMENTS = [dict(zip(("plane", "cylinder", "cone"), p))
               for p in (("linear", "hertz", "eepa"), ("hertz", "eepa", "linear"), ("eepa", "linear", "hertz"))]


@pytest.mark.parametrize("models", ASSIGNMENTS, ids=lambda m: "-".join(f"{k}:{v}" for k, v in m.items()))
def test_flat_wall_loop_is_bitwise_the_generic_path(models):
    sim = _hopper(models, history=True)
    seen = np.zeros(len(sim.walls), np.int64)
    steps = int(0.002 / sim.dt)
    for stage in range(10):                          # bouncing off the lid and mould, then poured
        sim.run(steps=steps)
        out = _assert_same(sim, stage)
        seen += out["contacts"]
    assert np.any(out["history"][:, :, :3] != 0.0)     # tangential springs in use
    _press(sim)
    pressed = _assert_same(sim, "pressed")["contacts"]
    for k, wall in enumerate(sim.walls):
        assert pressed[k] >= 3, (wall.name, pressed, seen)
    # spin every body fast: sliding at the friction limit, rolling torque at its cap
    sim.body_omega[:] = np.random.default_rng(1).normal(0.0, 3000.0, sim.body_omega.shape)
    sim.body_vel[:] += np.random.default_rng(2).normal(0.0, 0.3, sim.body_vel.shape)
    _assert_same(sim, "spinning")


def test_flat_wall_loop_without_history():
    sim = _hopper({"plane": "linear", "cylinder": "hertz", "cone": "linear"}, history=False)
    assert sim.wall_history.shape[2] == 0
    for stage in range(3):
        sim.run(steps=int(0.005 / sim.dt))
        _assert_same(sim, stage)
    _press(sim)
    pressed = _assert_same(sim, "pressed")["contacts"]
    assert np.all(pressed >= 3), pressed
