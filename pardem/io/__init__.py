"""Output: snapshot files (HDF5, parallel when possible) with an XDMF sidecar, and their readers."""

from pardem.io.reader import describe, list_series, list_snapshots, read_series, read_snapshot, read_templates
from pardem.io.snapshot import FORMAT_VERSION, SnapshotWriter, sim_series

__all__ = ["SnapshotWriter", "FORMAT_VERSION", "sim_series", "read_snapshot", "list_snapshots", "read_series",
           "list_series", "read_templates", "describe"]
