"""Coarse-graining verification study (docs/physics.md §6.2, issue 7): sizes x scaling rules against the reference.

For one material case (cohesionless, constant adhesion, load-dependent adhesion) this runs the
periodic-cuboid uniaxial protocol of experiments/scaling/reference.toml at the reference radius
and at larger radii with each scaling rule, then compares with the reference:

* relative error of the unconfined strength σ_u,
* RMS difference of the confined σ–ε curve (on the reference's strain grid, kPa),

and writes, under ``<out>/<case>/``:

* ``study.csv`` (and ``study.json``): one row per size and rule: particle count, time step (s),
  wall time (s), σ_u (kPa), its relative error, the confined-curve RMS (kPa), porosity after
  unloading, coordination number and unconfined strain at the σ_u peak (a peak at
  ``uniaxial.unconfined_max_strain`` means the stage ended before σ_u was reached), and the
  relative difference of the unconfined stress from the reference's at 2, 5 and 10 % strain
  (empty where a run's stage ended before);
* ``cost_by_size.csv``: wall time (s, mean and range over the rules) and particle count per size;
* ``seeds.csv``: per size and base rule (``p2`` and its repeats ``p2_seed63``, ...; ``reference`` and
  ``reference_seed64``, ...), over all its insertion seeds: count, mean and sample standard deviation of
  σ_u (kPa), and the relative error of the mean against the reference mean with its standard error
  (from both standard errors of the means); with ``--old-csv`` a second row per group also takes the
  σ_u of an older ``study.csv`` for the seeds this study did not rerun (column ``source``);
* ``speed_accuracy.png``: wall time (x) against |σ_u error| (y), one point per size and rule;
* ``cost_vs_size.png``: wall time and particle count against particle radius;
* ``comparison.png``: confined σ–ε, porosity–σ, coordination number–σ and unconfined σ–ε of
  every run on top of the reference.

    python experiments/scaling/run_study.py --case constant_adhesion [--sizes 2,2.5,3,3.75]
           [--rules unscaled,stiffness_only,p1,p2,p3] [--extra-runs 3:p2,5:p2,3.75:p2:63] [--reduced] [--ref-seeds 63,64]
           [--set KEY=VALUE ...] [--reuse] [--old-csv OLD/study.csv] [--out runs/scaling]
           [--slurm-list FILE | --from-array BASE/ID]

``--reduced`` uses a 50 x 50 mm box (the full box's short side, so that every size up to 5 mm
keeps five particle diameters across it) with 1333 reference spheres: a sample about 36 mm high
(9 reference diameters; the full box's is about 300 mm); it runs in minutes. The full
50 x 150 mm box is the benchmark: ``--slurm-list FILE`` writes one Slurm array task per size x rule
for ``pardem submit scaling``, ``--from-array BASE/ARRAY_ID`` compares the finished tasks. ``--ref-seeds`` repeats the reference with other insertion seeds: the spread
of their σ_u is the statistical noise floor any rule's error has to be read against.
Each run writes ``study_row.json`` in its own folder; ``--reuse`` takes a run from there instead
of running it again when its overrides are the same (a study can be extended size by size).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
PRESET = ROOT / "experiments" / "scaling" / "reference.toml"
REFERENCE_MM = 2.0
UNCONFINED_STRAINS_PCT = (2, 5, 10)     # unconfined strains (%) at which the σ–ε curves are also compared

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
REDUCED = ["uniaxial.box_size=[0.05, 0.05]", "uniaxial.count=1333", "uniaxial.mould_height=0.3",
           "uniaxial.settle_max_time=0.4"]


def overrides(case, radius_mm, rule, reduced, extra=(), seed=None):
    """The ``--set`` list of one run (case, size, rule, reduced box, extra sets, seed)."""
    sets = list(CASES[case]) + [f"scaling.radius={radius_mm * 1e-3}"] + (REDUCED if reduced else [])
    if not rule.startswith("reference"):
        sets += RULES[rule.split("_seed")[0]]
    sets += list(extra)
    if seed is not None:
        sets.append(f"simulation.seed={seed}")
    return sets


def run_one(case, radius_mm, rule, sets, out, reuse=False):
    """Run (or, with ``reuse``, reload) one protocol run; returns its study row."""
    row_file = os.path.join(out, "study_row.json")
    if reuse and os.path.exists(row_file):
        with open(row_file) as fh:
            row = json.load(fh)
        if row.get("overrides") == sets:
            print(f"reusing {out}")
            if "strain_at_peak" not in row:          # rows written before the column existed
                with open(os.path.join(out, "summary.json")) as fh:
                    row["strain_at_peak"] = (json.load(fh)["flow_function"] or [{}])[0].get("strain_at_peak",
                                                                                           float("nan"))
            return row
    from pardem import config
    from pardem.protocols.uniaxial import run_uniaxial
    raw = config.load_raw(str(PRESET), sets)
    row = study_row(case, radius_mm, rule, run_uniaxial(raw, out, overwrite=True), out, sets)
    with open(row_file, "w") as fh:
        json.dump(row, fh, indent=1)
    return row


def study_row(case, radius_mm, rule, summary, out, sets):
    """One study row from a uniaxial run's summary (``summary.json``)."""
    ff = summary["flow_function"]
    lv = ff[0] if ff else {}
    row = {"case": case, "radius_mm": radius_mm, "rule": rule, "bodies": summary["bodies"],
           "dt_s": summary.get("dt_s", float("nan")), "wall_time_s": summary["wall_time_s"],
           "sigma1_kPa": lv.get("sigma1_kPa", float("nan")), "sigma_u_kPa": lv.get("sigma_u_kPa", float("nan")),
           "porosity_after_unloading": lv.get("porosity_after_unloading", float("nan")),
           "coordination_at_peak": lv.get("coordination_at_peak", float("nan")),
           "strain_at_peak": lv.get("strain_at_peak", float("nan")),
           "out": out, "overrides": sets}
    return row


