"""Particle shape templates: spheres and rigid multi-sphere clumps (docs/physics.md §1).

A :class:`ClumpTemplate` describes one rigid body made of (possibly
overlapping) member spheres, in the body's PRINCIPAL frame with the centre of
mass (COM) at the origin. Mass and inertia count overlapped volume once
(docs/physics.md §1: summing sphere volumes double-counts the lens of a paired sphere).
Quantities are per unit density so one template serves every species; multiply
by the density ρ (kg/m³) with :meth:`ClumpTemplate.mass` /
:meth:`ClumpTemplate.inertia`.

Constructors
------------
* :func:`sphere_template` — a single sphere (exact).
* :func:`paired_sphere_template` — the study's paired sphere: two spheres of
  diameter d, centres d/2 apart along body x (length 1.5 d), with the analytic
  union volume ``0.88358 d³`` and analytic principal moments (union = two
  spheres − one lens; the lens is two spherical caps, whose volume, first and
  second moments are integrated in closed form and moved with the
  parallel-axis theorem).
* :func:`clump_template` — any multi-sphere body. The union's volume, COM and
  inertia tensor are integrated numerically, then diagonalised (principal
  axes) and the member centres are rotated into that right-handed frame.

Numerical integration used by :func:`clump_template`
----------------------------------------------------
The union moments are written as *exact sphere sums minus the over-count*::

    ∫_union g dV = Σ_i ∫_{sphere i} g dV − ∫ (N(p) − 1)_+ g dV,

with ``N(p)`` the number of member spheres covering ``p`` and ``g`` one of
``1, x, y, z, xx, yy, zz, xy, xz, yz``. The sphere sums are exact; only the
over-count (zero unless spheres overlap) is integrated numerically: on a 2-D
midpoint grid in (y, z), restricted to the bounding box of the pairwise
overlaps, each grid line parallel to x is cut by every member sphere into an
exact chord interval, and the over-count along the line is integrated exactly
(sum of the chord integrals minus the integral over their merged union). So
non-overlapping clumps are exact to round-off, and for overlapping ones the
quadrature error (≈ h^1.5 from the silhouette edges) touches only the small
overlap volume: ~1e-6 relative at the default resolution, in a few tens of
milliseconds for ≤ 10 spheres (numba kernel).

Body frame convention: principal axes sorted by ascending moment (so body x
is the long axis of a prolate clump such as the pair), right-handed.
Orientation quaternions (w, x, y, z) rotate this frame to the world frame
(see :mod:`pardem.particles.quaternion`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .quaternion import quat_to_matrix

__all__ = [
    "ClumpTemplate",
    "sphere_template",
    "paired_sphere_template",
    "clump_template",
    "world_spheres",
    "PAIR_VOLUME_COEFF",
]

#: Volume of the study's paired sphere in units of d³ (docs/physics.md §1): 2·πd³/6 − lens,
#: lens = π(4r + s)(2r − s)²/12 with r = s = d/2, i.e. 5π/96 d³.
PAIR_VOLUME_COEFF = np.pi / 3.0 - 5.0 * np.pi / 96.0  # 0.883572933...


def _frozen_array(a, shape=None, name="array"):
    arr = np.array(a, dtype=np.float64, copy=True)
    if shape is not None:
        try:
            arr = arr.reshape(shape)
        except ValueError:
            raise ValueError(f"{name} must have shape {shape}, got {np.shape(a)}") from None
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ClumpTemplate:
    """A rigid multi-sphere body in its principal frame (docs/physics.md §1).

    Attributes
    ----------
    name : str
        Species/shape label (used in messages and output).
    offsets : ndarray (k, 3)
        Member sphere centres in the body's principal frame, COM at the
        origin (m).
    radii : ndarray (k,)
        Member sphere radii (m).
    volume : float
        Solid volume of the union of the member spheres, overlaps counted
        once (m³).
    inertia_unit_density : ndarray (3,)
        Principal moments of inertia about the COM divided by density (m⁵),
        along body x, y, z.
    extent : float
        Bounding radius about the COM, ``max_i(|offset_i| + radius_i)`` (m).
        Computed when omitted.

    The dataclass is frozen and its arrays are read-only; equality is by
    identity (``eq=False``) because NumPy fields do not compare to a bool.
    """

    name: str
    offsets: np.ndarray
    radii: np.ndarray
    volume: float
    inertia_unit_density: np.ndarray
    extent: float = field(default=None)

    def __post_init__(self):
        radii = _frozen_array(self.radii, name="radii").reshape(-1)
        radii.setflags(write=False)
        k = radii.shape[0]
        if k < 1:
            raise ValueError("a clump template needs at least one sphere")
        if np.any(~np.isfinite(radii)) or np.any(radii <= 0.0):
            raise ValueError(f"radii must be positive and finite, got {radii}")
        offsets = _frozen_array(self.offsets, (k, 3), name="offsets")
        inertia = _frozen_array(self.inertia_unit_density, (3,), name="inertia_unit_density")
        volume = float(self.volume)
        if not (volume > 0.0 and np.isfinite(volume)):
            raise ValueError(f"volume must be positive, got {volume}")
        if np.any(inertia <= 0.0):
            raise ValueError(f"principal moments must be positive, got {inertia}")
        ext = float(np.max(np.linalg.norm(offsets, axis=1) + radii))
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "inertia_unit_density", inertia)
        object.__setattr__(self, "volume", volume)
        object.__setattr__(self, "extent", ext if self.extent is None else float(self.extent))

    # ------------------------------------------------------------------ info
    @property
    def n_spheres(self) -> int:
        """Number of member spheres k."""
        return int(self.radii.shape[0])

    @property
    def min_radius(self) -> float:
        """Smallest member radius (m); sets the contact time scale."""
        return float(self.radii.min())

    @property
    def max_radius(self) -> float:
        """Largest member radius (m); sets the neighbour-grid cell size."""
        return float(self.radii.max())

    @property
    def equivalent_radius(self) -> float:
        """Radius of the sphere of equal volume, ``(3V/4π)^{1/3}`` (m)."""
        return float((3.0 * self.volume / (4.0 * np.pi)) ** (1.0 / 3.0))

    @property
    def inscribed_margin(self) -> float:
        """Radius of a ball about the COM certainly inside the body (m).

        ``max_i(r_i − |offset_i|)`` clipped at 0: the COM lies inside member
        sphere i with this clearance. Used to shrink the COM sampling region
        during insertion (any valid COM is at least this far from the wall).
        """
        return float(max(0.0, np.max(self.radii - np.linalg.norm(self.offsets, axis=1))))

    # -------------------------------------------------------------- physics
    def mass(self, density: float) -> float:
        """Body mass (kg) for a material density ``density`` (kg/m³)."""
        return float(density) * self.volume

    def inertia(self, density: float) -> np.ndarray:
        """Principal moments of inertia (kg·m²) for ``density`` (kg/m³)."""
        return float(density) * np.array(self.inertia_unit_density)

    def scaled(self, s: float) -> "ClumpTemplate":
        """Geometrically similar template scaled by the length factor ``s``.

        Lengths × s, volume × s³, inertia per unit density × s⁵ (docs/physics.md §4:
        coarse-grained particles of radius R = s·R0).
        """
        s = float(s)
        if not s > 0.0:
            raise ValueError(f"scale factor must be positive, got {s}")
        return ClumpTemplate(
            name=self.name,
            offsets=self.offsets * s,
            radii=self.radii * s,
            volume=self.volume * s**3,
            inertia_unit_density=self.inertia_unit_density * s**5,
            extent=self.extent * s,
        )

    def __repr__(self) -> str:  # short, readable
        return (
            f"ClumpTemplate(name={self.name!r}, k={self.n_spheres}, "
            f"volume={self.volume:.6g} m^3, extent={self.extent:.6g} m, "
            f"inertia/rho={np.array2string(self.inertia_unit_density, precision=6)} m^5)"
        )


# ---------------------------------------------------------------- spheres
def sphere_template(radius: float, name: str = "sphere") -> ClumpTemplate:
    """Single sphere of ``radius`` (m): V = 4/3 π R³, I/ρ = 2/5 V R² (m⁵)."""
    r = float(radius)
    if not r > 0.0:
        raise ValueError(f"radius must be positive, got {radius}")
    v = 4.0 / 3.0 * np.pi * r**3
    i = 0.4 * v * r * r
    return ClumpTemplate(name, np.zeros((1, 3)), np.array([r]), v, np.full(3, i))


# ----------------------------------------------------- two equal spheres
def _cap_moments(r: float, a: float):
    """Closed-form moments of the spherical cap ``{|p| ≤ r, x ≥ a}``, |a| ≤ r.

    Unit density, about the sphere centre, axis along x. Returns
    ``(V, M1, M2, Ixx)`` with V = ∫dV, M1 = ∫x dV, M2 = ∫x² dV and the axial
    moment Ixx = ∫(y² + z²) dV (slices are discs of radius² r² − x²).
    """
    V = np.pi * (2.0 * r**3 / 3.0 - r * r * a + a**3 / 3.0)
    M1 = np.pi * (r * r - a * a) ** 2 / 4.0
    M2 = np.pi * (2.0 * r**5 / 15.0 - r * r * a**3 / 3.0 + a**5 / 5.0)
    Ixx = 0.5 * np.pi * (8.0 * r**5 / 15.0 - r**4 * a + 2.0 * r * r * a**3 / 3.0 - a**5 / 5.0)
    return V, M1, M2, Ixx


def _lens_volume(r: float, s: float) -> float:
    """Lens volume of two spheres of radius r, centres s apart (docs/physics.md §1)."""
    if s >= 2.0 * r:
        return 0.0
    return np.pi * (4.0 * r + s) * (2.0 * r - s) ** 2 / 12.0


def _two_sphere_union(r: float, s: float):
    """Volume, axial and transverse moments (unit density) of the union of two
    spheres of radius ``r`` with centres at x = ±s/2 (COM at the origin).

    union = sphere A + sphere B − lens. The lens is split by the plane x = 0
    into two caps, each a cap of one sphere cut at distance a = s/2 from its
    centre; its moments come from :func:`_cap_moments` and the parallel-axis
    shift x' = x − a to the union COM.
    """
    r = float(r)
    s = float(s)
    a = 0.5 * s
    vs = 4.0 / 3.0 * np.pi * r**3
    ixx = 2.0 * 0.4 * vs * r * r
    iyy = 2.0 * (0.4 * vs * r * r + vs * a * a)
    vol = 2.0 * vs
    if s < 2.0 * r:
        Vc, M1, M2, Ixc = _cap_moments(r, a)
        x2 = M2 - 2.0 * a * M1 + a * a * Vc  # ∫ x'² dV about the lens centre
        vol -= 2.0 * Vc
        ixx -= 2.0 * Ixc
        iyy -= 2.0 * (x2 + 0.5 * Ixc)
    return vol, ixx, iyy


def paired_sphere_template(diameter: float, spacing_ratio: float = 0.5,
                           name: str = "paired") -> ClumpTemplate:
    """The study's paired sphere (docs/physics.md §1), analytic.

    Two spheres of diameter ``diameter`` = d (m) with centres
    ``spacing_ratio · d`` apart (default d/2, total length 1.5 d, aspect ratio
    1.5) along the body x axis. Volume ``2·πd³/6 − π(4r+s)(2r−s)²/12`` =
    0.88358 d³ for the default spacing; principal moments per unit density
    (m⁵): axial about x, transverse about y = z, from the exact union
    (two spheres minus the lens; see :func:`_two_sphere_union`).
    """
    d = float(diameter)
    if not d > 0.0:
        raise ValueError(f"diameter must be positive, got {diameter}")
    if not spacing_ratio >= 0.0:
        raise ValueError(f"spacing_ratio must be >= 0, got {spacing_ratio}")
    r = 0.5 * d
    s = float(spacing_ratio) * d
    vol, ixx, iyy = _two_sphere_union(r, s)
    offsets = np.array([[-0.5 * s, 0.0, 0.0], [0.5 * s, 0.0, 0.0]])
    return ClumpTemplate(name, offsets, np.array([r, r]), vol, np.array([ixx, iyy, iyy]))


# ------------------------------------------------------- general clumps
@njit(cache=True)
def _overcount_moments(c, r, y0, z0, h, ny, nz):
    """Integrate the over-count ``(N − 1)_+`` moments on lines parallel to x.

    c (k, 3) sphere centres, r (k,) radii; midpoint grid of ny × nz lines at
    y = y0 + (j + 1/2) h, z = z0 + (l + 1/2) h. Returns the 10 moments
    [1, x, y, z, xx, yy, zz, xy, xz, yz] of the over-counted volume.
    """
    k = r.shape[0]
    out = np.zeros(10)
    lo = np.empty(k)
    hi = np.empty(k)
    dA = h * h
    for j in range(ny):
        y = y0 + (j + 0.5) * h
        for l in range(nz):
            z = z0 + (l + 0.5) * h
            m = 0
            sL = 0.0
            sX1 = 0.0
            sX2 = 0.0
            for i in range(k):
                dy = y - c[i, 1]
                dz = z - c[i, 2]
                w2 = r[i] * r[i] - dy * dy - dz * dz
                if w2 > 0.0:
                    w = np.sqrt(w2)
                    a = c[i, 0] - w
                    b = c[i, 0] + w
                    # insertion sort by lower end
                    p = m
                    while p > 0 and lo[p - 1] > a:
                        lo[p] = lo[p - 1]
                        hi[p] = hi[p - 1]
                        p -= 1
                    lo[p] = a
                    hi[p] = b
                    m += 1
                    sL += b - a
                    sX1 += 0.5 * (b * b - a * a)
                    sX2 += (b * b * b - a * a * a) / 3.0
            if m < 2:
                continue
            # merged union of the chords
            uL = 0.0
            uX1 = 0.0
            uX2 = 0.0
            ca = lo[0]
            cb = hi[0]
            for p in range(1, m):
                if lo[p] <= cb:
                    if hi[p] > cb:
                        cb = hi[p]
                else:
                    uL += cb - ca
                    uX1 += 0.5 * (cb * cb - ca * ca)
                    uX2 += (cb * cb * cb - ca * ca * ca) / 3.0
                    ca = lo[p]
                    cb = hi[p]
            uL += cb - ca
            uX1 += 0.5 * (cb * cb - ca * ca)
            uX2 += (cb * cb * cb - ca * ca * ca) / 3.0
            dL = (sL - uL) * dA
            dX1 = (sX1 - uX1) * dA
            dX2 = (sX2 - uX2) * dA
            if dL == 0.0 and dX1 == 0.0 and dX2 == 0.0:
                continue
            out[0] += dL
            out[1] += dX1
            out[2] += y * dL
            out[3] += z * dL
            out[4] += dX2
            out[5] += y * y * dL
            out[6] += z * z * dL
            out[7] += y * dX1
            out[8] += z * dX1
            out[9] += y * z * dL
    return out


def _union_moments(offsets: np.ndarray, radii: np.ndarray, resolution: int):
    """Volume, first moment (3,) and second moment tensor (3, 3) of the union
    of spheres (unit density, about the origin of ``offsets``)."""
    vol_i = 4.0 / 3.0 * np.pi * radii**3
    V = vol_i.sum()
    S1 = (vol_i[:, None] * offsets).sum(axis=0)
    S2 = np.einsum("i,ij,ik->jk", vol_i, offsets, offsets) + np.eye(3) * np.sum(vol_i * radii**2) / 5.0

    # bounding box (y, z) of all pairwise overlaps
    k = radii.shape[0]
    ylo = zlo = np.inf
    yhi = zhi = -np.inf
    for i in range(k):
        for j in range(i + 1, k):
            dist = np.linalg.norm(offsets[i] - offsets[j])
            if dist < radii[i] + radii[j]:
                lo = np.maximum(offsets[i, 1:] - radii[i], offsets[j, 1:] - radii[j])
                hi = np.minimum(offsets[i, 1:] + radii[i], offsets[j, 1:] + radii[j])
                ylo, zlo = min(ylo, lo[0]), min(zlo, lo[1])
                yhi, zhi = max(yhi, hi[0]), max(zhi, hi[1])
    if not np.isfinite(ylo):  # no overlaps: exact sums
        return V, S1, S2
    side = max(yhi - ylo, zhi - zlo)
    h = side / int(resolution)
    ny = max(1, int(np.ceil((yhi - ylo) / h)))
    nz = max(1, int(np.ceil((zhi - zlo) / h)))
    # centre the (slightly enlarged) grid on the box
    y0 = 0.5 * (ylo + yhi) - 0.5 * ny * h
    z0 = 0.5 * (zlo + zhi) - 0.5 * nz * h
    oc = _overcount_moments(np.ascontiguousarray(offsets), np.ascontiguousarray(radii),
                            y0, z0, h, ny, nz)
    V -= oc[0]
    S1 = S1 - oc[1:4]
    xx, yy, zz, xy, xz, yz = oc[4:]
    S2 = S2 - np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    return V, S1, S2


def clump_template(offsets, radii, name: str = "clump", resolution: int = 1500,
                   return_frame: bool = False):
    """Template of a general multi-sphere clump (docs/physics.md §1).

    Parameters
    ----------
    offsets : array (k, 3)
        Member sphere centres in any frame (m).
    radii : array (k,) or float
        Member radii (m).
    name : str
        Template label.
    resolution : int
        Grid lines across the longest side of the overlap region's (y, z)
        bounding box (see the module docstring). 1500 gives ~1e-6 relative
        accuracy for typical overlaps and runs in well under a second for
        k ≤ 10.
    return_frame : bool
        Also return ``(com, R)``: the COM in the input frame (m) and the
        proper rotation matrix R (columns = principal axes in the input
        frame) with ``input_point = com + R @ body_offset``. The orientation
        quaternion reproducing the input placement is
        ``matrix_to_quat(R)``.

    The union volume, COM and inertia tensor (overlaps counted once) are
    computed as exact sphere sums minus a numerically integrated over-count;
    the tensor is diagonalised (ascending moments along body x, y, z; axes
    made right-handed) and the offsets are expressed in that frame.
    """
    radii = np.asarray(radii, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    if radii.ndim == 0:
        radii = np.full(offsets.shape[0], float(radii))
    radii = radii.reshape(-1)
    if radii.shape[0] != offsets.shape[0]:
        raise ValueError(f"{offsets.shape[0]} offsets but {radii.shape[0]} radii")
    if np.any(radii <= 0.0):
        raise ValueError("radii must be positive")
    # integrate about the bounding-box centre to limit cancellation
    shift = 0.5 * ((offsets - radii[:, None]).min(axis=0) + (offsets + radii[:, None]).max(axis=0))
    local = offsets - shift
    V, S1, S2 = _union_moments(local, radii, resolution)
    com_local = S1 / V
    C = S2 - V * np.outer(com_local, com_local)  # central second moments
    J = np.trace(C) * np.eye(3) - C  # inertia tensor / density
    J = 0.5 * (J + J.T)
    off = np.abs(J) < 1e-13 * np.trace(J)
    J[off & ~np.eye(3, dtype=bool)] = 0.0  # scrub quadrature noise
    moments, R = np.linalg.eigh(J)  # ascending
    # deterministic signs: largest component of each axis positive, then
    # make the frame right-handed by flipping the third axis if needed
    for c in range(3):
        if R[np.argmax(np.abs(R[:, c])), c] < 0.0:
            R[:, c] = -R[:, c]
    if np.linalg.det(R) < 0.0:
        R[:, 2] = -R[:, 2]
    body = (local - com_local) @ R
    body[np.abs(body) < 1e-15 * max(1.0, np.abs(body).max())] = 0.0
    tmpl = ClumpTemplate(name, body, radii, V, moments)
    if return_frame:
        return tmpl, com_local + shift, R
    return tmpl


# ------------------------------------------------------------- placement
@njit(cache=True)
def _world_spheres_kernel(com, quat, scales, offsets, radii):
    n = com.shape[0]
    k = radii.shape[0]
    pos = np.empty((n * k, 3))
    rad = np.empty(n * k)
    body = np.empty(n * k, dtype=np.int64)
    for b in range(n):
        R = quat_to_matrix(quat[b])
        s = scales[b]
        for j in range(k):
            i = b * k + j
            for a in range(3):
                pos[i, a] = com[b, a] + s * (R[a, 0] * offsets[j, 0] + R[a, 1] * offsets[j, 1]
                                             + R[a, 2] * offsets[j, 2])
            rad[i] = s * radii[j]
            body[i] = b
    return pos, rad, body


def world_spheres(template: ClumpTemplate, com, quat, scales=None):
    """World positions of all member spheres of n bodies of one template.

    ``com`` (n, 3) body COM positions (m), ``quat`` (n, 4) orientations
    (w, x, y, z, body → world), ``scales`` (n,) optional per-body length
    factors. Returns ``(pos (n·k, 3) m, radius (n·k,) m, body (n·k,) int)``,
    body-major (the k members of body b are rows b·k … b·k + k − 1).
    """
    com = np.ascontiguousarray(com, dtype=np.float64).reshape(-1, 3)
    quat = np.ascontiguousarray(quat, dtype=np.float64).reshape(-1, 4)
    n = com.shape[0]
    if quat.shape[0] != n:
        raise ValueError(f"{n} positions but {quat.shape[0]} quaternions")
    sc = np.ones(n) if scales is None else np.ascontiguousarray(scales, dtype=np.float64).reshape(n)
    return _world_spheres_kernel(com, quat, sc, np.ascontiguousarray(template.offsets),
                                 np.ascontiguousarray(template.radii))
