"""The serial DEM engine: body store, step pipeline, walls, checks (SPEC §1–3, §5).

:class:`Simulation` owns the struct-of-arrays state and runs the step
pipeline of ARCHITECTURE.md:

1. first half-kick (v, L) and ω from L; drift of positions and orientations;
   walls advance by their motion laws;
2. member-sphere positions from the bodies; if any sphere moved more than half
   the skin: wrap periodic bodies into the box, rebuild the Verlet list and
   remap the contact history by global id;
3. forces: gravity, particle–particle pairs, particle–wall contacts;
4. second half-kick;
5. checks (NaN, overlap bound, kinetic-energy blow-up) and callbacks.

Kernels (pardem.contact, pardem.integrate, pardem.neighbor) are pure Numba
functions over these arrays; this module holds the Python-side bookkeeping.
Bodies are kept in global-id order; element (member sphere) global ids are
``body_gid * MAX_MEMBERS + member``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from pardem.contact.forces import (N_STATS, STAT_CONTACTS, STAT_MAX_OVERLAP_RATIO, add_gravity,
                                   empty_history, pair_forces, wall_forces)
from pardem.contact.models import (EEPA, HERTZ, LINEAR, P_K1, P_K2, P_KT, P_MODEL, P_MU,
                                   N_PARAMS)
from pardem.integrate.verlet import angular_velocity, drift, kick, place_elements
from pardem.neighbor.verlet import VerletList
from pardem.particles.shapes import ClumpTemplate
from pardem.walls.geometry import WALL_GEOM_SIZE
from pardem.walls.walls import Wall

MAX_MEMBERS = 16


class InstabilityError(RuntimeError):
    """The integration became unstable (SPEC §3): NaN, excessive overlap or energy blow-up."""


class SceneError(ValueError):
    """A scene that cannot run (bad parameters, missing contact model, ...)."""


@dataclass
class Material:
    """A material: density (kg/m³); Young's modulus (Pa) and Poisson ratio for Hertz."""

    name: str
    index: int
    density: float
    youngs_modulus: float = math.nan
    poisson_ratio: float = 0.25