def slurm_line(sets):
    """One task line of ``pardem submit scaling --list`` (overrides as words, no spaces inside values)."""
    return " ".join(x.replace(" ", "") for x in sets)


def from_array(case, radius_mm, rule, sets, run_dir):
    """A study row from a finished Slurm array task's folder (``pardem submit scaling``)."""
    path = os.path.join(run_dir, "summary.json")
    if not os.path.exists(path):
        raise SystemExit(f"--from-array: {path} missing (task for R = {radius_mm:g} mm, {rule} not finished)")
    with open(path) as fh:
        return study_row(case, radius_mm, rule, json.load(fh), run_dir, sets)


def _series(path, prefix):
    if not os.path.exists(path):
        return {k: np.zeros(0) for k in ("strain", "sigma", "porosity", "Z")}
    rows = [r for r in csv.DictReader(open(path)) if r["stage"].startswith(prefix)]
    return {"strain": np.array([float(r["strain"]) for r in rows]),
            "sigma": np.array([float(r["sigma_top_kPa"]) for r in rows]),
            "porosity": np.array([float(r["porosity"]) for r in rows]),
            "Z": np.array([float(r["Z"]) for r in rows])}


def confined_series(out):
    """Confined-stage series (strain > 0) of one run: strain, σ_top (kPa), porosity, Z."""
    s = _series(os.path.join(out, "loading_series.csv"), "confined")
    keep = s["strain"] > 0
    return {k: v[keep] for k, v in s.items()}


def unconfined_series(out):
    """Unconfined-stage series of one run (strain from the stage start, σ_top in kPa)."""
    return _series(os.path.join(out, "level_0", "series.csv"), "unconfined")


def confined_curve(out):
    s = confined_series(out)
    return s["strain"], s["sigma"]


