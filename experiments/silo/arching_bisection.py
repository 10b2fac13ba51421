"""Critical orifice of a cohesive silo by bisection over runs, and a Jenike-style estimate (docs/physics.md §6.3).

    python experiments/silo/arching_bisection.py --lo 4 --hi 16 --runs 3 \\
        [--preset experiments/silo/cohesive_limestone.toml] [--out runs/silo_cohesive] \\
        [--flow-function experiments/silo/results/limestone_flow_function.csv] [--ff-levels 2]
    python experiments/silo/arching_bisection.py --at 11.25 [12.5 ...] --out DIR   # only these orifices, in order

Each run's ``--set`` overrides are kept beside it (``DIR/D*.set.json``) and listed in the table
(``settings``: ``preset`` when there were none, ``?`` for runs made before this was kept).

With ``--at``, the given orifices are run one after the other (finished ones are read), no bisection
follows, and the bracket is taken over every finished run in ``--out`` (largest D0/d that arched,
smallest that flowed). Each row also records the time of the first body out and the stop reason of
the discharge stage (``unstable``: the engine's overlap check stopped it; such a run counts as
flowing if bodies had left before the stop, and is left out of the bracket if none had).

Each run is ``pardem run PRESET --set silo.orifice_diameter=D0`` (D0 given in particle diameters d of
the preset, after scaling); a run *arches* when the protocol reports it (no body out for
``silo.arch_time`` with bodies left). ``--lo`` must arch and ``--hi`` must flow (both are run first
if missing, and checked); then ``--runs`` bisection runs halve the bracket. Runs that finished are read,
not repeated.

Jenike-style estimate, printed and written with the runs (``arching.csv``, ``arching.json``):

    B_crit = H(θ) σ_c(σ1) / (ρ_b g)

the outlet at which the stress that the weight of a dome-shaped arch puts on itself, σ1' = ρ_b g B / H,
equals the unconfined strength σ_c of the powder. Assumptions: H = 2 (circular outlet, a conical
flow channel near vertical, Jenike's H(θ) = 2 + θ/60° at θ = 0); σ1 = the mean vertical stress on
the silo base at the end of the fill, measured in the runs (the static fill is the stress history
the powder has when the orifice opens; the vertical stress is taken as the major principal stress);
σ_c(σ1) from a straight line through the lowest ``--ff-levels`` levels of the flow function of the
uniaxial experiment for the same material (σ_u against σ1; below its lowest consolidation level this
is an extrapolation; all levels with ``--ff-levels 0``); ρ_b the
simulated bulk density of the fill. Units: lengths m, stresses Pa (kPa in the flow function file).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
import tomllib

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
G = 9.81


def particle_diameter(preset: str) -> float:
    """d (m) of the preset's silo species after its [scaling] table."""
    with open(preset, "rb") as fh:
        raw = tomllib.load(fh)
    sp = raw["species"][raw["silo"]["species"]]
    d = float(sp["diameter"]) if sp["shape"] == "paired" else 2 * float(sp["radius"])
    if "scaling" in raw:
        d *= raw["scaling"]["radius"] / raw["scaling"]["reference_radius"]
    return d


def run(preset, out_root, d, ratio, overrides):
    out = os.path.join(out_root, f"D{ratio:.3f}")
    if not os.path.exists(os.path.join(out, "summary.json")):
        cmd = [os.path.join(os.path.dirname(sys.executable), "pardem"), "run", preset, "--out", out, "--overwrite",
               "--set", f"silo.orifice_diameter={ratio * d:.6g}"] + [x for o in overrides for x in ("--set", o)]
        os.makedirs(out_root, exist_ok=True)
        print("+", " ".join(cmd), flush=True)
        t0 = time.perf_counter()
        with open(out + ".log", "w") as log:
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        if rc != 0:
            sys.exit(f"arching_bisection: run D0/d = {ratio:g} failed (exit {rc}); see {out}.log")
        with open(out + ".set.json", "w") as fh:        # the run's --set overrides, for the table
            json.dump(overrides, fh)
        print(f"  D0/d = {ratio:g}: {time.perf_counter() - t0:.0f} s wall", flush=True)
    return read_run(out, d, ratio)