class Simulation:
    """A DEM scene on one rank.

    Parameters: ``box_lo``, ``box_hi`` (m): the simulation box (bounds the
    neighbour grid; the extent of periodic axes); ``periodic``: three bools;
    ``gravity`` (m/s²); ``skin`` (m, default 0.1 × largest sphere diameter,
    set at the first step when None); ``max_overlap_fraction``: overlap/radius
    above which the run stops as unstable; ``seed`` for insertion.
    """

    def __init__(self, box_lo, box_hi, periodic=(False, False, False), gravity=(0.0, 0.0, -9.81),
                 skin=None, max_overlap_fraction=0.5, seed=0, energy_blowup_factor=1e6):
        self.box_lo = np.asarray(box_lo, dtype=float)
        self.box_hi = np.asarray(box_hi, dtype=float)
        if np.any(self.box_hi <= self.box_lo):
            raise SceneError("domain: box_hi must exceed box_lo on every axis")
        self.periodic = np.asarray(periodic, dtype=np.bool_)
        self.gravity = np.asarray(gravity, dtype=float)
        self.skin = skin
        self.max_overlap_fraction = float(max_overlap_fraction)
        self.energy_blowup_factor = float(energy_blowup_factor)
        self.rng = np.random.default_rng(seed)
        self.materials: dict[str, Material] = {}
        self._rows: dict[tuple[int, int], np.ndarray] = {}
        self.templates: list[ClumpTemplate] = []
        self.walls: list[Wall] = []
        self.time = 0.0
        self.step_count = 0
        self.dt = None
        self.rebuilds = 0
        self.wall_time_s = 0.0
        self._ready = False
        n0 = 0
        self.n_bodies = 0
        self.body_gid = np.zeros(n0, np.int64)
        self.body_template = np.zeros(n0, np.int32)
        self.body_material = np.zeros(n0, np.int32)
        self.body_pos = np.zeros((n0, 3))
        self.body_vel = np.zeros((n0, 3))
        self.body_angmom = np.zeros((n0, 3))
        self.body_omega = np.zeros((n0, 3))
        self.body_quat = np.zeros((n0, 4))
        self.body_force = np.zeros((n0, 3))
        self.body_torque = np.zeros((n0, 3))
        self.body_mass = np.zeros(n0)
        self.body_inv_mass = np.zeros(n0)
        self.body_inertia = np.zeros((n0, 3))
        self.body_inertia_scalar = np.zeros(n0)
        self.body_isotropic = np.zeros(n0, np.bool_)
        self.body_volume = np.zeros(n0)
        self.elem_body = np.zeros(n0, np.int64)
        self.elem_gid = np.zeros(n0, np.int64)
        self.elem_offset = np.zeros((n0, 3))
        self.elem_radius = np.zeros(n0)
        self.elem_material = np.zeros(n0, np.int32)
        self.elem_pos = np.zeros((n0, 3))
        self.next_gid = 0
        self.verlet: VerletList | None = None
        self.pair_history = None
        self.wall_history = None
        self.wall_force = np.zeros((0, 3))
        self.wall_contacts = np.zeros(0, np.int64)
        self._stats = np.zeros(N_STATS)
        self._lb = np.zeros(3)

    # ------------------------------------------------------------------ scene
    def add_material(self, name, density, youngs_modulus=math.nan, poisson_ratio=0.25) -> int:
        """Register a material (density kg/m³; E Pa, ν for Hertz contacts); returns its index."""
        if name in self.materials:
            raise SceneError(f"material '{name}' defined twice")
        if not density > 0:
            raise SceneError(f"material '{name}': density must be > 0, got {density}")
        m = Material(name, len(self.materials), float(density), float(youngs_modulus), float(poisson_ratio))
        self.materials[name] = m
        return m.index

    def set_contact(self, material_a: str, material_b: str, row: np.ndarray):
        """Use parameter row ``row`` (pardem.contact.models) for contacts between two materials."""
        ia = self.materials[material_a].index
        ib = self.materials[material_b].index
        row = np.asarray(row, dtype=float)
        if row.shape != (N_PARAMS,):
            raise SceneError("contact parameter row has the wrong length")
        self._rows[(ia, ib)] = row
        self._rows[(ib, ia)] = row
        self._ready = False

    def add_bodies(self, template: ClumpTemplate, material: str, com, quat=None, vel=None,
                   omega=None, scales=None) -> np.ndarray:
        """Append bodies of ``template`` (scaled per body by ``scales``) at centres ``com`` (m).

        Returns their global ids (consecutive, increasing)."""
        com = np.atleast_2d(np.asarray(com, dtype=float))
        n = com.shape[0]
        if material not in self.materials:
            raise SceneError(f"unknown material '{material}'")
        if template.n_spheres > MAX_MEMBERS:
            raise SceneError(f"template '{template.name}' has more than {MAX_MEMBERS} spheres")
        mat = self.materials[material]
        quat = np.tile([1.0, 0, 0, 0], (n, 1)) if quat is None else np.asarray(quat, float).reshape(n, 4)
        vel = np.zeros((n, 3)) if vel is None else np.broadcast_to(np.asarray(vel, float), (n, 3))
        omega = np.zeros((n, 3)) if omega is None else np.broadcast_to(np.asarray(omega, float), (n, 3))
        scales = np.ones(n) if scales is None else np.asarray(scales, float).reshape(n)
        tid = next((k for k, t in enumerate(self.templates) if t is template), None)
        if tid is None:
            self.templates.append(template)
            tid = len(self.templates) - 1
        gids = np.arange(self.next_gid, self.next_gid + n, dtype=np.int64)
        self.next_gid += n
        mass = template.volume * scales**3 * mat.density
        inertia = template.inertia_unit_density[None, :] * scales[:, None] ** 5 * mat.density
        isotropic = template.n_spheres == 1
        b0 = self.n_bodies

        def cat(a, b):
            return np.concatenate([a, np.asarray(b, dtype=a.dtype)])

        self.body_gid = cat(self.body_gid, gids)
        self.body_template = cat(self.body_template, np.full(n, tid))
        self.body_material = cat(self.body_material, np.full(n, mat.index))
        self.body_pos = cat(self.body_pos, com)
        self.body_vel = cat(self.body_vel, vel)
        self.body_quat = cat(self.body_quat, quat / np.linalg.norm(quat, axis=1)[:, None])
        self.body_force = cat(self.body_force, np.zeros((n, 3)))
        self.body_torque = cat(self.body_torque, np.zeros((n, 3)))
        self.body_mass = cat(self.body_mass, mass)
        self.body_inv_mass = cat(self.body_inv_mass, 1.0 / mass)
        self.body_inertia = cat(self.body_inertia, inertia)
        self.body_inertia_scalar = cat(self.body_inertia_scalar, inertia.min(axis=1))
        self.body_isotropic = cat(self.body_isotropic, np.full(n, isotropic))
        self.body_volume = cat(self.body_volume, template.volume * scales**3)
        # angular momentum from omega: L = R I R^T omega
        ang = np.zeros((n, 3))
        from pardem.particles.quaternion import quats_to_matrices
        rot = quats_to_matrices(self.body_quat[b0:])
        for k in range(n):
            ang[k] = rot[k] @ (inertia[k] * (rot[k].T @ omega[k]))
        self.body_angmom = cat(self.body_angmom, ang)
        self.body_omega = cat(self.body_omega, omega)
        k = template.n_spheres
        self.elem_body = cat(self.elem_body, np.repeat(np.arange(b0, b0 + n), k))
        self.elem_gid = cat(self.elem_gid, (gids[:, None] * MAX_MEMBERS + np.arange(k)[None, :]).ravel())
        self.elem_offset = cat(self.elem_offset, (template.offsets[None, :, :] * scales[:, None, None]).reshape(-1, 3))
        self.elem_radius = cat(self.elem_radius, (template.radii[None, :] * scales[:, None]).ravel())
        self.elem_material = cat(self.elem_material, np.full(n * k, mat.index))
        self.elem_pos = cat(self.elem_pos, np.zeros((n * k, 3)))
        self.n_bodies += n
        if self.wall_history is not None and self.wall_history.shape[2] > 0:
            extra = np.zeros((n * k,) + self.wall_history.shape[1:])
            self.wall_history = np.concatenate([self.wall_history, extra])
        place_elements(self.body_pos, self.body_quat, self.elem_body, self.elem_offset, self.elem_pos)
        self._needs_rebuild = True
        self._ready = self._ready and True
        self._forces_valid = False
        return gids

    def remove_bodies(self, mask: np.ndarray):
        """Remove the bodies where ``mask`` is True (e.g. discharged through an orifice)."""
        keep = ~np.asarray(mask, dtype=bool)
        if keep.all():
            return
        keep_e = keep[self.elem_body]
        new_index = np.cumsum(keep) - 1
        for name in ("gid", "template", "material", "pos", "vel", "angmom", "omega", "quat", "force", "torque",
                     "mass", "inv_mass", "inertia", "inertia_scalar", "isotropic", "volume"):
            setattr(self, "body_" + name, getattr(self, "body_" + name)[keep])
        self.elem_body = new_index[self.elem_body[keep_e]]
        for name in ("gid", "offset", "radius", "material", "pos"):
            setattr(self, "elem_" + name, getattr(self, "elem_" + name)[keep_e])
        if self.wall_history is not None:
            self.wall_history = self.wall_history[keep_e]
        self.n_bodies = int(keep.sum())
        self._needs_rebuild = True

    def add_wall(self, wall: Wall) -> int:
        """Add a wall; returns its index (order of the wall-force arrays)."""
        if wall.material not in self.materials:
            raise SceneError(f"wall '{wall.name}': unknown material '{wall.material}'")
        self.walls.append(wall)
        self._ready = False
        return len(self.walls) - 1

    def wall_index(self, name: str) -> int:
        for k, w in enumerate(self.walls):
            if w.name == name:
                return k
        raise KeyError(f"no wall named '{name}'")

    # -------------------------------------------------------------- set-up
    def _contact_table(self):
        nm = len(self.materials)
        used_mats = set(np.unique(self.body_material).tolist())
        wall_mats = {self.materials[w.material].index for w in self.walls}
        rows = []
        table = np.full((nm, nm), -1, dtype=np.int64)
        for (a, b), row in sorted(self._rows.items()):
            if table[a, b] < 0:
                rows.append(row)
                table[a, b] = len(rows) - 1
                table[b, a] = len(rows) - 1
        names = {m.index: m.name for m in self.materials.values()}
        for a in used_mats:
            for b in used_mats | wall_mats:
                if table[a, b] < 0:
                    raise SceneError(f"no contact model for materials '{names[a]}' and '{names[b]}'")
        params = np.array(rows) if rows else np.zeros((1, N_PARAMS))
        return table, params

    def _used_rows(self, pp: bool):
        """Parameter rows of the material pairs actually present (particle–particle or –wall)."""
        used = set(np.unique(self.body_material).tolist())
        if pp:
            pairs = {(a, b) for a in used for b in used}
        else:
            pairs = {(a, self.materials[w.material].index) for a in used for w in self.walls}
        return [self.params[self.mat_row[a, b]] for a, b in pairs if self.mat_row[a, b] >= 0]

    @staticmethod
    def _needs_history(rows) -> bool:
        return any(r[P_MU] > 0 or int(r[P_MODEL]) == EEPA for r in rows)

    def critical_time_step(self) -> float:
        """T_c (s) of SPEC §3: √(m_min/k_max) for spring models; Rayleigh time for Hertz."""
        self._prepare_tables()
        if self.n_bodies == 0:
            raise SceneError("critical time step needs at least one body")
        m_min = float(self.body_mass.min())
        rows = self._used_rows(True) + self._used_rows(False)
        k_max = 0.0
        t_c = math.inf
        for r in rows:
            model = int(r[P_MODEL])
            if model in (LINEAR, EEPA):
                k_max = max(k_max, r[P_K1], r[P_K2] if model == EEPA else 0.0, r[P_KT])
            elif model == HERTZ:
                for mat in self.materials.values():
                    if mat.index in set(np.unique(self.body_material).tolist()) and not math.isnan(mat.youngs_modulus):
                        nu = mat.poisson_ratio
                        g = mat.youngs_modulus / (2 * (1 + nu))
                        r_min = float(self.elem_radius.min())
                        t_c = min(t_c, math.pi * r_min * math.sqrt(mat.density / g) / (0.1631 * nu + 0.8766))
        if k_max > 0:
            t_c = min(t_c, math.sqrt(m_min / k_max))
        if not math.isfinite(t_c):
            raise SceneError("cannot estimate the critical time step: no stiffness in the scene")
        return t_c

    def set_time_step(self, dt=None, fraction=None):
        """Δt in seconds, or as a fraction of T_c (SPEC §3). Returns (dt, dt/T_c)."""
        t_c = self.critical_time_step()
        if (dt is None) == (fraction is None):
            raise SceneError("time step: give exactly one of dt (s) or fraction (of T_c)")
        self.dt = float(dt) if dt is not None else float(fraction) * t_c
        if not self.dt > 0:
            raise SceneError(f"time step must be > 0, got {self.dt}")
        self.dt_fraction = self.dt / t_c
        return self.dt, self.dt_fraction

    def _prepare_tables(self):
        if self._ready:
            return
        self.mat_row, self.params = self._contact_table()
        w = len(self.walls)
        self.wall_type = np.array([wl.type_id for wl in self.walls], dtype=np.int64)
        self.wall_geom = np.array([wl.geom_vector() for wl in self.walls]).reshape(w, WALL_GEOM_SIZE)
        if not hasattr(self, "wall_shift") or self.wall_shift.shape[0] != w:
            old = getattr(self, "wall_shift", np.zeros((0, 3)))
            self.wall_shift = np.zeros((w, 3))
            self.wall_shift[: old.shape[0]] = old[:w]
        self.wall_vel = np.zeros((w, 3))
        self.wall_active = np.array([wl.active for wl in self.walls], dtype=np.bool_)
        self.wall_material = np.array([self.materials[wl.material].index for wl in self.walls], dtype=np.int64)
        self.wall_force = np.zeros((w, 3))
        self.wall_contacts = np.zeros(w, np.int64)
        self.uses_pair_history = self._needs_history(self._used_rows(True))
        self.uses_wall_history = self._needs_history(self._used_rows(False))
        m = self.elem_pos.shape[0]
        cols = 4 if self.uses_wall_history else 0
        if self.wall_history is None or self.wall_history.shape[1:] != (w, cols):
            self.wall_history = np.zeros((m, w, cols))
        if self.pair_history is None:
            self.pair_history = empty_history(0, self.uses_pair_history)
        if self.skin is None:
            self.skin = 0.1 * 2.0 * float(self.elem_radius.max()) if self.elem_radius.size else 0.0
        if self.verlet is None:
            self.verlet = VerletList(self.skin)
        self._ready = True
        self._needs_rebuild = True
        self._forces_valid = False

    # ------------------------------------------------------------ pipeline
    def _rebuild(self):
        box_len = self.box_hi - self.box_lo
        if self.periodic.any():
            for ax in np.nonzero(self.periodic)[0]:
                self.body_pos[:, ax] = self.box_lo[ax] + np.mod(self.body_pos[:, ax] - self.box_lo[ax], box_len[ax])
            place_elements(self.body_pos, self.body_quat, self.elem_body, self.elem_offset, self.elem_pos)
        old_i, old_j = self.verlet.key_i, self.verlet.key_j
        old_hist = self.pair_history
        self.verlet.build(self.elem_pos, self.elem_radius, self.elem_body, self.elem_gid,
                          self.box_lo, self.box_hi, self.periodic)
        n = self.verlet.n
        new_hist = empty_history(n, self.uses_pair_history)
        if new_hist.shape[1] > 0 and old_hist.shape[0] > 0 and old_hist.shape[1] == new_hist.shape[1]:
            from pardem.neighbor.verlet import remap_history
            remap_history(old_i, old_j, old_hist, self.verlet.key_i, self.verlet.key_j, new_hist)
        self.pair_history = new_hist
        self.pair_overlap = np.zeros(n)
        self.pair_fn = np.zeros(n)
        self.rebuilds += 1
        self._needs_rebuild = False

    def _compute_forces(self):
        if self._needs_rebuild or self.verlet.needs_rebuild(self.elem_pos):
            self._rebuild()
        self.body_force[:] = 0.0
        self.body_torque[:] = 0.0
        self.wall_force[:] = 0.0
        self.wall_contacts[:] = 0
        self._stats[:] = 0.0
        add_gravity(self.body_force, self.body_mass, self.gravity[0], self.gravity[1], self.gravity[2])
        v = self.verlet
        pair_forces(v.pair_i, v.pair_j, v.pair_shift, v.n, self.box_hi - self.box_lo,
                    self.elem_pos, self.elem_radius, self.elem_body, self.elem_material,
                    self.body_pos, self.body_vel, self.body_omega, self.body_mass, self.body_inertia_scalar,
                    self.mat_row, self.params, self.pair_history, self.dt,
                    self.body_force, self.body_torque, self.pair_overlap, self.pair_fn, self._stats)
        if len(self.walls):
            wall_forces(self.elem_pos, self.elem_radius, self.elem_body, self.elem_material,
                        self.body_pos, self.body_vel, self.body_omega, self.body_mass, self.body_inertia_scalar,
                        self.wall_type, self.wall_geom, self.wall_shift, self.wall_vel, self.wall_active,
                        self.wall_material, self.mat_row, self.params, self.wall_history, self.dt,
                        self.body_force, self.body_torque, self.wall_force, self.wall_contacts, self._stats)
        self._forces_valid = True

    def setup(self):
        """Validate the scene and compute the initial forces (called by :meth:`run`)."""
        self._prepare_tables()
        if self.dt is None:
            self.set_time_step(fraction=0.1)
        self.wall_active = np.array([wl.active for wl in self.walls], dtype=np.bool_)
        if not self._forces_valid:
            place_elements(self.body_pos, self.body_quat, self.elem_body, self.elem_offset, self.elem_pos)
            angular_velocity(self.body_quat, self.body_angmom, self.body_inertia, self.body_isotropic,
                             self.body_omega, self.n_bodies)
            self._compute_forces()

    def step(self, n_steps: int = 1):
        """Advance ``n_steps`` velocity-Verlet steps (SPEC §3)."""
        self.setup()
        dt = self.dt
        h = 0.5 * dt
        nb = self.n_bodies
        t0 = time.perf_counter()
        for _ in range(n_steps):
            kick(self.body_vel, self.body_angmom, self.body_force, self.body_torque, self.body_inv_mass, h, nb)
            drift(self.body_pos, self.body_vel, self.body_quat, self.body_angmom, self.body_inertia,
                  self.body_isotropic, dt, nb, self._lb)
            angular_velocity(self.body_quat, self.body_angmom, self.body_inertia, self.body_isotropic,
                             self.body_omega, nb)
            for k, wall in enumerate(self.walls):
                v = wall.motion.velocity(self.time, dt, self.wall_shift[k], self.wall_force[k])
                self.wall_vel[k] = v
                self.wall_shift[k] += v * dt
            place_elements(self.body_pos, self.body_quat, self.elem_body, self.elem_offset, self.elem_pos)
            self._compute_forces()
            kick(self.body_vel, self.body_angmom, self.body_force, self.body_torque, self.body_inv_mass, h, nb)
            self.time += dt
            self.step_count += 1
            if self._stats[STAT_MAX_OVERLAP_RATIO] > self.max_overlap_fraction:
                self._raise_overlap()
            if self.step_count % 100 == 0:
                self.check_finite()
        angular_velocity(self.body_quat, self.body_angmom, self.body_inertia, self.body_isotropic,
                         self.body_omega, nb)
        self.wall_time_s += time.perf_counter() - t0

    def run(self, steps=None, until=None, callback=None, callback_interval=1000):
        """Run for ``steps`` steps or until simulated time ``until`` (s); ``callback(sim)`` every interval."""
        self.setup()
        if steps is None and until is None:
            raise SceneError("run: give steps or until")
        target = steps if steps is not None else int(math.ceil((until - self.time) / self.dt - 1e-9))
        done = 0
        while done < target:
            chunk = min(callback_interval, target - done)
            self.step(chunk)
            done += chunk
            self.check_energy()
            if callback is not None:
                if callback(self) is False:
                    break
        return self

    # --------------------------------------------------------------- checks
    def set_wall_active(self, name: str, active: bool):
        """Remove (deactivate) or restore a wall during a run."""
        k = self.wall_index(name)
        self.walls[k].active = bool(active)
        if self._ready:
            self.wall_active[k] = bool(active)

    def set_periodic(self, axis: int, periodic: bool):
        """Switch periodicity of an axis on or off during a run (forces a rebuild)."""
        self.periodic[axis] = bool(periodic)
        self._needs_rebuild = True

    def check_finite(self):
        bad = ~np.isfinite(self.body_pos).all(axis=1) | ~np.isfinite(self.body_vel).all(axis=1)
        if bad.any():
            b = int(np.argmax(bad))
            raise InstabilityError(f"unstable at step {self.step_count}: body {self.body_gid[b]} has a "
                                   f"non-finite position or velocity (NaN); reduce the time step "
                                   f"(now {self.dt_fraction:.3g} T_c)")

    def _raise_overlap(self):
        ratio = self.pair_overlap / np.minimum(self.elem_radius[self.verlet.pair_i],
                                               self.elem_radius[self.verlet.pair_j]) if self.verlet.n else np.zeros(1)
        if ratio.size and ratio.max() > self.max_overlap_fraction:
            k = int(np.argmax(ratio))
            b = self.body_gid[self.elem_body[self.verlet.pair_i[k]]]
            o = self.body_gid[self.elem_body[self.verlet.pair_j[k]]]
            what = f"bodies {b} and {o} overlap by {ratio[k]:.3g} of the radius"
        else:
            what = f"a body overlaps a wall by {self._stats[STAT_MAX_OVERLAP_RATIO]:.3g} of its radius"
        raise InstabilityError(f"unstable at step {self.step_count} (t = {self.time:.6g} s): {what} "
                               f"(limit {self.max_overlap_fraction}); reduce the time step "
                               f"(now {self.dt_fraction:.3g} T_c) or the loading rate")

    def check_energy(self):
        from pardem.measure import kinetic_energy
        ke = kinetic_energy(self)
        if not math.isfinite(ke):
            self.check_finite()
        scale = float(self.body_mass.sum()) * (float(np.linalg.norm(self.gravity)) * float(
            np.max(self.box_hi - self.box_lo)) + float(np.max(np.abs(self.wall_vel))) ** 2 if len(self.walls) else 0.0)
        ref = getattr(self, "_ke_ref", None)
        if ref is None or ke < ref:
            self._ke_ref = max(ke, 1e-300)
        if scale > 0 and ke > self.energy_blowup_factor * max(scale, self._ke_ref):
            v = np.einsum("ij,ij->i", self.body_vel, self.body_vel) * self.body_mass
            b = int(np.argmax(v))
            raise InstabilityError(f"unstable at step {self.step_count}: kinetic energy {ke:.3g} J blew up "
                                   f"(body {self.body_gid[b]} fastest); reduce the time step "
                                   f"(now {self.dt_fraction:.3g} T_c)")

    @property
    def contacts(self) -> int:
        return int(self._stats[STAT_CONTACTS])
