"""Where a rank's memory is: the live NumPy arrays of the weak-scaling scene, by allocation site.

    mpirun -n 2 --oversubscribe python benchmarks/bench_memory_breakdown.py [--per-rank 20000]

Runs the scene of ``bench_weak_scaling.py`` (the same spheres per rank, a slab of ranks along
the periodic x axis) for 40 steps with a rebuild every 10 and reports, per owned body of rank 0,
the arrays alive after the window (``tracemalloc``: NumPy registers its buffers with it), the peak
of the window, the peak inside each rebuild phase, and the largest allocation sites. Memory Numba
allocates inside kernels and the MPI library's own buffers are not traced; compare the total with
the resident high-water mark ``bench_weak_scaling.py`` reports. Counts, not times: the result does
not depend on the machine's load.
"""
import argparse
import collections
import os
import sys
import tracemalloc

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
import bench_weak_scaling as ws  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-rank", type=int, default=20000)
    ap.add_argument("--top", type=int, default=12, help="allocation sites listed")
    a = ap.parse_args()
    from mpi4py import MPI
    from pardem.decomposition.domain import MPIDomain
    comm = MPI.COMM_WORLD
    size = comm.Get_size()
    warm = MPIDomain(MPI.COMM_SELF, grid=(1, 1, 1))      # compile (or load) the kernels first
    small = ws.scene(800, 1, 1, warm)
    small.step(3)
    small._needs_rebuild = True
    small.step(2)
    del small, warm
    tracemalloc.start()
    domain = MPIDomain(comm, grid=(size, 1, 1)) if size > 1 else None
    sim = ws.scene(a.per_rank, size, 1, domain)
    sim.step(2)
    phase_peak = collections.defaultdict(int)

    def traced(obj, name):
        f = getattr(obj, name)

        def g(*args, **kw):
            tracemalloc.reset_peak()
            r = f(*args, **kw)
            phase_peak[name] = max(phase_peak[name], tracemalloc.get_traced_memory()[1])
            return r
        setattr(obj, name, g)
    for name in ("_history_to_carry", "sort_owned", "_build_pairs_and_remap", "_compute_forces"):
        traced(sim, name)
    if domain is not None:
        for name in ("migrate", "build_ghosts", "refresh_ghosts"):
            traced(domain, name)
    tracemalloc.reset_peak()
    ws.advance(sim, 40, 10)
    live, peak = tracemalloc.get_traced_memory()
    peak = max([peak] + list(phase_peak.values()))      # (each phase resets the tracer's peak)
    n = max(sim.n_bodies, 1)
    sites = tracemalloc.take_snapshot().statistics("lineno")[: a.top]
    root = os.path.dirname(HERE) + os.sep
    lines = [f"rank {comm.Get_rank()} of {size}: {sim.n_bodies} bodies, "
             f"{sim.body_gid.shape[0] - sim.n_bodies} ghosts, {sim.verlet.n} listed pairs; "
             f"B per owned body: live {live / n:.0f}, peak {peak / n:.0f}",
             "  peak inside each phase (B per owned body):"]
    lines += [f"    {k:24s} {v / n:6.0f}" for k, v in sorted(phase_peak.items(), key=lambda kv: -kv[1])]
    lines.append("  largest allocation sites alive after the window (B per owned body):")
    for st in sites:
        fr = st.traceback[0]
        lines.append(f"    {st.size / n:6.0f}  {fr.filename.replace(root, '')}:{fr.lineno}")
    out = comm.gather("\n".join(lines), root=0)
    if comm.Get_rank() == 0:
        print(out[0])


if __name__ == "__main__":
    main()
