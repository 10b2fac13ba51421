"""Memory locality of the pair loop: global ids in insertion order against a Morton order (issue 9).

Bodies are stored sorted by global id, and the pair list is built in global-id order, so the order
in which ids are handed out decides how the pair loop walks memory. A silo fill inserted 120 000
spheres at random places; until this session their ids followed the random insertion order, so the
pair loop read positions, velocities and forces at random. ``pardem.scene`` now hands ids out along a
Morton curve of the box (``pardem.insertion.morton_order``).

This script takes one saved state (a checkpoint of the large silo, ``experiments/silo/large.toml``,
or any checkpoint of spheres), builds the same spheres twice in one process, once in the saved
id order and once in Morton order, and times the force pass (``Simulation._compute_forces``: pairs,
gravity; no walls) alternately, ``--repeat`` times each, after one warm-up pass.

    python benchmarks/bench_locality.py runs/silo_large_on/checkpoints/step0000012800 [--repeat 5]

Prints the pairs, the time per force pass of each order, and their ratio (a ratio in one run: the
machine's load affects both alike). Units: s.
"""
from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from pardem.contact.models import linear_row  # noqa: E402
from pardem.engine import Simulation  # noqa: E402
from pardem.insertion import morton_order  # noqa: E402
from pardem.particles.shapes import sphere_template  # noqa: E402


def load_spheres(ck_dir):
    parts = [np.load(p) for p in sorted(glob.glob(os.path.join(ck_dir, "rank*.npz")))]
    if not parts:
        sys.exit(f"bench_locality: no rank*.npz in {ck_dir}")
    gid = np.concatenate([p["body_gid"] for p in parts])
    pos = np.concatenate([p["body_pos"] for p in parts])
    rad = np.concatenate([p["elem_radius"] for p in parts])
    if any(int(p["body_n_elem"].max(initial=1)) != 1 for p in parts):
        sys.exit("bench_locality: the checkpoint holds clumps; this script takes spheres")
    o = np.argsort(gid)
    return pos[o], rad[o]


def build(pos, radius, order):
    lo = pos.min(axis=0) - 2 * radius.max()
    hi = pos.max(axis=0) + 2 * radius.max()
    sim = Simulation(lo, hi, gravity=(0, 0, -9.81), skin=0.3 * 2 * radius.max())
    sim.add_material("glass", 2500.0)
    sim.set_contact("glass", "glass", linear_row(500.0, 500.0 * 2 / 7, 0.5, mu=0.5, mu_roll=0.01))
    sim.add_bodies(sphere_template(float(radius[0])), "glass", pos[order])
    sim.set_time_step(fraction=0.2)
    sim.setup()
    return sim


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", nargs="?", help="a checkpoint directory (rank*.npz)")
    ap.add_argument("--repeat", type=int, default=5)
    a, _ = ap.parse_known_args(argv)           # `make bench` passes its BENCH_ARGS to every script
    if a.checkpoint is None:
        print("bench_locality: give a checkpoint directory of spheres (see the docstring); skipped")
        return
    pos, radius = load_spheres(a.checkpoint)
    if not np.allclose(radius, radius[0]):
        sys.exit("bench_locality: expected monodisperse spheres")
    sims = {"saved id order": build(pos, radius, np.arange(len(pos))),
            "Morton order": build(pos, radius, morton_order(pos, pos.min(axis=0), pos.max(axis=0)))}
    times = {k: [] for k in sims}
    for sim in sims.values():
        sim._compute_forces()                      # warm-up (compiled kernels, caches)
    for _ in range(a.repeat):
        for k, sim in sims.items():
            t0 = time.perf_counter()
            sim._compute_forces()
            times[k].append(time.perf_counter() - t0)
    print(f"{len(pos)} spheres; listed pairs: " + ", ".join(f"{k} {s.verlet.n}" for k, s in sims.items()))
    for k, t in times.items():
        print(f"{k:>15}: force pass median {1e3 * np.median(t):8.2f} ms  (min {1e3 * min(t):.2f}, max {1e3 * max(t):.2f})")
    r = np.median(times["saved id order"]) / np.median(times["Morton order"])
    print(f"saved order / Morton order = {r:.2f}")


if __name__ == "__main__":
    main()
