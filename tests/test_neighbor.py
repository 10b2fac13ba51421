"""Tests for pardem.neighbor (Verlet list, history remap)."""

import numpy as np
import pytest

from pardem.neighbor import (
    VerletList,
    all_pairs_reference,
    build_pairs,
    max_displacement_sq,
    remap_history,
)
from pardem.neighbor.verlet import window_bins

SKIN = 0.2
RMAX = 1.5
CS = 2 * RMAX + SKIN  # largest cut-off = minimum cell width


def make_packing(seed, m, lo, hi, n_clumps=100, pos_lo=None, pos_hi=None):
    """Random polydisperse spheres, permuted gids, n_clumps two-sphere clumps.

    Clump members overlap strongly, so they would be pairs if the body
    exclusion failed. Positions are drawn in [pos_lo, pos_hi) (default: box).
    """
    rng = np.random.default_rng(seed)
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    pos_lo = lo if pos_lo is None else np.asarray(pos_lo, float)
    pos_hi = hi if pos_hi is None else np.asarray(pos_hi, float)
    pos = rng.uniform(pos_lo, pos_hi, size=(m, 3))
    radius = rng.uniform(0.5, RMAX, size=m)
    body = np.arange(m, dtype=np.int64)
    for c in range(n_clumps):
        a, b = 2 * c, 2 * c + 1
        body[b] = body[a]
        pos[b] = pos[a] + rng.normal(scale=0.3, size=3)
    # renumber bodies densely (not needed, but realistic)
    _, body = np.unique(body, return_inverse=True)
    gid = (rng.permutation(m) * 7 + 3).astype(np.int64)  # sparse, unsorted
    return pos, radius, body.astype(np.int64), gid


def kernel_keys(pos, radius, body, gid, lo, hi, per, skin=SKIN, cap=None):
    m = len(radius)
    cap = 40 * m if cap is None else cap
    pi = np.empty(cap, np.int64)
    pj = np.empty(cap, np.int64)
    ps = np.empty((cap, 3), np.int8)
    n = build_pairs(np.ascontiguousarray(pos, np.float64), radius.astype(np.float64),
                    body.astype(np.int64), gid.astype(np.int64),
                    np.asarray(lo, np.float64), np.asarray(hi, np.float64),
                    np.asarray(per, np.bool_), float(skin), pi, pj, ps)
    assert n <= cap
    keys = np.stack([gid[pi[:n]], gid[pj[:n]]], axis=1)
    return keys, ps[:n].copy(), pi[:n].copy(), pj[:n].copy()


def check_against_reference(pos, radius, body, gid, lo, hi, per, expect_shift):
    keys, shifts, pi, pj = kernel_keys(pos, radius, body, gid, lo, hi, per)
    rk, rs = all_pairs_reference(pos, radius, body, gid, lo, hi, per, SKIN)
    assert len(rk) > 100, "test packing too sparse to be meaningful"
    assert keys.shape == rk.shape
    np.testing.assert_array_equal(keys, rk)
    np.testing.assert_array_equal(shifts, rs)
    # invariants of the output
    assert np.all(keys[:, 0] < keys[:, 1])
    assert np.all(body[pi] != body[pj])
    o = np.lexsort((keys[:, 1], keys[:, 0]))
    np.testing.assert_array_equal(o, np.arange(len(keys)))
    # the shift really gives a pair within the cut-off
    L = np.asarray(hi, float) - np.asarray(lo, float)
    d = pos[pj] + shifts * L - pos[pi]
    assert np.all(np.linalg.norm(d, axis=1) < radius[pi] + radius[pj] + SKIN)
    assert np.all(shifts[:, ~np.asarray(per)] == 0)
    if expect_shift:
        assert np.any(shifts != 0), "no periodic image pairs exercised"
    else:
        assert np.all(shifts == 0)
    # clumps were exercised: some same-body members are within the cut-off
    same = body[:-1] == body[1:]
    dd = np.linalg.norm(pos[1:][same] - pos[:-1][same], axis=1)
    assert np.any(dd < radius[1:][same] + radius[:-1][same])
    return keys, shifts


def test_non_periodic():
    lo, hi = np.zeros(3), np.array([20.0, 18.0, 22.0])
    p = make_packing(1, 1500, lo, hi)
    check_against_reference(*p, lo, hi, np.array([False] * 3), expect_shift=False)


def test_periodic_x_y():
    lo, hi = np.array([-3.0, 1.0, 0.0]), np.array([17.0, 19.0, 20.0])
    p = make_packing(2, 1500, lo, hi)
    check_against_reference(*p, lo, hi, np.array([True, True, False]), expect_shift=True)


