"""Spatial domain decomposition over MPI: migration, ghosts, load balance (ARCHITECTURE.md).

The box is cut into a Cartesian grid of subdomains (``grid``); the cut
planes of every split axis can move (shift load balancing). A rank owns the
bodies whose centre of mass lies in its subdomain. At a rebuild:

1. (every ``balance_every`` rebuilds) the cut planes move so each slab holds an
   equal share of the bodies or work, or with ``balance_by = "time"`` a share in
   proportion to its measured speed (histogram reduced over ranks, integer
   counts, so every rank computes the same planes);
2. bodies whose centre left the subdomain migrate to their new owner, whole
   (all member spheres, their wall-contact history) together with every
   pair-history row that involves them;
3. ghosts are rebuilt: every owned body with a member sphere within the
   ghost layer of another subdomain (periodic images included) is sent to that
   rank as a read-only copy.

Between rebuilds only the ghost state (position, velocity, angular velocity,
orientation) is refreshed, with one ``Alltoallv``. Pairs crossing a boundary
are computed on both sides ("newton off"), so no force is ever sent back.
Periodic images are found by the minimum-image neighbour search, on one rank
and across ranks alike: a ghost carries the owner's wrapped coordinates.

Every owned body sees the same pairs, summed in the same global-id order, as
in a one-rank run, so trajectories are bitwise identical for any rank count;
reductions that feed back into the dynamics (wall forces, energies) use exact
summation (:mod:`pardem.exact_sum`).
"""
from __future__ import annotations

import math
import pickle
import time

import numpy as np
from mpi4py import MPI
from numba import njit

from pardem.config import BALANCE_BY
from pardem.decomposition.counters import BALANCE, GHOST_BUILD, MIGRATION, REDUCTIONS, REFRESH, CommCounters
from pardem.engine import MAX_MEMBERS, SceneError
from pardem.exact_sum import exact_sum_local, fsum_expansions, fsum_gathered

GHOST_STATE_COLUMNS = 13  # pos 3, vel 3, omega 3, quat 4


@njit(cache=True)
def pack_ghost_state(index, pos, vel, omega, quat, buf):
    """Rows ``index`` of the body state into ``buf`` (len(index), 13): position (m), velocity (m/s),
    angular velocity (rad/s), orientation quaternion. One pass; NumPy's fancy indexing of four
    (n, 3|4) arrays cost about 90 ns per row here."""
    for r in range(index.shape[0]):
        b = index[r]
        for c in range(3):
            buf[r, c] = pos[b, c]
            buf[r, 3 + c] = vel[b, c]
            buf[r, 6 + c] = omega[b, c]
        for c in range(4):
            buf[r, 9 + c] = quat[b, c]


@njit(cache=True)
def unpack_ghost_state(buf, first, pos, vel, omega, quat):
    """The inverse of :func:`pack_ghost_state`: ``buf`` rows into body rows ``first, first + 1, ...``."""
    for r in range(buf.shape[0]):
        b = first + r
        for c in range(3):
            pos[b, c] = buf[r, c]
            vel[b, c] = buf[r, 3 + c]
            omega[b, c] = buf[r, 6 + c]
        for c in range(4):
            quat[b, c] = buf[r, 9 + c]


def choose_grid(lengths, size: int, halo: float, periodic=(False, False, False)):
    """Processor grid (gx, gy, gz) with gx·gy·gz = size minimising the cut area, every
    subdomain at least one ghost layer wide. Raises SceneError naming the largest sensible count."""
    lengths = np.asarray(lengths, float)
    best = _best_grid(lengths, size, halo)
    if best is None:
        raise SceneError(f"decomposition: {size} ranks would make subdomains thinner than the ghost layer "
                         f"({halo:.4g} m) in this box ({' x '.join(f'{x:.4g}' for x in lengths)} m); "
                         f"at most {max_ranks(lengths, halo, size)} ranks are sensible")
    return best


