"""Edinburgh elasto-plastic adhesion (EEPA), docs/physics.md §2.3.

Hysteretic spring with a virgin-loading branch f0 + k1 δ^n, an unloading/reloading branch
f0 + k2 (δ^n − δ_p^n) and an adhesive branch f0 − kadh δ^χ; the plastic state δ_p^n is the
law's history field. Damping β = damp·√m*·√k with k = k1 (n = 1) or the loading slope
n k1 δ^{n−1} (δ floored at 10⁻³ R*), never on the adhesive part; tangential spring k_t with
dashpot damp·√m*·√k_t; friction limit μ |f_hys + kadh δ^χ − f0| ("adhesive") or μ |f_n|.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from pardem.contact.laws.base import (FRICTION_ADHESIVE, FRICTION_COULOMB, N_PARAMS, P_CHI, P_DAMP, P_F0,
                                      P_FRICTION_LIMIT, P_K1, P_K2, P_KADH, P_KT, P_MODEL, P_MU, P_MU_ROLL, P_N,
                                      REQUIRED, ContactLaw, Param, _pow, damping_factor)

MODEL_ID = 2

BRANCH_VIRGIN = 0
BRANCH_UNLOAD_RELOAD = 1
BRANCH_ADHESIVE = 2

PARAMS = (
    Param("k1", "N/m^n", REQUIRED, ">0", "virgin-loading stiffness", "stiffness"),
    Param("k2", "N/m^n", REQUIRED, ">0", "unloading/reloading stiffness (>= k1)", "stiffness"),
    Param("f0", "N", 0.0, "<=0", "constant adhesion (attractive)", "adhesion"),
    Param("kadh", "N/m^chi", 0.0, ">=0", "adhesion stiffness", "stiffness"),
    Param("n", "-", 1.0, ">0", "loading exponent"),
    Param("chi", "-", None, ">0", "adhesive-branch exponent (default n)"),
    Param("kt_ratio", "-", 2.0 / 7.0, ">=0", "k_t / k1 when kt is not given"),
    Param("kt", "N/m", None, ">=0", "tangential stiffness (default kt_ratio·k1)", "stiffness"),
    Param("friction_limit", "-", "adhesive", ("adhesive", "coulomb"),
          "'adhesive': mu |f_hys + kadh d^chi - f0|; 'coulomb': mu |f_n|"),
)


def eepa_row(k1, k2, f0, kadh, n=1.0, chi=None, kt_ratio=2.0 / 7.0, restitution=0.4,
             mu=0.0, mu_roll=0.0, friction_limit="adhesive", kt=None):
    """Parameter row of the EEPA law; k_t = kt_ratio*k1 unless kt is given."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = MODEL_ID
    row[P_K1] = k1
    row[P_K2] = k2
    row[P_F0] = f0
    row[P_KADH] = kadh
    row[P_N] = n
    row[P_CHI] = n if chi is None else chi
    row[P_KT] = kt if kt is not None else kt_ratio * k1
    row[P_DAMP] = damping_factor(restitution)
    row[P_MU] = mu
    row[P_MU_ROLL] = mu_roll
    row[P_FRICTION_LIMIT] = FRICTION_ADHESIVE if friction_limit == "adhesive" else FRICTION_COULOMB
    return row


def _row(c: dict, materials: dict):
    return eepa_row(c["k1"], c["k2"], c["f0"], c["kadh"], c["n"], c.get("chi"), c["kt_ratio"],
                    c["restitution"], c["mu"], c["mu_roll"], c["friction_limit"], c.get("kt"))


def _check(values: dict):
    if values["k2"] < values["k1"]:
        return f"k2: must be >= k1 (k2 = {values['k2']} < k1 = {values['k1']})"
    return None


def _curve_row(v: dict):
    return eepa_row(v["k1"], v["k2"], v["f0"], v["kadh"], v["n"], v["chi"], mu=v["mu"],
                    friction_limit=v["friction_limit"])


@njit(cache=True)
def eepa_hysteretic_force(overlap, plastic_state, k1, k2, f0, kadh, n, chi):
    """EEPA hysteretic spring force and state update (the branch table).

    Parameters: overlap δ > 0 (m), plastic state δ_p^n (m^n; the stored contact
    state, so the table is evaluated without a power round trip), stiffnesses
    k1, k2 (N/m^n), constant adhesion f0 <= 0 (N), adhesion stiffness kadh
    (N/m^chi), exponents n, chi.

    Returns ``(f_hys, new_plastic_state, branch)``: f_hys in N (positive
    repulsive), the updated δ_p^n, and the branch index (0 virgin loading,
    1 unloading/reloading, 2 adhesive). The plastic overlap is δ_p = state^(1/n).
    """
    dn = _pow(overlap, n)
    dpn = plastic_state
    f_unload = k2 * (dn - dpn)
    adh = 0.0
    if kadh != 0.0:
        adh = kadh * _pow(overlap, chi)
    if f_unload >= k1 * dn:
        dpn = (1.0 - k1 / k2) * dn
        f = f0 + k1 * dn
        branch = BRANCH_VIRGIN
    elif f_unload > -adh:
        f = f0 + f_unload
        branch = BRANCH_UNLOAD_RELOAD
    else:
        f = f0 - adh
        dpn = dn + adh / k2
        branch = BRANCH_ADHESIVE
    return f, dpn, branch