def read_run(out, d, ratio):
    """One row of a finished run: arch flag, bodies out, first body out (s after opening), stop reason."""
    s = json.load(open(os.path.join(out, "summary.json")))
    m = np.asarray(s["discharge_curve"]["mass_kg"])
    t = np.asarray(s["discharge_curve"]["time_s"])
    first = float(t[np.argmax(m > 0)]) if np.any(m > 0) else float("nan")
    dis = [x for x in s["stages"] if x["name"] == "discharge"]
    ratio = round(float(s.get("orifice_over_d", ratio)), 4)     # the run's own D0/d (directory names round it)
    sets = out.rstrip("/") + ".set.json"                        # written by run(); absent for older runs
    settings = " ".join(json.load(open(sets))) if os.path.exists(sets) else "?"
    return {"D0_over_d": ratio, "D0_m": ratio * d, "arched": s["arched"], "discharged_bodies": s["discharged_bodies"],
            "first_out_s": first, "discharge_reason": dis[0]["reason"] if dis else "none",
            "discharge_sim_time_s": dis[0]["sim_time"] if dis else 0.0,
            "bodies": s["bodies"], "flow_rate_kg_s": s["flow_rate_kg_s"], "bulk_density_kg_m3": s["bulk_density_kg_m3"],
            "bottom_stress_at_open_Pa": s.get("bottom_stress_at_open_Pa", float("nan")),
            "wall_time_s": s["wall_time_s"], "settings": settings or "preset", "curve": s["discharge_curve"]}


def flow_function_line(path, levels=0):
    """(a, b) of σ_c = a + b σ1 (kPa): least-squares line through the ``levels`` lowest levels (0: all)
    of the uniaxial flow function CSV (sigma1_kPa, sigma_u_kPa)."""
    with open(path) as fh:
        rows = sorted(csv.DictReader(fh), key=lambda r: float(r["sigma1_kPa"]))
    if levels:
        rows = rows[:levels]
    if len(rows) < 2:
        sys.exit(f"arching_bisection: {path}: need at least 2 flow-function levels for a line")
    s1 = np.array([float(r["sigma1_kPa"]) for r in rows])
    su = np.array([float(r["sigma_u_kPa"]) for r in rows])
    b, a = np.polyfit(s1, su, 1)
    return float(a), float(b), s1.tolist(), su.tolist()


