"""Time-step sweep on the uniaxial tester (SPEC §3, issue 11): where does Δt stop being safe?

Runs one uniaxial preset at several Δt fractions of T_c (fresh fill each), compares the
porosity at σ1 and the unconfined strength σ_u of every level with the smallest-Δt
reference, records the engine's instability message where a run blows up, and draws
the speed-versus-accuracy chart (wall time against error) plus the porosity–stress curves.

    python experiments/stability/timestep_sweep.py [--preset tests/data/uniaxial_tiny.toml]
           [--fractions 0.05,0.1,0.2,0.3,0.5,0.7,0.9] [--out runs/stability_dt]
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def run_one(preset, fraction, out):
    from pardem import config
    from pardem.engine import InstabilityError
    from pardem.protocols.uniaxial import run_uniaxial
    raw = config.load_raw(preset, [f"simulation.dt_fraction={fraction}"])
    t0 = time.perf_counter()
    try:
        summary = run_uniaxial(raw, out, overwrite=True)
        status, message = "completed", ""
    except InstabilityError as exc:
        summary, status, message = {"flow_function": []}, "unstable", str(exc)
    return {"fraction": fraction, "status": status, "message": message, "wall_time_s": time.perf_counter() - t0,
            "flow_function": summary.get("flow_function", []), "out": out}


def porosity_at(out, sigma):
    path = os.path.join(out, "loading_series.csv")
    if not os.path.exists(path):
        return float("nan")
    rows = [r for r in csv.DictReader(open(path)) if r["stage"].startswith("confined")]
    s = np.array([float(r["sigma_top_kPa"]) for r in rows])
    e = np.array([float(r["porosity"]) for r in rows])
    return float(np.interp(sigma, s, e)) if s.size and s.max() >= sigma else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default=str(ROOT / "tests" / "data" / "uniaxial_tiny.toml"))
    ap.add_argument("--fractions", default="0.05,0.1,0.2,0.3,0.5,0.7,0.9")
    ap.add_argument("--out", default=str(ROOT / "runs" / "stability_dt"))
    args = ap.parse_args(argv)
    fractions = [float(x) for x in args.fractions.split(",")]
    results = [run_one(args.preset, f, os.path.join(args.out, f"dt_{f:g}")) for f in fractions]
    ref = results[0]
    ref_su = [r["sigma_u_kPa"] for r in ref["flow_function"]]
    sig1 = [r["sigma1_kPa"] for r in ref["flow_function"]]
    for r in results:
        su = [x["sigma_u_kPa"] for x in r["flow_function"]]
        r["sigma_u_error"] = (float(np.max(np.abs(np.array(su) - ref_su) / np.array(ref_su)))
                              if len(su) == len(ref_su) and su else float("nan"))
        por = [porosity_at(r["out"], s) for s in sig1]
        por_ref = [porosity_at(ref["out"], s) for s in sig1]
        r["porosity_error"] = float(np.nanmax(np.abs(np.array(por) - por_ref))) if sig1 else float("nan")
        print(f"dt = {r['fraction']:.2f} T_c: {r['status']:9s} wall {r['wall_time_s']:7.1f} s  "
              f"max sigma_u error {r['sigma_u_error']:.3f}  max porosity difference {r['porosity_error']:.4f}"
              + (f"  [{r['message']}]" if r["message"] else ""))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "timestep_sweep.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ok = [r for r in results if r["status"] == "completed" and r is not ref]
    ax.plot([r["wall_time_s"] for r in ok], [r["sigma_u_error"] for r in ok], "o-")
    for r in ok:
        ax.annotate(f"{r['fraction']:g} T_c", (r["wall_time_s"], r["sigma_u_error"]), fontsize=8)
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel(f"max relative error of σ_u vs {ref['fraction']:g} T_c")
    ax.set_title("Time step: speed against accuracy")
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "speed_accuracy_dt.png"), dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for r in results:
        path = os.path.join(r["out"], "loading_series.csv")
        if os.path.exists(path):
            rows = [q for q in csv.DictReader(open(path)) if q["stage"].startswith("confined")]
            ax.plot([float(q["sigma_top_kPa"]) for q in rows], [float(q["porosity"]) for q in rows],
                    label=f"{r['fraction']:g} T_c ({r['status']})")
    ax.set_xlabel("axial stress (kPa)")
    ax.set_ylabel("porosity")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "porosity_stress_dt.png"), dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