def test_periodic_all():
    lo, hi = np.zeros(3), np.full(3, 20.0)
    p = make_packing(3, 2000, lo, hi)
    check_against_reference(*p, lo, hi, np.array([True] * 3), expect_shift=True)


@pytest.mark.parametrize("per", [True, False])
def test_three_cells_along_an_axis(per):
    lo = np.zeros(3)
    hi = np.array([3.05 * CS, 20.0, 20.0])  # exactly 3 cells along x
    p = make_packing(4, 1000, lo, hi)
    check_against_reference(*p, lo, hi, np.array([per, True, False]), expect_shift=True)


def test_two_and_one_cells():
    # periodic axis with 2 cells (neighbours -1 and +1 are the same cell) and a
    # non-periodic axis with a single cell: nothing may be counted twice.
    lo = np.zeros(3)
    hi = np.array([2.0 * CS + 0.01, 20.0, 0.8 * CS])
    p = make_packing(5, 600, lo, hi)
    keys, _ = check_against_reference(*p, lo, hi, np.array([True, True, False]),
                                      expect_shift=True)
    assert len(np.unique(keys, axis=0)) == len(keys)


@pytest.mark.parametrize("excursion", [0.4, 5.0])
def test_positions_outside_periodic_box(excursion):
    # 0.4: slightly outside; 5.0: more than a cell width (3.33) outside, so
    # clamping instead of wrapping would miss pairs.
    lo, hi = np.zeros(3), np.full(3, 20.0)
    p = make_packing(6, 1500, lo, hi, pos_lo=lo - excursion, pos_hi=hi + excursion)
    pos = p[0]
    assert np.any(pos < lo) and np.any(pos >= hi)
    check_against_reference(*p, lo, hi, np.array([True] * 3), expect_shift=True)


