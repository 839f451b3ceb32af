"""Blast pressure on an exposed face, Eq. 21: ``P(t) = P0 (1 - t/td) exp(-t/td)``.

The *exposed face* is found once, at t = 0: along every lattice line normal to
the face, the body particle nearest the face (holes behind the face do not
count; the lines are reduced over all ranks). A ``shape`` limits which of
those particles are loaded. Each carries its tributary area, the face area
per lattice line: ``site volume / spacing of sites along the line`` (2D: row
height times ``lattice.thickness``), so a solid rectangular face receives
exactly ``P(t)`` times its area.

The force ``P(t) A`` acts along the initial inward normal on those particles
as long as they keep at least one intact bond: a face particle that has been
torn off completely is debris and no longer loaded (the pressure does not
follow the crack into the body).

Eq. 21 is negative after ``td`` (the suction phase); ``negative_phase = false``
sets ``P = 0`` for ``t > td`` instead. The impulse per unit area up to
``td`` is ``P0 td / e``; with the negative phase, the impulse over all time is 0.
"""

from __future__ import annotations

import math

import numpy as np
from mpi4py import MPI

from ..kernels import INTACT


def pressure(t, P0: float, td: float, negative_phase: bool = True):
    """Eq. 21 [Pa] at time ``t`` [s] (``t >= 0``)."""
    t = np.asarray(t, dtype=np.float64)
    p = P0 * (1.0 - t / td) * np.exp(-t / td)
    return p if negative_phase else np.where(t <= td, p, 0.0)


def impulse(t, P0: float, td: float, negative_phase: bool = True):
    """Integral of Eq. 21 from 0 to ``t`` [Pa s]: ``P0 t exp(-t/td)`` (positive phase capped)."""
    t = np.asarray(t, dtype=np.float64)
    if not negative_phase:
        t = np.minimum(t, td)
    return P0 * t * np.exp(-t / td)


def line_spacing(lattice, axis: int) -> float:
    """Distance between consecutive sites of a lattice line along ``axis`` [m]."""
    h = lattice.r0 * math.sqrt(3.0) / 2.0
    if lattice.kind == "triangular":
        return (lattice.r0, 2.0 * h)[axis]
    return (lattice.r0, 2.0 * h, 3.0 * lattice.r0 * math.sqrt(2.0 / 3.0))[axis]


class Blast:
    def __init__(self, sim, deck, column: int):
        self.deck = deck
        self.name = deck.name
        self.col = column
        self.axis = "xyz".index(deck.face[0])
        self.sign = 1.0 if deck.face.endswith("min") else -1.0  # inward normal
        lat = sim.lattice
        self.area_per_line = lat.site_volume / line_spacing(lat, self.axis)
        st = sim.store
        face = self._exposed(sim)
        face &= deck.shape.contains(st.x0)
        st.area[:, column] = np.where(face, self.area_per_line, 0.0)
        n_face = sim.comm.allreduce(int(np.count_nonzero(face)), op=MPI.SUM)
        self.loaded_area = n_face * self.area_per_line
        self._cache = (-1, None)
        self.work_local = 0.0  # this rank's work of the pressure up to step k (see apply)
        self.work_pending = 0.0

    def _exposed(self, sim) -> np.ndarray:
        """Owned particles nearest the face along their lattice line (collective)."""
        lat = sim.lattice
        st = sim.store
        a = self.axis
        ic = np.rint((st.x0 - np.asarray(lat.origin)) / lat.unit).astype(np.int64)
        c = ic[:, a].copy()
        ic[:, a] = 0
        line = lat.key(ic)
        val = c if self.sign > 0 else -c
        # local extreme per line, then the global one
        order = np.lexsort((val, line))
        first = np.ones(len(order), dtype=bool)
        first[1:] = line[order][1:] != line[order][:-1]
        keys, best = line[order][first], val[order][first]
        counts = np.array(sim.comm.allgather(len(keys)), dtype=np.int64)
        all_k = np.empty(counts.sum(), dtype=np.int64)
        all_v = np.empty(counts.sum(), dtype=np.int64)
        displ = np.concatenate([[0], np.cumsum(counts)[:-1]])
        sim.comm.Allgatherv(keys, [all_k, (counts, displ), MPI.INT64_T])
        sim.comm.Allgatherv(best, [all_v, (counts, displ), MPI.INT64_T])
        o = np.lexsort((all_v, all_k))
        f = np.ones(len(o), dtype=bool)
        f[1:] = all_k[o][1:] != all_k[o][:-1]
        gk, gv = all_k[o][f], all_v[o][f]
        pos = np.searchsorted(gk, line)
        return gv[np.minimum(pos, len(gk) - 1)] == val

    def observables(self):
        return [
            (f"{self.name}_pressure", (), "Pa"),
            (f"{self.name}_force", (), "N"),
            (f"{self.name}_work", (), "J"),
        ]

    def _rows(self, sim):
        if self._cache[0] != sim.n_rebuilds:
            st = sim.store
            rows = np.nonzero(st.area[:, self.col] > 0)[0]
            self._cache = (sim.n_rebuilds, rows)
        return self._cache[1]

    def apply(self, sim) -> None:
        t = sim.step_index * sim.dt
        d = self.deck
        self.p_now = float(pressure(t, d.P0, d.td, d.negative_phase))
        rows = self._rows(sim)
        st = sim.store
        attached = np.any(st.state[rows] == INTACT, axis=1)
        self.rows_now = rows[attached]
        self.f_now = self.sign * self.p_now * st.area[self.rows_now, self.col]
        sim.f[self.rows_now, self.axis] += self.f_now
        self.work_pending = work_half(sim, self.f_now, st.v[self.rows_now, self.axis])

    def after_integrate(self, sim) -> None:
        v = sim.store.v[self.rows_now, self.axis]  # v_{k+1/2}
        self.work_local += self.work_pending + 0.5 * sim.dt * float(np.dot(self.f_now, v))
        self.work_pending = 0.0

    def measure(self, sim) -> dict:
        force = sim.comm.allreduce(float(np.sum(self.f_now)) * self.sign, op=MPI.SUM)
        return {f"{self.name}_pressure": self.p_now, f"{self.name}_force": force}

    def state(self):
        return np.zeros(0)

    def set_state(self, a) -> None:
        pass


def work_half(sim, force, v_before) -> float:
    """This rank's work of a load in the half step before ``t_k``, ``(dt/2) F_k . v_{k-1/2}`` [J].

    The work leapfrog is exact for: the kinetic energy at whole steps
    (``v_k = v_{k-1/2} + dt/2 a_k``) changes from step ``k-1`` to ``k`` by
    ``(dt/2) (F_{k-1} + F_k) . v_{k-1/2}`` (up to a telescoping term), so a
    load adds ``(dt/2) F_k . (v_{k-1/2} + v_{k+1/2})`` per step, the first half
    at ``t_k`` (``work_pending``), the second after the update. At step 0 there
    is no ``v_{-1/2}`` (Eq. 16 starts from ``v_0``). ``F_k . v_{k+1/2} dt``
    would be first order in dt wherever the force follows the motion.
    """
    if sim.step_index == 0:
        return 0.0
    return 0.5 * sim.dt * float(np.sum(force * v_before))
