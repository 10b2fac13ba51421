"""Contact laws as plug-ins: the registry and the compiled dispatch the force loops call.

Each law is one module of this package declaring a :class:`~pardem.contact.laws.base.ContactLaw`
(``LAW``); :data:`LAWS` lists them, one line per law. Everything else reads the declarations:
the scene-file schema and its range checks (``pardem.config``), the parameter rows
(``pardem.scene.contact_row``), coarse graining (``pardem.scaling``), T_c (``engine``),
``pardem curve``, and the pair and wall loops (``pardem.contact.forces``).

The loops are written once and take a *law selector* as their first argument; Numba compiles
one loop per selector type, so a scene compiles only the laws it uses:

* a law's consts (``law.prepare(row)``, a namedtuple): every contact uses that one row, its
  constants hoisted out of the loop;
* a tuple of laws' markers (:func:`selector`): each contact reads its row from ``params`` and
  the law by the row's id, among the laws of the tuple only.

:func:`contact_normal`, :func:`contact_tangential_damping`, :func:`contact_mu`,
:func:`contact_mu_roll` and :func:`contact_row_index` resolve the selector at compile time
(``numba.extending.overload``) into the law's own ``@njit(inline="always")`` functions.
"""
from __future__ import annotations

from importlib import import_module

import numpy as np
from numba import types
from numba.extending import overload

from pardem.contact.laws.base import P_MODEL, P_MU, P_MU_ROLL, ContactLaw

LAWS: tuple[ContactLaw, ...] = tuple(import_module(f"{__name__}.{module}").LAW for module in (
    "linear",
    "hertz_mindlin",
    "eepa",
    "jkr",
    "dmt",
    "linear_plastic",
))

BY_NAME = {law.name: law for law in LAWS}
BY_ID = {law.model_id: law for law in LAWS}
_BY_CONSTS = {law.consts: law for law in LAWS}
assert len(BY_NAME) == len(BY_ID) == len(_BY_CONSTS) == len(LAWS), "law names, ids and consts must be unique"


class UnknownLawError(ValueError):
    """A parameter row names no registered law (never run as another law's row)."""


def law_of_row(row) -> ContactLaw:
    """The law a parameter row belongs to; :class:`UnknownLawError` for an id no law declares."""
    law = BY_ID.get(int(row[P_MODEL]))
    if law is None:
        raise UnknownLawError(f"parameter row: contact law id {row[P_MODEL]:g} is not registered "
                              f"(known: {', '.join(f'{k} {v.name}' for k, v in BY_ID.items())})")
    return law


def selector(rows, hoist: bool):
    """The law selector of the force loops for the parameter rows a loop meets.

    ``hoist`` and every row equal: that row's consts (the hoisted loop); otherwise the tuple of
    markers of the laws present, in registry order (rows read per contact)."""
    rows = [np.asarray(r) for r in rows]
    if hoist and rows and all(np.array_equal(r, rows[0]) for r in rows):
        return law_of_row(rows[0]).prepare(rows[0])
    ids = {law_of_row(r).model_id for r in rows}
    present = tuple(law.marker() for law in LAWS if law.model_id in ids)
    return present if present else (LAWS[0].marker(),)


def _single(sel):
    return isinstance(sel, types.BaseNamedTuple) and sel.instance_class in _BY_CONSTS


def _laws_of(sel):
    return [_BY_CONSTS[t.instance_class] for t in sel.types]


def _per_row(name, args, body):
    """Compiled per-row dispatch over the laws of a selector tuple: ``body(q)`` is the expression
    for law number q (its functions bound as ``prep{q}``, ``fn{q}``), chosen by the row's id."""
    def build(laws):
        env = {}
        lines = [f"def {name}({args}):", "    m = int(params[r, 0])"]
        for q, law in enumerate(laws):
            env[f"prep{q}"] = law.prepare
            env[f"normal{q}"] = law.normal
            env[f"tdamp{q}"] = law.tangential_damping
            env[f"beyond{q}"] = law.beyond
            env[f"ndiss{q}"] = law.normal_dissipation
            env[f"stored{q}"] = law.stored_energy
            test = "if" if q == 0 else "elif"
            if q < len(laws) - 1:
                lines.append(f"    {test} m == {law.model_id}:")
                lines.append(f"        return {body(q)}")
            else:
                lines.append(f"    return {body(q)}" if q == 0 else f"    else:\n        return {body(q)}")
        exec("\n".join(lines), env)          # noqa: S102 (generated from the registry, no user input)
        return env[name]
    return build


def contact_normal(sel, params, r, delta, vn, m_eff, sqrt_m, r_eff, state):
    """(f_n, friction base, k_t, new state, branch) of one contact (see ContactLaw.normal)."""


def contact_tangential_damping(sel, params, r, k_t, m_eff, sqrt_m):
    """Tangential dashpot β_t (N s/m) of one sticking contact."""


def contact_mu(sel, params, r):
    """Sliding friction coefficient of the contact's row."""


def contact_mu_roll(sel, params, r):
    """Rolling friction coefficient of the contact's row."""


def contact_row_index(sel, mat_row, a, b):
    """Row of ``params`` for materials a, b (0 and no lookup when the selector is one row)."""


def contact_reaches(sel):
    """Does any law of the selector act beyond contact (a compile-time constant)?"""