@pytest.mark.parametrize("layout", ["inside", "straddling", "straddling_unwrapped"])
def test_periodic_axis_binned_on_its_occupied_window(layout):
    # A rank's subdomain plus ghost layer on a decomposed periodic x axis: the elements occupy
    # a slab of the period. The grid spans only that slab (window_bins finds it), and the
    # pairs and images are those of the all-pairs reference.
    lo, hi = np.zeros(3), np.array([80.0, 18.0, 20.0])
    xs = {"inside": (20.0, 45.0), "straddling": (62.0, 90.0), "straddling_unwrapped": (62.0, 90.0)}[layout]
    p = make_packing(11, 1500, lo, hi, pos_lo=[xs[0], 0.0, 0.0], pos_hi=[xs[1], 18.0, 20.0])
    pos = p[0]
    if layout == "straddling":            # ghosts carry their owner's wrapped coordinates
        pos[::3, 0] = np.mod(pos[::3, 0], 80.0)
        assert np.any(pos[:, 0] >= 80.0) and np.any(pos[:, 0] < 10.0)
    nb, e = window_bins(pos, 0, 0.0, 80.0, CS * (1 + 1e-10))
    assert nb == int(80.0 // (CS * (1 + 1e-10))) and e >= 0
    assert abs(e * 80.0 / nb - xs[0] % 80.0) < 80.0 / nb      # the window starts at the slab
    nb_y, e_y = window_bins(pos, 1, 0.0, 18.0, CS * (1 + 1e-10))
    assert e_y == -1                                         # y is filled: binned over its period
    per = np.array([True, True, False])
    check_against_reference(*p, lo, hi, per, expect_shift=True)


def test_periodic_axis_with_a_gap_narrower_than_the_cutoff_is_binned_whole():
    lo, hi = np.zeros(3), np.array([60.0, 18.0, 20.0])
    p = make_packing(12, 1500, lo, hi)
    pos = p[0]
    keep = (pos[:, 0] < 30.0) | (pos[:, 0] > 30.0 + 0.9 * CS)
    p = tuple(a[keep] for a in p)
    _, body = np.unique(p[2], return_inverse=True)
    p = (p[0], p[1], body.astype(np.int64), p[3])
    assert window_bins(p[0], 0, 0.0, 60.0, CS * (1 + 1e-10))[1] == -1
    check_against_reference(*p, lo, hi, np.array([True, True, False]), expect_shift=True)


def test_elements_outside_non_periodic_box():
    lo, hi = np.zeros(3), np.full(3, 20.0)
    # x, z non-periodic with many elements (and pairs) far outside the box
    p = make_packing(7, 1500, lo, hi, pos_lo=[-8.0, 0.0, -6.0], pos_hi=[27.0, 20.0, 25.0])
    pos = p[0]
    assert np.sum(pos[:, 0] < -4) > 20 and np.sum(pos[:, 2] > 24) > 20
    check_against_reference(*p, lo, hi, np.array([False, True, False]), expect_shift=True)


def test_overflow_capacity_one():
    lo, hi = np.zeros(3), np.full(3, 20.0)
    per = np.array([True] * 3)
    pos, radius, body, gid = make_packing(8, 1500, lo, hi)
    rk, rs = all_pairs_reference(pos, radius, body, gid, lo, hi, per, SKIN)

    # kernel with cap 1: true count returned, only the first pair written
    pi = np.full(1, -1, np.int64)
    pj = np.full(1, -1, np.int64)
    ps = np.zeros((1, 3), np.int8)
    n = build_pairs(pos, radius, body, gid, lo, hi, per, SKIN, pi, pj, ps)
    assert n == len(rk) > 1
    assert (gid[pi[0]], gid[pj[0]]) == tuple(rk[0])
    np.testing.assert_array_equal(ps[0], rs[0])

    vl = VerletList(SKIN, capacity=1)
    n2 = vl.build(pos, radius, body, gid, lo, hi, per)
    assert n2 == vl.n == len(rk)
    assert vl.capacity >= vl.n and vl.kernel_calls == 2 and vl.builds == 1
    np.testing.assert_array_equal(np.stack([vl.key_i, vl.key_j], 1), rk)
    np.testing.assert_array_equal(np.stack([gid[vl.pair_i], gid[vl.pair_j]], 1), rk)
    np.testing.assert_array_equal(vl.pair_shift, rs)
    # a second build needs no growth
    vl.build(pos, radius, body, gid, lo, hi, per)
    assert vl.kernel_calls == 3 and vl.builds == 2


def test_storage_order_independence():
    lo, hi = np.zeros(3), np.full(3, 20.0)
    per = np.array([True, False, True])
    pos, radius, body, gid = make_packing(9, 1500, lo, hi)
    k1, s1, _, _ = kernel_keys(pos, radius, body, gid, lo, hi, per)
    perm = np.random.default_rng(99).permutation(len(gid))
    k2, s2, pi, pj = kernel_keys(pos[perm], radius[perm], body[perm], gid[perm], lo, hi, per)
    assert len(k1) > 100
    np.testing.assert_array_equal(k1, k2)
    np.testing.assert_array_equal(s1, s2)
    # indices refer to the permuted storage
    np.testing.assert_array_equal(gid[perm][pi], k1[:, 0])
    np.testing.assert_array_equal(gid[perm][pj], k1[:, 1])


def test_needs_rebuild_half_skin():
    lo, hi = np.zeros(3), np.full(3, 20.0)
    per = np.array([True] * 3)
    pos, radius, body, gid = make_packing(10, 500, lo, hi)
    vl = VerletList(SKIN)
    assert vl.needs_rebuild(pos)
    vl.build(pos, radius, body, gid, lo, hi, per)
    assert not vl.needs_rebuild(pos)
    u = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for factor, expected in [(1 - 1e-6, False), (1 + 1e-6, True)]:
        moved = pos.copy()
        moved[123] += factor * 0.5 * SKIN * u
        moved[:50] += 0.3 * SKIN * u  # others move less
        assert vl.needs_rebuild(moved) is expected
    # pos_at_build is a copy, not a view of the caller's array
    pos[0] += 10.0
    assert vl.needs_rebuild(pos)
    assert max_displacement_sq(vl.pos_at_build, vl.pos_at_build) == 0.0


def test_remap_history_small():
    old_i = np.array([1, 1, 3, 7], np.int64)
    old_j = np.array([2, 5, 4, 8], np.int64)
    old_h = np.arange(8, dtype=np.float64).reshape(4, 2) + 1.0
    new_i = np.array([1, 2, 3, 9], np.int64)
    new_j = np.array([2, 3, 4, 10], np.int64)
    new_h = np.full((4, 2), 123.0)
    n = remap_history(old_i, old_j, old_h, new_i, new_j, new_h)
    assert n == 2
    np.testing.assert_array_equal(new_h, [[1, 2], [0, 0], [5, 6], [0, 0]])
    # empty cases
    assert remap_history(old_i[:0], old_j[:0], old_h[:0], new_i, new_j, new_h) == 0
    assert np.all(new_h == 0)
    assert remap_history(old_i, old_j, old_h, new_i[:0], new_j[:0], new_h[:0]) == 0


def test_remap_history_across_rebuild():
    lo, hi = np.zeros(3), np.full(3, 20.0)
    per = np.array([True] * 3)
    pos, radius, body, gid = make_packing(11, 1500, lo, hi)
    vl = VerletList(SKIN)
    vl.build(pos, radius, body, gid, lo, hi, per)
    old_i, old_j = vl.key_i, vl.key_j

    def hist_of(ki, kj):
        return np.stack([ki * 1000.0 + kj, -ki - 0.5 * kj, np.sin(ki + kj)], axis=1)

    old_h = hist_of(old_i, old_j)
    rng = np.random.default_rng(5)
    vl.build(pos + rng.normal(scale=0.3, size=pos.shape), radius, body, gid, lo, hi, per)
    new_i, new_j = vl.key_i, vl.key_j
    new_h = np.full((vl.n, 3), np.nan)
    n = remap_history(old_i, old_j, old_h, new_i, new_j, new_h)
    old_set = set(zip(old_i.tolist(), old_j.tolist()))
    present = np.array([k in old_set for k in zip(new_i.tolist(), new_j.tolist())])
    assert 0 < n == present.sum() < vl.n  # some kept, some new
    assert len(old_set) > n  # some vanished
    np.testing.assert_array_equal(new_h[present], hist_of(new_i, new_j)[present])
    assert np.all(new_h[~present] == 0.0)


def test_periodic_box_too_small_raises():
    lo, hi = np.zeros(3), np.array([20.0, 2 * CS - 0.01, 20.0])
    pos, radius, body, gid = make_packing(12, 300, lo, hi, n_clumps=0)
    radius[0] = RMAX  # make max radius exactly RMAX
    vl = VerletList(SKIN)
    with pytest.raises(ValueError, match=r"axis 1 \(y\).*2\*\(2\*max_radius \+ skin\)"):
        vl.build(pos, radius, body, gid, lo, hi, np.array([True, True, True]))
    with pytest.raises(ValueError, match="axis 1"):
        all_pairs_reference(pos, radius, body, gid, lo, hi, np.array([False, True, False]), SKIN)
    # the jitted kernel refuses too
    pi = np.empty(10, np.int64)
    ps = np.empty((10, 3), np.int8)
    with pytest.raises(ValueError, match="axis 1"):
        build_pairs(pos, radius, body, gid, lo, hi, np.array([True, True, True]), SKIN,
                    pi, pi.copy(), ps)
    # same box non-periodic along y is fine
    n = vl.build(pos, radius, body, gid, lo, hi, np.array([True, False, True]))
    assert n == len(all_pairs_reference(pos, radius, body, gid, lo, hi,
                                        np.array([True, False, True]), SKIN)[0])


def test_empty_and_single():
    vl = VerletList(SKIN)
    lo, hi, per = np.zeros(3), np.full(3, 20.0), np.array([True] * 3)
    assert vl.build(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64),
                    np.zeros(0, np.int64), lo, hi, per) == 0
    assert vl.build(np.ones((1, 3)), np.ones(1), np.zeros(1, np.int64),
                    np.zeros(1, np.int64), lo, hi, per) == 0


