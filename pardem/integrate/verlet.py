"""Velocity-Verlet integration of rigid bodies (docs/physics.md §3).

Translation: kick–drift–kick velocity Verlet. Rotation: the world-frame
angular momentum L is the integrated variable. Spheres (isotropic inertia)
rotate by ω = L/I with an exact quaternion update. Clumps with two equal
principal moments (paired spheres: axisymmetric) rotate by the exact solution of
the torque-free symmetric top over each drift (a world rotation about L composed
with a body rotation about the symmetry axis, :func:`_symmetric_top`). Other
clumps use the symplectic splitting of Dullweber, Leimkuhler & McLachlan (1997):
in the body frame the free-rotation flow is split into exact rotations about the
principal axes x(h/2) y(h/2) z(h) y(h/2) x(h/2). Each sub-rotation turns the body
and counter-rotates the body-frame momentum. Either way the world-frame L of a
free body is conserved to round-off and the update is time-reversible.

Quaternions are (w, x, y, z), unit, rotating body frame → world frame.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def kick(vel, angmom, force, torque, inv_mass, half_dt, n):
    """v += (h/m) F, L += h τ for the first n bodies (h = Δt/2, SI units)."""
    for b in range(n):
        s = half_dt * inv_mass[b]
        vel[b, 0] += s * force[b, 0]
        vel[b, 1] += s * force[b, 1]
        vel[b, 2] += s * force[b, 2]
        angmom[b, 0] += half_dt * torque[b, 0]
        angmom[b, 1] += half_dt * torque[b, 1]
        angmom[b, 2] += half_dt * torque[b, 2]


@njit(cache=True, inline="always")
def _rotate_body_axis(w0, x0, y0, z0, l0, l1, l2, axis, theta):
    """Rotate the body by angle theta about its principal axis `axis`.

    Takes and returns the quaternion (w, x, y, z) and the body-frame angular momentum
    (l0, l1, l2) as scalars: q <- q (cos θ/2, sin θ/2 e_axis), and the body-frame momentum
    turns by −θ about the same axis."""
    a2 = 0.25 * theta * theta
    if a2 < 1e-4:
        # |θ/2| < 0.01 (the usual case: θ = ω Δt): Taylor series of cos and sin to the x^8 /
        # x^9 term (truncation < 3e-22 relative, below round-off), no trigonometric calls
        s = (0.5 * theta) * (1.0 - a2 * (1.0 / 6.0 - a2 * (1.0 / 120.0 - a2 * (1.0 / 5040.0))))
        c = 1.0 - a2 * (0.5 - a2 * (1.0 / 24.0 - a2 * (1.0 / 720.0 - a2 * (1.0 / 40320.0))))
        ct = (c - s) * (c + s)          # cos θ = cos²(θ/2) − sin²(θ/2)
        st = 2.0 * s * c                # sin θ = 2 sin(θ/2) cos(θ/2)
    else:
        c = math.cos(0.5 * theta)
        s = math.sin(0.5 * theta)
        ct = math.cos(theta)
        st = math.sin(theta)
    if axis == 0:
        return (w0 * c - x0 * s, x0 * c + w0 * s, y0 * c + z0 * s, z0 * c - y0 * s,
                l0, ct * l1 + st * l2, -st * l1 + ct * l2)
    elif axis == 1:
        return (w0 * c - y0 * s, x0 * c - z0 * s, y0 * c + w0 * s, z0 * c + x0 * s,
                -st * l2 + ct * l0, l1, ct * l2 + st * l0)
    return (w0 * c - z0 * s, x0 * c + y0 * s, y0 * c - x0 * s, z0 * c + w0 * s,
            ct * l0 + st * l1, -st * l0 + ct * l1, l2)


@njit(cache=True, inline="always")
def _world_to_body(w, x, y, z, vx, vy, vz):
    """R(q)^T v for the quaternion (w, x, y, z), on scalars."""
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (r00 * vx + r10 * vy + r20 * vz,
            r01 * vx + r11 * vy + r21 * vz,
            r02 * vx + r12 * vy + r22 * vz)


@njit(cache=True, inline="always")
def _body_to_world(w, x, y, z, vx, vy, vz):
    """R(q) v for the quaternion (w, x, y, z), on scalars."""
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


@njit(cache=True)
def world_to_body(q, vx, vy, vz):
    """Components in the body frame of a world vector, R(q)^T v."""
    return _world_to_body(q[0], q[1], q[2], q[3], vx, vy, vz)


@njit(cache=True)
def body_to_world(q, vx, vy, vz):
    """World components of a body-frame vector, R(q) v."""
    return _body_to_world(q[0], q[1], q[2], q[3], vx, vy, vz)


@njit(cache=True, inline="always")
def _half_angle(wm2, dt):
    """``(cos(|ω|Δt/2), sin(|ω|Δt/2)/|ω|)`` for |ω|² = ``wm2`` > 0 (rad²/s²) and Δt = ``dt`` (s).

    Small angles (|ω|Δt/2 < 0.01, the usual case) use the Taylor series of cos x and sin x / x to
    the x^8 term (truncation error < 3e-22 relative, below round-off) and need no square root."""
    x2 = (0.25 * dt * dt) * wm2
    if x2 < 1e-4:
        s = (0.5 * dt) * (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 * (1.0 / 5040.0))))
        c = 1.0 - x2 * (0.5 - x2 * (1.0 / 24.0 - x2 * (1.0 / 720.0 - x2 * (1.0 / 40320.0))))
    else:
        wm = math.sqrt(wm2)
        s = math.sin(0.5 * wm * dt) / wm
        c = math.cos(0.5 * wm * dt)
    return c, s


@njit(cache=True, inline="always")
def _world_rotate_normalised(w0, x0, y0, z0, c, s, wx, wy, wz):
    """dq q for dq = (c, s ω), renormalised; the renormalisation of a quaternion whose norm is 1
    to round-off is one Newton step, (3 - |q|²)/2."""
    dw, dx, dy, dz = c, s * wx, s * wy, s * wz
    q0 = dw * w0 - dx * x0 - dy * y0 - dz * z0
    q1 = dw * x0 + dx * w0 + dy * z0 - dz * y0
    q2 = dw * y0 - dx * z0 + dy * w0 + dz * x0
    q3 = dw * z0 + dx * y0 - dy * x0 + dz * w0
    n2 = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
    if abs(n2 - 1.0) < 1e-6:
        inv = 1.5 - 0.5 * n2          # 1/sqrt(n2) to O((n2 - 1)^2)
    else:
        inv = 1.0 / math.sqrt(n2)
    return q0 * inv, q1 * inv, q2 * inv, q3 * inv


@njit(cache=True)
def _rotate_sphere(quat, b, wx, wy, wz, dt):
    """q_b <- dq(ω Δt) q_b, renormalised: exact rotation of a sphere by ω about a world axis.

    dq = (cos(|ω|Δt/2), sin(|ω|Δt/2) ω/|ω|) (:func:`_half_angle`, :func:`_world_rotate_normalised`)."""
    wm2 = wx * wx + wy * wy + wz * wz
    if wm2 == 0.0:
        return
    c, s = _half_angle(wm2, dt)
    q0, q1, q2, q3 = _world_rotate_normalised(quat[b, 0], quat[b, 1], quat[b, 2], quat[b, 3], c, s, wx, wy, wz)
    quat[b, 0] = q0
    quat[b, 1] = q1
    quat[b, 2] = q2
    quat[b, 3] = q3


@njit(cache=True, inline="always")
def _symmetric_top(w, x, y, z, l0, l1, l2, axis, i_axis, i_perp, dt):
    """Exact torque-free rotation over dt of a body with two equal principal moments (docs/physics.md §3).

    ``axis``: the body axis of the distinct moment ``i_axis`` (kg m²); ``i_perp``: the moment
    about the other two (kg m²); ``l0, l1, l2``: world angular momentum L (kg m²/s, constant).
    The solution of the symmetric top is q(t) = p_L(t) q(0) p_a(t): a world rotation about L by
    |L| t / I_⊥ (the sphere rotation with ω = L / I_⊥) and a body rotation about the symmetry axis
    by (1/I_a − 1/I_⊥) L_a t, L_a the (constant) body component of L along that axis. Returns the
    new unit quaternion."""
    inv_p = 1.0 / i_perp
    wx = l0 * inv_p
    wy = l1 * inv_p
    wz = l2 * inv_p
    wm2 = wx * wx + wy * wy + wz * wz
    if wm2 == 0.0:
        return w, x, y, z
    bx, by, bz = _world_to_body(w, x, y, z, l0, l1, l2)
    la = bx if axis == 0 else (by if axis == 1 else bz)
    w, x, y, z, _a, _b, _c = _rotate_body_axis(w, x, y, z, 0.0, 0.0, 0.0, axis, (1.0 / i_axis - inv_p) * la * dt)
    c, s = _half_angle(wm2, dt)
    return _world_rotate_normalised(w, x, y, z, c, s, wx, wy, wz)


@njit(cache=True, inline="always")
def _free_rotation(w, x, y, z, l0, l1, l2, i0, i1, i2, dt):
    """DLM splitting x(h/2) y(h/2) z(h) y(h/2) x(h/2) of a clump's free rotation over dt.

    ``(w, x, y, z)``: orientation; ``l0, l1, l2``: world-frame angular momentum (kg m²/s,
    constant during free rotation); ``i0, i1, i2``: principal moments (kg m²). Returns the new
    unit quaternion."""
    bx, by, bz = _world_to_body(w, x, y, z, l0, l1, l2)
    h = 0.5 * dt
    w, x, y, z, bx, by, bz = _rotate_body_axis(w, x, y, z, bx, by, bz, 0, h * bx / i0)
    w, x, y, z, bx, by, bz = _rotate_body_axis(w, x, y, z, bx, by, bz, 1, h * by / i1)
    w, x, y, z, bx, by, bz = _rotate_body_axis(w, x, y, z, bx, by, bz, 2, dt * bz / i2)
    w, x, y, z, bx, by, bz = _rotate_body_axis(w, x, y, z, bx, by, bz, 1, h * by / i1)
    w, x, y, z, bx, by, bz = _rotate_body_axis(w, x, y, z, bx, by, bz, 0, h * bx / i0)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    return w / norm, x / norm, y / norm, z / norm


@njit(cache=True, inline="always")
def _rotate_clump(quat, b, l0, l1, l2, i0, i1, i2, dt):
    """Advance body b's orientation ``quat[b]`` by its free rotation over dt: exact
    (:func:`_symmetric_top`) when two principal moments are equal (paired spheres), else the
    DLM splitting :func:`_free_rotation`."""
    if i1 == i2:
        w, x, y, z = _symmetric_top(quat[b, 0], quat[b, 1], quat[b, 2], quat[b, 3], l0, l1, l2, 0, i0, i1, dt)
    elif i0 == i1:
        w, x, y, z = _symmetric_top(quat[b, 0], quat[b, 1], quat[b, 2], quat[b, 3], l0, l1, l2, 2, i2, i0, dt)
    elif i0 == i2:
        w, x, y, z = _symmetric_top(quat[b, 0], quat[b, 1], quat[b, 2], quat[b, 3], l0, l1, l2, 1, i1, i0, dt)
    else:
        w, x, y, z = _free_rotation(quat[b, 0], quat[b, 1], quat[b, 2], quat[b, 3], l0, l1, l2, i0, i1, i2, dt)
    quat[b, 0] = w
    quat[b, 1] = x
    quat[b, 2] = y
    quat[b, 3] = z
    return w, x, y, z


@njit(cache=True)
def drift(pos, vel, quat, angmom, inertia, isotropic, dt, n, lb):
    """x += Δt v; orientation advanced by Δt with L fixed (free rotation), first n bodies.

    ``inertia`` (N,3): principal moments (kg m²); ``isotropic`` (N,) bool marks
    spheres; ``lb`` (length 3) is unused, kept for the call signature.
    """
    for b in range(n):
        pos[b, 0] += dt * vel[b, 0]
        pos[b, 1] += dt * vel[b, 1]
        pos[b, 2] += dt * vel[b, 2]
        if isotropic[b]:
            inv_i = 1.0 / inertia[b, 0]
            _rotate_sphere(quat, b, angmom[b, 0] * inv_i, angmom[b, 1] * inv_i, angmom[b, 2] * inv_i, dt)
        else:
            _rotate_clump(quat, b, angmom[b, 0], angmom[b, 1], angmom[b, 2],
                          inertia[b, 0], inertia[b, 1], inertia[b, 2], dt)


@njit(cache=True)
def kick_drift(vel, angmom, force, torque, inv_mass, pos, quat, inertia, isotropic, omega, half_dt, dt, n, lb):
    """:func:`kick` by half_dt, then :func:`drift` by dt, then :func:`angular_velocity`, in one
    sweep over the first n bodies (each body's arithmetic is that of the three kernels)."""
    for b in range(n):
        s = half_dt * inv_mass[b]
        vel[b, 0] += s * force[b, 0]
        vel[b, 1] += s * force[b, 1]
        vel[b, 2] += s * force[b, 2]
        l0 = angmom[b, 0] + half_dt * torque[b, 0]
        l1 = angmom[b, 1] + half_dt * torque[b, 1]
        l2 = angmom[b, 2] + half_dt * torque[b, 2]
        angmom[b, 0] = l0
        angmom[b, 1] = l1
        angmom[b, 2] = l2
        pos[b, 0] += dt * vel[b, 0]
        pos[b, 1] += dt * vel[b, 1]
        pos[b, 2] += dt * vel[b, 2]
        if isotropic[b]:
            inv_i = 1.0 / inertia[b, 0]
            wx = l0 * inv_i
            wy = l1 * inv_i
            wz = l2 * inv_i
            _rotate_sphere(quat, b, wx, wy, wz, dt)
            omega[b, 0] = wx
            omega[b, 1] = wy
            omega[b, 2] = wz
        else:
            i0 = inertia[b, 0]
            i1 = inertia[b, 1]
            i2 = inertia[b, 2]
            w, x, y, z = _rotate_clump(quat, b, l0, l1, l2, i0, i1, i2, dt)
            lx, ly, lz = _world_to_body(w, x, y, z, l0, l1, l2)
            ox, oy, oz = _body_to_world(w, x, y, z, lx / i0, ly / i1, lz / i2)
            omega[b, 0] = ox
            omega[b, 1] = oy
            omega[b, 2] = oz


@njit(cache=True)
def angular_velocity(quat, angmom, inertia, isotropic, omega, n):
    """ω = R I⁻¹ Rᵀ L in the world frame (rad/s) for the first n bodies."""
    for b in range(n):
        if isotropic[b]:
            inv_i = 1.0 / inertia[b, 0]
            omega[b, 0] = angmom[b, 0] * inv_i
            omega[b, 1] = angmom[b, 1] * inv_i
            omega[b, 2] = angmom[b, 2] * inv_i
        else:
            q = quat[b]
            lx, ly, lz = world_to_body(q, angmom[b, 0], angmom[b, 1], angmom[b, 2])
            ox, oy, oz = body_to_world(q, lx / inertia[b, 0], ly / inertia[b, 1], lz / inertia[b, 2])
            omega[b, 0] = ox
            omega[b, 1] = oy
            omega[b, 2] = oz


@njit(cache=True)
def place_elements(body_pos, quat, elem_body, elem_offset, elem_pos):
    """World centres of member spheres: x_b + R(q_b) offset (m)."""
    for e in range(elem_body.shape[0]):
        b = elem_body[e]
        ox = elem_offset[e, 0]
        oy = elem_offset[e, 1]
        oz = elem_offset[e, 2]
        if ox == 0.0 and oy == 0.0 and oz == 0.0:
            elem_pos[e, 0] = body_pos[b, 0]
            elem_pos[e, 1] = body_pos[b, 1]
            elem_pos[e, 2] = body_pos[b, 2]
        else:
            wx, wy, wz = body_to_world(quat[b], ox, oy, oz)
            elem_pos[e, 0] = body_pos[b, 0] + wx
            elem_pos[e, 1] = body_pos[b, 1] + wy
            elem_pos[e, 2] = body_pos[b, 2] + wz
