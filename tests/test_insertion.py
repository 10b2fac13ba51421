"""Tests for pardem.insertion: random rainfall insertion (docs/physics.md §6.1 step 1)."""

import time

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pardem.insertion import (
    MAX_SOLID_FRACTION,
    BoxRegion,
    CylinderRegion,
    InsertionError,
    insert_random,
    radius_scales,
)
from pardem.particles.quaternion import quats_to_matrices
from pardem.particles.shapes import paired_sphere_template, sphere_template, world_spheres

D = 1e-3  # particle diameter (m)


def box_for(template, n, fraction):
    L = (n * template.volume / fraction) ** (1 / 3)
    return BoxRegion((0.0, -L / 2, 0.0), (L, L / 2, 1.5 * L))


def cyl_for(template, n, fraction):
    R = 7.5e-3
    H = n * template.volume / fraction / (np.pi * R * R)
    return CylinderRegion((1e-3, -2e-3), R, 0.01, 0.01 + H)


def min_clearance(pos, rad, body, gap=0.0):
    """Brute-force minimum of |x_a − x_b| − (r_a + r_b + gap) over member
    spheres of DIFFERENT bodies (all pairs, no neighbour grid)."""
    n = pos.shape[0]
    best = np.inf
    for i0 in range(0, n, 1000):
        p = pos[i0:i0 + 1000]
        d = np.linalg.norm(p[:, None, :] - pos[None, :, :], axis=2)
        d -= rad[i0:i0 + 1000, None] + rad[None, :] + gap
        same = body[i0:i0 + 1000, None] == body[None, :]
        d[same] = np.inf
        best = min(best, d.min())
    return best


@pytest.mark.parametrize("make_region", [box_for, cyl_for], ids=["box", "cylinder"])
@pytest.mark.parametrize("template", [sphere_template(D / 2), paired_sphere_template(D)],
                         ids=["sphere", "paired"])
def test_no_overlap_and_inside(make_region, template):
    n = 1500
    region = make_region(template, n, 0.2)
    com, q = insert_random(np.random.default_rng(42), region, template, n)
    assert com.shape == (n, 3) and q.shape == (n, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    pos, rad, body = world_spheres(template, com, q)
    assert region.contains_sphere(pos, rad).all()
    assert min_clearance(pos, rad, body) >= 0.0


def test_polydisperse_with_gap():
    t = paired_sphere_template(D)
    n = 1000
    rng = np.random.default_rng(3)
    sc = radius_scales(rng, n, {"kind": "uniform", "min": 0.8, "max": 1.2})
    region = cyl_for(t, n, 0.15)
    gap = 0.05 * D
    com, q = insert_random(rng, region, t, n, scales=sc, gap=gap)
    pos, rad, body = world_spheres(t, com, q, sc)
    assert region.contains_sphere(pos, rad).all()
    assert min_clearance(pos, rad, body, gap) >= 0.0
    np.testing.assert_allclose(rad.reshape(n, 2)[:, 0], sc * D / 2)


def test_deterministic_for_seed():
    t = paired_sphere_template(D)
    region = box_for(t, 500, 0.2)
    a = insert_random(np.random.default_rng(123), region, t, 500)
    b = insert_random(np.random.default_rng(123), region, t, 500)
    c = insert_random(np.random.default_rng(124), region, t, 500)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0])


def test_existing_spheres_are_avoided():
    t = paired_sphere_template(D)
    region = cyl_for(t, 1600, 0.2)
    rng = np.random.default_rng(9)
    com1, q1 = insert_random(rng, region, t, 800)
    p1, r1, _ = world_spheres(t, com1, q1)
    # existing spheres partly outside the region must be avoided as well
    extra = np.array([[region.center_xy[0] + region.radius, region.center_xy[1], region.z_lo + 0.002]])
    ex_pos = np.vstack([p1, extra])
    ex_rad = np.concatenate([r1, [2e-3]])
    com2, q2 = insert_random(rng, region, t, 800, existing_pos=ex_pos, existing_radius=ex_rad)
    p2, r2, _ = world_spheres(t, com2, q2)
    d = np.linalg.norm(p2[:, None, :] - ex_pos[None, :, :], axis=2) - (r2[:, None] + ex_rad[None, :])
    assert d.min() >= 0.0
    # scalar existing radius is accepted too
    insert_random(rng, region, t, 10, existing_pos=p1, existing_radius=D / 2)


def test_too_small_region_up_front():
    t = paired_sphere_template(D)
    region = BoxRegion((0, 0, 0), (5e-3, 5e-3, 5e-3))
    n = int(0.6 * region.volume / t.volume)
    t0 = time.perf_counter()
    with pytest.raises(InsertionError, match=rf"{n} bodies of 'paired'") as ei:
        insert_random(np.random.default_rng(0), region, t, n)
    assert time.perf_counter() - t0 < 0.5
    msg = str(ei.value)
    assert "\n" not in msg and "BoxRegion(" in msg and "enlarge the region" in msg
    assert isinstance(ei.value, ValueError)


def test_too_small_region_after_attempts():
    s = sphere_template(D / 2)
    region = CylinderRegion((0, 0), 3e-3, 0, 6e-3)
    n = int(0.40 * region.volume / s.volume)  # below the up-front limit, above RSA saturation
    assert n * s.volume / region.volume < MAX_SOLID_FRACTION
    with pytest.raises(InsertionError) as ei:
        insert_random(np.random.default_rng(0), region, s, n, max_attempts=50 * n)
    msg = str(ei.value)
    assert msg.startswith("insertion region too small: placed ")
    assert f" of {n} bodies of 'sphere' in CylinderRegion(" in msg
    assert "solid fraction" in msg and "\n" not in msg


