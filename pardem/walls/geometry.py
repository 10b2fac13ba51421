"""Sphere–wall contact geometry kernels (docs/physics.md §2 geometry step, walls of §6).

Each wall type has a parameter vector ``geom`` (float64, ``WALL_GEOM_SIZE``
slots) in its reference position; the wall's current rigid translation
``shift`` (m) is added to its reference point. :func:`wall_overlap` returns
the overlap δ (m) of a sphere with the wall and the unit normal n pointing
from the sphere centre towards the wall (the same orientation as the
particle–particle normal from i towards j), so one force law serves both.

* ``PLANE``: point p, unit normal (pointing into the particle side), disk
  radius (0 = infinite; contacts whose foot point lies beyond it are
  ignored), hole radius (a circular orifice around p; spheres over the hole,
  and spheres whose centre is behind a plate with a hole, touch its rim edge only). A plane is one-sided: spheres whose centre is more
  than half a radius behind it are ignored (they fell through an orifice).
* ``CYLINDER``: inside of a cylinder (mould, silo): point p on the axis, unit
  axis a, radius R_c, axial range [h_lo, h_hi] measured from p.
* ``CONE``: inside of a cone (hopper): apex, unit axis a pointing to the
  opening, half-angle α (rad), axial range [h_lo, h_hi] from the apex.
* ``MESH``: a triangle mesh (:mod:`pardem.walls.mesh`); no parameters here: its contacts come from
  its own candidate list and kernels, and the analytic kernels below never report one.
"""
from __future__ import annotations

import math

from numba import njit

PLANE = 0
CYLINDER = 1
CONE = 2
MESH = 3
WALL_TYPES = {"plane": PLANE, "cylinder": CYLINDER, "cone": CONE, "mesh": MESH}
WALL_GEOM_SIZE = 10


@njit(cache=True, inline="always")
def wall_overlap(wtype, geom, sx, sy, sz, cx, cy, cz, radius):
    """Overlap (m) and unit normal (sphere → wall) of a sphere with one wall.

    ``geom``: the wall's parameter vector; ``(sx, sy, sz)``: its current
    translation (m); ``(cx, cy, cz)``, ``radius``: sphere centre and radius (m).
    Returns ``(delta, nx, ny, nz)``; delta <= 0 means no contact. Inlined into its callers (Numba
    IR inlining): the per-contact loops pay no call and no branch on the wall type beyond the test.
    """
    px = geom[0] + sx
    py = geom[1] + sy
    pz = geom[2] + sz
    ax = geom[3]
    ay = geom[4]
    az = geom[5]
    rx = cx - px
    ry = cy - py
    rz = cz - pz
    if wtype == PLANE:
        d = rx * ax + ry * ay + rz * az
        hole = geom[7]
        # a solid plane is one-sided (a centre up to r/2 behind it still touches its face); a
        # plate with an orifice is two-sided, since bodies pass the hole and move under it
        if d >= radius or d < (-radius if hole > 0.0 else -0.5 * radius):
            return 0.0, 0.0, 0.0, 0.0
        qx = rx - d * ax
        qy = ry - d * ay
        qz = rz - d * az
        rho = math.sqrt(qx * qx + qy * qy + qz * qz)
        disk = geom[6]
        if disk > 0.0 and rho > disk:
            return 0.0, 0.0, 0.0, 0.0
        if hole > 0.0 and d < 0.0 and rho >= hole:
            # behind a plate with an orifice (a body that passed the hole and moved under the
            # plate): its back face, overlap r - |d|, continuous with the front face at d = 0
            return radius + d, ax, ay, az
        if hole > 0.0 and rho < hole:
            # contact with the orifice rim, from either side: nearest point of the rim circle
            if rho < 1e-300:
                return 0.0, 0.0, 0.0, 0.0
            ex = hole * qx / rho - rx
            ey = hole * qy / rho - ry
            ez = hole * qz / rho - rz
            dist = math.sqrt(ex * ex + ey * ey + ez * ez)
            delta = radius - dist
            if delta <= 0.0:
                return 0.0, 0.0, 0.0, 0.0
            return delta, ex / dist, ey / dist, ez / dist
        return radius - d, -ax, -ay, -az
    elif wtype == CYLINDER:
        h = rx * ax + ry * ay + rz * az
        if h < geom[7] or h > geom[8]:
            return 0.0, 0.0, 0.0, 0.0
        qx = rx - h * ax
        qy = ry - h * ay
        qz = rz - h * az
        rho = math.sqrt(qx * qx + qy * qy + qz * qz)
        delta = radius + rho - geom[6]
        if delta <= 0.0 or rho < 1e-300:
            return 0.0, 0.0, 0.0, 0.0
        return delta, qx / rho, qy / rho, qz / rho
    elif wtype == CONE:
        h = rx * ax + ry * ay + rz * az
        if h < geom[7] or h > geom[8]:
            return 0.0, 0.0, 0.0, 0.0
        qx = rx - h * ax
        qy = ry - h * ay
        qz = rz - h * az
        rho = math.sqrt(qx * qx + qy * qy + qz * qz)
        if rho < 1e-300:
            return 0.0, 0.0, 0.0, 0.0
        ca = math.cos(geom[6])
        sa = math.sin(geom[6])
        d = rho * ca - h * sa  # signed distance to the cone surface, > 0 outside
        delta = radius + d
        if delta <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        nx = ca * qx / rho - sa * ax
        ny = ca * qy / rho - sa * ay
        nz = ca * qz / rho - sa * az
        return delta, nx, ny, nz
    return 0.0, 0.0, 0.0, 0.0


@njit(cache=True)
def wall_candidate(wtype, geom, sx, sy, sz, cx, cy, cz, radius, margin):
    """True unless the sphere stays out of contact with the wall while the sphere and the
    wall together move by at most ``margin`` (m): a conservative test for wall lists.

    Every distance used is 1-Lipschitz in the sphere centre (plane distance, axial
    coordinate, distance to the axis, distance to the cone surface), so widening each
    bound of :func:`wall_overlap` by ``margin`` keeps every sphere that can touch.
    """
    px = geom[0] + sx
    py = geom[1] + sy
    pz = geom[2] + sz
    ax = geom[3]
    ay = geom[4]
    az = geom[5]
    rx = cx - px
    ry = cy - py
    rz = cz - pz
    if wtype == PLANE:
        # disk and orifice limits ignored (conservative); rim and back-face contacts have |d| < radius
        d = rx * ax + ry * ay + rz * az
        lo = -radius if geom[7] > 0.0 else -0.5 * radius
        return d < radius + margin and d >= lo - margin
    elif wtype == CYLINDER:
        h = rx * ax + ry * ay + rz * az
        if h < geom[7] - margin or h > geom[8] + margin:
            return False
        qx = rx - h * ax
        qy = ry - h * ay
        qz = rz - h * az
        rho = math.sqrt(qx * qx + qy * qy + qz * qz)
        return radius + rho - geom[6] > -margin
    elif wtype == CONE:
        h = rx * ax + ry * ay + rz * az
        if h < geom[7] - margin or h > geom[8] + margin:
            return False
        qx = rx - h * ax
        qy = ry - h * ay
        qz = rz - h * az
        rho = math.sqrt(qx * qx + qy * qy + qz * qz)
        d = rho * math.cos(geom[6]) - h * math.sin(geom[6])
        return radius + d > -margin
    elif wtype == MESH:
        return False
    return True
