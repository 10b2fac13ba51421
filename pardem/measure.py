"""Measurements on a running scene (SPEC §5).

All functions take a :class:`pardem.engine.Simulation` (owned bodies of this
rank) and return plain numbers; reductions across ranks are the
decomposition layer's job.
"""
from __future__ import annotations

import numpy as np


def kinetic_energy(sim) -> float:
    """Translational plus rotational kinetic energy, ½ m v² + ½ ω·L (J)."""
    n = sim.n_bodies
    trans = 0.5 * float(np.einsum("i,ij,ij->", sim.body_mass[:n], sim.body_vel[:n], sim.body_vel[:n]))
    rot = 0.5 * float(np.einsum("ij,ij->", sim.body_omega[:n], sim.body_angmom[:n]))
    return trans + rot


def potential_energy(sim, datum=None) -> float:
    """Gravitational potential energy −Σ m g·(x − datum) (J); datum defaults to the box bottom."""
    datum = sim.box_lo if datum is None else np.asarray(datum, float)
    return float(-np.sum(sim.body_mass[:, None] * sim.gravity[None, :] * (sim.body_pos - datum[None, :])))


def contact_elastic_energy(sim) -> float:
    """Elastic energy ½ k δ² stored in linear particle–particle springs (J); for energy checks."""
    from pardem.contact.models import LINEAR, P_K1, P_MODEL
    if sim.verlet is None or sim.verlet.n == 0:
        return 0.0
    v = sim.verlet
    rows = sim.params[sim.mat_row[sim.elem_material[v.pair_i], sim.elem_material[v.pair_j]]]
    touching = (sim.pair_overlap > 0) & (rows[:, P_MODEL] == LINEAR)
    return float(0.5 * np.sum(rows[touching, P_K1] * sim.pair_overlap[touching] ** 2))


def body_contacts(sim) -> np.ndarray:
    """Unique touching body pairs (n_c, 2) as body indices: clumps count once per partner (SPEC §5)."""
    if sim.verlet is None or sim.verlet.n == 0:
        return np.zeros((0, 2), np.int64)
    touching = sim.pair_overlap > 0
    bi = sim.elem_body[sim.verlet.pair_i[touching]]
    bj = sim.elem_body[sim.verlet.pair_j[touching]]
    pairs = np.stack([np.minimum(bi, bj), np.maximum(bi, bj)], axis=1)
    return np.unique(pairs, axis=0) if pairs.size else pairs


def coordination_number(sim, exclude_rattlers=False) -> float:
    """Z = 2 N_c / N_p over bodies (SPEC §5); with ``exclude_rattlers`` bodies with < 2 contacts are dropped."""
    n = sim.n_bodies
    if n == 0:
        return 0.0
    pairs = body_contacts(sim)
    if not exclude_rattlers:
        return 2.0 * pairs.shape[0] / n
    keep = np.ones(n, bool)
    while True:  # removing a rattler can make its partner a rattler
        live = pairs[keep[pairs[:, 0]] & keep[pairs[:, 1]]] if pairs.size else pairs
        deg = np.bincount(live.ravel(), minlength=n) if live.size else np.zeros(n, np.int64)
        new_keep = keep & (deg >= 2)
        if (new_keep == keep).all():
            break
        keep = new_keep
    return 2.0 * live.shape[0] / keep.sum() if keep.sum() else 0.0


class SettleMonitor:
    """Quasi-static criterion (SPEC §5/§6.1): KE/PE below ``threshold`` with constant Z.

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
