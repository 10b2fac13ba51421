"""Linear-plastic adhesion with load-dependent plasticity (Luding 2008), docs/physics.md §2.10.

Piecewise-linear hysteretic spring of the Walton–Braun kind with Luding's adhesive branch and his
load-dependent unloading stiffness:

* virgin loading k1 δ up to the plastic limit δ* = k2/(k2 − k1)·φ_f·2R*, beyond it the stiff line
  k2 (δ − δ0*) with δ0* = (1 − k1/k2) δ* (elastic from there on);
* unloading and reloading along the line k2(δ_max)·(δ − δ0) through the turning point
  (δ_max, k1 δ_max), whose slope grows with the largest overlap reached,
  k2(δ_max) = k1 + (k2 − k1)·min(δ_max/δ*, 1), so δ0 = (1 − k1/k2(δ_max))·δ_max;
* an adhesive branch −kc δ: unloading below it follows it to δ = 0 (the contact separates with zero
  force); there the unloading line is moved so that it passes through the current point, i.e.
  δ_max is lowered to the root of A δ_max² − A δ δ_max − (k1 + kc) δ = 0, A = (k2 − k1)/δ*.

What this adds to EEPA with n = 1 (whose unloading stiffness is one constant): the contact's
plasticity depends on how hard it was pressed (a lightly loaded contact is nearly plastic, k2(δ_max)
close to k1; a contact pressed to δ* unloads with the full k2), which makes the tensile strength
of a contact, −kc δ_min with δ_min = (k2(δ_max) − k1)/(k2(δ_max) + kc)·δ_max, grow faster than
linearly with its preload up to δ*. The law's history field is the (possibly lowered) largest
overlap δ_max (m). Damping β = damp·√(m* k1) (loading stiffness), tangential spring k_t with dashpot
damp·√(m* k_t); friction limit μ |f_hys + kc δ| (``adhesive``) or μ |f_n| (``coulomb``).
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from pardem.contact.laws.base import (FRICTION_ADHESIVE, FRICTION_COULOMB, N_PARAMS, P_DAMP, P_FRICTION_LIMIT,
                                      P_K1, P_K2, P_KADH, P_KT, P_LAW, P_MODEL, P_MU, P_MU_ROLL, REQUIRED,
                                      ContactLaw, Param, damping_factor)

MODEL_ID = 5

P_PHI_F = P_LAW     # φ_f (-): plastic-limit overlap over 2R*, times k2/(k2 − k1)

BRANCH_VIRGIN = 0
BRANCH_UNLOAD_RELOAD = 1
BRANCH_ADHESIVE = 2

PARAMS = (
    Param("k1", "N/m", REQUIRED, ">0", "virgin-loading stiffness", "stiffness"),
    Param("k2", "N/m", REQUIRED, ">0", "unloading stiffness at and beyond the plastic limit (> k1)", "stiffness"),
    Param("kc", "N/m", 0.0, ">=0", "adhesion stiffness of the tensile branch -kc d", "stiffness"),
    Param("phi_f", "-", 0.05, ">0", "plastic-limit overlap d* = k2/(k2 - k1) phi_f 2R*"),
    Param("kt_ratio", "-", 2.0 / 7.0, ">=0", "k_t / k1 when kt is not given"),
    Param("kt", "N/m", None, ">=0", "tangential stiffness (default kt_ratio·k1)", "stiffness"),
    Param("friction_limit", "-", "adhesive", ("adhesive", "coulomb"),
          "'adhesive': mu |f_hys + kc d|; 'coulomb': mu |f_n|"),
)


def linear_plastic_row(k1, k2, kc=0.0, phi_f=0.05, kt_ratio=2.0 / 7.0, restitution=1.0, mu=0.0, mu_roll=0.0,
                       friction_limit="adhesive", kt=None):
    """Parameter row of the linear-plastic adhesive law (stiffnesses N/m); k_t = kt_ratio·k1 unless kt is given."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = MODEL_ID
    row[P_K1] = k1
    row[P_K2] = k2
    row[P_KADH] = kc
    row[P_PHI_F] = phi_f
    row[P_KT] = kt if kt is not None else kt_ratio * k1
    row[P_DAMP] = damping_factor(restitution)
    row[P_MU] = mu
    row[P_MU_ROLL] = mu_roll
    row[P_FRICTION_LIMIT] = FRICTION_ADHESIVE if friction_limit == "adhesive" else FRICTION_COULOMB
    return row


