"""Strong scaling of the decomposition on this machine (issue 4): ~200 000 spheres, 1 vs 2 ranks.

The settled, periodic 19 700-sphere bed of ``bench_throughput.py`` (cached in
benchmarks/.cache/) is tiled ``--tiles X,Y`` times across its periodic axes (default 5 x 2:
196 985 spheres in a 160 x 64 box): a tiling of a periodic packing is itself a settled periodic
packing, so nothing has to be re-settled. Same scene as the LAMMPS comparison otherwise (linear
spring-dashpot with tangential history, floor, top plane moving down at 0.5, skin 0.1, Δt 1e-4).
Global ids follow a Morton curve.

Runs alternate 1 rank and ``mpirun -n 2`` (``--repeat`` times), each after a 10-step warm-up,
and report wall time per step, the speed-up, the parallel efficiency and, per rank, the share of
the step spent inside MPI calls (communicating and waiting: ghost refresh, the rebuild decision
and overlap max-reduction, wall-force gather, migration and ghost rebuilds;
``MPIDomain.comm_time_s``).

    python benchmarks/bench_strong_scaling.py [--steps 300] [--repeat 2] [--tiles 5,2]
                                              [--interleaved [--chunk 50] [--time-balance]] [--rebuild-cost]

``--interleaved``: one ``mpirun -n 2`` holds both the one-rank and the two-rank run and advances
them in alternating chunks (:func:`worker_interleaved`), which is steadier on a machine whose speed
drifts.

``--time-balance`` (with ``--interleaved``): a third configuration in the same rotation, the 2-rank
run with ``balance_by = "time"`` (the work split in shares of each rank's measured speed, compute
time per unit of work; cuts re-placed at rebuilds), beside the default work balancing.

``--rebuild-cost``: the wall time and page faults of neighbour rebuilds on 1 and 2 ranks under three
malloc settings (:data:`REBUILD_SETTINGS`: pardem's, pardem/allocator.py; the 128 KiB threshold it
used before; glibc's defaults): after the warm-up, ``--repeat`` forced rebuilds, each after 20 plain
steps (:func:`worker_rebuild`).

Timings need two idle cores: on a shared machine the 2-rank run waits for descheduled ranks, which
shows as communication time.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
import bench_throughput as bt  # noqa: E402
from lammps_compare import MPI_ENV, alternate_chunks  # noqa: E402
from pardem.insertion import morton_order  # noqa: E402


def tiled_bed(tx, ty):
    """The cached FULL bed tiled tx x ty times in x and y (positions, diameters, velocities)."""
    bed = bt.prepare_bed(bt.FULL["n"], bt.FULL["box"], log=lambda s: print(s, file=sys.stderr))
    box = float(bed["box"])
    parts = {k: [] for k in ("pos", "diam", "vel", "omega")}
    for i in range(tx):
        for j in range(ty):
            p = bed["pos"].copy()
            p[:, 0] = np.mod(p[:, 0], box) + i * box
            p[:, 1] = np.mod(p[:, 1], box) + j * box
            parts["pos"].append(p)
            for k in ("diam", "vel", "omega"):
                parts[k].append(bed[k])
    out = {k: np.concatenate(v) for k, v in parts.items()}
    lo = np.array([0.0, 0.0, -1.0])
    hi = np.array([tx * box, ty * box, float(np.max(out["pos"][:, 2])) + 2.0])
    o = morton_order(out["pos"], lo, hi)
    out = {k: v[o] for k, v in out.items()}
    return out, tx * box, ty * box



def tiled_scene(tiles: str):
    """A builder ``domain -> Simulation`` of the tiled bed (``tiles`` "X,Y"): the linear model, floor
    and top plane of the LAMMPS-comparison scene."""
    tx, ty = (int(t) for t in tiles.split(","))
    bed, bx, by = tiled_bed(tx, ty)
    z_top = float(np.max(bed["pos"][:, 2] + 0.5 * bed["diam"]))

    def build(domain):
        return bt.build_sim(bed["pos"], bed["diam"], bed["vel"], bed["omega"], bx, bt.linear_model(), bt.SKIN,
                            z_top, domain=domain, box_y=by)
    return build

def worker(a):
    comm, size, rank, domain = None, 1, 0, None
    if a.mpi:
        from mpi4py import MPI
        from pardem.decomposition.domain import MPIDomain
        comm = MPI.COMM_WORLD
        size, rank = comm.Get_size(), comm.Get_rank()
        domain = MPIDomain(comm)
    sim = tiled_scene(a.tiles)(domain)
    sim.step(10)                                   # setup, first builds, kernels from the cache
    c0 = sim.domain.comm_time_s
    r0 = sim.rebuilds
    if comm is not None:
        comm.Barrier()
    t0 = time.perf_counter()
    sim.step(a.steps)
    if comm is not None:
        comm.Barrier()
    wall = time.perf_counter() - t0
    mine = dict(n=sim.n_bodies, comm_s=sim.domain.comm_time_s - c0, ghosts=int(sim.body_gid.shape[0] - sim.n_bodies),
                pairs=int(sim.verlet.n))
    allp = comm.gather(mine, root=0) if comm is not None else [mine]
    if rank == 0:
        print("RESULT " + json.dumps(dict(ranks=size, steps=a.steps, wall_s=wall, rebuilds=sim.rebuilds - r0,
                                          per_rank=allp, n=sum(p["n"] for p in allp),
                                          top_force=float(sim.wall_force[1, 2]))), flush=True)


def worker_interleaved(a):
    """Under ``mpirun -n 2``: rank 0 holds the whole scene on one rank (serial domain) and both ranks
    hold it decomposed; the two advance in alternating chunks of ``a.chunk`` steps (``a.steps``
    each; the order within a pair of chunks alternates). While rank 0 runs its one-rank chunk,
    rank 1 sleeps in a polled non-blocking barrier (its core idle, as in a one-rank run). The
    machine's speed drifts over seconds here; both configurations see the same drift, so their
    ratio is steadier than that of separate runs. Rank 0 prints one JSON line."""
    from mpi4py import MPI
    from pardem.decomposition.domain import MPIDomain
    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    if comm.Get_size() != 2:
        raise SystemExit("--interleaved runs under mpirun -n 2")
    scene = tiled_scene(a.tiles)
    par = scene(MPIDomain(comm))
    timed = scene(MPIDomain(comm, balance_by="time")) if a.time_balance else None
    one = scene(None) if rank == 0 else None
    del scene
    for sim in (par, timed, one):
        if sim is not None:
            sim.step(10)

    def idle_barrier():
        req = comm.Ibarrier()
        while not req.Test():
            time.sleep(0.0005)

    def one_rank(n):
        if one is not None:
            one.step(n)
        idle_barrier()

    def two_ranks(n):
        par.step(n)
        comm.Barrier()

    def two_ranks_time_balanced(n):
        timed.step(n)
        comm.Barrier()

    runners = {1: one_rank, 2: two_ranks}
    if timed is not None:
        runners["2t"] = two_ranks_time_balanced
    c0 = par.domain.comm_time_s
    c0t = timed.domain.comm_time_s if timed is not None else 0.0
    times = alternate_chunks(runners, a.steps, a.chunk, idle_barrier)
    mine = dict(n=par.n_bodies, comm_s=par.domain.comm_time_s - c0, ghosts=int(par.body_gid.shape[0] - par.n_bodies),
                pairs=int(par.verlet.n))
    if timed is not None:
        mine["time_balanced"] = dict(n=timed.n_bodies, comm_s=timed.domain.comm_time_s - c0t,
                                     balances=timed.domain.balances,
                                     cost_factors=[round(float(f), 3) for f in timed.domain.cost_factors])
    allp = comm.gather(mine, root=0)
    if rank == 0:
        same = bool(one.wall_force[1, 2] == par.wall_force[1, 2]) and \
            (timed is None or bool(one.wall_force[1, 2] == timed.wall_force[1, 2]))
        ratios = [t1 / t2 for t1, t2 in zip(times[1], times[2])]
        out = dict(steps=a.steps, chunk=a.chunk, wall_s={str(k): sum(v) for k, v in times.items()},
                   speedup=sum(times[1]) / sum(times[2]), chunk_speedups=ratios,
                   rebuilds={"1": one.rebuilds, "2": par.rebuilds}, per_rank=allp,
                   n=sum(p["n"] for p in allp), top_force_identical=same,
                   chunk_s={str(k): v for k, v in times.items()})
        if timed is not None:
            out["speedup_time_balanced"] = sum(times[1]) / sum(times["2t"])
        print("RESULT " + json.dumps(out), flush=True)


def worker_rebuild(a):
    """``--repeat`` forced neighbour rebuilds (each after 20 plain steps), timed between barriers;
    rank 0 prints the median, the per-rebuild times and each rank's minor page faults."""
    import resource
    comm, rank, domain = None, 0, None
    if a.mpi:
        from mpi4py import MPI
        from pardem.decomposition.domain import MPIDomain
        comm = MPI.COMM_WORLD
        rank = comm.Get_rank()
        domain = MPIDomain(comm)
    sim = tiled_scene(a.tiles)(domain)
    sim.step(10)
    times, faults = [], []
    for _ in range(a.repeat):
        sim.step(20)
        if comm is not None:
            comm.Barrier()
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        t0 = time.perf_counter()
        sim._needs_rebuild = True
        sim._update_ghosts_or_rebuild()
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
        if comm is not None:
            comm.Barrier()
        times.append(time.perf_counter() - t0)
    allf = comm.gather(faults, root=0) if comm is not None else [faults]
    if rank == 0:
        from pardem.allocator import keep_freed_memory
        print("RESULT " + json.dumps(dict(ranks=1 if comm is None else comm.Get_size(), times_s=times,
                                          median_s=float(np.median(times)), mean_s=float(np.mean(times)),
                                          faults_per_rank=allf,
                                          malloc_tuning=keep_freed_memory())), flush=True)


