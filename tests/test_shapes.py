"""Tests for pardem.particles.shapes and pardem.particles.quaternion (docs/physics.md §1)."""

import time

import numpy as np
import pytest
from scipy import integrate
from scipy.spatial.transform import Rotation

from pardem.particles.quaternion import (
    axis_angle_quat,
    matrix_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_rotate_inverse,
    quat_rotate_many,
    quat_to_matrix,
    quats_to_matrices,
    random_unit_quaternions,
)
from pardem.particles.shapes import (
    ClumpTemplate,
    clump_template,
    paired_sphere_template,
    sphere_template,
    world_spheres,
)


# ------------------------------------------------------------------ helpers
def slice_integrals(r, s):
    """Independent reference for two equal spheres at x = ±s/2: integrate the
    circular cross-sections with scipy.integrate.quad (volume, Ixx, Iyy)."""

    def rho2(x):  # squared radius of the cross-section at x (union of two discs)
        return max(r * r - (x - 0.5 * s) ** 2, r * r - (x + 0.5 * s) ** 2, 0.0)

    lim = 0.5 * s + r
    pts = [0.0, -0.5 * s, 0.5 * s]
    kw = dict(points=pts, epsabs=0.0, epsrel=1e-12, limit=200)
    V = integrate.quad(lambda x: np.pi * rho2(x), -lim, lim, **kw)[0]
    Ixx = integrate.quad(lambda x: 0.5 * np.pi * rho2(x) ** 2, -lim, lim, **kw)[0]
    Iyy = integrate.quad(lambda x: np.pi * rho2(x) * x * x + 0.25 * np.pi * rho2(x) ** 2,
                         -lim, lim, **kw)[0]
    return V, Ixx, Iyy


