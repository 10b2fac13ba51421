"""What every contact law shares: the parameter-row slots, the declaration types, small helpers.

A contact law (one module of this package) turns the values of a ``[[contacts]]`` entry into a
parameter row (float64 vector, slots ``P_*`` below, the slot ``P_MODEL`` holding the law's id),
and evaluates the normal force of one contact from that row. The tangential spring, its sliding
limit and rolling friction are the same for every law (``pardem.contact.forces``); a law supplies
the numbers they need: the friction base, the tangential stiffness and the tangential dashpot.

Units are SI: stiffness N/m (N/m^n for EEPA with exponent n), forces N, moduli Pa, radii m,
masses kg. Sign conventions: overlap δ > 0 in contact (m), v_n = dδ/dt > 0 approaching (m/s),
normal force > 0 repulsive (N).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from numba import njit

# --- parameter-row slots (a law uses the ones it declares in its row builder) ---------------
P_MODEL = 0        # law id (``ContactLaw.model_id``)
P_MU = 1           # sliding friction coefficient (-), every law
P_MU_ROLL = 2      # rolling friction coefficient (-), every law
P_DAMP = 3         # linear/EEPA: 2|ln e|/sqrt(ln^2 e + pi^2) so beta = P_DAMP*sqrt(m* k)
P_K1 = 4           # linear k_n / EEPA k1 (N/m^n)
P_KT = 5           # tangential stiffness k_t (N/m); Hertz: unused (S_t from G*)
P_K2 = 6           # EEPA unloading stiffness k2 (N/m^n)
P_F0 = 7           # EEPA constant adhesion f0 <= 0 (N)
P_KADH = 8         # EEPA adhesion stiffness kadh (N/m^chi)
P_N = 9            # EEPA loading exponent n
P_CHI = 10         # EEPA adhesive-branch exponent chi
P_FRICTION_LIMIT = 11  # FRICTION_ADHESIVE or FRICTION_COULOMB
P_ESTAR = 12       # Hertz effective Young's modulus E* (Pa)
P_GSTAR = 13       # Hertz effective shear modulus G* (Pa)
P_HERTZ_BETA = 14  # Hertz ln e / sqrt(ln^2 e + pi^2) (<= 0)
P_GAMMA_N = 15     # linear: extra viscous damping per unit m* (1/s), LAMMPS-style
P_GAMMA_T = 16     # linear: tangential viscous damping per unit m* (1/s)
P_LAW = 17         # first of the N_LAW_SLOTS slots a law names for itself in its own module (P_LAW + k)
N_LAW_SLOTS = 4
N_PARAMS = P_LAW + N_LAW_SLOTS

FRICTION_ADHESIVE = 0   # |f_t| <= mu |f_hys + kadh d^chi - f0|  (EEPA default)
FRICTION_COULOMB = 1    # |f_t| <= mu |f_n|

NO_BRANCH = -1          # the branch a law without branches reports


@dataclass(frozen=True)
class Param:
    """One parameter of a law as a scene file spells it.

    ``default``: ``REQUIRED``, ``None`` (optional, no default) or a value. ``rule``: ``">0"``,
    ``">=0"``, ``"<=0"`` (finite numbers), a tuple of allowed strings, or None (any number).
    ``scaling`` (coarse graining, ``pardem.scaling``): ``"stiffness"`` (× s with
    ``scale_stiffness``), ``"adhesion"`` (× s^p with ``scale_adhesion``), ``"adhesion_energy"``
    (× s^(p−1) with ``scale_adhesion``: a work of adhesion, whose pull-off force ∝ W R* then scales
    as s^p) or None (unchanged)."""
    name: str
    unit: str
    default: Any
    rule: Any
    doc: str
    scaling: str | None = None


REQUIRED = object()     # Param.default of a required value


@dataclass(frozen=True)
class ContactLaw:
    """The declaration of one contact law (see ARCHITECTURE.md, "Adding a contact law").

    Python side: ``name`` (the scene file's ``model``), ``model_id`` (its row's P_MODEL),
    ``params`` (scene-file keys, :class:`Param`), ``history`` (names of the law's own history
    fields after the shared tangential spring: at most one, stored in ``HIST_STATE``),
    ``check(values)`` (cross-parameter rule: an error text ``"key: rule"`` or None),
    ``row(values, materials)`` (parameter row of a validated entry), ``stiffness(row)`` (largest
    spring stiffness for T_c, N/m; 0 when the law's T_c is the materials' Rayleigh time,
    ``rayleigh_time``), ``needs_moduli`` (its materials need a Young's or shear modulus),
    ``curve_keys`` (required set, optional dict of ``pardem curve``) and ``curve_row(values)``,
    ``reach(row, r_max)`` (how far beyond contact a contact of this row can act, m, for spheres of
    radius up to r_max: 0 = only while δ > 0; the pair list and the ghost layer add it; a wall
    contact acts only while δ > 0, the wall kernels report no gap), ``plastic_overlap(row, state, R*)`` (the plastic overlap, m, a state stands for, reported
    by ``pardem curve``; None: the state is δ_p^n with n = row[P_N]).

    Compiled side (``@njit(inline="always")``): ``prepare(row) -> consts`` (a namedtuple of
    class ``consts``, float64 fields, the law's hoisted constants; the first two are ``mu`` and
    ``mu_r``), ``normal(c, δ, v_n, m*, √m*, R*, state) -> (f_n, friction_base, k_t, new_state,
    branch)`` and ``tangential_damping(c, k_t, m*, √m*) -> β_t`` (N s/m); a law with a reach also
    ``beyond(c, δ, R*, state) -> bool``: does a contact at δ <= 0 with this stored state still act
    (e.g. JKR's neck)? Without it a contact acts only while δ > 0.

    Energy audit (``pardem.energy``; every law provides both): ``normal_dissipation(c, δ, Δδ, v_n,
    m*, √m*, R*, state_old, state_new) -> (dashpot J, plastic J)``, the energy the normal dashpot
    and the law's state change dissipated over one step in which δ grew by Δδ = v_n Δt (m) and the
    state went from state_old to state_new (no state: plastic 0.0); ``stored_energy(c, δ, R*,
    state) -> (U J, k_t N/m)``, the energy held by the normal spring at δ and state (adhesion
    included: the δ-integral of the law's spring force along its current branch) and the
    tangential stiffness the shared spring's energy |f_t|²/(2 k_t) is stored with."""
    name: str
    model_id: int
    params: tuple
    history: tuple
    consts: type
    prepare: Callable
    normal: Callable
    tangential_damping: Callable
    row: Callable
    stiffness: Callable
    curve_keys: tuple
    curve_row: Callable
    check: Callable = field(default=lambda values: None)
    rayleigh_time: bool = False
    needs_moduli: bool = False
    reach: Callable = field(default=lambda row, r_max: 0.0)
    beyond: Callable | None = None
    plastic_overlap: Callable | None = None
    normal_dissipation: Callable | None = None
    stored_energy: Callable | None = None

    def schema(self) -> dict:
        """Scene-file keys of the law as ``config`` schema entries {key: (kind, default)}."""
        out = {}
        for p in self.params:
            kind = "str" if isinstance(p.rule, tuple) else "num"
            out[p.name] = (kind, p.default)
        return out

    def needs_history(self, row) -> bool:
        """Does a contact with this row keep history (a tangential spring or a law state)?"""
        return row[P_MU] > 0 or bool(self.history)

    def marker(self):
        """A consts value of the law's type (values unused): names the law in a set of laws."""
        return self.consts(*([0.0] * len(self.consts._fields)))


def damping_factor(restitution: float) -> float:
    """Return 2|ln e|/sqrt(ln^2 e + pi^2), so that beta = factor*sqrt(m* k) (docs/physics.md §2.1).

    e = 1 gives 0 (no damping)."""
    if restitution >= 1.0:
        return 0.0
    le = math.log(restitution)
    return 2.0 * abs(le) / math.sqrt(le * le + math.pi * math.pi)


def shear_to_young(G, nu):
    """Young's modulus E = 2 G (1 + nu) of an isotropic solid (Pa)."""
    return 2.0 * G * (1.0 + nu)


def youngs_modulus(mat: dict) -> float:
    """Young's modulus (Pa) of a ``[materials.NAME]`` table (from ``shear_modulus`` when not given)."""
    if "youngs_modulus" in mat:
        return mat["youngs_modulus"]
    return shear_to_young(mat["shear_modulus"], mat["poisson_ratio"])


@njit(cache=True)
def _pow(x, e):
    if e == 1.0:
        return x
    return x ** e
