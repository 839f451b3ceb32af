"""Compiled kernels of the start-up (:func:`pmpar.body.build`).

The body is generated a few lattice planes at a time, in global-id order
(plane along the decomposition axis, then the lattice key of
:meth:`pmpar.lattice.Lattice.key`), so that nothing of the size of the body
is ever sorted or copied:

* :func:`plane_sites` lists the integer coordinates of the box sites of a
  range of planes, already in (plane, key) order;
* :func:`scatter_planes` marks the sites that hold a particle (regions and
  voids applied) in a small ring of dense per-plane occupancy grids that
  holds only the planes one bond reach around the planes being finished;
* :func:`bond_states` reads each particle's lattice neighbours from that ring.

Lattice sites (see :mod:`pmpar.lattice`):

* triangular: ``(X, Y)`` with ``X = Y (mod 2)``;
* FCC: ``(X, Y, Z)`` with ``s = Z mod 3``, ``Y = 3 j + s`` and
  ``X = (j & 1) + [s == 1] (mod 2)``;

each inside the box ``0 <= ic <= imax``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .kernels import INTACT, NO_BOND, WRAP


@njit(cache=True)
def _fcc_plane(imax, axis, q, out, m, write):
    """Sites of FCC plane ``q`` along ``axis`` in key order (Z, then Y, then X).

    Parameters
    ----------
    imax : (3,) int64
        Largest integer coordinate inside the box, per axis.
    axis : int
        Plane axis.
    q : int
        Plane index, ``0 <= q <= imax[axis]``.
    out : (n, 3) int64
        Output rows (only written if ``write``).
    m : int
        First row to write.
    write : bool
        False: only count.

    Returns
    -------
    int
        ``m`` plus the number of sites of the plane.
    """
    if axis == 0:
        for z in range(imax[2] + 1):
            s = z % 3
            for y in range(s, imax[1] + 1, 3):
                j = (y - s) // 3
                px = ((j & 1) + (1 if s == 1 else 0)) & 1
                if (q & 1) == px:
                    if write:
                        out[m, 0] = q
                        out[m, 1] = y
                        out[m, 2] = z
                    m += 1
    elif axis == 1:
        for z in range(imax[2] + 1):
            s = z % 3
            if q < s or (q - s) % 3 != 0:
                continue
            j = (q - s) // 3
            px = ((j & 1) + (1 if s == 1 else 0)) & 1
            for x in range(px, imax[0] + 1, 2):
                if write:
                    out[m, 0] = x
                    out[m, 1] = q
                    out[m, 2] = z
                m += 1
    else:
        s = q % 3
        for y in range(s, imax[1] + 1, 3):
            j = (y - s) // 3
            px = ((j & 1) + (1 if s == 1 else 0)) & 1
            for x in range(px, imax[0] + 1, 2):
                if write:
                    out[m, 0] = x
                    out[m, 1] = y
                    out[m, 2] = q
                m += 1
    return m


@njit(cache=True)
def _tri_plane(imax, axis, q, out, m, write):
    """Sites of triangular plane ``q`` along ``axis`` in key order (Y, then X).

    Parameters as :func:`_fcc_plane` (``imax`` and ``out`` with 2 columns).
    """
    if axis == 0:
        for y in range(q & 1, imax[1] + 1, 2):
            if write:
                out[m, 0] = q
                out[m, 1] = y
            m += 1
    else:
        for x in range(q & 1, imax[0] + 1, 2):
            if write:
                out[m, 0] = x
                out[m, 1] = q
            m += 1
    return m


@njit(cache=True)
def plane_sites(fcc, imax, axis, q0, q1):
    """Integer coordinates of the box sites of planes ``q0 <= ic[axis] < q1``.

    Parameters
    ----------
    fcc : bool
        FCC (3D) or triangular (2D) lattice.
    imax : (d,) int64
        Largest integer coordinate inside the box, per axis.
    axis : int
        Plane axis.
    q0, q1 : int
        Plane range (clipped to the box).

    Returns
    -------
    (n, d) int64
        Sorted by (plane, lattice key): the order of the global ids.
    """
    d = imax.shape[0]
    a = max(q0, 0)
    b = min(q1, imax[axis] + 1)
    dummy = np.empty((0, d), dtype=np.int64)
    n = 0
    for q in range(a, b):
        n = (
            _fcc_plane(imax, axis, q, dummy, n, False)
            if fcc
            else _tri_plane(imax, axis, q, dummy, n, False)
        )
    out = np.empty((n, d), dtype=np.int64)
    m = 0
    for q in range(a, b):
        m = (
            _fcc_plane(imax, axis, q, out, m, True)
            if fcc
            else _tri_plane(imax, axis, q, out, m, True)
        )
    return out


@njit(cache=True)
def plane_counts(ic, mat, axis, q0, counts):
    """Add the particles (``mat >= 0``) of each plane to ``counts[plane - q0]``.

    Parameters
    ----------
    ic : (n, d) int64
        Integer coordinates of sites.
    mat : (n,) int32
        Material per site, -1: no particle.
    axis : int
        Plane axis.
    q0 : int
        Plane of ``counts[0]``.
    counts : (m,) int64
        Particles per plane, updated in place.
    """
    for i in range(ic.shape[0]):
        if mat[i] >= 0:
            counts[ic[i, axis] - q0] += 1


@njit(cache=True)
def scatter_planes(ring, q_base, ic, mat, axis, u_ax, v_ax):
    """Mark the sites in the ring of per-plane occupancy grids (1: a particle, 0: none).

    Parameters
    ----------
    ring : (w, n_u, n_v) int8
        Ring of dense grids: plane ``q`` lives in ``ring[(q - q_base) % w]``,
        indexed by the site's coordinates along ``u_ax`` and ``v_ax``; cells
        that are no lattice site stay as they are (0 after a clear).
    q_base : int
        Any plane with ring slot 0.
    ic : (n, d) int64
        Integer coordinates of the sites.
    mat : (n,) int32
        Material per site, -1: no particle.
    axis, u_ax, v_ax : int
        Plane axis and the two other axes (``v_ax = -1`` in 2D).
    """
    w = ring.shape[0]
    for i in range(ic.shape[0]):
        slot = (ic[i, axis] - q_base) % w
        v = ic[i, v_ax] if v_ax >= 0 else 0
        ring[slot, ic[i, u_ax], v] = 1 if mat[i] >= 0 else 0


@njit(cache=True)
def compact_rows(ic, mat_in, x_in, r0, r1, n_key, key, x, mat):
    """Copy the particles (``mat_in >= 0``) of rows ``r0..r1-1`` to the outputs, in order.

    Parameters
    ----------
    ic : (n, d) int64
        Integer coordinates of the sites.
    mat_in : (n,) int32
        Material per site, -1: no particle.
    x_in : (n, d) float64
        Positions of the sites [m] (copied bit for bit).
    r0, r1 : int
        Row range.
    n_key : (d,) int64
        The key's radix per axis, ``n_planes + 4``.
    key : (m,) int64
        Output lattice keys, exactly :meth:`pmpar.lattice.Lattice.key`.
    x : (m, d) float64
        Output positions [m].
    mat : (m,) int32
        Output materials.

    Returns
    -------
    int
        Number of rows written.
    """
    d = ic.shape[1]
    m = 0
    for i in range(r0, r1):
        if mat_in[i] < 0:
            continue
        k = ic[i, d - 1] + 2
        for ax in range(d - 2, -1, -1):
            k = k * n_key[ax] + ic[i, ax] + 2
        key[m] = k
        for c in range(d):
            x[m, c] = x_in[i, c]
        mat[m] = mat_in[i]
        m += 1
    return m


@njit(cache=True)
def bond_states(
    key, n_key, imax, offsets, ring, q_base, axis, u_ax, v_ax, period, state, n_bonds0
):  # fmt: skip
    """Initial bond state of each particle from the materials of its lattice neighbours.

    Slot ``s`` is INTACT if the site ``ic + offsets[s]`` is inside the box and
    holds a particle (occupied in the ring), NO_BOND otherwise. Along a
    periodic axis (``period[a] > 0``, never the plane axis) the site is
    wrapped into ``0..period[a]-1`` first; a bond that crosses the period
    is WRAP instead of INTACT (its force is computed by
    :func:`pmpar.kernels.wrap_bond_forces`, with the nearest image).

    Parameters
    ----------
    key : (n,) int64
        Lattice keys of the particles (:meth:`pmpar.lattice.Lattice.key`).
    n_key : (d,) int64
        The key's radix per axis, ``n_planes + 4``.
    imax : (d,) int64
        Largest integer coordinate inside the box, per axis.
    offsets : (z, d) int64
        Neighbour offsets in integer coordinates, in slot order.
    ring : (w, n_u, n_v) int8
        Occupancy of the planes around the particles' (see :func:`scatter_planes`);
        every plane within one bond of the particles must be in it.
    q_base : int
        Any plane with ring slot 0.
    axis, u_ax, v_ax : int
        Plane axis and the two other axes (``v_ax = -1`` in 2D).
    period : (d,) int64
        Sites per period along each axis, 0 where not periodic.
    state : (n, z) int8
        Output bond states.
    n_bonds0 : (n,) int8
        Output number of INTACT slots.
    """
    n = key.shape[0]
    d = imax.shape[0]
    z = offsets.shape[0]
    w, n_u, n_v = ring.shape
    flat = ring.reshape(-1)
    # offsets and bounds along (axis, u, v); in 2D v is a dummy axis of one cell
    da = offsets[:, axis].copy()
    duv = np.empty(z, dtype=np.int64)  # flat offset within a plane
    du = offsets[:, u_ax].copy()
    dv = np.zeros(z, dtype=np.int64)
    if v_ax >= 0:
        dv[:] = offsets[:, v_ax]
    for s in range(z):
        duv[s] = du[s] * n_v + dv[s]
    ra, ru, rv = np.abs(da).max(), np.abs(du).max(), np.abs(dv).max()
    ma, mu = imax[axis], imax[u_ax]
    mv = imax[v_ax] if v_ax >= 0 else 0
    pu = period[u_ax]
    pv = period[v_ax] if v_ax >= 0 else 0
    plane_cells = n_u * n_v
    c = np.zeros(3, dtype=np.int64)
    for i in range(n):
        k = key[i]
        for ax in range(d - 1):
            c[ax] = k % n_key[ax] - 2
            k = k // n_key[ax]
        c[d - 1] = k - 2
        ca, cu = c[axis], c[u_ax]
        cv = c[v_ax] if v_ax >= 0 else 0
        slot0 = (ca - q_base) % w
        cell = cu * n_v + cv
        interior = (
            ca >= ra and ca + ra <= ma and cu >= ru and cu + ru <= mu and cv >= rv and cv + rv <= mv
        )
        nb = 0
        for s in range(z):
            there = cell + duv[s]
            bonded = INTACT
            if not interior:
                a_, u_, v_ = ca + da[s], cu + du[s], cv + dv[s]
                if pu > 0 and (u_ < 0 or u_ > mu):
                    u_ %= pu
                    bonded = WRAP
                if pv > 0 and (v_ < 0 or v_ > mv):
                    v_ %= pv
                    bonded = WRAP
                if a_ < 0 or a_ > ma or u_ < 0 or u_ > mu or v_ < 0 or v_ > mv:
                    state[i, s] = NO_BOND
                    continue
                there = u_ * n_v + v_
            slot = slot0 + da[s]
            if slot >= w:
                slot -= w
            elif slot < 0:
                slot += w
            if flat[slot * plane_cells + there] != 0:
                state[i, s] = bonded
                nb += 1
            else:
                state[i, s] = NO_BOND
        n_bonds0[i] = nb
