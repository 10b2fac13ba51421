"""The large silo run with load balancing on and off (issue 10, experiments/silo/README.md "Large run").

    mpirun -n 2 pardem run experiments/silo/large.toml --out runs/silo_large_on
    mpirun -n 2 pardem run experiments/silo/large.toml --out runs/silo_large_off \
        --set decomposition.balance_every=0 [--set silo.discharge_time=T]
    python experiments/silo/large_run.py runs/silo_large_on runs/silo_large_off

The two runs follow bitwise the same trajectory (results do not depend on the decomposition), so
their wall times at the same step compare the same work. The run without balancing may be cut
short with a smaller ``silo.discharge_time``; the speed-up is then taken over the steps both ran.
Writes ``experiments/silo/results/large_run.json`` (bodies, steps, wall times, load balance of each
run, the speed-up) and ``large_run.png`` (busiest rank over the mean against simulated time; wall
time against step; the discharge curve). Units: s, kg.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def load(run_dir):
    with open(os.path.join(run_dir, "summary.json")) as fh:
        summary = json.load(fh)
    with open(os.path.join(run_dir, "series.csv")) as fh:
        rows = list(csv.DictReader(fh))
    cols = {k: np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows])
            for k in ("time", "step", "wall_s", "bodies", "bodies_max_over_mean", "discharged_mass_kg")}
    cols["stage"] = np.array([r.get("stage", "") for r in rows])
    return summary, cols


def describe(summary, cols) -> dict:
    stages = {s["name"]: s for s in summary["stages"]}
    return {"bodies": summary["bodies"], "ranks": summary["ranks"], "steps": int(cols["step"][-1]),
            "simulated_time_s": float(cols["time"][-1]), "wall_time_s": summary["wall_time_s"],
            "stage_wall_s": {k: v.get("wall_time") for k, v in stages.items()},
            "stage_steps": {k: v.get("steps") for k, v in stages.items()},
            "discharged_bodies": summary["discharged_bodies"], "discharged_mass_kg": summary["discharged_mass_kg"],
            "flow_rate_kg_s": summary["flow_rate_kg_s"], "beverloo_kg_s": summary["beverloo_kg_s"],
            "flow_stopped": summary["flow_stopped"], "arched": summary["arched"],
            "bodies_per_rank_at_open": summary["bodies_per_rank_at_open"], "load_balance": summary["load_balance"]}


def speedup(on, off) -> dict:
    """Wall time of both runs over the steps both ran, from the recorded rows (same steps in both),
    counted from the first row (step 0): the set-up before it, which includes any Numba compile
    of a fresh copy, is left out."""
    last = min(on["step"][-1], off["step"][-1])
    s_on = on["step"][on["step"] <= last]
    end_on = np.interp(last, on["step"], on["wall_s"])
    end_off = np.interp(last, off["step"], off["wall_s"])
    w_on = end_on - on["wall_s"][0]
    w_off = end_off - off["wall_s"][0]
    # the same comparison restricted to the discharge, where the bed sinks through the cut plane
    out = {"common_steps": int(last), "setup_on_s": float(on["wall_s"][0]), "setup_off_s": float(off["wall_s"][0]),
           "wall_on_s": float(w_on), "wall_off_s": float(w_off),
           "speedup": float(w_off / w_on), "rows_compared": int(len(s_on))}
    first_dis = [on["step"][on["stage"] == "discharge"], off["step"][off["stage"] == "discharge"]]
    if len(first_dis[0]) and len(first_dis[1]) and first_dis[1][-1] > first_dis[0][0]:
        a = first_dis[0][0]
        out["discharge_steps"] = int(last - a)
        out["discharge_speedup"] = float((end_off - np.interp(a, off["step"], off["wall_s"])) /
                                         (end_on - np.interp(a, on["step"], on["wall_s"])))
    return out


def plot(on, off, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for cols, label, style in ((on, "balancing on", "-"), (off, "balancing off", "--")):
        ax[0].plot(cols["time"], cols["bodies_max_over_mean"], style, label=label)
        ax[1].plot(cols["step"] / 1000, cols["wall_s"] / 60, style, label=label)
    dis = on["stage"] == "discharge"
    ax[2].plot(on["time"][dis] - on["time"][dis][0], on["discharged_mass_kg"][dis], "-")
    ax[0].set(xlabel="simulated time (s)", ylabel="owned bodies: busiest rank / mean", ylim=(0.9, None))
    ax[1].set(xlabel="step (thousands)", ylabel="wall time (min)")
    ax[2].set(xlabel="time after opening (s)", ylabel="discharged mass (kg)", title="balancing on")
    for a in ax[:2]:
        a.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("on", help="run directory with load balancing on")
    ap.add_argument("off", help="run directory with load balancing off (may be cut short)")
    ap.add_argument("--results", default=os.path.join(HERE, "results"))
    a = ap.parse_args(argv)
    (s_on, c_on), (s_off, c_off) = load(a.on), load(a.off)
    if s_on["load_balance"]["balance_every"] == 0 or s_off["load_balance"]["balance_every"] != 0:
        sys.exit("large_run: the first run must have balancing on, the second off "
                 f"(balance_every {s_on['load_balance']['balance_every']} / {s_off['load_balance']['balance_every']})")
    report = {"on": describe(s_on, c_on), "off": describe(s_off, c_off), "comparison": speedup(c_on, c_off)}
    os.makedirs(a.results, exist_ok=True)
    with open(os.path.join(a.results, "large_run.json"), "w") as fh:
        json.dump(report, fh, indent=2)
    plot(c_on, c_off, os.path.join(a.results, "large_run.png"))
    print(json.dumps(report["comparison"], indent=2))
    for k in ("on", "off"):
        r = report[k]
        lb = r["load_balance"]
        print(f"{k:>3}: {r['bodies']} bodies, {r['steps']} steps, {r['wall_time_s']:.0f} s wall, "
              f"bodies max/mean {lb['bodies_max_over_mean']:.3f}, pairs {lb['pairs_max_over_mean']:.3f}, "
              f"compute time {lb['compute_time_max_over_mean']:.3f}, {lb['balances']} balances")


if __name__ == "__main__":
    main()
