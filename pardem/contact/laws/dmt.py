"""DMT (Derjaguin–Muller–Toporov) adhesion, docs/physics.md §2.9.

Hertz's force shifted by a constant pull-off: F = (4/3)E*√R* δ^{3/2} − 2πWR* while the spheres
touch (δ > 0), nothing apart; the pull-off force −2πWR* is the force as δ → 0⁺. Adhesion acts only
in contact (no neck, no history of its own). Parameters, damping, tangential stiffness and the
materials' moduli are as for JKR (``jkr.py``) with the Hertz contact radius √(R*δ): S_n = 2E*√(R*δ),
S_t = 8G*√(R*δ). Friction limit μ |F + 2πWR*| (``adhesive``: the Hertz force, counted from the
pull-off baseline) or μ |f_n| (``coulomb``). T_c is the materials' Rayleigh time.
"""
from __future__ import annotations

import math
from collections import namedtuple

from numba import njit

from pardem.contact.laws.base import (FRICTION_COULOMB, NO_BRANCH, P_ESTAR, P_FRICTION_LIMIT, P_GSTAR,
                                      P_HERTZ_BETA, P_MU, P_MU_ROLL, ContactLaw)
from pardem.contact.laws.jkr import CURVE_KEYS, P_WORK_OF_ADHESION, PARAMS, _check, _curve_row, _row, jkr_row

MODEL_ID = 4


def dmt_row(E_star, G_star, work_of_adhesion, restitution=1.0, mu=0.0, mu_roll=0.0, friction_limit="adhesive"):
    """Parameter row of the DMT law; E*, G* in Pa, W in J/m² (JKR's layout)."""
    return jkr_row(E_star, G_star, work_of_adhesion, restitution, mu, mu_roll, friction_limit, MODEL_ID)


DmtConsts = namedtuple("DmtConsts", ["mu", "mu_r", "e_star", "g_star", "c_damp", "pull_off_coef", "coulomb"])


@njit(cache=True, inline="always")
def prepare(row):
    """The hoisted constants of a DMT row: c_damp = −2 √(5/6) β, pull_off_coef = 2πW (N/m)."""
    coulomb = 1.0 if int(row[P_FRICTION_LIMIT]) == FRICTION_COULOMB else 0.0
    return DmtConsts(row[P_MU], row[P_MU_ROLL], row[P_ESTAR], row[P_GSTAR],
                     -2.0 * math.sqrt(5.0 / 6.0) * row[P_HERTZ_BETA], 2.0 * math.pi * row[P_WORK_OF_ADHESION],
                     coulomb)


@njit(cache=True, inline="always")
def normal(c, delta, vn, m_eff, sqrt_m, r_eff, state):
    """(f_n, friction base, S_t, state 0, no branch); δ m, v_n m/s, m* kg, R* m."""
    sq = math.sqrt(r_eff * delta)
    f_hertz = (4.0 / 3.0) * c.e_star * sq * delta
    fn = f_hertz - c.pull_off_coef * r_eff + c.c_damp * math.sqrt(2.0 * c.e_star * sq * m_eff) * vn
    base = abs(fn) if c.coulomb != 0.0 else abs(f_hertz)
    return fn, base, 8.0 * c.g_star * sq, 0.0, NO_BRANCH


@njit(cache=True, inline="always")
def normal_dissipation(c, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    """(dashpot, plastic) energy (J) dissipated over a step in which δ grew by ``ddelta`` = v_n Δt (m):
    c_n v_n Δδ; DMT is elastic (plastic 0)."""
    sq = math.sqrt(r_eff * delta)
    return c.c_damp * math.sqrt(2.0 * c.e_star * sq * m_eff) * vn * ddelta, 0.0


@njit(cache=True, inline="always")
def stored_energy(c, delta, r_eff, state):
    """(energy (8/15)E*√R* δ^{5/2} − 2πWR* δ of the contact, J, zero at touching; S_t, N/m)."""
    sq = math.sqrt(r_eff * delta)
    return (8.0 / 15.0) * c.e_star * sq * delta * delta - c.pull_off_coef * r_eff * delta, 8.0 * c.g_star * sq


@njit(cache=True, inline="always")
def tangential_damping(c, k_t, m_eff, sqrt_m):
    """β_t = −2 √(5/6) β √(S_t m*) (N s/m)."""
    return c.c_damp * math.sqrt(k_t * m_eff)


LAW = ContactLaw(
    name="dmt", model_id=MODEL_ID, params=PARAMS, history=(), consts=DmtConsts,
    prepare=prepare, normal=normal, tangential_damping=tangential_damping,
    normal_dissipation=normal_dissipation, stored_energy=stored_energy,
    row=lambda c, materials: _row(c, materials, MODEL_ID),
    stiffness=lambda row: 0.0, rayleigh_time=True, needs_moduli=True, check=_check,
    curve_keys=CURVE_KEYS, curve_row=lambda v: _curve_row(v, MODEL_ID), plastic_overlap=lambda row, state, r_eff: 0.0)