def voxel_moments(centres, radii, n=200):
    """Brute-force 3-D midpoint-grid integration of the union of spheres:
    volume, COM, inertia tensor (unit density). Independent of the package."""
    centres = np.asarray(centres, float)
    radii = np.asarray(radii, float)
    lo = (centres - radii[:, None]).min(axis=0)
    hi = (centres + radii[:, None]).max(axis=0)
    h = (hi - lo) / n
    ax = [lo[a] + (np.arange(n) + 0.5) * h[a] for a in range(3)]
    dV = np.prod(h)
    V = 0.0
    S1 = np.zeros(3)
    S2 = np.zeros((3, 3))
    Y, Z = np.meshgrid(ax[1], ax[2], indexing="ij")
    for x in ax[0]:  # slab by slab to bound memory
        inside = np.zeros(Y.shape, bool)
        for c, r in zip(centres, radii):
            inside |= (x - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2 <= r * r
        y = Y[inside]
        z = Z[inside]
        m = y.size
        if m == 0:
            continue
        p = np.stack([np.full(m, x), y, z], axis=1)
        V += m * dV
        S1 += p.sum(axis=0) * dV
        S2 += p.T @ p * dV
    com = S1 / V
    C = S2 - V * np.outer(com, com)
    J = np.trace(C) * np.eye(3) - C
    return V, com, J


def exact_sum_inertia(centres, radii):
    """Exact volume / COM / inertia tensor of NON-overlapping spheres."""
    centres = np.asarray(centres, float)
    radii = np.asarray(radii, float)
    v = 4.0 / 3.0 * np.pi * radii**3
    V = v.sum()
    com = (v[:, None] * centres).sum(0) / V
    J = np.zeros((3, 3))
    for c, r, vi in zip(centres, radii, v):
        d = c - com
        J += 0.4 * vi * r * r * np.eye(3) + vi * (d @ d * np.eye(3) - np.outer(d, d))
    return V, com, J


# ------------------------------------------------------------ paired sphere
@pytest.mark.parametrize("d", [1.0, 1e-3, 2e-3])
def test_pair_volume_spec_value_and_lens_formula(d):
    t = paired_sphere_template(d)
    assert t.volume / d**3 == pytest.approx(0.88358, abs=1e-5)
    r = s = d / 2
    lens = np.pi * (4 * r + s) * (2 * r - s) ** 2 / 12
    assert lens / d**3 == pytest.approx(0.16362, abs=1e-5)
    assert t.volume == pytest.approx(2 * np.pi * d**3 / 6 - lens, rel=1e-14)
    assert t.extent == pytest.approx(0.75 * d)
    np.testing.assert_allclose(t.offsets, [[-d / 4, 0, 0], [d / 4, 0, 0]])
    # length 1.5 d along body x
    assert (t.offsets[:, 0] + t.radii).max() - (t.offsets[:, 0] - t.radii).min() == pytest.approx(1.5 * d)


@pytest.mark.parametrize("ratio", [0.5, 0.2, 0.8, 1.0, 1.3])
def test_pair_inertia_matches_scipy_slice_integration(ratio):
    d = 1e-3
    t = paired_sphere_template(d, spacing_ratio=ratio)
    V, Ixx, Iyy = slice_integrals(d / 2, ratio * d)
    rho = 10_000.0
    assert t.mass(rho) == pytest.approx(rho * V, rel=1e-8)
    I = t.inertia(rho)
    assert I[0] == pytest.approx(rho * Ixx, rel=1e-8)
    assert I[1] == pytest.approx(rho * Iyy, rel=1e-8)
    assert I[2] == pytest.approx(I[1], rel=1e-14)
    assert I[0] < I[1]  # prolate: smallest moment about the long (x) axis


def test_pair_matches_bruteforce_voxel_grid():
    d = 1.0
    t = paired_sphere_template(d)
    V, com, J = voxel_moments(t.offsets, t.radii, n=220)
    assert V == pytest.approx(t.volume, rel=1e-3)
    np.testing.assert_allclose(com, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.diag(J), t.inertia_unit_density, rtol=1e-3)
    assert np.abs(J - np.diag(np.diag(J))).max() < 1e-6 * J.max()


def test_clump_template_of_pair_matches_analytic():
    d = 1e-3
    a = paired_sphere_template(d)
    n = clump_template(a.offsets, a.radii, name="paired-num")
    assert n.volume == pytest.approx(a.volume, rel=1e-6)
    np.testing.assert_allclose(n.inertia_unit_density, a.inertia_unit_density, rtol=1e-6)
    np.testing.assert_allclose(np.abs(n.offsets), np.abs(a.offsets), atol=1e-12 * d)


# ---------------------------------------------------------- general clumps
def test_non_overlapping_clump_is_exact_sum():
    centres = np.array([[0.0, 0.0, 0.0], [3.0, 0.5, 0.0], [0.5, 2.5, 1.0]])
    radii = np.array([1.0, 0.7, 0.9])
    t, com, R = clump_template(centres, radii, return_frame=True)
    V, com_ref, J = exact_sum_inertia(centres, radii)
    assert t.volume == pytest.approx(V, rel=1e-13)
    np.testing.assert_allclose(com, com_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(t.inertia_unit_density, np.linalg.eigvalsh(J), rtol=1e-12)
    # principal frame: offsets reproduce the input, COM at the origin
    np.testing.assert_allclose(com + t.offsets @ R.T, centres, atol=1e-12)
    vol = 4 / 3 * np.pi * radii**3
    np.testing.assert_allclose((vol[:, None] * t.offsets).sum(0), 0.0, atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_overlapping_asymmetric_clump_vs_voxel_grid():
    centres = np.array([[0.0, 0.0, 0.0], [0.8, 0.1, 0.0], [0.3, 0.7, 0.2], [0.2, 0.2, 0.75]])
    radii = np.array([0.5, 0.45, 0.4, 0.35])
    t, com, R = clump_template(centres, radii, return_frame=True)
    V, com_ref, J = voxel_moments(centres, radii, n=200)
    assert t.volume == pytest.approx(V, rel=2e-3)
    np.testing.assert_allclose(com, com_ref, atol=2e-3 * t.extent)
    np.testing.assert_allclose(t.inertia_unit_density, np.linalg.eigvalsh(J), rtol=2e-3)
    # volume strictly less than the plain sum (overlaps counted once)
    assert t.volume < (4 / 3 * np.pi * radii**3).sum()
    # R diagonalises the reference tensor
    D = R.T @ J @ R
    assert np.abs(D - np.diag(np.diag(D))).max() < 5e-3 * np.diag(D).max()
    np.testing.assert_allclose(com + t.offsets @ R.T, centres, atol=1e-12)


def test_rotated_translated_input_gives_same_template():
    centres = np.array([[0.0, 0.0, 0.0], [0.8, 0.1, 0.0], [0.3, 0.7, 0.2], [0.2, 0.2, 0.75]]) * 1e-3
    radii = np.array([0.5, 0.45, 0.4, 0.35]) * 1e-3
    t0 = clump_template(centres, radii)
    rng = np.random.default_rng(7)
    for q in random_unit_quaternions(rng, 3):
        Rm = quat_to_matrix(q)
        moved = centres @ Rm.T + np.array([0.3, -2.0, 5.0])
        t1, com, R = clump_template(moved, radii, return_frame=True)
        assert t1.volume == pytest.approx(t0.volume, rel=1e-5)
        np.testing.assert_allclose(t1.inertia_unit_density, t0.inertia_unit_density, rtol=1e-5)
        # same body up to the sign symmetries of the principal axes
        np.testing.assert_allclose(np.abs(t1.offsets), np.abs(t0.offsets), atol=1e-8)
        np.testing.assert_allclose(com + t1.offsets @ R.T, moved, atol=1e-12)
        Rq = quat_to_matrix(matrix_to_quat(R))
        np.testing.assert_allclose(Rq, R, atol=1e-12)


def test_clump_template_ten_spheres_runtime_and_convergence():
    rng = np.random.default_rng(3)
    centres = rng.normal(size=(10, 3)) * 0.6e-3
    radii = rng.uniform(0.3e-3, 0.8e-3, 10)
    clump_template(centres, radii, resolution=50)  # jit warm-up / cache load
    t0 = time.perf_counter()
    t = clump_template(centres, radii)
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0
    fine = clump_template(centres, radii, resolution=4000)
    assert t.volume == pytest.approx(fine.volume, rel=1e-4)
    np.testing.assert_allclose(t.inertia_unit_density, fine.inertia_unit_density, rtol=1e-4)


def test_nested_sphere_counts_once():
    t = clump_template([[0, 0, 0], [0.1, 0, 0]], [1.0, 0.3])
    ref = sphere_template(1.0)
    assert t.volume == pytest.approx(ref.volume, rel=1e-6)
    np.testing.assert_allclose(t.inertia_unit_density, ref.inertia_unit_density, rtol=1e-6)


# ------------------------------------------------------------ the template
def test_sphere_template_and_mass():
    R = 2e-3
    t = sphere_template(R)
    assert t.n_spheres == 1
    assert t.volume == pytest.approx(4 / 3 * np.pi * R**3)
    assert t.mass(2000.0) == pytest.approx(2000.0 * 4 / 3 * np.pi * R**3)
    np.testing.assert_allclose(t.inertia(2000.0), 0.4 * t.mass(2000.0) * R**2)
    assert t.extent == R
    assert t.equivalent_radius == pytest.approx(R)


@pytest.mark.parametrize("make", [lambda: sphere_template(1e-3), lambda: paired_sphere_template(1e-3),
                                  lambda: clump_template([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0]], 0.7e-3)])
def test_scaled_exponents(make):
    t = make()
    s = 3.75 / 2.0
    u = t.scaled(s)
    assert isinstance(u, ClumpTemplate)
    assert u.volume == pytest.approx(t.volume * s**3, rel=1e-14)
    np.testing.assert_allclose(u.inertia_unit_density, t.inertia_unit_density * s**5, rtol=1e-14)
    np.testing.assert_allclose(u.offsets, t.offsets * s, rtol=1e-14)
    np.testing.assert_allclose(u.radii, t.radii * s, rtol=1e-14)
    assert u.extent == pytest.approx(t.extent * s)
    assert u.mass(1.0) == pytest.approx(t.mass(1.0) * s**3)


def test_template_is_frozen_and_validated():
    t = paired_sphere_template(1e-3)
    with pytest.raises(Exception):
        t.volume = 1.0
    with pytest.raises(ValueError):
        t.offsets[0, 0] = 1.0
    with pytest.raises(ValueError):
        ClumpTemplate("bad", np.zeros((2, 3)), np.array([1.0]), 1.0, np.ones(3))
    with pytest.raises(ValueError):
        sphere_template(-1.0)


def test_world_spheres_places_members():
    t = paired_sphere_template(1e-3)
    com = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    q = np.stack([axis_angle_quat(2, np.pi / 2), axis_angle_quat(1, np.pi / 2)])
    pos, rad, body = world_spheres(t, com, q, scales=[1.0, 2.0])
    np.testing.assert_allclose(pos[0], [0, -0.25e-3, 0], atol=1e-15)  # x → y under Rz(90°)
    np.testing.assert_allclose(pos[1], [0, 0.25e-3, 0], atol=1e-15)
    np.testing.assert_allclose(pos[2], [1.0, 2.0, 3.0 + 0.5e-3], atol=1e-15)  # x → -z under Ry(90°)
    np.testing.assert_allclose(rad, [0.5e-3, 0.5e-3, 1e-3, 1e-3])
    np.testing.assert_array_equal(body, [0, 0, 1, 1])


# ------------------------------------------------------------- quaternions
def test_quat_to_matrix_is_proper_rotation_and_matches_scipy():
    rng = np.random.default_rng(11)
    qs = random_unit_quaternions(rng, 200)
    np.testing.assert_allclose(np.linalg.norm(qs, axis=1), 1.0, atol=1e-14)
    Rs = quats_to_matrices(qs)
    for q, R in zip(qs, Rs):
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)
        ref = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy is scalar-last
        np.testing.assert_allclose(R, ref, atol=1e-13)
        np.testing.assert_allclose(quat_to_matrix(q), R)


def test_quat_composition_rotate_and_inverse():
    rng = np.random.default_rng(5)
    qs = random_unit_quaternions(rng, 100)
    v = rng.normal(size=(100, 3))
    for i in range(0, 100, 2):
        a, b = qs[i], qs[i + 1]
        ab = quat_multiply(a, b)
        np.testing.assert_allclose(quat_to_matrix(ab), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-13)
        np.testing.assert_allclose(quat_rotate(a, v[i]), quat_to_matrix(a) @ v[i], atol=1e-13)
        np.testing.assert_allclose(quat_rotate_inverse(a, quat_rotate(a, v[i])), v[i], atol=1e-13)
        np.testing.assert_allclose(quat_multiply(a, quat_conjugate(a)), [1, 0, 0, 0], atol=1e-14)
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(quat_to_matrix(a))),
                                   quat_to_matrix(a), atol=1e-13)
    np.testing.assert_allclose(quat_rotate_many(qs, v), np.einsum("nij,nj->ni", quats_to_matrices(qs), v),
                               atol=1e-13)


