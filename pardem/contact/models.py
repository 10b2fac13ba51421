"""Contact-model parameter tables and the normal/tangential force laws (SPEC §2).

Every contact (particle–particle and particle–wall) goes through one geometry
step (``pardem.contact.forces``) and then through :func:`contact_force` with the
parameter row of its material pair. A row is a float64 vector laid out by the
``P_*`` slot constants below; ``model`` selects the normal law:

* ``LINEAR`` – Cundall–Strack spring–dashpot, SPEC §2.1;
* ``HERTZ``  – Hertz–Mindlin (no slip), SPEC §2.2;
* ``EEPA``   – adhesive elasto-plastic hysteretic model, SPEC §2.3.

Sign conventions (fixed here, tested in tests/test_contact_physics.py):

* overlap ``δ = R_i + R_j − |x_j − x_i| > 0`` in contact, m;
* ``v_n = dδ/dt`` (m/s), positive while the bodies approach, so the damping
  force ``+β v_n`` opposes the motion in both directions;
* normal force positive = repulsive, N.

Units are SI: stiffness N/m (N/m^n for EEPA with exponent n), forces N,
E*/G* Pa, radii m, masses kg.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# --- model ids --------------------------------------------------------------
LINEAR = 0
HERTZ = 1
EEPA = 2
MODEL_NAMES = {"linear": LINEAR, "hertz_mindlin": HERTZ, "eepa": EEPA}

FRICTION_ADHESIVE = 0   # |f_t| <= mu |f_hys + kadh d^chi - f0|  (SPEC §2.3 default)
FRICTION_COULOMB = 1    # |f_t| <= mu |f_n|

# --- parameter-row slots ----------------------------------------------------
P_MODEL = 0        # model id
P_MU = 1           # sliding friction coefficient (-)
P_MU_ROLL = 2      # rolling friction coefficient (-)
P_DAMP = 3         # linear/EEPA: 2|ln e|/sqrt(ln^2 e + pi^2) so beta = P_DAMP*sqrt(m* k)
P_K1 = 4           # linear k_n / EEPA k1 (N/m^n)
P_KT = 5           # tangential stiffness k_t (N/m); Hertz: unused (S_t from G*)
P_K2 = 6           # EEPA unloading stiffness k2 (N/m^n)
P_F0 = 7           # EEPA constant adhesion f0 <= 0 (N)
P_KADH = 8         # EEPA adhesion stiffness kadh (N/m^chi)
P_N = 9            # EEPA loading exponent n
P_CHI = 10         # EEPA adhesive-branch exponent chi
P_FRICTION_LIMIT = 11  # FRICTION_ADHESIVE or FRICTION_COULOMB
P_ESTAR = 12       # Hertz effective Young's modulus E* (Pa)
P_GSTAR = 13       # Hertz effective shear modulus G* (Pa)
P_HERTZ_BETA = 14  # Hertz ln e / sqrt(ln^2 e + pi^2) (<= 0)
P_GAMMA_N = 15     # linear: extra viscous damping per unit m* (1/s), LAMMPS-style
P_GAMMA_T = 16     # linear: tangential viscous damping per unit m* (1/s)
N_PARAMS = 17

BRANCH_VIRGIN = 0
BRANCH_UNLOAD_RELOAD = 1
BRANCH_ADHESIVE = 2


def damping_factor(restitution: float) -> float:
    """Return 2|ln e|/sqrt(ln^2 e + pi^2), so that beta = factor*sqrt(m* k) (SPEC §2.1).

    e = 1 gives 0 (no damping)."""
    if restitution >= 1.0:
        return 0.0
    le = math.log(restitution)
    return 2.0 * abs(le) / math.sqrt(le * le + math.pi * math.pi)


def hertz_beta(restitution: float) -> float:
    """Return beta = ln e / sqrt(ln^2 e + pi^2) (<= 0) of SPEC §2.2."""
    if restitution >= 1.0:
        return 0.0
    le = math.log(restitution)
    return le / math.sqrt(le * le + math.pi * math.pi)


def effective_moduli(E_i, nu_i, E_j, nu_j):
    """Hertz effective moduli (E*, G*) in Pa from Young's moduli and Poisson ratios (SPEC §2.2).

    ``E_j = inf`` means a rigid partner."""
    inv_e = (1 - nu_i**2) / E_i + (0.0 if math.isinf(E_j) else (1 - nu_j**2) / E_j)
    inv_g = 2 * (2 - nu_i) * (1 + nu_i) / E_i + (0.0 if math.isinf(E_j) else 2 * (2 - nu_j) * (1 + nu_j) / E_j)
    return 1.0 / inv_e, 1.0 / inv_g


def shear_to_young(G, nu):
    """Young's modulus E = 2 G (1 + nu) of an isotropic solid (Pa)."""
    return 2.0 * G * (1.0 + nu)


