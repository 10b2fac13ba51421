"""Walls (cylinder, cone, orifice, motion laws), instability detection, measurements."""
import math

import numpy as np
import pytest

from pardem.contact.models import linear_row
from pardem.engine import InstabilityError, Simulation
from pardem.measure import SettleMonitor, coordination_number
from pardem.particles.shapes import sphere_template
from pardem.walls.geometry import CONE, CYLINDER, PLANE, wall_overlap
from pardem.walls.walls import MoveToPosition, MoveUntilForce, Wall


def _geom(**kw):
    return Wall("w", material="m", **kw).geom_vector()


def test_cylinder_overlap_analytic():
    g = _geom(kind="cylinder", point=(0, 0, 0), axis=(0, 0, 1), radius=1.0, h_range=(0, 2))
    d, nx, ny, nz = wall_overlap(CYLINDER, g, 0, 0, 0, 0.0, 0.95, 1.0, 0.1)
    assert d == pytest.approx(0.05, rel=1e-12)
    assert (nx, ny, nz) == pytest.approx((0, 1, 0))
    assert wall_overlap(CYLINDER, g, 0, 0, 0, 0.0, 0.95, 2.5, 0.1)[0] == 0.0   # beyond its height


def test_cone_overlap_analytic():
    alpha = math.radians(30)
    g = _geom(kind="cone", point=(0, 0, 0), axis=(0, 0, 1), half_angle=alpha, h_range=(0, 5))
    # a point at height h on the axis side: surface radius h tan α; distance to the surface (ρ_s − ρ) cos α
    h, rho, r = 2.0, 1.0, 0.2
    d_expected = r - (h * math.tan(alpha) - rho) * math.cos(alpha)
    d, nx, ny, nz = wall_overlap(CONE, g, 0, 0, 0, rho, 0.0, h, r)
    assert d == pytest.approx(d_expected, rel=1e-12)
    assert (nx, nz) == pytest.approx((math.cos(alpha), -math.sin(alpha)))


def test_plane_orifice_and_disk():
    g = _geom(kind="plane", point=(0, 0, 0), normal=(0, 0, 1), hole_radius=1.0, disk_radius=3.0)
    assert wall_overlap(PLANE, g, 0, 0, 0, 2.0, 0.0, 0.05, 0.1)[0] == pytest.approx(0.05)
    assert wall_overlap(PLANE, g, 0, 0, 0, 0.0, 0.0, 0.05, 0.1)[0] == 0.0       # over the hole
    d, nx, ny, nz = wall_overlap(PLANE, g, 0, 0, 0, 0.95, 0.0, 0.0, 0.1)           # on the rim
    assert d == pytest.approx(0.05) and nx == pytest.approx(1.0)
    assert wall_overlap(PLANE, g, 0, 0, 0, 3.5, 0.0, 0.05, 0.1)[0] == 0.0       # beyond the disk
    assert wall_overlap(PLANE, g, 0, 0, 1.0, 2.0, 0.0, 1.05, 0.1)[0] == pytest.approx(0.05)  # moved wall
    # a plate with an orifice is two-sided: a sphere that passed the hole and moved under the plate
    # touches its back face (overlap r - |d|, normal +n), continuously with the front face at d = 0;
    # inside the hole radius it touches the rim edge from either side (was: a one-sided plate whose
    # face contact jumped to an overlap of about r when a body came back up from below)
    r = 0.1
    for x, z in ((0.98, -0.045), (0.95, 0.03), (0.99, -0.09)):                     # rim, both sides
        d, nx, ny, nz = wall_overlap(PLANE, g, 0, 0, 0, x, 0.0, z, r)
        rim = math.hypot(x - 1.0, z)
        assert d == pytest.approx(max(0.0, r - rim), abs=1e-15), (x, z)
        if d > 0:
            assert (nx, nz) == pytest.approx(((1.0 - x) / rim, -z / rim))
    for x, z in ((1.05, -0.03), (2.0, -0.07), (1.2, -0.02)):                       # back face
        d, nx, ny, nz = wall_overlap(PLANE, g, 0, 0, 0, x, 0.0, z, r)
        assert d == pytest.approx(r + z) and (nx, ny, nz) == (0.0, 0.0, 1.0), (x, z)
    assert wall_overlap(PLANE, g, 0, 0, 0, 2.0, 0.0, -0.1, r)[0] == 0.0            # a radius below
    zs = np.linspace(-0.099, 0.099, 397)                                            # rising through
    ov = np.array([wall_overlap(PLANE, g, 0, 0, 0, 2.0, 0.0, z, r)[0] for z in zs])
    assert np.allclose(ov, r - np.abs(zs)) and np.max(np.abs(np.diff(ov))) < 1e-3
    solid = _geom(kind="plane", point=(0, 0, 0), normal=(0, 0, 1))                 # no hole: one-sided
    assert wall_overlap(PLANE, solid, 0, 0, 0, 2.0, 0.0, -0.03, r)[0] == pytest.approx(0.13)
    assert wall_overlap(PLANE, solid, 0, 0, 0, 2.0, 0.0, -0.07, r)[0] == 0.0


