"""Reference force–overlap tables of the elastic laws through ``pardem curve``'s driver (issue 21).

Each law's ``normal`` kernel, the one the force loops inline, against the closed form of
docs/physics.md (§2.1 linear: f = k_n δ; §2.2 Hertz: f = 4/3 E* √R* δ^{3/2}), quasi-statically
(v_n = 0), to 1e-13 relative; EEPA's branch table is tests/test_eepa_curve.py."""
import math

import numpy as np
import pytest

from pardem.contact.curve import drive_contact, overlap_path
from pardem.contact.models import hertz_row, linear_row

PATH = overlap_path([0.0, 2e-5, 5e-6, 3e-5, -1e-6], 40)


@pytest.mark.parametrize("law", ["linear", "hertz_mindlin"])
def test_force_overlap_table(law):
    if law == "linear":
        row, r_eff = linear_row(3000.0, 0.0, 1.0, mu=0.5), 1.0
        want = 3000.0 * PATH
        base = np.abs(want)
    else:
        e_star, r_eff = 2.5e7, 2.5e-4
        row = hertz_row(e_star, 1e7, 1.0, mu=0.5)
        want = 4.0 / 3.0 * e_star * math.sqrt(r_eff) * np.clip(PATH, 0.0, None) ** 1.5
        base = want
    want = np.where(PATH > 0, want, 0.0)
    got = drive_contact(row, PATH, r_eff=r_eff)
    assert np.allclose(got["force"], want, rtol=1e-13, atol=0.0)
    assert np.allclose(got["friction_limit"], 0.5 * np.where(PATH > 0, base, 0.0), rtol=1e-13, atol=0.0)
    assert np.all(got["branch"] == -1) and np.all(got["plastic_overlap"] == 0.0)
    assert np.count_nonzero(got["force"]) > 100