EepaConsts = namedtuple("EepaConsts", ["mu", "mu_r", "k1", "k2", "f0", "kadh", "n", "chi", "kt", "damp",
                                       "coulomb", "sqrt_k1", "sqrt_kt"])


@njit(cache=True, inline="always")
def prepare(row):
    """The hoisted constants of an EEPA row (``coulomb`` 1.0: the plain Coulomb limit)."""
    coulomb = 1.0 if int(row[P_FRICTION_LIMIT]) == FRICTION_COULOMB else 0.0
    return EepaConsts(row[P_MU], row[P_MU_ROLL], row[P_K1], row[P_K2], row[P_F0], row[P_KADH], row[P_N],
                      row[P_CHI], row[P_KT], row[P_DAMP], coulomb, math.sqrt(row[P_K1]), math.sqrt(row[P_KT]))


@njit(cache=True, inline="always")
def normal_dashpot(c, delta, sqrt_m, r_eff):
    """Normal dashpot β = damp·√m*·√k (N s/m), k = k1 (n = 1) or the loading slope n k1 δ^{n−1}
    with δ floored at 10⁻³ R*."""
    if c.n == 1.0:
        sqrt_k_damp = c.sqrt_k1
    else:
        d_floor = delta if delta > 1e-3 * r_eff else 1e-3 * r_eff
        sqrt_k_damp = math.sqrt(c.n * c.k1 * d_floor ** (c.n - 1.0))
    return c.damp * (sqrt_m * sqrt_k_damp)


@njit(cache=True, inline="always")
def normal(c, delta, vn, m_eff, sqrt_m, r_eff, state):
    """(f_n, friction base, k_t, new plastic state δ_p^n, branch); δ m, v_n m/s, m* kg, R* m,
    ``state`` the stored δ_p^n (m^n)."""
    f_hys, plastic_new, branch = eepa_hysteretic_force(delta, state, c.k1, c.k2, c.f0, c.kadh, c.n, c.chi)
    fn = f_hys + normal_dashpot(c, delta, sqrt_m, r_eff) * vn
    if c.coulomb != 0.0:
        base = abs(fn)
    else:
        base = f_hys - c.f0
        if c.kadh != 0.0:
            base += c.kadh * _pow(delta, c.chi)
        base = abs(base)
    return fn, base, c.kt, plastic_new, branch


@njit(cache=True, inline="always")
def _plastic_overlap(c, state):
    """δ_p (m) of the stored state δ_p^n."""
    return state if c.n == 1.0 else state ** (1.0 / c.n)


@njit(cache=True, inline="always")
def normal_dissipation(c, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    """(dashpot, plastic) energy (J) dissipated over a step in which δ grew by ``ddelta`` = v_n Δt (m)
    and the state went from ``state_old`` to ``state_new``: β v_n Δδ and k2 (δ − δ_p) Δ(δ_p^n) at the
    step's midpoint (docs/physics.md §3.1: the spring energy of :func:`stored_energy`
    changes by f_n dδ − k2 (δ − δ_p) d(δ_p^n), so the second term is what plastic flow dissipates;
    exact for n = 1 along a straight step)."""
    damping = normal_dashpot(c, delta, sqrt_m, r_eff) * vn * ddelta
    if state_new == state_old:
        return damping, 0.0
    d_mid = delta - 0.5 * ddelta
    dp_mid = _plastic_overlap(c, 0.5 * (state_old + state_new))
    return damping, c.k2 * (d_mid - dp_mid) * (state_new - state_old)


@njit(cache=True, inline="always")
def stored_energy(c, delta, r_eff, state):
    """(energy of the hysteretic spring at overlap δ (m) and state δ_p^n, J; k_t, N/m):
    f0 δ + k2 ∫_{δ_p}^{δ} (x^n − δ_p^n) dx, whose δ-derivative is the branch force on every branch
    (virgin, unloading/reloading, adhesive; the adhesive stiffness enters through the state)."""
    if c.n == 1.0:
        d = delta - state
        spring = 0.5 * c.k2 * d * d
    else:
        dp = state ** (1.0 / c.n)
        n1 = c.n + 1.0
        spring = c.k2 * ((delta ** n1 - dp ** n1) / n1 - state * (delta - dp))
    return c.f0 * delta + spring, c.kt


@njit(cache=True, inline="always")
def tangential_damping(c, k_t, m_eff, sqrt_m):
    """β_t = damp·√m*·√k_t (N s/m)."""
    return c.damp * (sqrt_m * c.sqrt_kt)


LAW = ContactLaw(
    name="eepa", model_id=MODEL_ID, params=PARAMS, history=("plastic_state",), consts=EepaConsts,
    prepare=prepare, normal=normal, tangential_damping=tangential_damping, row=_row,
    normal_dissipation=normal_dissipation, stored_energy=stored_energy,
    stiffness=lambda row: max(row[P_K1], row[P_K2], row[P_KT]), check=_check,
    curve_keys=({"k1", "k2"}, {"f0": 0.0, "kadh": 0.0, "n": 1.0, "chi": None, "mu": 0.0,
                               "friction_limit": "adhesive"}),
    curve_row=_curve_row)