def contact_beyond(sel, params, r, delta, r_eff, state):
    """Does a contact at overlap δ <= 0 (m) with stored ``state`` still act (ContactLaw.beyond)?
    False for every law without a reach."""


def contact_normal_dissipation(sel, params, r, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    """(dashpot J, plastic J) dissipated by one contact's normal law over a step (ContactLaw.normal_dissipation)."""


def contact_stored_energy(sel, params, r, delta, r_eff, state):
    """(normal-spring energy J, k_t N/m) of one contact (ContactLaw.stored_energy)."""


def _reaches(law):
    return law.beyond is not None


_NORMAL_ARGS = "sel, params, r, delta, vn, m_eff, sqrt_m, r_eff, state"
_build_normal = _per_row("impl", _NORMAL_ARGS,
                         lambda q: f"normal{q}(prep{q}(params[r]), delta, vn, m_eff, sqrt_m, r_eff, state)")
_build_tdamp = _per_row("impl", "sel, params, r, k_t, m_eff, sqrt_m",
                        lambda q: f"tdamp{q}(prep{q}(params[r]), k_t, m_eff, sqrt_m)")


def _build_beyond(laws):
    return _per_row("impl", "sel, params, r, delta, r_eff, state",
                    lambda q: f"beyond{q}(prep{q}(params[r]), delta, r_eff, state)" if _reaches(laws[q])
                    else "False")(laws)


@overload(contact_normal, inline="always")
def _ol_normal(sel, params, r, delta, vn, m_eff, sqrt_m, r_eff, state):
    if _single(sel):
        normal = _BY_CONSTS[sel.instance_class].normal

        def impl(sel, params, r, delta, vn, m_eff, sqrt_m, r_eff, state):
            return normal(sel, delta, vn, m_eff, sqrt_m, r_eff, state)
        return impl
    if isinstance(sel, types.BaseTuple):
        return _build_normal(_laws_of(sel))


@overload(contact_tangential_damping, inline="always")
def _ol_tdamp(sel, params, r, k_t, m_eff, sqrt_m):
    if _single(sel):
        tdamp = _BY_CONSTS[sel.instance_class].tangential_damping

        def impl(sel, params, r, k_t, m_eff, sqrt_m):
            return tdamp(sel, k_t, m_eff, sqrt_m)
        return impl
    if isinstance(sel, types.BaseTuple):
        return _build_tdamp(_laws_of(sel))


@overload(contact_mu, inline="always")
def _ol_mu(sel, params, r):
    if _single(sel):
        return lambda sel, params, r: sel.mu
    return lambda sel, params, r: params[r, P_MU]


@overload(contact_mu_roll, inline="always")
def _ol_mu_roll(sel, params, r):
    if _single(sel):
        return lambda sel, params, r: sel.mu_r
    return lambda sel, params, r: params[r, P_MU_ROLL]


@overload(contact_row_index, inline="always")
def _ol_row_index(sel, mat_row, a, b):
    if _single(sel):
        return lambda sel, mat_row, a, b: 0
    return lambda sel, mat_row, a, b: mat_row[a, b]


@overload(contact_reaches, inline="always")
def _ol_reaches(sel):
    laws = [_BY_CONSTS[sel.instance_class]] if _single(sel) else _laws_of(sel)
    if any(_reaches(law) for law in laws):
        return lambda sel: True
    return lambda sel: False


@overload(contact_beyond, inline="always")
def _ol_beyond(sel, params, r, delta, r_eff, state):
    if _single(sel):
        law = _BY_CONSTS[sel.instance_class]
        if not _reaches(law):
            return lambda sel, params, r, delta, r_eff, state: False
        beyond = law.beyond

        def impl(sel, params, r, delta, r_eff, state):
            return beyond(sel, delta, r_eff, state)
        return impl
    if isinstance(sel, types.BaseTuple):
        if not any(_reaches(law) for law in _laws_of(sel)):
            return lambda sel, params, r, delta, r_eff, state: False
        return _build_beyond(_laws_of(sel))


_DISS_ARGS = "sel, params, r, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new"
_build_dissipation = _per_row("impl", _DISS_ARGS, lambda q: f"ndiss{q}(prep{q}(params[r]), delta, ddelta, vn, m_eff, "
                                                            f"sqrt_m, r_eff, state_old, state_new)")
_build_stored = _per_row("impl", "sel, params, r, delta, r_eff, state",
                         lambda q: f"stored{q}(prep{q}(params[r]), delta, r_eff, state)")


@overload(contact_normal_dissipation, inline="always")
def _ol_dissipation(sel, params, r, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
    if _single(sel):
        diss = _BY_CONSTS[sel.instance_class].normal_dissipation

        def impl(sel, params, r, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new):
            return diss(sel, delta, ddelta, vn, m_eff, sqrt_m, r_eff, state_old, state_new)
        return impl
    if isinstance(sel, types.BaseTuple):
        return _build_dissipation(_laws_of(sel))


@overload(contact_stored_energy, inline="always")
def _ol_stored(sel, params, r, delta, r_eff, state):
    if _single(sel):
        stored = _BY_CONSTS[sel.instance_class].stored_energy

        def impl(sel, params, r, delta, r_eff, state):
            return stored(sel, delta, r_eff, state)
        return impl
    if isinstance(sel, types.BaseTuple):
        return _build_stored(_laws_of(sel))
