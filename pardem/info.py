"""Environment report for ``pardem info``: versions, MPI, parallel HDF5."""

from __future__ import annotations

import platform

import pardem


def _version(module_name):
    try:
        mod = __import__(module_name)
    except ImportError as exc:
        return f"not installed ({exc})"
    return getattr(mod, "__version__", "unknown")


def collect_info(comm) -> dict:
    """Collect versions and MPI/HDF5 capabilities (identical on every rank)."""
    info = {
        "pardem": pardem.__version__,
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "numba": _version("numba"),
        "mpi4py": _version("mpi4py"),
        "mpi_library": "n/a (serial, no MPI)",
        "h5py": _version("h5py"),
        "hdf5": "n/a",
        "parallel_hdf5": False,
        "comm": type(comm).__name__,
        "ranks": comm.size,
    }
    if comm.mpi_comm is not None:
        from mpi4py import MPI

        info["mpi_library"] = MPI.Get_library_version().replace("\x00", "").strip().splitlines()[0].strip()
    try:
        import h5py
    except ImportError:
        pass
    else:
        info["hdf5"] = h5py.version.hdf5_version
        info["parallel_hdf5"] = bool(h5py.get_config().mpi)
    return info


def format_info(info: dict) -> str:
    width = max(map(len, info))
    lines = []
    for key, value in info.items():
        if key == "parallel_hdf5":
            value = "yes (h5py built with MPI)" if value else "no (serial h5py)"
        lines.append(f"{key:<{width}} : {value}")
    return "\n".join(lines)
