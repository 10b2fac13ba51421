"""Linear spring–dashpot (Cundall–Strack), docs/physics.md §2.1.

f_n = k_n δ + β v_n with β = damp·√m*·√k_n + γ_n m* (damp from the restitution coefficient,
γ_n an extra LAMMPS-style viscous term per unit mass); tangential spring k_t, dashpot
β_t = damp·√m*·√k_t + γ_t m*; Coulomb limit μ |f_n|.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from pardem.contact.laws.base import (FRICTION_COULOMB, N_PARAMS, NO_BRANCH, P_CHI, P_DAMP, P_FRICTION_LIMIT,
                                      P_GAMMA_N, P_GAMMA_T, P_K1, P_K2, P_KT, P_MODEL, P_MU, P_MU_ROLL, P_N,
                                      REQUIRED, ContactLaw, Param, damping_factor)

MODEL_ID = 0

PARAMS = (
    Param("kn", "N/m", REQUIRED, ">0", "normal stiffness", "stiffness"),
    Param("kt", "N/m", None, ">=0", "tangential stiffness (default kt_ratio·kn)", "stiffness"),
    Param("kt_ratio", "-", 2.0 / 7.0, ">=0", "k_t / k_n when kt is not given"),
    Param("gamma_n", "1/s", 0.0, None, "normal viscous damping per unit effective mass"),
    Param("gamma_t", "1/s", 0.0, None, "tangential viscous damping per unit effective mass"),
)


def linear_row(kn, kt, restitution, mu=0.0, mu_roll=0.0, gamma_n=0.0, gamma_t=0.0):
    """Parameter row of the linear spring–dashpot law (stiffnesses N/m, γ 1/s)."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = MODEL_ID
    row[P_K1] = kn
    row[P_KT] = kt
    row[P_DAMP] = damping_factor(restitution)
    row[P_MU] = mu
    row[P_MU_ROLL] = mu_roll
    row[P_GAMMA_N] = gamma_n
    row[P_GAMMA_T] = gamma_t
    row[P_K2] = kn
    row[P_N] = 1.0
    row[P_CHI] = 1.0
    row[P_FRICTION_LIMIT] = FRICTION_COULOMB
    return row


def _row(c: dict, materials: dict):
    kt = c.get("kt", c["kt_ratio"] * c["kn"])
    return linear_row(c["kn"], kt, c["restitution"], c["mu"], c["mu_roll"], c["gamma_n"], c["gamma_t"])


def _curve_row(v: dict):
    return linear_row(v["kn"], 0.0, 1.0, mu=v["mu"])


LinearConsts = namedtuple("LinearConsts", ["mu", "mu_r", "kn", "kt", "damp", "gamma_n", "gamma_t",
                                           "sqrt_kn", "sqrt_kt"])


@njit(cache=True, inline="always")
def prepare(row):
    """The hoisted constants of a linear row."""
    return LinearConsts(row[P_MU], row[P_MU_ROLL], row[P_K1], row[P_KT], row[P_DAMP], row[P_GAMMA_N],
                        row[P_GAMMA_T], math.sqrt(row[P_K1]), math.sqrt(row[P_KT]))


@njit(cache=True, inline="always")
def normal_dashpot(c, m_eff, sqrt_m):
    """Normal dashpot β = damp·√m*·√k_n + γ_n m* (N s/m)."""
    if c.damp != 0.0:
        return c.damp * (sqrt_m * c.sqrt_kn) + c.gamma_n * m_eff
    return c.gamma_n * m_eff          # == 0 * sqrt(.) + gamma_n m*, bit for bit


@njit(cache=True, inline="always")
def normal(c, delta, vn, m_eff, sqrt_m, r_eff, state):
    """(f_n, friction base |f_n|, k_t, state 0, no branch); δ m, v_n m/s, m* kg."""
    beta = normal_dashpot(c, m_eff, sqrt_m)
    fn = c.kn * delta + beta * vn
    return fn, abs(fn), c.kt, 0.0, NO_BRANCH


@njit(cache=True, inline="always")
def normal_dissipation(c, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    """(dashpot, plastic) energy (J) dissipated over a step in which δ grew by ``ddelta`` = v_n Δt (m):
    β v_n Δδ, no plasticity."""
    return normal_dashpot(c, m_eff, sqrt_m) * vn * ddelta, 0.0


@njit(cache=True, inline="always")
def stored_energy(c, delta, r_eff, state):
    """(elastic energy ½ k_n δ² of the normal spring, J; k_t, N/m)."""
    return 0.5 * c.kn * delta * delta, c.kt


@njit(cache=True, inline="always")
def tangential_damping(c, k_t, m_eff, sqrt_m):
    """β_t = damp·√m*·√k_t + γ_t m* (N s/m)."""
    if c.damp != 0.0:
        return c.damp * (sqrt_m * c.sqrt_kt) + c.gamma_t * m_eff
    return c.gamma_t * m_eff


LAW = ContactLaw(
    name="linear", model_id=MODEL_ID, params=PARAMS, history=(), consts=LinearConsts,
    prepare=prepare, normal=normal, tangential_damping=tangential_damping, row=_row,
    normal_dissipation=normal_dissipation, stored_energy=stored_energy,
    stiffness=lambda row: max(row[P_K1], row[P_KT]),
    curve_keys=({"kn"}, {"mu": 0.0}), curve_row=_curve_row)
