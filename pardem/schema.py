"""The rules a configuration table is checked by: kinds of values, required keys, defaults.

A schema maps each key of a table to ``(kind, default)``: ``kind`` names an entry of the kind
table (a number, a list of 3 numbers, a string, ...), ``default`` is :data:`REQ` for a required
key, None for an optional key without default, or the default value. :func:`_check_table`
checks one table against its schema and fills in the defaults; every error is a
:class:`ConfigError` of one line naming the key path and the rule. The schemas themselves live
with what they configure (:mod:`pardem.config`, :mod:`pardem.scaling`, the protocols); this module
imports nothing of pardem, so each of them can use it.
"""
from __future__ import annotations

import copy
import math


class ConfigError(ValueError):
    """Invalid configuration; the message names the key path and the rule."""


REQ = object()  # marker: required

_NUM = (int, float)


def _vec3(v):
    return isinstance(v, list) and len(v) == 3 and all(isinstance(x, _NUM) and not isinstance(x, bool) for x in v)


def _bool3(v):
    return isinstance(v, list) and len(v) == 3 and all(isinstance(x, bool) for x in v)


def _all_finite(v) -> bool:
    """True unless ``v`` (a number or nested lists) holds a nan or an infinity."""
    if isinstance(v, float):
        return math.isfinite(v)
    if isinstance(v, list):
        return all(_all_finite(x) for x in v)
    return True


# key: (type or predicate, default, rule text)
_T = {
    "num": (lambda v: isinstance(v, _NUM) and not isinstance(v, bool), "a number"),
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "vec3": (_vec3, "a list of 3 numbers"),
    "bool3": (_bool3, "a list of 3 booleans"),
    "pair": (lambda v: isinstance(v, list) and len(v) == 2 and all(isinstance(x, str) for x in v),
             "a list of 2 material names"),
    "num2": (lambda v: isinstance(v, list) and len(v) == 2 and all(isinstance(x, _NUM) for x in v),
             "a list of 2 numbers"),
    "range": (lambda v: isinstance(v, list) and len(v) == 2 and all(
        isinstance(x, _NUM) and not isinstance(x, bool) and not math.isnan(x) for x in v),
        "a list of 2 numbers [lo, hi] (-inf and inf allowed)"),
    "table": (lambda v: isinstance(v, dict), "a table"),
    "int3": (lambda v: isinstance(v, list) and len(v) == 3 and all(isinstance(x, int) and x >= 1 for x in v),
             "a list of 3 positive integers"),
    "points": (lambda v: isinstance(v, list) and all(_vec3(p) for p in v), "a list of [x, y, z] points"),
    "spheres": (lambda v: isinstance(v, list) and len(v) >= 1 and all(
        isinstance(p, list) and len(p) == 4 and all(isinstance(x, _NUM) for x in p) for p in v),
        "a list of [x, y, z, r] spheres"),
    "levels": (lambda v: isinstance(v, list) and len(v) >= 1 and all(
        isinstance(x, _NUM) and not isinstance(x, bool) and x > 0 for x in v),
        "a non-empty list of positive stresses (kPa)"),
}

#: Kinds whose numbers may be infinite; every other number of a config must be finite (no nan, no inf).
#: ``table`` values are checked by their own schema.
_INF_ALLOWED = ("range", "table")


_FLOAT_KINDS = ("num", "vec3", "num2")


def _as_float(v):
    """A number, or a list of numbers, as float(s)."""
    return [float(x) for x in v] if isinstance(v, list) else float(v)


def _check_table(data: dict, schema: dict, path: str) -> dict:
    """Validate keys of one table against a schema; return a copy with defaults filled in."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: must be a table")
    for key in data:
        if key not in schema:
            allowed = ", ".join(sorted(schema))
            raise ConfigError(f"{path}.{key}: unknown key (allowed: {allowed})")
    out = {}
    for key, (kind, default) in schema.items():
        full = f"{path}.{key}"
        if key in data:
            check, rule = _T[kind]
            if not check(data[key]):
                raise ConfigError(f"{full}: must be {rule}, got {data[key]!r}")
            if kind not in _INF_ALLOWED and not _all_finite(data[key]):
                raise ConfigError(f"{full}: must be finite (nan and inf are not allowed), got {data[key]!r}")
            # numbers as floats: `--set k2=3500` and `k2 = 3500.0` are the same physics (fingerprint)
            out[key] = _as_float(data[key]) if kind in _FLOAT_KINDS else data[key]
        elif default is REQ:
            raise ConfigError(f"{full}: required value missing")
        elif default is not None:
            out[key] = copy.deepcopy(default)
    return out


def _positive(value, path, allow_zero=False):
    if value is None:
        return
    if not (value > 0 or (allow_zero and value == 0)) or not math.isfinite(value):
        raise ConfigError(f"{path}: must be {'>= 0' if allow_zero else '> 0'}, got {value}")
