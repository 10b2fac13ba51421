"""Plots of a uniaxial flow-function run (PNG in DIR/plots/), docs/physics.md §6.1 results."""
from __future__ import annotations

import csv
import os

import numpy as np

from pardem.energy import plot_energy_budget
from pardem.protocols.flowability import FLOW_CLASSES


def _read_csv(path):
    if not os.path.exists(path):
        return []
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        out.append({k: (v if k == "stage" else float(v)) for k, v in r.items() if v != ""})
    return out


def _col(rows, key):
    return np.array([r[key] for r in rows])


def _legend(ax):
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)


def draw_flow_classes(ax):
    """Jenike's lines ff_c = σ1/σ_u = 1, 2, 4, 10 over a flow-function chart, each class named
    between its lines (pardem.protocols.flowability.FLOW_CLASSES); keeps the axes' limits. A label
    that would sit closer than a tenth of the width to the previous one is left out."""
    x1, y1 = ax.get_xlim()[1], 1.2 * ax.get_ylim()[1]        # headroom for the labels
    lo, last_line, last_name = 0.0, -np.inf, -np.inf
    for bound, name in FLOW_CLASSES:
        if np.isfinite(bound):
            ax.plot([0, x1], [0, x1 / bound], ":", color="0.55", lw=0.8, zorder=0)
            at = (min(x1, y1 * bound), min(y1, x1 / bound))
            if at[0] - last_line > 0.1 * x1:
                ax.annotate(f"ff_c = {bound:g}", at, fontsize=6, color="0.4", ha="right", va="bottom")
                last_line = at[0]
        # the class name on the bisector of its two lines, near the right or top edge
        slope = 0.5 * (1 / bound + (1 / lo if lo else 2.0)) if np.isfinite(bound) else 0.5 / lo
        x = min(0.9 * x1, 0.9 * y1 / slope)
        if x - last_name > 0.1 * x1:
            ax.text(x, slope * x, name, fontsize=6, color="0.45", ha="center", va="center")
            last_name = x
        lo = bound
    ax.set_xlim(0, x1)
    ax.set_ylim(0, y1)


def plot_all(base, dirs, levels, measured=None):
    """Write the six standard plots for the runs in ``dirs`` into ``base/plots``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pdir = os.path.join(base, "plots")
    os.makedirs(pdir, exist_ok=True)
    loading = []
    for d in dirs:
        loading += [r for r in _read_csv(os.path.join(d, "loading_series.csv")) if r["stage"].startswith("confined")]
    series = {}
    for d in dirs:
        for name in sorted(os.listdir(d)):
            p = os.path.join(d, name, "series.csv")
            if name.startswith("level_") and os.path.exists(p):
                series[int(name.split("_")[1])] = _read_csv(p)

    # the energy audit's budget of the confined loading and of the first level's unconfined stage
    if loading:
        plot_energy_budget(loading, loading[0]["stage"], os.path.join(pdir, "energy_budget_confined.png"),
                           "Energy budget of the confined loading")
    for k, rows in sorted(series.items())[:1]:
        plot_energy_budget(rows, "unconfined", os.path.join(pdir, "energy_budget_unconfined.png"),
                           f"Energy budget of the unconfined compression, level {k}")

    fig, ax = plt.subplots(figsize=(6, 4.2))
    if loading:
        ax.plot(_col(loading, "strain"), _col(loading, "sigma_top_kPa"), "k-", lw=1.2, label="loading")
    for k, rows in sorted(series.items()):
        un = [r for r in rows if r["stage"] == "unloading"]
        if un:
            ax.plot(_col(un, "strain"), _col(un, "sigma_top_kPa"), "--", lw=1, label=f"unloading, level {k}")
    ax.set_xlabel("axial strain ε_a (-)")
    ax.set_ylabel("axial stress σ_a (kPa)")
    ax.set_title("Confined compression")
    _legend(ax)
    fig.tight_layout()
    fig.savefig(os.path.join(pdir, "confined_stress_strain.png"), dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    if loading:
        ax.plot(_col(loading, "sigma_top_kPa"), _col(loading, "porosity"), "b-")
    ax.set_xlabel("axial stress σ_a (kPa)")
    ax.set_ylabel("porosity η (-)")
    ax.set_title("Porosity during confined loading")
    fig.tight_layout()
    fig.savefig(os.path.join(pdir, "porosity_stress.png"), dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    fig2, ax2 = plt.subplots(figsize=(6, 4.2))
    for k, rows in sorted(series.items()):
        uc = [r for r in rows if r["stage"] == "unconfined" and r["strain"] > 0]
        if uc:
            sig1 = next((lv["sigma1_kPa"] for lv in levels if lv["level"] == k), float("nan"))
            ax.plot(_col(uc, "strain"), _col(uc, "sigma_top_kPa"), "-", label=f"σ1 = {sig1:.0f} kPa")
            ax2.plot(_col(uc, "strain"), _col(uc, "Z"), "-", label=f"σ1 = {sig1:.0f} kPa")
    ax.set_xlabel("axial strain ε_a (-)")
    ax.set_ylabel("axial stress σ_a (kPa)")
    ax.set_title("Unconfined compression")
    _legend(ax)
    fig.tight_layout()
    fig.savefig(os.path.join(pdir, "unconfined_stress_strain.png"), dpi=110)
    ax2.set_xlabel("axial strain ε_a (-)")
    ax2.set_ylabel("coordination number Z (-)")
    ax2.set_title("Coordination number during unconfined loading")
    _legend(ax2)
    fig2.tight_layout()
    fig2.savefig(os.path.join(pdir, "unconfined_coordination.png"), dpi=110)
    plt.close(fig)
    plt.close(fig2)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    if levels:
        ax.plot([lv["sigma1_kPa"] for lv in levels], [lv["sigma_u_kPa"] for lv in levels], "o-", label="pardem")
    if measured is not None:         # pardem.protocols.uniaxial.read_measured
        ax.errorbar(measured["sigma1_kPa"], measured["sigma_u_kPa"], yerr=measured.get("std_kPa"), fmt="s",
                    color="0.3", capsize=3, label=measured["label"])
    ax.set_xlabel("consolidation stress σ1 (kPa)")
    ax.set_ylabel("unconfined strength σ_u (kPa)")
    ax.set_title("Flow function")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    draw_flow_classes(ax)
    _legend(ax)
    fig.tight_layout()
    fig.savefig(os.path.join(pdir, "flow_function.png"), dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    pts = [(lv["Z_times_solid_fraction"], lv["normalised_strength"]) for lv in levels
           if np.isfinite(lv.get("normalised_strength", np.nan))]
    if pts:
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o")
    ax.set_xlabel("Z (1 − η_c) (-)")
    ax.set_ylabel("σ_u d² / f_at (-)")
    ax.set_title("Normalised strength")
    fig.tight_layout()
    fig.savefig(os.path.join(pdir, "normalised_strength.png"), dpi=110)
    plt.close(fig)
