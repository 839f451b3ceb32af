"""Probes and monitors: what a scenario measures.

``[[probe]]`` follows the particle nearest ``point`` at t = 0 (ties: the
smaller global id) and records its displacement ``x - x0`` [m] (a vector).

``[[monitor]] kind = "debris"`` counts the particles beyond a plane
(``axis``, ``position``, ``side``) and their mass: the measure of material
thrown into the protected area behind a wall. Counts are integers reduced
over ranks and the mass is counts times particle masses, so both are the same
on any number of ranks.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from ..comm import fragments


class Probe:
    def __init__(self, sim, deck):
        self.name = deck.name
        self.dim = sim.lattice.dim
        st = sim.store
        n = st.n_owned
        d2 = np.sum((st.x0 - np.asarray(deck.point)) ** 2, axis=1)
        if n:
            i = int(np.lexsort((st.gid[:n], d2))[0])
            mine = (float(d2[i]), int(st.gid[i]))
        else:
            mine = (np.inf, -1)
        best = min(sim.comm.allgather(mine))
        self.gid = best[1]
        self.distance = float(np.sqrt(best[0]))

    def observables(self):
        return [(self.name, (self.dim,), "m")]

    def apply(self, sim) -> None:
        pass

    def after_integrate(self, sim) -> None:
        pass

    def measure(self, sim) -> dict:
        st = sim.store
        n = st.n_owned
        dim = st.x.shape[1]
        u = np.zeros(dim)
        k = np.searchsorted(st.gid[:n], self.gid)
        if k < n and st.gid[k] == self.gid:
            u = st.x[k] - st.reference_position(k)
        out = np.empty(dim)
        sim.comm.Allreduce(u, out, op=MPI.SUM)  # one owner: x + 0 is exact
        return {self.name: out}

    def state(self):
        return np.zeros(0)

    def set_state(self, a) -> None:
        pass


class Debris:
    def __init__(self, sim, deck):
        self.name = deck.name
        self.axis = "xyz".index(deck.axis)
        self.position = deck.position
        self.above = deck.side == "above"
        names = [m.name for m in sim.deck.materials]
        self.mats = np.array([names.index(m) for m in deck.materials], dtype=np.int32)

    def observables(self):
        return [
            (f"{self.name}_mass", (), "kg"),
            (f"{self.name}_count", (), "1"),
            (f"{self.name}_fragments", (), "1"),
        ]

    def apply(self, sim) -> None:
        pass

    def after_integrate(self, sim) -> None:
        pass

    def measure(self, sim) -> dict:
        st = sim.store
        n = st.n_owned
        c = st.x[:n, self.axis]
        beyond = c > self.position if self.above else c < self.position
        if len(self.mats):
            beyond &= np.isin(st.mat[:n], self.mats)
        local = np.bincount(st.mat[:n][beyond], minlength=len(sim.mass_of_mat)).astype(np.int64)
        counts = np.empty_like(local)
        sim.comm.Allreduce(local, counts, op=MPI.SUM)
        mass = float(np.sum(counts * sim.mass_of_mat))
        lab = fragments.labels(sim)
        n_frag = fragments.count_distinct(sim.comm, lab[beyond])
        return {
            f"{self.name}_mass": mass,
            f"{self.name}_count": float(counts.sum()),
            f"{self.name}_fragments": float(n_frag),
        }

    def state(self):
        return np.zeros(0)

    def set_state(self, a) -> None:
        pass
