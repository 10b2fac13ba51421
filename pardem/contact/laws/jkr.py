"""JKR (Johnson–Kendall–Roberts) elastic adhesion, docs/physics.md §2.8.

Hertzian elasticity plus surface energy: the contact radius a follows from the overlap by
δ = a²/R* − √(2πWa/E*) (W the work of adhesion, J/m²), the elastic force is
F = 4E*a³/(3R*) − √(8πWE*a³). A contact forms when the spheres touch (δ > 0) and then holds a neck
beyond contact, down to the separation overlap δ_c = −(3/4)(π²W²R*/E*²)^{1/3}, where it breaks
(hysteresis: the law's history field ``neck`` is 1 while the contact holds). The largest tensile
force, −(3/2)πWR* (the pull-off force), is reached at δ = −a²/(3R*) inside the neck.

Damping and tangential stiffness are Hertz–Mindlin's with the JKR contact radius in place of √(R*δ):
S_n = 2E*a, c_n = −2√(5/6) β √(S_n m*), S_t = 8G*a. Friction limit μ |F + 3πWR*| (``adhesive``,
the spring force counted from twice the pull-off force, Thornton and Yin) or μ |f_n| (``coulomb``).
E*, G* come from the two materials' Young's moduli and Poisson ratios; T_c is their Rayleigh time.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from pardem.contact.laws.base import (FRICTION_ADHESIVE, FRICTION_COULOMB, N_PARAMS, NO_BRANCH, P_ESTAR,
                                      P_FRICTION_LIMIT, P_GSTAR, P_HERTZ_BETA, P_LAW, P_MODEL, P_MU, P_MU_ROLL,
                                      REQUIRED, ContactLaw, Param, youngs_modulus)
from pardem.contact.laws.hertz_mindlin import effective_moduli, hertz_beta

MODEL_ID = 3

P_WORK_OF_ADHESION = P_LAW      # W (J/m²)

PARAMS = (
    Param("work_of_adhesion", "J/m^2", REQUIRED, ">0", "work of adhesion W (twice the surface energy "
          "of like surfaces)", "adhesion_energy"),
    Param("friction_limit", "-", "adhesive", ("adhesive", "coulomb"),
          "'adhesive': mu |F + 3 pi W R*|; 'coulomb': mu |f_n|"),
)


def jkr_row(E_star, G_star, work_of_adhesion, restitution=1.0, mu=0.0, mu_roll=0.0, friction_limit="adhesive",
            model_id=MODEL_ID):
    """Parameter row of the JKR law (or, by ``model_id``, of another law with its parameters:
    DMT); E*, G* in Pa, W in J/m²."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = model_id
    row[P_ESTAR] = E_star
    row[P_GSTAR] = G_star
    row[P_HERTZ_BETA] = hertz_beta(restitution)
    row[P_WORK_OF_ADHESION] = work_of_adhesion
    row[P_MU] = mu
    row[P_MU_ROLL] = mu_roll
    row[P_FRICTION_LIMIT] = FRICTION_ADHESIVE if friction_limit == "adhesive" else FRICTION_COULOMB
    return row


def _row(c: dict, materials: dict, model_id=MODEL_ID):
    a, b = (materials[m] for m in c["materials"])
    e_star, g_star = effective_moduli(youngs_modulus(a), a["poisson_ratio"], youngs_modulus(b), b["poisson_ratio"])
    return jkr_row(e_star, g_star, c["work_of_adhesion"], c["restitution"], c["mu"], c["mu_roll"],
                   c["friction_limit"], model_id)


def _check(values: dict):
    for key in ("E_star", "G_star"):               # ``pardem curve`` gives the moduli directly
        v = values.get(key)
        if v is not None and not (v > 0 and math.isfinite(v)):
            return f"{key}: must be > 0, got {v}"
    return None


def _curve_row(v: dict, model_id=MODEL_ID):
    return jkr_row(v["E_star"], v["G_star"], v["work_of_adhesion"], mu=v["mu"], friction_limit=v["friction_limit"],
                   model_id=model_id)


CURVE_KEYS = ({"E_star", "G_star", "work_of_adhesion"}, {"r_eff": 1.0, "mu": 0.0, "friction_limit": "adhesive"})


JkrConsts = namedtuple("JkrConsts", ["mu", "mu_r", "e_star", "g_star", "c_damp", "w", "coulomb",
                                     "neck_coef", "tension_coef", "sep_coef"])


@njit(cache=True, inline="always")
def prepare(row):
    """The hoisted constants of a JKR row: c_damp = −2 √(5/6) β, neck_coef = √(2πW/E*),
    tension_coef = √(8πWE*), sep_coef = (3/4)(πW/E*)^{2/3} (so that δ_c = −sep_coef·R*^{1/3})."""
    e_star = row[P_ESTAR]
    w = row[P_WORK_OF_ADHESION]
    coulomb = 1.0 if int(row[P_FRICTION_LIMIT]) == FRICTION_COULOMB else 0.0
    return JkrConsts(row[P_MU], row[P_MU_ROLL], e_star, row[P_GSTAR], -2.0 * math.sqrt(5.0 / 6.0) * row[P_HERTZ_BETA],
                     w, coulomb, math.sqrt(2.0 * math.pi * w / e_star), math.sqrt(8.0 * math.pi * w * e_star),
                     0.75 * (math.pi * w / e_star) ** (2.0 / 3.0))


