"""Critical time step of a dense packing by bisection (SPEC §3, issue 11).

Settles a dense bed of EEPA paired spheres (or spheres), then, from the same saved
state, integrates a fixed number of steps at Δt = f·T_c and bisects f for the largest
value the engine's instability check (overlap bound, NaN, energy blow-up) accepts.
Compares with the single-contact limit √(m/k) and the dense-packing estimate
0.221 √(m/k_max) (which includes rotation).

    python experiments/stability/critical_dt.py [--bodies 400] [--steps 3000] [--shape paired]
"""
from __future__ import annotations

import argparse
import copy
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def build(n, shape):
    from pardem.contact.models import eepa_row
    from pardem.engine import Simulation
    from pardem.insertion import BoxRegion, insert_random
    from pardem.particles.shapes import paired_sphere_template, sphere_template
    from pardem.walls.walls import ConstantVelocity, Wall
    L = 0.010
    sim = Simulation([0, 0, 0], [L, L, 0.03], periodic=(True, True, False), gravity=(0, 0, -9.81), seed=1)
    sim.add_material("p", 2500.0)
    sim.add_material("w", 7800.0)
    row = eepa_row(1000.0, 3500.0, -0.0005, 0.0, mu=0.5, mu_roll=0.001)
    sim.set_contact("p", "p", row)
    sim.set_contact("p", "w", eepa_row(1000.0, 3500.0, 0.0, 0.0, mu=0.3))
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    tmpl = paired_sphere_template(1e-3) if shape == "paired" else sphere_template(0.5e-3)
    com, q = insert_random(np.random.default_rng(2), BoxRegion((0, 0, 0.0005), (L, L, 0.028)), tmpl, n)
    sim.add_bodies(tmpl, "p", com, quat=q)
    return sim


def stable(state_parts, scalars, n, shape, fraction, steps):
    from pardem.engine import InstabilityError
    sim = build(n, shape)
    sim.restore_state(copy.deepcopy(state_parts), copy.deepcopy(scalars))
    t_c = sim.critical_time_step()
    sim.dt = fraction * t_c
    sim.dt_fraction = fraction
    try:
        sim.run(steps=steps, callback_interval=200)
        return True, ""
    except InstabilityError as exc:
        return False, str(exc)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bodies", type=int, default=400)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--shape", choices=["paired", "sphere"], default="paired")
    ap.add_argument("--iterations", type=int, default=7)
    args = ap.parse_args(argv)
    sim = build(args.bodies, args.shape)
    sim.set_time_step(fraction=0.1)
    sim.run(until=0.12)                                   # settle into a dense bed
    arrays, scalars = sim.checkpoint_state()
    parts = [dict(arrays)]
    lo, hi = 0.1, 2.0
    msg_hi = ""
    for _ in range(args.iterations):
        mid = 0.5 * (lo + hi)
        ok, msg = stable(parts, scalars, args.bodies, args.shape, mid, args.steps)
        print(f"dt = {mid:.4f} T_c: {'stable' if ok else 'UNSTABLE: ' + msg}")
        if ok:
            lo = mid
        else:
            hi, msg_hi = mid, msg
    m = float(sim.body_mass.min())
    k_max = 3500.0
    print(f"largest stable dt = {lo:.3f} T_c (T_c = sqrt(m/k_max) = {math.sqrt(m / k_max):.4g} s); "
          f"first unstable {hi:.3f} T_c; dense-packing estimate 0.221 T_c; message at failure: {msg_hi}")


if __name__ == "__main__":
    main()
