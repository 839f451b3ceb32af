"""pmpar: MPI-parallel Particle Modeling of dynamic fracture."""

__version__ = "0.1.0"
