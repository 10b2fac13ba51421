#!/usr/bin/env python
"""Overhead of output (HDF5 snapshots, checkpoints) in a representative ``pardem run``.

Not a test. Usage::

    PYTHONPATH=. python benchmarks/bench_output_overhead.py [--bodies 8000] [--steps 4000] [--repeat 2]
        [--snapshot-interval 1000] [--checkpoint-interval 2000] [--dir DIR] [--json OUT.json]
    mpirun -n 2 .venv/bin/python benchmarks/bench_output_overhead.py ...     # the same on 2 ranks

Scene: tests/data/compaction_small.toml widened in x and y to ``--bodies``
paired spheres (EEPA with adhesion and friction, so every checkpoint carries
contact history; periodic x/y, floor, platen moving down), rained in at step
0 and run ``--steps`` steps through :func:`pardem.scene.run_scene` -- the code
path of ``pardem run`` with its snapshot and checkpoint triggers.

The configuration default is no output (``output.snapshot_interval = 0``,
``checkpoint_interval = 0``), so "the default interval" here is the one
this script names: a snapshot every ``--snapshot-interval`` steps (plus the
initial one) and a checkpoint every ``--checkpoint-interval`` steps. Three
variants of the same run -- ``none``, ``snapshots``, ``snapshots+checkpoints``
-- are run in this one process, alternated ``--repeat`` times after an
untimed warm-up (Numba compile, h5py import); the minimum wall and process
CPU time of each variant is kept. Reported: the ratios to ``none`` (the
overhead in % of run time; on a loaded machine the run-to-run noise is of
the same size), and, robust against that noise, the time spent inside the
output calls of each run (snapshot writer, run series, checkpoints) over the
rest of the same run; the cost of one snapshot and one checkpoint (median
time inside the calls / number written); and from those the snapshot
interval at which output costs 5 % (cost / (0.05 x time per step)). Files go to ``--dir``
(default: a temporary directory, i.e. usually the page cache of /tmp;
checkpoints fsync their parts, snapshots do not).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
import tomllib

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

SCENE = os.path.join(ROOT, "tests", "data", "compaction_small.toml")
BASE_BODIES = 700          # the scene file's count, in a 12 mm x 12 mm box


def scene_config(bodies: int, snapshot_interval: int, checkpoint_interval: int) -> dict:
    """The compaction scene widened to ``bodies`` at the file's packing; output as given."""
    from pardem import config
    with open(SCENE, "rb") as fh:
        raw = tomllib.load(fh)
    width = 0.012 * math.sqrt(bodies / BASE_BODIES)
    raw["domain"]["hi"][0] = raw["domain"]["hi"][1] = width
    ins = raw["insert"][0]
    ins["count"] = bodies
    ins["region"]["hi"][0] = ins["region"]["hi"][1] = width
    raw["run"]["log_interval"] = 10**9
    raw["output"] = {"snapshot_interval": snapshot_interval, "checkpoint_interval": checkpoint_interval}
    return config.validate(raw)


@contextlib.contextmanager
def output_clock():
    """Time spent inside the output calls of run_scene (snapshot writer, series, checkpoints), wall and CPU."""
    from pardem.io import checkpoint, snapshot
    spent = {"wall_s": 0.0, "cpu_s": 0.0}
    targets = [(snapshot.SnapshotWriter, "__init__"), (snapshot.SnapshotWriter, "write_snapshot"),
               (snapshot.SnapshotWriter, "append_series"), (snapshot, "sim_series"), (checkpoint, "write_checkpoint")]
    saved = [(obj, name, getattr(obj, name)) for obj, name in targets]
    depth = [0]

    def wrap(func):
        def timed(*args, **kwargs):
            depth[0] += 1
            w, c = time.perf_counter(), time.process_time()
            try:
                return func(*args, **kwargs)
            finally:
                depth[0] -= 1
                if depth[0] == 0:          # nested output calls count once
                    spent["wall_s"] += time.perf_counter() - w
                    spent["cpu_s"] += time.process_time() - c
        return timed

    for obj, name, func in saved:
        setattr(obj, name, wrap(func))
    try:
        yield spent
    finally:
        for obj, name, func in saved:
            setattr(obj, name, func)


