"""Beverloo validation of the flat-bottomed silo (docs/physics.md §6.3, issue 10).

Runs ``experiments/silo/beverloo.toml`` for several orifices (or reads runs that finished), fits the
steady flow rate from the linear part of the discharged mass against time, compares it with
Beverloo's ``W = C ρ_b √g (D0 − k d)^{5/2}`` (C = 0.58, k = 1.5) using each run's simulated bulk
density, and writes a CSV and a PNG (simulated against Beverloo, and the discharge curves).

    python experiments/silo/beverloo_study.py [--runs runs/silo_beverloo] [--only 6 9] [--collect]

Each case sets the orifice D0, the bin diameter (≥ 2.5 D0 so the wall does not throttle the flow),
the number of spheres (a settled bed about one bin diameter deep) and the discharge time (about
40 % of the bed leaves, the flow is steady all the while). A run whose ``summary.json`` exists is
not run again. Units: lengths in m, W in kg/s, ρ in kg/m³.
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

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)
from pardem.protocols.silo import beverloo, flow_rate  # noqa: E402

PRESET = os.path.join(ROOT, "experiments", "silo", "beverloo.toml")
D = 0.002            # sphere diameter of the preset (m)
# (D0/d, bin diameter / d, spheres, discharge time in s)
CASES = [(6, 20, 7000, 1.4), (9, 24, 12000, 0.75), (12, 30, 18000, 0.55), (15, 38, 29000, 0.45)]
DEFAULT = (6, 9, 12, 15)
TOLERANCE = 0.15


def run_case(case, runs, ranks):
    """Run one orifice if its summary is missing; returns (out_dir, wall seconds or None if reused)."""
    n, nbin, count, t_dis = case
    out = os.path.join(runs, f"D{n}")
    if os.path.exists(os.path.join(out, "summary.json")):
        return out, None
    cmd = [os.path.join(os.path.dirname(sys.executable), "pardem"), "run", PRESET, "--out", out, "--overwrite",
           "--set", f"silo.orifice_diameter={n * D:.6g}", "--set", f"silo.diameter={nbin * D:.6g}",
           "--set", f"silo.count={count}", "--set", f"silo.discharge_time={t_dis}"]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), "--oversubscribe"] + cmd
    os.makedirs(runs, exist_ok=True)
    print("+", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    with open(os.path.join(runs, f"D{n}.log"), "w") as log:
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    wall = time.perf_counter() - t0
    if rc != 0:
        sys.exit(f"beverloo_study: run D0/d = {n} failed (exit {rc}); see {runs}/D{n}.log")
    return out, wall


def analyse(out):
    """Flow rate fit and Beverloo comparison of one finished run."""
    s = json.load(open(os.path.join(out, "summary.json")))
    t = np.asarray(s["discharge_curve"]["time_s"])
    m = np.asarray(s["discharge_curve"]["mass_kg"])
    W = flow_rate(t, m)                                  # slope between 20 % and 80 % of the discharged mass
    # steadiness: slopes of the first and second halves of that window
    sel = (m >= 0.2 * m[-1]) & (m <= 0.8 * m[-1])
    ts = t[sel]
    mid = 0.5 * (ts[0] + ts[-1])
    w1 = float(np.polyfit(ts[ts <= mid], m[sel][ts <= mid], 1)[0])
    w2 = float(np.polyfit(ts[ts > mid], m[sel][ts > mid], 1)[0])
    d0 = s["orifice_over_d"] * D
    Wb = beverloo(s["bulk_density_kg_m3"], d0, D)
    fill = next(x for x in s["stages"] if x["name"] == "fill")
    dis = next(x for x in s["stages"] if x["name"] == "discharge")
    return {"D0_over_d": s["orifice_over_d"], "D0_m": d0, "bodies": s["bodies"],
            "bulk_density_kg_m3": s["bulk_density_kg_m3"],
            "bulk_density_to_bed_top_kg_m3": s.get("bulk_density_to_bed_top_kg_m3", float("nan")),
            "W_sim_kg_s": W, "W_first_half_kg_s": w1, "W_second_half_kg_s": w2,
            "W_beverloo_kg_s": Wb, "rel_diff": (W - Wb) / Wb, "discharged_bodies": s["discharged_bodies"],
            "arched": s["arched"], "fill_steps": fill["steps"], "discharge_steps": dis["steps"],
            "discharge_sim_time_s": dis["sim_time"], "wall_time_s": s["wall_time_s"]}, (t, m)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", default=os.path.join(ROOT, "runs", "silo_beverloo"), help="run directories")
    p.add_argument("--only", type=int, nargs="+", default=list(DEFAULT), help="D0/d of the cases (6 9 12 15)")
    p.add_argument("--collect", action="store_true", help="only read finished runs")
    p.add_argument("--ranks", type=int, default=1)
    p.add_argument("--results", default=os.path.join(ROOT, "experiments", "silo", "results"))
    a = p.parse_args(argv)
    known = {c[0]: c for c in CASES}
    bad = [n for n in a.only if n not in known]
    if bad:
        sys.exit(f"beverloo_study: --only: no case for D0/d = {bad}; choose from {sorted(known)}")
    rows, curves = [], []
    for n in a.only:
        out = os.path.join(a.runs, f"D{n}")
        if not a.collect:
            out, wall = run_case(known[n], a.runs, a.ranks)
            if wall is not None:
                print(f"D0/d = {n}: {wall:.0f} s wall", flush=True)
        if not os.path.exists(os.path.join(out, "summary.json")):
            print(f"D0/d = {n}: no finished run in {out}, skipped")
            continue
        row, curve = analyse(out)
        row["bin_over_d"] = known[n][1]
        rows.append(row)
        curves.append(curve)
    if not rows:
        sys.exit("beverloo_study: no finished runs")
    os.makedirs(a.results, exist_ok=True)
    keys = ["D0_over_d", "bin_over_d"] + [k for k in rows[0] if k not in ("D0_over_d", "bin_over_d")]
    with open(os.path.join(a.results, "beverloo.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in keys})
    # C and k fitted to the simulations: W^(2/5) = (C ρ_b √g)^(2/5) (D0 − k d)
    fit = None
    if len(rows) >= 2:
        x = np.array([r["D0_m"] for r in rows])
        y = np.array([(r["W_sim_kg_s"] / (r["bulk_density_kg_m3"] * math.sqrt(9.81))) ** 0.4 for r in rows])
        slope, icpt = np.polyfit(x, y, 1)
        fit = {"C": slope**2.5, "k": -icpt / slope / D}
    print(f"{'D0/d':>5} {'bin/d':>5} {'bodies':>6} {'rho_b':>7} {'W sim g/s':>10} {'W Bev g/s':>10} {'diff':>7}")
    for r in rows:
        ok = "ok" if abs(r["rel_diff"]) <= TOLERANCE else "OUT"
        print(f"{r['D0_over_d']:5.0f} {r['bin_over_d']:5.0f} {r['bodies']:6d} {r['bulk_density_kg_m3']:7.1f} "
              f"{r['W_sim_kg_s'] * 1e3:10.4g} {r['W_beverloo_kg_s'] * 1e3:10.4g} {r['rel_diff'] * 100:+6.1f}% {ok}")
    if fit:
        print(f"fit to the simulations: C = {fit['C']:.3f}, k = {fit['k']:.2f}")
    _plot(rows, curves, fit, os.path.join(a.results, "beverloo.png"))
    print(f"wrote {a.results}/beverloo.csv and beverloo.png")
    return 0 if all(abs(r["rel_diff"]) <= TOLERANCE for r in rows) else 1


def _plot(rows, curves, fit, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.3))
    x = np.array([r["D0_over_d"] for r in rows])
    rho = np.mean([r["bulk_density_kg_m3"] for r in rows])
    xs = np.linspace(2.0, max(x) * 1.1, 200)
    ax.plot(xs, [beverloo(rho, v * D, D) * 1e3 for v in xs], "k-",
            label=f"Beverloo C = 0.58, k = 1.5, ρ_b = {rho:.0f} kg/m³")
    ax.errorbar(x, [r["W_beverloo_kg_s"] * 1e3 for r in rows],
                yerr=[TOLERANCE * r["W_beverloo_kg_s"] * 1e3 for r in rows], fmt="none", ecolor="0.5",
                capsize=4, label="±15 % (each run's ρ_b)")
    ax.plot(x, [r["W_sim_kg_s"] * 1e3 for r in rows], "ro", ms=7, label="pardem")
    if fit:
        ax.plot(xs, [fit["C"] / 0.58 * beverloo(rho, v * D, D, k=fit["k"]) * 1e3 for v in xs], "r:",
                label=f"fit: C = {fit['C']:.2f}, k = {fit['k']:.2f}")
    ax.set_xlabel("orifice D0 / d")
    ax.set_ylabel("flow rate W (g/s)")
    ax.set_title("Flat-bottomed silo, d = 2 mm glass-like spheres")
    ax.legend(fontsize=8)
    for r, (t, m) in zip(rows, curves):
        line, = bx.plot(t, m * 1e3, label=f"D0/d = {r['D0_over_d']:.0f}")
        sel = (m >= 0.2 * m[-1]) & (m <= 0.8 * m[-1])
        ts = t[sel]
        b = np.polyfit(ts, m[sel], 1)
        bx.plot(ts, np.polyval(b, ts) * 1e3, "k--", lw=1)
    bx.set_xlabel("time since opening (s)")
    bx.set_ylabel("discharged mass (g)")
    bx.set_title("discharged mass (dashed: fits over 20–80 % of it)")
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
