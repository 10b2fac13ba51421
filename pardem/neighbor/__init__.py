"""Neighbour search: gid-sorted Verlet pair lists over spherical elements."""

from .verlet import (
    VerletList,
    all_pairs_reference,
    build_pairs,
    build_pairs_ordered,
    check_periodic_box,
    max_displacement_sq,
    remap_history,
)

__all__ = [
    "VerletList",
    "all_pairs_reference",
    "build_pairs",
    "build_pairs_ordered",
    "check_periodic_box",
    "max_displacement_sq",
    "remap_history",
]