def one_run(cfg, out_dir, steps, comm):
    from pardem.scene import run_scene
    if comm.rank == 0 and os.path.exists(out_dir):
        shutil.rmtree(out_dir)
    comm.barrier()
    c0, w0 = time.process_time(), time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), output_clock() as spent:
        summary = run_scene(cfg, out_dir, steps=steps, comm=comm, overwrite=True)
    comm.barrier()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    cpu = comm.allreduce_max(cpu)
    spent = {k: comm.allreduce_max(v) for k, v in spent.items()}
    size = 0
    if comm.rank == 0:
        for dirpath, _, files in os.walk(out_dir):
            size += sum(os.path.getsize(os.path.join(dirpath, f)) for f in files)
    return {"wall_s": wall, "cpu_s": cpu, "output_wall_s": spent["wall_s"], "output_cpu_s": spent["cpu_s"],
            "output_percent": {k: 100 * spent[k] / max(t - spent[k], 1e-12)
                               for k, t in (("wall_s", wall), ("cpu_s", cpu))},
            "steps": summary["steps"], "bodies": summary["bodies"], "contacts": summary["contacts"],
            "bytes_on_disk": size}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bodies", type=int, default=8000)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--snapshot-interval", type=int, default=1000)
    ap.add_argument("--checkpoint-interval", type=int, default=2000)
    ap.add_argument("--dir", help="where the runs write (default: a temporary directory)")
    ap.add_argument("--json", help="write the results here as JSON")
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from pardem.comm import get_comm
    comm = get_comm()
    base = comm.bcast(args.dir or tempfile.mkdtemp(prefix="pardem_overhead_") if comm.rank == 0 else None)
    si, ci = args.snapshot_interval, args.checkpoint_interval
    variants = {"none": (0, 0), "snapshots": (si, 0), "snapshots+checkpoints": (si, ci)}
    cfgs = {name: scene_config(args.bodies, *iv) for name, iv in variants.items()}
    one_run(scene_config(args.bodies, 5, 10), os.path.join(base, "warmup"), 20, comm)     # compile, imports
    runs = {name: [] for name in variants}
    for rep in range(args.repeat):
        for name in variants:
            r = one_run(cfgs[name], os.path.join(base, name.replace("+", "_")), args.steps, comm)
            runs[name].append(r)
            if comm.rank == 0:
                print(f"  repeat {rep}: {name:22s} wall {r['wall_s']:7.2f} s  cpu {r['cpu_s']:7.2f} s  in output "
                      f"{r['output_wall_s']:6.2f} s wall {r['output_cpu_s']:6.2f} s cpu", flush=True)
    if comm.rank != 0:
        return
    best = {name: {"wall_s": min(r["wall_s"] for r in rs), "cpu_s": min(r["cpu_s"] for r in rs),
                   "output_percent": {k: min(r["output_percent"][k] for r in rs) for k in ("wall_s", "cpu_s")},
                   "bytes_on_disk": rs[-1]["bytes_on_disk"]} for name, rs in runs.items()}
    n_snap = args.steps // si + 1 if si else 0                 # the initial snapshot and one per interval
    n_ck = (args.steps - 1) // ci if ci else 0                 # none at the last step (the run ends there)
    t_step = best["none"]["wall_s"] / args.steps

    def median(xs):
        xs = sorted(xs)
        return 0.5 * (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2])
    # per event: the time inside the output calls (robust against the load of a shared machine)
    snap_cost = {k: median([r["output_" + k] for r in runs["snapshots"]]) / n_snap for k in ("wall_s", "cpu_s")}
    ck_cost = {k: (median([r["output_" + k] for r in runs["snapshots+checkpoints"]])
                   - median([r["output_" + k] for r in runs["snapshots"]])) / max(n_ck, 1) for k in ("wall_s", "cpu_s")}
    r0 = runs["none"][0]
    out = {"scene": f"compaction_small.toml widened: {r0['bodies']} paired bodies, {r0['contacts']} contacts at the end",
           "steps": args.steps, "ranks": comm.size, "snapshot_interval": si, "checkpoint_interval": ci,
           "snapshots_written": n_snap, "checkpoints_written": n_ck, "dir": base, "runs": runs, "best": best,
           "overhead_percent": {name: {k: 100 * (best[name][k] / best["none"][k] - 1) for k in ("wall_s", "cpu_s")}
                                for name in variants if name != "none"},
           "seconds_per_step": t_step, "seconds_per_snapshot": snap_cost, "seconds_per_checkpoint": ck_cost,
           "snapshot_interval_for_5_percent": math.ceil(max(snap_cost["wall_s"], 0) / (0.05 * t_step)),
           "load_average": os.getloadavg()}
    print(f"{out['scene']}, {args.steps} steps, {comm.size} rank(s), output in {base}")
    print("ratio to 'none' (min over repeats) and time inside output calls / the rest of the same run (min):")
    print(f"{'variant':24s} {'wall s':>8s} {'cpu s':>8s} {'wall %':>8s} {'cpu %':>8s} {'in-run wall %':>14s} "
          f"{'in-run cpu %':>13s} {'MB on disk':>11s}")
    for name in variants:
        b = best[name]
        o = out["overhead_percent"].get(name, {"wall_s": 0.0, "cpu_s": 0.0})
        print(f"{name:24s} {b['wall_s']:8.2f} {b['cpu_s']:8.2f} {o['wall_s']:+8.2f} {o['cpu_s']:+8.2f} "
              f"{b['output_percent']['wall_s']:14.2f} {b['output_percent']['cpu_s']:13.2f} "
              f"{b['bytes_on_disk'] / 1e6:11.1f}")
    print(f"per step {1e3 * t_step:.2f} ms; per snapshot {snap_cost['wall_s']:.3f} s wall ({snap_cost['cpu_s']:.3f} s cpu), "
          f"{n_snap} written; per checkpoint {ck_cost['wall_s']:.3f} s wall ({ck_cost['cpu_s']:.3f} s cpu), {n_ck} written")
    print(f"snapshot interval for a 5 % wall-time overhead: {out['snapshot_interval_for_5_percent']} steps; "
          f"load average {out['load_average'][0]:.1f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    if not args.dir:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