def jenike(rho_b, sigma1_pa, ff, H=2.0):
    """B_crit (m) = H σ_c(σ1) / (ρ_b g), σ_c from the flow-function line ``ff`` = (a, b) in kPa."""
    a, b = ff[0], ff[1]
    sigma_c = (a + b * sigma1_pa / 1e3) * 1e3
    return H * sigma_c / (rho_b * G), sigma_c


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default=os.path.join(ROOT, "experiments", "silo", "cohesive_limestone.toml"))
    p.add_argument("--out", default=os.path.join(ROOT, "runs", "silo_cohesive"))
    p.add_argument("--lo", type=float, help="D0/d that arches")
    p.add_argument("--hi", type=float, help="D0/d that flows")
    p.add_argument("--runs", type=int, default=3, help="bisection runs after the two ends")
    p.add_argument("--at", type=float, nargs="+", help="run only these D0/d, in order; bracket over all runs in --out")
    p.add_argument("--flow-function", default=os.path.join(ROOT, "experiments", "silo", "results", "limestone_flow_function.csv"),
                   help="uniaxial flow function CSV (default: the limestone 5-level run of experiments/uniaxial/README.md)")
    p.add_argument("--ff-levels", type=int, default=2, help="fit the line through the lowest N levels (0: all)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    p.add_argument("--results", default=os.path.join(ROOT, "experiments", "silo", "results"))
    a = p.parse_args(argv)
    d = particle_diameter(a.preset)
    if a.at:
        for ratio in a.at:
            run(a.preset, a.out, d, ratio, a.overrides)
        rows = [read_run(os.path.join(a.out, n), d, float(n[1:])) for n in sorted(os.listdir(a.out))
                if n.startswith("D") and os.path.exists(os.path.join(a.out, n, "summary.json"))]
        # a run the engine's overlap check stopped counts as flowing if bodies had left before the stop
        # (the discharge had begun), and is left out if none had
        valid = [r for r in rows if r["discharge_reason"] != "unstable" or r["discharged_bodies"] > 0]
        for r in rows:
            if r["discharge_reason"] == "unstable":
                print(f"arching_bisection: D0/d = {r['D0_over_d']:g} stopped unstable "
                      f"{r['discharge_sim_time_s']:.3f} s after opening with {r['discharged_bodies']} bodies out; "
                      + ("counted as flowing" if r["discharged_bodies"] > 0 else "left out of the bracket"))
        arched = [r["D0_over_d"] for r in valid if r["arched"]]
        flowed = [r["D0_over_d"] for r in valid if not r["arched"]]
        lo = max(arched) if arched else float("nan")
        hi = min(flowed) if flowed else float("nan")
        if arched and flowed and lo > hi:
            print(f"arching_bisection: not monotonic: {lo:g} arched, {hi:g} flowed")
    elif not 0 < (a.lo or 0) < (a.hi or 0):
        sys.exit("arching_bisection: --lo and --hi: need 0 < lo < hi (D0/d)")
    else:
        rows = [run(a.preset, a.out, d, a.lo, a.overrides), run(a.preset, a.out, d, a.hi, a.overrides)]
        lo, hi = a.lo, a.hi
        if not rows[0]["arched"] or rows[1]["arched"]:
            print(f"arching_bisection: bracket not valid: D0/d = {lo:g} {'arched' if rows[0]['arched'] else 'flowed'}, "
                  f"{hi:g} {'arched' if rows[1]['arched'] else 'flowed'}; widen --lo/--hi")
        else:
            for _ in range(a.runs):
                mid = round(0.5 * (lo + hi), 3)
                r = run(a.preset, a.out, d, mid, a.overrides)
                rows.append(r)
                lo, hi = (mid, hi) if r["arched"] else (lo, mid)
    print(f"{'D0/d':>7} {'D0 mm':>7} {'arched':>6} {'out':>6} {'first s':>7} {'stop':>9} {'rho_b':>7} "
          f"{'sigma_base Pa':>13} {'wall s':>7}  settings")
    for r in sorted(rows, key=lambda r: r["D0_over_d"]):
        print(f"{r['D0_over_d']:7.3f} {r['D0_m'] * 1e3:7.1f} {str(r['arched']):>6} {r['discharged_bodies']:6d} "
              f"{r['first_out_s']:7.3f} {r['discharge_reason']:>9} "
              f"{r['bulk_density_kg_m3']:7.0f} {r['bottom_stress_at_open_Pa']:13.0f} {r['wall_time_s']:7.0f}  {r['settings']}")
    result = {"particle_diameter_m": d, "bracket_D0_over_d": [lo, hi], "bracket_D0_m": [lo * d, hi * d],
              "runs": rows}
    if os.path.exists(a.flow_function):
        ff = flow_function_line(a.flow_function, a.ff_levels)
        rho_b = float(np.mean([r["bulk_density_kg_m3"] for r in rows]))
        s1 = float(np.mean([r["bottom_stress_at_open_Pa"] for r in rows]))
        B, sc = jenike(rho_b, s1, ff)
        result["jenike"] = {"H": 2.0, "rho_b_kg_m3": rho_b, "sigma1_Pa": s1, "sigma_c_Pa": sc, "B_crit_m": B,
                            "B_crit_over_d": B / d, "flow_function": {"a_kPa": ff[0], "b": ff[1],
                                                                      "sigma1_kPa": ff[2], "sigma_u_kPa": ff[3],
                                                                      "levels_fitted": len(ff[2]),
                                                                      "file": os.path.relpath(a.flow_function, ROOT)}}
        print(f"critical orifice (runs): {lo * d * 1e3:.1f} mm < B < {hi * d * 1e3:.1f} mm "
              f"({lo:g} < B/d < {hi:g})")
        print(f"Jenike-style: sigma_c = {ff[0]:.3g} + {ff[1]:.3g} sigma1 (kPa); sigma1 = {s1:.0f} Pa -> "
              f"sigma_c = {sc:.0f} Pa; B = 2 sigma_c/(rho_b g) = {B * 1e3:.1f} mm = {B / d:.1f} d (rho_b = {rho_b:.0f})")
    else:
        print(f"arching_bisection: no flow function at {a.flow_function}; Jenike estimate skipped")
    os.makedirs(a.results, exist_ok=True)
    curves = {r["D0_over_d"]: r.pop("curve") for r in rows}
    with open(os.path.join(a.results, "arching.json"), "w") as fh:
        json.dump(result, fh, indent=2)
    with open(os.path.join(a.results, "arching.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in sorted(rows, key=lambda r: r["D0_over_d"]):
            w.writerow(r)
    _plot(rows, curves, result, os.path.join(a.results, "arching.png"))
    return 0


def _plot(rows, curves, result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.3))
    for r in sorted(rows, key=lambda r: r["D0_over_d"]):
        c = curves[r["D0_over_d"]]
        state = "arched" if r["arched"] else "flows"
        if r.get("discharge_reason") == "unstable":
            state = f"unstable at {r['discharge_sim_time_s']:.2f} s" + ("" if r["discharged_bodies"] else ", none out")
        ax.plot(c["time_s"], c["mass_kg"], "-" if not r["arched"] else "--", label=f"D0/d = {r['D0_over_d']:g}: {state}"
                + ("" if r["settings"] == "preset" else f" ({r['settings'].replace('silo.', '')})"))
    ax.set_xlabel("time since opening (s)")
    ax.set_ylabel("discharged mass (kg)")
    lo, hi = result["bracket_D0_over_d"]
    title = f"cohesive silo: critical orifice between {lo:g} d and {hi:g} d"
    if "jenike" in result:
        title += f" (Jenike-style {result['jenike']['B_crit_over_d']:.1f} d)"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
