#!/usr/bin/env python
"""pardem against LAMMPS on the same granular scene (issue 9), on 1 and 2 ranks.

Not a test. Usage (from the repository root)::

    python benchmarks/lammps_compare.py [--steps 2000] [--repeat 3] [--ranks 1,2] [--eepa]
                                        [--order morton|lammps] [--no-lammps]

Needs the ``lmp`` command (Debian/Ubuntu: ``apt-get install -y lammps``, which
brings ``lmp`` built against Open MPI with the GRANULAR package); the script
installs nothing. It copies the project's decks benchmarks/lammps/in.settle and
in.compress (``--decks``, a folder) into benchmarks/.cache/lammps/, runs in.settle once
there (2 ranks) to make ``data.bed`` (cached), then alternates, ``--repeat``
times per rank count:

* LAMMPS ``mpirun -np R lmp -in in.compress`` (loop time from its log, the
  neighbour-list builds, the "Per MPI rank memory allocation" and the peak RSS
  of the lmp processes);
* pardem on literally the same scene: the spheres of ``data.bed`` (positions,
  diameters, density, velocities and angular velocities; the box 26.02 x 26.02
  periodic in x and y), a floor plane at z = 0, a top plane starting at the
  highest sphere surface and moving down at 0.5, gravity -1, linear
  spring-dashpot kn = 2e5 with LAMMPS's mass_velocity damping gamma_n = 50,
  kt = 2/7 kn, gamma_t = 25, mu = 0.5, skin 0.1, dt 1e-4, 2 000 steps
  (the scene builder of bench_throughput.py). One rank runs the serial domain
  in a subprocess; R > 1 runs ``mpirun -np R`` of this script with ``MPIDomain``.
  Each pardem run warms the Numba kernels on a 200-sphere scene first, then
  builds the full scene, does ``step(10)`` untimed and times ``step(steps)``
  between barriers.

Global ids are labels: ``--order morton`` (default) numbers the spheres along
a Morton curve of their positions (LAMMPS also sorts its atoms spatially),
``--order lammps`` keeps the LAMMPS atom ids. The physics is the same either way.

Printed: throughput (M particle-steps/s, wall time) of both codes, the ratio
pardem/LAMMPS (median of the per-pair ratios of adjacent runs), rebuild
counts, and peak memory per particle. ``--eepa`` also runs pardem with the
EEPA model of bench_throughput.py (alternating with linear) and prints the
EEPA/linear cost, twice: from the separate runs, and from one process that holds
both scenes and advances them in alternating chunks of ``--chunk`` steps (the
machine's speed drifts over seconds here; in one process both models see the
same drift, so the ratio is steadier). Results go to
benchmarks/results/lammps_compare.json.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import bench_throughput as bt  # noqa: E402
from pardem.insertion import morton_order  # noqa: E402

CACHE = os.path.join(HERE, ".cache", "lammps")
RESULTS = os.path.join(HERE, "results")
DECKS = os.path.join(HERE, "lammps")          # in.settle, in.compress
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}


def log(s):
    print(s, flush=True)


# ------------------------------------------------------------------ LAMMPS data file
def read_data_bed(path):
    """Spheres of a LAMMPS ``atom_style sphere`` data file, in atom-id order.

    Returns a dict: pos (N,3), diam (N,), density (N,), vel (N,3), omega (N,3),
    lo (3,), hi (3,)."""
    with open(path) as f:
        lines = f.read().splitlines()
    lo = np.zeros(3)
    hi = np.zeros(3)
    n = None
    sections = {}
    k = 0
    while k < len(lines):
        s = lines[k].split("#")[0].strip()
        if s.endswith("atoms") and n is None:
            n = int(s.split()[0])
        for ax, tag in enumerate(("xlo xhi", "ylo yhi", "zlo zhi")):
            if s.endswith(tag):
                a, b = s.split()[:2]
                lo[ax], hi[ax] = float(a), float(b)
        if s in ("Atoms", "Velocities"):
            k += 2
            rows = [lines[k + q].split() for q in range(n)]
            sections[s] = np.array([[float(x) for x in r[:7]] for r in rows])
            k += n
            continue
        k += 1
    atoms = sections["Atoms"]
    order = np.argsort(atoms[:, 0].astype(np.int64), kind="stable")
    atoms = atoms[order]
    out = dict(ids=atoms[:, 0].astype(np.int64), diam=atoms[:, 2].copy(), density=atoms[:, 3].copy(),
               pos=atoms[:, 4:7].copy(), lo=lo, hi=hi)
    if "Velocities" in sections:
        v = sections["Velocities"]
        v = v[np.argsort(v[:, 0].astype(np.int64), kind="stable")]
        out["vel"] = v[:, 1:4].copy()
        out["omega"] = v[:, 4:7].copy()
    else:
        out["vel"] = np.zeros((n, 3))
        out["omega"] = np.zeros((n, 3))
    return out


# ------------------------------------------------------------------ pardem side
def pardem_scene(data, model="linear", order="morton", domain=None):
    d = data
    if not np.allclose(d["density"], d["density"][0]):
        raise SystemExit("pardem scene: expected one density")
    if abs((d["hi"][0] - d["lo"][0]) - (d["hi"][1] - d["lo"][1])) > 1e-12 or np.any(d["lo"][:2] != 0.0):
        raise SystemExit("pardem scene: expected a square box starting at 0")
    box = float(d["hi"][0] - d["lo"][0])
    pos, diam, vel, omega = d["pos"], d["diam"], d["vel"], d["omega"]
    if order == "morton":
        o = morton_order(pos, d["lo"], d["hi"])
        pos, diam, vel, omega = pos[o], diam[o], vel[o], omega[o]
    z_top = float(np.max(pos[:, 2] + 0.5 * diam))
    if model == "linear":
        row = bt.linear_model()
    else:
        m = float(d["density"][0]) * np.pi / 6 * diam**3
        f0 = -1e-5 * bt.KN * 0.5 * float(diam.mean())
        row, _ = bt.eepa_model(f0, 0.5 * float(m.mean()))
    return bt.build_sim(pos, diam, vel, omega, box, row, bt.SKIN, z_top, domain=domain,
                        density=float(d["density"][0]))


def vm(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    return -1


def worker(a):
    """One pardem run (under mpirun when size > 1); rank 0 prints one JSON line."""
    comm = None
    size, rank = 1, 0
    if a.mpi:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
        size, rank = comm.Get_size(), comm.Get_rank()
    data = read_data_bed(a.data)
    # warm the kernels (Numba cache load) on a small serial scene, then take the memory baseline
    small = {k: (v[:200] if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == data["pos"].shape[0] else v)
             for k, v in data.items()}
    s = pardem_scene(small, a.model, a.order)
    s.step(20)
    del s
    rss0 = vm("VmRSS")
    domain = None
    if comm is not None:
        from pardem.decomposition.domain import MPIDomain
        domain = MPIDomain(comm)
    sim = pardem_scene(data, a.model, a.order, domain)
    sim.step(10)
    r0 = sim.rebuilds
    if comm is not None:
        comm.Barrier()
    c0 = time.process_time()
    t0 = time.perf_counter()
    sim.step(a.steps)
    if comm is not None:
        comm.Barrier()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    n_local = sim.n_bodies
    hwm = vm("VmHWM")
    per = dict(cpu=cpu, n=n_local, hwm=hwm, rss0=rss0)
    allp = comm.gather(per, root=0) if comm is not None else [per]
    contacts = sim.contacts
    n_total = sum(p["n"] for p in allp) if rank == 0 else 0
    if rank == 0:
        out = dict(n=n_total, ranks=size, steps=a.steps, wall_s=wall, cpu_s=sum(p["cpu"] for p in allp),
                   mps=n_total * a.steps / wall / 1e6, rebuilds=sim.rebuilds - r0, contacts=contacts,
                   top_wall_force=float(sim.wall_force[1, 2]),
                   peak_rss_bytes=[p["hwm"] for p in allp],
                   mem_per_particle=float(np.mean([(p["hwm"] - p["rss0"]) / p["n"] for p in allp])),
                   model=a.model, order=a.order)
        print("RESULT " + json.dumps(out), flush=True)


def alternate_chunks(runners, steps, chunk, sync=lambda: None):
    """Advance every runner ``steps`` steps in alternating chunks of ``chunk`` (the order within a
    round reverses every other round); ``runners``: name -> callable(n) that advances n steps and
    ends synchronised; ``sync`` is called before each timed chunk. Returns name -> list of chunk
    wall times (s). Interleaved runs see the same drifts of the machine's speed, so their ratio is
    steadier than that of separate runs."""
    names = list(runners)
    times = {m: [] for m in names}
    done = k = 0
    while done < steps:
        n = min(chunk, steps - done)
        for m in (names if k % 2 == 0 else names[::-1]):
            sync()
            t0 = time.perf_counter()
            runners[m](n)
            times[m].append(time.perf_counter() - t0)
        done += n
        k += 1
    return times


def worker_interleaved(a):
    """Linear and EEPA scenes in one process (under mpirun when size > 1), advanced in alternating
    chunks of ``a.chunk`` steps (``a.steps`` each); rank 0 prints one JSON line with the summed wall
    time of each model and the EEPA/linear ratio of every pair of adjacent chunks. Both scenes see the
    same machine at nearly the same moments, so drifts of the machine's speed over seconds cancel in
    the ratio; the order within a pair of chunks alternates."""
    comm = None
    rank = 0
    if a.mpi:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
        rank = comm.Get_rank()
    data = read_data_bed(a.data)
    sims = {}
    for model in ("linear", "eepa"):
        domain = None
        if comm is not None:
            from pardem.decomposition.domain import MPIDomain
            domain = MPIDomain(comm)
        sims[model] = pardem_scene(data, model, a.order, domain)
        sims[model].step(10)
    r0 = {m: s.rebuilds for m, s in sims.items()}
    barrier = comm.Barrier if comm is not None else (lambda: None)

    def runner(sim):
        def advance(n):
            sim.step(n)
            barrier()
        return advance

    chunks = alternate_chunks({m: runner(s) for m, s in sims.items()}, a.steps, a.chunk, barrier)
    wall = {m: sum(t) for m, t in chunks.items()}
    contacts = {m: s.contacts for m, s in sims.items()}      # collective
    if rank == 0:
        ratios = [e / l_ for e, l_ in zip(chunks["eepa"], chunks["linear"])]
        out = dict(steps=a.steps, chunk=a.chunk, wall_s=wall, eepa_over_linear=wall["eepa"] / wall["linear"],
                   chunk_ratio_median=float(np.median(ratios)), chunk_ratios=ratios,
                   rebuilds={m: s.rebuilds - r0[m] for m, s in sims.items()},
                   contacts=contacts)
        print("RESULT " + json.dumps(out), flush=True)


def run_pardem(data_path, ranks, steps, model, order, mpirun, chunk=100):
    """One pardem worker run; ``model`` "interleaved": both models in one process (worker_interleaved)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--data", data_path, "--steps", str(steps),
           "--model", model, "--order", order, "--chunk", str(chunk)]
    if ranks > 1:
        cmd = [mpirun, "-np", str(ranks), "--bind-to", "none"] + cmd + ["--mpi"]
    env = dict(os.environ, **MPI_ENV)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise SystemExit(f"pardem run failed ({' '.join(cmd)}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")


