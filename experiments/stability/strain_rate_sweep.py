"""Strain-rate sweep on the uniaxial tester (docs/physics.md §3 and §6.1, issue 11): where does loading stop
being quasi-static?

Reduced sample: tests/data/uniaxial_tiny.toml (250 paired spheres, 8 mm mould), one consolidation
level. Strain rate = platen speed / sample height at the platen's first contact.

* **confined** rates (``--confined-rates``): a fill (the same seed and Δt give the same fill every
  time), confined loading and unloading at speed = rate × H, then the unconfined stage at the
  preset's speed. Compared with the slowest rate: porosity–stress curve, unloading-curve
  fluctuation, σ_u.
* **unconfined** rates (``--unconfined-rates``): branched from the consolidated state of the
  reference confined case (``--level 0`` runs on a copy of its fill.json): unloading and relaxation as
  in the reference, unconfined compression at speed = rate × H_u. σ_u and the largest inertial
  number I = γ̇ d / √(P/ρ) against the rate; the quasi-static limit I = 1e-3 is marked.

    python experiments/stability/strain_rate_sweep.py --out runs/stability/rate
           [--confined-rates 0.02,0.05,0.2,1,5] [--unconfined-rates 0.05,0.2,1,2,5,10,20,60] [--dt-fraction 0.1]

Writes strain_rate_sweep.csv / .json, speed_accuracy_rate.png, rate_strength.png (σ_u and max I
against strain rate) and curves_rate.png. Finished cases are reused.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

KEYS = ["stage", "rate_1_s", "speed_mm_s", "status", "wall_time_s", "steps", "sigma_u_kPa", "strain_at_peak",
        "porosity_at_sigma1", "strain_at_sigma1", "porosity_after_unloading", "max_inertial_number_confined",
        "max_inertial_number_unconfined", "unloading_fluctuation", "unloading_rows",
        "porosity_error", "sigma_u_error", "unconfined_curve_error", "message"]


def first_contact_height(d: Path) -> float:
    """Platen height (m) at its first contact in the confined stage (saved with the level state)."""
    fill = json.loads((d / "fill.json").read_text())
    return float(fill["saved"][0]["h_first_contact"])


def unconfined_height(d: Path) -> float:
    """Sample height (m) at the platen's first contact in the unconfined stage."""
    u = common.series(d, "unconfined")
    k = np.nonzero(u["strain"] > 0)[0][0]
    return float(u["height_mm"][k] / (1.0 - u["strain"][k]) * 1e-3)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default=str(common.TINY))
    ap.add_argument("--level", type=float, default=8.0, help="consolidation stress σ1 (kPa)")
    ap.add_argument("--dt-fraction", type=float, default=0.1)
    ap.add_argument("--confined-rates", default="0.02,0.05,0.2,1,5")
    ap.add_argument("--unconfined-rates", default="0.05,0.2,1,2,5,10,20,60")
    ap.add_argument("--out", default=str(common.ROOT / "runs" / "stability" / "rate"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    preset = Path(args.preset)
    base = [f"uniaxial.levels_kPa=[{args.level}]", f"simulation.dt_fraction={args.dt_fraction}",
            "uniaxial.stage_max_time=8.0"]

    # reference: the preset's own speeds; its heights turn rates into speeds
    ref = common.run_case(out / "reference", base, preset)
    ref.update(stage="reference", dir=str(out / "reference"))
    if ref["status"] != "completed":
        raise SystemExit(f"reference case {ref['status']}: {ref['message']}")
    h_c, h_u = first_contact_height(out / "reference"), unconfined_height(out / "reference")
    print(f"sample height at first contact: confined {h_c * 1e3:.2f} mm, unconfined {h_u * 1e3:.2f} mm", flush=True)
    rows = []
    for rate in (float(x) for x in args.confined_rates.split(",") if x):
        v = rate * h_c
        # from 1/s on the unloading lasts a few thousand steps: record every 40 steps to resolve it
        sets = base + [f"uniaxial.confined_speed={v}"] + (["uniaxial.measure_interval=40"] if rate >= 1 else []) \
            + ([f"uniaxial.stage_max_time={0.4 / rate + 2:.3g}"] if 0.4 / rate + 2 > 8.0 else [])   # strain ~0.2 + margin
        r = common.run_case(out / f"confined_{rate:g}", sets, preset)
        r.update(stage="confined", rate_1_s=rate, speed_mm_s=v * 1e3, dir=str(out / f"confined_{rate:g}"))
        rows.append(r)
        print(f"confined {rate:g} 1/s ({v * 1e3:.3g} mm/s): {r['status']} wall {r['wall_time_s']:.0f} s "
              f"sigma_u {r['sigma_u_kPa']}  {r['message']}", flush=True)

    def branch(d: Path):
        fill = json.loads((out / "reference" / "fill.json").read_text())
        (d / "fill.json").write_text(json.dumps(fill))
        shutil.copy(out / "reference" / "loading_series.csv", d / "loading_series.csv")

    for rate in (float(x) for x in args.unconfined_rates.split(",") if x):
        v = rate * h_u
        # above 1/s the stage is short: record every 20 steps (measure_interval / 2) for a resolved curve
        sets = base + [f"uniaxial.unconfined_speed={v}"] + (["uniaxial.measure_interval=40"] if rate > 1 else [])
        r = common.run_case(out / f"unconfined_{rate:g}", sets, preset, args=("--level", "0"), prepare=branch)
        r.update(stage="unconfined", rate_1_s=rate, speed_mm_s=v * 1e3, dir=str(out / f"unconfined_{rate:g}"))
        rows.append(r)
        print(f"unconfined {rate:g} 1/s ({v * 1e3:.3g} mm/s): {r['status']} wall {r['wall_time_s']:.0f} s "
              f"sigma_u {r['sigma_u_kPa']}  I_max {r['max_inertial_number_unconfined']}  {r['message']}", flush=True)
    for stage in ("confined", "unconfined"):
        group = sorted([r for r in rows if r["stage"] == stage], key=lambda r: r["rate_1_s"])
        if not group:
            continue
        slow = Path(group[0]["dir"])
        for r in group:
            if r["status"] == "completed":
                r.update(common.compare(Path(r["dir"]), slow, args.level, r["sigma_u_kPa"], group[0]["sigma_u_kPa"]))
            else:
                r.update(porosity_error=float("nan"), sigma_u_error=float("nan"), unconfined_curve_error=float("nan"))
    out.mkdir(parents=True, exist_ok=True)
    common.write_csv(out / "strain_rate_sweep.csv", rows, KEYS)
    conf = [r for r in rows if r["stage"] == "confined"]
    unc = [r for r in rows if r["stage"] == "unconfined"]
    limits = {g[0]["stage"]: quasi_static_rate([r for r in g if r["status"] == "completed"]) for g in (conf, unc) if g}
    print(f"strain rate where the largest inertial number reaches 1e-3: {limits}")
    (out / "strain_rate_sweep.json").write_text(json.dumps({"reference": ref, "rows": rows, "height_confined_m": h_c,
                                                            "height_unconfined_m": h_u,
                                                            "quasi_static_rate_1_s": limits}, indent=1))
    for r in rows:
        print(f"{r['stage']:10s} {r['rate_1_s']:<5g} 1/s  {r['status']:9s} wall {r['wall_time_s']:6.1f} s  "
              f"sigma_u {r['sigma_u_kPa'] or float('nan'):.3f} kPa  I_c {r.get('max_inertial_number_confined', float('nan')):.2e}"
              f"  I_u {r['max_inertial_number_unconfined'] or float('nan'):.2e}  porosity err {r['porosity_error']:.4f}"
              f"  sigma_u err {r['sigma_u_error']:.3f}  unloading fluct {r.get('unloading_fluctuation', float('nan')):.4f} of sigma1")
    common.speed_accuracy(out / "speed_accuracy_rate.png", conf, "rate_1_s", "{:g}/s",
                          "Confined strain rate: wall time against error (vs the slowest rate)")
    if unc:
        common.speed_accuracy(out / "speed_accuracy_rate_unconfined.png", unc, "rate_1_s", "{:g}/s",
                              "Unconfined strain rate: wall time against error (vs the slowest rate)",
                              errors=(("sigma_u_error", "σ_u (relative)"),
                                      ("unconfined_curve_error", "unconfined σ–ε (rms / σ_u)")))
    plot_rate(out, conf, unc)


def quasi_static_rate(rows, limit=1e-3):
    """Strain rate (1/s) where the stage's largest inertial number crosses ``limit`` (log interpolation)."""
    key = {"unconfined": "max_inertial_number_unconfined", "confined": "max_inertial_number_confined"}
    pts = sorted((r["rate_1_s"], r[key[r["stage"]]]) for r in rows if r.get(key[r["stage"]]))
    for (r0, i0), (r1, i1) in zip(pts, pts[1:]):
        if i0 < limit <= i1:
            t = (np.log(limit) - np.log(i0)) / (np.log(i1) - np.log(i0))
            return float(np.exp(np.log(r0) + t * (np.log(r1) - np.log(r0))))
    return None


def plot_rate(out, conf, unc):
    pyplot = common.plt()
    fig, (a, b) = pyplot.subplots(1, 2, figsize=(11, 4.2))
    for group, lab, m in ((unc, "unconfined rate varied", "o-"), (conf, "confined rate varied", "s--")):
        ok = [r for r in group if r["status"] == "completed"]
        if ok:
            a.plot([r["rate_1_s"] for r in ok], [r["sigma_u_kPa"] for r in ok], m, label=lab)
    key = {"unconfined": "max_inertial_number_unconfined", "confined": "max_inertial_number_confined"}
    for group, lab, m in ((unc, "unconfined stage", "o-"), (conf, "confined stage", "s--")):
        ok = [r for r in group if r.get(key[group[0]["stage"]] if group else "")]
        if ok:
            b.plot([r["rate_1_s"] for r in ok], [r[key[r["stage"]]] for r in ok], m, label=lab)
    b.axhline(1e-3, color="r", ls=":", label="quasi-static limit I = 1e-3")
    b.axhline(1e-4, color="0.5", ls=":", label="I = 1e-4 (the study)")
    for group, c in ((unc, "C0"), (conf, "C1")):
        rq = quasi_static_rate([r for r in group if r["status"] == "completed"])
        if rq:
            for ax in (a, b):
                ax.axvline(rq, color=c, ls="-.", lw=1)
            a.annotate(f"I = 1e-3 ({group[0]['stage']}) at {rq:.2g}/s", (rq, 0.02), xycoords=("data", "axes fraction"),
                       rotation=90, fontsize=7, color=c, xytext=(-9, 0), textcoords="offset points")
    for ax in (a, b):
        ax.set_xscale("log")
        ax.set_xlabel("strain rate (1/s)")
    a.set_ylabel("unconfined strength σ_u (kPa)")
    a.set_title("σ_u against strain rate (dash-dot: quasi-static limit I = 1e-3)")
    b.set_yscale("log")
    b.set_ylabel("largest inertial number of the stage")
    a.legend(fontsize=7)
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "rate_strength.png", dpi=110)
    pyplot.close(fig)
    fig, axes = pyplot.subplots(1, 3, figsize=(15, 4.2))
    for r in conf:
        d = Path(r["dir"])
        c, un = common.series(d, "confined"), common.series(d, "unloading")
        if c["time"].size:
            axes[0].plot(c["sigma_top_kPa"], c["porosity"], label=f"{r['rate_1_s']:g}/s")
        if un["time"].size:
            axes[1].plot(un["strain"][0] - un["strain"], un["sigma_top_kPa"], label=f"{r['rate_1_s']:g}/s")
    for r in unc:
        e, s = common.unconfined_curve(Path(r["dir"]))
        if e.size:
            axes[2].plot(e, s, label=f"{r['rate_1_s']:g}/s")
    axes[0].set(xlabel="axial stress (kPa)", ylabel="porosity", title="confined loading (rate varied)")
    axes[1].set(xlabel="strain recovered since unloading began", ylabel="top-platen stress (kPa)", title="unloading (confined rate varied)")
    axes[2].set(xlabel="axial strain", ylabel="axial stress (kPa)", title="unconfined (unconfined rate varied)")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "curves_rate.png", dpi=110)
    pyplot.close(fig)


if __name__ == "__main__":
    main()