def compare(results):
    """Adds ``sigma_u_error`` (relative) and ``confined_rms_kPa`` to every row, against the reference."""
    ref = next(r for r in results if r["rule"] == "reference")
    e_ref, s_ref = confined_curve(ref["out"])
    u_ref = unconfined_series(ref["out"])
    for r in results:
        u = unconfined_series(r["out"])
        for pct in UNCONFINED_STRAINS_PCT:        # the whole unconfined curve, not only its maximum
            e = pct / 100
            ok = u["strain"].size and u["strain"].max() >= e and u_ref["strain"].max() >= e
            r[f"unconfined_{pct}pct_error"] = float(np.interp(e, u["strain"], u["sigma"])
                                                    / np.interp(e, u_ref["strain"], u_ref["sigma"]) - 1) \
                if ok else float("nan")
        # a cohesionless reference has no unconfined strength (its sample collapses): no relative error
        r["sigma_u_error"] = (r["sigma_u_kPa"] - ref["sigma_u_kPa"]) / ref["sigma_u_kPa"] \
            if ref["sigma_u_kPa"] > 0 else float("nan")
        e, s = confined_curve(r["out"])
        grid = e_ref[(e_ref >= e.min()) & (e_ref <= e.max())] if e.size else e_ref[:0]
        r["confined_rms_kPa"] = float(np.sqrt(np.mean((np.interp(grid, e, s) - np.interp(grid, e_ref, s_ref)) ** 2))) \
            if grid.size else float("nan")
    return results


def cost_by_size(results):
    """Wall time (mean, min, max over the rules, s) and particle count per size (preset seed only)."""
    by_size = {}
    for r in results:
        if "_seed" in r["rule"]:                 # repeats with other seeds measure scatter, not cost
            continue
        by_size.setdefault(r["radius_mm"], []).append(r)
    return [{"radius_mm": s, "bodies": by_size[s][0]["bodies"], "runs": len(by_size[s]),
             "wall_time_mean_s": float(np.mean([r["wall_time_s"] for r in by_size[s]])),
             "wall_time_min_s": float(min(r["wall_time_s"] for r in by_size[s])),
             "wall_time_max_s": float(max(r["wall_time_s"] for r in by_size[s]))} for s in sorted(by_size)]


def preset_seed():
    """The insertion seed of the preset (``simulation.seed`` of reference.toml): the seed of runs without ``_seed``."""
    try:
        import tomllib
    except ImportError:                          # Python < 3.11
        import tomli as tomllib
    with open(PRESET, "rb") as fh:
        return int(tomllib.load(fh)["simulation"]["seed"])


def seed_of(rule, default):
    """The insertion seed named by a rule (``p2_seed63`` -> 63; ``p2`` -> the preset seed)."""
    return int(rule.split("_seed")[1]) if "_seed" in rule else default


def read_old_csv(path):
    """Runs (radius, rule, σ_u) of an older ``study.csv``, marked with their source."""
    with open(path) as fh:
        return [{"radius_mm": float(r["radius_mm"]), "rule": r["rule"], "sigma_u_kPa": float(r["sigma_u_kPa"]),
                 "source": f"old:{path}"} for r in csv.DictReader(fh)]


def _stats(values):
    v = np.asarray(values, dtype=float)
    n = v.size
    sd = float(np.std(v, ddof=1)) if n > 1 else float("nan")
    return n, float(np.mean(v)), sd, sd / np.sqrt(n) if n > 1 else float("nan")


