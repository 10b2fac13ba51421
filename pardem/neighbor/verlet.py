"""Verlet (skin) neighbour list for spherical contact elements.

All lengths are in metres (m). Contact elements are spheres; a rigid clump
body owns several member spheres, and members of the same body never
interact. Per-element arrays (M elements, arbitrary storage order):

* ``pos``    (M, 3) float64 -- world-frame sphere centres [m]
* ``radius`` (M,)   float64 -- sphere radii [m]
* ``body``   (M,)   int64   -- index of the owning body (clump members share it)
* ``gid``    (M,)   int64   -- unique global element id (not necessarily sorted)

Box: ``box_lo``/``box_hi`` (3,) float64 [m], ``periodic`` (3,) np.bool_.
On a periodic axis the period is ``L = box_hi - box_lo``; positions may lie a
little outside ``[lo, hi)`` (they are wrapped internally for binning only).
On a non-periodic axis elements may be anywhere, also outside the box: the
binning grid spans the elements' extent there (clamped into the end cells),
so no pair is ever missed; ``box_lo/box_hi`` only matter on periodic axes.

Pair list
---------
A pair ``(i, j)`` (element *indices*) is listed when ``body[i] != body[j]``,
``gid[i] < gid[j]`` and ``|pos[j] + shift*L - pos[i]| < radius[i] + radius[j]
+ skin``, where ``shift`` (int8 per axis, 0 on non-periodic axes) selects the
minimum periodic image of ``j`` seen from ``i``. The list is sorted
lexicographically by ``(gid[i], gid[j])``, so it does not depend on storage
order or on the number of MPI ranks; the same keys are used by
:func:`remap_history` to carry contact history (tangential spring, plastic
overlap, ...) across rebuilds. One image per pair requires, on every periodic
axis, ``L >= 2 * (2*max(radius) + skin)``; otherwise ``ValueError`` is raised.

Rebuild rule
------------
The list stays valid as long as no element has moved more than ``skin/2``
since the last build (then no two elements can have closed their gap by more
than ``skin``). :meth:`VerletList.needs_rebuild` checks exactly that; the
caller must also rebuild when the box, the radii or the element set change.

Capacity / overflow design (as in JAX-MD)
-----------------------------------------
The jitted kernel :func:`build_pairs` writes into *preallocated* output
arrays of capacity ``cap`` and never allocates them itself. It always returns
the true number of pairs; if that exceeds ``cap`` only the first ``cap`` are
written (overflow flag). :class:`VerletList` owns the buffers, grows them
(x1.25 plus a margin) and re-calls the kernel on overflow, so steady-state
rebuilds do not allocate.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "build_pairs",
    "build_pairs_ordered",
    "max_displacement_sq",
    "remap_history",
    "all_pairs_reference",
    "check_periodic_box",
    "VerletList",
]

_AXIS_NAMES = ("x", "y", "z")
# Relative safety margin on the cell width so that floating-point rounding in
# the cell index can never put two elements closer than the cut-off into
# non-adjacent cells.
_CELL_MARGIN = 1.0 + 1e-10

# element indices in a VerletList's pair arrays (4 B: a rank holds far fewer than 2^31 elements;
# 8 B less per listed pair than int64, ~35 B per particle in a dense bed with its headroom)
PAIR_INDEX = np.int32


@njit(cache=True)
def window_bins(pos, d, lo, length, width):
    """The occupied arc of periodic axis ``d`` when it leaves an empty arc of at least ``width``.

    The period ``[lo, lo + length)`` is cut into ``nb = floor(length / width)``
    bins (each at least ``width`` [m] wide, ``width`` being the cut-off with its
    rounding margin) and every element's wrapped coordinate marks its bin.
    Returns ``(nb, e)``: ``e`` is the first occupied bin after the longest run of
    empty bins (the window starts there and runs once round the period), or -1
    when no bin is empty (or ``nb < 3``): then the grid spans the period.

    No two elements within ``width`` of each other (minimum image) lie on
    opposite sides of an empty bin, so binning the unwrapped window
    (:func:`_window_coordinate`) as a non-periodic axis finds every pair, and
    the window is shorter than ``length - width``, so each pair once.
    """
    nb = np.int64(np.floor(length / width)) if width > 0.0 else np.int64(0)
    if nb < 3:
        return nb, np.int64(-1)
    occ = np.zeros(nb, np.bool_)
    for a in range(pos.shape[0]):
        occ[_wrapped_bin(pos[a, d], lo, length, nb)] = True
    best = 0
    best_end = -1
    run = 0
    first = -1
    for b in range(nb):                 # empty runs; one may wrap round the end
        if occ[b]:
            if first < 0:
                first = b
            if run > best:
                best = run
                best_end = b
            run = 0
        else:
            run += 1
    if first < 0:                       # no element (or all NaN)
        return nb, np.int64(-1)
    if run + first > best:              # the run through the end of the period
        best = run + first
        best_end = first
    if best == 0:
        return nb, np.int64(-1)
    return nb, np.int64(best_end)


@njit(cache=True)
def _wrapped_bin(x, lo, length, nb):
    """Bin of the wrapped coordinate ``x`` among ``nb`` equal bins of ``[lo, lo + length)``."""
    t = (x - lo) / length
    t = t - np.floor(t)
    b = np.int64(t * nb)
    if b >= nb:
        b = nb - 1
    if b < 0:                           # NaN
        b = 0
    return b


@njit(cache=True)
def _window_coordinate(x, lo, length, nb, e):
    """Coordinate [m] of ``x`` on the unwrapped window that starts at bin ``e`` (:func:`window_bins`)."""
    wf = np.floor((x - lo) / length)
    u = x - wf * length                 # in [lo, lo + length) up to rounding
    if _wrapped_bin(x, lo, length, nb) < e:
        u += length                     # the part of the window past the period's end
    return u


@njit(cache=True)
def build_pairs(pos, radius, body, gid, box_lo, box_hi, periodic, skin,
                pair_i, pair_j, pair_shift):
    """Cell-list construction of the gid-sorted Verlet pair list.

    Parameters
    ----------
    pos : (M, 3) float64      element centres [m]
    radius : (M,) float64     element radii [m] (>= 0)
    body : (M,) int64         owning body index; equal bodies never pair
    gid : (M,) int64          unique element global ids
    box_lo, box_hi : (3,) float64   box corners [m]
    periodic : (3,) bool      periodic axes
    skin : float              Verlet skin [m] (>= 0)
    pair_i, pair_j : (cap,) int64    output element indices (gid[i] < gid[j])
    pair_shift : (cap, 3) int8       output image of j: use pos[j] + shift*L

    Returns
    -------
    int
        The true number of pairs. Output is sorted by (gid[i], gid[j]); if
        the count exceeds ``cap`` only the first ``cap`` pairs are written.

    Raises ValueError if a periodic axis is shorter than 2*(2*max(radius)+skin)
    or an element lies more than 60 box lengths outside a periodic box.
    """
    order = np.argsort(gid)
    return build_pairs_ordered(pos, radius, body, order, box_lo, box_hi,
                               periodic, skin, pair_i, pair_j, pair_shift)


@njit(cache=True)
def build_pairs_ordered(pos, radius, body, order, box_lo, box_hi, periodic,
                        skin, pair_i, pair_j, pair_shift):
    """:func:`build_pairs` with ``order = argsort(gid)`` supplied by the caller.

    ``order`` (M,) int64 must be the permutation sorting the (unique) gids
    ascending; only the rank it defines is used. :class:`VerletList` caches it
    between builds (the gids rarely change), which saves the O(M log M) sort.
    """
    m = pos.shape[0]
    cap = pair_i.shape[0]
    if m == 0:
        return 0
    rmax = 0.0
    for a in range(m):
        if radius[a] > rmax:
            rmax = radius[a]
    cs = 2.0 * rmax + skin          # largest possible cut-off distance
    if not (cs > 0.0):
        return 0

    L = np.empty(3)
    for d in range(3):
        L[d] = box_hi[d] - box_lo[d]
        if periodic[d] and not (L[d] >= 2.0 * cs):
            if d == 0:
                raise ValueError("periodic box too small along axis 0 (x): "
                                 "need L >= 2*(2*max_radius + skin)")
            elif d == 1:
                raise ValueError("periodic box too small along axis 1 (y): "
                                 "need L >= 2*(2*max_radius + skin)")
            else:
                raise ValueError("periodic box too small along axis 2 (z): "
                                 "need L >= 2*(2*max_radius + skin)")

    # ---- grid: cell width >= cut-off; cap the total number of cells -------
    # Periodic axis: the grid spans the period [lo, hi), unless the elements
    # leave an empty arc of at least the cut-off on it (a rank's subdomain and
    # its ghost layer on a decomposed periodic axis): then it spans only the
    # occupied arc, unwrapped into one interval (``window_bins``). Non-periodic
    # axis: it spans the elements' extent (they may lie anywhere, also outside
    # the box), so nothing needs clamping except for rounding at the top end.
    glo = np.empty(3)
    gext = np.empty(3)
    windowed = np.zeros(3, np.bool_)
    wstart = np.zeros(3, np.int64)
    wbins = np.ones(3, np.int64)
    for d in range(3):
        if periodic[d]:
            nb, e = window_bins(pos, d, box_lo[d], L[d], cs * _CELL_MARGIN)
            if e >= 0:
                windowed[d] = True
                wstart[d] = e
                wbins[d] = nb
                mn = np.inf
                mx = -np.inf
                for a in range(m):
                    u = _window_coordinate(pos[a, d], box_lo[d], L[d], nb, e)
                    if u < mn:
                        mn = u
                    if u > mx:
                        mx = u
                glo[d] = mn
                gext[d] = mx - mn
            else:
                glo[d] = box_lo[d]
                gext[d] = L[d]
        else:
            mn = np.inf
            mx = -np.inf
            for a in range(m):
                x = pos[a, d]
                if x < mn:
                    mn = x
                if x > mx:
                    mx = x
            if not (mx >= mn):         # all NaN
                mn = 0.0
                mx = 0.0
            glo[d] = mn
            gext[d] = mx - mn
    ncell3 = np.empty(3, np.int64)
    inv_w = np.empty(3)
    limit = 4 * m + 64
    cw = cs * _CELL_MARGIN
    while True:
        total = 1
        for d in range(3):
            nf = 1.0
            if gext[d] > 0.0 and gext[d] < np.inf:
                nf = np.floor(gext[d] / cw)
            if not (nf >= 1.0):
                nf = 1.0
            if nf > 1048576.0:
                nf = 1048576.0
            ncell3[d] = np.int64(nf)
            total *= ncell3[d]
        if total <= limit:
            break
        cw *= 1.25
    for d in range(3):
        if gext[d] > 0.0 and gext[d] < np.inf:
            inv_w[d] = ncell3[d] / gext[d]
        else:
            inv_w[d] = 0.0
    nx = ncell3[0]
    ny = ncell3[1]
    nz = ncell3[2]
    ncell = nx * ny * nz

    # ---- bin every element ------------------------------------------------
    # ccoord: cell coordinates; wrap: periodic image index of the element
    # (pos = wrapped + wrap*L), 0 on non-periodic axes.
    # (small integer types: the build's temporaries are ~80 B per element instead of ~136 B)
    ccoord = np.empty((m, 3), np.int32)
    wrap = np.zeros((m, 3), np.int8)
    cell_of = np.empty(m, np.int64)
    any_wrap = False
    for a in range(m):
        for d in range(3):
            x = pos[a, d]
            if windowed[d]:
                # x = u + wf*L, u in the window (its binning coordinate)
                u = _window_coordinate(x, box_lo[d], L[d], wbins[d], wstart[d])
                wf = np.rint((x - u) / L[d])
                if wf != 0.0:
                    if abs(wf) > 60.0:
                        raise ValueError("element more than 60 box lengths "
                                         "outside a periodic box")
                    wrap[a, d] = np.int8(wf)
                    any_wrap = True
                x = u
            elif periodic[d]:
                wf = np.floor((x - box_lo[d]) / L[d])
                if wf != 0.0 and wf == wf:     # (NaN: never pairs)
                    if abs(wf) > 60.0:        # keeps the int8 shift in range
                        raise ValueError("element more than 60 box lengths "
                                         "outside a periodic box")
                    wrap[a, d] = np.int8(wf)
                    x = x - wf * L[d]
                    any_wrap = True
            t = (x - glo[d]) * inv_w[d]
            if not (t >= 0.0):        # also catches NaN
                c = 0
            elif t >= ncell3[d]:
                c = ncell3[d] - 1
            else:
                c = np.int64(t)
            ccoord[a, d] = c
        cell_of[a] = (ccoord[a, 0] * ny + ccoord[a, 1]) * nz + ccoord[a, 2]

    # counting sort into cells, filling in gid order => each cell rank-sorted;
    # cell-ordered copies of the data for memory locality
    cstart = np.zeros(ncell + 1, np.int64)
    for a in range(m):
        cstart[cell_of[a] + 1] += 1
    maxocc = 0
    for c in range(ncell):
        if cstart[c + 1] > maxocc:
            maxocc = cstart[c + 1]
        cstart[c + 1] += cstart[c]
    fill = cstart[:ncell].copy()
    # record layout (one or two cache lines per element):
    # sf[p] = (x, y, z, r); si[p] = (rank, body, index, wrap0, wrap1, wrap2)
    sf = np.empty((m, 4))
    si = np.empty((m, 6), np.int32)
    for k in range(m):
        a = order[k]
        c = cell_of[a]
        p = fill[c]
        fill[c] = p + 1
        sf[p, 0] = pos[a, 0]
        sf[p, 1] = pos[a, 1]
        sf[p, 2] = pos[a, 2]
        sf[p, 3] = radius[a]
        si[p, 0] = k
        si[p, 1] = body[a]
        si[p, 2] = a
        si[p, 3] = wrap[a, 0]
        si[p, 4] = wrap[a, 1]
        si[p, 5] = wrap[a, 2]

    # ---- work arrays (sized once) ------------------------------------------
    nbuf = 27 * maxocc + 1            # bound on the candidates of one element
    buf_key = np.empty(nbuf, np.int64)
    buf_p = np.empty(nbuf, np.int64)
    buf_code = np.empty(nbuf, np.int64)
    # Neighbour cells of an element, per axis, as <= 2 runs of contiguous
    # cells [run_lo, run_hi) with a common periodic image run_sh (so that no
    # cell is visited twice, and the 3 z-cells are mostly one memory range).
    run_lo = np.empty((3, 2), np.int64)
    run_hi = np.empty((3, 2), np.int64)
    run_sh = np.empty((3, 2), np.int64)
    nrun = np.empty(3, np.int64)
    # Image of j: on a periodic axis with >= 3 cells it follows from the cell
    # offset and the elements' wrap counts (this is exactly the minimum image
    # for every pair within the cut-off); with 1 or 2 cells the image is
    # computed per candidate as the minimum image (rint).
    # (a windowed axis has no image ambiguity: the image is the wrap difference)
    rint0 = periodic[0] and not windowed[0] and ncell3[0] < 3
    rint1 = periodic[1] and not windowed[1] and ncell3[1] < 3
    rint2 = periodic[2] and not windowed[2] and ncell3[2] < 3
    # fast path: no per-candidate image work (no element outside the
    # periodic box, no periodic axis with < 3 cells)
    fast = not (rint0 or rint1 or rint2 or any_wrap)
    L0 = L[0] if periodic[0] else 0.0
    L1 = L[1] if periodic[1] else 0.0
    L2 = L[2] if periodic[2] else 0.0

    npair = 0
    for k in range(m):
        i = order[k]
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ri = radius[i]
        bi = body[i]
        for d in range(3):
            nd = ncell3[d]
            c0 = ccoord[i, d]
            w = wrap[i, d]
            if periodic[d] and not windowed[d] and nd < 3:
                run_lo[d, 0] = 0          # whole axis; image from rint
                run_hi[d, 0] = nd
                run_sh[d, 0] = 0
                nrun[d] = 1
            elif periodic[d] and not windowed[d]:
                if c0 == 0:
                    run_lo[d, 0] = nd - 1
                    run_hi[d, 0] = nd
                    run_sh[d, 0] = w - 1
                    run_lo[d, 1] = 0
                    run_hi[d, 1] = 2
                    run_sh[d, 1] = w
                    nrun[d] = 2
                elif c0 == nd - 1:
                    run_lo[d, 0] = nd - 2
                    run_hi[d, 0] = nd
                    run_sh[d, 0] = w
                    run_lo[d, 1] = 0
                    run_hi[d, 1] = 1
                    run_sh[d, 1] = w + 1
                    nrun[d] = 2
                else:
                    run_lo[d, 0] = c0 - 1
                    run_hi[d, 0] = c0 + 2
                    run_sh[d, 0] = w
                    nrun[d] = 1
            else:
                # non-periodic, or windowed (image of j = wrap[i] - wrap[j])
                run_lo[d, 0] = c0 - 1 if c0 > 0 else 0
                run_hi[d, 0] = c0 + 2 if c0 + 2 < nd else nd
                run_sh[d, 0] = w
                nrun[d] = 1

        # Gather candidates: one within the cut-off is written to buffer slot
        # nbf, which advances (branch-free) only if rank and body allow it.
        # The image is packed into one int:
        # code = (s0+128)*65536 + (s1+128)*256 + (s2+128).
        nbf = 0
        for ra in range(nrun[0]):
            t0 = run_sh[0, ra]
            o0 = t0 * L0
            for cx in range(run_lo[0, ra], run_hi[0, ra]):
                for rb in range(nrun[1]):
                    t1 = run_sh[1, rb]
                    o1 = t1 * L1
                    for cy in range(run_lo[1, rb], run_hi[1, rb]):
                        base = (cx * ny + cy) * nz
                        for rc in range(nrun[2]):
                            t2 = run_sh[2, rc]
                            o2 = t2 * L2
                            pe = cstart[base + run_hi[2, rc]]
                            pb = cstart[base + run_lo[2, rc]]
                            if fast:
                                # image = cell offset: (xj + t*L) - xi
                                code = ((t0 + 128) * 65536 + (t1 + 128) * 256
                                        + (t2 + 128))
                                for p in range(pb, pe):
                                    dx = (sf[p, 0] + o0) - xi
                                    dy = (sf[p, 1] + o1) - yi
                                    dz = (sf[p, 2] + o2) - zi
                                    cut = ri + sf[p, 3] + skin
                                    if dx * dx + dy * dy + dz * dz < cut * cut:
                                        kj = si[p, 0]
                                        buf_key[nbf] = kj
                                        buf_p[nbf] = p
                                        buf_code[nbf] = code
                                        nbf += np.int64((kj > k)
                                                        & (si[p, 1] != bi))
                            else:
                                for p in range(pb, pe):
                                    xj = sf[p, 0]
                                    yj = sf[p, 1]
                                    zj = sf[p, 2]
                                    if rint0:
                                        s0 = -np.int64(np.rint((xj - xi) / L0))
                                    else:
                                        s0 = t0 - si[p, 3]
                                    if rint1:
                                        s1 = -np.int64(np.rint((yj - yi) / L1))
                                    else:
                                        s1 = t1 - si[p, 4]
                                    if rint2:
                                        s2 = -np.int64(np.rint((zj - zi) / L2))
                                    else:
                                        s2 = t2 - si[p, 5]
                                    dx = (xj + s0 * L0) - xi
                                    dy = (yj + s1 * L1) - yi
                                    dz = (zj + s2 * L2) - zi
                                    cut = ri + sf[p, 3] + skin
                                    if dx * dx + dy * dy + dz * dz < cut * cut:
                                        kj = si[p, 0]
                                        buf_key[nbf] = kj
                                        buf_p[nbf] = p
                                        buf_code[nbf] = ((s0 + 128) * 65536
                                                         + (s1 + 128) * 256
                                                         + (s2 + 128))
                                        nbf += np.int64((kj > k)
                                                        & (si[p, 1] != bi))

        # insertion sort of the (few) partners by gid rank, then append
        for q in range(1, nbf):
            kq = buf_key[q]
            pq = buf_p[q]
            cq = buf_code[q]
            u = q
            while u > 0 and buf_key[u - 1] > kq:
                buf_key[u] = buf_key[u - 1]
                buf_p[u] = buf_p[u - 1]
                buf_code[u] = buf_code[u - 1]
                u -= 1
            buf_key[u] = kq
            buf_p[u] = pq
            buf_code[u] = cq
        for q in range(nbf):
            if npair < cap:
                cq = buf_code[q]
                pair_i[npair] = i
                pair_j[npair] = si[buf_p[q], 2]
                pair_shift[npair, 0] = (cq >> 16) - 128
                pair_shift[npair, 1] = ((cq >> 8) & 255) - 128
                pair_shift[npair, 2] = (cq & 255) - 128
            npair += 1
    return npair


@njit(cache=True)
def max_displacement_sq(pos, ref):
    """Largest squared displacement [m^2] between ``pos`` and ``ref`` (M, 3)."""
    best = 0.0
    for a in range(pos.shape[0]):
        dx = pos[a, 0] - ref[a, 0]
        dy = pos[a, 1] - ref[a, 1]
        dz = pos[a, 2] - ref[a, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > best:
            best = d2
        elif not (d2 == d2):      # NaN position: force a rebuild
            return np.inf
    return best


@njit(cache=True)
def remap_history(old_keys_i, old_keys_j, old_hist, new_keys_i, new_keys_j,
                  new_hist):
    """Carry per-contact history rows across a neighbour-list rebuild.

    ``old_keys_*`` (n_old,) / ``new_keys_*`` (n_new,) int64 are element gid
    pairs, each list sorted lexicographically by (gid_i, gid_j).
    ``old_hist`` (n_old, H) float64 rows are copied into the matching rows of
    ``new_hist`` (n_new, H); new rows without an old match are set to 0, old
    rows without a new match are dropped. Linear merge, O(n_old + n_new).
    Returns the number of matched rows.
    """
    n_old = old_keys_i.shape[0]
    n_new = new_keys_i.shape[0]
    h = new_hist.shape[1]
    if old_hist.shape[1] != h:
        raise ValueError("remap_history: old_hist and new_hist widths differ")
    a = 0
    matched = 0
    for b in range(n_new):
        ki = new_keys_i[b]
        kj = new_keys_j[b]
        while a < n_old and (old_keys_i[a] < ki or
                             (old_keys_i[a] == ki and old_keys_j[a] < kj)):
            a += 1
        if a < n_old and old_keys_i[a] == ki and old_keys_j[a] == kj:
            for c in range(h):
                new_hist[b, c] = old_hist[a, c]
            matched += 1
            a += 1
        else:
            for c in range(h):
                new_hist[b, c] = 0.0
    return matched


def check_periodic_box(radius, box_lo, box_hi, periodic, skin):
    """Raise ValueError unless every periodic axis has L >= 2*(2*r_max + skin).

    This is what guarantees a unique minimum image per pair.
    """
    radius = np.asarray(radius, dtype=np.float64)
    rmax = float(radius.max()) if radius.size else 0.0
    cs = 2.0 * rmax + float(skin)
    need = 2.0 * cs
    lo = np.asarray(box_lo, dtype=np.float64)
    hi = np.asarray(box_hi, dtype=np.float64)
    per = np.asarray(periodic, dtype=np.bool_)
    for d in range(3):
        if per[d] and radius.size and cs > 0.0:
            L = hi[d] - lo[d]
            if not (L >= need):
                raise ValueError(
                    f"periodic box too small along axis {d} ({_AXIS_NAMES[d]}): "
                    f"L = {L:.6g} m < 2*(2*max_radius + skin) = "
                    f"2*(2*{rmax:.6g} + {float(skin):.6g}) = {need:.6g} m; the "
                    "minimum-image neighbour search requires "
                    "L >= 2*(2*max_radius + skin) on every periodic axis")


def _prepare(pos, radius, body, gid, box_lo, box_hi, periodic, skin):
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    body = np.ascontiguousarray(body, dtype=np.int64)
    gid = np.ascontiguousarray(gid, dtype=np.int64)
    box_lo = np.ascontiguousarray(box_lo, dtype=np.float64).reshape(3)
    box_hi = np.ascontiguousarray(box_hi, dtype=np.float64).reshape(3)
    periodic = np.ascontiguousarray(periodic, dtype=np.bool_).reshape(3)
    m = radius.shape[0]
    if pos.shape != (m, 3) or body.shape != (m,) or gid.shape != (m,):
        raise ValueError("pos must be (M,3) and radius/body/gid (M,)")
    if skin < 0.0:
        raise ValueError("skin must be >= 0")
    if m and radius.min() < 0.0:
        raise ValueError("radius must be >= 0")
    check_periodic_box(radius, box_lo, box_hi, periodic, skin)
    return pos, radius, body, gid, box_lo, box_hi, periodic


def all_pairs_reference(pos, radius, body, gid, box_lo, box_hi, periodic, skin):
    """Plain-numpy O(M^2) reference of :func:`build_pairs` (for tests).

    Returns ``(keys, shifts)``: ``keys`` (n, 2) int64 of (gid_i, gid_j) with
    gid_i < gid_j, sorted lexicographically, and ``shifts`` (n, 3) int8 (image
    of j relative to i, same convention and same arithmetic as the kernel).
    """
    skin = float(skin)
    pos, radius, body, gid, lo, hi, per = _prepare(
        pos, radius, body, gid, box_lo, box_hi, periodic, skin)
    L = hi - lo
    order = np.argsort(gid, kind="stable")
    keys, shifts = [], []
    for a in range(len(order) - 1):
        i = order[a]
        js = order[a + 1:]
        pj = pos[js].copy()
        sh = np.zeros((len(js), 3), dtype=np.int64)
        d = np.empty((len(js), 3))
        for ax in range(3):
            if per[ax]:
                sh[:, ax] = -np.rint((pj[:, ax] - pos[i, ax]) / L[ax]).astype(np.int64)
                d[:, ax] = (pj[:, ax] + sh[:, ax] * L[ax]) - pos[i, ax]
            else:
                d[:, ax] = pj[:, ax] - pos[i, ax]
        d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
        cut = radius[i] + radius[js] + skin
        mask = (d2 < cut * cut) & (body[js] != body[i])
        if mask.any():
            sel = js[mask]
            keys.append(np.stack([np.full(len(sel), gid[i]), gid[sel]], axis=1))
            shifts.append(sh[mask])
    if not keys:
        return np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int8)
    keys = np.concatenate(keys).astype(np.int64)
    shifts = np.concatenate(shifts).astype(np.int8)
    o = np.lexsort((keys[:, 1], keys[:, 0]))   # already sorted; be explicit
    return keys[o], shifts[o]


class VerletList:
    """Owner of the pair-list buffers and of the capacity / rebuild logic.

    Parameters
    ----------
    skin : float
        Verlet skin [m]; the list holds pairs closer than r_i + r_j + skin.
    capacity : int
        Initial buffer capacity (pairs). Grown x1.25 + margin on overflow.

    After :meth:`build`:

    * ``pair_i``, ``pair_j`` (n,) ``PAIR_INDEX`` (int32), ``pair_shift`` (n, 3) int8 -- views
      into internal buffers (overwritten by the next build; copy if needed);
    * ``key_i``, ``key_j`` (n,) int64 -- ``gid[pair_i]``, ``gid[pair_j]``
      (properties computing fresh arrays, sorted lexicographically: keep them
      for remap_history);
    * ``n`` number of pairs, ``builds`` number of builds, ``capacity``;
    * ``pos_at_build`` (M, 3) copy of the positions used for the build, for
      :meth:`needs_rebuild` (None with ``keep_positions=False``: a caller that
      tracks displacements itself saves the copy, 24 B per element).
    """

    _MARGIN = 1024

    def __init__(self, skin, capacity=0, keep_positions=True):
        skin = float(skin)
        self.keep_positions = bool(keep_positions)
        if not skin >= 0.0:
            raise ValueError("skin must be >= 0")
        self.skin = skin
        self._alloc(int(capacity))
        self.n = 0
        self.builds = 0
        self.kernel_calls = 0
        self.pos_at_build = None
        self._gid_ref = None
        self._order = None
        self.pair_i = self._pi[:0]
        self.pair_j = self._pj[:0]
        self.pair_shift = self._ps[:0]

    def _alloc(self, cap):
        cap = max(int(cap), 0)
        self.capacity = cap
        self._pi = np.empty(cap, PAIR_INDEX)
        self._pj = np.empty(cap, PAIR_INDEX)
        self._ps = np.empty((cap, 3), np.int8)

    def build(self, pos, radius, body, gid, box_lo, box_hi, periodic):
        """Rebuild the pair list (see :func:`build_pairs`); returns ``n``."""
        pos, radius, body, gid, lo, hi, per = _prepare(
            pos, radius, body, gid, box_lo, box_hi, periodic, self.skin)
        order = self._gid_order(gid)
        while True:
            n = build_pairs_ordered(pos, radius, body, order, lo, hi, per,
                                    self.skin, self._pi, self._pj, self._ps)
            self.kernel_calls += 1
            if n <= self.capacity:
                break
            self._alloc(int(1.25 * n) + self._MARGIN)
        self.n = n
        self.pair_i = self._pi[:n]
        self.pair_j = self._pj[:n]
        self.pair_shift = self._ps[:n]
        self.pos_at_build = pos.copy() if self.keep_positions else None
        self.builds += 1
        return n

    @property
    def key_i(self):
        """``gid[pair_i]`` of the last build (int64, a new array on every access: the keys are
        not stored, 16 B per pair less; the list's gid copy maps them)."""
        return self._gid_ref[self.pair_i] if self._gid_ref is not None else np.zeros(0, np.int64)

    @property
    def key_j(self):
        """``gid[pair_j]`` of the last build (see :attr:`key_i`)."""
        return self._gid_ref[self.pair_j] if self._gid_ref is not None else np.zeros(0, np.int64)

    def _gid_order(self, gid):
        """argsort(gid), cached while the gid array is unchanged."""
        if self._gid_ref is not None and np.array_equal(gid, self._gid_ref):
            return self._order
        order = np.argsort(gid).astype(np.int64)
        if gid.size > 1 and not np.all(gid[order[1:]] > gid[order[:-1]]):
            raise ValueError("element gids must be unique")
        self._gid_ref = gid.copy()
        self._order = order
        return order

    def needs_rebuild(self, pos):
        """True if any element moved more than skin/2 since the last build
        (or if there was no build yet, or the number of elements changed)."""
        if self.pos_at_build is None:
            return True
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        if pos.shape != self.pos_at_build.shape:
            return True
        half = 0.5 * self.skin
        return bool(max_displacement_sq(pos, self.pos_at_build) > half * half)