def test_gid_order_cache_and_unique_gids():
    lo, hi = np.zeros(3), np.full(3, 20.0)
    per = np.array([True] * 3)
    pos, radius, body, gid = make_packing(13, 800, lo, hi)
    vl = VerletList(SKIN)
    vl.build(pos, radius, body, gid, lo, hi, per)
    # new gids (same array object modified in place): the cached order must
    # not be reused
    gid[:] = np.random.default_rng(1).permutation(len(gid)) + 1000
    vl.build(pos, radius, body, gid, lo, hi, per)
    rk, rs = all_pairs_reference(pos, radius, body, gid, lo, hi, per, SKIN)
    np.testing.assert_array_equal(np.stack([vl.key_i, vl.key_j], 1), rk)
    np.testing.assert_array_equal(vl.pair_shift, rs)
    gid[5] = gid[6]
    with pytest.raises(ValueError, match="unique"):
        vl.build(pos, radius, body, gid, lo, hi, per)


def test_sparse_far_apart_clusters_non_periodic():
    # two dense clusters 1e4 m apart plus stragglers: the cell-count cap must
    # kick in (coarser cells) without losing pairs; one NaN element is ignored
    lo, hi = np.zeros(3), np.full(3, 10.0)
    pos, radius, body, gid = make_packing(14, 1200, lo, hi)
    pos[600:] += 1.0e4
    pos[5] = [-3.0e4, 2.0e3, 7.0]
    keys, shifts, _, _ = kernel_keys(pos, radius, body, gid, lo, hi, [False] * 3)
    rk, rs = all_pairs_reference(pos, radius, body, gid, lo, hi, [False] * 3, SKIN)
    assert len(rk) > 1000
    np.testing.assert_array_equal(keys, rk)
    pos[7] = np.nan
    keys, _, _, _ = kernel_keys(pos, radius, body, gid, lo, hi, [False] * 3)
    np.testing.assert_array_equal(keys, all_pairs_reference(
        pos, radius, body, gid, lo, hi, [False] * 3, SKIN)[0])
    assert not np.any(keys == gid[7])