def seed_aggregate(results, old=(), seed=None):
    """σ_u over the insertion seeds of each (size, base rule): rows of ``seeds.csv``.

    ``results`` are this study's rows (source "new"); ``old`` rows (``read_old_csv``) count only for
    a (size, rule) this study did not run, only in groups this study has runs of, and only in the rows
    with source "new+old". The error of a mean m against the reference mean m_ref is m/m_ref - 1,
    its standard error (m/m_ref) * sqrt((se/m)² + (se_ref/m_ref)²) from the standard errors of both
    means (nan where either group has a single run: no sample standard deviation)."""
    seed = preset_seed() if seed is None else seed
    new = [dict(r, source="new") for r in results]
    have = {(r["radius_mm"], r["rule"]) for r in new}
    pools = {"new": new}
    if old:
        groups_new = {(r["radius_mm"], r["rule"].split("_seed")[0]) for r in new}
        pools["new+old"] = new + [r for r in old if (r["radius_mm"], r["rule"]) not in have
                                  and (r["radius_mm"], r["rule"].split("_seed")[0]) in groups_new]
    rows = []
    for source, runs in pools.items():
        groups = {}
        for r in runs:
            groups.setdefault((r["radius_mm"], r["rule"].split("_seed")[0]), []).append(r)
        ref = groups.get((REFERENCE_MM, "reference"))
        n_ref, m_ref, _, se_ref = _stats([r["sigma_u_kPa"] for r in ref]) if ref else (0, float("nan"), 0, 0)
        for (size, rule), grp in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] != "reference", kv[0][1])):
            grp = sorted(grp, key=lambda r: seed_of(r["rule"], seed))
            n, m, sd, se = _stats([r["sigma_u_kPa"] for r in grp])
            is_ref = (size, rule) == (REFERENCE_MM, "reference")
            err = m / m_ref - 1 if m_ref > 0 and not is_ref else float("nan")
            # a single run (or a single reference run) has no standard error: none for the error either
            err_se = (m / m_ref) * float(np.sqrt((se / m) ** 2 + (se_ref / m_ref) ** 2)) \
                if m_ref > 0 and m > 0 and not is_ref else float("nan")
            rows.append({"radius_mm": size, "rule": rule, "source": source, "n": n,
                         "seeds": " ".join(str(seed_of(r["rule"], seed)) + ("*" if r["source"] != "new" else "")
                                           for r in grp),
                         "sigma_u_mean_kPa": m, "sigma_u_sd_kPa": sd, "sigma_u_sem_kPa": se,
                         "error_of_mean": err, "error_of_mean_se": err_se, "reference_n": n_ref})
    return rows


def write_seeds(rows, base):
    """``seeds.csv`` (seeds with * come from the older CSV) and a printout."""
    with open(os.path.join(base, "seeds.csv"), "w") as fh:
        fh.write("radius_mm,rule,source,n,seeds,sigma_u_mean_kPa,sigma_u_sd_kPa,sigma_u_sem_kPa,"
                 "error_of_mean,error_of_mean_se,reference_n\n")
        for r in rows:
            fh.write(f"{r['radius_mm']},{r['rule']},{r['source']},{r['n']},{r['seeds']},{r['sigma_u_mean_kPa']:.4g},"
                     f"{r['sigma_u_sd_kPa']:.4g},{r['sigma_u_sem_kPa']:.4g},{r['error_of_mean']:.4f},"
                     f"{r['error_of_mean_se']:.4f},{r['reference_n']}\n")
    print("sigma_u over seeds (error of the mean against the reference mean, +- one standard error):")
    for r in rows:
        print(f"R = {r['radius_mm']:4.2f} mm {r['rule']:14s} {r['source']:7s} n = {r['n']:2d} "
              f"mean {r['sigma_u_mean_kPa']:7.3f} sd {r['sigma_u_sd_kPa']:6.3f} kPa  "
              f"error {100 * r['error_of_mean']:+6.1f} +- {100 * r['error_of_mean_se']:4.1f} %  seeds {r['seeds']}")