@njit(cache=True, inline="always")
def contact_radius(delta, r_eff, neck_coef):
    """JKR contact radius a (m) at overlap δ (m) on the stable branch: the largest root of
    δ = a²/R* − neck_coef·√a, i.e. of x⁴ − R*·neck_coef·x − R*δ = 0 with x = √a.

    Newton's method from above the root (the quartic is convex for x > 0, so the iterates fall
    monotonically onto the largest root): a fixed sequence of operations for given inputs."""
    rc = r_eff * neck_coef
    rd = r_eff * delta
    x = (2.0 * rc) ** (1.0 / 3.0)
    if rd > 0.0:
        x += (2.0 * rd) ** 0.25
    for _ in range(200):
        x2 = x * x
        slope = 4.0 * x2 * x - rc
        if not slope > 0.0:
            break
        step = (x2 * x2 - rc * x - rd) / slope
        if not step > 1e-16 * x:
            break
        x -= step
    return x * x


@njit(cache=True, inline="always")
def elastic_force(a, r_eff, e_star, tension_coef):
    """JKR elastic force (N, > 0 repulsive) at contact radius a (m): 4E*a³/(3R*) − √(8πWE*)·a^{3/2}."""
    return (4.0 / 3.0) * e_star * a * a * a / r_eff - tension_coef * a * math.sqrt(a)


@njit(cache=True, inline="always")
def normal(c, delta, vn, m_eff, sqrt_m, r_eff, state):
    """(f_n, friction base, S_t, neck 1.0, no branch); δ m (may be <= 0 inside the neck), v_n m/s,
    m* kg, R* m."""
    a = contact_radius(delta, r_eff, c.neck_coef)
    f_el = elastic_force(a, r_eff, c.e_star, c.tension_coef)
    fn = f_el + c.c_damp * math.sqrt(2.0 * c.e_star * a * m_eff) * vn
    if c.coulomb != 0.0:
        base = abs(fn)
    else:
        base = abs(f_el + 3.0 * math.pi * c.w * r_eff)
    return fn, base, 8.0 * c.g_star * a, 1.0, NO_BRANCH


@njit(cache=True, inline="always")
def beyond(c, delta, r_eff, state):
    """Does the neck of a contact at δ <= 0 hold? Only once formed (state 1) and while δ > δ_c."""
    return state != 0.0 and delta > -c.sep_coef * r_eff ** (1.0 / 3.0)


@njit(cache=True, inline="always")
def normal_dissipation(c, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    """(dashpot, plastic) energy (J) dissipated over a step in which δ grew by ``ddelta`` = v_n Δt (m):
    c_n v_n Δδ with the dashpot of :func:`normal`; JKR is elastic (plastic 0)."""
    a = contact_radius(delta, r_eff, c.neck_coef)
    return c.c_damp * math.sqrt(2.0 * c.e_star * a * m_eff) * vn * ddelta, 0.0


@njit(cache=True, inline="always")
def _energy_at(a, r_eff, e_star, neck_coef):
    """∫ F dδ along the JKR curve as a function of the contact radius a (m), up to a constant (J):
    E* (8a⁵/(15R*²) − (4/3) neck_coef a^{7/2}/R* + neck_coef² a²/2)."""
    sa = math.sqrt(a)
    return e_star * (8.0 * a ** 5 / (15.0 * r_eff * r_eff) - (4.0 / 3.0) * neck_coef * a * a * a * sa / r_eff
                     + 0.5 * neck_coef * neck_coef * a * a)


@njit(cache=True, inline="always")
def stored_energy(c, delta, r_eff, state):
    """(energy of the contact at overlap δ, J; S_t = 8G*a, N/m): the δ-integral of the JKR force
    from the touching point δ = 0 (a₀ = (R* neck_coef)^{2/3}), so a forming contact starts at zero
    and a neck holds U(δ) > 0, which is released when it breaks at δ_c."""
    a = contact_radius(delta, r_eff, c.neck_coef)
    a0 = (r_eff * c.neck_coef) ** (2.0 / 3.0)
    return (_energy_at(a, r_eff, c.e_star, c.neck_coef) - _energy_at(a0, r_eff, c.e_star, c.neck_coef),
            8.0 * c.g_star * a)


def _reach(row, r_max):
    """|δ_c| (m) of the largest R* a contact of spheres up to r_max can have (a wall's: R* = r_max)."""
    return prepare(row).sep_coef * r_max ** (1.0 / 3.0)


@njit(cache=True, inline="always")
def tangential_damping(c, k_t, m_eff, sqrt_m):
    """β_t = −2 √(5/6) β √(S_t m*) (N s/m)."""
    return c.c_damp * math.sqrt(k_t * m_eff)


LAW = ContactLaw(
    name="jkr", model_id=MODEL_ID, params=PARAMS, history=("neck",), consts=JkrConsts,
    prepare=prepare, normal=normal, tangential_damping=tangential_damping, row=_row,
    normal_dissipation=normal_dissipation, stored_energy=stored_energy,
    stiffness=lambda row: 0.0, rayleigh_time=True, needs_moduli=True, check=_check,
    curve_keys=CURVE_KEYS, curve_row=_curve_row, reach=_reach, beyond=beyond, plastic_overlap=lambda row, state, r_eff: 0.0)