def _row(c: dict, materials: dict):
    return linear_plastic_row(c["k1"], c["k2"], c["kc"], c["phi_f"], c["kt_ratio"], c["restitution"], c["mu"],
                              c["mu_roll"], c["friction_limit"], c.get("kt"))


def _check(values: dict):
    if not values["k2"] > values["k1"]:
        return f"k2: must be > k1 (k2 = {values['k2']}, k1 = {values['k1']})"
    return None


def _curve_row(v: dict):
    return linear_plastic_row(v["k1"], v["k2"], v["kc"], v["phi_f"], mu=v["mu"], friction_limit=v["friction_limit"])


LinearPlasticConsts = namedtuple("LinearPlasticConsts", ["mu", "mu_r", "k1", "k2", "kc", "limit_coef", "kt", "damp",
                                                         "coulomb", "sqrt_k1", "sqrt_kt"])


@njit(cache=True, inline="always")
def prepare(row):
    """The hoisted constants of a linear-plastic row (limit_coef: δ*/R* = 2 φ_f k2/(k2 − k1))."""
    k1 = row[P_K1]
    k2 = row[P_K2]
    coulomb = 1.0 if int(row[P_FRICTION_LIMIT]) == FRICTION_COULOMB else 0.0
    return LinearPlasticConsts(row[P_MU], row[P_MU_ROLL], k1, k2, row[P_KADH], 2.0 * row[P_PHI_F] * k2 / (k2 - k1),
                               row[P_KT], row[P_DAMP], coulomb, math.sqrt(k1), math.sqrt(row[P_KT]))


@njit(cache=True, inline="always")
def unloading_line(c, delta_max, delta_star):
    """(k2(δ_max) N/m, δ0 m): slope and zero-force overlap of the unloading line after the largest
    overlap δ_max (m), with plastic limit δ* (m)."""
    if delta_max < delta_star:
        k2_max = c.k1 + (c.k2 - c.k1) * (delta_max / delta_star)
        return k2_max, delta_max * (1.0 - c.k1 / k2_max)
    return c.k2, delta_star * (1.0 - c.k1 / c.k2)


@njit(cache=True, inline="always")
def hysteretic_force(c, delta, delta_max, r_eff):
    """(f_hys N, new δ_max m, branch) at overlap δ > 0 (m) after the largest overlap δ_max (m)."""
    delta_star = c.limit_coef * r_eff
    if delta >= delta_max:
        if delta < delta_star:
            return c.k1 * delta, delta, BRANCH_VIRGIN
        return c.k2 * (delta - delta_star * (1.0 - c.k1 / c.k2)), delta, BRANCH_VIRGIN
    k2_max, delta0 = unloading_line(c, delta_max, delta_star)
    f_line = k2_max * (delta - delta0)
    f_adh = -c.kc * delta
    if f_line > f_adh:
        return f_line, delta_max, BRANCH_UNLOAD_RELOAD
    slope = (c.k2 - c.k1) / delta_star                      # A: k2(δ_max) = k1 + A δ_max below δ*
    lowered = 0.5 * (delta + math.sqrt(delta * delta + 4.0 * (c.k1 + c.kc) * delta / slope))
    return f_adh, min(lowered, delta_max), BRANCH_ADHESIVE


