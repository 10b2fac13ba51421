"""Time-step sweep on the uniaxial tester (docs/physics.md §3, issue 11): where does Δt stop being safe?

Runs a reduced uniaxial sample (tests/data/uniaxial_tiny.toml: 250 paired spheres, 8 mm mould, one
consolidation level) at Δt = f·T_c for each fraction f, each with a fresh fill, then goes on past the
listed fractions until the engine's instability check stops a run. Compares the confined
porosity–stress curve and the unconfined σ–ε curve with the reference fraction (0.1 T_c), and
another fill of the reference (seed changed) gives the sample-to-sample scatter the comparison
can resolve. Writes timestep_sweep.csv / .json, speed_accuracy_dt.png (wall time against error)
and curves_dt.png (porosity–stress, unconfined σ–ε).

    python experiments/stability/timestep_sweep.py --out runs/stability/dt
           [--fractions 0.03,0.1,0.2,0.3,0.5,0.7] [--beyond 0.9,1.1,1.4,2.0] [--level 8]

Finished cases (DIR/dt_F/case.json) are reused; delete a case folder to rerun it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

KEYS = ["fraction", "seed", "status", "wall_time_s", "steps", "dt_s", "fill_porosity", "porosity_at_sigma1",
        "strain_at_sigma1", "sigma_u_kPa", "strain_at_peak", "porosity_error", "sigma_u_error",
        "unconfined_curve_error", "max_inertial_number_confined", "audit_max_ratio", "unstable_stage", "message"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default=str(common.TINY))
    ap.add_argument("--fractions", default="0.03,0.1,0.2,0.3,0.5,0.7")
    ap.add_argument("--beyond", default="0.9,1.1,1.4,2.0", help="tried in order until one is unstable")
    ap.add_argument("--reference", type=float, default=0.1)
    ap.add_argument("--level", type=float, default=8.0, help="consolidation stress σ1 (kPa)")
    ap.add_argument("--replicate-seed", type=int, default=2025, help="seed of the second reference fill")
    ap.add_argument("--out", default=str(common.ROOT / "runs" / "stability" / "dt"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    base = [f"uniaxial.levels_kPa=[{args.level}]"]

    def case(f, seed=None):
        name = f"dt_{f:g}" + (f"_seed{seed}" if seed is not None else "")
        sets = base + [f"simulation.dt_fraction={f}"] + ([f"simulation.seed={seed}"] if seed is not None else [])
        r = common.run_case(out / name, sets, Path(args.preset))
        r.update(fraction=f, seed=seed, dir=str(out / name))
        print(f"dt = {f:<5g} T_c{'' if seed is None else f' (seed {seed})'}: {r['status']:9s} "
              f"wall {r['wall_time_s']:6.1f} s  sigma_u {r['sigma_u_kPa'] or float('nan'):.3f} kPa  "
              f"audit max {r.get('audit_max_ratio', float('nan')):.3g}"
              + (f"  [{r['message']}]" if r["message"] else ""), flush=True)
        return r

    fractions = [float(x) for x in args.fractions.split(",")]
    if args.reference not in fractions:
        fractions.append(args.reference)
    rows = [case(f) for f in sorted(fractions)]
    if all(r["status"] not in ("unstable", "audit") for r in rows):
        for f in (float(x) for x in args.beyond.split(",") if x):
            rows.append(case(f))
            if rows[-1]["status"] in ("unstable", "audit"):
                break
    ref = next(r for r in rows if r["fraction"] == args.reference)
    rep = case(args.reference, args.replicate_seed)
    for r in rows + [rep]:
        r.update(common.compare(Path(r["dir"]), Path(ref["dir"]), args.level,
                                  r["sigma_u_kPa"], ref["sigma_u_kPa"]) if r["status"] == "completed"
                 else {"porosity_error": float("nan"), "sigma_u_error": float("nan"),
                       "unconfined_curve_error": float("nan")})
    floors = {k: rep[k] for k in ("porosity_error", "sigma_u_error", "unconfined_curve_error")}
    out.mkdir(parents=True, exist_ok=True)
    common.write_csv(out / "timestep_sweep.csv", rows + [rep], KEYS)
    (out / "timestep_sweep.json").write_text(json.dumps({"rows": rows, "replicate": rep, "floors": floors,
                                                          "reference": args.reference}, indent=1))
    for r in rows + [rep]:
        print(f"{r['fraction']:<5g} {'' if r['seed'] is None else 'replicate':9s} {r['status']:9s} "
              f"wall {r['wall_time_s']:6.1f} s  porosity err {r['porosity_error']:.4f}  "
              f"sigma_u err {r['sigma_u_error']:.3f}  curve err {r['unconfined_curve_error']:.3f}")
    common.speed_accuracy(out / "speed_accuracy_dt.png", rows, "fraction", "{:g} T_c",
                          f"Time step: wall time against error ({rows[0]['bodies']} paired spheres, σ1 = {args.level:g} kPa)",
                          floors=floors, ref_label=f"{args.reference:g} T_c")
    plot_curves(out / "curves_dt.png", rows + [rep], args.reference)


def plot_curves(path, rows, reference):
    pyplot = common.plt()
    fig, (a, b) = pyplot.subplots(1, 2, figsize=(11, 4.2))
    for r in rows:
        d = Path(r["dir"])
        lab = f"{r['fraction']:g} T_c" + (" (other fill)" if r["seed"] is not None else "") + \
            ("" if r["status"] == "completed" else f" ({r['status']})")
        style = dict(lw=2.2, color="k") if (r["fraction"] == reference and r["seed"] is None) else dict(lw=1)
        if r["seed"] is not None:
            style = dict(lw=1, color="0.5", ls="--")
        c = common.series(d, "confined")
        if c["time"].size:
            a.plot(c["sigma_top_kPa"], c["porosity"], label=lab, **style)
        e, s = common.unconfined_curve(d)
        if e.size:
            b.plot(e, s, label=lab, **style)
    a.set_xlabel("axial stress on the top platen (kPa)")
    a.set_ylabel("porosity")
    a.set_title("confined compression")
    a.set_xlim(left=0)
    b.set_xlabel("axial strain")
    b.set_ylabel("axial stress (kPa)")
    b.set_title("unconfined compression")
    a.legend(fontsize=7)
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot.close(fig)


if __name__ == "__main__":
    main()
