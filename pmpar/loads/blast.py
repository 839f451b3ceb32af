"""Blast pressure on the exposed surface as it evolves, Eq. 21: ``P(t) = P0 (1 - t/td) exp(-t/td)``.

The face is divided into the *lattice lines* normal to it (rows of sites
along the face's axis; their spacing along the line is
:func:`line_spacing`), each standing for the face area ``A = site volume /
line spacing`` (2D: times ``lattice.thickness``). A line is *loaded* if, at
t = 0, its site nearest the charge lies within ``shape``; so a solid face
receives ``P(t)`` times its area (holes behind the face do not count).

Every step, along every loaded line, the particle nearest the charge —
bonded or loose, on whichever rank, found by its *current* position (snapped
to the nearest lattice line, :func:`line_index`) — carries the line's force
``P(t) A`` along the inward normal (LS-DYNA's ``*LOAD_ERODING_PART_SET`` on a
lattice). With ``depth > 0`` the force is shared, in proportion to mass, by
the particles of the line within ``depth`` (in r0) behind its front. So the
total force is always ``P(t)`` times the loaded area while anything stands in
a line, and the whole impulse of the pulse is delivered, through rubble, to
what is behind it. The front of a line is the smallest normal coordinate
(ties: the smaller global id), reduced over all ranks, so the loading is
bitwise the same on any number of ranks.

Eq. 21 is negative after ``td`` (the suction phase, which then pulls the
front outwards); ``negative_phase = false`` sets ``P = 0`` for ``t > td``.
The impulse per unit area up to ``td`` is ``P0 td / e``; with the negative
phase, the impulse over all time is 0.

Series: ``NAME_pressure`` [Pa], ``NAME_force`` [N, inward], ``NAME_loaded_area``
[m^2] (lines that have a front), ``NAME_impulse`` and ``NAME_impulse_positive``
[N s] (the impulse delivered so far, as leapfrog's kicks add it up, and its
part while ``P > 0``) and ``NAME_work`` [J].
"""

from __future__ import annotations

import math

import numpy as np
from mpi4py import MPI
from numba import njit

_BIG = np.iinfo(np.int64).max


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


@njit(cache=True, inline="always")
def _line_of(p0, p1, p2, d, axis, origin, unit, imax, period):
    """Dense index of the lattice line along ``axis`` nearest the point ``p`` (-1: outside).

    ``p = (p0, p1, p2)`` [m] (``p2`` unused in 2D, ``d = 2``); ``origin``,
    ``unit``, ``imax`` and ``period`` are 3-tuples (:func:`_grid`): values, not
    arrays, since an inlined helper that is passed arrays increfs and decrefs
    each of them, atomically, at every call (here once per row and step).

    Along a periodic axis (``period[a] > 0`` sites) the coordinate is taken
    modulo the period (positions are never wrapped; pmpar.lattice).

    The transverse integer coordinates of a site (pmpar.lattice) are rounded
    from the position and snapped to the nearest values a line along
    ``axis`` has: in the triangular lattice every value; in FCC, along x the
    row ``Y`` must match the layer (``Y = Z mod 3``), along y every pair
    ``(X, Z)``, along z ``X`` must have the parity of its row. Index ``T`` (2D)
    or ``T1 (imax[a2] + 1) + T2`` (3D, ``a1 < a2`` the transverse axes).
    """
    if d == 2:
        t = 1 - axis
        T = int(np.rint(((p1 if t == 1 else p0) - origin[t]) / unit[t]))
        if period[t] > 0:
            T %= period[t]
        return T if 0 <= T <= imax[t] else -1
    u0 = (p0 - origin[0]) / unit[0]
    u1 = (p1 - origin[1]) / unit[1]
    u2 = (p2 - origin[2]) / unit[2]
    if axis == 0:
        a1, a2 = 1, 2
        T2 = int(np.rint(u2))
        s = T2 % 3
        T1 = 3 * int(np.rint((u1 - s) / 3.0)) + s
    elif axis == 1:
        a1, a2 = 0, 2
        T1 = int(np.rint(u0))
        T2 = int(np.rint(u2))
    else:
        a1, a2 = 0, 1
        T2 = int(np.rint(u1))
        s = T2 % 3
        j = (T2 - s) // 3
        p = ((j & 1) + (1 if s == 1 else 0)) & 1
        T1 = 2 * int(np.rint((u0 - p) / 2.0)) + p
    # (a period is a multiple of the pattern's repeat: the snapped values stay valid)
    if period[a1] > 0:
        T1 %= period[a1]
    if period[a2] > 0:
        T2 %= period[a2]
    if 0 <= T1 <= imax[a1] and 0 <= T2 <= imax[a2]:
        return T1 * (imax[a2] + 1) + T2
    return -1


