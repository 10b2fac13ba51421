"""Order-independent exact sums (pardem.exact_sum): the compiled fsum equals math.fsum bit for bit."""
import math

import numpy as np

from pardem.exact_sum import EXPANSION_SIZE, expansion_of, fsum_gathered


def _gathered(rng, n_ranks, n_quantities, halves):
    parts = np.zeros((n_ranks, n_quantities, EXPANSION_SIZE))
    counts = np.zeros((n_ranks, n_quantities), np.int64)
    for r in range(n_ranks):
        for k in range(n_quantities):
            size = int(rng.integers(0, 40))
            vals = rng.normal(size=size) * 10.0 ** rng.integers(-20, 20, size=size)
            if halves:                       # ties at the last bit: the round-half-even branch
                vals = np.round(vals * 4) / 4
            counts[r, k] = expansion_of(vals, parts[r, k])
    return parts, counts


def test_fsum_gathered_equals_math_fsum_in_any_rank_split():
    rng = np.random.default_rng(0)
    for trial in range(2000):
        n_ranks = int(rng.integers(1, 5))
        parts, counts = _gathered(rng, n_ranks, 3, halves=trial % 5 == 0)
        out = np.empty(3)
        fsum_gathered(parts, counts, out, np.empty(n_ranks * EXPANSION_SIZE))
        for k in range(3):
            ref = math.fsum(np.concatenate([parts[r, k, :counts[r, k]] for r in range(n_ranks)]))
            assert out[k] == ref, (trial, k, out[k], ref)


def test_fsum_gathered_half_way_cases_and_non_finite():
    # 1 + 2^-53 (+ a tiny positive tail) must round up; without the tail it rounds to even (1.0)
    cases = [[1.0, 2.0**-53, 2.0**-80], [1.0, 2.0**-53], [1.0, -(2.0**-54), -(2.0**-90)], [1e308, -1e308, 3.0]]
    for vals in cases:
        parts = np.zeros((1, 1, EXPANSION_SIZE))
        counts = np.array([[expansion_of(np.array(vals), parts[0, 0])]])
        out = np.empty(1)
        fsum_gathered(parts, counts, out, np.empty(EXPANSION_SIZE))
        assert out[0] == math.fsum(vals), vals
    parts = np.zeros((1, 1, 4))
    parts[0, 0, :2] = [np.nan, 1.0]
    out = np.empty(1)
    fsum_gathered(parts, np.array([[2]]), out, np.empty(4))
    assert math.isnan(out[0])
