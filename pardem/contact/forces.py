"""Contact force loops: particle–particle pairs and particle–wall contacts (SPEC §2).

The generic path of both loops is :func:`resolve_contact`: given the geometry
of one contact (normal, overlap, lever arms from the bodies' centres of mass,
body velocities) and the contact's material-pair parameter row, it evaluates
the normal law, the incremental tangential spring with history (rotated into
the current tangent plane, sliding at the friction limit) and rolling friction
(constant directional torque), and returns the force on body i and the two
torques. The fast paths (:func:`_pair_forces_one_row` for one linear or EEPA
pair row, :func:`wall_forces_listed` for wall contacts) write the same
arithmetic out in the loop, in the same order, and are tested bit for bit
against it (tests/test_pair_fast_path.py, tests/test_wall_fast_path.py).
Forces are accumulated in list order; pair lists are ordered by
global id, so sums do not depend on storage order or rank count.

History row layout (``HIST_*``): tangential spring force on i (N, 3 values)
and the EEPA plastic state δ_p^n (m^n; δ_p itself for n = 1). A scene with no friction and no EEPA
contact passes a history array with zero columns and pays nothing for it.
Contact data is dropped (zeroed) when the contact separates (SPEC §2.3).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from pardem.contact.models import (EEPA, FRICTION_ADHESIVE, FRICTION_COULOMB, HERTZ, LINEAR, P_CHI, P_DAMP,
                                   P_ESTAR, P_F0, P_FRICTION_LIMIT, P_GAMMA_N, P_GAMMA_T, P_GSTAR, P_HERTZ_BETA,
                                   P_K1, P_K2, P_KADH, P_KT, P_MODEL, P_MU, P_MU_ROLL, P_N, _pow,
                                   eepa_hysteretic_force, normal_force, tangential_damping)
from pardem.exact_sum import expansion_add
from pardem.walls.geometry import wall_candidate, wall_overlap

HIST_FT = 0
HIST_PLASTIC = 3
HISTORY_COLUMNS = 4

STAT_MAX_OVERLAP_RATIO = 0
STAT_CONTACTS = 1
STAT_ELASTIC_ENERGY = 2
N_STATS = 3


@njit(cache=True, inline="always")
def tangential_spring(sx, sy, sz, nx, ny, nz, vtx, vty, vtz, k_t, dt, limit):
    """Incremental tangential spring (SPEC §2.3): the stored spring force (N) rotated into the current
    tangent plane (magnitude kept), advanced by −k_t v_t Δt, scaled back to ``limit`` when sliding.

    Returns ``(sx, sy, sz, sliding)``."""
    old2 = sx * sx + sy * sy + sz * sz
    if old2 > 0.0:
        sn = sx * nx + sy * ny + sz * nz
        sx -= sn * nx
        sy -= sn * ny
        sz -= sn * nz
        new2 = sx * sx + sy * sy + sz * sz
        if new2 > 0.0:
            scale = math.sqrt(old2 / new2)      # |old| / |new| with one square root
            sx *= scale
            sy *= scale
            sz *= scale
    sx -= k_t * vtx * dt
    sy -= k_t * vty * dt
    sz -= k_t * vtz * dt
    mag = math.sqrt(sx * sx + sy * sy + sz * sz)
    if mag > limit:
        scale = limit / mag if mag > 0.0 else 0.0
        return sx * scale, sy * scale, sz * scale, True
    return sx, sy, sz, False


@njit(cache=True, inline="always")
def rolling_torques(mu_r, fn_abs, r_i, r_j, inertia_i, inertia_j, wrx, wry, wrz, inv_dt):
    """Rolling friction (SPEC §2.3, constant directional torque): μ_r |f_n| R (N m) on each sphere
    against the relative angular velocity ω_i − ω_j (rad/s), capped at I |ω_rel| / Δt so that it
    never reverses the rotation within one step (``inv_dt`` = 1/Δt, s⁻¹). ``r_j = 0``: a wall,
    no torque on j. One division and one square root per contact (the direction is formed once).

    Returns ``(tix, tiy, tiz, tjx, tjy, tjz)``, the torques on i and on j."""
    wmag = math.sqrt(wrx * wrx + wry * wry + wrz * wrz)
    if not wmag > 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv_w = 1.0 / wmag
    ex = wrx * inv_w
    ey = wry * inv_w
    ez = wrz * inv_w
    rate = wmag * inv_dt
    t_i = min(mu_r * fn_abs * r_i, inertia_i * rate)
    if not r_j > 0.0:
        return -t_i * ex, -t_i * ey, -t_i * ez, 0.0, 0.0, 0.0
    t_j = min(mu_r * fn_abs * r_j, inertia_j * rate)
    return -t_i * ex, -t_i * ey, -t_i * ez, t_j * ex, t_j * ey, t_j * ez


@njit(cache=True)
def resolve_contact(row, delta, nx, ny, nz, vrx, vry, vrz, wrx, wry, wrz, m_eff, r_eff,
                    r_i, r_j, inertia_i, inertia_j, hist, k, use_history, dt):
    """Force of one contact on body i (SPEC §2), updating its history row ``hist[k]``.

    ``(nx, ny, nz)``: unit normal from i to j; ``delta``: overlap (m);
    ``vr``: velocity of i's contact point relative to j's (m/s); ``wr``: relative
    angular velocity ω_i − ω_j (rad/s); ``r_i, r_j``: sphere radii for rolling
    friction (m; r_j = 0 for a wall); ``inertia_*``: scalar moments (kg m²) that
    cap the rolling torque so it never reverses the rotation within one step.

    Returns ``(fx, fy, fz, rtx_i, rty_i, rtz_i, rtx_j, rty_j, rtz_j, fn)``:
    the force on i (N), the rolling torques on i and j (N m), and the normal force.
    """
    vn = vrx * nx + vry * ny + vrz * nz      # d(delta)/dt > 0 approaching
    plastic = 0.0
    if use_history:
        plastic = hist[k, HIST_PLASTIC]
    fn, base, k_t, plastic_new, branch = normal_force(row, delta, vn, m_eff, r_eff, plastic)
    fx = -fn * nx
    fy = -fn * ny
    fz = -fn * nz
    mu = row[P_MU]
    if use_history:
        hist[k, HIST_PLASTIC] = plastic_new
        if mu > 0.0:
            vtx = vrx - vn * nx
            vty = vry - vn * ny
            vtz = vrz - vn * nz
            sx, sy, sz, sliding = tangential_spring(hist[k, 0], hist[k, 1], hist[k, 2], nx, ny, nz,
                                                    vtx, vty, vtz, k_t, dt, mu * base)
            if sliding:
                fx += sx
                fy += sy
                fz += sz
            else:
                beta_t = tangential_damping(row, k_t, m_eff)
                fx += sx - beta_t * vtx
                fy += sy - beta_t * vty
                fz += sz - beta_t * vtz
            hist[k, 0] = sx
            hist[k, 1] = sy
            hist[k, 2] = sz
    rtx_i = 0.0
    rty_i = 0.0
    rtz_i = 0.0
    rtx_j = 0.0
    rty_j = 0.0
    rtz_j = 0.0
    mu_r = row[P_MU_ROLL]
    if mu_r > 0.0:
        rtx_i, rty_i, rtz_i, rtx_j, rty_j, rtz_j = rolling_torques(mu_r, abs(fn), r_i, r_j, inertia_i, inertia_j,
                                                                   wrx, wry, wrz, 1.0 / dt)
    return fx, fy, fz, rtx_i, rty_i, rtz_i, rtx_j, rty_j, rtz_j, fn


@njit(cache=True)
def pair_forces(pair_i, pair_j, pair_shift, n_pairs, box_len, n_owned_elem,
                elem_pos, elem_radius, elem_body, elem_material,
                body_pos, body_vel, body_omega, body_mass, body_inertia,
                mat_row, params, history, dt,
                force, torque, pair_overlap, pair_fn, stats, fast_row=-1, spheres=False):
    """Accumulate particle–particle contact forces and torques on bodies (SPEC §2).

    ``pair_i, pair_j, pair_shift`` (element indices and periodic image, the
    partner position being ``elem_pos[j] + shift*box_len``) come from the
    Verlet list. Writes per-pair overlap (m; 0 when apart) and normal force
    (N), and updates ``stats`` (max δ/R and the number of touching pairs whose
    first element is owned, so that pairs seen by two ranks count once).
    Forces land on ghost rows too; the caller ignores them ("newton off").

    ``fast_row`` >= 0 says that every pair uses that row of ``params`` and
    that it is a linear spring–dashpot or an EEPA row (see
    :func:`single_row_fast_path`): the loop then runs with the parameters hoisted,
    doing exactly the arithmetic of :func:`resolve_contact` (same results,
    bit for bit). ``spheres`` (with ``fast_row``) says that every element,
    ghosts included, is a single-sphere body at its centre with element row
    == body row.
    """
    use_history = history.shape[1] > 0
    if fast_row >= 0:
        row = params[fast_row]
        _pair_forces_one_row(pair_i, pair_j, pair_shift, n_pairs, box_len, n_owned_elem,
                             elem_pos, elem_radius, elem_body, body_pos, body_vel, body_omega, body_mass,
                             body_inertia, int(row[P_MODEL]), row[P_K1], row[P_K2], row[P_F0], row[P_KADH],
                             row[P_N], row[P_CHI], int(row[P_FRICTION_LIMIT]) == FRICTION_COULOMB,
                             row[P_KT], row[P_DAMP], row[P_GAMMA_N], row[P_GAMMA_T], row[P_MU], row[P_MU_ROLL],
                             history, use_history, dt, force, torque, pair_overlap, pair_fn, stats, spheres)
        return
    for k in range(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        dx = elem_pos[j, 0] + pair_shift[k, 0] * box_len[0] - elem_pos[i, 0]
        dy = elem_pos[j, 1] + pair_shift[k, 1] * box_len[1] - elem_pos[i, 1]
        dz = elem_pos[j, 2] + pair_shift[k, 2] * box_len[2] - elem_pos[i, 2]
        r_i = elem_radius[i]
        r_j = elem_radius[j]
        dist2 = dx * dx + dy * dy + dz * dz
        rsum = r_i + r_j
        if dist2 >= rsum * rsum:
            pair_overlap[k] = 0.0
            pair_fn[k] = 0.0
            if use_history:
                for c in range(history.shape[1]):
                    history[k, c] = 0.0
            continue
        dist = math.sqrt(dist2)
        delta = rsum - dist
        inv_dist = 1.0 / dist
        nx = dx * inv_dist
        ny = dy * inv_dist
        nz = dz * inv_dist
        bi = elem_body[i]
        bj = elem_body[j]
        # lever arms from the centres of mass to the contact point
        ci = r_i - 0.5 * delta
        cj = r_j - 0.5 * delta
        aix = elem_pos[i, 0] - body_pos[bi, 0] + ci * nx
        aiy = elem_pos[i, 1] - body_pos[bi, 1] + ci * ny
        aiz = elem_pos[i, 2] - body_pos[bi, 2] + ci * nz
        ajx = elem_pos[j, 0] - body_pos[bj, 0] - cj * nx
        ajy = elem_pos[j, 1] - body_pos[bj, 1] - cj * ny
        ajz = elem_pos[j, 2] - body_pos[bj, 2] - cj * nz
        wix = body_omega[bi, 0]
        wiy = body_omega[bi, 1]
        wiz = body_omega[bi, 2]
        wjx = body_omega[bj, 0]
        wjy = body_omega[bj, 1]
        wjz = body_omega[bj, 2]
        vrx = body_vel[bi, 0] + wiy * aiz - wiz * aiy - body_vel[bj, 0] - (wjy * ajz - wjz * ajy)
        vry = body_vel[bi, 1] + wiz * aix - wix * aiz - body_vel[bj, 1] - (wjz * ajx - wjx * ajz)
        vrz = body_vel[bi, 2] + wix * aiy - wiy * aix - body_vel[bj, 2] - (wjx * ajy - wjy * ajx)
        mi = body_mass[bi]
        mj = body_mass[bj]
        m_eff = mi * mj / (mi + mj)
        r_eff = r_i * r_j / rsum
        row = params[mat_row[elem_material[i], elem_material[j]]]
        fx, fy, fz, rix, riy, riz, rjx, rjy, rjz, fn = resolve_contact(
            row, delta, nx, ny, nz, vrx, vry, vrz, wix - wjx, wiy - wjy, wiz - wjz,
            m_eff, r_eff, r_i, r_j, body_inertia[bi], body_inertia[bj], history, k, use_history, dt)
        force[bi, 0] += fx
        force[bi, 1] += fy
        force[bi, 2] += fz
        force[bj, 0] -= fx
        force[bj, 1] -= fy
        force[bj, 2] -= fz
        torque[bi, 0] += aiy * fz - aiz * fy + rix
        torque[bi, 1] += aiz * fx - aix * fz + riy
        torque[bi, 2] += aix * fy - aiy * fx + riz
        torque[bj, 0] -= ajy * fz - ajz * fy - rjx
        torque[bj, 1] -= ajz * fx - ajx * fz - rjy
        torque[bj, 2] -= ajx * fy - ajy * fx - rjz
        pair_overlap[k] = delta
        pair_fn[k] = fn
        r_min = min(r_i, r_j)
        if delta > stats[STAT_MAX_OVERLAP_RATIO] * r_min:       # (a division only for a new maximum)
            stats[STAT_MAX_OVERLAP_RATIO] = max(stats[STAT_MAX_OVERLAP_RATIO], delta / r_min)
        if i < n_owned_elem:
            stats[STAT_CONTACTS] += 1.0


def single_row_fast_path(rows_used, row_index) -> int:
    """``row_index`` when every row in ``rows_used`` equals the first and it is a linear or an
    EEPA row (the hoisted loop of :func:`pair_forces` applies), else -1."""
    if row_index < 0 or len(rows_used) == 0:
        return -1
    r0 = rows_used[0]
    for r in rows_used:
        if not np.array_equal(r, r0):
            return -1
    if int(r0[P_MODEL]) not in (LINEAR, EEPA):
        return -1
    return int(row_index)


@njit(cache=True)
def _pair_forces_one_row(pair_i, pair_j, pair_shift, n_pairs, box_len, n_owned_elem,
                         elem_pos, elem_radius, elem_body, body_pos, body_vel, body_omega, body_mass, body_inertia,
                         model, k1, k2, f0, kadh, n_exp, chi, coulomb, kt, damp, gamma_n, gamma_t, mu, mu_r,
                         history, use_history, dt, force, torque, pair_overlap, pair_fn, stats, spheres):
    """:func:`pair_forces` for one linear or EEPA parameter row, its slots passed as scalars
    (``coulomb``: the plain Coulomb friction limit): the arithmetic of :func:`resolve_contact`
    and :func:`normal_force` in the same order, without per-pair row views or model lookups."""
    lx = box_len[0]
    ly = box_len[1]
    lz = box_len[2]
    friction = use_history and mu > 0.0
    eepa = model == EEPA
    sqrt_k1 = math.sqrt(k1)
    sqrt_kt = math.sqrt(kt)
    inv_dt = 1.0 / dt
    max_ratio = stats[STAT_MAX_OVERLAP_RATIO]
    n_contacts = stats[STAT_CONTACTS]
    n_cols = history.shape[1]
    for k in range(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        xi = elem_pos[i, 0]
        yi = elem_pos[i, 1]
        zi = elem_pos[i, 2]
        dx = elem_pos[j, 0] + pair_shift[k, 0] * lx - xi
        dy = elem_pos[j, 1] + pair_shift[k, 1] * ly - yi
        dz = elem_pos[j, 2] + pair_shift[k, 2] * lz - zi
        r_i = elem_radius[i]
        r_j = elem_radius[j]
        dist2 = dx * dx + dy * dy + dz * dz
        rsum = r_i + r_j
        if dist2 >= rsum * rsum:
            pair_overlap[k] = 0.0
            pair_fn[k] = 0.0
            for c in range(n_cols):
                history[k, c] = 0.0
            continue
        dist = math.sqrt(dist2)
        delta = rsum - dist
        inv_dist = 1.0 / dist
        nx = dx * inv_dist
        ny = dy * inv_dist
        nz = dz * inv_dist
        ci = r_i - 0.5 * delta
        cj = r_j - 0.5 * delta
        if spheres:
            # element k is body k and sits at its centre: the lever arms are along n only
            # (x_e - x_b = 0 exactly, so these are the general expressions, bit for bit)
            bi = i
            bj = j
            aix = ci * nx
            aiy = ci * ny
            aiz = ci * nz
            ajx = -(cj * nx)
            ajy = -(cj * ny)
            ajz = -(cj * nz)
        else:
            bi = elem_body[i]
            bj = elem_body[j]
            aix = xi - body_pos[bi, 0] + ci * nx
            aiy = yi - body_pos[bi, 1] + ci * ny
            aiz = zi - body_pos[bi, 2] + ci * nz
            ajx = elem_pos[j, 0] - body_pos[bj, 0] - cj * nx
            ajy = elem_pos[j, 1] - body_pos[bj, 1] - cj * ny
            ajz = elem_pos[j, 2] - body_pos[bj, 2] - cj * nz
        wix = body_omega[bi, 0]
        wiy = body_omega[bi, 1]
        wiz = body_omega[bi, 2]
        wjx = body_omega[bj, 0]
        wjy = body_omega[bj, 1]
        wjz = body_omega[bj, 2]
        vrx = body_vel[bi, 0] + wiy * aiz - wiz * aiy - body_vel[bj, 0] - (wjy * ajz - wjz * ajy)
        vry = body_vel[bi, 1] + wiz * aix - wix * aiz - body_vel[bj, 1] - (wjz * ajx - wjx * ajz)
        vrz = body_vel[bi, 2] + wix * aiy - wiy * aix - body_vel[bj, 2] - (wjx * ajy - wjy * ajx)
        mi = body_mass[bi]
        mj = body_mass[bj]
        m_eff = mi * mj / (mi + mj)
        sqrt_m = math.sqrt(m_eff)             # shared by the normal and tangential dashpots
        vn = vrx * nx + vry * ny + vrz * nz
        # normal law (models.normal_force)
        if eepa:
            plastic = history[k, 3] if use_history else 0.0
            f_hys, plastic_new, _branch = eepa_hysteretic_force(delta, plastic, k1, k2, f0, kadh, n_exp, chi)
            if n_exp == 1.0:
                sqrt_k_damp = sqrt_k1
            else:
                r_eff = r_i * r_j / rsum
                d_floor = delta if delta > 1e-3 * r_eff else 1e-3 * r_eff
                sqrt_k_damp = math.sqrt(n_exp * k1 * d_floor ** (n_exp - 1.0))
            fn = f_hys + damp * (sqrt_m * sqrt_k_damp) * vn
            if coulomb:
                base = abs(fn)
            else:
                base = f_hys - f0
                if kadh != 0.0:
                    base += kadh * _pow(delta, chi)
                base = abs(base)
        else:
            plastic_new = 0.0
            if damp != 0.0:
                beta = damp * (sqrt_m * sqrt_k1) + gamma_n * m_eff
            else:
                beta = gamma_n * m_eff          # == 0 * sqrt(.) + gamma_n m*, bit for bit
            fn = k1 * delta + beta * vn
            base = abs(fn)
        fx = -fn * nx
        fy = -fn * ny
        fz = -fn * nz
        if use_history:
            history[k, 3] = plastic_new
            if friction:
                vtx = vrx - vn * nx
                vty = vry - vn * ny
                vtz = vrz - vn * nz
                sx, sy, sz, sliding = tangential_spring(history[k, 0], history[k, 1], history[k, 2], nx, ny, nz,
                                                        vtx, vty, vtz, kt, dt, mu * base)
                if sliding:
                    fx += sx
                    fy += sy
                    fz += sz
                else:
                    if damp != 0.0:
                        beta_t = damp * (sqrt_m * sqrt_kt) + gamma_t * m_eff
                    else:
                        beta_t = gamma_t * m_eff
                    fx += sx - beta_t * vtx
                    fy += sy - beta_t * vty
                    fz += sz - beta_t * vtz
                history[k, 0] = sx
                history[k, 1] = sy
                history[k, 2] = sz
        rix = 0.0
        riy = 0.0
        riz = 0.0
        rjx = 0.0
        rjy = 0.0
        rjz = 0.0
        if mu_r > 0.0:
            rix, riy, riz, rjx, rjy, rjz = rolling_torques(mu_r, abs(fn), r_i, r_j, body_inertia[bi],
                                                           body_inertia[bj], wix - wjx, wiy - wjy, wiz - wjz,
                                                           inv_dt)
        force[bi, 0] += fx
        force[bi, 1] += fy
        force[bi, 2] += fz
        force[bj, 0] -= fx
        force[bj, 1] -= fy
        force[bj, 2] -= fz
        torque[bi, 0] += aiy * fz - aiz * fy + rix
        torque[bi, 1] += aiz * fx - aix * fz + riy
        torque[bi, 2] += aix * fy - aiy * fx + riz
        torque[bj, 0] -= ajy * fz - ajz * fy - rjx
        torque[bj, 1] -= ajz * fx - ajx * fz - rjy
        torque[bj, 2] -= ajx * fy - ajy * fx - rjz
        pair_overlap[k] = delta
        pair_fn[k] = fn
        r_min = min(r_i, r_j)
        if delta > max_ratio * r_min:           # (a division only for a new maximum)
            max_ratio = max(max_ratio, delta / r_min)
        if i < n_owned_elem:
            n_contacts += 1.0
    stats[STAT_MAX_OVERLAP_RATIO] = max_ratio
    stats[STAT_CONTACTS] = n_contacts


@njit(cache=True, inline="always")
def _wall_contact(i, w, elem_pos, elem_radius, elem_body, elem_material,
                  body_pos, body_vel, body_omega, body_mass, body_inertia,
                  wall_type, wall_geom, wall_shift, wall_vel, wall_material,
                  mat_row, params, wall_history, use_history, dt,
                  force, torque, wall_partials, wall_count, wall_contacts, stats, totals):
    """One element–wall contact of :func:`wall_forces` (element row i, wall w); ``totals``: add
    the force on the wall to its exact expansion."""
    b = elem_body[i]
    r_i = elem_radius[i]
    delta, nx, ny, nz = wall_overlap(wall_type[w], wall_geom[w], wall_shift[w, 0], wall_shift[w, 1],
                                     wall_shift[w, 2], elem_pos[i, 0], elem_pos[i, 1], elem_pos[i, 2], r_i)
    if delta <= 0.0:
        if use_history:
            for c in range(wall_history.shape[2]):
                wall_history[i, w, c] = 0.0
        return
    ci = r_i - 0.5 * delta
    ax = elem_pos[i, 0] - body_pos[b, 0] + ci * nx
    ay = elem_pos[i, 1] - body_pos[b, 1] + ci * ny
    az = elem_pos[i, 2] - body_pos[b, 2] + ci * nz
    wx = body_omega[b, 0]
    wy = body_omega[b, 1]
    wz = body_omega[b, 2]
    vrx = body_vel[b, 0] + wy * az - wz * ay - wall_vel[w, 0]
    vry = body_vel[b, 1] + wz * ax - wx * az - wall_vel[w, 1]
    vrz = body_vel[b, 2] + wx * ay - wy * ax - wall_vel[w, 2]
    row = params[mat_row[elem_material[i], wall_material[w]]]
    fx, fy, fz, rix, riy, riz, _a, _b, _c, fn = resolve_contact(
        row, delta, nx, ny, nz, vrx, vry, vrz, wx, wy, wz, body_mass[b], r_i,
        r_i, 0.0, body_inertia[b], 0.0, wall_history[i], w, use_history, dt)
    force[b, 0] += fx
    force[b, 1] += fy
    force[b, 2] += fz
    torque[b, 0] += ay * fz - az * fy + rix
    torque[b, 1] += az * fx - ax * fz + riy
    torque[b, 2] += ax * fy - ay * fx + riz
    if totals:
        wall_count[3 * w] = expansion_add(wall_partials[3 * w], wall_count[3 * w], -fx)
        wall_count[3 * w + 1] = expansion_add(wall_partials[3 * w + 1], wall_count[3 * w + 1], -fy)
        wall_count[3 * w + 2] = expansion_add(wall_partials[3 * w + 2], wall_count[3 * w + 2], -fz)
    wall_contacts[w] += 1
    ratio = delta / r_i
    if ratio > stats[STAT_MAX_OVERLAP_RATIO]:
        stats[STAT_MAX_OVERLAP_RATIO] = ratio


@njit(cache=True)
def wall_forces(n_owned_elem, elem_pos, elem_radius, elem_body, elem_material,
                body_pos, body_vel, body_omega, body_mass, body_inertia,
                wall_type, wall_geom, wall_shift, wall_vel, wall_active, wall_material,
                mat_row, params, wall_history, dt,
                force, torque, wall_partials, wall_count, wall_contacts, stats):
    """Accumulate particle–wall contact forces of the owned elements (SPEC §2, R* = R_i, m* = m_i).

    ``wall_history`` has shape (n_owned_elem, n_walls, HISTORY_COLUMNS) or
    zero columns when no wall contact needs history. The force the particles
    exert on wall w, component c, is accumulated exactly into the expansion
    ``wall_partials[3 w + c, :wall_count[3 w + c]]`` (pardem.exact_sum), so the
    total does not depend on the order of the terms or the number of ranks;
    ``wall_contacts[w]`` counts the touching spheres. Every element is tested
    against every wall, through :func:`resolve_contact`: the test oracle of
    :func:`wall_forces_listed`, which visits only the candidates of a wall list
    (:func:`build_wall_list`) and gives the same results bit for bit.
    """
    n_wall = wall_type.shape[0]
    use_history = wall_history.shape[2] > 0
    for i in range(n_owned_elem):
        for w in range(n_wall):
            if not wall_active[w]:
                continue
            _wall_contact(i, w, elem_pos, elem_radius, elem_body, elem_material,
                          body_pos, body_vel, body_omega, body_mass, body_inertia,
                          wall_type, wall_geom, wall_shift, wall_vel, wall_material,
                          mat_row, params, wall_history, use_history, dt,
                          force, torque, wall_partials, wall_count, wall_contacts, stats, True)


@njit(cache=True)
def build_wall_list(n_owned_elem, elem_pos, elem_radius, wall_type, wall_geom, wall_shift, margin,
                    list_elem, list_wall, wall_history):
    """Element–wall candidates: every (element, wall) that may touch while no element and no
    wall has moved more than ``margin`` (m, combined) since this build.

    Writes up to ``list_elem.shape[0]`` entries in (element, wall) order and returns the
    number of candidates (re-call with larger buffers when it exceeds the capacity). The
    history of non-candidates is zeroed (they are apart, as :func:`wall_forces` would find).
    """
    n_wall = wall_type.shape[0]
    cap = list_elem.shape[0]
    use_history = wall_history.shape[2] > 0
    n = 0
    for i in range(n_owned_elem):
        for w in range(n_wall):
            if wall_candidate(wall_type[w], wall_geom[w], wall_shift[w, 0], wall_shift[w, 1], wall_shift[w, 2],
                              elem_pos[i, 0], elem_pos[i, 1], elem_pos[i, 2], elem_radius[i], margin):
                if n < cap:
                    list_elem[n] = i
                    list_wall[n] = w
                n += 1
            elif use_history:
                for c in range(wall_history.shape[2]):
                    wall_history[i, w, c] = 0.0
    return n


@njit(cache=True)
def wall_forces_listed(list_elem, list_wall, n_list, elem_pos, elem_radius, elem_body, elem_material,
                       body_pos, body_vel, body_omega, body_mass, body_inertia,
                       wall_type, wall_geom, wall_shift, wall_vel, wall_active, wall_material,
                       mat_row, params, wall_history, dt,
                       force, torque, wall_partials, wall_count, wall_contacts, stats, totals=True):
    """:func:`wall_forces` over the first ``n_list`` candidates of :func:`build_wall_list`, with the
    same results bit for bit; ``totals=False`` skips the exact wall-force expansions (forces on
    bodies are unchanged).

    The loop body is flat: the geometry (:func:`wall_overlap`, inlined) and the arithmetic of
    :func:`resolve_contact` and :func:`normal_force` for a wall partner (R* = R_i, m* = m_i, no
    rolling torque on the wall), in the same order, read straight from ``params`` and the 3-D
    ``wall_history`` (no per-contact row or history views, no calls). The generic path
    (:func:`wall_forces` through :func:`_wall_contact` and :func:`resolve_contact`) is the test
    oracle (tests/test_wall_fast_path.py). Candidates are visited in list order (element, wall),
    so each body receives its wall contributions in the order of :func:`wall_forces`."""
    n_cols = wall_history.shape[2]
    use_history = n_cols > 0
    max_ratio = stats[STAT_MAX_OVERLAP_RATIO]
    inv_dt = 1.0 / dt
    for q in range(n_list):
        w = list_wall[q]
        if not wall_active[w]:
            continue
        i = list_elem[q]
        r_i = elem_radius[i]
        xi = elem_pos[i, 0]
        yi = elem_pos[i, 1]
        zi = elem_pos[i, 2]
        delta, nx, ny, nz = wall_overlap(wall_type[w], wall_geom[w], wall_shift[w, 0], wall_shift[w, 1],
                                         wall_shift[w, 2], xi, yi, zi, r_i)
        if delta <= 0.0:
            for c in range(n_cols):
                wall_history[i, w, c] = 0.0
            continue
        b = elem_body[i]
        ci = r_i - 0.5 * delta
        ax = xi - body_pos[b, 0] + ci * nx
        ay = yi - body_pos[b, 1] + ci * ny
        az = zi - body_pos[b, 2] + ci * nz
        wx = body_omega[b, 0]
        wy = body_omega[b, 1]
        wz = body_omega[b, 2]
        vrx = body_vel[b, 0] + wy * az - wz * ay - wall_vel[w, 0]
        vry = body_vel[b, 1] + wz * ax - wx * az - wall_vel[w, 1]
        vrz = body_vel[b, 2] + wx * ay - wy * ax - wall_vel[w, 2]
        r = mat_row[elem_material[i], wall_material[w]]
        m_eff = body_mass[b]
        vn = vrx * nx + vry * ny + vrz * nz
        # normal law (models.normal_force with R* = R_i, m* = m_i)
        model = int(params[r, P_MODEL])
        plastic_new = 0.0
        if model == LINEAR:
            kn = params[r, P_K1]
            beta = params[r, P_DAMP] * (math.sqrt(m_eff) * math.sqrt(kn)) + params[r, P_GAMMA_N] * m_eff
            fn = kn * delta + beta * vn
            base = abs(fn)
            k_t = params[r, P_KT]
        elif model == HERTZ:
            e_star = params[r, P_ESTAR]
            sq = math.sqrt(r_i * delta)
            fs = (4.0 / 3.0) * e_star * sq * delta
            s_n = 2.0 * e_star * sq
            c_n = -2.0 * math.sqrt(5.0 / 6.0) * params[r, P_HERTZ_BETA] * math.sqrt(s_n * m_eff)
            fn = fs + c_n * vn
            base = abs(fn)
            k_t = 8.0 * params[r, P_GSTAR] * sq
        else:
            k1 = params[r, P_K1]
            n_exp = params[r, P_N]
            chi = params[r, P_CHI]
            f0 = params[r, P_F0]
            kadh = params[r, P_KADH]
            plastic = wall_history[i, w, HIST_PLASTIC] if use_history else 0.0
            f_hys, plastic_new, _br = eepa_hysteretic_force(delta, plastic, k1, params[r, P_K2], f0, kadh, n_exp, chi)
            if n_exp == 1.0:
                k_damp = k1
            else:
                d_floor = delta if delta > 1e-3 * r_i else 1e-3 * r_i
                k_damp = n_exp * k1 * d_floor ** (n_exp - 1.0)
            beta = params[r, P_DAMP] * (math.sqrt(m_eff) * math.sqrt(k_damp))
            fn = f_hys + beta * vn
            if int(params[r, P_FRICTION_LIMIT]) == FRICTION_ADHESIVE:
                base = f_hys - f0
                if kadh != 0.0:
                    base += kadh * _pow(delta, chi)
                base = abs(base)
            else:
                base = abs(fn)
            k_t = params[r, P_KT]
        fx = -fn * nx
        fy = -fn * ny
        fz = -fn * nz
        # tangential spring and rolling friction (resolve_contact; the wall takes no rolling torque)
        mu = params[r, P_MU]
        if use_history:
            wall_history[i, w, HIST_PLASTIC] = plastic_new
            if mu > 0.0:
                vtx = vrx - vn * nx
                vty = vry - vn * ny
                vtz = vrz - vn * nz
                sx, sy, sz, sliding = tangential_spring(wall_history[i, w, 0], wall_history[i, w, 1],
                                                        wall_history[i, w, 2], nx, ny, nz, vtx, vty, vtz,
                                                        k_t, dt, mu * base)
                if sliding:
                    fx += sx
                    fy += sy
                    fz += sz
                else:
                    if model == HERTZ:            # models.tangential_damping
                        beta_t = -2.0 * math.sqrt(5.0 / 6.0) * params[r, P_HERTZ_BETA] * math.sqrt(k_t * m_eff)
                    else:
                        beta_t = params[r, P_DAMP] * (math.sqrt(m_eff) * math.sqrt(k_t)) + params[r, P_GAMMA_T] * m_eff
                    fx += sx - beta_t * vtx
                    fy += sy - beta_t * vty
                    fz += sz - beta_t * vtz
                wall_history[i, w, 0] = sx
                wall_history[i, w, 1] = sy
                wall_history[i, w, 2] = sz
        rix = 0.0
        riy = 0.0
        riz = 0.0
        mu_r = params[r, P_MU_ROLL]
        if mu_r > 0.0:
            rix, riy, riz, _tjx, _tjy, _tjz = rolling_torques(mu_r, abs(fn), r_i, 0.0, body_inertia[b], 0.0,
                                                              wx, wy, wz, inv_dt)
        force[b, 0] += fx
        force[b, 1] += fy
        force[b, 2] += fz
        torque[b, 0] += ay * fz - az * fy + rix
        torque[b, 1] += az * fx - ax * fz + riy
        torque[b, 2] += ax * fy - ay * fx + riz
        if totals:
            wall_count[3 * w] = expansion_add(wall_partials[3 * w], wall_count[3 * w], -fx)
            wall_count[3 * w + 1] = expansion_add(wall_partials[3 * w + 1], wall_count[3 * w + 1], -fy)
            wall_count[3 * w + 2] = expansion_add(wall_partials[3 * w + 2], wall_count[3 * w + 2], -fz)
        wall_contacts[w] += 1
        ratio = delta / r_i
        if ratio > max_ratio:
            max_ratio = ratio
    stats[STAT_MAX_OVERLAP_RATIO] = max_ratio


@njit(cache=True)
def start_body_forces(force, torque, body_mass, gx, gy, gz, n_owned):
    """Start a force evaluation in one pass: force = m g (N) on the first ``n_owned`` bodies, 0 on the
    rest (ghosts), torque = 0 (N m) everywhere. (Written as 0 + m g: the bits of zeroing, then adding.)"""
    for b in range(force.shape[0]):
        if b < n_owned:
            m = body_mass[b]
            force[b, 0] = 0.0 + m * gx
            force[b, 1] = 0.0 + m * gy
            force[b, 2] = 0.0 + m * gz
        else:
            force[b, 0] = 0.0
            force[b, 1] = 0.0
            force[b, 2] = 0.0
        torque[b, 0] = 0.0
        torque[b, 1] = 0.0
        torque[b, 2] = 0.0


def empty_history(n_rows: int, needed: bool) -> np.ndarray:
    """History array for n_rows contacts; zero columns when the scene needs no history."""
    return np.zeros((n_rows, HISTORY_COLUMNS if needed else 0))