@njit(cache=True, inline="always")
def normal(c, delta, vn, m_eff, sqrt_m, r_eff, state):
    """(f_n, friction base, k_t, new δ_max, branch); δ m, v_n m/s, m* kg, R* m, ``state`` the stored δ_max (m)."""
    f_hys, delta_max, branch = hysteretic_force(c, delta, state, r_eff)
    fn = f_hys + c.damp * (sqrt_m * c.sqrt_k1) * vn
    base = abs(fn) if c.coulomb != 0.0 else abs(f_hys + c.kc * delta)
    return fn, base, c.kt, delta_max, branch


@njit(cache=True, inline="always")
def _line_energy_slope(c, delta, delta_max, delta_star):
    """∂U/∂δ_max (J/m) at fixed δ of U = k2(δ_max)(δ − δ0(δ_max))²/2 (0 at and beyond δ*)."""
    if not delta_max < delta_star:
        return 0.0
    slope = (c.k2 - c.k1) / delta_star
    k2_max, delta0 = unloading_line(c, delta_max, delta_star)
    d0_slope = 1.0 - c.k1 / k2_max + c.k1 * delta_max * slope / (k2_max * k2_max)
    stretch = delta - delta0
    return 0.5 * slope * stretch * stretch - k2_max * stretch * d0_slope


@njit(cache=True, inline="always")
def normal_dissipation(c, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    """(dashpot, plastic) energy (J) dissipated over a step in which δ grew by ``ddelta`` = v_n Δt (m)
    and δ_max went from ``state_old`` to ``state_new``: β v_n Δδ and −∂U/∂δ_max·Δδ_max at the
    midpoint of the part of the step below δ* (U of :func:`stored_energy`, which does not depend on
    δ_max beyond δ*; positive on the virgin and the adhesive branch)."""
    damping = c.damp * (sqrt_m * c.sqrt_k1) * vn * ddelta
    change = state_new - state_old
    delta_star = c.limit_coef * r_eff
    if change == 0.0 or (state_old >= delta_star and state_new >= delta_star):
        return damping, 0.0
    s_lo = 0.0            # the part of the step (as a fraction of it) with δ_max below δ*
    s_hi = 1.0
    if state_new > delta_star:
        s_hi = (delta_star - state_old) / change
    elif state_old > delta_star:
        s_lo = (delta_star - state_old) / change
    s_mid = 0.5 * (s_lo + s_hi)
    slope = _line_energy_slope(c, delta - (1.0 - s_mid) * ddelta, state_old + s_mid * change, delta_star)
    return damping, -slope * change * (s_hi - s_lo)


@njit(cache=True, inline="always")
def stored_energy(c, delta, r_eff, state):
    """(energy k2(δ_max)(δ − δ0)²/2 of the unloading line through the current state, J; k_t, N/m):
    what elastic unloading along that line would return; its δ-derivative is the line's force."""
    k2_max, delta0 = unloading_line(c, state, c.limit_coef * r_eff)
    stretch = delta - delta0
    return 0.5 * k2_max * stretch * stretch, c.kt


@njit(cache=True, inline="always")
def tangential_damping(c, k_t, m_eff, sqrt_m):
    """β_t = damp·√m*·√k_t (N s/m)."""
    return c.damp * (sqrt_m * c.sqrt_kt)


def _plastic_overlap(row, state, r_eff):
    """δ0 (m) of the unloading line after the stored δ_max (``pardem curve``'s plastic overlap)."""
    c = prepare(row)
    return unloading_line(c, state, c.limit_coef * r_eff)[1]


LAW = ContactLaw(
    name="linear_plastic", model_id=MODEL_ID, params=PARAMS, history=("max_overlap",), consts=LinearPlasticConsts,
    prepare=prepare, normal=normal, tangential_damping=tangential_damping, row=_row,
    normal_dissipation=normal_dissipation, stored_energy=stored_energy,
    stiffness=lambda row: max(row[P_K1], row[P_K2], row[P_KADH], row[P_KT]), check=_check,
    curve_keys=({"k1", "k2"}, {"kc": 0.0, "phi_f": 0.05, "mu": 0.0, "friction_limit": "adhesive"}),
    curve_row=_curve_row, plastic_overlap=_plastic_overlap)
