"""Random "rainfall" insertion of bodies into a region (docs/physics.md §6.1 step 1).

Bodies (spheres or multi-sphere clumps, :class:`~pardem.particles.shapes.ClumpTemplate`)
are placed one after another by random sequential addition (RSA): a
candidate COM is drawn uniformly in the region, an orientation uniformly on
SO(3) (Shoemake), and the candidate is accepted when every member sphere lies
fully inside the region and no member sphere comes closer than
``r_a + r_b + gap`` to an existing sphere or to a sphere placed earlier.
The inserted bodies then fall under gravity and settle (done elsewhere).

Implementation notes
--------------------
* Overlap checks use a uniform cell grid (linked cell lists, numba) over the
  region's bounding box padded by one cell; the cell edge is at least the
  largest possible contact distance ``2 r_max + gap``, so only the 27 cells
  around a member sphere are searched. Spheres outside the padded box are
  clamped into the border cells, which keeps the search exact.
* Candidates are generated in NumPy batches from the caller's generator and
  consumed in order by the jitted kernel, so the result is a deterministic
  function of the generator state and the arguments.
* COMs are drawn uniformly in the region shrunk by the body's inscribed margin
  (:attr:`ClumpTemplate.inscribed_margin`, × the smallest scale). No valid COM
  lies in the discarded shell, so this is exactly uniform sampling followed by
  rejection, only cheaper.
* ``gap`` applies between particles only; containment in the region is
  strict (sphere fully inside, touching the boundary allowed).

Packing limit (documented choice)
---------------------------------
RSA of equal spheres saturates at a solid fraction of ≈ 0.384 in an unbounded
domain (lower in a bounded one: the wall excludes a shell), and the
attempts needed diverge well before that. Near-spherical clumps (the
aspect-1.5 pair) and mild polydispersity raise the RSA limit by a few
hundredths at most. A request whose total body volume exceeds
``MAX_SOLID_FRACTION = 0.45`` of the region volume can therefore never
succeed and is refused at once; requests between ≈ 0.3 and 0.45 are tried and
fail with :class:`InsertionError` when the attempt budget runs out. For a
rainfall fill, insert at ≲ 0.25 in a region taller than the settled bed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .particles.quaternion import quat_to_matrix, random_unit_quaternions
from .particles.shapes import ClumpTemplate

__all__ = [
    "InsertionError",
    "BoxRegion",
    "CylinderRegion",
    "insert_random",
    "radius_scales",
    "MAX_SOLID_FRACTION",
]

#: Largest requested solid fraction (body volume / region volume) that
#: :func:`insert_random` attempts; see the module docstring.
MAX_SOLID_FRACTION = 0.45

_BOX = 0
_CYL = 1


class InsertionError(ValueError):
    """The requested bodies do not fit in the insertion region."""


def _vec3(v, name):
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got {v!r}")
    return tuple(float(x) for x in a)


def _fmt(t):
    return "(" + ", ".join(f"{x:.6g}" for x in t) + ")"


@dataclass(frozen=True)
class BoxRegion:
    """Axis-aligned box ``lo ≤ x ≤ hi`` (m)."""

    lo: tuple
    hi: tuple

    def __post_init__(self):
        lo = _vec3(self.lo, "lo")
        hi = _vec3(self.hi, "hi")
        if any(h <= l for l, h in zip(lo, hi)):
            raise ValueError(f"BoxRegion needs lo < hi on every axis, got lo={lo}, hi={hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @property
    def volume(self) -> float:
        """Region volume (m³)."""
        return float(np.prod(np.subtract(self.hi, self.lo)))

    def contains_sphere(self, centre, r):
        """True where the sphere(s) ``centre (3,) or (n, 3)``, radius ``r`` lie
        fully inside the box (touching allowed)."""
        c = np.asarray(centre, dtype=np.float64)
        r = np.asarray(r, dtype=np.float64)[..., None] if np.ndim(r) else float(r)
        lo = np.asarray(self.lo)
        hi = np.asarray(self.hi)
        return np.all((c - r >= lo) & (c + r <= hi), axis=-1)

    def bounds(self):
        """Bounding box ``(lo (3,), hi (3,))`` (m)."""
        return np.array(self.lo), np.array(self.hi)

    def _sample(self, rng, n, margin):
        lo = np.asarray(self.lo) + margin
        hi = np.asarray(self.hi) - margin
        if np.any(hi < lo):
            return None
        return lo + (hi - lo) * rng.random((n, 3))

    def _params(self):
        return _BOX, np.array(self.lo + self.hi)

    def __str__(self):
        return f"BoxRegion(lo={_fmt(self.lo)}, hi={_fmt(self.hi)})"


@dataclass(frozen=True)
class CylinderRegion:
    """Upright circular cylinder (axis along z): ``|xy − center_xy| ≤ radius``,
    ``z_lo ≤ z ≤ z_hi`` (m)."""

    center_xy: tuple
    radius: float
    z_lo: float
    z_hi: float

    def __post_init__(self):
        c = np.asarray(self.center_xy, dtype=np.float64).reshape(-1)
        if c.shape != (2,):
            raise ValueError(f"center_xy must be a 2-vector, got {self.center_xy!r}")
        object.__setattr__(self, "center_xy", (float(c[0]), float(c[1])))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "z_lo", float(self.z_lo))
        object.__setattr__(self, "z_hi", float(self.z_hi))
        if not self.radius > 0.0 or not self.z_hi > self.z_lo:
            raise ValueError(f"CylinderRegion needs radius > 0 and z_hi > z_lo, got {self}")

    @property
    def volume(self) -> float:
        """Region volume π R² (z_hi − z_lo) (m³)."""
        return float(np.pi * self.radius**2 * (self.z_hi - self.z_lo))

    def contains_sphere(self, centre, r):
        """True where the sphere(s) ``centre (3,) or (n, 3)``, radius ``r`` lie
        fully inside the cylinder (touching allowed)."""
        c = np.asarray(centre, dtype=np.float64)
        r = np.asarray(r, dtype=np.float64)
        rho = np.hypot(c[..., 0] - self.center_xy[0], c[..., 1] - self.center_xy[1])
        return ((rho + r <= self.radius) & (c[..., 2] - r >= self.z_lo)
                & (c[..., 2] + r <= self.z_hi))

    def bounds(self):
        """Bounding box ``(lo (3,), hi (3,))`` (m)."""
        cx, cy = self.center_xy
        R = self.radius
        return np.array([cx - R, cy - R, self.z_lo]), np.array([cx + R, cy + R, self.z_hi])

    def _sample(self, rng, n, margin):
        R = self.radius - margin
        zl = self.z_lo + margin
        zh = self.z_hi - margin
        if R < 0.0 or zh < zl:
            return None
        u = rng.random((n, 3))
        rho = R * np.sqrt(u[:, 0])
        th = 2.0 * np.pi * u[:, 1]
        out = np.empty((n, 3))
        out[:, 0] = self.center_xy[0] + rho * np.cos(th)
        out[:, 1] = self.center_xy[1] + rho * np.sin(th)
        out[:, 2] = zl + (zh - zl) * u[:, 2]
        return out

    def _params(self):
        return _CYL, np.array([self.center_xy[0], self.center_xy[1], self.radius,
                               self.z_lo, self.z_hi, 0.0])

    def __str__(self):
        return (f"CylinderRegion(center_xy={_fmt(self.center_xy)}, radius={self.radius:.6g}, "
                f"z_lo={self.z_lo:.6g}, z_hi={self.z_hi:.6g})")


# ------------------------------------------------------------ numba kernels
@njit(cache=True)
def _cell_of(p, grid_lo, inv_cell, dims):
    c = np.empty(3, dtype=np.int64)
    for a in range(3):
        i = int(np.floor((p[a] - grid_lo[a]) * inv_cell))
        if i < 0:
            i = 0
        elif i >= dims[a]:
            i = dims[a] - 1
        c[a] = i
    return c


@njit(cache=True)
def _grid_add(idx, p, grid_lo, inv_cell, dims, head, nxt):
    c = _cell_of(p, grid_lo, inv_cell, dims)
    cell = (c[0] * dims[1] + c[1]) * dims[2] + c[2]
    nxt[idx] = head[cell]
    head[cell] = idx


@njit(cache=True)
def _inside(kind, prm, p, r):
    if kind == 0:
        for a in range(3):
            if p[a] - r < prm[a] or p[a] + r > prm[3 + a]:
                return False
        return True
    dx = p[0] - prm[0]
    dy = p[1] - prm[1]
    R = prm[2] - r
    if R < 0.0:
        return False
    if dx * dx + dy * dy > R * R:
        return False
    return p[2] - r >= prm[3] and p[2] + r <= prm[4]


@njit(cache=True)
def _place_batch(cand_com, cand_q, n_placed, count, scales, offsets, radii, gap,
                 kind, prm, grid_lo, inv_cell, dims, head, nxt, sph_pos, sph_rad,
                 n_sph, out_com, out_q):
    """Consume candidates in order; return (n_placed, n_sph, n_used)."""
    k = radii.shape[0]
    mem = np.empty((k, 3))
    mr = np.empty(k)
    used = 0
    for c in range(cand_com.shape[0]):
        if n_placed >= count:
            break
        used += 1
        s = scales[n_placed]
        R = quat_to_matrix(cand_q[c])
        ok = True
        for j in range(k):
            for a in range(3):
                mem[j, a] = cand_com[c, a] + s * (R[a, 0] * offsets[j, 0] + R[a, 1] * offsets[j, 1]
                                                  + R[a, 2] * offsets[j, 2])
            mr[j] = s * radii[j]
            if not _inside(kind, prm, mem[j], mr[j]):
                ok = False
                break
        if not ok:
            continue
        for j in range(k):
            cc = _cell_of(mem[j], grid_lo, inv_cell, dims)
            for ix in range(max(cc[0] - 1, 0), min(cc[0] + 2, dims[0])):
                for iy in range(max(cc[1] - 1, 0), min(cc[1] + 2, dims[1])):
                    for iz in range(max(cc[2] - 1, 0), min(cc[2] + 2, dims[2])):
                        q = head[(ix * dims[1] + iy) * dims[2] + iz]
                        while q >= 0:
                            lim = mr[j] + sph_rad[q] + gap
                            d0 = mem[j, 0] - sph_pos[q, 0]
                            d1 = mem[j, 1] - sph_pos[q, 1]
                            d2 = mem[j, 2] - sph_pos[q, 2]
                            if d0 * d0 + d1 * d1 + d2 * d2 < lim * lim:
                                ok = False
                                break
                            q = nxt[q]
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                break
        if not ok:
            continue
        for j in range(k):
            for a in range(3):
                sph_pos[n_sph, a] = mem[j, a]
            sph_rad[n_sph] = mr[j]
            _grid_add(n_sph, mem[j], grid_lo, inv_cell, dims, head, nxt)
            n_sph += 1
        for a in range(3):
            out_com[n_placed, a] = cand_com[c, a]
        for a in range(4):
            out_q[n_placed, a] = cand_q[c, a]
        n_placed += 1
    return n_placed, n_sph, used


# -------------------------------------------------------------- public API
_MAX_CELLS = 8_000_000


def insert_random(rng: np.random.Generator, region, template: ClumpTemplate, count: int,
                  existing_pos=None, existing_radius=None, scales=None, gap: float = 0.0,
                  max_attempts: int | None = None,
                  max_solid_fraction: float = MAX_SOLID_FRACTION):
    """Random sequential insertion of ``count`` bodies (docs/physics.md §6.1 step 1).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness; the result is deterministic for a given state.
    region : BoxRegion or CylinderRegion
        Every member sphere of every body is placed fully inside it.
    template : ClumpTemplate
        Body shape (principal frame, COM at the origin).
    count : int
        Number of bodies to place.
    existing_pos : array (m, 3), optional
        Centres of spheres already present (m), e.g. a settled bed or a
        previous insertion, to be avoided.
    existing_radius : float or array (m,), optional
        Radii of the existing spheres (m); required with ``existing_pos``.
    scales : array (count,), optional
        Length scale of body b relative to the template (offsets and radii ×
        scales[b]), for polydispersity; see :func:`radius_scales`.
    gap : float
        Extra clearance between particle surfaces (m); not applied to the
        region boundary.
    max_attempts : int, optional
        Total number of candidates tried before giving up; default
        ``200·count + 10 000``.
    max_solid_fraction : float
        Up-front refusal threshold on ``Σ body volume / region volume``
        (default :data:`MAX_SOLID_FRACTION` = 0.45; see the module docstring).

    Returns
    -------
    com : ndarray (count, 3)
        Body COM positions (m), in placement order.
    quat : ndarray (count, 4)
        Orientations (w, x, y, z), body → world, uniform on SO(3) before the
        containment/overlap rejection.

    Raises
    ------
    InsertionError
        If the requested solid fraction exceeds ``max_solid_fraction`` or if
        fewer than ``count`` bodies fit within the attempt budget.
    """
    count = int(count)
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    gap = float(gap)
    if gap < 0.0:
        raise ValueError(f"gap must be >= 0, got {gap}")
    if scales is None:
        sc = np.ones(count)
    else:
        sc = np.ascontiguousarray(scales, dtype=np.float64).reshape(-1)
        if sc.shape[0] != count:
            raise ValueError(f"scales has {sc.shape[0]} entries for {count} bodies")
        if np.any(~(sc > 0.0)):
            raise ValueError("scales must be positive")
    com = np.empty((count, 3))
    quat = np.empty((count, 4))
    if count == 0:
        return com, quat

    requested = template.volume * float(np.sum(sc**3)) / region.volume

    def fail(placed):
        got = template.volume * float(np.sum(sc[:placed] ** 3)) / region.volume
        return InsertionError(
            f"insertion region too small: placed {placed} of {count} bodies of "
            f"{template.name!r} in {region} (solid fraction {got:.2f} reached, "
            f"{requested:.2f} requested); enlarge the region or reduce the count")

    if requested > max_solid_fraction:
        raise InsertionError(
            f"insertion region too small: {count} bodies of {template.name!r} in {region} "
            f"need solid fraction {requested:.2f} > {max_solid_fraction:.2f} (random "
            f"sequential addition saturates near 0.38); enlarge the region or reduce the count")

    # existing spheres
    if existing_pos is None:
        ex_pos = np.empty((0, 3))
        ex_rad = np.empty(0)
    else:
        ex_pos = np.ascontiguousarray(existing_pos, dtype=np.float64).reshape(-1, 3)
        if existing_radius is None:
            raise ValueError("existing_radius is required with existing_pos")
        ex_rad = np.broadcast_to(np.asarray(existing_radius, dtype=np.float64),
                                 (ex_pos.shape[0],)).copy()

    offsets = np.ascontiguousarray(template.offsets)
    radii = np.ascontiguousarray(template.radii)
    r_new = float(radii.max() * sc.max())
    lo, hi = region.bounds()
    # keep only existing spheres that can reach into the region
    if ex_pos.shape[0]:
        reach = ex_rad + r_new + gap
        keep = np.all((ex_pos > lo - reach[:, None]) & (ex_pos < hi + reach[:, None]), axis=1)
        ex_pos, ex_rad = ex_pos[keep], ex_rad[keep]
    r_ex = float(ex_rad.max()) if ex_rad.shape[0] else 0.0
    cell = max(2.0 * r_new, r_new + r_ex) + gap
    span = hi - lo
    while np.prod(np.ceil(span / cell) + 2) > _MAX_CELLS:
        cell *= 1.25
    dims = (np.ceil(span / cell).astype(np.int64) + 2)
    grid_lo = lo - cell
    inv_cell = 1.0 / cell

    k = radii.shape[0]
    n_cap = ex_pos.shape[0] + count * k
    sph_pos = np.empty((n_cap, 3))
    sph_rad = np.empty(n_cap)
    sph_pos[: ex_pos.shape[0]] = ex_pos
    sph_rad[: ex_pos.shape[0]] = ex_rad
    head = np.full(int(np.prod(dims)), -1, dtype=np.int64)
    nxt = np.full(n_cap, -1, dtype=np.int64)
    for i in range(ex_pos.shape[0]):
        _grid_add(i, ex_pos[i], grid_lo, inv_cell, dims, head, nxt)

    kind, prm = region._params()
    margin = template.inscribed_margin * float(sc.min())
    budget = 200 * count + 10_000 if max_attempts is None else int(max_attempts)
    n_placed = 0
    n_sph = ex_pos.shape[0]
    attempts = 0
    while n_placed < count and attempts < budget:
        nb = int(min(budget - attempts, max(1024, 4 * (count - n_placed))))
        cand = region._sample(rng, nb, margin)
        if cand is None:  # region thinner than the body
            raise fail(0)
        cq = random_unit_quaternions(rng, nb)
        n_placed, n_sph, used = _place_batch(
            cand, cq, n_placed, count, sc, offsets, radii, gap, kind, prm, grid_lo,
            inv_cell, dims, head, nxt, sph_pos, sph_rad, n_sph, com, quat)
        attempts += used
    if n_placed < count:
        raise fail(n_placed)
    return com, quat


def morton_order(pos, lo, hi, bits=10) -> np.ndarray:
    """Permutation ordering points along a Morton (z-order) curve of the box ``lo``..``hi`` (m).

    Inserted bodies get their global ids in this order, so bodies near each other in space sit near
    each other in the arrays (sorted by global id): the pair loop then reads memory in a near-
    sequential way instead of at random (ARCHITECTURE.md, "Body store")."""
    pos = np.asarray(pos, dtype=float).reshape(-1, 3)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    ext = np.maximum(hi - lo, 1e-300)
    q = np.clip(((pos - lo) / ext * (1 << bits)).astype(np.int64), 0, (1 << bits) - 1)
    code = np.zeros(pos.shape[0], np.int64)
    for b in range(bits):
        for ax in range(3):
            code |= ((q[:, ax] >> b) & 1) << (3 * b + ax)
    return np.argsort(code, kind="stable")


def radius_scales(rng: np.random.Generator, n: int, distribution=None) -> np.ndarray:
    """Per-body length scale factors relative to a template (docs/physics.md §1 polydispersity).

    ``distribution``:

    * ``None`` or ``{"kind": "monodisperse"}`` → ones;
    * ``{"kind": "uniform", "min": a, "max": b}`` → U[a, b];
    * ``{"kind": "lognormal", "median": m, "sigma": σ}`` → ``m·exp(σ·N(0,1))``
      (σ of ln s), optionally truncated to ``["min", "max"]`` by redrawing.

    Returns an array (n,) of positive factors; apply them to radii and offsets
    (``template.scaled(s)`` gives the matching mass and inertia).
    """
    n = int(n)
    if distribution is None:
        return np.ones(n)
    kind = str(distribution.get("kind", "")).lower()
    if kind in ("monodisperse", "constant", "none"):
        return np.full(n, float(distribution.get("value", 1.0)))
    if kind == "uniform":
        a = float(distribution["min"])
        b = float(distribution["max"])
        if not 0.0 < a <= b:
            raise ValueError(f"uniform scales need 0 < min <= max, got {distribution}")
        return rng.uniform(a, b, n)
    if kind == "lognormal":
        med = float(distribution.get("median", 1.0))
        sig = float(distribution["sigma"])
        lo = float(distribution.get("min", 0.0))
        hi = float(distribution.get("max", np.inf))
        if not (med > 0.0 and sig >= 0.0 and lo < hi):
            raise ValueError(f"invalid lognormal distribution {distribution}")
        out = med * np.exp(sig * rng.standard_normal(n))
        bad = (out < lo) | (out > hi)
        for _ in range(1000):
            if not bad.any():
                break
            out[bad] = med * np.exp(sig * rng.standard_normal(int(bad.sum())))
            bad = (out < lo) | (out > hi)
        if bad.any():
            raise ValueError(f"lognormal truncation [{lo}, {hi}] rejects almost every draw")
        return out
    raise ValueError(f"unknown radius distribution kind {distribution.get('kind')!r} "
                     "(expected 'uniform', 'lognormal' or 'monodisperse')")
