"""EEPA force–overlap law through the curve driver (docs/physics.md §2.3).

The reference here is the branch table written out analytically for one
load–unload–adhesion–reload path; agreement is required to 1e-12 relative
(the issue's tolerance), for n = 1 and n = 1.5.
"""
import numpy as np
import pytest

from pardem.contact.curve import drive_contact, overlap_path
from pardem.contact.models import eepa_row

F0 = -0.003


def _reference(path, k1, k2, f0, kadh, n, chi):
    """The branch table along a path that loads to d_max, unloads into adhesion to d_a, reloads past the virgin line."""
    out = []
    dpn = 0.0
    for d in path:
        if d <= 0:
            out.append((0.0, -1))
            dpn = 0.0
            continue
        dn = d**n
        adh = kadh * d**chi
        if k2 * (dn - dpn) >= k1 * dn:
            dpn = (1 - k1 / k2) * dn
            out.append((f0 + k1 * dn, 0))
        elif k2 * (dn - dpn) > -adh:
            out.append((f0 + k2 * (dn - dpn), 1))
        else:
            dpn = dn + kadh / k2 * d**chi
            out.append((f0 - adh, 2))
    return out


@pytest.mark.parametrize("n", [1.0, 1.5])
@pytest.mark.parametrize("kadh", [0.0, 500.0])
def test_branch_table_exact(n, kadh):
    k1, k2 = 1000.0, 3500.0
    scale = 1.0 if n == 1.0 else 1e3 ** (n - 1)   # keep forces O(mN) for n = 1.5
    k1, k2, kadh = k1 * scale, k2 * scale, kadh * scale
    d_max = 2e-5
    path = overlap_path([0.0, d_max, 1e-6, 3e-5, 0.0], 400)
    curve = drive_contact(eepa_row(k1, k2, F0, kadh, n=n, mu=0.5), path)
    ref = _reference(path, k1, k2, F0, kadh, n, n)
    f_ref = np.array([r[0] for r in ref])
    b_ref = np.array([r[1] for r in ref])
    np.testing.assert_allclose(curve["force"], f_ref, rtol=1e-12, atol=1e-300)
    np.testing.assert_array_equal(curve["branch"], b_ref)
    assert set(b_ref[path > 0]) == {0, 1, 2} or kadh == 0.0
    # plastic overlap at the end of the first loading: λ_p^{1/n} δ_max
    i_max = int(np.argmax(path[: len(path) // 2]))
    lam = 1 - k1 / k2
    assert curve["plastic_overlap"][i_max] == pytest.approx(lam ** (1 / n) * d_max, rel=1e-12)
    # explicit values on each branch
    assert curve["force"][i_max] == pytest.approx(F0 + k1 * d_max**n, rel=1e-12)


def test_adhesion_minimum_and_reload_line():
    """Deepest adhesive point δ_min^n = k2 δ_p^n/(k2 + kadh); reloading follows a new k2 line."""
    k1, k2, kadh, n = 1000.0, 3500.0, 800.0, 1.0
    d_max = 2e-5
    lam = 1 - k1 / k2
    dp = lam * d_max
    d_min = k2 * dp / (k2 + kadh)
    # drive exactly to δ_min: the force there is f0 − kadh δ_min and it is the minimum of the unloading path
    curve = drive_contact(eepa_row(k1, k2, F0, kadh, n=n), overlap_path([0.0, d_max, d_min, 0.2 * d_min], 2000))
    k_min = 2 * 2000
    assert curve["overlap"][k_min] == d_min
    assert curve["force"][k_min] == pytest.approx(F0 - kadh * d_min, rel=1e-12)
    assert curve["force"][2000:].min() == curve["force"][k_min]
    assert curve["branch"][k_min + 1] == 2 and curve["branch"][k_min - 1] == 1
    # reload from the adhesive point d_a: new plastic overlap δ_p = δ_a + kadh/k2 δ_a
    d_a = 0.2 * d_min
    reload = drive_contact(eepa_row(k1, k2, F0, kadh, n=n), overlap_path([0.0, d_max, d_a, d_a * 1.5], 100))
    dp_new = d_a + kadh / k2 * d_a
    last = reload["overlap"][-1]
    assert reload["branch"][-1] == 1
    assert reload["force"][-1] == pytest.approx(F0 + k2 * (last - dp_new), rel=1e-12)


def test_coulomb_and_adhesive_friction_limit_columns():
    k1, k2 = 1000.0, 3500.0
    path = overlap_path([0.0, 2e-5], 10)
    adhesive = drive_contact(eepa_row(k1, k2, F0, 0.0, mu=0.5, friction_limit="adhesive"), path)
    coulomb = drive_contact(eepa_row(k1, k2, F0, 0.0, mu=0.5, friction_limit="coulomb"), path)
    d = path[1:]
    np.testing.assert_allclose(adhesive["friction_limit"][1:], 0.5 * np.abs(k1 * d), rtol=1e-12)
    np.testing.assert_allclose(coulomb["friction_limit"][1:], 0.5 * np.abs(F0 + k1 * d), rtol=1e-12)


def test_elastic_when_k1_equals_k2():
    path = overlap_path([0.0, 2e-5, 0.0], 50)
    curve = drive_contact(eepa_row(1000.0, 1000.0, F0, 0.0), path)
    touching = path > 0
    np.testing.assert_allclose(curve["force"][touching], F0 + 1000.0 * path[touching], rtol=1e-12)
    assert (curve["plastic_overlap"] == 0).all()