def _best_grid(lengths, size, halo):
    best = None
    for gx in range(1, size + 1):
        if size % gx:
            continue
        for gy in range(1, size // gx + 1):
            if (size // gx) % gy:
                continue
            g = np.array([gx, gy, size // gx // gy])
            if np.any((g > 1) & (lengths / g < halo)):
                continue
            area = sum((g[a] - 1) * np.prod(np.delete(lengths, a)) for a in range(3))
            key = (area, tuple(-g))
            if best is None or key < best[0]:
                best = (key, tuple(int(x) for x in g))
    return None if best is None else best[1]


def max_ranks(lengths, halo: float, upto: int | None = None) -> int:
    """Largest rank count (not above ``upto``) whose subdomains can all be one ghost layer wide."""
    lengths = np.asarray(lengths, float)
    top = int(np.prod([max(1, int(math.floor(x / halo))) for x in lengths]))
    if upto is None or upto >= top:
        return top
    for p in range(upto, 0, -1):
        if _best_grid(lengths, p, halo) is not None:
            return p
    return 1


def box_distance(points, lo, hi, box_lo, box_hi, periodic):
    """Distance (m) from points (n,3) to the box [lo, hi], periodic images included."""
    d2 = np.zeros(len(points))
    for a in range(3):
        x = points[:, a]
        if periodic[a]:
            length = box_hi[a] - box_lo[a]
            da = np.min(np.stack([np.maximum(np.maximum(lo[a] - c, 0.0), c - hi[a])
                                  for c in (x, x - length, x + length)]), axis=0)
        else:
            da = np.maximum(np.maximum(lo[a] - x, 0.0), x - hi[a])
        d2 += da * da
    return np.sqrt(d2)


def balanced_cuts(counts, edges, parts: int, min_width: float, shares=None):
    """Cut planes (parts+1 values) splitting a histogram into equal shares (shift method), or into
    shares proportional to ``shares`` (one positive number per slab: its speed), each slab at
    least ``min_width`` wide."""
    lo, hi = float(edges[0]), float(edges[-1])
    total = counts.sum()
    cuts = [lo]
    if total == 0:
        return np.linspace(lo, hi, parts + 1)
    cdf = np.concatenate([[0], np.cumsum(counts)]).astype(float)
    upto = np.arange(parts + 1) / parts if shares is None else \
        np.concatenate([[0.0], np.cumsum(shares)]) / float(np.sum(shares))
    for k in range(1, parts):
        target = total * upto[k]
        x = float(np.interp(target, cdf, edges))
        x = max(x, cuts[-1] + min_width)
        x = min(x, hi - (parts - k) * min_width)
        cuts.append(x)
    cuts.append(hi)
    return np.array(cuts)


REBALANCE_ABOVE = 1.1      # max/mean owned bodies that triggers a rebalance at a rebuild
TIME_REBALANCE_ABOVE = 1.05   # balance_by = "time": max/mean compute time of the interval that triggers one
COST_FACTOR_RANGE = (0.5, 2.0)  # a rank's seconds per unit of work over the mean, clipped to this range


def rank_cost_factors(compute_s, work) -> np.ndarray:
    """Each rank's measured compute time per unit of work over the run-wide mean
    (Σ time / Σ work), clipped to :data:`COST_FACTOR_RANGE`; all ones when nothing was measured.

    ``compute_s``: each rank's compute time over the same interval (s); ``work``: its load
    (bodies + pairs). A rank on a core running at 2/3 the speed of the others gets about 1.5."""
    c = np.asarray(compute_s, float)
    w = np.maximum(np.asarray(work, float), 1.0)
    total = c.sum()
    if not np.all(np.isfinite(c)) or total <= 0.0:
        return np.ones(len(c))
    return np.clip((c / w) / (total / w.sum()), *COST_FACTOR_RANGE)


def body_pair_ends(sim) -> np.ndarray:
    """Listed pairs each owned body takes part in (int64, one entry per owned body; 0 before the
    first build). Pairs are matched by element gid, so the count is right after the bodies were
    reordered, removed or received since the list was built; a pair counts once for each of its
    two bodies, a pair with a ghost once on each rank."""
    n = sim.n_bodies
    v = sim.verlet
    if v is None or v.n == 0 or n == 0:
        return np.zeros(n, np.int64)
    ends, per_gid = np.unique(np.concatenate([v.key_i, v.key_j]), return_counts=True)
    gid = sim.elem_gid[: sim.n_elem_owned]
    at = np.minimum(np.searchsorted(ends, gid), ends.size - 1)
    elem_ends = np.where(ends[at] == gid, per_gid[at], 0)
    return np.bincount(sim.elem_body[: sim.n_elem_owned], weights=elem_ends, minlength=n).astype(np.int64)


def _pickled_bytes(objs) -> int:
    """Bytes of the pickles of the objects that are not None (what a pickled exchange sends)."""
    return sum(len(pickle.dumps(o, protocol=pickle.HIGHEST_PROTOCOL)) for o in objs if o is not None)


class LoadRecord:
    """Step-weighted load balance of a run: at every rebuild the owned bodies and listed pairs of
    each rank (they stay fixed between rebuilds) are weighted by the steps since the previous one.

    ``max/mean`` of a quantity over the run is Σ steps·max over ranks / Σ steps·mean: the slowdown
    against a perfect balance if the work were proportional to it ("work": bodies + pairs). The
    measured counterpart is the compute time (step wall time less time inside MPI calls) of the
    slowest rank over the mean. The record starts with the process: after a restart it covers the
    continued part only.
    """

    def __init__(self):
        self.sums = np.zeros(6)      # Σ steps·max and Σ steps·mean of bodies, pairs, bodies + pairs
        self.step = None             # step of the last sample

    def add(self, step: int, counts) -> None:
        if self.step is not None and step > self.step:
            c = np.asarray(counts, dtype=float)
            c = np.column_stack([c, c.sum(axis=1)])
            self.sums += (step - self.step) * np.column_stack([c.max(axis=0), c.mean(axis=0)]).ravel()
        self.step = step

    def report(self, times, balances: int, balance_every: int) -> dict:
        """``times``: (step wall time, time in MPI calls) of every rank, s."""
        s = self.sums
        compute = [max(0.0, t - c) for t, c in times]
        mean = sum(compute) / len(compute)
        return {"balance_every": int(balance_every), "balances": int(balances),
                "bodies_max_over_mean": float(s[0] / s[1]) if s[1] > 0 else 1.0,
                "pairs_max_over_mean": float(s[2] / s[3]) if s[3] > 0 else 1.0,
                "work_max_over_mean": float(s[4] / s[5]) if s[5] > 0 else 1.0,
                "compute_time_max_over_mean": float(max(compute) / mean) if mean > 0 else 1.0,
                "compute_time_s": [round(t, 3) for t in compute],
                "comm_time_s": [round(c, 3) for _, c in times]}


class MPIDomain:
    """Cartesian domain decomposition on an mpi4py communicator.

    ``grid``: processor grid (3 ints) or None to choose it from the box shape;
    ``balance_every``: rebalance the cut planes every N neighbour rebuilds, at any rebuild where
    the busiest rank's load exceeds ``REBALANCE_ABOVE`` × the mean, and when the domain is
    configured (new scene, restored checkpoint); 0 = off. ``balance_by``: the load the cuts
    equalise, ``"work"`` (owned bodies + listed pairs: each body weighs 1 plus half of its
    listed pairs; a dense bed under a dilute rainfall costs more per body), ``"bodies"``, or
    ``"time"`` (like LAMMPS ``weight time``: the work, split in shares proportional to each
    rank's speed, measured as compute time per unit of work since the previous rebuild, so a
    slower core gets less; it also rebalances at any rebuild where the slowest rank's compute
    time exceeds ``TIME_REBALANCE_ABOVE`` x the mean). The cuts never change the trajectory (rank
    invariance), only where each body is computed, so time balancing keeps runs reproducible.
    """

    def __init__(self, comm=None, grid=None, balance_every=10, balance_by="work"):
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank = self.comm.Get_rank()
        self.size = self.comm.Get_size()
        self.requested_grid = None if grid is None else tuple(int(g) for g in grid)
        self.balance_every = int(balance_every)
        if balance_by not in BALANCE_BY:
            raise ValueError(f"balance_by must be one of {', '.join(map(repr, BALANCE_BY))}, got {balance_by!r}")
        self.balance_by = balance_by
        self.migrations = 0
        self.balances = 0
        self._rebuilds = 0
        self.comm_time_s = 0.0        # wall time inside MPI calls (communicating and waiting), s
        self.counters = CommCounters()   # what this rank sends, by phase (counters.py)
        self.load = LoadRecord()
        self.send_idx = [np.zeros(0, np.int64)] * self.size
        self.recv_counts = [0] * self.size
        self.cost_factors = np.ones(self.size)   # balance_by = "time": see rank_cost_factors
        self._busy_mark = self._comm_mark = 0.0

    # ------------------------------------------------------------ geometry
    def configure(self, sim, halo: float):
        self.halo = float(halo)
        self.box_lo = sim.box_lo.copy()
        self.box_hi = sim.box_hi.copy()
        lengths = sim.box_hi - sim.box_lo
        if self.requested_grid is not None:
            g = self.requested_grid
            if int(np.prod(g)) != self.size:
                raise SceneError(f"decomposition.grid: {list(g)} makes {int(np.prod(g))} subdomains but "
                                 f"{self.size} ranks are running")
            if any(g[a] > 1 and lengths[a] / g[a] < halo for a in range(3)):
                raise SceneError(f"decomposition.grid: {list(g)} makes subdomains thinner than the ghost layer "
                                 f"({halo:.4g} m); at most {max_ranks(lengths, halo, self.size)} ranks are sensible")
            self.grid = g
        else:
            self.grid = choose_grid(lengths, self.size, halo, sim.periodic)
        self.cuts = [np.linspace(sim.box_lo[a], sim.box_hi[a], self.grid[a] + 1) for a in range(3)]
        self.coords = np.unravel_index(self.rank, self.grid)
        self._busy_mark, self._comm_mark = sim.busy_time_s(), self.comm_time_s
        if self.balance_every > 0:
            # every rank holds every body here (a new scene or a restored checkpoint): cut at equal
            # counts now rather than at the first rebuild, which a quasi-static stage may reach only
            # after thousands of steps (each rank's histogram counts all bodies: same cuts)
            self.balance(sim)

    def owner_of(self, com) -> np.ndarray:
        com = np.atleast_2d(com)
        idx = [np.clip(np.searchsorted(self.cuts[a][1:-1], com[:, a], side="right"), 0, self.grid[a] - 1)
               for a in range(3)]
        return np.ravel_multi_index(idx, self.grid).astype(np.int64)

    def owns(self, com) -> np.ndarray:
        return self.owner_of(com) == self.rank

    def box_of(self, rank: int):
        c = np.unravel_index(rank, self.grid)
        lo = np.array([self.cuts[a][c[a]] for a in range(3)])
        hi = np.array([self.cuts[a][c[a] + 1] for a in range(3)])
        return lo, hi

    # ------------------------------------------------------------ balance
    def before_rebuild(self, sim):
        self.halo = sim.ghost_layer()
        self._rebuilds += 1
        counts = self._gather_load(sim, self.interval_compute_s(sim))   # the interval that ends here
        if self.balance_every > 0:
            due = (self._rebuilds - 1) % self.balance_every == 0
            work = [b + p for b, p, _ in counts]
            if self.balance_by == "time":
                times = [c for _, _, c in counts]
                self.cost_factors = rank_cost_factors(times, work)
                skewed = max(times) > TIME_REBALANCE_ABOVE * (sum(times) / len(times))
            else:
                load = work if self.balance_by == "work" else [b for b, _, _ in counts]
                # also whenever the load drifted out of balance (a settling fill, a compacting bed)
                skewed = max(load) > REBALANCE_ABOVE * (sum(load) / len(load))
            if due or skewed:
                self.balance(sim)
        for a in range(3):
            if self.grid[a] > 1 and np.min(np.diff(self.cuts[a])) < self.halo * (1 - 1e-12):
                raise SceneError(f"decomposition: a subdomain became thinner than the ghost layer "
                                 f"({self.halo:.4g} m) along axis {'xyz'[a]}; use fewer ranks "
                                 f"(at most {max_ranks(self.box_hi - self.box_lo, self.halo, self.size)})")

    def balance(self, sim):
        """Move the cut planes of every split axis to equal loads (shift method): body counts, or
        with ``balance_by = "work"`` each body weighted by 2 + its listed pair ends (integers, so
        every rank computes the same planes). With ``"time"`` the same work is split in shares
        proportional to each slab's speed, the mean over its ranks of 1 / cost factor
        (:func:`rank_cost_factors`): a slab of cores at half the speed gets half the work, in one
        step rather than by repeated corrections."""
        n = sim.n_bodies
        weight = body_pair_ends(sim) + 2 if self.balance_by in ("work", "time") else None
        speed = 1.0 / np.asarray(self.cost_factors, float).reshape(self.grid) if self.balance_by == "time" else None
        for a in range(3):
            parts = self.grid[a]
            if parts == 1:
                continue
            bins = max(256, 256 * parts)
            edges = np.linspace(self.box_lo[a], self.box_hi[a], bins + 1)
            local = np.histogram(np.clip(sim.body_pos[:n, a], self.box_lo[a], self.box_hi[a]), bins=edges,
                                 weights=weight)[0].astype(np.int64)      # integer weights: exact
            counts = np.empty_like(local)
            t0 = time.perf_counter()
            self.comm.Allreduce(local, counts, op=MPI.SUM)
            self.comm_time_s += time.perf_counter() - t0
            self.counters.collective(BALANCE, local.nbytes, grows_with_p=False)
            shares = None if speed is None else np.moveaxis(speed, a, 0).reshape(parts, -1).mean(axis=1)
            self.cuts[a] = balanced_cuts(counts, edges, parts, self.halo, shares)
        self.balances += 1

    # ---------------------------------------------------------- migration
    def migrate(self, sim, key_i, key_j, hist):
        """Send bodies that left this subdomain, with their contact history; return merged history."""
        n = sim.n_bodies
        dest = self.owner_of(sim.body_pos[:n]) if n else np.zeros(0, np.int64)
        leaving = dest != self.rank
        sends = [None] * self.size
        if leaving.any():
            kb_i = key_i // MAX_MEMBERS
            kb_j = key_j // MAX_MEMBERS
            for r in np.unique(dest[leaving]):
                idx = np.nonzero(dest == r)[0]
                packed = sim.pack_bodies(idx)
                gids = sim.body_gid[idx]
                rows = np.isin(kb_i, gids) | np.isin(kb_j, gids)
                packed["hist_i"] = key_i[rows]
                packed["hist_j"] = key_j[rows]
                packed["hist"] = hist[rows]
                sends[int(r)] = packed
        t0 = time.perf_counter()
        recv = self.comm.alltoall(sends)
        self.comm_time_s += time.perf_counter() - t0
        self.counters.collective(MIGRATION, _pickled_bytes(sends), grows_with_p=True,
                                 messages=sum(p is not None for p in sends))
        moved = int(leaving.sum())
        if moved:
            sim.keep_owned(~leaving)
        parts_i, parts_j, parts_h = [key_i], [key_j], [hist]
        for p in recv:
            if p is not None:
                sim.append_packed(p)
                parts_i.append(p["hist_i"])
                parts_j.append(p["hist_j"])
                parts_h.append(p["hist"])
        t0 = time.perf_counter()
        self.migrations += self.comm.allreduce(moved, op=MPI.SUM)
        self.comm_time_s += time.perf_counter() - t0
        self.counters.collective(MIGRATION, 8, grows_with_p=False)
        if len(parts_i) == 1:
            return key_i, key_j, hist
        ki = np.concatenate(parts_i)
        kj = np.concatenate(parts_j)
        h = np.concatenate(parts_h)
        order = np.lexsort((kj, ki))
        ki, kj, h = ki[order], kj[order], h[order]
        first = np.ones(len(ki), bool)
        first[1:] = (ki[1:] != ki[:-1]) | (kj[1:] != kj[:-1])   # duplicates hold identical values
        return ki[first], kj[first], h[first]

    # -------------------------------------------------------------- ghosts
    def build_ghosts(self, sim):
        """Send copies of owned bodies within the ghost layer of other subdomains."""
        m = sim.n_elem_owned
        epos = sim.elem_pos[:m]
        sends = [None] * self.size
        self.send_idx = [np.zeros(0, np.int64)] * self.size
        for r in range(self.size):
            if r == self.rank or m == 0:
                continue
            lo, hi = self.box_of(r)
            near = box_distance(epos, lo, hi, self.box_lo, self.box_hi, sim.periodic) < self.halo
            if not near.any():
                continue
            bodies = np.unique(sim.elem_body[:m][near])
            self.send_idx[r] = bodies
            sends[r] = sim.pack_bodies(bodies, with_history=False)
        t0 = time.perf_counter()
        recv = self.comm.alltoall(sends)
        self.comm_time_s += time.perf_counter() - t0
        self.counters.collective(GHOST_BUILD, _pickled_bytes(sends), grows_with_p=True,
                                 messages=sum(p is not None for p in sends))
        self.recv_counts = [0 if p is None else len(p["body_gid"]) for p in recv]
        for p in recv:
            if p is not None:
                sim.append_ghosts(p)
        self._send_counts = np.array([len(ix) for ix in self.send_idx], np.int64) * GHOST_STATE_COLUMNS
        self._recv_counts = np.array(self.recv_counts, np.int64) * GHOST_STATE_COLUMNS
        self._send_displ = np.concatenate([[0], np.cumsum(self._send_counts)[:-1]])
        self._recv_displ = np.concatenate([[0], np.cumsum(self._recv_counts)[:-1]])
        self._send_all = np.concatenate(self.send_idx).astype(np.int64) if self.size else np.zeros(0, np.int64)
        self._sendbuf = np.empty((len(self._send_all), GHOST_STATE_COLUMNS))
        self._recvbuf = np.empty((int(sum(self.recv_counts)), GHOST_STATE_COLUMNS))
        self._refresh_messages = int(np.count_nonzero(self._send_counts))

    def refresh_ghosts(self, sim):
        """Overwrite ghost rows with their owners' current state (one Alltoallv)."""
        buf = self._sendbuf
        pack_ghost_state(self._send_all, sim.body_pos, sim.body_vel, sim.body_omega, sim.body_quat, buf)
        rb = self._recvbuf
        t0 = time.perf_counter()
        self.comm.Alltoallv([buf, self._send_counts, self._send_displ, MPI.DOUBLE],
                            [rb, self._recv_counts, self._recv_displ, MPI.DOUBLE])
        self.comm_time_s += time.perf_counter() - t0
        self.counters.collective(REFRESH, buf.nbytes, grows_with_p=True, messages=self._refresh_messages)
        unpack_ghost_state(rb, sim.n_bodies, sim.body_pos, sim.body_vel, sim.body_omega, sim.body_quat)

    # ---------------------------------------------------------- reductions
    def _allreduce(self, x, op):
        t0 = time.perf_counter()
        if isinstance(x, np.ndarray):           # buffer path, elementwise
            out = np.empty_like(x)
            self.comm.Allreduce(np.ascontiguousarray(x), out, op=op)
        else:
            out = self.comm.allreduce(x, op=op)
        self.comm_time_s += time.perf_counter() - t0
        self.counters.collective(REDUCTIONS, x.nbytes if isinstance(x, np.ndarray) else 8, grows_with_p=False)
        return out

    def max(self, x):
        return self._allreduce(x, MPI.MAX)

    def min(self, x):
        return self._allreduce(x, MPI.MIN)

    def sum(self, x):
        """Sum of integers (exact in any order); use :meth:`exact_sum` for floats."""
        return self._allreduce(x, MPI.SUM)

    def exact_sum(self, values) -> float:
        local = exact_sum_local(values)
        self.counters.collective(REDUCTIONS, local.nbytes, grows_with_p=True)
        return fsum_expansions(self.comm.allgather(local))

    def exact_sums(self, partials: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """Totals of several quantities whose local expansions are ``partials[k, :counts[k]]`` (one Allgather)."""
        q, width = partials.shape
        send = np.empty((q, width + 1))
        send[:, :width] = partials
        send[:, width] = counts
        recv = np.empty((self.size, q, width + 1))
        t0 = time.perf_counter()
        self.comm.Allgather(send, recv)
        self.comm_time_s += time.perf_counter() - t0
        self.counters.collective(REDUCTIONS, send.nbytes, grows_with_p=True)
        out = np.empty(q)
        fsum_gathered(recv[:, :, :width], recv[:, :, width].astype(np.int64), out, np.empty(self.size * width))
        return out

    def allgather(self, obj) -> list:
        self.counters.collective(REDUCTIONS, _pickled_bytes([obj]), grows_with_p=True)
        return self.comm.allgather(obj)

    def work_per_rank(self, sim) -> list:
        self.counters.collective(REDUCTIONS, 8, grows_with_p=True)
        return self.comm.allgather(sim.n_bodies)

    def interval_compute_s(self, sim) -> float:
        """This rank's compute time (s) since the previous call (or since :meth:`configure`): time
        inside ``step()`` less time inside MPI calls."""
        busy, comm = sim.busy_time_s(), self.comm_time_s
        out = (busy - self._busy_mark) - (comm - self._comm_mark)
        self._busy_mark, self._comm_mark = busy, comm
        return max(out, 0.0)

    def _gather_load(self, sim, compute_s: float = 0.0) -> list:
        """(owned bodies, listed pairs, ``compute_s``) of every rank; bodies and pairs are added to
        :attr:`load` (one allgather)."""
        t0 = time.perf_counter()
        counts = self.comm.allgather((int(sim.n_bodies), int(sim.verlet.n) if sim.verlet is not None else 0,
                                      float(compute_s)))
        self.comm_time_s += time.perf_counter() - t0
        self.counters.collective(BALANCE, 24, grows_with_p=True)
        self.load.add(sim.step_count, [(b, p) for b, p, _ in counts])
        return counts

    def load_report(self, sim) -> dict:
        """The run's load balance so far (collective): see :meth:`LoadRecord.report`."""
        self._gather_load(sim)
        times = self.comm.allgather((float(sim.wall_time_s), float(self.comm_time_s)))
        return {"balance_by": self.balance_by, **self.load.report(times, self.balances, self.balance_every)}