def charts(results, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colour = {name: f"C{i}" for i, name in enumerate(RULES)}
    for rule in sorted({r["rule"] for r in results} - {"reference"}):
        pts = sorted((r["wall_time_s"], abs(r["sigma_u_error"]), r["radius_mm"]) for r in results if r["rule"] == rule)
        style = "k^" if rule.startswith("reference") else ("x" if "_seed" in rule else "o-")
        kw = {} if rule.startswith("reference") else {"color": colour[rule.split("_seed")[0]]}
        ax.plot([p[0] for p in pts], [p[1] for p in pts], style, **kw,
                label=f"2 mm reference, {rule[10:]}" if rule.startswith("reference") else rule)
        for p in pts:
            ax.annotate(f"{p[2]:g} mm", (p[0], p[1]), fontsize=7)
    ref = next(r for r in results if r["rule"] == "reference")
    ax.axvline(ref["wall_time_s"], color="k", lw=0.8, ls=":", label="reference wall time")
    ax.axhline(0.10, color="grey", lw=0.8, ls="--", label="10 %")
    ax.set_xscale("log")
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("|relative error of σ_u| vs reference")
    ax.set_title("Coarse graining: speed against accuracy")
    ax.legend(fontsize=7, loc="best", framealpha=0.6)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "speed_accuracy.png"), dpi=110)
    plt.close(fig)

    cost = cost_by_size(results)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    sizes = [c["radius_mm"] for c in cost]
    mean = np.array([c["wall_time_mean_s"] for c in cost])
    err = [mean - [c["wall_time_min_s"] for c in cost], [c["wall_time_max_s"] for c in cost] - mean]
    ax.errorbar(sizes, mean, yerr=err, fmt="o-", capsize=3, label="wall time (s), mean and range over rules")
    ax.set_xlabel("particle radius (mm)")
    ax.set_ylabel("wall time (s)")
    ax2 = ax.twinx()
    ax2.plot(sizes, [c["bodies"] for c in cost], "s--", color="C1", label="particles")
    ax2.set_ylabel("particles")
    fig.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "cost_vs_size.png"), dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for r in results:
        c, u = confined_series(r["out"]), unconfined_series(r["out"])
        kw = {"color": "k", "lw": 2.0} if r["rule"] == "reference" else {"lw": 0.9}
        label = "reference 2 mm" if r["rule"] == "reference" else f"{r['radius_mm']:g} mm {r['rule']}"
        axes[0, 0].plot(c["strain"], c["sigma"], label=label, **kw)
        axes[0, 1].plot(c["sigma"], c["porosity"], **kw)
        axes[1, 0].plot(c["sigma"], c["Z"], **kw)
        axes[1, 1].plot(u["strain"], u["sigma"], **kw)
    for a, (x, y) in zip(axes.flat, [("strain", "σ (kPa)"), ("σ (kPa)", "porosity"),
                                     ("σ (kPa)", "coordination number Z"), ("unconfined strain", "σ (kPa)")]):
        a.set_xlabel(x)
        a.set_ylabel(y)
    axes[0, 0].set_title("confined σ–ε")
    axes[0, 1].set_title("porosity–σ (confined)")
    axes[1, 0].set_title("coordination number–σ (confined)")
    axes[1, 1].set_title("unconfined σ–ε")
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "comparison.png"), dpi=100)
    plt.close(fig)


