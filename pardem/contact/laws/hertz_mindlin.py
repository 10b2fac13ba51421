"""Hertz–Mindlin (no slip), docs/physics.md §2.2.

f_n = 4/3 E* √R* δ^{3/2} + c_n v_n with S_n = 2 E* √(R* δ) and
c_n = −2 √(5/6) β √(S_n m*) (β = ln e / √(ln² e + π²) ≤ 0); tangential stiffness
S_t = 8 G* √(R* δ), dashpot −2 √(5/6) β √(S_t m*); Coulomb limit μ |f_n|. E*, G* come from the
two materials' Young's moduli and Poisson ratios; T_c is their Rayleigh time.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from pardem.contact.laws.base import (FRICTION_COULOMB, N_PARAMS, NO_BRANCH, P_CHI, P_ESTAR, P_FRICTION_LIMIT,
                                      P_GSTAR, P_HERTZ_BETA, P_MODEL, P_MU, P_MU_ROLL, P_N, ContactLaw,
                                      youngs_modulus)

MODEL_ID = 1


def hertz_beta(restitution: float) -> float:
    """Return beta = ln e / sqrt(ln^2 e + pi^2) (<= 0)."""
    if restitution >= 1.0:
        return 0.0
    le = math.log(restitution)
    return le / math.sqrt(le * le + math.pi * math.pi)


def effective_moduli(E_i, nu_i, E_j, nu_j):
    """Hertz effective moduli (E*, G*) in Pa from Young's moduli and Poisson ratios.

    ``E_j = inf`` means a rigid partner."""
    inv_e = (1 - nu_i**2) / E_i + (0.0 if math.isinf(E_j) else (1 - nu_j**2) / E_j)
    inv_g = 2 * (2 - nu_i) * (1 + nu_i) / E_i + (0.0 if math.isinf(E_j) else 2 * (2 - nu_j) * (1 + nu_j) / E_j)
    return 1.0 / inv_e, 1.0 / inv_g


def hertz_row(E_star, G_star, restitution, mu=0.0, mu_roll=0.0):
    """Parameter row of Hertz–Mindlin (no slip); E*, G* in Pa."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = MODEL_ID
    row[P_ESTAR] = E_star
    row[P_GSTAR] = G_star
    row[P_HERTZ_BETA] = hertz_beta(restitution)
    row[P_MU] = mu
    row[P_MU_ROLL] = mu_roll
    row[P_N] = 1.5
    row[P_CHI] = 1.5
    row[P_FRICTION_LIMIT] = FRICTION_COULOMB
    return row


def _row(c: dict, materials: dict):
    a, b = (materials[m] for m in c["materials"])
    e_star, g_star = effective_moduli(youngs_modulus(a), a["poisson_ratio"], youngs_modulus(b), b["poisson_ratio"])
    return hertz_row(e_star, g_star, c["restitution"], c["mu"], c["mu_roll"])


def _check(values: dict):
    for key in ("E_star", "G_star"):               # ``pardem curve`` gives the moduli directly
        v = values.get(key)
        if v is not None and not (v > 0 and math.isfinite(v)):
            return f"{key}: must be > 0, got {v}"
    return None


def _curve_row(v: dict):
    return hertz_row(v["E_star"], v["G_star"], 1.0, mu=v["mu"])


HertzConsts = namedtuple("HertzConsts", ["mu", "mu_r", "e_star", "g_star", "c_damp"])


@njit(cache=True, inline="always")
def prepare(row):
    """The hoisted constants of a Hertz–Mindlin row (c_damp = −2 √(5/6) β)."""
    return HertzConsts(row[P_MU], row[P_MU_ROLL], row[P_ESTAR], row[P_GSTAR],
                       -2.0 * math.sqrt(5.0 / 6.0) * row[P_HERTZ_BETA])


@njit(cache=True, inline="always")
def normal(c, delta, vn, m_eff, sqrt_m, r_eff, state):
    """(f_n, friction base |f_n|, S_t, state 0, no branch); δ m, v_n m/s, m* kg, R* m."""
    sq = math.sqrt(r_eff * delta)
    fs = (4.0 / 3.0) * c.e_star * sq * delta
    fn = fs + normal_dashpot(c, sq, m_eff) * vn
    return fn, abs(fn), 8.0 * c.g_star * sq, 0.0, NO_BRANCH


@njit(cache=True, inline="always")
def normal_dashpot(c, sq, m_eff):
    """Normal dashpot c_n = −2 √(5/6) β √(S_n m*) with S_n = 2 E* √(R* δ), ``sq`` = √(R* δ) (N s/m)."""
    s_n = 2.0 * c.e_star * sq
    return c.c_damp * math.sqrt(s_n * m_eff)


@njit(cache=True, inline="always")
def normal_dissipation(c, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    """(dashpot, plastic) energy (J) dissipated over a step in which δ grew by ``ddelta`` = v_n Δt (m):
    c_n v_n Δδ, no plasticity."""
    return normal_dashpot(c, math.sqrt(r_eff * delta), m_eff) * vn * ddelta, 0.0


@njit(cache=True, inline="always")
def stored_energy(c, delta, r_eff, state):
    """(elastic energy 8/15 E* √R* δ^{5/2} of the normal spring, J; S_t = 8 G* √(R* δ), N/m)."""
    sq = math.sqrt(r_eff * delta)
    return (8.0 / 15.0) * c.e_star * sq * delta * delta, 8.0 * c.g_star * sq


@njit(cache=True, inline="always")
def tangential_damping(c, k_t, m_eff, sqrt_m):
    """β_t = −2 √(5/6) β √(S_t m*) (N s/m)."""
    return c.c_damp * math.sqrt(k_t * m_eff)


LAW = ContactLaw(
    name="hertz_mindlin", model_id=MODEL_ID, params=(), history=(), consts=HertzConsts,
    prepare=prepare, normal=normal, tangential_damping=tangential_damping, row=_row,
    normal_dissipation=normal_dissipation, stored_energy=stored_energy,
    stiffness=lambda row: 0.0, rayleigh_time=True, needs_moduli=True, check=_check,
    curve_keys=({"E_star", "G_star"}, {"r_eff": 1.0, "mu": 0.0}), curve_row=_curve_row)
