"""Bond states: what a slot ``state[i, s]`` of particle ``i`` holds, and the break log.

A particle has a slot per lattice direction (6 in 2D, 12 in 3D); ``nbr[i, s]``
is the local row of the partner in slot ``s`` and ``state[i, s]`` one of

* ``NO_BOND`` (0): no neighbour in that lattice direction at the start,
* ``INTACT`` (1),
* ``BROKEN_NOW`` (3): broke in the force call just made (the caller logs it and
  turns it into ``BROKEN``, :func:`take_broken_now`),
* ``BROKEN`` (2): broken for good,
* ``WRAP`` (4): intact, across a periodic boundary (``lattice.periodic``).
  The bond kernels skip it (they compute ``INTACT`` slots, and broken ones
  for their pair's contact);
  :func:`pmpar.kernels.bonds.wrap_bond_forces` adds these bonds after all
  others, each endpoint its own term from the nearest-image separation
  (exactly antisymmetric, so both ends still take the same breaking decision).

States only ever go from intact to broken between rebuilds: the plans and runs
built at a rebuild (:mod:`pmpar.kernels.plan`, :mod:`pmpar.kernels.runs`) stay
valid until the next (which may keep them: :func:`pmpar.kernels.plan.slot_classes`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

NO_BOND = 0
INTACT = 1
BROKEN = 2
BROKEN_NOW = 3
WRAP = 4


@njit(cache=True, inline="always")
def _bonded(st):
    """Is a slot in state ``st`` an intact bond (INTACT, or WRAP across a period)?"""
    return st == INTACT or st == WRAP


#: a byte BROKEN_NOW in every byte of a word, and the bytes' low and high bits
_MARKS = np.uint64(0x0101010101010101 * BROKEN_NOW)
_LOW = np.uint64(0x0101010101010101)
_HIGH = np.uint64(0x8080808080808080)


@njit(cache=True)
def take_broken_now(state, m=-1):
    """Rows and slots of the bonds marked BROKEN_NOW, which become BROKEN (in place).

    In row order, and slot order within a row. ``m``: how many marks there
    are (the bond kernels' ``n_slots`` summed: each marks a slot once), or -1
    to count them first (a pass over the flat state, 40 % of the scan on the
    cracked 3D wall's 3 MB); more marks than ``m`` raise. Few bonds break in
    a step, so the scan reads the state 32 bytes at a time and looks into the
    bytes only where a word holds a mark (``haszero(w ^ marks)``, exact for
    "any byte").
    """
    z = state.shape[1]
    sf = state.reshape(-1)
    n = sf.shape[0]
    if m < 0:
        m = 0
        for k in range(n):
            m += sf[k] == BROKEN_NOW
    rows = np.empty(m, dtype=np.int64)
    slots = np.empty(m, dtype=np.int64)
    if m == 0:
        return rows, slots
    n8 = n // 8
    words = sf[: 8 * n8].view(np.uint64)
    found = 0
    for q in range(0, n8 + 1, 4):  # four words at a time; the bytes past them last
        if q + 4 <= n8:
            hit = np.uint64(0)
            for u in range(4):
                v = words[q + u] ^ _MARKS
                hit |= (v - _LOW) & ~v & _HIGH
            if hit == 0:  # no byte of the four words is a mark
                continue
        for k in range(8 * q, min(8 * q + 32, n)):
            if sf[k] == BROKEN_NOW:
                if found == m:
                    raise ValueError("take_broken_now: more BROKEN_NOW marks than m")
                sf[k] = BROKEN
                rows[found] = k // z
                slots[found] = k % z
                found += 1
    return rows[:found], slots[:found]


@njit(cache=True, inline="always")
def _broken(st):
    """Is a slot in state ``st`` a broken bond (BROKEN, or BROKEN_NOW in this step)?"""
    return st == BROKEN or st == BROKEN_NOW


@njit(cache=True)
def break_events(gid, x, nbr, rows, slots, step, time, out):
    """The break log's rows of this step's broken bonds, each at its smaller-id end.

    For each ``(rows[k], slots[k])`` whose row has the smaller global id of the
    bond's two, in the order given, a row of ``out`` (at least ``len(rows)``
    rows, ``4 + d`` columns): ``id_i, id_j, step, time [s]`` and the bond's
    midpoint ``0.5 (x_i + x_j)`` [m]. Returns how many rows were written.
    """
    d = x.shape[1]
    m = 0
    for k in range(rows.shape[0]):
        i = rows[k]
        j = nbr[i, slots[k]]
        if not gid[i] < gid[j]:
            continue
        out[m, 0] = gid[i]
        out[m, 1] = gid[j]
        out[m, 2] = step
        out[m, 3] = time
        for c in range(d):
            out[m, 4 + c] = 0.5 * (x[i, c] + x[j, c])
        m += 1
    return m