def test_axis_angle_and_normalize():
    th = 0.7
    c, s = np.cos(th), np.sin(th)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    np.testing.assert_allclose(quat_to_matrix(axis_angle_quat(2, th)), Rz, atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(axis_angle_quat(0, th)), Rx, atol=1e-15)
    np.testing.assert_allclose(axis_angle_quat([0, 0, 5.0], th), axis_angle_quat(2, th))
    ax = np.array([1.0, -2.0, 0.5])
    ref = Rotation.from_rotvec(th * ax / np.linalg.norm(ax)).as_matrix()
    np.testing.assert_allclose(quat_to_matrix(axis_angle_quat(ax, th)), ref, atol=1e-14)
    q = quat_normalize(np.array([2.0, 0.0, 0.0, 2.0]))
    np.testing.assert_allclose(q, [2**-0.5, 0, 0, 2**-0.5])
    with pytest.raises(ValueError):
        axis_angle_quat(3, 1.0)
    with pytest.raises(ValueError):
        axis_angle_quat([0, 0, 0], 1.0)


def test_random_quaternions_uniform_and_deterministic():
    n = 40_000
    q1 = random_unit_quaternions(np.random.default_rng(1), n)
    q2 = random_unit_quaternions(np.random.default_rng(1), n)
    np.testing.assert_array_equal(q1, q2)
    assert not np.array_equal(q1, random_unit_quaternions(np.random.default_rng(2), n))
    R = quats_to_matrices(q1)
    tol = 5.0 / np.sqrt(3 * n)
    # Haar measure: E[R] = 0; each rotated axis uniform on S²: E[e e^T] = I/3
    assert np.abs(R.mean(axis=0)).max() < tol
    ex = R[:, :, 0]
    np.testing.assert_allclose(ex.T @ ex / n, np.eye(3) / 3, atol=tol)
    # uniform on S³: E[w²] = 1/4 and the rotation angle density ∝ sin²(θ/2)
    assert np.mean(q1[:, 0] ** 2) == pytest.approx(0.25, abs=tol)
