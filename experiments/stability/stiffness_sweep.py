"""Contact-stiffness sweep on the uniaxial tester (docs/physics.md §6.1, issue 11): what does a softer contact buy
and what does it cost?

Reduced sample: tests/data/uniaxial_tiny.toml (250 paired spheres, 8 mm mould), one consolidation
level, Δt = 0.1 T_c of each case (T_c = min(√(m/k2), Rayleigh time of the Hertz wall contacts), as
the engine computes it). k1 is swept with the contact plasticity held fixed (k2 = 3.5 k1, k_t = 2/7
k1, f0 and kadh unchanged). Compared with the stiffest case (and the study's k1 = 1 kN/m is in the
table): the porosity–stress curve (compressibility), the strain and porosity at σ1, σ_u, and the
wall time.

    python experiments/stability/stiffness_sweep.py --out runs/stability/stiffness [--k1 500,1000,2000,5000]

Writes stiffness_sweep.csv / .json, speed_accuracy_stiffness.png and curves_stiffness.png. Finished
cases are reused.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

KEYS = ["k1_N_m", "k2_N_m", "status", "wall_time_s", "steps", "dt_s", "fill_porosity", "porosity_at_sigma1",
        "strain_at_sigma1", "porosity_after_unloading", "sigma_u_kPa", "strain_at_peak", "porosity_error",
        "sigma_u_error", "unconfined_curve_error", "wall_time_vs_reference", "message"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default=str(common.TINY))
    ap.add_argument("--k1", default="500,1000,2000,5000", help="virgin loading stiffness values (N/m)")
    ap.add_argument("--k2-ratio", type=float, default=3.5, help="k2 / k1 (held fixed)")
    ap.add_argument("--level", type=float, default=8.0, help="consolidation stress σ1 (kPa)")
    ap.add_argument("--dt-fraction", type=float, default=0.1)
    ap.add_argument("--out", default=str(common.ROOT / "runs" / "stability" / "stiffness"))
    ap.add_argument("--scatter", default=str(common.ROOT / "runs" / "stability" / "dt" / "timestep_sweep.json"),
                    help="time-step sweep JSON whose second-fill errors are drawn as the scatter (if present)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    rows = []
    for k1 in sorted(float(x) for x in args.k1.split(",")):
        k2 = args.k2_ratio * k1
        sets = [f"uniaxial.levels_kPa=[{args.level}]", f"simulation.dt_fraction={args.dt_fraction}",
                f"contacts.0.k1={k1}", f"contacts.0.k2={k2}"]
        r = common.run_case(out / f"k1_{k1:g}", sets, Path(args.preset))
        r.update(k1_N_m=k1, k2_N_m=k2, dir=str(out / f"k1_{k1:g}"))
        rows.append(r)
        print(f"k1 = {k1:g} N/m: {r['status']} wall {r['wall_time_s']:.0f} s dt {r['dt_s']} sigma_u {r['sigma_u_kPa']} "
              f"{r['message']}", flush=True)
    ref = rows[-1]
    for r in rows:
        if r["status"] == "completed":
            r.update(common.compare(Path(r["dir"]), Path(ref["dir"]), args.level, r["sigma_u_kPa"],
                                    ref["sigma_u_kPa"]))
        else:
            r.update(porosity_error=float("nan"), sigma_u_error=float("nan"), unconfined_curve_error=float("nan"))
        r["wall_time_vs_reference"] = r["wall_time_s"] / ref["wall_time_s"]
    out.mkdir(parents=True, exist_ok=True)
    common.write_csv(out / "stiffness_sweep.csv", rows, KEYS)
    (out / "stiffness_sweep.json").write_text(json.dumps(rows, indent=1))
    for r in rows:
        print(f"k1 {r['k1_N_m']:6g} N/m  {r['status']:9s} wall {r['wall_time_s']:6.1f} s ({r['wall_time_vs_reference']:.2f}x)"
              f"  dt {r['dt_s']:.3g} s  strain at sigma1 {r.get('strain_at_sigma1', float('nan')):.4f}"
              f"  porosity at sigma1 {r.get('porosity_at_sigma1', float('nan')):.4f}  sigma_u {r['sigma_u_kPa'] or float('nan'):.3f} kPa"
              f"  porosity err {r['porosity_error']:.4f}  sigma_u err {r['sigma_u_error']:.3f}")
    floors = json.loads(Path(args.scatter).read_text())["floors"] if Path(args.scatter).exists() else None
    common.speed_accuracy(out / "speed_accuracy_stiffness.png", rows, "k1_N_m", "k1={:g}",
                          "Contact stiffness: wall time against error", floors=floors,
                          ref_label=f"k1 = {ref['k1_N_m']:g} N/m")
    pyplot = common.plt()
    fig, axes = pyplot.subplots(1, 3, figsize=(15, 4.2))
    for r in rows:
        d = Path(r["dir"])
        lab = f"k1 = {r['k1_N_m']:g} N/m"
        c = common.series(d, "confined")
        if c["time"].size:
            axes[0].plot(c["sigma_top_kPa"], c["porosity"], label=lab)
        e, s = common.unconfined_curve(d)
        if e.size:
            axes[1].plot(e, s, label=lab)
    ok = [r for r in rows if r["status"] == "completed"]
    axes[2].plot([r["k1_N_m"] for r in ok], [r["sigma_u_kPa"] for r in ok], "o-", label="σ_u (kPa)")
    ax2 = axes[2].twinx()
    ax2.plot([r["k1_N_m"] for r in ok], [r["strain_at_sigma1"] for r in ok], "s--", color="C1", label="strain at σ1")
    axes[0].set(xlabel="axial stress (kPa)", ylabel="porosity", title="confined compression")
    axes[1].set(xlabel="axial strain", ylabel="axial stress (kPa)", title="unconfined compression")
    axes[2].set(xscale="log", xlabel="k1 (N/m)", ylabel="σ_u (kPa)", title="strength and compressibility")
    ax2.set_ylabel("confined strain at σ1", color="C1")
    for ax in axes[:2]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "curves_stiffness.png", dpi=110)
    pyplot.close(fig)


if __name__ == "__main__":
    main()
