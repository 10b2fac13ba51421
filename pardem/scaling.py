"""Coarse-grained parameter scaling (docs/physics.md §4): particles s = R/R0 times larger.

Applied to a resolved configuration by :func:`apply` when it has a
``[scaling]`` table::

    [scaling]
    reference_radius = 0.002     # R0 (m): the radius the material parameters were calibrated for
    radius = 0.00375             # R (m): the coarse-grained radius
    adhesion_exponent = 2.0      # f0 scales as s^p (2: quadratic; 1 and 3 for comparison)
    scale_stiffness = true       # k1, k2, k_t, kadh (linear: kn, kt) scale as s
    scale_adhesion = true        # false: f0 unchanged (the study's "unscaled" and "stiffness only" runs)

Unchanged: density, friction, rolling friction, restitution, exponents.
Lengths of species (radius, diameter, clump spheres) scale by s; particle
counts of ``[[insert]]`` (and ``[uniaxial] count``) by s⁻³ so the sample
volume stays the same; an explicit ``dt`` in seconds scales by s (T_c ∝ s
when m ∝ s³ and k ∝ s), a ``dt_fraction`` needs nothing. Hertz–Mindlin
contacts keep their elastic moduli (their stiffness already grows with √(Rδ)).
The resolved parameters are what the run's ``config.resolved.toml`` records,
with the scaling table itself kept for reference.
"""
from __future__ import annotations

import copy
import math

from pardem.contact.laws import BY_NAME as CONTACT_LAWS
from pardem.schema import ConfigError, _check_table

SCALING = {"reference_radius": ("num", None), "radius": ("num", None), "adhesion_exponent": ("num", 2.0),
           "scale_stiffness": ("bool", True), "scale_adhesion": ("bool", True)}

def factor(table: dict) -> float:
    """Scale factor s = R / R0 of a validated ``[scaling]`` table."""
    return float(table["radius"]) / float(table["reference_radius"])


def check_table(table: dict) -> dict:
    """Validate a ``[scaling]`` table; returns it with defaults filled in."""
    t = _check_table(table, SCALING, "scaling")
    for key in ("reference_radius", "radius"):
        if key not in t:
            raise ConfigError(f"scaling.{key}: required value missing")
        if not (t[key] > 0 and math.isfinite(t[key])):
            raise ConfigError(f"scaling.{key}: must be a positive length (m), got {t[key]}")
    p = t["adhesion_exponent"]
    if not (isinstance(p, (int, float)) and p > 0 and math.isfinite(p)):
        raise ConfigError(f"scaling.adhesion_exponent: must be a positive number, got {p!r}")
    return t


def scale_contact(c: dict, s: float, p: float, scale_stiffness: bool, scale_adhesion: bool = True) -> dict:
    """One ``[[contacts]]`` entry scaled by the rules its law declares for each parameter
    (``Param.scaling``: "stiffness" × s, "adhesion" × s^p, "adhesion_energy" × s^(p−1), so that a
    pull-off force proportional to W R* scales as s^p; else unchanged; docs/physics.md §4)."""
    c = dict(c)
    for param in CONTACT_LAWS[c["model"]].params:
        value = c.get(param.name)
        if value is None:
            continue
        if param.scaling == "stiffness" and scale_stiffness:
            c[param.name] = value * s
        elif param.scaling == "adhesion" and scale_adhesion:
            c[param.name] = value * s**p
        elif param.scaling == "adhesion_energy" and scale_adhesion:     # a force per R*: W of JKR, DMT
            c[param.name] = value * s**(p - 1.0)
    return c


def apply(cfg: dict, min_particles_across: int = 4) -> dict:
    """Scale a resolved configuration by its ``[scaling]`` table (returns a new dict)."""
    table = check_table(cfg["scaling"])
    s = factor(table)
    p = table["adhesion_exponent"]
    out = copy.deepcopy(cfg)
    out["scaling"] = dict(table, factor=s)
    out["contacts"] = [scale_contact(c, s, p, table["scale_stiffness"], table["scale_adhesion"])
                       for c in cfg["contacts"]]
    largest = 0.0
    for name, sp in out["species"].items():
        for key in ("radius", "diameter"):
            if key in sp:
                sp[key] = sp[key] * s
        if "spheres" in sp:
            sp["spheres"] = [[x * s for x in sph] for sph in sp["spheres"]]
        size = sp.get("diameter", 2 * sp.get("radius", 0.0))
        if "spheres" in sp:
            size = max(2 * sph[3] for sph in sp["spheres"])
        largest = max(largest, size)
    for ins in out.get("insert", []):
        if "count" in ins:
            ins["count"] = max(1, int(round(ins["count"] * s**-3)))
    if "dt" in out["simulation"]:
        out["simulation"]["dt"] = out["simulation"]["dt"] * s
    if "domain" in out and largest > 0:
        extent = min(h - l for h, l in zip(out["domain"]["hi"], out["domain"]["lo"]))
        if extent < min_particles_across * largest:
            raise ConfigError(f"scaling.radius: scale factor {s:.3g} leaves {extent / largest:.1f} particles across the "
                              f"box's smallest dimension (< {min_particles_across}); use a smaller radius or a larger box")
    return out
