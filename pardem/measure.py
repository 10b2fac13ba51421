"""Measurements on a running scene (docs/physics.md §5).

All functions take a :class:`pardem.engine.Simulation` (owned bodies of this
rank) and return plain numbers; reductions across ranks are the
decomposition layer's job.
"""
from __future__ import annotations

import numpy as np


def max_over_mean(values) -> float:
    """Largest of per-rank values over their mean (1.0 when all are zero): the load imbalance."""
    total = sum(values)
    return float(max(values) / (total / len(values))) if total else 1.0


def kinetic_energy(sim) -> float:
    """Translational plus rotational kinetic energy Σ ½ m v² + ½ ω·L over all ranks (J), summed exactly."""
    n = sim.n_bodies
    per_body = 0.5 * (sim.body_mass[:n] * np.einsum("ij,ij->i", sim.body_vel[:n], sim.body_vel[:n])
                      + np.einsum("ij,ij->i", sim.body_omega[:n], sim.body_angmom[:n]))
    return sim.domain.exact_sum(per_body)


def potential_energy(sim, datum=None) -> float:
    """Gravitational potential energy −Σ m g·(x − datum) over all ranks (J); datum defaults to the box bottom."""
    n = sim.n_bodies
    datum = sim.box_lo if datum is None else np.asarray(datum, float)
    per_body = -sim.body_mass[:n] * ((sim.body_pos[:n] - datum[None, :]) @ sim.gravity)
    return sim.domain.exact_sum(per_body)


def contact_elastic_energy(sim) -> float:
    """Elastic energy ½ k δ² stored in linear particle–particle springs over all ranks (J)."""
    from pardem.contact.models import LINEAR, P_K1, P_MODEL
    v = sim.verlet
    if v is None or v.n == 0:
        return sim.domain.exact_sum(np.zeros(0))
    rows = sim.params[sim.mat_row[sim.elem_material[v.pair_i], sim.elem_material[v.pair_j]]]
    touching = (sim.pair_overlap > 0) & (rows[:, P_MODEL] == LINEAR) & (v.pair_i < sim.n_elem_owned)
    return sim.domain.exact_sum(0.5 * rows[touching, P_K1] * sim.pair_overlap[touching] ** 2)


def body_contacts(sim) -> np.ndarray:
    """Unique acting body pairs (n_c, 2; touching, or a law's neck beyond contact) as local row indices (owned or ghost) that involve an
    owned body; clumps count once per partner (docs/physics.md §5)."""
    v = sim.verlet
    if v is None or v.n == 0:
        return np.zeros((0, 2), np.int64)
    touching = sim.acting_pairs()
    bi = sim.elem_body[v.pair_i[touching]]
    bj = sim.elem_body[v.pair_j[touching]]
    pairs = np.stack([np.minimum(bi, bj), np.maximum(bi, bj)], axis=1)
    return np.unique(pairs, axis=0) if pairs.size else pairs


def coordination_number(sim, exclude_rattlers=False) -> float:
    """Z = 2 N_c / N_p over bodies (docs/physics.md §5), reduced over ranks.

    With ``exclude_rattlers``, bodies with fewer than 2 contacts are rattlers:
    Z = Σ deg(b) / N over the bodies with deg(b) >= 2 (one pass; a rank knows the
    degree of each owned body, so the result does not depend on the rank count)."""
    n = sim.n_bodies
    pairs = body_contacts(sim)
    deg = np.bincount(pairs.ravel(), minlength=sim.body_gid.shape[0])[:n] if pairs.size else np.zeros(n, np.int64)
    if exclude_rattlers:
        keep = deg >= 2
        total, count = sim.domain.sum(np.array([int(deg[keep].sum()), int(keep.sum())]))
    else:
        total, count = sim.domain.sum(np.array([int(deg.sum()), n]))
    return float(total) / float(count) if count else 0.0


class SettleMonitor:
    """Quasi-static criterion (docs/physics.md §5/§6.1): KE/PE below ``threshold`` with constant Z.

    Call :meth:`update` at a fixed interval; it returns True once KE/PE has stayed
    below the threshold and Z has changed by at most ``z_tolerance`` over the
    last ``window`` calls.
    """

    def __init__(self, threshold=1e-5, window=5, z_tolerance=0.02, datum=None):
        self.threshold = threshold
        self.window = window
        self.z_tolerance = z_tolerance
        self.datum = datum
        self.history: list[tuple[float, float]] = []

    def update(self, sim) -> bool:
        pe = potential_energy(sim, self.datum)
        ratio = kinetic_energy(sim) / pe if pe > 0 else np.inf
        z = coordination_number(sim)
        self.history.append((ratio, z))
        recent = self.history[-self.window:]
        if len(recent) < self.window:
            return False
        zs = [r[1] for r in recent]
        return all(r[0] < self.threshold for r in recent) and (max(zs) - min(zs)) <= self.z_tolerance

    @property
    def ke_pe(self) -> float:
        return self.history[-1][0] if self.history else float("nan")
