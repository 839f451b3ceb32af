"""Probes and monitors: what a scenario measures.

``[[probe]]`` follows the particle nearest ``point`` at t = 0 (ties: the
smaller global id) and records its displacement ``x - x0`` [m] (a vector).
With ``radius`` it follows the structure instead: the mean displacement of
the particles that started within ``radius`` of ``point`` and still belong to
the structure (:func:`pmpar.comm.fragments.structure`: what is connected to
the supports), and their number (``NAME_count``); a grain that came loose no
longer counts. The mean is summed in global-id order, so it is the same on
any number of ranks.

``[[monitor]] kind = "debris"`` counts the particles beyond a plane
(``axis``, ``position``, ``side``) and their mass: the measure of material
thrown into the protected area behind a wall. Without ``position`` the plane
is the structure's own back surface: a particle counts if it no longer
belongs to the structure and lies beyond the structure's furthest particle
on its lattice line along ``axis`` (on lines the structure has left, beyond
its furthest particle anywhere), so rubble held inside a bulging retrofit
layer is not debris. Counts are integers reduced over ranks and the mass is
counts times particle masses, so both are the same on any number of ranks.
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
        lat = sim.lattice
        d2 = np.sum(lat.min_image(st.x0 - np.asarray(deck.point)) ** 2, axis=1)
        if n:
            i = int(np.lexsort((st.gid[:n], d2))[0])
            mine = (float(d2[i]), int(st.gid[i]))
        else:
            mine = (np.inf, -1)
        best = min(sim.comm.allgather(mine))
        self.gid = best[1]
        self.distance = float(np.sqrt(best[0]))
        self.point = np.asarray(deck.point, dtype=np.float64)
        self.radius = deck.radius

    def observables(self):
        if self.radius is not None:
            return [(self.name, (self.dim,), "m"), (f"{self.name}_count", (), "1")]
        return [(self.name, (self.dim,), "m")]

    def apply(self, sim) -> None:
        pass

    def after_integrate(self, sim) -> None:
        pass

    def measure(self, sim) -> dict:
        if self.radius is not None:
            return self._measure_structure(sim)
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

    def _measure_structure(self, sim) -> dict:
        st = sim.store
        x0 = st.x0
        near = np.sum(sim.lattice.min_image(x0 - self.point) ** 2, axis=1) <= self.radius**2
        rows = np.nonzero(near & fragments.structure(sim))[0]
        gid, u = fragments.gather_sorted(sim.comm, st.gid[rows], st.x[rows] - x0[rows])
        mean = u.sum(axis=0) / len(gid) if len(gid) else np.full(self.dim, np.nan)
        return {self.name: mean, f"{self.name}_count": float(len(gid))}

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
        self.behind = deck.position is None  # beyond the structure's surface
        if self.behind:
            lat = sim.lattice
            self._origin = np.asarray(lat.origin, dtype=np.float64)
            self._unit, self._imax, self._period = lat.unit, lat.imax, lat.period
            ax = [a for a in range(lat.dim) if a != self.axis]
            self.n_lines = int(np.prod([self._imax[a] + 1 for a in ax]))
            # the body's back at t = 0: the surface once no structure is left
            sign = 1.0 if self.above else -1.0
            st = sim.store
            c0 = sign * st.x0[:, self.axis]
            self._back0 = sim.comm.allreduce(float(c0.max()) if len(c0) else -np.inf, op=MPI.MAX)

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
        sign = 1.0 if self.above else -1.0
        c = sign * st.x[:n, self.axis]
        if self.behind:
            beyond = self._beyond_structure(sim, c)
        else:
            beyond = c > sign * self.position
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

    def _beyond_structure(self, sim, c) -> np.ndarray:
        """Owned particles off the structure and beyond its surface on their line (collective)."""
        from .blast import line_index

        st = sim.store
        n = st.n_owned
        part = fragments.structure(sim)
        line = np.empty(n, dtype=np.int64)
        line_index(st.x, n, self.axis, self._origin, self._unit, self._imax, self._period, line)
        back = np.full(self.n_lines + 1, -np.inf)  # the last entry: the furthest anywhere
        ok = part & (line >= 0)
        np.maximum.at(back, line[ok], c[ok])
        back[-1] = c[part].max() if part.any() else -np.inf
        sim.comm.Allreduce(MPI.IN_PLACE, back, op=MPI.MAX)
        surf = np.where(line >= 0, back[np.maximum(line, 0)], -np.inf)
        far = back[-1] if np.isfinite(back[-1]) else self._back0
        surf = np.where(np.isfinite(surf), surf, far)
        return ~part & (c > surf)

    def state(self):
        return np.zeros(0)

    def set_state(self, a) -> None:
        pass