def test_region_thinner_than_body_raises():
    t = paired_sphere_template(D)
    with pytest.raises(InsertionError, match="placed 0 of 3"):
        insert_random(np.random.default_rng(0), BoxRegion((0, 0, 0), (1, 1, 0.4 * D)), t, 3)


def test_orientations_uniform():
    t = paired_sphere_template(D)
    n = 4000
    region = box_for(t, n, 0.05)  # dilute: walls barely bias orientations
    com, q = insert_random(np.random.default_rng(77), region, t, n)
    ex = quats_to_matrices(q)[:, :, 0]  # body x (long) axis in world frame
    tol = 5.0 / np.sqrt(3 * n)
    assert np.abs(ex.mean(axis=0)).max() < tol
    np.testing.assert_allclose(ex.T @ ex / n, np.eye(3) / 3, atol=0.03)
    # positions roughly uniform: mean near the region centre
    lo, hi = region.bounds()
    np.testing.assert_allclose(com.mean(axis=0), 0.5 * (lo + hi), atol=0.05 * (hi - lo).max())


def test_regions_volume_and_containment():
    b = BoxRegion((0, 0, 0), (1, 2, 3))
    assert b.volume == pytest.approx(6.0)
    assert b.contains_sphere([0.5, 0.5, 0.5], 0.5)
    assert not b.contains_sphere([0.5, 0.5, 0.5], 0.51)
    np.testing.assert_array_equal(b.contains_sphere([[0.5, 1, 1], [0.9, 1, 1]], [0.2, 0.2]), [True, False])
    c = CylinderRegion((1.0, 0.0), 2.0, 0.0, 5.0)
    assert c.volume == pytest.approx(np.pi * 4 * 5)
    assert c.contains_sphere([2.0, 0.0, 1.0], 1.0)
    assert not c.contains_sphere([2.5, 0.0, 1.0], 1.0)
    assert not c.contains_sphere([1.0, 0.0, 0.5], 1.0)
    with pytest.raises(ValueError):
        BoxRegion((0, 0, 0), (1, -1, 1))
    with pytest.raises(ValueError):
        CylinderRegion((0, 0), -1.0, 0, 1)


def test_radius_scales():
    rng = np.random.default_rng(1)
    np.testing.assert_array_equal(radius_scales(rng, 5, None), np.ones(5))
    u = radius_scales(rng, 10_000, {"kind": "uniform", "min": 0.9, "max": 1.1})
    assert u.min() >= 0.9 and u.max() <= 1.1 and u.mean() == pytest.approx(1.0, abs=0.01)
    ln = radius_scales(rng, 20_000, {"kind": "lognormal", "median": 1.0, "sigma": 0.1})
    assert np.median(ln) == pytest.approx(1.0, abs=0.01)
    assert np.std(np.log(ln)) == pytest.approx(0.1, rel=0.03)
    tr = radius_scales(rng, 1000, {"kind": "lognormal", "median": 1.0, "sigma": 0.3, "min": 0.8, "max": 1.2})
    assert tr.min() >= 0.8 and tr.max() <= 1.2
    a = radius_scales(np.random.default_rng(5), 10, {"kind": "lognormal", "median": 2.0, "sigma": 0.2})
    b = radius_scales(np.random.default_rng(5), 10, {"kind": "lognormal", "median": 2.0, "sigma": 0.2})
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        radius_scales(rng, 3, {"kind": "weibull"})


def test_timing_20000_spheres():
    s = sphere_template(D / 2)
    n = 20_000
    region = cyl_for(s, n, 0.25)
    insert_random(np.random.default_rng(0), region, s, 10)  # jit warm-up / cache load
    t0 = time.perf_counter()
    com, q = insert_random(np.random.default_rng(0), region, s, n)
    dt = time.perf_counter() - t0
    pos, rad, _ = world_spheres(s, com, q)
    d, _ = cKDTree(pos).query(pos, k=2)
    assert d[:, 1].min() >= 2 * rad.max() * (1 - 1e-12)
    print(f"\ninsert_random: {n} spheres in a cylinder at solid fraction 0.25: {dt:.3f} s")


def test_rainfall_ids_follow_a_morton_curve():
    """Scene insertion hands global ids out along a Morton curve of the box (memory locality), and
    morton_order sorts by the interleaved bits of the cell coordinates."""
    import tomllib
    from pathlib import Path
    from pardem.insertion import morton_order
    from pardem.protocols.silo import expand
    from pardem.scene import Scene
    # the code of cell (x, y, z) in a 2 x 2 x 2 grid is x + 2 y + 4 z
    corners = np.array([[0.75, 0.75, 0.75], [0.25, 0.25, 0.25], [0.75, 0.25, 0.25], [0.25, 0.75, 0.25]])
    assert morton_order(corners, np.zeros(3), np.ones(3), bits=1).tolist() == [1, 2, 3, 0]
    raw = tomllib.loads((Path(__file__).parent / "data" / "silo_tiny.toml").read_text())
    scene = Scene(expand(raw)[0])
    scene.insert_due()
    sim = scene.sim
    n = sim.n_bodies
    assert n == 300 and np.all(np.diff(sim.body_gid[:n]) > 0)
    assert np.array_equal(morton_order(sim.body_pos[:n], sim.box_lo, sim.box_hi), np.arange(n))
