"""Jenike's flowability classes of a powder by its flow index ff_c = σ1/σ_u (docs/physics.md §6.1)."""
from __future__ import annotations

import math

# Jenike's classification of a flow function by its flow index ff_c = σ1/σ_u: upper bound of each
# class (docs/physics.md §6.1); the lines ff_c = 1, 2, 4, 10 of the flow-function chart separate them.
FLOW_CLASSES = ((1.0, "not flowing"), (2.0, "very cohesive"), (4.0, "cohesive"), (10.0, "easy-flowing"),
                (math.inf, "free-flowing"))


def flow_index(sigma1_kpa: float, sigma_u_kpa: float) -> float:
    """Jenike's flow index ff_c = σ1/σ_u (-); infinite for a sample without strength."""
    return sigma1_kpa / sigma_u_kpa if sigma_u_kpa > 0 else math.inf


def flow_class(ffc: float) -> str:
    """Jenike's flowability class of a flow index (:data:`FLOW_CLASSES`)."""
    return next(name for bound, name in FLOW_CLASSES if ffc < bound or bound == math.inf)