@njit(cache=True, inline="always")
def _grid(origin, unit, imax, period):
    """The lattice's origin, unit, imax and period arrays as 3-tuples (2D: padded)."""
    d = origin.shape[0]
    return (
        (origin[0], origin[1], origin[2] if d == 3 else 0.0),
        (unit[0], unit[1], unit[2] if d == 3 else 1.0),
        (imax[0], imax[1], imax[2] if d == 3 else 0),
        (period[0], period[1], period[2] if d == 3 else 0),
    )


@njit(cache=True)
def line_index(x, n, axis, origin, unit, imax, period, out):
    """:func:`_line_of` for rows ``0..n-1`` into ``out``."""
    o, u, im, per = _grid(origin, unit, imax, period)
    d = x.shape[1]
    for i in range(n):
        out[i] = _line_of(x[i, 0], x[i, 1], x[i, 2] if d == 3 else 0.0, d, axis, o, u, im, per)


@njit(cache=True)
def rows_within(x, n, axis, sign, reach):
    """The rows of ``0..n-1`` with ``sign * x[axis] <= reach`` [m] (or NaN), increasing."""
    m = 0
    for i in range(n):
        m += not sign * x[i, axis] > reach
    out = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(n):
        if not sign * x[i, axis] > reach:
            out[m] = i
            m += 1
    return out


@njit(cache=True)
def local_fronts(
    x, gid, rows, axis, sign, origin, unit, imax, period, loaded, limit, best, best_gid, best_row
):  # fmt: skip
    """This rank's front of every loaded line: smallest ``sign * x[axis]``, then smallest id.

    Only the rows of ``rows`` (increasing) with ``sign * x[axis] <= limit`` [m]
    are looked at (``inf``: every one): where a line's front found so is
    finite it is the line's front over all rows, since every row left out
    lies behind it (see :meth:`Blast._fronts`; ``rows`` must hold every row
    within ``limit``). ``best``, ``best_gid``, ``best_row`` (one entry per
    line) are reset here.
    """
    best[:] = np.inf
    best_gid[:] = np.iinfo(np.int64).max
    best_row[:] = -1
    o, u, im, per = _grid(origin, unit, imax, period)
    d = x.shape[1]
    for q in range(rows.shape[0]):
        i = rows[q]
        if sign * x[i, axis] > limit:  # (a NaN coordinate goes on, as before)
            continue
        k = _line_of(x[i, 0], x[i, 1], x[i, 2] if d == 3 else 0.0, d, axis, o, u, im, per)
        if k < 0 or not loaded[k]:
            continue
        v = sign * x[i, axis]
        if v < best[k] or (v == best[k] and gid[i] < best_gid[k]):
            best[k] = v
            best_gid[k] = gid[i]
            best_row[k] = i


@njit(cache=True)
def front_candidates(best, front, gid, cand):
    """``cand[k]``: this rank's front id of line ``k`` where its front is the reduced one,
    else ``_BIG`` (for the reduction of the ids: the smallest among equal fronts)."""
    for k in range(best.shape[0]):
        cand[k] = gid[k] if best[k] == front[k] else _BIG


@njit(cache=True)
def front_summary(front, fgid, gid, best_row, loaded, rows):
    """After both reductions: do all loaded lines have a front, the deepest of them, and
    this rank's front rows.

    Returns ``(whole, deepest, m)``: ``deepest`` the largest finite front of the
    loaded lines (``-inf`` if none) [m]; ``rows[:m]`` the owned rows that are the
    front of their line (this rank's front ``gid[k]`` is the reduced
    ``fgid[k]``), increasing.
    """
    whole = True
    deepest = -np.inf
    m = 0
    for k in range(front.shape[0]):
        if loaded[k]:
            v = front[k]
            if np.isfinite(v):
                if v > deepest:
                    deepest = v
            else:
                whole = False
        if gid[k] == fgid[k] and fgid[k] != _BIG:
            rows[m] = best_row[k]
            m += 1
    rows[:m].sort()
    return whole, deepest, m


@njit(cache=True)
def gather_axis(v, rows, axis, out):
    """``out[:m] = v[rows, axis]``."""
    for q in range(rows.shape[0]):
        out[q] = v[rows[q], axis]


