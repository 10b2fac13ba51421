"""Binary collisions against analytic results (docs/physics.md §2.1, §2.2).

Tolerances: linear restitution and contact duration within 1 %, Hertz
contact duration within 2 % (the issue's checks); the time step is 1/50 of
the contact duration so the integration error stays far below them.
"""
import math

import numpy as np
import pytest

from pardem.contact.models import effective_moduli, hertz_row, linear_row
from pardem.engine import Simulation
from pardem.particles.shapes import sphere_template
from pardem.walls.walls import Wall

RADIUS = 1e-3
DENSITY = 2500.0


def _two_spheres(row, v0=0.1, dt_fraction=0.02):
    sim = Simulation([-0.01] * 3, [0.01] * 3, gravity=(0, 0, 0), skin=1e-4)
    sim.add_material("p", DENSITY, 1e7, 0.25)
    sim.set_contact("p", "p", row)
    gap = 1e-6
    sim.add_bodies(sphere_template(RADIUS), "p", [[-RADIUS - gap, 0, 0], [RADIUS + gap, 0, 0]],
                   vel=[[v0, 0, 0], [-v0, 0, 0]])
    sim.set_time_step(fraction=dt_fraction)
    return sim


def _collide(sim, max_steps=200000):
    """Run until the spheres separate; return (relative separation speed, contact duration)."""
    in_contact = False
    t_start = None
    for _ in range(max_steps):
        sim.step(1)
        touching = sim.pair_overlap.size > 0 and sim.pair_overlap[0] > 0
        if touching and not in_contact:
            in_contact = True
            t_start = sim.time - sim.dt * 0.5
        if in_contact and not touching:
            t_end = sim.time - sim.dt * 0.5
            v_rel = sim.body_vel[1, 0] - sim.body_vel[0, 0]
            return v_rel, t_end - t_start
    raise AssertionError("no separation")


@pytest.mark.parametrize("e", [0.2, 0.4, 0.9])
def test_linear_binary_collision(e):
    k = 1e3
    sim = _two_spheres(linear_row(k, 0.0, e), dt_fraction=0.005)
    m = sim.body_mass[0]
    m_eff = m / 2
    beta = 2 * abs(math.log(e)) / math.sqrt(math.log(e) ** 2 + math.pi ** 2) * math.sqrt(m_eff * k)
    omega_d = math.sqrt(k / m_eff - (beta / (2 * m_eff)) ** 2)
    v_rel, duration = _collide(sim)
    assert v_rel / 0.2 == pytest.approx(e, rel=0.01)
    assert duration == pytest.approx(math.pi / omega_d, rel=0.01)


@pytest.mark.parametrize("e", [0.2, 0.4, 0.9])
def test_linear_sphere_wall_collision(e):
    k = 1e3
    sim = Simulation([-0.01] * 3, [0.01] * 3, gravity=(0, 0, 0), skin=1e-4)
    sim.add_material("p", DENSITY)
    sim.add_material("w", 7800.0)
    sim.set_contact("p", "p", linear_row(k, 0.0, e))
    sim.set_contact("p", "w", linear_row(k, 0.0, e))
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    sim.add_bodies(sphere_template(RADIUS), "p", [[0, 0, RADIUS + 1e-6]], vel=[[0, 0, -0.1]])
    sim.set_time_step(fraction=0.005)
    m = sim.body_mass[0]
    beta = 2 * abs(math.log(e)) / math.sqrt(math.log(e) ** 2 + math.pi ** 2) * math.sqrt(m * k)
    omega_d = math.sqrt(k / m - (beta / (2 * m)) ** 2)
    in_contact, t0 = False, None
    for _ in range(100000):
        sim.step(1)
        touching = sim.wall_contacts[0] > 0
        if touching and not in_contact:
            in_contact, t0 = True, sim.time - 0.5 * sim.dt
        if in_contact and not touching:
            duration = sim.time - 0.5 * sim.dt - t0
            break
    assert sim.body_vel[0, 2] / 0.1 == pytest.approx(e, rel=0.01)
    assert duration == pytest.approx(math.pi / omega_d, rel=0.01)


def test_hertz_contact_duration():
    e_star, g_star = effective_moduli(1e7, 0.25, 1e7, 0.25)
    row = hertz_row(e_star, g_star, 1.0)
    v0 = 0.1
    sim = _two_spheres(row, v0=v0, dt_fraction=0.01)
    m_eff = sim.body_mass[0] / 2
    r_eff = RADIUS / 2
    kh = 4.0 / 3.0 * e_star * math.sqrt(r_eff)
    v_imp = 2 * v0
    delta_max = (5 * m_eff * v_imp ** 2 / (4 * kh)) ** 0.4
    # t_c = 2 (δ_max / v) ∫0^1 (1 − x^{5/2})^{-1/2} dx, the integral = B(2/5, 1/2)/(5/2)
    a = 2.5
    integral = math.gamma(1 / a) * math.gamma(0.5) / (a * math.gamma(1 / a + 0.5))
    expected = 2 * delta_max / v_imp * integral
    sim.dt = expected / 400
    v_rel, duration = _collide(sim)
    assert duration == pytest.approx(expected, rel=0.02)
    assert v_rel / (2 * v0) == pytest.approx(1.0, rel=0.01)  # elastic
