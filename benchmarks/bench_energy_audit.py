"""Cost of the energy audit (issue 29): a step with the audit on against the same step with it off.

Scene: 1000 spheres of 1 mm (EEPA, adhesion, friction, rolling friction), periodic in x and y, a
floor and a top plane moving down at 0.4 m/s, g = 3000 m/s², Δt = 0.2 T_c (the scene of
benchmarks/README.md, "Contact-law refactor: instruction counts"). Two identical simulations, one
with the audit, one without, are warmed up and then timed side by side in one process: chunks of
``--interval`` steps (one audit interval each: its state energies at both ends included),
alternating on and off, ``--repeats`` times; the ratio of the summed times is the cost. The
trajectories are compared bit for bit at the end.

``--callgrind``: instead, count instructions (valgrind's callgrind, collection switched on only
around ``--interval`` steps with ``callgrind_control``) of one child process per mode; immune to
the load of a shared machine.

    python benchmarks/bench_energy_audit.py [--interval 100] [--repeats 10] [--warmup 1500]
    python benchmarks/bench_energy_audit.py --callgrind [--warmup 800]
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pardem.contact.models import eepa_row  # noqa: E402
from pardem.energy import EnergyAudit  # noqa: E402
from pardem.engine import Simulation  # noqa: E402
from pardem.insertion import BoxRegion, insert_random  # noqa: E402
from pardem.particles.shapes import sphere_template  # noqa: E402
from pardem.walls.walls import ConstantVelocity, Wall  # noqa: E402


def scene(audit: bool) -> Simulation:
    lx, ly, lz = 0.012, 0.012, 0.016
    sim = Simulation([0, 0, 0], [lx, ly, lz], periodic=(True, True, False), gravity=(0, 0, -3000.0), seed=1,
                     energy_audit=EnergyAudit(threshold=1e9) if audit else None)
    sim.add_material("p", 2500.0)
    sim.add_material("w", 7800.0)
    row = eepa_row(1000.0, 3500.0, -0.002, 0.0, mu=0.5, mu_roll=0.001)
    sim.set_contact("p", "p", row)
    sim.set_contact("p", "w", row)
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    sim.add_wall(Wall("top", "plane", "w", point=(0, 0, lz), normal=(0, 0, -1), motion=ConstantVelocity((0, 0, -0.4))))
    tmpl = sphere_template(0.5e-3)
    com, quat = insert_random(np.random.default_rng(5), BoxRegion((0, 0, 0.0005), (lx, ly, lz - 0.0005)), tmpl, 1000)
    sim.add_bodies(tmpl, "p", com, quat=quat)
    sim.set_time_step(fraction=0.2)
    return sim


def side_by_side(args) -> dict:
    sims = {"on": scene(True), "off": scene(False)}
    for s in sims.values():
        s.run(steps=args.warmup, callback_interval=args.interval)
    spent = {"on": 0.0, "off": 0.0}
    ratios = []
    for _ in range(args.repeats):
        t = {}
        for mode in ("off", "on"):
            t0 = time.perf_counter()
            sims[mode].run(steps=args.interval, callback_interval=args.interval)
            t[mode] = time.perf_counter() - t0
            spent[mode] += t[mode]
        ratios.append(t["on"] / t["off"])
    same = all(np.array_equal(getattr(sims["on"], f), getattr(sims["off"], f))
               for f in ("body_pos", "body_vel", "body_angmom"))
    return {"interval": args.interval, "repeats": args.repeats, "steps_timed": args.interval * args.repeats,
            "contacts": sims["on"].contacts, "time_on_s": spent["on"], "time_off_s": spent["off"],
            "ratio": spent["on"] / spent["off"], "ratio_median": float(np.median(ratios)),
            "ratio_min": float(np.min(ratios)), "ratio_max": float(np.max(ratios)), "same_trajectory": same,
            "load_average": os.getloadavg()}


def count_child(args):
    """One callgrind child: warm up, then count ``interval`` steps (collection on only there)."""
    sim = scene(args.count == "on")
    sim.run(steps=args.warmup, callback_interval=args.interval)
    pid = str(os.getpid())
    subprocess.run(["callgrind_control", "-i", "on", pid], check=True, capture_output=True)
    sim.run(steps=args.interval, callback_interval=args.interval)
    subprocess.run(["callgrind_control", "-i", "off", pid], check=True, capture_output=True)
    print(json.dumps({"mode": args.count, "contacts": sim.contacts,
                      "position_sum": float(sim.body_pos[:sim.n_bodies].sum())}))


def callgrind(args) -> dict:
    out = {}
    tmp = tempfile.mkdtemp(prefix="bench_audit_")
    for mode in ("off", "on"):
        prefix = os.path.join(tmp, f"callgrind.{mode}")
        p = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={prefix}.%p",
                            sys.executable, os.path.abspath(__file__), "--count", mode, "--warmup", str(args.warmup),
                            "--interval", str(args.interval)], capture_output=True, text=True)
        info = json.loads([line for line in p.stdout.splitlines() if line.startswith("{")][-1])
        total = 0
        for f in glob.glob(prefix + ".*"):
            for line in open(f):
                if line.startswith("summary:") or line.startswith("totals:"):
                    total = max(total, int(line.split()[1]))
        out[mode] = {"instructions": total, **info}
    out["ratio"] = out["on"]["instructions"] / out["off"]["instructions"]
    out["interval"] = args.interval
    out["warmup"] = args.warmup
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--interval", type=int, default=100, help="steps per audit interval (and per timed chunk)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=1500)
    ap.add_argument("--callgrind", action="store_true")
    ap.add_argument("--count", choices=("on", "off"), help=argparse.SUPPRESS)
    ap.add_argument("--json", help="write the result here too")
    args = ap.parse_args()
    if args.count:
        count_child(args)
        return
    res = callgrind(args) if args.callgrind else side_by_side(args)
    print(json.dumps(res, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
