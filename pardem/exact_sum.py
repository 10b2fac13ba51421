"""Order-independent (exact) summation, so reductions do not depend on the rank count.

A floating-point sum depends on the order of its terms; a sum over ranks
therefore changes with the decomposition. Each rank instead keeps its
subtotal as a Shewchuk expansion: a short list of non-overlapping doubles
whose exact sum *is* the subtotal (the algorithm behind Python's
``math.fsum``). Concatenating the expansions of all ranks and applying
``math.fsum`` gives the correctly rounded exact total, identical on any
number of ranks and in any order. Used for wall forces (which drive
force-controlled walls) and the energies behind stage decisions.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

EXPANSION_SIZE = 24


@njit(cache=True)
def expansion_add(partials, count, x):
    """Add x exactly to the expansion ``partials[:count]``; returns the new count.

    If the expansion would exceed its capacity the two smallest components are
    merged (inexact; does not happen for sums of values of similar magnitude).
    """
    i = 0
    for k in range(count):
        y = partials[k]
        if abs(x) < abs(y):
            x, y = y, x
        hi = x + y
        lo = y - (hi - x)
        if lo != 0.0:
            partials[i] = lo
            i += 1
        x = hi
    if i >= partials.shape[0]:
        partials[0] += partials[1]
        for k in range(1, i - 1):
            partials[k] = partials[k + 1]
        i -= 1
    partials[i] = x
    return i + 1


@njit(cache=True)
def expansion_of(values, partials):
    """Exact expansion of the sum of ``values`` into ``partials``; returns its length."""
    count = 0
    for v in values:
        count = expansion_add(partials, count, v)
    return count


def exact_sum_local(values) -> np.ndarray:
    """The expansion (array of doubles) of sum(values), to be combined with :func:`fsum_expansions`."""
    values = np.ascontiguousarray(values, dtype=np.float64).ravel()
    partials = np.zeros(max(EXPANSION_SIZE, 8))
    n = expansion_of(values, partials)
    return partials[:n].copy()


@njit(cache=True)
def fsum_gathered(parts, counts, out, work):
    """Correctly rounded totals of gathered expansions: ``out[k] = fsum(parts[r, k, :counts[r, k]]
    over all r)`` — the algorithm of CPython's ``math.fsum`` (same result, bit for bit, for finite
    values; a non-finite term gives the plain sum). ``parts`` (R, Q, W), ``counts`` (R, Q) int,
    ``out`` (Q,), ``work`` a scratch vector of length >= R W."""
    n_src = parts.shape[0]
    for k in range(parts.shape[1]):
        n = 0
        finite = True
        plain = 0.0
        for r in range(n_src):
            for c in range(counts[r, k]):
                x = parts[r, k, c]
                plain += x
                if not math.isfinite(x):
                    finite = False
                # exact: work holds at most one component per term added, so it never fills up
                n = expansion_add(work, n, x)
        if not finite:
            out[k] = plain
            continue
        hi = 0.0
        if n > 0:
            n -= 1
            hi = work[n]
            lo = 0.0
            while n > 0:
                x = hi
                n -= 1
                y = work[n]
                hi = x + y
                yr = hi - x
                lo = y - yr
                if lo != 0.0:
                    break
            # round half to even as CPython does: if the remaining tail has the sign of lo,
            # the exact sum lies beyond the half-way point
            if n > 0 and ((lo < 0.0 and work[n - 1] < 0.0) or (lo > 0.0 and work[n - 1] > 0.0)):
                y = lo * 2.0
                x = hi + y
                yr = x - hi
                if y == yr:
                    hi = x
        out[k] = hi


def fsum_expansions(expansions) -> float:
    """Correctly rounded total of several expansions (any order gives the same result)."""
    return math.fsum(np.concatenate([np.asarray(e, float).ravel() for e in expansions]) if len(expansions) else [])
