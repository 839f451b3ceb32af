"""Small decks and a serial runner for tests."""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar import kernels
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


def contact_pairs(sim: Simulation) -> int:
    """Contacts of ``sim`` now: pairs in its contact lists (and those added since the
    build) plus broken bonds closer than the contact distance, whose contact the bond
    kernels sum in their slots (this rank's owned rows; each pair per owned end)."""
    st = sim.store
    n = st.n_owned
    listed = len(sim.cf_cand) + len(sim.cf_ex_row) if sim.contact.enabled else 0
    rows, slots = np.nonzero(st.state[:n] == kernels.BROKEN)
    j = st.nbr[rows, slots]
    rows, j = rows[j >= 0], j[j >= 0]
    r = np.linalg.norm(st.x[rows] - st.x[j], axis=1)
    return listed + int(np.count_nonzero(r < sim.contact_distance))