REBUILD_SETTINGS = {                 # malloc settings compared by --rebuild-cost: name -> environment
    "pardem": {},                                          # pardem/allocator.py
    "threshold 128 KiB": {"MALLOC_MMAP_THRESHOLD_": "131072"},   # pardem until 2026-12-18
    "glibc defaults": {"PARDEM_MALLOC_TUNING": "0"},
}


def main_rebuild(a):
    """``--rebuild-cost``: rebuild time on 1 and 2 ranks under each of :data:`REBUILD_SETTINGS`."""
    out = []
    for name, env in REBUILD_SETTINGS.items():
        for ranks in (1, 2):
            r = run(ranks, a, extra=["--rebuild-cost"], env=env)
            r["setting"] = name
            out.append(r)
            fl = [int(np.median(f)) for f in r["faults_per_rank"]]
            print(f"{ranks} rank(s), {name}: rebuild mean {r['mean_s'] * 1e3:.0f} ms, median "
                  f"{r['median_s'] * 1e3:.0f} ms ({', '.join(f'{t * 1e3:.0f}' for t in r['times_s'])}); "
                  f"minor page faults per rebuild (median, per rank) {fl}", flush=True)
    for name in REBUILD_SETTINGS:
        one, two = [r["mean_s"] for r in out if r["setting"] == name]
        print(f"{name}: rebuild speed-up 1 -> 2 ranks (means) {one / two:.2f}")
    path = os.path.join(os.path.dirname(a.json), "rebuild_cost.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(dict(runs=out, load_average=os.getloadavg()), f, indent=1)
    print(f"wrote {os.path.relpath(path)}")


def run(ranks, a, extra=(), env=None):
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--steps", str(a.steps), "--tiles", a.tiles,
           "--repeat", str(a.repeat), *extra]
    extra_env = dict(env or {})
    env = dict(os.environ, **MPI_ENV, NUMBA_NUM_THREADS="1", **extra_env)
    env["PYTHONPATH"] = os.path.dirname(HERE) + os.pathsep + env.get("PYTHONPATH", "")
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), "--oversubscribe", "-x", "NUMBA_NUM_THREADS", "-x", "PYTHONPATH"] + \
            [x for k in extra_env for x in ("-x", k)] + cmd + ["--mpi"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    if out.returncode != 0 or not lines:
        raise SystemExit(f"run on {ranks} rank(s) failed:\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}")
    return json.loads(lines[-1][7:])


def main_interleaved(a):
    """``--interleaved``: ``--repeat`` invocations of :func:`worker_interleaved`."""
    env = dict(os.environ, **MPI_ENV, NUMBA_NUM_THREADS="1")
    env["PYTHONPATH"] = os.path.dirname(HERE) + os.pathsep + env.get("PYTHONPATH", "")
    runs = []
    for k in range(a.repeat):
        cmd = ["mpirun", "-n", "2", "-x", "NUMBA_NUM_THREADS", "-x", "PYTHONPATH", sys.executable,
               os.path.abspath(__file__), "--worker", "--interleaved", "--steps", str(a.steps), "--chunk",
               str(a.chunk), "--tiles", a.tiles] + (["--time-balance"] if a.time_balance else [])
        out = subprocess.run(cmd, capture_output=True, text=True, env=env)
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
        if out.returncode != 0 or not lines:
            raise SystemExit(f"interleaved run failed:\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}")
        r = json.loads(lines[-1][7:])
        runs.append(r)
        cs = r["chunk_speedups"]
        share = ", ".join(f"rank {i}: {p['n']} bodies, {p['ghosts']} ghosts, {p['pairs']} listed pairs, "
                          f"comm {100 * p['comm_s'] / r['wall_s']['2']:.1f} %" for i, p in enumerate(r["per_rank"]))
        print(f"run {k + 1} (interleaved, {len(cs)} chunk pairs of {r['chunk']} steps): 1 rank "
              f"{r['wall_s']['1'] / r['steps'] * 1e3:.1f} ms/step, 2 ranks {r['wall_s']['2'] / r['steps'] * 1e3:.1f} "
              f"ms/step, speed-up {r['speedup']:.3f} (chunk pairs: median {float(np.median(cs)):.2f}, "
              f"{min(cs):.2f}-{max(cs):.2f}); rebuilds {r['rebuilds']['1']}/{r['rebuilds']['2']}; "
              f"same top-wall force on 1 and 2 ranks: {r['top_force_identical']}; {share}", flush=True)
        if "speedup_time_balanced" in r:
            tb = [p["time_balanced"] for p in r["per_rank"]]
            print(f"    time-balanced 2-rank run (balance_by = \"time\"): {r['wall_s']['2t'] / r['steps'] * 1e3:.1f} "
                  f"ms/step, speed-up {r['speedup_time_balanced']:.3f}; bodies {[p['n'] for p in tb]}, "
                  f"cost factors {tb[0]['cost_factors']}, balances {tb[0]['balances']}", flush=True)
    sp = [r["speedup"] for r in runs]
    print(f"speed-up 1 -> 2 ranks (interleaved runs): {', '.join(f'{x:.3f}' for x in sp)}; "
          f"median {float(np.median(sp)):.3f}, efficiency {50 * float(np.median(sp)):.0f} %")
    if a.time_balance:
        st = [r["speedup_time_balanced"] for r in runs]
        print(f"speed-up with balance_by = \"time\": {', '.join(f'{x:.3f}' for x in st)}; median {float(np.median(st)):.3f}")
    path = a.json.replace(".json", "_interleaved.json") if a.json.endswith("strong_scaling.json") else a.json
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(dict(runs=runs, speedups=sp, load_average=os.getloadavg()), f, indent=1)
    print(f"wrote {os.path.relpath(path)}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--tiles", default="5,2")
    p.add_argument("--json", default=os.path.join(HERE, "results", "strong_scaling.json"))
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--mpi", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--interleaved", action="store_true",
                   help="one mpirun -n 2 holding both the one-rank and the two-rank run, alternating chunks")
    p.add_argument("--chunk", type=int, default=50, help="steps per chunk with --interleaved (default 50)")
    p.add_argument("--time-balance", action="store_true",
                   help="with --interleaved: also a 2-rank run with balance_by = \"time\" in the same rotation")
    p.add_argument("--rebuild-cost", action="store_true",
                   help="time forced neighbour rebuilds on 1 and 2 ranks under three malloc settings")
    a = p.parse_args(argv)
    if a.worker:
        if a.rebuild_cost:
            return worker_rebuild(a)
        return worker_interleaved(a) if a.interleaved else worker(a)
    if a.interleaved:
        return main_interleaved(a)
    if a.rebuild_cost:
        return main_rebuild(a)
    runs = []
    for k in range(a.repeat):
        for ranks in (1, 2):
            r = run(ranks, a)
            runs.append(r)
            share = ", ".join(f"rank {i}: {p['n']} bodies, {p['ghosts']} ghosts, {p['pairs']} listed pairs, "
                              f"comm {100 * p['comm_s'] / r['wall_s']:.1f} %"
                              for i, p in enumerate(r["per_rank"]))
            print(f"run {k + 1}, {ranks} rank(s): {r['n']} spheres, {r['wall_s'] / r['steps'] * 1e3:.1f} ms/step, "
                  f"{r['n'] * r['steps'] / r['wall_s'] / 1e6:.2f} M p-steps/s, rebuilds {r['rebuilds']}; {share}",
                  flush=True)
    speedups = [runs[2 * k]["wall_s"] / runs[2 * k + 1]["wall_s"] for k in range(a.repeat)]
    print(f"speed-up 1 -> 2 ranks (adjacent pairs): {', '.join(f'{s:.2f}' for s in speedups)}; "
          f"median {float(np.median(speedups)):.2f}, efficiency {50 * float(np.median(speedups)):.0f} %")
    os.makedirs(os.path.dirname(a.json), exist_ok=True)
    with open(a.json, "w") as f:
        json.dump(dict(runs=runs, speedups=speedups, load_average=os.getloadavg()), f, indent=1)
    print(f"wrote {os.path.relpath(a.json)}")


if __name__ == "__main__":
    sys.exit(main())
