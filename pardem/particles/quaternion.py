"""Unit-quaternion utilities (docs/physics.md §1: orientation of clumps by unit quaternion).

Convention (project-wide): a quaternion is a float64 array ``(w, x, y, z)``,
scalar first, of unit norm, and it rotates vectors from the BODY frame to the
WORLD frame::

    v_world = quat_rotate(q, v_body) = R(q) @ v_body,   R = quat_to_matrix(q)

Composition: ``quat_multiply(a, b)`` is the Hamilton product ``a ⊗ b``, which
applies ``b`` first and then ``a`` (``R(a ⊗ b) = R(a) @ R(b)``).

The scalar kernels are ``numba.njit(cache=True)`` so they can be called from
other jitted kernels (integrators, contact detection). The batch helpers
(``quats_to_matrices``, ``quat_rotate_many``) are jitted loops over ``(n, 4)``
arrays. ``random_unit_quaternions`` and ``axis_angle_quat`` are plain Python
/ NumPy (they are set-up utilities, not inner-loop code).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_multiply",
    "quat_conjugate",
    "quat_rotate",
    "quat_rotate_inverse",
    "quat_normalize",
    "quats_to_matrices",
    "quat_rotate_many",
    "random_unit_quaternions",
    "axis_angle_quat",
    "IDENTITY_QUAT",
]

#: The identity rotation (w, x, y, z).
IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY_QUAT.setflags(write=False)


@njit(cache=True)
def quat_to_matrix(q):
    """Rotation matrix (3, 3) of the unit quaternion ``q = (w, x, y, z)``.

    ``R @ v_body = v_world``. ``q`` is assumed to be normalised (no check).
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


@njit(cache=True)
def matrix_to_quat(R):
    """Unit quaternion (w, x, y, z) of a proper rotation matrix ``R`` (3, 3).

    Shepperd's method (numerically stable for all angles); the returned
    quaternion has ``w >= 0``.
    """
    q = np.empty(4)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0.0:
        for i in range(4):
            q[i] = -q[i]
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        q[i] /= n
    return q


@njit(cache=True)
def quat_multiply(a, b):
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    out = np.empty(4)
    out[0] = aw * bw - ax * bx - ay * by - az * bz
    out[1] = aw * bx + ax * bw + ay * bz - az * by
    out[2] = aw * by - ax * bz + ay * bw + az * bx
    out[3] = aw * bz + ax * by - ay * bx + az * bw
    return out


@njit(cache=True)
def quat_conjugate(q):
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    out = np.empty(4)
    out[0] = q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = -q[3]
    return out


@njit(cache=True)
def quat_rotate(q, v):
    """Rotate the 3-vector ``v`` from body to world frame: ``R(q) @ v``.

    Uses ``v' = v + 2 w (u × v) + 2 u × (u × v)`` with ``u = (x, y, z)``.
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    # t = 2 (u x v)
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    out = np.empty(3)
    out[0] = v[0] + w * tx + (y * tz - z * ty)
    out[1] = v[1] + w * ty + (z * tx - x * tz)
    out[2] = v[2] + w * tz + (x * ty - y * tx)
    return out


@njit(cache=True)
def quat_rotate_inverse(q, v):
    """Rotate the 3-vector ``v`` from world to body frame: ``R(q).T @ v``."""
    return quat_rotate(quat_conjugate(q), v)


@njit(cache=True)
def quat_normalize(q):
    """Return ``q / |q|`` (a new array). A zero quaternion gives the identity."""
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    out = np.empty(4)
    if n == 0.0:
        out[0] = 1.0
        out[1] = 0.0
        out[2] = 0.0
        out[3] = 0.0
        return out
    for i in range(4):
        out[i] = q[i] / n
    return out


@njit(cache=True)
def quats_to_matrices(q):
    """Batch version of :func:`quat_to_matrix`: ``(n, 4) -> (n, 3, 3)``."""
    n = q.shape[0]
    out = np.empty((n, 3, 3))
    for i in range(n):
        out[i] = quat_to_matrix(q[i])
    return out


@njit(cache=True)
def quat_rotate_many(q, v):
    """Batch rotation body → world: ``q (n, 4)``, ``v (n, 3)`` → ``(n, 3)``."""
    n = q.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = quat_rotate(q[i], v[i])
    return out


def random_unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` unit quaternions uniformly distributed on SO(3), shape ``(n, 4)``.

    Shoemake's method ("Uniform random rotations", Graphics Gems III, 1992):
    with ``u1, u2, u3 ~ U[0, 1)``,
    ``q = (√u1 cos 2πu3, √(1−u1) sin 2πu2, √(1−u1) cos 2πu2, √u1 sin 2πu3)``,
    i.e. a uniform point on S³ (the Haar measure of SO(3)). Deterministic for
    a given generator state; consumes ``3 n`` uniforms.
    """
    u = rng.random((int(n), 3))
    a = np.sqrt(1.0 - u[:, 0])
    b = np.sqrt(u[:, 0])
    t2 = 2.0 * np.pi * u[:, 1]
    t3 = 2.0 * np.pi * u[:, 2]
    q = np.empty((int(n), 4))
    q[:, 0] = b * np.cos(t3)
    q[:, 1] = a * np.sin(t2)
    q[:, 2] = a * np.cos(t2)
    q[:, 3] = b * np.sin(t3)
    return q


@njit(cache=True)
def _axis_angle_quat(axis, angle):
    n = np.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    s = np.sin(0.5 * angle) / n
    out = np.empty(4)
    out[0] = np.cos(0.5 * angle)
    out[1] = axis[0] * s
    out[2] = axis[1] * s
    out[3] = axis[2] * s
    return out


def axis_angle_quat(axis, angle: float) -> np.ndarray:
    """Quaternion of a right-handed rotation by ``angle`` (rad) about ``axis``.

    ``axis`` is either an axis index (0 = x, 1 = y, 2 = z) or a 3-vector (need
    not be normalised, must be non-zero).
    """
    if isinstance(axis, (int, np.integer)):
        if not 0 <= int(axis) <= 2:
            raise ValueError(f"axis index must be 0, 1 or 2, got {axis}")
        vec = np.zeros(3)
        vec[int(axis)] = 1.0
    else:
        vec = np.asarray(axis, dtype=np.float64).reshape(3)
        if not np.any(vec):
            raise ValueError("rotation axis must be non-zero")
    return _axis_angle_quat(vec, float(angle))
