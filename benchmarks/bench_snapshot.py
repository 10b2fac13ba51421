#!/usr/bin/env python
"""Snapshot write bandwidth of pardem.io.SnapshotWriter (MB/s) on 1 and 2 ranks.

Not a test. Usage::

    python benchmarks/bench_snapshot.py [--bodies 200000] [--repeat 10] [--dir DIR] [--fsync] [--contacts]
                                        [--ranks 1,2] [--json OUT.json]

Scene: ``--bodies`` spheres (d = 1 mm) on a simple cubic lattice (40 x 40 x
N/1600, spacing 1.05 d: no contacts; with ``--contacts`` spacing 0.99 d, so
about 3 touching pairs per body are written too) in a tall box, so the
decomposition cuts it along z. ``sim.setup()`` distributes the bodies and
evaluates the forces once; no dynamics. Two id orders:

* ``scattered``: ids in random spatial order (as after rainfall insertion), so
  every rank's rows are scattered over the file (~N/4 runs per rank on 2 ranks);
* ``ordered``: ids in lattice order (z slowest), each rank's rows are one run.

Each case: one untimed warm-up snapshot, then ``--repeat`` timed
``write_snapshot`` calls (barrier before and after; the time includes opening
and closing the file, the id -> row computation, the row exchange and the
XDMF rewrite). Bandwidth = logical bytes of the snapshot's datasets / median
time ("best": / minimum time). Writes land in the page cache unless ``--fsync`` (fsync of the master
and part files inside the timed region). Variants on 2 ranks: ``mpio`` with
``body_rows`` auto (the default) (collective and independent MPI-IO transfers) and forced ``points`` /
``redistribute``, and ``parts`` (``PARDEM_NO_PARALLEL_HDF5=1``: part files +
virtual datasets). Forced ``runs`` on scattered ids is left out: building a
union of ~50 000 hyperslabs takes minutes (quadratic in HDF5). The mpio rows
also show the median time of each phase (``SnapshotWriter.last_timing``).

The script re-launches itself under ``mpirun -n R`` (``--worker``) for each
case; rank 0 of a worker prints one ``RESULT {json}`` line.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

D = 1e-3
NXY = 40


def build(n_bodies, order, contacts, domain):
    import numpy as np
    from pardem.contact.models import linear_row
    from pardem.engine import Simulation
    from pardem.particles.shapes import sphere_template
    nz = -(-n_bodies // (NXY * NXY))
    a = (0.99 if contacts else 1.05) * D
    ix, iy, iz = np.meshgrid(np.arange(NXY), np.arange(NXY), np.arange(nz), indexing="ij")
    pos = np.stack([ix.T.ravel(), iy.T.ravel(), iz.T.ravel()], axis=1)[:n_bodies] * a + 0.5 * a  # z slowest
    if order == "scattered":
        pos = pos[np.random.default_rng(0).permutation(n_bodies)]
    sim = Simulation([0, 0, 0], [NXY * a, NXY * a, nz * a + 2 * a], periodic=(True, True, False),
                     gravity=(0, 0, 0), skin=0.1 * D, domain=domain)
    sim.add_material("p", 2500.0)
    sim.set_contact("p", "p", linear_row(1e3, 0.0, 0.5, mu=0.0))
    sim.add_bodies(sphere_template(0.5 * D), "p", pos)
    sim.set_time_step(fraction=0.1)
    sim.setup()
    return sim


def worker(args):
    import h5py
    import numpy as np
    from mpi4py import MPI
    from pardem.io import SnapshotWriter
    comm = MPI.COMM_WORLD
    domain = None
    if comm.size > 1:
        from pardem.decomposition.domain import MPIDomain
        domain = MPIDomain(comm, balance_every=0)
    t0 = time.perf_counter()
    sim = build(args.bodies, args.order, args.contacts, domain)
    t_setup = time.perf_counter() - t0
    path = os.path.join(args.dir, f"bench_{comm.size}_{args.variant}_{args.order}.h5")
    w = SnapshotWriter(path, sim, contacts=args.contacts, body_rows=args.body_rows,
                       parallel=False if args.variant == "parts" else None, collective=not args.independent)

    mine = ([path] if comm.rank == 0 else []) + ([w.part_path] if w.part_path else [])

    def sync_files():
        if args.fsync:
            for p in mine:
                fd = os.open(p, os.O_RDONLY)
                os.fsync(fd)
                os.close(fd)

    w.write_snapshot()                      # warm-up (first file growth, imports)
    sync_files()
    times, phases = [], []
    for _ in range(args.repeat):
        comm.Barrier()
        t = time.perf_counter()
        w.write_snapshot()
        sync_files()
        comm.Barrier()
        times.append(time.perf_counter() - t)
        phases.append(dict(w.last_timing))
    times = comm.bcast(times, root=0)
    if comm.rank == 0:
        with h5py.File(path, "r") as f:
            g = f[f"snapshots/{w.index - 1:06d}"]
            nbytes = 0
            stack = [g]
            while stack:
                for item in stack.pop().values():
                    if isinstance(item, h5py.Group):
                        stack.append(item)
                    else:
                        nbytes += item.size * item.dtype.itemsize
            n_contacts = int(g.attrs["contacts"])
        med = float(np.median(times))
        print("RESULT " + json.dumps({
            "ranks": comm.size, "variant": args.variant, "order": args.order, "writer": w.kind,
            "body_rows": w.last_strategy or ("-" if w.kind != "mpio" else args.body_rows),
            "transfer": "independent" if args.independent else "collective",
            "phases_ms": {k: 1e3 * float(np.median([p.get(k, 0.0) for p in phases])) for k in phases[0]},
            "bodies": args.bodies, "contacts": n_contacts, "mbytes": nbytes / 1e6, "median_s": med,
            "min_s": float(min(times)), "mb_per_s": nbytes / 1e6 / med, "setup_s": t_setup,
            "fsync": bool(args.fsync)}), flush=True)
    comm.Barrier()
    for p in mine + ([w.xdmf_path] if comm.rank == 0 else []):
        os.remove(p)


def cases(ranks_list):
    out = []
    for ranks in ranks_list:
        for order in ("scattered", "ordered"):
            if ranks == 1:
                out.append((1, "serial", "auto", order))
                continue
            out.append((ranks, "mpio", "auto", order))              # scattered: redistribute; ordered: runs
            out.append((ranks, "mpio-independent", "auto", order))
            if order == "ordered":
                out.append((ranks, "mpio", "redistribute", order))  # (runs on scattered ids is quadratic)
            out.append((ranks, "mpio", "points", order))
            out.append((ranks, "parts", "auto", order))
    return out


def driver(args):
    env = dict(os.environ)
    if os.geteuid() == 0:
        env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    env.pop("PARDEM_NO_PARALLEL_HDF5", None)
    tmp = args.dir or tempfile.mkdtemp(prefix="pardem-bench-snap-")
    os.makedirs(tmp, exist_ok=True)
    results = []
    mpirun = os.environ.get("MPIRUN", "mpirun")
    for ranks, variant, body_rows, order in cases([int(r) for r in args.ranks.split(",")]):
        cmd = [mpirun, "-n", str(ranks), "--oversubscribe", sys.executable, os.path.abspath(__file__), "--worker",
               "--bodies", str(args.bodies), "--repeat", str(args.repeat), "--dir", tmp, "--order", order,
               "--variant", variant.split("-")[0], "--body-rows", body_rows] \
            + (["--independent"] if variant.endswith("independent") else []) + (["--fsync"] if args.fsync else []) \
            + (["--contacts"] if args.contacts else [])
        print("$ " + shlex.join(cmd), flush=True)
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
        if r.returncode != 0 or not lines:
            print(r.stdout[-3000:], r.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"bench_snapshot: case failed: {ranks} ranks {variant} {body_rows} {order}")
        results.append(json.loads(lines[-1][len("RESULT "):]))
    print()
    print(f"Snapshot write bandwidth, {args.bodies} bodies"
          f"{' with contacts' if args.contacts else ''}, median of {args.repeat} "
          f"({'fsync included' if args.fsync else 'page cache, no fsync'}); {platform.node()}, "
          f"{os.cpu_count()} CPUs; files in {tmp}")
    head = f"{'ranks':>5} {'writer':>7} {'transfer':>11} {'body rows':>13} {'id order':>10} {'MB':>6} " \
           f"{'contacts':>8} {'ms med':>7} {'ms min':>7} {'MB/s':>6} {'best':>6}   phases (ms, rank 0, median)"
    print(head)
    print("-" * len(head))
    for r in results:
        transfer = r["transfer"] if r["writer"] == "mpio" else "-"
        phases = " ".join(f"{k} {v:.0f}" for k, v in r["phases_ms"].items())
        print(f"{r['ranks']:>5} {r['writer']:>7} {transfer:>11} {r['body_rows']:>13} {r['order']:>10} "
              f"{r['mbytes']:>6.1f} {r['contacts']:>8} {1e3 * r['median_s']:>7.1f} {1e3 * r['min_s']:>7.1f} "
              f"{r['mb_per_s']:>6.0f} {r['mbytes'] / r['min_s']:>6.0f}   {phases}")
    print()
    print("command: python benchmarks/bench_snapshot.py " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"bodies": args.bodies, "repeat": args.repeat, "fsync": args.fsync, "contacts": args.contacts,
                       "host": platform.node(), "cpus": os.cpu_count(), "results": results}, fh, indent=1)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bodies", type=int, default=200_000)
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--dir", help="where the files go (default: a new temporary directory)")
    p.add_argument("--fsync", action="store_true", help="include fsync of the files in the timing")
    p.add_argument("--contacts", action="store_true", help="touching lattice; write contacts too")
    p.add_argument("--ranks", default="1,2", help="comma-separated rank counts (default 1,2)")
    p.add_argument("--json", help="also write the results as JSON here")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--order", default="scattered", help=argparse.SUPPRESS)
    p.add_argument("--variant", default="mpio", help=argparse.SUPPRESS)
    p.add_argument("--body-rows", dest="body_rows", default="auto", help=argparse.SUPPRESS)
    p.add_argument("--independent", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(args)
    else:
        driver(args)


if __name__ == "__main__":
    main()
