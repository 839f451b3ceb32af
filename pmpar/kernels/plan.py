"""What the step loop sets up for the bond kernels at a rebuild, and the order checks.

* :func:`bond_plan`: the split of the owned rows into the longest run that
  needs no ghost (pushed while the ghost positions travel) and the rest
  (pulled after), with :func:`rows_pulling_below`;
* :func:`hold_rows`: the rows a fused push must not advance;
* :func:`check_slot_order`, :func:`unsorted_rows`: that the slots and rows are
  in the order the sums assume (see :mod:`pmpar.kernels.bonds`);
* :func:`slot_classes`: what the plan, the runs and those checks read of the
  slots, to tell when a rebuild can keep them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .state import INTACT, WRAP, _broken


@njit(cache=True, inline="always")
def _paired(st, contact):
    """Does the slot name a partner whose position the row needs: an intact bond, or
    (with ``contact``) a broken one, the pair's contact?"""
    return st == INTACT or (contact and _broken(st))


@njit(cache=True)
def bond_plan(nbr, state, n_owned, backward, contact=True):
    """Split the owned rows for the overlapped force computation.

    Returns ``(lo, hi, pull_rows)``: ``lo..hi-1`` is the longest run of rows
    without an intact or broken bond to a ghost (computed by push while ghost
    positions travel; a broken bond's pair is in contact there), ``pull_rows``
    those of its rows with such a bond to a row ``< lo`` (without ``contact``
    broken bonds need nothing). Bonds only ever break, so the plan stays valid
    until the next rebuild.
    """
    z = nbr.shape[1]
    best_lo = 0
    best_hi = 0
    run_lo = 0
    for i in range(n_owned + 1):
        ghost = False
        if i < n_owned:
            for s in range(z):
                if _paired(state[i, s], contact) and nbr[i, s] >= n_owned:
                    ghost = True
                    break
        if i == n_owned or ghost:
            if i - run_lo > best_hi - best_lo:
                best_lo = run_lo
                best_hi = i
            run_lo = i + 1
    return best_lo, best_hi, rows_pulling_below(nbr, state, best_lo, best_hi, backward, contact)


@njit(cache=True, inline="always")
def _pulls_below(nbr, state, i, lo, backward, contact):
    for t in range(backward.shape[0]):
        s = backward[t]
        if _paired(state[i, s], contact) and 0 <= nbr[i, s] < lo:
            return 1
    return 0


@njit(cache=True)
def rows_pulling_below(nbr, state, lo, hi, backward, contact=True):
    """Rows in ``lo..hi-1`` with an intact or broken backward bond to a row ``< lo``, increasing."""
    m = 0
    for i in range(lo, hi):  # count first: no row-sized temporary
        m += _pulls_below(nbr, state, i, lo, backward, contact)
    rows = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(lo, hi):
        if _pulls_below(nbr, state, i, lo, backward, contact):
            rows[m] = i
            m += 1
    return rows


@njit(cache=True)
def hold_rows(nbr, state, lo, hi, contact_rows, hold, contact=True):
    """Mark (1) rows of ``lo..hi-1`` that a fused push must not advance.

    A row is held if it has an intact or (with ``contact``) broken bond to a
    row outside ``lo..hi-1`` (that row reads its position after the push), a bond across
    a periodic boundary (WRAP: added after the push), or pairs in the contact
    lists (``contact_rows``; their forces are added after the push). ``hold``
    is reset first.
    """
    hold[:] = 0
    for i in range(lo, hi):
        for s in range(nbr.shape[1]):
            j = nbr[i, s]
            # a WRAP bond's force is added after the push (wrap_bond_forces)
            paired = _paired(state[i, s], contact) and j >= 0
            if (paired and (j < lo or j >= hi)) or state[i, s] == WRAP:
                hold[i] = 1
                break
    for k in range(contact_rows.shape[0]):
        hold[contact_rows[k]] = 1


@njit(cache=True)
def check_slot_order(gid, nbr, forward, state):
    """Bonds of the owned rows that contradict ``forward`` (partner id larger <=> forward).

    WRAP slots (across a periodic boundary) are not summed by slot order and
    not checked.
    """
    bad = 0
    for i in range(nbr.shape[0]):
        for s in range(nbr.shape[1]):
            j = nbr[i, s]
            if j >= 0 and state[i, s] != WRAP and (gid[j] > gid[i]) != forward[s]:
                bad += 1
    return bad


@njit(cache=True)
def unsorted_rows(gid, n):
    """Owned rows whose id is not larger than the previous row's (0: strictly increasing)."""
    bad = 0
    for i in range(1, n):
        if gid[i] <= gid[i - 1]:
            bad += 1
    return bad


#: slot classes of :func:`slot_classes`
SLOT_NONE, SLOT_OWNED, SLOT_GHOST, SLOT_ABSENT, SLOT_WRAP = 0, 1, 2, 3, 4


@njit(cache=True, inline="always")
def _slot_class(st, j, n_owned, contact):
    if st == WRAP:
        return SLOT_WRAP
    if not _paired(st, contact):
        return SLOT_NONE
    if j < 0:
        return SLOT_ABSENT
    return SLOT_GHOST if j >= n_owned else SLOT_OWNED


@njit(cache=True)
def slot_classes(nbr, state, n_owned, contact=True):
    """Per slot of the owned rows, what a plan and the runs see of it, compactly.

    A slot's class is ``SLOT_WRAP`` for a bond across a periodic boundary; for
    a slot whose partner the row needs (an intact bond, or with ``contact`` a
    broken one: :func:`_paired`) ``SLOT_OWNED``, ``SLOT_GHOST`` or
    ``SLOT_ABSENT`` (the partner is not here: a broken bond's, gone beyond the
    halo); else ``SLOT_NONE``. :func:`bond_plan` and the run cuts of
    :func:`pmpar.kernels.runs.bond_runs` read nothing else of the slots but
    the partners' owned rows and whether a ``SLOT_NONE`` slot is ``NO_BOND``
    (which no run changes: a bond is never made, and without contact
    ``BROKEN`` and ``NO_BOND`` differ only where a state is set by hand);
    :func:`check_slot_order` reads the partners' ids, which the lattice
    fixes. With the same owned rows (no particle migrated) and the same
    classes they come out the same, and only the runs' spans
    (:func:`pmpar.kernels.runs.refresh_spans`) follow the states.

    Returns the classes as two arrays, equal for equal classes: a bitmap of
    the ``SLOT_OWNED`` slots (uint8, slot ``k = i z + s`` in bit ``k % 8`` of
    byte ``k // 8``) and, increasing, ``8 k + class`` of every other slot
    that is not ``SLOT_NONE`` (int64; few: the partners across the slab
    faces and the period, and broken bonds' partners gone far). So they cost
    an eighth of a byte per slot instead of a byte.
    """
    z = state.shape[1]
    bits = np.zeros((n_owned * z + 7) // 8, dtype=np.uint8)
    m = 0
    for i in range(n_owned):
        for s in range(z):
            c = _slot_class(state[i, s], nbr[i, s], n_owned, contact)
            m += c != SLOT_NONE and c != SLOT_OWNED
    other = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(n_owned):
        for s in range(z):
            c = _slot_class(state[i, s], nbr[i, s], n_owned, contact)
            k = i * z + s
            if c == SLOT_OWNED:
                bits[k // 8] |= np.uint8(1 << (k % 8))
            elif c != SLOT_NONE:
                other[m] = 8 * k + c
                m += 1
    return bits, other
