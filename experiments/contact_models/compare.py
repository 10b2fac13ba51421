"""Flow functions of the contact-law presets side by side (experiments/contact_models/README.md).

    python experiments/contact_models/compare.py runs/contact_models/eepa runs/contact_models/jkr \
        --out experiments/contact_models/results

Reads each run's flow_function.csv, writes one chart (σ_u against σ1, the porosity after
unloading and the coordination number at peak against σ1) and the rows of every run in one CSV
(the law's name is the run directory's name)."""
from __future__ import annotations

import argparse
import csv
import os


def read_flow_function(run_dir):
    with open(os.path.join(run_dir, "flow_function.csv")) as fh:
        return [{k: (v if k == "flow_class" else float(v)) for k, v in row.items()} for row in csv.DictReader(fh)]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="uniaxial run directories, one per contact law")
    p.add_argument("--out", required=True, help="directory for flow_functions.png and flow_functions.csv")
    args = p.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pardem.protocols.uniaxial_plots import draw_flow_classes
    os.makedirs(args.out, exist_ok=True)
    fig, (ax, ax_phi, ax_z) = plt.subplots(1, 3, figsize=(12, 3.8))
    table = []
    for run in args.runs:
        law = os.path.basename(os.path.normpath(run))
        rows = read_flow_function(run)
        s1 = [r["sigma1_kPa"] for r in rows]
        ax.plot(s1, [r["sigma_u_kPa"] for r in rows], "o-", label=law)
        ax_phi.plot(s1, [r["porosity_after_unloading"] for r in rows], "o-", label=law)
        ax_z.plot(s1, [r["coordination_at_peak"] for r in rows], "o-", label=law)
        table += [{"law": law, **r} for r in rows]
    ax.set_xlim(0, 1.1 * max(r["sigma1_kPa"] for r in table))
    ax.set_ylim(0, 1.2 * max(r["sigma_u_kPa"] for r in table))
    draw_flow_classes(ax)
    ax.set_xlabel("σ1 (kPa)")
    ax.set_ylabel("σ_u (kPa)")
    ax.set_title("flow function")
    ax_phi.set_xlabel("σ1 (kPa)")
    ax_phi.set_ylabel("porosity after unloading")
    ax_z.set_xlabel("σ1 (kPa)")
    ax_z.set_ylabel("coordination number at peak")
    for a in (ax, ax_phi, ax_z):
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "flow_functions.png"), dpi=120)
    with open(os.path.join(args.out, "flow_functions.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    print(f"wrote {args.out}/flow_functions.png and flow_functions.csv ({len(table)} rows)")


if __name__ == "__main__":
    main()