@njit(cache=True)
def push_fronts(f, v, rows, axis, f_line, f_rows, v_rows):
    """Add the line force ``f_line`` [N] to ``f[rows, axis]``; ``f_rows[:m] = f_line``
    and ``v_rows[:m] = v[rows, axis]`` (``m = len(rows)``), for the work."""
    for q in range(rows.shape[0]):
        f[rows[q], axis] += f_line
        f_rows[q] = f_line
    gather_axis(v, rows, axis, v_rows)


@njit(cache=True)
def depth_rows(
    x, mat, n, axis, sign, origin, unit, imax, period, front, depth, limit, counts, rows, lines
):  # fmt: skip
    """Rows within ``depth`` behind their line's front; counts per (line, material).

    Rows with ``sign * x[axis] > limit`` [m] are skipped: with ``limit`` at
    least the largest finite front plus ``depth`` none of them is within
    ``depth`` of a front. Returns how many rows were written to ``rows`` and
    ``lines``; ``counts`` is reset here.
    """
    counts[:, :] = 0
    m = 0
    o, u, im, per = _grid(origin, unit, imax, period)
    d = x.shape[1]
    for i in range(n):
        if sign * x[i, axis] > limit:
            continue
        k = _line_of(x[i, 0], x[i, 1], x[i, 2] if d == 3 else 0.0, d, axis, o, u, im, per)
        if k < 0 or not np.isfinite(front[k]):
            continue
        if sign * x[i, axis] <= front[k] + depth:
            counts[k, mat[i]] += 1
            rows[m] = i
            lines[m] = k
            m += 1
    return m


