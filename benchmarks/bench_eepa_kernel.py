"""EEPA against the linear model in pardem's pair kernel on the *same* contact state (issue 9).

    PYTHONPATH=. python benchmarks/bench_eepa_kernel.py [--steps 500] [--repeat 5]

`lammps_compare.py --eepa` compares two whole runs, and the EEPA run has more contacts than the
linear one (its adhesion and plasticity keep more pairs touching), so its ratio mixes the cost of
the model with the cost of a different packing. Here both scenes of `lammps_compare.py` (the
LAMMPS reference bed, linear and EEPA rows) first run ``--steps`` steps each; then
`pair_forces` is timed on the linear run's state (the same positions, velocities and pair list)
with the linear row and with the EEPA row, alternating, ``--repeat`` times 30 calls each
(history copied per call so that every call sees the same state). It prints both kernel times,
their ratio, the touching-pair counts of the two runs and their whole-step times.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import lammps_compare as lc  # noqa: E402
from pardem.contact.forces import pair_forces  # noqa: E402


def kernel_call(sim, rows):
    """One pair_forces evaluation of ``sim``'s state with the parameter rows of ``rows`` (a Simulation)."""
    v = sim.verlet
    pair_forces(rows._pair_law, v.pair_i, v.pair_j, v.pair_shift, v.n, sim._box_len, sim.n_elem_owned,
                sim.elem_pos, sim.elem_radius, sim.elem_body, sim.elem_material,
                sim.body_pos, sim.body_vel, sim.body_omega, sim.body_mass, sim.body_inertia_scalar,
                rows.mat_row, rows.params, sim.pair_history.copy(), sim.dt,
                sim.body_force, sim.body_torque, sim.pair_overlap.copy(), sim.pair_fn.copy(), sim._stats.copy(),
                sim._pp_spheres)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--data", default=os.path.join(HERE, ".cache", "lammps", "data.bed"))
    a = p.parse_args(argv)
    if not os.path.exists(a.data):
        raise SystemExit(f"{a.data}: missing; run benchmarks/lammps_compare.py once (it writes the bed)")
    data = lc.read_data_bed(a.data)
    sims = {m: lc.pardem_scene(data, m) for m in ("linear", "eepa")}
    step_ms = {}
    for m, s in sims.items():
        s.step(10)
        t0 = time.perf_counter()
        s.step(a.steps)
        step_ms[m] = (time.perf_counter() - t0) / a.steps * 1e3
    touching = {m: int(np.count_nonzero(s.pair_overlap > 0)) for m, s in sims.items()}
    base = sims["linear"]
    for m in sims:
        kernel_call(base, sims[m])              # compile / warm
    times = {m: [] for m in sims}
    for _ in range(a.repeat):
        for m in sims:
            t0 = time.perf_counter()
            for _ in range(30):
                kernel_call(base, sims[m])
            times[m].append((time.perf_counter() - t0) / 30 * 1e3)
    med = {m: float(np.median(t)) for m, t in times.items()}
    print(f"pair_forces on the linear run's state ({base.verlet.n} listed pairs, {touching['linear']} touching), "
          f"ms per call: linear {', '.join(f'{x:.2f}' for x in times['linear'])}; "
          f"EEPA {', '.join(f'{x:.2f}' for x in times['eepa'])}")
    print(f"kernel EEPA / linear, same state: {med['eepa'] / med['linear']:.3f}")
    print(f"own runs after {a.steps} steps: touching pairs linear {touching['linear']}, EEPA {touching['eepa']} "
          f"({touching['eepa'] / max(1, touching['linear']):.2f} x); whole step linear {step_ms['linear']:.2f} ms, "
          f"EEPA {step_ms['eepa']:.2f} ms ({step_ms['eepa'] / step_ms['linear']:.2f} x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
