"""The datasets of a snapshot file: name, dtype, per-row shape and units of each column.

One table per group (bodies at the top level, ``spheres/``, ``contacts/``), read by the writer
(:mod:`pardem.io.snapshot`) and by the ParaView sidecar (:mod:`pardem.io.xdmf`); the file layout
itself is described in :mod:`pardem.io.snapshot`.
"""
import numpy as np

# name, dtype, per-row shape, units
BODY_DATASETS = (
    ("id", np.int64, (), ""),
    ("position", np.float64, (3,), "m"),
    ("velocity", np.float64, (3,), "m/s"),
    ("angular_velocity", np.float64, (3,), "rad/s"),
    ("orientation", np.float64, (4,), "quaternion w,x,y,z (body to world)"),
    ("radius", np.float64, (), "m"),
    ("template", np.int32, (), ""),
    ("force", np.float64, (3,), "N"),
)
SPHERE_DATASETS = (
    ("id", np.int64, (), ""),
    ("body_id", np.int64, (), ""),
    ("position", np.float64, (3,), "m"),
    ("radius", np.float64, (), "m"),
)
CONTACT_DATASETS = (
    ("i", np.int64, (), "element id"),
    ("j", np.int64, (), "element id"),
    ("normal_force", np.float64, (), "N"),
    ("overlap", np.float64, (), "m"),
    ("plastic_overlap", np.float64, (), "m^n (EEPA plastic state)"),
)