class Blast:
    def __init__(self, sim, deck):
        self.deck = deck
        self.name = deck.name
        self.axis = "xyz".index(deck.face[0])
        self.sign = 1.0 if deck.face.endswith("min") else -1.0  # inward normal
        lat = sim.lattice
        self.area_per_line = lat.site_volume / line_spacing(lat, self.axis)
        self.depth = deck.depth * lat.r0
        self._origin = np.asarray(lat.origin, dtype=np.float64)
        self._unit = lat.unit
        self._imax = lat.imax
        self._period = lat.period
        ax = [a for a in range(lat.dim) if a != self.axis]
        self.n_lines = int(np.prod([self._imax[a] + 1 for a in ax]))
        # the lines loaded: those whose front at t = 0 lies within the shape
        st = sim.store
        n = st.n_owned
        x0 = st.x0
        nl = self.n_lines
        self._buf = {
            "best": np.empty(nl), "front": np.empty(nl), "gid": np.empty(nl, dtype=np.int64),
            "cand": np.empty(nl, dtype=np.int64), "fgid": np.empty(nl, dtype=np.int64),
            "row": np.empty(nl, dtype=np.int64), "rows": np.empty(nl, dtype=np.int64),
            "f": np.empty(nl), "v": np.empty(nl),
        }  # fmt: skip
        self.loaded = np.ones(nl, dtype=np.bool_)
        #: the fronts are searched among the rows no deeper than this [m] (_fronts)
        self._limit = math.inf
        self._margin = 2.0 * line_spacing(lat, self.axis)
        self._deepest = -math.inf  # the deepest finite front of the last search [m]
        #: the rows a search within a limit looks at (_rows_for), all within _rows_reach
        #: when made at (sim.n_rebuilds, sim.n_refreshes, rows) _rows_key; every row
        self._rows = self._every = np.zeros(0, dtype=np.int64)
        self._rows_key = None
        self._rows_reach = -math.inf
        _, _, rows = self._fronts(sim, x0, n)
        rows = rows[deck.shape.contains(x0[rows])]
        inside = np.zeros(nl, dtype=np.int8)
        inside[self._lines(x0[rows], len(rows))] = 1
        sim.comm.Allreduce(MPI.IN_PLACE, inside, op=MPI.MAX)
        self.loaded = inside.astype(np.bool_)
        self.n_loaded = int(np.count_nonzero(self.loaded))
        self.loaded_area = self.n_loaded * self.area_per_line
        self.work_local = 0.0  # this rank's work of the pressure up to step k (see apply)
        self.work_pending = 0.0
        self.impulse_given = 0.0  # up to the last completed step (the same on every rank)
        self.impulse_positive = 0.0
        self._force_now = 0.0
        self.n_front = 0
        self.rows_now = np.zeros(0, dtype=np.int64)
        self.f_now = np.zeros(0)

    # ------------------------------------------------------------------
    def _lines(self, x, n) -> np.ndarray:
        out = np.empty(n, dtype=np.int64)
        line_index(x, n, self.axis, self._origin, self._unit, self._imax, self._period, out)
        return out

    def _fronts(self, sim, x, n):
        """Front (``sign * x[axis]``), its id and the owned front rows per loaded line (collective).

        Returns ``front`` (``inf`` where a line is empty), ``fgid`` (``_BIG``
        there) and the owned rows that are the front of their line, increasing:
        views of buffers that the next search overwrites.

        The search looks only at rows no deeper than ``_limit``: the deepest
        front of the step before plus two sites of a line. A front found so is
        every row's (the rows left out lie behind it). If a loaded line has none
        within the limit (its front row left it, or it is empty), the search is
        made again over every row: the decision is taken on the reduced
        fronts, the same on every rank. The fronts, ids and rows are the same
        as those of a search over every row, bit for bit.
        """
        b = self._buf
        front = self._search(sim, x, n, self._limit)
        whole, deepest, m = front_summary(front, b["fgid"], b["gid"], b["row"], self.loaded,
                                          b["rows"])  # fmt: skip
        if not whole and self._limit != math.inf:
            front = self._search(sim, x, n, math.inf)
            whole, deepest, m = front_summary(front, b["fgid"], b["gid"], b["row"], self.loaded,
                                              b["rows"])  # fmt: skip
        self._deepest = deepest
        self._limit = self._deepest + self._margin if whole else math.inf
        return front, b["fgid"], b["rows"][:m]

    #: a list of _rows_for holds the rows within limit + ROWS_SKINS skins
    ROWS_SKINS = 2.0

    def _rows_for(self, sim, x, n, limit):
        """Rows among which are all those no deeper than ``limit`` (increasing).

        With contact the rebuild check watches every particle, and none moves
        a skin between two updates of the lists (a rebuild or a refresh; see
        :meth:`pmpar.loads.rigid.Rigid._candidates`). So the rows within
        ``limit + 2 skin`` when the list was made, after the last update,
        hold every row within ``limit`` while ``limit`` has not grown by more
        than 0.99 skin since (the rest: rounding); then the list is made again.
        The search then reads a few rows near the face instead of every row
        (a 2D wall at 1e5 particles per rank, crushed: 1 400 rows). Without
        contact (loose particles unwatched), and beyond ``sim.store.x``,
        every row. (A row with a NaN coordinate is one the rebuild check no
        longer measures; the run has failed by then.)
        """
        if len(self._every) != n:
            self._every = np.arange(n, dtype=np.int64)
        if not (math.isfinite(limit) and sim.contact.enabled and x is sim.store.x):
            return self._every
        key = (sim.n_rebuilds, sim.n_refreshes, n)
        if key != self._rows_key or not limit <= self._rows_reach - 1.01 * sim.skin:
            reach = limit + self.ROWS_SKINS * sim.skin
            self._rows = rows_within(x, n, self.axis, self.sign, reach)
            self._rows_key, self._rows_reach = key, reach
        return self._rows

    def _search(self, sim, x, n, limit):
        """The reduced fronts of the loaded lines over the rows no deeper than ``limit``."""
        b = self._buf
        rows = self._rows_for(sim, x, n, limit)
        local_fronts(x, sim.store.gid, rows, self.axis, self.sign, self._origin, self._unit,
                     self._imax, self._period, self.loaded, limit, b["best"], b["gid"],
                     b["row"])  # fmt: skip
        sim.comm.Allreduce(b["best"], b["front"], op=MPI.MIN)
        front_candidates(b["best"], b["front"], b["gid"], b["cand"])
        sim.comm.Allreduce(b["cand"], b["fgid"], op=MPI.MIN)
        return b["front"]

    def observables(self):
        return [
            (f"{self.name}_pressure", (), "Pa"),
            (f"{self.name}_force", (), "N"),
            (f"{self.name}_loaded_area", (), "m2"),
            (f"{self.name}_impulse", (), "N s"),
            (f"{self.name}_impulse_positive", (), "N s"),
            (f"{self.name}_work", (), "J"),
        ]

    def apply(self, sim) -> None:
        t = sim.time
        d = self.deck
        self.p_now = float(pressure(t, d.P0, d.td, d.negative_phase))
        st = sim.store
        n = st.n_owned
        if self.p_now == 0.0:  # nothing to push with (after td without the negative phase)
            self.rows_now = np.zeros(0, dtype=np.int64)
            self.f_now = np.zeros(0)
            self.work_pending = 0.0
            self._force_now = 0.0
            return
        front, fgid, front_rows = self._fronts(sim, st.x, n)
        self.n_front = int(np.count_nonzero(fgid != _BIG))
        f_line = self.sign * self.p_now * self.area_per_line
        if self.depth > 0.0:
            nmat = len(sim.mass_of_mat)
            counts = np.empty((self.n_lines, nmat), dtype=np.int64)
            rows = np.empty(n, dtype=np.int64)
            lines = np.empty(n, dtype=np.int64)
            m = depth_rows(st.x, st.mat, n, self.axis, self.sign, self._origin, self._unit,
                           self._imax, self._period, front, self.depth,
                           self._deepest + self.depth, counts, rows, lines)  # fmt: skip
            sim.comm.Allreduce(MPI.IN_PLACE, counts, op=MPI.SUM)
            line_mass = np.zeros(self.n_lines)
            for k in range(nmat):  # a fixed order over materials: the same on every rank
                line_mass += counts[:, k] * sim.mass_of_mat[k]
            self.rows_now = rows[:m]
            self.f_now = f_line * sim.mass_of_mat[st.mat[self.rows_now]] / line_mass[lines[:m]]
            sim.f[self.rows_now, self.axis] += self.f_now
            v = st.v[self.rows_now, self.axis]
        else:  # (compiled: the fronts' force, and f_now and v of the rows for the work)
            m = len(front_rows)
            self.rows_now, self.f_now, v = front_rows, self._buf["f"][:m], self._buf["v"][:m]
            push_fronts(sim.f, st.v, front_rows, self.axis, f_line, self.f_now, v)
        self.work_pending = work_half(sim, float(np.sum(self.f_now * v)))
        # the total force, the same on every rank: P A times the lines that have a front
        force = self.p_now * self.area_per_line * self.n_front
        if sim.step_index > 0:  # the kick's half before t_k (Eq. 17); Eq. 16 has none
            self._add_impulse(0.5 * sim.dt_prev * force)
        self._force_now = force

    def _add_impulse(self, j: float) -> None:
        self.impulse_given += j
        if self.p_now > 0.0:
            self.impulse_positive += j

    def after_integrate(self, sim) -> None:
        if self.depth > 0.0:  # v_{k+1/2}
            v = sim.store.v[self.rows_now, self.axis]
        else:  # (at most a row per line: the buffer holds them)
            v = self._buf["v"][: len(self.rows_now)]
            gather_axis(sim.store.v, self.rows_now, self.axis, v)
        self.work_local += self.work_pending + 0.5 * sim.dt * float(np.dot(self.f_now, v))
        self.work_pending = 0.0
        self._add_impulse(0.5 * sim.dt * self._force_now)  # the half after t_k

    def measure(self, sim) -> dict:
        return {
            f"{self.name}_pressure": self.p_now,
            f"{self.name}_force": self._force_now,
            f"{self.name}_loaded_area": self.n_front * self.area_per_line,
            f"{self.name}_impulse": self.impulse_given,
            f"{self.name}_impulse_positive": self.impulse_positive,
        }

    def state(self):
        return np.array([self.impulse_given, self.impulse_positive])

    def set_state(self, a) -> None:
        a = np.asarray(a, dtype=np.float64)
        if len(a) == 2:
            self.impulse_given, self.impulse_positive = float(a[0]), float(a[1])


def work_half(sim, power: float) -> float:
    """This rank's work of a load in the half step before ``t_k``, ``(dt/2) F_k . v_{k-1/2}`` [J].

    ``power`` is ``F_k . v_{k-1/2}`` [W] over the rank's loaded rows.

    The work leapfrog is exact for: the kinetic energy at whole steps
    (``v_k = v_{k-1/2} + dt/2 a_k``) changes from step ``k-1`` to ``k`` by
    ``(dt/2) (F_{k-1} + F_k) . v_{k-1/2}`` (up to a telescoping term), so a
    load adds ``(dt/2) F_k . (v_{k-1/2} + v_{k+1/2})`` per step, the first half
    at ``t_k`` (``work_pending``), the second after the update. At step 0 there
    is no ``v_{-1/2}`` (Eq. 16 starts from ``v_0``). Where the step changes
    (:meth:`pmpar.sim.Simulation.set_dt`) the half before ``t_k`` is the old
    step's and the half after the new one's. ``F_k . v_{k+1/2} dt``
    would be first order in dt wherever the force follows the motion.
    """
    if sim.step_index == 0:
        return 0.0
    return 0.5 * sim.dt_prev * power  # the step before t_k
