"""Parameter rows of the contact laws, by the names the rest of pardem has always used.

The laws themselves live in ``pardem.contact.laws`` (one module per law, the registry in its
``__init__``); this module re-exports their row builders, the row slots and the law ids.
"""
from __future__ import annotations

from pardem.contact.laws import BY_NAME
from pardem.contact.laws.base import (FRICTION_ADHESIVE, FRICTION_COULOMB, N_PARAMS, P_CHI, P_DAMP,  # noqa: F401
                                      P_ESTAR, P_F0, P_FRICTION_LIMIT, P_GAMMA_N, P_GAMMA_T, P_GSTAR,
                                      P_HERTZ_BETA, P_K1, P_K2, P_KADH, P_KT, P_MODEL, P_MU, P_MU_ROLL, P_N,
                                      _pow, damping_factor, shear_to_young)
from pardem.contact.laws.eepa import (BRANCH_ADHESIVE, BRANCH_UNLOAD_RELOAD, BRANCH_VIRGIN,  # noqa: F401
                                      eepa_hysteretic_force, eepa_row)
from pardem.contact.laws.hertz_mindlin import effective_moduli, hertz_beta, hertz_row  # noqa: F401
from pardem.contact.laws.linear import linear_row  # noqa: F401

MODEL_NAMES = {name: law.model_id for name, law in BY_NAME.items()}
LINEAR = MODEL_NAMES["linear"]
HERTZ = MODEL_NAMES["hertz_mindlin"]
EEPA = MODEL_NAMES["eepa"]
