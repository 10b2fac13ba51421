"""Friction, rolling friction, energy conservation and rigid-body rotation (docs/physics.md §2.3, §3).

Tolerances are stated per test; each compares against an analytic result.
"""
import math

import numpy as np
import pytest

from pardem.contact.models import eepa_row, linear_row
from pardem.engine import Simulation
from pardem.measure import contact_elastic_energy, kinetic_energy
from pardem.particles.quaternion import quat_rotate
from pardem.particles.shapes import paired_sphere_template, sphere_template
from pardem.walls.walls import Wall

D = 1e-3
RHO = 2500.0
G = 9.81


def _incline(theta, mu, row_factory):
    """A paired sphere lying along the slope on a plane; the slope is made by tilting gravity."""
    g = (G * math.sin(theta), 0.0, -G * math.cos(theta))
    sim = Simulation([-1, -0.01, -0.01], [1, 0.01, 0.01], gravity=g, skin=1e-4)
    sim.add_material("p", RHO)
    sim.add_material("w", 7800.0)
    row = row_factory(mu)
    sim.set_contact("p", "p", row)
    sim.set_contact("p", "w", row)
    sim.add_wall(Wall("slope", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    tmpl = paired_sphere_template(D)
    sim.add_bodies(tmpl, "p", [[0, 0, D / 2 - 1e-8]])
    sim.set_time_step(fraction=0.05)
    return sim


def _linear(mu):
    return linear_row(1000.0, 1000.0 * 2 / 7, 0.4, mu=mu)


@pytest.mark.parametrize("tan_theta,sticks", [(0.25, True), (0.35, False)])
def test_incline_stick_and_slide(tan_theta, sticks):
    """Sticks below tan θ = μ; above, slides with a = g (sin θ − μ cos θ) within 1 %."""
    mu = 0.3
    theta = math.atan(tan_theta)
    sim = _incline(theta, mu, _linear)
    sim.run(until=0.02)
    x1, v1, t1 = sim.body_pos[0, 0], sim.body_vel[0, 0], sim.time
    sim.run(until=0.06)
    v2, t2 = sim.body_vel[0, 0], sim.time
    if sticks:
        assert abs(sim.body_pos[0, 0] - x1) < 1e-7      # tangential spring creep only (m)
        assert abs(v2) < 1e-5
    else:
        a = (v2 - v1) / (t2 - t1)
        assert a == pytest.approx(G * (math.sin(theta) - mu * math.cos(theta)), rel=0.01)


@pytest.mark.parametrize("limit", ["adhesive", "coulomb"])
def test_incline_eepa_friction_limit(limit):
    """EEPA with constant adhesion f0 on both member contacts: the adhesive limit μ|f_hys − f0| adds
    μ·2|f0| to the resisting force; the Coulomb limit μ|f_n| does not (1 % on the acceleration)."""
    mu, f0 = 0.3, -5e-6
    theta = math.atan(0.6)

    def row(m):
        return eepa_row(1000.0, 3500.0, f0, 0.0, mu=m, restitution=0.4, friction_limit=limit)

    sim = _incline(theta, mu, row)
    mass = sim.body_mass[0]
    sim.run(until=0.02)
    v1, t1 = sim.body_vel[0, 0], sim.time
    sim.run(until=0.05)
    a = (sim.body_vel[0, 0] - v1) / (sim.time - t1)
    normal = mass * G * math.cos(theta)
    resist = mu * (normal + 2 * abs(f0)) if limit == "adhesive" else mu * normal
    assert a == pytest.approx(G * math.sin(theta) - resist / mass, rel=0.01)


def test_rolling_friction_stop_time():
    """Constant directional rolling torque μ_r |f_n| R stops a rolling sphere at t = 1.4 v0 / (μ_r g) (2 %)."""
    r, v0, mu_r = 0.5e-3, 0.01, 0.05
    sim = Simulation([-1, -0.01, -0.01], [1, 0.01, 0.01], gravity=(0, 0, -G), skin=1e-4)
    sim.add_material("p", RHO)
    sim.add_material("w", 7800.0)
    row = linear_row(1000.0, 1000.0 * 2 / 7, 0.4, mu=0.5, mu_roll=mu_r)
    sim.set_contact("p", "p", row)
    sim.set_contact("p", "w", row)
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    m = RHO * 4 / 3 * math.pi * r**3
    sim.add_bodies(sphere_template(r), "p", [[0, 0, r - m * G / 1000.0]], vel=[[v0, 0, 0]],
                   omega=[[0, v0 / r, 0]])
    sim.set_time_step(fraction=0.05)
    expected = 1.4 * v0 / (mu_r * G)
    t_stop = None
    while sim.time < 2 * expected:
        sim.step(20)
        if sim.body_vel[0, 0] <= 0.01 * v0:
            t_stop = sim.time
            break
    assert t_stop is not None
    assert t_stop == pytest.approx(0.99 * expected, rel=0.02)
    sim.run(until=t_stop + 0.2 * expected)
    assert abs(sim.body_omega[0, 1]) * r < 0.01 * v0       # stopped, not reversed


def test_energy_drift_periodic_elastic_gas():
    """Frictionless elastic spheres in a periodic box: |ΔE|/E < 1e-4 over more than 1 000 collisions."""
    rng = np.random.default_rng(7)
    r = 1e-3
    n_side = 6
    spacing = 5 * r
    L = n_side * spacing
    grid = (np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * spacing
    sim = Simulation([0, 0, 0], [L, L, L], periodic=(True, True, True), gravity=(0, 0, 0), skin=0.4 * r)
    sim.add_material("p", RHO)
    sim.set_contact("p", "p", linear_row(100.0, 0.0, 1.0))
    vel = rng.normal(0, 0.3, size=(len(grid), 3))
    sim.add_bodies(sphere_template(r), "p", grid, vel=vel)
    sim.set_time_step(fraction=0.01)
    sim.setup()
    e0 = kinetic_energy(sim) + contact_elastic_energy(sim)
    collisions = 0
    worst = 0.0
    prev = sim.pair_overlap.copy()
    builds = sim.rebuilds
    steps = 0
    while collisions < 1200:
        sim.step(1)
        steps += 1
        if sim.rebuilds == builds:
            collisions += int(np.count_nonzero((prev <= 0) & (sim.pair_overlap > 0)))
        builds = sim.rebuilds
        prev = sim.pair_overlap.copy()
        if steps % 200 == 0:
            e = kinetic_energy(sim) + contact_elastic_energy(sim)
            worst = max(worst, abs(e - e0) / e0)
        assert steps < 400000
    e = kinetic_energy(sim) + contact_elastic_energy(sim)
    worst = max(worst, abs(e - e0) / e0)
    assert worst < 1e-4


def test_free_rotation_of_paired_sphere():
    """Torque-free symmetric top: L conserved to 1e-8, rotational energy to 1e-8, and the symmetry
    axis precesses about L at Ω = |L|/I_⊥ (direction within 1e-5 after several turns)."""
    sim = Simulation([-1] * 3, [1] * 3, gravity=(0, 0, 0), skin=1e-4)
    sim.add_material("p", RHO)
    sim.set_contact("p", "p", linear_row(1000.0, 0.0, 0.5))
    tmpl = paired_sphere_template(D)
    omega0 = np.array([30.0, 50.0, -20.0])
    sim.add_bodies(tmpl, "p", [[0, 0, 0]], omega=[omega0])
    sim.dt = 2e-5
    sim.setup()
    L0 = sim.body_angmom[0].copy()
    ke0 = kinetic_energy(sim)
    axis0 = quat_rotate(sim.body_quat[0].copy(), np.array([1.0, 0.0, 0.0]))
    I = sim.body_inertia[0]
    assert I[1] == pytest.approx(I[2], rel=1e-12) and I[0] < I[1]
    sim.run(steps=20000)
    # angular momentum recomputed from the integrated orientation and angular velocity
    from pardem.particles.quaternion import quat_to_matrix
    R = quat_to_matrix(sim.body_quat[0].copy())
    L = R @ (I * (R.T @ sim.body_omega[0]))
    assert np.linalg.norm(L - L0) / np.linalg.norm(L0) < 1e-8
    assert kinetic_energy(sim) == pytest.approx(ke0, rel=1e-8)
    # analytic precession of the symmetry axis about L
    Lh = L0 / np.linalg.norm(L0)
    phi = np.linalg.norm(L0) / I[1] * sim.time
    assert phi > 4 * math.pi
    a_par = (axis0 @ Lh) * Lh
    a_perp = axis0 - a_par
    expected = a_par + math.cos(phi) * a_perp + math.sin(phi) * np.cross(Lh, a_perp)
    axis = quat_rotate(sim.body_quat[0].copy(), np.array([1.0, 0.0, 0.0]))
    assert np.linalg.norm(axis - expected) < 1e-5


def _dlm_quaternion(q, L, I, dt, steps):
    """The DLM splitting (``_free_rotation``) alone, for comparison."""
    from pardem.integrate.verlet import _free_rotation
    w, x, y, z = q
    for _ in range(steps):
        w, x, y, z = _free_rotation(w, x, y, z, L[0], L[1], L[2], I[0], I[1], I[2], dt)
    return np.array([w, x, y, z])


@pytest.mark.parametrize("scale,dt", [(1.0, 2e-5), (10.0, 1e-4)], ids=["small-angle", "large-angle"])
def test_symmetric_top_is_exact(scale, dt):
    """A free paired sphere (I_1 = I_2) follows the analytic symmetric top q(t) = p_L(t) q(0) p_a(t)
    (rotation about L by |L| t / I_⊥, body rotation about the axis by (1/I_a − 1/I_⊥) L_a t) to
    round-off: |q − q_exact| < 1e-15 per step (1e-11 after 10 000 steps; 1.3e-14 and 1.6e-12 seen),
    below 1e-3 of the DLM splitting's error (1.1e-7 and 1.6e-2 seen); L and the rotational energy
    conserved to 1e-13. ``scale`` makes |ω|Δt/2 exceed 0.01 (the trigonometric branch) in the second
    case."""
    from pardem.particles.quaternion import quat_multiply, quat_to_matrix
    sim = Simulation([-1] * 3, [1] * 3, gravity=(0, 0, 0), skin=1e-4)
    sim.add_material("p", RHO)
    sim.set_contact("p", "p", linear_row(1000.0, 0.0, 0.5))
    tmpl = paired_sphere_template(D)
    sim.add_bodies(tmpl, "p", [[0, 0, 0]], omega=[scale * np.array([30.0, 50.0, -20.0])],
                   quat=[[0.9, 0.1, -0.3, 0.2] / np.linalg.norm([0.9, 0.1, -0.3, 0.2])])
    sim.dt = dt
    sim.setup()
    I = sim.body_inertia[0].copy()
    assert I[1] == I[2] and I[0] < I[1]
    q0 = sim.body_quat[0].copy()
    L0 = sim.body_angmom[0].copy()
    ke0 = kinetic_energy(sim)
    steps = 10000
    sim.run(steps=steps)
    t = steps * dt               # not sim.time: its sum of steps carries its own round-off
    assert sim.time == pytest.approx(t, rel=1e-12)
    Lm = np.linalg.norm(L0)
    la = (quat_to_matrix(q0).T @ L0)[0]
    phi = Lm * t / I[1]
    psi = (1.0 / I[0] - 1.0 / I[1]) * la * t
    p_l = np.concatenate([[math.cos(0.5 * phi)], math.sin(0.5 * phi) * L0 / Lm])
    p_a = np.array([math.cos(0.5 * psi), math.sin(0.5 * psi), 0.0, 0.0])
    exact = quat_multiply(quat_multiply(p_l, q0), p_a)
    q = sim.body_quat[0]
    err = min(np.linalg.norm(q - exact), np.linalg.norm(q + exact))
    dlm = _dlm_quaternion(q0, L0, I, dt, steps)
    err_dlm = min(np.linalg.norm(dlm - exact), np.linalg.norm(dlm + exact))
    assert phi > 2 * math.pi
    assert err < 1e-15 * steps, err              # round-off: about one unit in 1e-16 per step
    assert err < 1e-3 * err_dlm, (err, err_dlm)
    R = quat_to_matrix(q.copy())
    L = R @ (I * (R.T @ sim.body_omega[0]))
    assert np.linalg.norm(L - L0) / Lm < 1e-13
    assert kinetic_energy(sim) == pytest.approx(ke0, rel=1e-13)


def test_asymmetric_clump_keeps_dlm_and_conserves():
    """A clump with three distinct principal moments (three unequal spheres in a bent row) rotates
    by the DLM splitting (the engine's quaternion after 3 steps is that of ``_free_rotation``, bit for
    bit); free rotation conserves L to 1e-13 and the rotational energy to 1e-7 (DLM is symplectic:
    bounded energy error of order (|ω|Δt)²), over 20 000 steps with |ω|Δt ≈ 1e-3."""
    from pardem.integrate.verlet import _free_rotation
    from pardem.particles.quaternion import quat_to_matrix
    from pardem.particles.shapes import clump_template
    tmpl = clump_template([[0, 0, 0], [0.7 * D, 0, 0], [0.2 * D, 0.6 * D, 0]], [0.5 * D, 0.4 * D, 0.3 * D],
                          resolution=300)
    def spinning():
        sim = Simulation([-1] * 3, [1] * 3, gravity=(0, 0, 0), skin=1e-4)
        sim.add_material("p", RHO)
        sim.set_contact("p", "p", linear_row(1000.0, 0.0, 0.5))
        sim.add_bodies(tmpl, "p", [[0, 0, 0]], omega=[[30.0, 50.0, -20.0]])
        sim.dt = 2e-5
        sim.setup()
        return sim

    sim = spinning()
    I = sim.body_inertia[0].copy()
    assert I[0] != I[1] and I[1] != I[2] and I[0] != I[2]
    q0 = sim.body_quat[0].copy()
    L0 = sim.body_angmom[0].copy()
    ke0 = kinetic_energy(sim)
    sim.run(steps=20000)
    w, x, y, z = q0                                   # the engine's update is the DLM one, bit for bit
    for _ in range(3):
        w, x, y, z = _free_rotation(w, x, y, z, L0[0], L0[1], L0[2], I[0], I[1], I[2], sim.dt)
    sim2 = spinning()
    sim2.run(steps=3)
    assert np.array_equal(sim2.body_quat[0], np.array([w, x, y, z]))
    R = quat_to_matrix(sim.body_quat[0].copy())
    L = R @ (I * (R.T @ sim.body_omega[0]))
    assert np.linalg.norm(L - L0) / np.linalg.norm(L0) < 1e-13
    assert kinetic_energy(sim) == pytest.approx(ke0, rel=1e-7)      # 2.8e-9 seen
