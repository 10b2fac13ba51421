"""Write mesh_hopper.stl: the 30° conical hopper of hopper.toml as a triangle mesh (issue 26).

Bin diameter 24 d, orifice D0 = 9 d (d = 2 mm), half-angle 30° from the vertical axis, cylinder up
to z = 0.12 m; the orifice (z = 0) is left open. 64 segments around; the cone in 6 rings and the
cylinder in rings of about 4 mm, so no triangle is much longer than a few particle diameters.
Coordinates in mm (the scene file scales them by 0.001). Run from the repository root:

    python experiments/silo/mesh_hopper.py          # rewrites experiments/silo/mesh_hopper.stl
"""
import math
import os

import numpy as np
from stl import mesh as stl_mesh

R_BIN = 24.0         # mm
R_ORIFICE = 9.0      # mm
HALF_ANGLE = 30.0    # degrees from the axis
Z_TOP = 120.0        # mm
SEGMENTS = 64


def surface_of_revolution(profile):
    """Triangles of the surface swept by the (r, z) polyline ``profile`` around the z axis."""
    phi = np.linspace(0.0, 2 * math.pi, SEGMENTS + 1)[:-1]
    ring = lambda r, z: np.stack([r * np.cos(phi), r * np.sin(phi), np.full(SEGMENTS, z)], axis=1)
    tris = []
    for (r0, z0), (r1, z1) in zip(profile[:-1], profile[1:]):
        lo, hi = ring(r0, z0), ring(r1, z1)
        for k in range(SEGMENTS):
            k1 = (k + 1) % SEGMENTS
            tris.append((lo[k], lo[k1], hi[k1]))
            tris.append((lo[k], hi[k1], hi[k]))
    return np.array(tris)


def main():
    z_cone = (R_BIN - R_ORIFICE) / math.tan(math.radians(HALF_ANGLE))
    cone = [(R_ORIFICE + (R_BIN - R_ORIFICE) * t, z_cone * t) for t in np.linspace(0, 1, 7)]
    n_rings = int(round((Z_TOP - z_cone) / 4.0))
    cyl = [(R_BIN, z) for z in np.linspace(z_cone, Z_TOP, n_rings + 1)[1:]]
    tris = surface_of_revolution(cone + cyl)
    m = stl_mesh.Mesh(np.zeros(len(tris), dtype=stl_mesh.Mesh.dtype))
    m.vectors[:] = tris
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "mesh_hopper.stl")
    m.save(out)
    print(f"{out}: {len(tris)} triangles, cone up to z = {z_cone:.2f} mm")


if __name__ == "__main__":
    main()
