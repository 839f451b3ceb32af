"""Small decks and a serial runner for tests."""

from __future__ import annotations

from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.sim import Simulation


def make_sim(text: str, sets=(), comm=None, **kw) -> Simulation:
    d = deckmod.loads(text, list(sets))
    kw.setdefault("log", None)
    return Simulation(d, comm if comm is not None else MPI.COMM_SELF, **kw)


TRI_LJ = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.2, 0.15]
[[material]]
name = "m"
density = 1000.0
law = "lj"
p = 6
q = 12
E = 1.0e9
[initial]
random_velocity = 0.5
seed = 3
[run]
steps = 100
thermo_every = 1
"""