# ------------------------------------------------------------------ LAMMPS side
def rusage_wrap(cmd):
    """Command that runs ``cmd`` and prints the peak RSS (kB) of its largest descendant."""
    code = ("import resource,subprocess,sys;r=subprocess.run(sys.argv[1:]).returncode;"
            "u=resource.getrusage(resource.RUSAGE_CHILDREN);"
            "print('MAXRSS_KB',u.ru_maxrss);print('CPU_S',u.ru_utime+u.ru_stime);sys.exit(r)")
    return [sys.executable, "-c", code] + cmd


def ensure_bed(lmp, mpirun, decks):
    os.makedirs(CACHE, exist_ok=True)
    for name in ("in.settle", "in.compress"):
        src = os.path.join(decks, name)
        dst = os.path.join(CACHE, name)
        if not os.path.exists(dst) or open(src).read() != open(dst).read():
            shutil.copyfile(src, dst)
            if name == "in.settle" and os.path.exists(os.path.join(CACHE, "data.bed")):
                os.remove(os.path.join(CACHE, "data.bed"))
    bed = os.path.join(CACHE, "data.bed")
    if not os.path.exists(bed):
        log("[prep] running LAMMPS in.settle once (2 ranks) to make data.bed ...")
        t0 = time.perf_counter()
        p = subprocess.run([mpirun, "-np", "2", lmp, "-in", "in.settle", "-log", "log.settle", "-nocite"],
                           cwd=CACHE, capture_output=True, text=True, env=dict(os.environ, **MPI_ENV))
        if p.returncode != 0 or not os.path.exists(bed):
            raise SystemExit(f"in.settle failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
        log(f"[prep] data.bed written in {time.perf_counter() - t0:.0f} s")
    else:
        log(f"[prep] cached {os.path.relpath(bed, ROOT)}")
    return bed


def run_lammps(lmp, mpirun, ranks, steps):
    logf = f"log.compress.{ranks}"
    cmd = [mpirun, "-np", str(ranks)] + (["--bind-to", "none"] if ranks == 1 else []) + \
        [lmp, "-in", "in.compress", "-var", "nsteps", str(steps), "-log", logf, "-nocite", "-screen", "none"]
    p = subprocess.run(rusage_wrap(cmd), cwd=CACHE, capture_output=True, text=True,
                       env=dict(os.environ, **MPI_ENV))
    text = open(os.path.join(CACHE, logf)).read() if os.path.exists(os.path.join(CACHE, logf)) else ""
    m = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", text)
    if p.returncode != 0 or not m:
        raise SystemExit(f"LAMMPS in.compress failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}\n{text[-2000:]}")
    loop, procs, nsteps, atoms = float(m[-1][0]), int(m[-1][1]), int(m[-1][2]), int(m[-1][3])
    builds = re.findall(r"Neighbor list builds = (\d+)", text)
    mem = re.findall(r"Per MPI rank memory allocation \(min/avg/max\) = ([0-9.]+) \| ([0-9.]+) \| ([0-9.]+)", text)
    maxrss = re.findall(r"MAXRSS_KB (\d+)", p.stdout)
    cpu = re.findall(r"CPU_S ([0-9.eE+-]+)", p.stdout)
    alloc = float(mem[-1][1]) * 1024 * 1024 if mem else float("nan")
    return dict(loop_s=loop, ranks=procs, steps=nsteps, n=atoms, mps=atoms * nsteps / loop / 1e6,
                rebuilds=int(builds[-1]) if builds else -1,
                alloc_bytes_per_rank=alloc, alloc_per_particle=alloc / (atoms / procs),
                peak_rss_bytes=int(maxrss[-1]) * 1024 if maxrss else -1,
                cpu_s=float(cpu[-1]) if cpu else float("nan"))


# ------------------------------------------------------------------ main
def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--ranks", default="1,2")
    p.add_argument("--eepa", action="store_true", help="also run pardem with EEPA and report EEPA/linear")
    p.add_argument("--order", choices=("morton", "lammps"), default="morton")
    p.add_argument("--no-lammps", action="store_true", help="pardem only (data.bed must be cached)")
    p.add_argument("--decks", default=DECKS, help="folder holding in.settle and in.compress (default: benchmarks/lammps)")
    p.add_argument("--json", default=os.path.join(RESULTS, "lammps_compare.json"))
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--mpi", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--data", default=None, help=argparse.SUPPRESS)
    p.add_argument("--model", default="linear", help=argparse.SUPPRESS)
    p.add_argument("--chunk", type=int, default=100,
                   help="with --eepa: steps per chunk of the interleaved EEPA/linear run (default 100)")
    a = p.parse_args(argv)
    if a.worker:
        return worker_interleaved(a) if a.model == "interleaved" else worker(a)

    mpirun = shutil.which("mpirun") or "mpirun"
    lmp = shutil.which("lmp")
    if lmp is None and not a.no_lammps:
        raise SystemExit("lammps_compare: the 'lmp' command is not installed. Install LAMMPS, e.g. "
                         "'apt-get install -y lammps' (Debian/Ubuntu, as root), or run with --no-lammps "
                         "once benchmarks/.cache/lammps/data.bed exists.")
    if a.no_lammps:
        bed = os.path.join(CACHE, "data.bed")
        if not os.path.exists(bed):
            raise SystemExit(f"--no-lammps needs {bed}")
    else:
        bed = ensure_bed(lmp, mpirun, a.decks)
    data = read_data_bed(bed)
    n = data["pos"].shape[0]
    ranks_list = [int(r) for r in a.ranks.split(",")]
    log(f"scene: {n} spheres from {os.path.relpath(bed, ROOT)}, box {data['hi'][0]:.3f} x {data['hi'][1]:.3f} "
        f"(periodic x, y), {a.steps} steps, gid order {a.order}, {a.repeat} alternating repeats")
    res = dict(meta=dict(date=time.strftime("%Y-%m-%d %H:%M:%S"), cores=os.cpu_count(),
                         loadavg_start=os.getloadavg(), steps=a.steps, n=n, order=a.order), runs={})
    for ranks in ranks_list:
        runs = dict(lammps=[], pardem=[], pardem_eepa=[], interleaved=[])
        for r in range(a.repeat):
            if not a.no_lammps:
                L = run_lammps(lmp, mpirun, ranks, a.steps)
                runs["lammps"].append(L)
                log(f"  {ranks} rank(s) run {r + 1}: LAMMPS {L['loop_s']:6.2f} s  {L['mps']:6.2f} M p-steps/s  "
                    f"(CPU {L['cpu_s']:.2f} s, whole run)  builds {L['rebuilds']:3d}  mem {L['alloc_per_particle']:.0f} B/particle (alloc), "
                    f"peak RSS {L['peak_rss_bytes'] / 2**20:.0f} MiB")
            P = run_pardem(bed, ranks, a.steps, "linear", a.order, mpirun)
            runs["pardem"].append(P)
            log(f"  {ranks} rank(s) run {r + 1}: pardem {P['wall_s']:6.2f} s  {P['mps']:6.2f} M p-steps/s  "
                f"(CPU {P['cpu_s']:.2f} s)  rebuilds {P['rebuilds']:3d}  contacts/p {P['contacts'] / P['n']:.2f}  "
                f"mem {P['mem_per_particle']:.0f} B/particle (peak RSS over warm baseline)")
            if a.eepa:
                E = run_pardem(bed, ranks, a.steps, "eepa", a.order, mpirun)
                runs["pardem_eepa"].append(E)
                log(f"  {ranks} rank(s) run {r + 1}: pardem EEPA {E['wall_s']:6.2f} s  {E['mps']:6.2f} M p-steps/s"
                    f"  (CPU {E['cpu_s']:.2f} s)  rebuilds {E['rebuilds']:3d}  EEPA/linear "
                    f"{E['wall_s'] / P['wall_s']:.3f}")
                I = run_pardem(bed, ranks, a.steps, "interleaved", a.order, mpirun, a.chunk)
                runs["interleaved"].append(I)
                log(f"  {ranks} rank(s) run {r + 1}: pardem EEPA and linear interleaved in one process "
                    f"({a.steps // a.chunk} chunks of {a.chunk} steps each): EEPA {I['wall_s']['eepa']:6.2f} s, linear "
                    f"{I['wall_s']['linear']:6.2f} s, EEPA/linear {I['eepa_over_linear']:.3f} (chunk pairs: median "
                    f"{I['chunk_ratio_median']:.3f}, {min(I['chunk_ratios']):.2f}-{max(I['chunk_ratios']):.2f})")
        summ = {}
        pm = [x["mps"] for x in runs["pardem"]]
        summ["pardem_mps_median"] = float(np.median(pm))
        summ["pardem_rebuilds"] = runs["pardem"][-1]["rebuilds"]
        summ["pardem_mem_per_particle"] = float(np.median([x["mem_per_particle"] for x in runs["pardem"]]))
        if runs["lammps"]:
            lm = [x["mps"] for x in runs["lammps"]]
            summ["lammps_mps_median"] = float(np.median(lm))
            summ["ratio_median"] = float(np.median([p_ / l_ for p_, l_ in zip(pm, lm)]))
            # per CPU second (whole processes for LAMMPS incl. start-up and mpirun; timed loop for pardem)
            summ["ratio_cpu_median"] = float(np.median([L_["cpu_s"] / P_["cpu_s"]
                                                        for L_, P_ in zip(runs["lammps"], runs["pardem"])]))
            summ["lammps_rebuilds"] = runs["lammps"][-1]["rebuilds"]
            summ["lammps_mem_per_particle"] = runs["lammps"][-1]["alloc_per_particle"]
        if runs["pardem_eepa"]:
            summ["eepa_over_linear"] = float(np.median([e["wall_s"] / p_["wall_s"]
                                                        for e, p_ in zip(runs["pardem_eepa"], runs["pardem"])]))
            summ["eepa_over_linear_cpu"] = float(np.median([e["cpu_s"] / p_["cpu_s"]
                                                            for e, p_ in zip(runs["pardem_eepa"], runs["pardem"])]))
        if runs["interleaved"]:
            summ["eepa_over_linear_interleaved"] = float(np.median([x["eepa_over_linear"] for x in runs["interleaved"]]))
            summ["eepa_over_linear_interleaved_runs"] = [x["eepa_over_linear"] for x in runs["interleaved"]]
        res["runs"][str(ranks)] = dict(runs=runs, summary=summ)
    res["meta"]["loadavg_end"] = os.getloadavg()

    print()
    print(f"{'ranks':>5s} {'LAMMPS M p-steps/s':>19s} {'pardem M p-steps/s':>19s} {'pardem/LAMMPS':>14s} "
          f"{'rebuilds L/p':>13s} {'B/particle L/p':>15s} {'EEPA/linear':>12s}")
    for ranks in ranks_list:
        s = res["runs"][str(ranks)]["summary"]
        lm = s.get("lammps_mps_median", float("nan"))
        print(f"{ranks:5d} {lm:19.2f} {s['pardem_mps_median']:19.2f} {s.get('ratio_median', float('nan')):14.3f} "
              f"{s.get('lammps_rebuilds', -1):6d}/{s['pardem_rebuilds']:<6d} "
              f"{s.get('lammps_mem_per_particle', float('nan')):7.0f}/{s['pardem_mem_per_particle']:<7.0f} "
              f"{s.get('eepa_over_linear', float('nan')):12.3f}  (CPU-time ratio pardem/LAMMPS speed "
              f"{s.get('ratio_cpu_median', float('nan')):.3f}, EEPA/linear CPU {s.get('eepa_over_linear_cpu', float('nan')):.3f})")
        if "eepa_over_linear_interleaved" in s:
            print(f"{'':5s} EEPA/linear interleaved in one process: median {s['eepa_over_linear_interleaved']:.3f} "
                  f"(runs {', '.join(f'{x:.3f}' for x in s['eepa_over_linear_interleaved_runs'])})")
    print("(throughput: wall clock, median over runs; ratio: median of adjacent-run ratios; memory: LAMMPS "
          "'Per MPI rank memory allocation' / pardem peak RSS over the warm-JIT baseline, per particle of a rank)")
    os.makedirs(os.path.dirname(a.json), exist_ok=True)
    with open(a.json, "w") as f:
        json.dump(res, f, indent=1)
    print(f"wrote {os.path.relpath(a.json, ROOT)}")


if __name__ == "__main__":
    main()
