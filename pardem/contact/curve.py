"""Drive one contact through a prescribed overlap history (``pardem curve``, docs/physics.md §2).

Users calibrate contact parameters with this: the overlap follows straight
segments between waypoints, quasi-statically (v_n = 0, so no damping), and
every sample is evaluated by the law's own ``normal`` kernel (``pardem.contact.laws``),
the very function the simulation's contact loops inline. When the overlap drops to
zero or below, the contact separates and its state (plastic overlap) is
dropped, as in the simulation, unless the law still acts there (its ``beyond`` test:
JKR's neck holds down to the pull-off overlap).
"""
from __future__ import annotations

import math

import numpy as np

from pardem.contact.laws import law_of_row
from pardem.contact.laws.base import P_MU, P_N


def overlap_path(waypoints, points_per_segment: int) -> np.ndarray:
    """Overlaps (m) along straight segments: the first waypoint, then ``points`` samples per segment."""
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 1 or w.size < 2:
        raise ValueError("path: give at least two overlap waypoints")
    if points_per_segment < 1:
        raise ValueError("points: must be >= 1")
    out = [w[:1]]
    frac = np.arange(1, points_per_segment + 1) / points_per_segment
    for a, b in zip(w[:-1], w[1:]):
        out.append(a + (b - a) * frac)
    return np.concatenate(out)


def drive_contact(row, overlaps, m_eff=1.0, r_eff=1.0, speed=0.0) -> dict:
    """Evaluate the contact law of parameter row ``row`` along ``overlaps`` (m).

    Returns arrays ``overlap`` (m), ``force`` (hysteretic spring force, N,
    positive repulsive), ``friction_limit`` (N: μ times the model's friction
    base), ``branch`` (EEPA branch 0/1/2, -1 for other models or no contact),
    ``plastic_overlap`` (m), and the law's energy terms of the energy audit: ``stored`` (J, the
    normal spring's energy at each sample) and ``dissipated`` (J, summed along the path: dashpot
    and plasticity). ``speed`` (m/s, default 0: quasi-static): |dδ/dt| along the path, so the
    force includes the normal dashpot.
    """
    row = np.asarray(row, dtype=float)
    law = law_of_row(row)
    consts = law.prepare(row)
    sqrt_m = math.sqrt(m_eff)
    n = len(overlaps)
    force = np.zeros(n)
    limit = np.zeros(n)
    branch = np.full(n, -1, dtype=np.int64)
    plastic = np.zeros(n)
    stored = np.zeros(n)
    dissipated = np.zeros(n)
    dp = 0.0
    lost = 0.0
    previous = float(overlaps[0]) if n else 0.0
    for k, delta in enumerate(overlaps):
        step, previous = float(delta) - previous, float(delta)
        dissipated[k] = lost
        if delta <= 0.0 and not (law.beyond is not None and law.beyond(consts, float(delta), r_eff, dp)):
            dp = 0.0
            continue
        vn = math.copysign(speed, step) if step != 0.0 else 0.0
        dp_old = dp
        fn, base, _kt, dp, br = law.normal(consts, float(delta), vn, m_eff, sqrt_m, r_eff, dp)
        e_damp, e_plastic = law.normal_dissipation(consts, float(delta), step, vn, m_eff, sqrt_m, r_eff, dp_old, dp)
        lost += e_damp + e_plastic
        dissipated[k] = lost
        stored[k] = law.stored_energy(consts, float(delta), r_eff, dp)[0]
        force[k] = fn
        limit[k] = row[P_MU] * base
        branch[k] = br
        if law.plastic_overlap is not None:
            plastic[k] = law.plastic_overlap(row, dp, r_eff)
        else:
            plastic[k] = dp if row[P_N] == 1.0 else dp ** (1.0 / row[P_N])
    return {"overlap": np.asarray(overlaps, float), "force": force, "friction_limit": limit,
            "branch": branch, "plastic_overlap": plastic, "stored": stored, "dissipated": dissipated}


def write_curve_csv(curve: dict, path) -> None:
    """CSV with columns overlap,force,friction_limit,branch (SI units)."""
    data = np.column_stack([curve["overlap"], curve["force"], curve["friction_limit"], curve["branch"]])
    np.savetxt(path, data, delimiter=",", header="overlap,force,friction_limit,branch", comments="",
               fmt=["%.17g", "%.17g", "%.17g", "%d"])


def plot_curve(curve: dict, path, title="") -> None:
    """Force–overlap plot (PNG) of a driven contact, coloured by EEPA branch."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot(curve["overlap"] * 1e6, curve["force"], "-", color="0.6", lw=1)
    names = {0: "virgin loading", 1: "unloading/reloading", 2: "adhesive"}
    for br, name in names.items():
        m = curve["branch"] == br
        if m.any():
            ax.plot(curve["overlap"][m] * 1e6, curve["force"][m], ".", ms=3, label=name)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("overlap δ (µm)")
    ax.set_ylabel("normal spring force (N)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