def _bed(n=1, k=1000.0):
    sim = Simulation([-0.01, -0.01, -0.001], [0.01, 0.01, 0.02], gravity=(0, 0, -9.81), skin=1e-4)
    sim.add_material("p", 2500.0)
    sim.add_material("w", 7800.0)
    row = linear_row(k, 0.0, 0.3)
    sim.set_contact("p", "p", row)
    sim.set_contact("p", "w", row)
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    return sim


def test_wall_force_records_weight_and_target_force_motion():
    sim = _bed()
    r = 1e-3
    sim.add_bodies(sphere_template(r), "p", [[0, 0, r]])
    top = sim.add_wall(Wall("top", "plane", "w", point=(0, 0, 2 * r + 2e-5), normal=(0, 0, -1),
                            motion=MoveUntilForce((0, 0, -0.002), 0.01)))
    sim.set_time_step(fraction=0.05)
    sim.run(until=0.06)
    weight = sim.body_mass[0] * 9.81
    floor = sim.wall_force[0, 2]
    assert sim.walls[top].motion.done
    assert sim.wall_force[top, 2] == pytest.approx(0.01, rel=0.03)    # stopped at the target force
    assert -floor == pytest.approx(weight + 0.01, rel=0.05)         # floor carries weight + platen


def test_move_to_position_and_removable_wall():
    sim = _bed()
    lid = sim.add_wall(Wall("lid", "plane", "w", point=(0, 0, 0.01), normal=(0, 0, -1),
                            motion=MoveToPosition((0, 0, -0.1), 0.004)))
    sim.add_bodies(sphere_template(1e-3), "p", [[0, 0, 0.003]])
    sim.set_time_step(fraction=0.05)
    sim.run(until=0.1)
    assert sim.wall_shift[lid, 2] == pytest.approx(-0.004, rel=1e-9)
    sim.set_wall_active("floor", False)
    z = sim.body_pos[0, 2]
    sim.run(until=0.15)
    assert sim.body_pos[0, 2] < z - 1e-3                              # falls through the removed floor


def test_instability_detected_at_large_time_step():
    """A resting stack integrated at 1.6 T_c (beyond the Verlet limit √2 T_c of a pair) must stop
    with a message naming the step, the bodies and the cause."""
    sim = _bed(k=1e4)
    r = 1e-3
    sim.add_bodies(sphere_template(r), "p", [[0, 0, r * (1 + 2 * k) - 1e-6 * (k + 1)] for k in range(5)])
    sim.set_time_step(fraction=1.6)
    with pytest.raises(InstabilityError, match=r"unstable at step \d+.*(bodies \d+ and \d+ overlap|wall|NaN)"):
        sim.run(until=0.5)
    # a stable time step runs the same scene without complaint
    sim2 = _bed(k=1e4)
    sim2.add_bodies(sphere_template(r), "p", [[0, 0, r * (1 + 2 * k) - 1e-6 * (k + 1)] for k in range(5)])
    sim2.set_time_step(fraction=0.2)
    sim2.run(until=0.05)


def test_coordination_number_and_rattlers():
    sim = Simulation([-1] * 3, [1] * 3, gravity=(0, 0, 0), skin=0.01)
    sim.add_material("p", 1000.0)
    sim.set_contact("p", "p", linear_row(1e3, 0.0, 0.5))
    r = 0.1
    # a chain of 4 touching spheres plus a lone one: contacts 3, Z = 6/5; without rattlers the
    # end spheres (1 contact each) go, then their neighbours: nothing left
    xs = [0.0, 0.199, 0.398, 0.597]
    sim.add_bodies(sphere_template(r), "p", [[x, 0, 0] for x in xs] + [[0.0, 0.8, 0]])
    # a triangle: each has 2 contacts and survives the rattler filter
    tri = [[-0.5, -0.5, 0], [-0.301, -0.5, 0], [-0.4005, -0.5 + 0.1723, 0]]
    sim.add_bodies(sphere_template(r), "p", tri)
    sim.dt = 1e-6
    sim.setup()
    assert coordination_number(sim) == pytest.approx(2 * 6 / 8)
    assert coordination_number(sim, exclude_rattlers=True) == pytest.approx(2.0)


def test_settle_monitor():
    sim = _bed()
    sim.add_bodies(sphere_template(1e-3), "p", [[0, 0, 0.002]])
    sim.set_time_step(fraction=0.05)
    mon = SettleMonitor(threshold=1e-5, window=3)
    settled_at = None
    while sim.time < 0.5:
        sim.run(steps=500)
        if mon.update(sim):
            settled_at = sim.time
            break
    assert settled_at is not None and mon.ke_pe < 1e-5
    assert sim.body_pos[0, 2] < 1e-3