def linear_row(kn, kt, restitution, mu=0.0, mu_roll=0.0, gamma_n=0.0, gamma_t=0.0):
    """Parameter row of the linear spring–dashpot model (SPEC §2.1)."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = LINEAR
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


def hertz_row(E_star, G_star, restitution, mu=0.0, mu_roll=0.0):
    """Parameter row of Hertz–Mindlin (no slip) (SPEC §2.2)."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = HERTZ
    row[P_ESTAR] = E_star
    row[P_GSTAR] = G_star
    row[P_HERTZ_BETA] = hertz_beta(restitution)
    row[P_MU] = mu
    row[P_MU_ROLL] = mu_roll
    row[P_N] = 1.5
    row[P_CHI] = 1.5
    row[P_FRICTION_LIMIT] = FRICTION_COULOMB
    return row


def eepa_row(k1, k2, f0, kadh, n=1.0, chi=None, kt_ratio=2.0 / 7.0, restitution=0.4,
             mu=0.0, mu_roll=0.0, friction_limit="adhesive", kt=None):
    """Parameter row of the EEPA model (SPEC §2.3); k_t = kt_ratio*k1 unless kt is given."""
    row = np.zeros(N_PARAMS)
    row[P_MODEL] = EEPA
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


@njit(cache=True)
def _pow(x, e):
    if e == 1.0:
        return x
    return x ** e


@njit(cache=True)
def eepa_hysteretic_force(overlap, plastic_state, k1, k2, f0, kadh, n, chi):
    """EEPA hysteretic spring force and state update (SPEC §2.3 branch table).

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


@njit(cache=True)
def normal_force(row, overlap, vn, m_eff, r_eff, plastic_state):
    """Normal contact force of one contact for any model (SPEC §2.1–2.3).

    ``overlap`` δ > 0 (m), ``vn`` = dδ/dt (m/s), ``m_eff`` m* (kg), ``r_eff`` R* (m),
    ``plastic_state`` δ_p^n (m^n, EEPA state; ignored otherwise).

    Returns ``(f_n, friction_base, k_tangent, new_plastic_overlap, branch)``:
    the total normal force f_n = f_spring + f_damping (N), the force the
    friction limit multiplies (N), the tangential stiffness for the incremental
    spring (N/m), the new EEPA plastic state δ_p^n (m^n) and the EEPA branch (-1 otherwise).
    Damping never uses the adhesive part of the force (SPEC §2.3). Dashpots are
    β = factor·√m*·√k (the square root of m* shared by the normal and tangential dashpots of a
    contact; the fast loops of ``contact.forces`` hoist √k).
    """
    model = int(row[P_MODEL])
    if model == LINEAR:
        kn = row[P_K1]
        beta = row[P_DAMP] * (math.sqrt(m_eff) * math.sqrt(kn)) + row[P_GAMMA_N] * m_eff
        fn = kn * overlap + beta * vn
        return fn, abs(fn), row[P_KT], 0.0, -1
    elif model == HERTZ:
        e_star = row[P_ESTAR]
        sq = math.sqrt(r_eff * overlap)
        fs = (4.0 / 3.0) * e_star * sq * overlap
        s_n = 2.0 * e_star * sq
        c_n = -2.0 * math.sqrt(5.0 / 6.0) * row[P_HERTZ_BETA] * math.sqrt(s_n * m_eff)
        fn = fs + c_n * vn
        s_t = 8.0 * row[P_GSTAR] * sq
        return fn, abs(fn), s_t, 0.0, -1
    else:
        k1 = row[P_K1]
        n = row[P_N]
        chi = row[P_CHI]
        f0 = row[P_F0]
        kadh = row[P_KADH]
        f_hys, dp, branch = eepa_hysteretic_force(overlap, plastic_state, k1, row[P_K2], f0, kadh, n, chi)
        if n == 1.0:
            k_damp = k1
        else:
            d_floor = overlap if overlap > 1e-3 * r_eff else 1e-3 * r_eff
            k_damp = n * k1 * d_floor ** (n - 1.0)
        beta = row[P_DAMP] * (math.sqrt(m_eff) * math.sqrt(k_damp))
        fn = f_hys + beta * vn
        if int(row[P_FRICTION_LIMIT]) == FRICTION_ADHESIVE:
            base = f_hys - f0
            if kadh != 0.0:
                base += kadh * _pow(overlap, chi)
            base = abs(base)
        else:
            base = abs(fn)
        return fn, base, row[P_KT], dp, branch


@njit(cache=True)
def tangential_damping(row, k_t, m_eff):
    """Tangential dashpot coefficient β_t (N s/m) for stiffness k_t (SPEC §2.1–2.3)."""
    model = int(row[P_MODEL])
    if model == HERTZ:
        return -2.0 * math.sqrt(5.0 / 6.0) * row[P_HERTZ_BETA] * math.sqrt(k_t * m_eff)
    return row[P_DAMP] * (math.sqrt(m_eff) * math.sqrt(k_t)) + row[P_GAMMA_T] * m_eff
