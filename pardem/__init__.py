"""pardem: MPI-parallel DEM for cohesive powders (see README.md, ARCHITECTURE.md)."""

__version__ = "0.1.0"