def write_tables(results, base):
    with open(os.path.join(base, "study.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    with open(os.path.join(base, "study.csv"), "w") as fh:
        fh.write("radius_mm,rule,bodies,dt_s,wall_time_s,sigma1_kPa,sigma_u_kPa,sigma_u_error,confined_rms_kPa,"
                 "porosity_after_unloading,coordination_at_peak,strain_at_peak,"
                 + ",".join(f"unconfined_{p}pct_error" for p in UNCONFINED_STRAINS_PCT) + "\n")
        for r in results:
            fh.write(f"{r['radius_mm']},{r['rule']},{r['bodies']},{r['dt_s']:.4g},{r['wall_time_s']:.1f},"
                     f"{r['sigma1_kPa']:.4g},{r['sigma_u_kPa']:.4g},{r['sigma_u_error']:.4f},"
                     f"{r['confined_rms_kPa']:.4g},{r['porosity_after_unloading']:.4f},"
                     f"{r['coordination_at_peak']:.3f},{r['strain_at_peak']:.4f},"
                     + ",".join(f"{r[f'unconfined_{p}pct_error']:.4f}" for p in UNCONFINED_STRAINS_PCT) + "\n")
            print(f"R = {r['radius_mm']:4.2f} mm {r['rule']:16s} N = {r['bodies']:6d} wall {r['wall_time_s']:7.1f} s "
                  f"sigma_u {r['sigma_u_kPa']:8.3f} kPa  error {r['sigma_u_error']:+.3f}  "
                  f"confined RMS {r['confined_rms_kPa']:.3g} kPa")
    with open(os.path.join(base, "cost_by_size.csv"), "w") as fh:
        fh.write("radius_mm,bodies,runs,wall_time_mean_s,wall_time_min_s,wall_time_max_s\n")
        for c in cost_by_size(results):
            fh.write(f"{c['radius_mm']},{c['bodies']},{c['runs']},{c['wall_time_mean_s']:.1f},"
                     f"{c['wall_time_min_s']:.1f},{c['wall_time_max_s']:.1f}\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=sorted(CASES), default="constant_adhesion")
    ap.add_argument("--sizes", default="2,2.5,3,3.75", help="radii in mm; 2 (the reference) always runs")
    ap.add_argument("--rules", default="unscaled,stiffness_only,p1,p2,p3")
    ap.add_argument("--reduced", action="store_true")
    ap.add_argument("--ref-seeds", default="", help="extra insertion seeds for repeats of the reference")
    ap.add_argument("--extra-runs", default="", metavar="R:RULE,...",
                    help="single size:rule[:seed] runs besides the sizes x rules grid, e.g. 3:p2,5:p2,3.75:p2:63")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="extra override for every run")
    ap.add_argument("--reuse", action="store_true", help="take runs with the same overrides from their study_row.json")
    ap.add_argument("--slurm-list", metavar="FILE", help="write one task line per run (for `pardem submit scaling "
                    "experiments/scaling/reference.toml --list FILE`) and stop")
    ap.add_argument("--from-array", metavar="BASE/ARRAY_ID", help="compare the finished tasks BASE/ARRAY_ID_<k> of "
                    "such an array (same options as for --slurm-list) instead of running")
    ap.add_argument("--old-csv", action="append", default=[], metavar="CSV",
                    help="an older study.csv whose σ_u also enter seeds.csv (rows marked new+old) for the size x rule "
                    "runs this study did not rerun")
    ap.add_argument("--out", default=str(ROOT / "runs" / "scaling"))
    args = ap.parse_args(argv)
    sizes = [float(x) for x in args.sizes.split(",")]
    rules = [r for r in args.rules.split(",") if r]
    extra = [x.split(":") for x in args.extra_runs.split(",") if x]
    bad = [e[1] if len(e) > 1 else "" for e in extra if len(e) not in (2, 3) or e[1] not in RULES]
    bad += [r for r in rules if r not in RULES]
    if bad:
        ap.error(f"--rules: unknown rule {bad[0]!r} (one of {', '.join(RULES)})")
    base = os.path.join(args.out, args.case)
    jobs = [(REFERENCE_MM, "reference", None)]
    jobs += [(REFERENCE_MM, f"reference_seed{int(s)}", int(s)) for s in args.ref_seeds.split(",") if s]
    jobs += [(size, rule, None) for size in sizes if size != REFERENCE_MM for rule in rules]
    for e in extra:
        seed = int(e[2]) if len(e) == 3 else None
        job = (float(e[0]), e[1] + (f"_seed{seed}" if seed is not None else ""), seed)
        if job not in jobs:
            jobs.append(job)
    all_sets = [overrides(args.case, size, rule, args.reduced, args.set, seed) for size, rule, seed in jobs]
    if args.slurm_list:
        with open(args.slurm_list, "w") as fh:
            fh.write(f"# run_study.py --case {args.case} jobs: " + ", ".join(f"{j[0]:g} mm {j[1]}" for j in jobs) + "\n")
            fh.writelines(slurm_line(sets) + "\n" for sets in all_sets)
        print(f"wrote {len(jobs)} tasks to {args.slurm_list}; submit with: pardem submit scaling {PRESET} "
              f"--list {args.slurm_list}")
        return
    results = []
    for k, ((size, rule, seed), sets) in enumerate(zip(jobs, all_sets)):
        if args.from_array:
            results.append(from_array(args.case, size, rule, sets, f"{args.from_array}_{k}"))
        else:
            results.append(run_one(args.case, size, rule, sets, os.path.join(base, f"R{size:g}_{rule}"), args.reuse))
    compare(results)
    os.makedirs(base, exist_ok=True)
    write_tables(results, base)
    write_seeds(seed_aggregate(results, [r for p in args.old_csv for r in read_old_csv(p)]), base)
    charts(results, base)


if __name__ == "__main__":
    main()
