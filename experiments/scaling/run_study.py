"""Coarse-graining verification study (SPEC §6.2, issue 7): sizes x scaling rules against the reference.

For one material case (cohesionless, constant adhesion, load-dependent adhesion) this runs the
periodic-cuboid uniaxial protocol of experiments/scaling/reference.toml at the reference radius
and at larger radii with each scaling rule, then compares with the reference:

* relative error of the unconfined strength σ_u,
* RMS difference of the confined σ–ε curve (on the reference's strain grid, kPa),

and draws the speed–accuracy chart (wall time against σ_u error, one point per size and rule)
and wall time / particle count against particle size.

    python experiments/scaling/run_study.py --case constant_adhesion [--sizes 2,2.5,3,3.75]
           [--rules unscaled,stiffness_only,p1,p2,p3] [--reduced] [--out runs/scaling]

``--reduced`` uses a 30 x 30 mm box (a few hundred reference spheres) that runs in minutes;
the full box is the benchmark (one Slurm array task per size x rule: slurm/scaling_array.sbatch).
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
PRESET = ROOT / "experiments" / "scaling" / "reference.toml"

CASES = {
    "cohesionless": ["contacts.0.f0=0.0", "contacts.0.kadh=0.0"],
    "constant_adhesion": ["contacts.0.f0=-0.5", "contacts.0.kadh=0.0"],
    "load_dependent": ["contacts.0.f0=0.0", "contacts.0.kadh=7500.0"],
}
RULES = {
    "unscaled": ["scaling.scale_stiffness=false", "scaling.scale_adhesion=false"],
    "stiffness_only": ["scaling.scale_stiffness=true", "scaling.scale_adhesion=false"],
    "p1": ["scaling.adhesion_exponent=1.0"],
    "p2": ["scaling.adhesion_exponent=2.0"],
    "p3": ["scaling.adhesion_exponent=3.0"],
}
REDUCED = ["uniaxial.box_size=[0.03, 0.03]", "uniaxial.count=480", "uniaxial.mould_height=0.3",
           "uniaxial.settle_max_time=0.4"]


def overrides(case, radius_mm, rule, reduced):
    sets = list(CASES[case]) + [f"scaling.radius={radius_mm * 1e-3}"] + (REDUCED if reduced else [])
    if radius_mm != 2.0:
        sets += RULES[rule]
    return sets


def run_one(case, radius_mm, rule, reduced, out):
    from pardem import config
    from pardem.protocols.uniaxial import run_uniaxial
    raw = config.load_raw(str(PRESET), overrides(case, radius_mm, rule, reduced))
    t0 = time.perf_counter()
    summary = run_uniaxial(raw, out, overwrite=True)
    ff = summary["flow_function"]
    return {"case": case, "radius_mm": radius_mm, "rule": rule if radius_mm != 2.0 else "reference",
            "bodies": summary["bodies"], "wall_time_s": time.perf_counter() - t0,
            "sigma_u_kPa": ff[0]["sigma_u_kPa"] if ff else float("nan"), "out": out}


def confined_curve(out):
    rows = [r for r in csv.DictReader(open(os.path.join(out, "loading_series.csv")))
            if r["stage"].startswith("confined")]
    e = np.array([float(r["strain"]) for r in rows])
    s = np.array([float(r["sigma_top_kPa"]) for r in rows])
    keep = e > 0
    return e[keep], s[keep]


def compare(results):
    ref = next(r for r in results if r["rule"] == "reference")
    e_ref, s_ref = confined_curve(ref["out"])
    for r in results:
        r["sigma_u_error"] = (r["sigma_u_kPa"] - ref["sigma_u_kPa"]) / ref["sigma_u_kPa"]
        e, s = confined_curve(r["out"])
        grid = e_ref[(e_ref >= e.min()) & (e_ref <= e.max())] if e.size else e_ref[:0]
        r["confined_rms_kPa"] = float(np.sqrt(np.mean((np.interp(grid, e, s) - np.interp(grid, e_ref, s_ref)) ** 2))) \
            if grid.size else float("nan")
    return results


def charts(results, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for rule in sorted({r["rule"] for r in results} - {"reference"}):
        pts = sorted((r["wall_time_s"], abs(r["sigma_u_error"]), r["radius_mm"]) for r in results if r["rule"] == rule)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=rule)
        for p in pts:
            ax.annotate(f"{p[2]:g} mm", (p[0], p[1]), fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("|relative error of σ_u| vs reference")
    ax.set_title("Coarse graining: speed against accuracy")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "speed_accuracy.png"), dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    by_size = {}
    for r in results:
        by_size.setdefault(r["radius_mm"], []).append(r)
    sizes = sorted(by_size)
    ax.plot(sizes, [np.mean([r["wall_time_s"] for r in by_size[s]]) for s in sizes], "o-", label="wall time (s)")
    ax.set_xlabel("particle radius (mm)")
    ax.set_ylabel("wall time (s)")
    ax2 = ax.twinx()
    ax2.plot(sizes, [by_size[s][0]["bodies"] for s in sizes], "s--", color="C1", label="particles")
    ax2.set_ylabel("particles")
    fig.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "cost_vs_size.png"), dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=sorted(CASES), default="constant_adhesion")
    ap.add_argument("--sizes", default="2,2.5,3,3.75")
    ap.add_argument("--rules", default="unscaled,stiffness_only,p1,p2,p3")
    ap.add_argument("--reduced", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "runs" / "scaling"))
    args = ap.parse_args(argv)
    sizes = [float(x) for x in args.sizes.split(",")]
    rules = args.rules.split(",")
    base = os.path.join(args.out, args.case)
    results = [run_one(args.case, 2.0, "reference", args.reduced, os.path.join(base, "R2_reference"))]
    for size in sizes:
        if size == 2.0:
            continue
        for rule in rules:
            results.append(run_one(args.case, size, rule, args.reduced, os.path.join(base, f"R{size:g}_{rule}")))
    compare(results)
    os.makedirs(base, exist_ok=True)
    with open(os.path.join(base, "study.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    with open(os.path.join(base, "study.csv"), "w") as fh:
        fh.write("radius_mm,rule,bodies,wall_time_s,sigma_u_kPa,sigma_u_error,confined_rms_kPa\n")
        for r in results:
            fh.write(f"{r['radius_mm']},{r['rule']},{r['bodies']},{r['wall_time_s']:.1f},{r['sigma_u_kPa']:.4g},"
                     f"{r['sigma_u_error']:.4f},{r['confined_rms_kPa']:.4g}\n")
            print(f"R = {r['radius_mm']:4.2f} mm {r['rule']:15s} N = {r['bodies']:6d} wall {r['wall_time_s']:7.1f} s "
                  f"sigma_u {r['sigma_u_kPa']:8.3f} kPa  error {r['sigma_u_error']:+.3f}  "
                  f"confined RMS {r['confined_rms_kPa']:.3g} kPa")
    charts(results, base)


if __name__ == "__main__":
    main()
