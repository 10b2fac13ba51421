"""Critical time step of a dense packing by bisection (docs/physics.md §3, issue 11).

Settles a dense bed of EEPA paired spheres (or spheres) under gravity in a box periodic in x and y
(k1 = 1 kN/m, k2 = 3.5 kN/m, f0 = −0.5 mN, μ = 0.5, e = 0.4, ρ = 2500 kg/m³, d = 1 mm), then, from
the same saved state, integrates ``--steps`` steps at Δt = f·T_c and bisects f for the largest value
the engine's instability check (overlap bound, NaN, kinetic-energy blow-up) accepts. T_c is the
engine's √(m_min/k_max) with k_max = k2. The result is compared with

* the single-contact limits of velocity Verlet for an undamped spring, 2/ω: 2 √(m/k) for a body on
  a wall and √2 √(m/k) for two equal bodies (m* = m/2), i.e. 2.0 and 1.41 T_c;
* the dense-packing estimate with rotation, 0.221 √(m/k_max) (one published value).

Two limits are bisected: the largest Δt the engine's check accepts for ``--steps`` steps, and the
largest Δt after which the bed is still at rest (KE/PE below ``--quiet``, the docs/physics.md §5 settle
criterion). Above the second the integrator pumps energy into the bed (it "boils") while the
engine's check still passes; both limits are bounds from above (slower growth needs more steps).

    python experiments/stability/critical_dt.py --out runs/stability/critical_dt [--bodies 400]
           [--steps 3000] [--shapes paired,sphere] [--iterations 7]

Writes critical_dt.csv (every tested fraction), critical_dt.json and critical_dt.png; tested
fractions are cached in the JSON and not rerun.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

K1, K2 = 1000.0, 3500.0


def build(n, shape):
    from pardem.contact.models import eepa_row
    from pardem.engine import Simulation
    from pardem.insertion import BoxRegion, insert_random
    from pardem.particles.shapes import paired_sphere_template, sphere_template
    from pardem.walls.walls import Wall
    L = 0.010
    sim = Simulation([0, 0, 0], [L, L, 0.03], periodic=(True, True, False), gravity=(0, 0, -9.81), seed=1)
    sim.add_material("p", 2500.0)
    sim.add_material("w", 7800.0)
    sim.set_contact("p", "p", eepa_row(K1, K2, -0.0005, 0.0, mu=0.5, mu_roll=0.001))
    sim.set_contact("p", "w", eepa_row(K1, K2, 0.0, 0.0, mu=0.3))
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    tmpl = paired_sphere_template(1e-3) if shape == "paired" else sphere_template(0.5e-3)
    com, q = insert_random(np.random.default_rng(2), BoxRegion((0, 0, 0.0005), (L, L, 0.028)), tmpl, n)
    sim.add_bodies(tmpl, "p", com, quat=q)
    return sim


def stable(parts, scalars, n, shape, fraction, steps):
    """(stable, message, KE/PE at the end, largest overlap / radius seen) of ``steps`` steps at f·T_c."""
    from pardem.contact.forces import STAT_MAX_OVERLAP_RATIO
    from pardem.engine import InstabilityError
    from pardem.measure import kinetic_energy, potential_energy
    sim = build(n, shape)
    sim.restore_state(copy.deepcopy(parts), copy.deepcopy(scalars))
    sim.dt = fraction * sim.critical_time_step()
    sim.dt_fraction = fraction
    worst = [0.0]

    def watch(s):
        worst[0] = max(worst[0], float(s._stats[STAT_MAX_OVERLAP_RATIO]))

    try:
        sim.run(steps=steps, callback=watch, callback_interval=100)
        ok, msg = True, ""
    except InstabilityError as exc:
        ok, msg = False, str(exc)
    return ok, msg, kinetic_energy(sim) / potential_energy(sim), worst[0]


def bisect(shape, args, cache):
    from pardem.measure import coordination_number, kinetic_energy, potential_energy
    key = f"{shape}_{args.bodies}_{args.steps}"
    entry = cache.setdefault(key, {"tested": {}})
    sim = build(args.bodies, shape)
    sim.set_time_step(fraction=0.1)
    t0 = time.perf_counter()
    sim.run(until=args.settle)                       # settle into a dense bed
    entry["settle_wall_s"] = time.perf_counter() - t0
    entry["Z"] = coordination_number(sim)
    entry["m_min_kg"] = float(sim.body_mass.min())
    entry["T_c_s"] = sim.critical_time_step()
    arrays, scalars = sim.checkpoint_state()
    parts = [dict(arrays)]
    entry["ke_pe_settled"] = kinetic_energy(sim) / potential_energy(sim)

    def trial(f):
        t = entry["tested"].get(f"{f}")
        if t is None or "ke_pe_end" not in t:
            ok, msg, ke_pe, ov = stable(parts, scalars, args.bodies, shape, f, args.steps)
            t = entry["tested"][f"{f}"] = {"stable": ok, "message": msg, "ke_pe_end": ke_pe, "max_overlap_ratio": ov}
        return t

    for f in (float(x) for x in args.probe.split(",") if x):   # fixed probes: how quiet is "stable"?
        t = trial(f)
        print(f"{shape}: dt = {f:.4f} T_c: {'stable' if t['stable'] else 'UNSTABLE'}  KE/PE after "
              f"{args.steps} steps {t['ke_pe_end']:.3g}  max overlap {t['max_overlap_ratio']:.3g} R", flush=True)
    lo, hi, msg_hi = 0.1, 2.0, ""
    for _ in range(args.iterations):
        mid = round(0.5 * (lo + hi), 6)
        t = trial(mid)
        ok, msg = t["stable"], t["message"]
        print(f"{shape}: dt = {mid:.4f} T_c: {'stable' if ok else 'UNSTABLE: ' + msg}  KE/PE after "
              f"{args.steps} steps {t['ke_pe_end']:.3g}  max overlap {t['max_overlap_ratio']:.3g} R", flush=True)
        if ok:
            lo = mid
        else:
            hi, msg_hi = mid, msg
    entry.update(largest_stable=lo, first_unstable=hi, message=msg_hi)
    # second criterion: the bed stays at rest (KE/PE after the trial below the settle criterion)
    qlo, qhi = 0.1, hi
    for _ in range(args.iterations):
        mid = round(0.5 * (qlo + qhi), 6)
        t = trial(mid)
        quiet = t["stable"] and t["ke_pe_end"] < args.quiet
        print(f"{shape}: dt = {mid:.4f} T_c: {'at rest' if quiet else 'heated'} (KE/PE {t['ke_pe_end']:.3g})", flush=True)
        if quiet:
            qlo = mid
        else:
            qhi = mid
    entry.update(largest_quiet=qlo, first_heated=qhi, quiet_limit=args.quiet)
    return entry


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bodies", type=int, default=400)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--settle", type=float, default=0.12, help="settling time (s) at 0.1 T_c")
    ap.add_argument("--shapes", default="paired,sphere")
    ap.add_argument("--iterations", type=int, default=7)
    ap.add_argument("--quiet", type=float, default=1e-5,
                    help="KE/PE a bed at rest stays below (the settle criterion of docs/physics.md §5)")
    ap.add_argument("--probe", default="0.1,0.3,0.5,0.7,1.0", help="fractions always tried besides the bisection")
    ap.add_argument("--out", default=str(ROOT / "runs" / "stability" / "critical_dt"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jpath = out / "critical_dt.json"
    cache = json.loads(jpath.read_text()) if jpath.exists() else {}
    results = {}
    for shape in args.shapes.split(","):
        results[shape] = bisect(shape, args, cache)
        jpath.write_text(json.dumps(cache, indent=1))
        e = results[shape]
        print(f"{shape}: largest stable dt = {e['largest_stable']:.3f} T_c (T_c = sqrt(m/k_max) = {e['T_c_s']:.4g} s, "
              f"Z = {e['Z']:.2f}); first unstable {e['first_unstable']:.3f} T_c; single contact 1.41-2.0 T_c; "
              f"dense-packing estimate 0.221 T_c; message at failure: {e['message']}")
        print(f"{shape}: largest dt keeping the bed at rest (KE/PE < {args.quiet:g} after {args.steps} steps) = "
              f"{e['largest_quiet']:.3f} T_c; first heated {e['first_heated']:.3f} T_c")
    with open(out / "critical_dt.csv", "w") as fh:
        fh.write("shape,bodies,steps,fraction_of_tc,stable,ke_pe_end,max_overlap_ratio,message\n")
        for shape, e in results.items():
            for f, t in sorted(e["tested"].items(), key=lambda kv: float(kv[0])):
                fh.write(f"{shape},{args.bodies},{args.steps},{f},{t['stable']},{t['ke_pe_end']:.4g},"
                         f"{t['max_overlap_ratio']:.4g},\"{t['message']}\"\n")
    import common
    pyplot = common.plt()
    fig, (ax, bx) = pyplot.subplots(1, 2, figsize=(13, 3.8))
    for y, (shape, e) in enumerate(results.items()):
        for f, t in e["tested"].items():
            ax.plot(float(f), y, "o" if t["stable"] else "x", color="g" if t["stable"] else "r")
        ax.plot([e["largest_stable"], e["first_unstable"]], [y, y], "k-", lw=3, alpha=0.4)
        ax.plot([e["largest_quiet"], e["first_heated"]], [y, y], "-", color="orange", lw=6, alpha=0.6)
        pts = sorted((float(f), t["ke_pe_end"]) for f, t in e["tested"].items() if t["stable"])
        bx.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{shape}: after {args.steps} steps")
        bx.axhline(e["ke_pe_settled"], ls=":", color=f"C{y}", lw=1, label=f"{shape}: settled bed (0.1 T_c)")
    bx.axhline(args.quiet, ls="--", color="orange", lw=1, label=f"at rest: KE/PE < {args.quiet:g}")
    for x, lab, c in ((0.221, "0.221 √(m/k_max)", "C0"), (1.0, "√(m/k)", "C1"),
                      (math.sqrt(2), "Verlet, two bodies √2 √(m/k)", "C2"), (2.0, "Verlet, body on wall 2 √(m/k)", "C3")):
        ax.axvline(x, ls="--", color=c, lw=1, label=lab)
    ax.set_yticks(range(len(results)), [f"{s} (Z={e['Z']:.1f})" for s, e in results.items()])
    ax.set_ylim(-0.7, len(results) - 0.3)
    ax.set_xlabel("Δt / √(m_min/k_max)   (o passed, x stopped by the engine within %d steps;\n"
                  "grey bar: engine-check limit, orange bar: the bed stops staying at rest)" % args.steps)
    ax.set_title(f"Critical time step of a settled bed ({args.bodies} bodies, bisection)")
    ax.legend(fontsize=7, loc="upper left")
    bx.set_yscale("log")
    bx.set_xlabel("Δt / √(m_min/k_max)")
    bx.set_ylabel("KE/PE at the end of the trial")
    bx.set_title("how quiet the runs that passed the check are")
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "critical_dt.png", dpi=110)
    pyplot.close(fig)


if __name__ == "__main__":
    main()
