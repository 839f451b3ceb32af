"""Rigid bodies in contact with the particles: indenters and supports.

A rigid circle (2D), sphere or cylinder (3D) of radius ``R`` pushes every
particle closer than ``R`` to its centre (or axis) outward with the
repulsive law of LAMMPS' ``fix indent``::

    F(delta) = K delta^2,   delta = R - r > 0,   potential K delta^3 / 3

``K`` defaults to ``5 S0 / r0`` of the stiffest material in the body, so the
contact stiffness ``2 K delta`` reaches one bond stiffness at a penetration
of 0.1 r0. An *indenter* has a mass and moves under the reaction of the
particles (leapfrog with the body's dt: ``V_{k+1/2} = V_{k-1/2} + dt F_k/M``);
a *support* does not move. No gravity acts. In 2D the indenter's mass is
the mass of the slice of thickness ``lattice.thickness`` the model
represents.

The force on the rigid body is the sum over contacts in global-id order
(one ``Allgather`` of the few contact forces, then a sorted sum), so its motion
is bitwise the same on any number of ranks: every step for an indenter, which
moves with it; for a support, whose force is only recorded, at the steps it
is measured. Each body tests only the rows that can reach it (within two
skins at the last rebuild: :meth:`Rigid._candidates`). Recorded for an indenter, along
its initial direction of motion ``e``: contact load ``-F . e`` [N],
displacement ``(X - X0) . e`` [m], speed ``V . e`` [m/s] and energy absorbed
``M (|V0|^2 - |V|^2) / 2`` [J] — the four curves of the paper's Fig. 5.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .blast import work_half


@njit(cache=True)
def rigid_contacts(x, cand, nc, X, R, K, mask, per, f, rows, fv, push):
    """Rows of ``cand[:nc]`` inside the rigid body, and its push on them, added to ``f``.

    ``delta = R - r`` (``r`` the distance to ``X`` over the axes of ``mask``,
    the nearest image along axes with ``per[c] > 0``), ``F = K delta^2`` along
    ``x_i - X`` (with ``push``). Writes the rows and their forces into ``rows`` and ``fv``
    (at least ``nc`` long) and returns how many; the rows come in the order
    of ``cand`` (increasing: the sum into ``f`` and the gathered reaction do
    not depend on which rows outside ``R`` the candidates hold). Without
    ``push`` only the rows within ``R`` are listed (``K``, ``f`` and
    ``fv`` are not used: :meth:`Rigid.apply`'s candidate search). The squared
    distance is summed in axis order; otherwise scalar for scalar the numpy
    expression it replaced (2D runs bitwise the same; in 3D numpy's einsum
    added axes 0 and 2 first, so 3D runs with a rigid body moved in the last
    bits).
    """
    d = x.shape[1]
    a = np.zeros(3)
    m = 0
    for k in range(nc):
        i = cand[k]
        r2 = 0.0
        for c in range(d):
            v = 0.0
            if mask[c]:
                v = x[i, c] - X[c]
                if per[c] > 0.0:
                    v -= per[c] * np.rint(v / per[c])
            a[c] = v
            r2 += v * v
        if not r2 < R * R:
            continue
        rows[m] = i
        m += 1
        if not push:
            continue
        r = math.sqrt(r2)
        delta = R - r
        coef = K * delta * delta / (r if r > 0.0 else 1.0)
        for c in range(d):
            fv[m - 1, c] = coef * a[c]
            f[i, c] += fv[m - 1, c]
    return m


@njit(cache=True)
def rigid_push(x, v, cand, nc, X, R, K, mask, per, f, rows, fv):
    """:func:`rigid_contacts` with ``push``, and the power of the forces on ``v``.

    Returns ``(m, contact_power(fv[:m], v, rows[:m]))`` [W]: one call per body and
    step instead of two.
    """
    m = rigid_contacts(x, cand, nc, X, R, K, mask, per, f, rows, fv, True)
    return m, contact_power(fv[:m], v, rows[:m])


@njit(cache=True)
def moved2(X, X_c, mask):
    """``|X - X_c|^2`` over the axes of ``mask`` [m^2], in axis order."""
    s = 0.0
    for c in range(X.shape[0]):
        if mask[c]:
            s += (X[c] - X_c[c]) * (X[c] - X_c[c])
    return s


@njit(cache=True)
def kick(out, V, c, F):
    """``out = V + c F`` elementwise (``out`` may be ``V``): the body's leapfrog."""
    for k in range(V.shape[0]):
        out[k] = V[k] + c * F[k]


@njit(cache=True)
def most_contacts(recv):
    """The largest count in the gathered buffers of :func:`pack_contacts`."""
    most = 0
    for p in range(recv.shape[0]):
        most = max(most, int(recv[p, 0]))
    return most


@njit(cache=True)
def contact_power(fv, v, rows):
    """``sum_k fv[k] . v[rows[k]]`` [W]: the power of the contact forces ``fv`` on the rows."""
    p = 0.0
    for k in range(rows.shape[0]):
        i = rows[k]
        for c in range(fv.shape[1]):
            p += fv[k, c] * v[i, c]
    return p


@njit(cache=True)
def pack_contacts(send, gid, rows, fv, cap):
    """Write the contact count, then up to ``cap`` rows of (global id, force), into ``send``.

    The ids are stored as doubles (exact below 2^53). The count is the true
    one even above ``cap`` (the rows are then cut off: :meth:`Rigid._reaction`
    gathers again with room for them).
    """
    m = rows.shape[0]
    d = fv.shape[1]
    send[0] = m
    for k in range(min(m, cap)):
        o = 1 + k * (1 + d)
        send[o] = gid[rows[k]]
        for c in range(d):
            send[o + 1 + c] = fv[k, c]


@njit(cache=True)
def sum_reaction(recv, d, out):
    """The body's reaction from the gathered contacts of every rank, into ``out``; their number.

    ``recv[p]`` is rank ``p``'s buffer of :func:`pack_contacts` (all of its
    rows held). The forces are summed in increasing global id from +0.0 (as
    numpy's ``sum`` along axis 0, which it replaced, bitwise) and negated: the
    particles' force on the body. No contact: ``out`` is left as it is (zeros).
    """
    tot = 0
    for p in range(recv.shape[0]):
        tot += int(recv[p, 0])
    if tot == 0:
        return 0
    ids = np.empty(tot)
    at = np.empty(tot, np.int64)  # where each row's force starts, as (rank, offset) flat
    k = 0
    w = recv.shape[1]
    for p in range(recv.shape[0]):
        for q in range(int(recv[p, 0])):
            o = 1 + q * (1 + d)
            ids[k] = recv[p, o]
            at[k] = p * w + o + 1
            k += 1
    order = np.argsort(ids, kind="mergesort")
    flat = recv.reshape(-1)
    acc = np.zeros(d)  # from +0.0, as numpy (an all -0.0 component sums to +0.0)
    for u in range(tot):
        b = at[order[u]]
        for c in range(d):
            acc[c] += flat[b + c]
    for c in range(d):
        out[c] = -acc[c]
    return tot


class Rigid:
    def __init__(self, sim, deck):
        self.deck = deck
        self.name = deck.name
        self.moving = deck.kind == "indenter"
        self.R = deck.radius
        self.M = deck.mass
        s0 = max(law.S0 for law in sim.laws)
        self.K = deck.stiffness if deck.stiffness is not None else 5.0 * s0 / sim.lattice.r0
        self.X = np.array(deck.position, dtype=np.float64)
        self.V = np.array(deck.velocity, dtype=np.float64)  # v_0, then v_{k+1/2}
        self.X0 = self.X.copy()
        v0 = np.linalg.norm(self.V)
        self.e = self.V / v0 if v0 > 0 else np.zeros_like(self.V)
        self.E0 = 0.5 * self.M * float(self.V @ self.V)
        self.mask = np.ones(len(self.X), dtype=bool)
        if deck.shape == "cylinder":
            self.mask["xyz".index(deck.axis)] = False
        lat = sim.lattice
        self._per = np.zeros(len(self.X))  # the period along each axis [m], 0 if none
        for a in lat.periodic:
            self._per[a] = lat.period_length[a]
        d = len(self.X)
        self.F = np.zeros(d)  # force of the particles on the rigid body at step k
        self.Vk = self.V.copy()
        self.rows = np.zeros(0, dtype=np.int64)
        self.fv = np.zeros((0, d))
        self._rows_buf = np.empty(0, dtype=np.int64)
        self._f_buf = np.empty((0, d))
        #: rows that can be inside the body until the list is made again (_candidates)
        self._cand = np.zeros(0, dtype=np.int64)
        self._cand_key = None  # (sim.n_rebuilds, sim.n_refreshes, owned rows) at the list
        self._cand_X = self.X.copy()  # the body's centre then
        self._all = np.zeros(0, dtype=np.int64)  # 0..n_owned-1
        self._cand_buf = np.empty(0, dtype=np.int64)
        #: contacts per rank the reaction's gather holds (grown when a rank has more)
        self._cap = self.GATHER_ROWS
        self._send = np.empty(0)
        self._recv = np.empty((0, 0))
        self._reaction_due = False  # a support's F not summed yet for this step
        self.n_contacts = 0  # contacts on all ranks at the last summed step
        self.work_local = 0.0  # this rank's work of the contact forces on the body
        self.work_pending = 0.0

    def observables(self):
        work = [(f"{self.name}_work", (), "J"), (f"{self.name}_contacts", (), "1")]
        if self.moving:
            return [
                (f"{self.name}_load", (), "N"),
                (f"{self.name}_displacement", (), "m"),
                (f"{self.name}_velocity", (), "m s-1"),
                (f"{self.name}_energy", (), "J"),
            ] + work
        return [(f"{self.name}_force", (len(self.X),), "N")] + work

    #: contacts per rank the reaction's gather holds at least (_reaction)
    GATHER_ROWS = 64

    #: the candidates' reach beyond R, in skins (2: see _candidates; the rest rounding)
    REACH_SKINS = 2.02

    def _candidates(self, sim):
        """The owned rows that can be inside the body at this step, in increasing order.

        Between two updates of the body's lists no particle moves more than
        skin/2 from where it was at a rebuild, or ``(skin + s)/2`` from where
        it was at a refresh of the rows that moved more than ``s``, less than
        a skin (the rebuild check, with contact on it watches every particle;
        ``Simulation._refresh``, ``s = REFRESH_SKINS`` skins). The
        list holds the rows within ``R + 2 skin`` of the centre ``X_c`` when it
        was made, after a rebuild or a refresh or once the centre has moved
        more than one skin from ``X_c``. A particle then has moved less than a
        skin since the list was made and the centre at most one, so a row
        outside the list is farther than ``R`` from the centre:
        the contacts, their order and their sums are those of a pass over all
        rows. Without contact the check does not watch rows without a bond,
        and every row is a candidate.
        """
        n = sim.store.n_owned
        if len(self._all) != n:
            self._all = np.arange(n, dtype=np.int64)
        if not sim.contact.enabled:
            return self._all, n
        key = (sim.n_rebuilds, sim.n_refreshes, n)
        # (a support never moves: only the key can make its list stale)
        moved = self.moving and moved2(self.X, self._cand_X, self.mask) > sim.skin * sim.skin
        if key != self._cand_key or moved:
            reach = self.R + self.REACH_SKINS * sim.skin
            m = rigid_contacts(sim.store.x, self._all, n, self.X, reach, 0.0, self.mask,
                               self._per, sim.f, self._cand_buf, self._f_buf, False)  # fmt: skip
            self._cand = self._cand_buf[:m].copy()
            self._cand_key = key
            self._cand_X = self.X.copy()
        return self._cand, len(self._cand)

    def apply(self, sim) -> None:
        st = sim.store
        n = st.n_owned
        if len(self._rows_buf) < n:  # (grown with the rank's rows: rebalancing)
            self._rows_buf = np.empty(n, dtype=np.int64)
            self._cand_buf = np.empty(n, dtype=np.int64)
            self._f_buf = np.empty((n, len(self.X)))
        cand, nc = self._candidates(sim)
        m, power = rigid_push(st.x, st.v, cand, nc, self.X, self.R, self.K, self.mask,
                              self._per, sim.f, self._rows_buf, self._f_buf)  # fmt: skip
        # views: nothing writes the buffers before after_integrate and measure have read
        # them (the candidate search has its own)
        self.rows, self.fv = self._rows_buf[:m], self._f_buf[:m]
        self.work_pending = work_half(sim, power) if m else 0.0
        if not self.moving:  # a support's reaction is read by measure() only: summed there
            self._reaction_due = True
            return
        self.F = self._reaction(sim)
        if sim.step_index == 0 or self.n_contacts == 0:  # (no contact: no kick, exactly V)
            self.Vk[:] = self.V
        else:
            kick(self.Vk, self.V, 0.5 * sim.dt_prev / self.M, self.F)

    def _reaction(self, sim) -> np.ndarray:
        """The particles' force on the body at this step [N]: the contacts of all ranks
        summed in global-id order (collective). Sets ``n_contacts``.

        One ``Allgather`` of a fixed-size buffer per call: each rank's count, then
        up to ``_cap`` rows of (global id, force). When a rank has more contacts
        than that (every rank sees it in the gathered counts), all grow the
        capacity to the next power of two above the largest count and gather
        again, so the sum never depends on the capacity; when the largest count
        falls below an eighth of it, all shrink it for the next call (to a power
        of two above twice that count, at least ``GATHER_ROWS``).
        """
        rows, fv = self.rows, self.fv
        d = fv.shape[1]
        while True:
            w = 1 + self._cap * (1 + d)
            if self._send.shape[0] != w:
                self._send = np.empty(w)
                self._recv = np.empty((sim.comm.Get_size(), w))
            pack_contacts(self._send, sim.store.gid, rows, fv, self._cap)
            sim.comm.Allgather(self._send, self._recv)
            most = most_contacts(self._recv)
            if most <= self._cap:
                break
            self._cap = 1 << most.bit_length()  # the same on every rank
        out = np.zeros(d)
        self.n_contacts = sum_reaction(self._recv, d, out)
        if 8 * most < self._cap and self._cap > self.GATHER_ROWS:
            # the busiest rank has far fewer contacts than the buffer holds: shrink it for
            # the next gather (every rank alike), so that a brief crowd does not set
            # the traffic of every later step (ranks x capacity rows per rank)
            self._cap = max(self.GATHER_ROWS, 1 << (2 * most).bit_length())
        return out

    def after_integrate(self, sim) -> None:
        if len(self.rows):  # (no contact on this rank: no work)
            p = contact_power(self.fv, sim.store.v, self.rows)  # at v_{k+1/2}
            self.work_local += self.work_pending + 0.5 * sim.dt * p
        self.work_pending = 0.0
        if self.moving:
            # Eq. 16 on the first step; the two half-kicks around t_k (see Simulation.set_dt)
            h = 0.5 * sim.dt if sim.step_index == 0 else 0.5 * (sim.dt_prev + sim.dt)
            kick(self.V, self.V, h / self.M, self.F)  # (in place: V, X are the body's own)
            kick(self.X, self.X, sim.dt, self.V)

    def measure(self, sim) -> dict:
        if not self.moving:
            if self._reaction_due:  # (measure runs at the same steps on every rank)
                self.F = self._reaction(sim)
                self._reaction_due = False
            return {f"{self.name}_force": -self.F, f"{self.name}_contacts": float(self.n_contacts)}
        return {
            f"{self.name}_contacts": float(self.n_contacts),
            f"{self.name}_load": float(-self.F @ self.e),
            f"{self.name}_displacement": float((self.X - self.X0) @ self.e),
            f"{self.name}_velocity": float(self.Vk @ self.e),
            f"{self.name}_energy": self.E0 - 0.5 * self.M * float(self.Vk @ self.Vk),
        }

    def state(self):
        return np.concatenate([self.X, self.V])

    def set_state(self, a) -> None:
        d = len(self.X)
        self.X = np.array(a[:d], dtype=np.float64)
        self.V = np.array(a[d:], dtype=np.float64)
        self._cand_key = None  # the candidates were found around the old centre
