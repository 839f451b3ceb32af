"""The vectorised push: runs of rows whose bonds the compiler can vectorise.

A run (:func:`bond_runs`, cut at a rebuild by :func:`_scan_runs`, or kept by
one, with its spans found again by :func:`refresh_spans`) is a range
of consecutive rows of one material in which the partner in each forward
slot is a fixed number of rows further on (a line of the lattice). The push
kernel (:mod:`pmpar.kernels.bonds`) computes such a run with the loops of
:func:`_make_run_kernels`: the terms of the forward bonds (Eq. 15, Eq. 1 with
integer exponents, or the softening law; Eq. 5 for the direction), the
bonds that break in the step (:func:`run_breaks`, which turns their terms
into their pairs' contact terms: the run stays vectorised), their sum into
the forces in the scalar push's order, and a fused leapfrog (Eqs. 17-18) of
the run; bitwise what the scalar rows give. The buffers the
loops use (:data:`_TERMS`, :data:`_SCRATCH`) live here too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .laws import _KIND, _P, _Q, IPOW_MAX, _fail_energy, _ipow
from .leapfrog import _advance, _watched
from .state import BROKEN, BROKEN_NOW, INTACT, NO_BOND, WRAP, _broken

#: rows per run of the vectorised push at most (its term buffer, ZH x D x
#: RUN_MAX doubles, is 12 kB in 2D and at most 36 kB in 3D, where lattice
#: lines are shorter: it stays in L1)
RUN_MAX = 256
#: and at least, per dimension (shorter runs are not worth the loop set-up)
RUN_MIN_2D = 2
RUN_MIN_3D = 8


# Vectorised push (bond_runs, _make_run_kernels): in a run of rows whose
# partner in each forward slot is a fixed number of rows further on, the terms
# of one slot are a loop over contiguous rows. run_sum then subtracts them
# from the partners slot by slot in decreasing offset (a partner gets its
# backward terms in increasing id: smaller ids sit further back) and adds each
# row's own terms in slot order: per row, the same operations in the same
# order as the scalar push. A broken bond contributes its pair's contact
# term, as the scalar push computes it; other slots, and broken bonds out of
# reach, contribute +0.0 (chosen after the product: a non-finite position of
# a row that is not a partner does not leak in), which changes no bit of a sum
# as long as f holds no -0.0 (in a Simulation it cannot: f starts at +0.0 and
# only accumulates).
# (The order itself, and the scalar push: above _make_bond_kernels in
# pmpar.kernels.bonds.)


def _make_run_kernels(D, KIND=0):
    """Compile the vectorised run loops of the push kernel for dimension ``D``.

    ``run_terms`` is compiled for one law kind ``KIND`` (0 Eq. 15, 1 Eq. 1, 2
    the softening law; the caller picks the one of the run's law): with the
    kind a runtime flag, LLVM if-converted the loop and every linear bond
    paid Eq. 1's and the softening branch's divides too (the pristine FCC
    block 13 % slower from 0f9b025 on, measured interleaved).

    Module-level functions (not closures of the push kernel): a compiled
    function referenced from a closure cell would change numba's cache key in
    every process, and the push kernel would be recompiled at every start.
    The two run loops are inlined into the push kernel (numba IR): called per
    run, each call paid an atomic NRT incref and decref for every array
    passed, 8 % of a step. ``advance_rows`` (the row-by-row fused leapfrog of
    a run with held, boundary or mixed-material rows) and ``run_breaks`` (only
    for a run in which a bond breaks now) are ordinary calls.
    """
    Z = 6 if D == 2 else 12
    ZH = Z // 2
    LJ = KIND == 1
    SOFT = KIND == 2

    @njit(cache=True, error_model="numpy", inline="always")
    def run_terms(xf, sf, a, m, fwd, offs, span, b, S0, r0, rt, rc, G, H, ip, iq, rp, dc, kb, T):
        """Terms of the forward bonds of rows ``a..a+m-1`` (one run, one law), into ``T``.

        The law is the compiled kind's: Eq. 15 (``S0``, ``r0``), Eq. 1 with
        integer exponents ``ip, iq <= IPOW_MAX`` (``G``, ``H``), or the
        softening law (Eq. 15 to the peak at ``rp``, then linear to zero at
        ``rt``), as the scalar rows compute them (:func:`_force`, :func:`_ipow`):
        bitwise the same terms.

        Rows of run ``b`` find the partner in slot ``fwd[t]`` at the row
        ``offs[b, t]`` further on (:func:`bond_runs`), so every slot is a loop over
        contiguous rows that the compiler vectorises (sqrt and divide included).
        A broken bond's slot gets the contact term ``kb (dc - r) / r`` of the
        pair (``kb = contact.stiffness * S0``, ``dc`` the contact distance)
        where it is closer than ``dc``; other slots get a zero term. Where slot
        ``t`` is intact exactly in rows ``span[b, t, 0]..span[b, t, 1]-1`` of
        the run and broken in none (a lattice line: all rows but those at its
        ends, :func:`bond_runs`), the states are not read: read from
        ``state[i, s]``, ``Z`` bytes apart, they cost a scalar load and insert
        per row. Nor are they where the slot has no intact row and is broken
        exactly in rows ``-2 - span[b, t, 0]..span[b, t, 1]-1`` (rubble): the
        loop computes the contact terms alone, without the law's or the
        masks. Returns the slots in which a bond of the run breaks now, as
        bits (bit ``t`` for slot ``fwd[t]``; 0: none): their terms in ``T``
        are then the law's, and :func:`run_breaks` breaks those bonds and
        writes the terms the scalar rows would give. Nothing else is written.
        """
        d = D
        n_break = 0
        brk = np.int64(0)  # bit t: a bond in slot fwd[t] breaks now
        dc2 = dc * dc
        # xf, sf: x and state flat, indexed with compile-time strides (with x[i, c]
        # the row stride is the runtime x.shape[1], LLVM versions the loop on
        # "stride == 1", which never holds, and the vector loop never runs)
        for t in range(ZH):
            s = np.uint64(fwd[t])
            # (offs and span are indexed with b, not sliced: a view costs an atomic
            # incref and decref)
            o = offs[b, t]
            k0 = span[b, t, 0]
            if k0 >= 0:  # the intact rows known: no state reads, no selects
                k1 = span[b, t, 1]
                for q in range(d * k0):
                    T[t, q] = 0.0
                for k in range(k0, k1):
                    # unsigned rows: no negative-index wraparound, so the loop vectorises
                    pi = np.uint64(d) * np.uint64(a + k)
                    pj = np.uint64(d) * np.uint64(a + k + o)
                    d0 = xf[pi] - xf[pj]
                    d1 = xf[pi + np.uint64(1)] - xf[pj + np.uint64(1)]
                    r2 = d0 * d0 + d1 * d1
                    d2 = 0.0
                    if d == 3:
                        d2 = xf[pi + np.uint64(2)] - xf[pj + np.uint64(2)]
                        r2 += d2 * d2
                    r = math.sqrt(r2)
                    if LJ:  # Eq. 1, Eq. 5 (a compile-time constant: the others pruned)
                        ir = 1.0 / r
                        c = (-G * _ipow(ir, ip) + H * _ipow(ir, iq)) / r
                    elif SOFT and r > rp:  # the softening branch, as _force writes it
                        c = -S0 * (rp - r0) * (rt - r) / (rt - rp) / r
                    else:
                        c = -S0 * (r - r0) / r  # Eq. 15, Eq. 5, as in the scalar rows
                    n_break += (r > rt) | (r < rc)
                    # T[t] holds the run's terms like f holds forces: (row, component)
                    kk = np.uint64(d) * np.uint64(k)  # unsigned all through: no wraparound
                    T[t, kk] = c * d0
                    T[t, kk + np.uint64(1)] = c * d1
                    if d == 3:
                        T[t, kk + np.uint64(2)] = c * d2
                for q in range(d * k1, d * m):
                    T[t, q] = 0.0
                if n_break:
                    brk |= np.int64(1) << np.int64(t)
                    n_break = 0
                continue
            if k0 <= -2:  # rubble: no intact row, the broken ones known: contact terms only
                k0 = -2 - k0
                k1 = span[b, t, 1]
                for q in range(d * k0):
                    T[t, q] = 0.0
                for k in range(k0, k1):
                    pi = np.uint64(d) * np.uint64(a + k)
                    pj = np.uint64(d) * np.uint64(a + k + o)
                    d0 = xf[pi] - xf[pj]
                    d1 = xf[pi + np.uint64(1)] - xf[pj + np.uint64(1)]
                    r2 = d0 * d0 + d1 * d1
                    d2 = 0.0
                    if d == 3:
                        d2 = xf[pi + np.uint64(2)] - xf[pj + np.uint64(2)]
                        r2 += d2 * d2
                    r = math.sqrt(r2)
                    # the pair's contact where it is in reach, as in the loop below (bitwise)
                    touch = (r2 < dc2) & (r2 > 0.0)
                    cc = kb * (dc - r) / r
                    kk = np.uint64(d) * np.uint64(k)
                    T[t, kk] = cc * d0 if touch else 0.0
                    T[t, kk + np.uint64(1)] = cc * d1 if touch else 0.0
                    if d == 3:
                        T[t, kk + np.uint64(2)] = cc * d2 if touch else 0.0
                for q in range(d * k1, d * m):
                    T[t, q] = 0.0
                continue
            # the intact rows not one range: the same arithmetic with the states read
            # (written out three times on purpose, with the two loops above, so that each
            # loop vectorises on its own: an inlined helper passed xf would incref and
            # decref it at every row; the scalar rows' copies are explained above
            # _make_bond_kernels in pmpar.kernels.bonds)
            for k in range(m):
                i = np.uint64(a + k)
                pi = np.uint64(d) * i
                pj = np.uint64(d) * np.uint64(a + k + o)
                d0 = xf[pi] - xf[pj]
                d1 = xf[pi + np.uint64(1)] - xf[pj + np.uint64(1)]
                r2 = d0 * d0 + d1 * d1
                d2 = 0.0
                if d == 3:
                    d2 = xf[pi + np.uint64(2)] - xf[pj + np.uint64(2)]
                    r2 += d2 * d2
                r = math.sqrt(r2)
                if LJ:
                    ir = 1.0 / r
                    c = (-G * _ipow(ir, ip) + H * _ipow(ir, iq)) / r
                elif SOFT and r > rp:
                    c = -S0 * (rp - r0) * (rt - r) / (rt - rp) / r
                else:
                    c = -S0 * (r - r0) / r
                sv = sf[np.uint64(Z) * i + s]
                intact = sv == INTACT
                n_break += intact & ((r > rt) | (r < rc))
                # a broken bond: the pair's contact where it is in reach, as the
                # scalar rows compute it (bitwise)
                touch = ((sv == BROKEN) | (sv == BROKEN_NOW)) & (r2 < dc2) & (r2 > 0.0)
                cc = kb * (dc - r) / r
                # zero chosen after the product, so that a non-finite position of a
                # row that is not a partner cannot leak in (0 * nan = nan)
                kk = np.uint64(d * k)
                T[t, kk] = c * d0 if intact else (cc * d0 if touch else 0.0)
                T[t, kk + 1] = c * d1 if intact else (cc * d1 if touch else 0.0)
                if d == 3:
                    T[t, kk + 2] = c * d2 if intact else (cc * d2 if touch else 0.0)
            if n_break:
                brk |= np.int64(1) << np.int64(t)
                n_break = 0
        return brk

    @njit(cache=True, error_model="numpy", inline="always")
    def run_sum(ff, a, m, offs, order, b, T):
        """Add the terms of one run to ``f`` in the push order (see the comment above).

        First ``-T`` to the partners, slot by slot in decreasing offset (a
        partner receives its backward terms in increasing id, after those of
        earlier runs), then each row's own forward terms in slot order.
        """
        d = D
        # ff: f flat; with T[t] the row-interleaved components become one contiguous
        # loop, which the compiler vectorises (strided stores it does not)
        n = d * m
        for u in range(ZH):
            t = order[b, u]
            if t < 0:  # partners are pull rows: they sum their own bonds
                continue
            base = d * (a + offs[b, t])
            for q in range(n):
                ff[np.uint64(base + q)] -= T[t, np.uint64(q)]
        base = d * a
        for q in range(n):
            fq = ff[np.uint64(base + q)]
            for t in range(ZH):
                fq += T[t, np.uint64(q)]
            ff[np.uint64(base + q)] = fq

    @njit(cache=True, error_model="numpy")
    def run_breaks(x, state, a, m, fwd, offs, span, b, brk, T, rt, rc, dc, kb, law, laws,
                   opposite, hi, hold, fuse, n_broken, n_slots, e_broken):  # fmt: skip
        """Break the bonds of run ``b`` that :func:`run_terms` found failing, as the scalar rows do.

        For the slots in ``brk`` (bit ``t``: slot ``fwd[t]``), row by row in
        slot order (the scalar push's order, so ``e_broken`` sums bitwise as
        there): a bond whose length ``r`` (computed as :func:`run_terms` does)
        is beyond ``r_t`` or below ``r_c`` is marked ``BROKEN_NOW`` at both
        ends (the partner's end if it is a row ``< hi``; a pull row finds the
        break itself), counted with its failure energy (:func:`_fail_energy`),
        and its term in ``T`` becomes its pair's contact term
        ``kb (d_c - r) / r`` within ``d_c`` (zero beyond): contact takes the
        pair over in the step it breaks in. With ``fuse`` the rows at both ends
        are held (``hold = 2``) so that the break log sees them at ``x_k``. The
        slot's intact rows are no longer one known range (``span = -1``).

        Returns the updated ``n_broken``, ``n_slots`` and ``e_broken``.
        """
        d = D
        dc2 = dc * dc
        for k in range(m):
            i = a + k
            broke = False
            for t in range(ZH):
                if not (brk >> t) & 1:
                    continue
                s = fwd[t]
                if state[i, s] != INTACT:
                    continue
                j = i + offs[b, t]
                d0 = x[i, 0] - x[j, 0]
                d1 = x[i, 1] - x[j, 1]
                r2 = d0 * d0 + d1 * d1
                d2 = 0.0
                if d == 3:
                    d2 = x[i, 2] - x[j, 2]
                    r2 += d2 * d2
                r = math.sqrt(r2)
                if not (r > rt or r < rc):
                    continue
                state[i, s] = BROKEN_NOW
                n_slots += 1
                n_broken += 1
                e_broken += _fail_energy(law, r, laws)
                broke = True
                if j < hi:
                    state[j, opposite[s]] = BROKEN_NOW
                    n_slots += 1
                    if fuse and hold[j] == 0:
                        hold[j] = 2  # keep x_k until the break is logged
                touch = r2 < dc2 and r2 > 0.0
                cc = kb * (dc - r) / r
                kk = d * k
                T[t, kk] = cc * d0 if touch else 0.0
                T[t, kk + 1] = cc * d1 if touch else 0.0
                if d == 3:
                    T[t, kk + 2] = cc * d2 if touch else 0.0
            if broke and fuse and hold[i] == 0:
                hold[i] = 2
        for t in range(ZH):
            if (brk >> t) & 1 and span[b, t, 0] >= 0:
                span[b, t, 0] = -1
        return n_broken, n_slots, e_broken

    @njit(cache=True, error_model="numpy")
    def advance_rows(
        x, v, f, a, e, mat, mass_of_mat, dt, bc, bc_vel, x_ref, x_org, hold, state, everyone,
        max_disp2, w_ext, exact,
    ):  # fmt: skip
        """Fused leapfrog of the rows ``a..e-1`` that are not held, row by row.

        Bitwise :func:`pmpar.kernels.leapfrog.leapfrog`, through :func:`_advance`.

        Returns the updated ``max_disp2`` and ``w_ext``.
        """
        d = D
        for i in range(a, e):
            if hold[i] != 0:
                continue
            mass = mass_of_mat[mat[i]]
            b_i = bc[i]
            disp2 = 0.0
            w = 0.0
            for c in range(d):
                bcv = bc_vel[b_i, c] if b_i >= 0 else 0.0
                xn, vn, wc = _advance(x[i, c], v[i, c], f[i, c], mass, dt, b_i >= 0, bcv)
                f[i, c] = 0.0  # used up: the next step accumulates into it
                v[i, c] = vn
                x[i, c] = xn
                w += wc
                if exact:
                    dd = (xn - x_org[c]) - x_ref[i, c]
                    disp2 += dd * dd
                else:
                    disp2 = max(disp2, vn * vn)
            w_ext += w
            if disp2 > max_disp2 and _watched(state, i, everyone, Z):
                max_disp2 = disp2
        return max_disp2, w_ext

    return run_terms, run_sum, advance_rows, run_breaks


_run_terms2, _run_sum2, _advance_rows2, _run_breaks2 = _make_run_kernels(2)
_run_terms3, _run_sum3, _advance_rows3, _run_breaks3 = _make_run_kernels(3)
#: run_terms for Eq. 1 and the softening law (run_sum, advance_rows and run_breaks do not
#: depend on it)
_run_terms2_lj, _run_terms2_soft = _make_run_kernels(2, 1)[0], _make_run_kernels(2, 2)[0]
_run_terms3_lj, _run_terms3_soft = _make_run_kernels(3, 1)[0], _make_run_kernels(3, 2)[0]


#: term buffer of the vectorised push, one per dimension (pmpar runs one thread per rank)
_TERMS = {d: np.zeros((3 if d == 2 else 6, d * RUN_MAX)) for d in (2, 3)}
#: scratch of the fused vectorised leapfrog: x_org tiled RUN_MAX times, and the
#: per-component displacement measures of a run plus one slot (D2[d * m] holds
#: max_disp2 for the bit-pattern comparison)
_SCRATCH = {d: (np.zeros(d * RUN_MAX), np.zeros(d * RUN_MAX + 1)) for d in (2, 3)}


@njit(cache=True)
def _scan_runs(nbr, state, fwd, lo, hi, n_own, mat, starts, offs, vec, span, pulled, fill,
               contact):  # fmt: skip
    """Cut ``lo..hi-1`` into runs (see :func:`bond_runs`); count them, or also fill the arrays."""
    zh = fwd.shape[0]
    cur = np.full(zh, -1, np.int64)  # partner offset per slot in the open run (-1: none yet)
    side = np.zeros(zh, np.bool_)  # per slot in the open run: its partners are rows >= hi
    # per slot in the open run: first and last+1 intact row, how many, and whether
    # a NO_BOND row came after the last intact one
    first = np.zeros(zh, np.int64)
    last = np.zeros(zh, np.int64)
    count = np.zeros(zh, np.int64)
    nobond = np.zeros(zh, np.bool_)
    # and its broken rows (their contact is computed in the run): how many, the first
    # and last+1 of them, and the last+1 row with a partner (intact or broken)
    n_brk = np.zeros(zh, np.int64)
    first_brk = np.zeros(zh, np.int64)
    last_brk = np.zeros(zh, np.int64)
    last_any = np.zeros(zh, np.int64)
    nr = 0
    a = lo
    regular = True  # the open run [a, i) is regular
    for i in range(lo, hi + 1):
        # can row i be in a regular run at all (no intact bond leaving lo..hi-1)?
        # (and no intact bond to another material: a material interface is
        # computed by the scalar rows, which look the pair's law up per bond)
        # A broken bond counts as one: the run computes its pair's contact (and a
        # bond across a period, WRAP, is computed after the push: its row is scalar)
        ok_row = i < hi
        for t in range(zh if i < hi else 0):
            s = fwd[t]
            st = state[i, s]
            if st == WRAP:
                ok_row = False
            elif (st == INTACT or (contact and _broken(st))) and not i < nbr[i, s] < n_own:
                ok_row = False
            elif (st == INTACT or (contact and _broken(st))) and mat[nbr[i, s]] != mat[i]:
                ok_row = False
        # can it join the open run?
        join = i < hi and ok_row == regular
        if join and regular:
            # a run is of one material (its law goes into the vectorised loops)
            join = i - a < RUN_MAX and mat[i] == mat[a]
            for t in range(zh):
                s = fwd[t]
                if cur[t] < 0:
                    continue
                if state[i, s] == INTACT or (contact and _broken(state[i, s])):
                    join = join and nbr[i, s] - i == cur[t]
                    # the partners of a slot are all push rows or all pull rows (>= hi,
                    # which sum their own bonds: their terms are not pushed to them)
                    join = join and (nbr[i, s] >= hi) == side[t]
                    # a lattice line ends where a slot had no bond at all (NO_BOND rows
                    # since its last intact or broken one): the run ends there too, so
                    # that the intact rows of a pristine line are one range; broken
                    # bonds in between do not cut it (damaged material keeps long
                    # runs, with the states read)
                    join = join and not (last_any[t] < i and nobond[t])
                else:  # the zero term still loads (and, if pushed, stores) row i + cur[t]
                    join = join and i + cur[t] < (n_own if side[t] else hi)
        if not join:
            if i > a:  # close [a, i)
                if fill:
                    starts[nr] = a
                    vec[nr] = regular and i - a >= (RUN_MIN_2D if zh == 3 else RUN_MIN_3D)
                    for t in range(zh):
                        offs[nr, t] = max(cur[t], 0)  # offset 0: the row itself, zero terms
                        span[nr, t, 0], span[nr, t, 1] = _span(
                            a, first[t], last[t], count[t], first_brk[t], last_brk[t], n_brk[t]
                        )
                        pulled[nr, t] = cur[t] >= 0 and side[t]
                nr += 1
            a = i
            regular = ok_row
            cur[:] = -1
            count[:] = 0
            nobond[:] = False
            n_brk[:] = 0
            last_any[:] = 0
        if i < hi and regular:
            for t in range(zh):
                st = state[i, fwd[t]]
                if cur[t] < 0 and (st == INTACT or (contact and _broken(st))):
                    cur[t] = nbr[i, fwd[t]] - i
                    side[t] = nbr[i, fwd[t]] >= hi
                if st == INTACT:
                    if count[t] == 0:
                        first[t] = i
                    last[t] = i + 1
                    count[t] += 1
                    nobond[t] = False
                    last_any[t] = i + 1
                elif contact and _broken(st):
                    if n_brk[t] == 0:
                        first_brk[t] = i
                    last_brk[t] = i + 1
                    n_brk[t] += 1
                    nobond[t] = False
                    last_any[t] = i + 1
                elif st == NO_BOND and (count[t] > 0 or n_brk[t] > 0):
                    nobond[t] = True
    if fill:
        starts[nr] = hi
    return nr


@njit(cache=True, inline="always")
def _span(a, first, last, count, first_brk, last_brk, n_brk):
    """A slot's span in the run starting at row ``a`` (:func:`bond_runs`) from its intact
    rows (``count`` of them, the first at ``first``, the last at ``last - 1``) and
    broken ones (likewise).

    The intact rows when they are one range (or none) and none is broken; else
    the broken rows, as ``-2 -`` the first of them, when there is no intact one
    and they are one range (rubble); else -1.
    """
    k0 = first - a if count > 0 else 0
    k1 = last - a if count > 0 else 0
    if count == k1 - k0 and n_brk == 0:
        return k0, k1
    b0, b1 = first_brk - a, last_brk - a
    if count == 0 and n_brk > 0 and n_brk == b1 - b0:
        return -2 - b0, b1
    return -1, k1


@njit(cache=True)
def refresh_spans(state, fwd, starts, vec, span, contact=True):
    """The spans of the vectorised runs from the bond states now, in place.

    What :func:`bond_runs` would find for these runs (the same cut: see
    :func:`pmpar.kernels.plan.slot_classes`): bonds only break, so between two
    rebuilds a run's slots go from intact rows to mixed ones and on to rubble,
    and the spans the push kernel voided (``-1``) are found again.
    """
    zh = fwd.shape[0]
    for b in range(starts.shape[0] - 1):
        if not vec[b]:
            continue
        a = starts[b]
        e = starts[b + 1]
        for t in range(zh):
            s = fwd[t]
            first = last = count = first_brk = last_brk = n_brk = 0
            for i in range(a, e):
                st = state[i, s]
                if st == INTACT:
                    if count == 0:
                        first = i
                    last = i + 1
                    count += 1
                elif contact and _broken(st):
                    if n_brk == 0:
                        first_brk = i
                    last_brk = i + 1
                    n_brk += 1
            span[b, t, 0], span[b, t, 1] = _span(a, first, last, count, first_brk, last_brk, n_brk)


@njit(cache=True)
def _run_laws(starts, vec, mat, pair_law, laws):
    """Per vectorised run: the law of its bonds if the vectorised loops take it, else -1.

    They take Eq. 15, the softening law and Eq. 1 with integer exponents up to
    ``IPOW_MAX``.

    A vectorised run is of one material and none of its intact forward bonds
    leaves that material (:func:`_scan_runs` ends runs there), so the law is
    the material's own.
    """
    nr = starts.shape[0] - 1
    out = np.full(nr, -1, np.int32)
    for b in range(nr):
        m0 = mat[starts[b]]
        law = pair_law[m0, m0]
        p, q = laws[law, _P], laws[law, _Q]
        lj_ok = p == int(p) and q == int(q) and 0 < p <= IPOW_MAX and 0 < q <= IPOW_MAX
        kind = laws[law, _KIND]
        if vec[b] and (kind == 0.0 or kind == 2.0 or (kind == 1.0 and lj_ok)):
            out[b] = law
    return out


@njit(cache=True)
def _decreasing(offs):
    """Per run, the slots ordered by decreasing offset."""
    nr, zh = offs.shape
    order = np.empty((nr, zh), np.int64)
    for b in range(nr):
        for t in range(zh):
            order[b, t] = t
        for t in range(1, zh):  # insertion sort, stable
            u = t
            while u > 0 and offs[b, order[b, u - 1]] < offs[b, order[b, u]]:
                order[b, u - 1], order[b, u] = order[b, u], order[b, u - 1]
                u -= 1
    return order


def bond_runs(nbr, state, fwd, lo, hi, mat, pair_law, laws, n_own=None, contact=True):
    """Cut the push rows ``lo..hi-1`` into runs for the vectorised bond kernel.

    In a run ``b`` of consecutive rows, the partner in forward slot ``fwd[t]``
    is always the row ``offs[b, t]`` further on (a line of the lattice: its partners
    are the same line in the next plane or layer), for intact and broken bonds
    alike (the run computes a broken bond's contact); slots with no bond may
    point anywhere inside ``0..hi-1`` (their terms are zero). Rows with a bond
    across a periodic boundary in a forward slot, or a broken bond without its
    partner here, are scalar; without ``contact`` (no contact over broken
    bonds: their terms are zero) broken bonds are as slots with no bond. A run
    ends
    where a lattice line does (a slot with no bond at all), so that in a
    pristine line the intact rows of each slot are one range, which the kernel
    knows without reading the states, and where the material changes. Rows
    with an intact bond to a row ``>= n_own`` form scalar runs. Bonds only ever
    break, so the runs stay valid until the next rebuild. With ``n_own`` (the
    owned rows; default ``hi``), rows with intact bonds to the pull rows
    ``hi..n_own-1`` are vectorised too: a slot's partners in a run are then
    all push rows or all pull rows, and the terms of the latter are not pushed
    (a pull row sums its own bonds; ``order`` leaves those slots out).

    Returns
    -------
    starts : (n_runs + 1,) int64
        Run ``b`` is rows ``starts[b]..starts[b+1]-1``.
    offs : (n_runs, z_f) int64
        Row offset of the partner per forward slot.
    order : (n_runs, z_f) int64
        Forward slots by decreasing offset (the order partners receive terms);
        -1 for a slot whose partners are pull rows (they receive nothing).
    vec : (n_runs,) bool
        The run is computed vectorised (regular and at least RUN_MIN_2D or
        RUN_MIN_3D rows).
    span : (n_runs, z_f, 2) int64
        For a vectorised run with ``span[b, t, 0] >= 0``: the slot is intact
        exactly in rows ``span[b, t, 0]..span[b, t, 1]-1`` of the run (counted
        from its start) and broken in none; ``span[b, t, 0] <= -2`` (with
        ``contact``): the slot has no intact row and is broken exactly in rows
        ``-2 - span[b, t, 0]..span[b, t, 1]-1`` (rubble: bonds never heal, so
        that stays true); -1: neither, the kernel reads the states. The push
        kernel changes it in place: it sets ``span[b, t, 0] = -1`` where
        ``span[b, t, 0] >= 0`` when a bond in slot ``t`` of run ``b`` breaks
        (the run's other slots keep theirs); :func:`refresh_spans` finds them
        again. Anything else that changes bond states must build the runs
        anew.
    law : (n_runs,) int32
        For a vectorised run (one material, no intact bond to another): its
        material's law if the vectorised loops take it (Eq. 15, the
        softening law, Eq. 1 with integer exponents up to ``IPOW_MAX``:
        :func:`_run_laws`; they read its constants); -1 otherwise (the scalar
        rows, which take every law).
    """
    n_own = hi if n_own is None else n_own
    e = np.zeros(0, np.int64)
    e2 = e.reshape(0, 0)
    nr = _scan_runs(nbr, state, fwd, lo, hi, n_own, mat, e, e2, np.zeros(0, np.bool_),
                    e.reshape(0, 0, 2), np.zeros((0, 0), np.bool_), False, contact)  # fmt: skip
    starts = np.empty(nr + 1, np.int64)
    offs = np.empty((nr, len(fwd)), np.int64)
    vec = np.empty(nr, np.bool_)
    span = np.empty((nr, len(fwd), 2), np.int64)
    pulled = np.zeros((nr, len(fwd)), np.bool_)
    _scan_runs(nbr, state, fwd, lo, hi, n_own, mat, starts, offs, vec, span, pulled, True,
               contact)  # fmt: skip
    if nr == 0:
        starts[0] = hi
    law = _run_laws(starts, vec, mat, pair_law, laws)
    order = _decreasing(offs)
    order[np.take_along_axis(pulled, order, axis=1)] = -1
    return starts, offs, order, vec, span, law
