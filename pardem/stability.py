"""Time-step and inertial-number guidance: what keeps a run's results right (docs/physics.md §3).

Measured in experiments/stability/README.md: Δt ≤ 0.3 T_c keeps results unchanged (the default is
0.1); 0.4 T_c stays within the sample-to-sample scatter; at 0.5 T_c a paired-sphere uniaxial sample
collapses (porosity −0.09, σ_u −90 %) without any instability being detected, 0.6–0.7 T_c fills
never settle, and the engine's overlap check stops the run only at 0.9 T_c. Hence "risky" above
:data:`DT_SAFE` and "too large" above :data:`DT_WARN`. A stage is quasi-static while its inertial
number I = γ̇ d / √(P/ρ) stays below :data:`INERTIAL_LIMIT`, looked at over the rows whose stress
exceeds :data:`STRESS_FLOOR` of the stage's peak. Read by runs (their warnings), the protocols and
``pardem check`` (:mod:`pardem.check`).
"""
from __future__ import annotations

import math

DT_SAFE = 0.3
DT_WARN = 0.4
INERTIAL_LIMIT = 1e-3
# what the uniaxial protocol's inertial-number warning looks at: rows above 5 % of the stage's peak stress
STRESS_FLOOR = 0.05


def dt_verdict(frac: float) -> str:
    """``ok``, ``risky: ...`` or ``too large: ...`` for a time step of ``frac`` T_c."""
    if frac <= DT_SAFE:
        return "ok"
    if frac <= DT_WARN:
        return f"risky: above {DT_SAFE} T_c results start to change"
    return (f"too large: above {DT_WARN} T_c expect wrong results (paired spheres collapse at 0.5 T_c "
            f"without any instability being detected; the overlap check fires only near 0.9 T_c)")


def dt_warning(dt: float, frac: float) -> str | None:
    """The warning a run prints before its first step when Δt (s) is ``frac`` T_c > DT_WARN, else None."""
    if frac <= DT_WARN:
        return None
    return (f"time step {dt:.3g} s is {frac:.2f} T_c (> {DT_WARN} T_c): expect wrong results; the "
            f"time-step study (experiments/stability) saw paired spheres collapse at 0.5 T_c without any "
            f"instability being detected")


def inertial_number(speed, height, d, stress, density) -> float:
    """I = γ̇ d / √(P/ρ) with γ̇ = v/H (docs/physics.md §3)."""
    return (speed / height) * d / math.sqrt(stress / density)
