"""Generate the calibration study's target from known parameters (experiments/calibration/README.md).

Runs the preset (``target.toml``: k1 = 1000 N/m, f0 = -0.003 N) once per insertion seed, then
writes the "measured" files that ``pardem calibrate`` reads:

* ``target_flow.csv``: sigma1_kPa,sigma_u_kPa,std_kPa (mean and sd of σ_u over the seeds, σ1 = the
  preset's levels),
* ``target_compression.csv``: sigma_kPa,porosity (the mean confined loading curve at COMPRESSION_KPA).

    python experiments/calibration/make_target.py --out runs/calibration/target --seeds 101,102,103

Each seed's run directory is kept; a finished one (``summary.json``) is not run again.
"""
import argparse
import json
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
COMPRESSION_KPA = [1.0, 2.0, 3.0, 4.0, 6.0, 8.0]


def main(argv=None):
    from pardem.calibrate import monotone_envelope, read_loading
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default=os.path.join(HERE, "target.toml"))
    p.add_argument("--out", required=True, help="directory of the per-seed runs")
    p.add_argument("--seeds", default="101,102,103")
    p.add_argument("--ranks", type=int, default=1, help="ranks per run (levels side by side)")
    p.add_argument("--jobs", type=int, default=2, help="runs side by side")
    p.add_argument("--dest", default=HERE, help="where the target CSV files go")
    args = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    runs = {seed: os.path.join(args.out, f"seed_{seed}") for seed in seeds}
    todo = [s for s in seeds if not os.path.exists(os.path.join(runs[s], "summary.json"))]
    running = []
    while todo or running:                     # --jobs seeds side by side
        while todo and len(running) < args.jobs:
            seed = todo.pop(0)
            os.makedirs(runs[seed], exist_ok=True)
            cmd = [sys.executable, "-m", "pardem.cli", "run", args.preset, "--out", runs[seed], "--overwrite",
                   "--set", f"simulation.seed={seed}"]
            if args.ranks > 1:
                cmd = ["mpirun", "-n", str(args.ranks), "--oversubscribe"] + cmd
            log = open(os.path.join(runs[seed], "run.log"), "w")
            running.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), seed))
        p, seed = running.pop(0)
        if p.wait() != 0:
            sys.exit(f"make_target: the run of seed {seed} failed (log {runs[seed]}/run.log)")
    sigma_u, porosity = [], []
    for seed in seeds:
        run = runs[seed]
        with open(os.path.join(run, "summary.json")) as fh:
            ff = json.load(fh)["flow_function"]
        sigma_u.append([r["sigma_u_kPa"] for r in ff])
        lo = read_loading(run)
        s, eta = monotone_envelope(lo["sigma_kPa"], lo["porosity"])
        porosity.append(np.interp(COMPRESSION_KPA, s, eta))
    with open(args.preset, "rb") as fh:
        import tomllib
        levels = tomllib.load(fh)["uniaxial"]["levels_kPa"]
    su, eta = np.array(sigma_u), np.array(porosity)
    with open(os.path.join(args.dest, "target_flow.csv"), "w") as fh:
        fh.write("sigma1_kPa,sigma_u_kPa,std_kPa\n")
        for lv, m, sd in zip(levels, su.mean(axis=0), su.std(axis=0, ddof=1)):
            fh.write(f"{lv:g},{m:.5g},{sd:.3g}\n")
    with open(os.path.join(args.dest, "target_compression.csv"), "w") as fh:
        fh.write("sigma_kPa,porosity\n")
        for s, m in zip(COMPRESSION_KPA, eta.mean(axis=0)):
            fh.write(f"{s:g},{m:.5g}\n")
    print(f"sigma_u per seed (kPa): {su.round(3).tolist()}; porosity sd over seeds: "
          f"{eta.std(axis=0, ddof=1).round(4).tolist()}")


if __name__ == "__main__":
    main()
