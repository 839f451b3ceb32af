"""Compiled kernels: bond forces with breaking, and the leapfrog update.

No MPI and no Python objects in here: plain arrays in, plain arrays out.
Particles ``0..n_owned-1`` are owned, the rest are ghosts (positions only).

Bond states (``state[i, s]`` for slot ``s`` of particle ``i``):

* ``NO_BOND`` (0): no neighbour in that lattice direction at the start,
* ``INTACT`` (1),
* ``BROKEN_NOW`` (3): broke in the force call just made (the caller logs it and
  turns it into ``BROKEN``),
* ``BROKEN`` (2): broken for good,
* ``WRAP`` (4): intact, across a periodic boundary (``lattice.periodic``).
  The bond kernels below skip it (they compute ``INTACT`` slots only);
  :func:`wrap_bond_forces` adds these bonds after all others, each endpoint
  its own term from the nearest-image separation (exactly antisymmetric, so
  both ends still take the same breaking decision).

Determinism: the force on a particle is a sum over its bonds in a fixed
order (backward bonds by increasing partner id, then forward bonds in slot
order; see the comment above :func:`_fail_energy`), of terms computed from
the two endpoint positions only, and ``x_i - x_j`` is exactly ``-(x_j - x_i)``
in IEEE arithmetic, so both endpoints of a bond compute the bitwise-same
length and take the same breaking decision — on whichever rank each of them
lives. Reductions (energies, counts) count a bond once, at its endpoint with
the smaller global id.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NO_BOND = 0
INTACT = 1
BROKEN = 2
BROKEN_NOW = 3
WRAP = 4

#: rows per run of the vectorised push at most (its term buffer, ZH x D x
#: RUN_MAX doubles, is 12 kB in 2D and at most 36 kB in 3D, where lattice
#: lines are shorter: it stays in L1) and at least (shorter runs are not worth
#: the loop set-up)
RUN_MAX = 256
RUN_MIN = 8

# law table columns (see pmpar.materials.base.COLUMNS)
_KIND, _R0, _S0, _G, _H, _P, _Q, _RT, _RC, _PHI0, _EBT, _EBC, _RP = range(13)


#: largest integer exponent of Eq. 1 computed by products (and in the vectorised runs)
IPOW_MAX = 31


@njit(cache=True, inline="always", error_model="numpy")
def _ipow(ir, ip):
    """``ir**ip`` for ``0 < ip <= IPOW_MAX`` by binary powers, with no branch and no loop.

    ``ir, ir^2, ir^4, ir^8, ir^16`` multiplied in that order where ``ip`` has the
    bit (the others multiply by 1.0, which is exact), so the scalar rows and
    the vectorised runs (where a loop inside the row loop would stop the
    vectoriser) compute the same bits.
    """
    b = ir
    out = b if ip & 1 else 1.0
    b = b * b
    out = out * (b if ip & 2 else 1.0)
    b = b * b
    out = out * (b if ip & 4 else 1.0)
    b = b * b
    out = out * (b if ip & 8 else 1.0)
    b = b * b
    out = out * (b if ip & 16 else 1.0)
    return out


@njit(cache=True, inline="always", error_model="numpy")
def _pow_neg(r, p):
    """``r**(-p)``; :func:`_ipow` of ``1/r`` for small integer ``p`` (no libm ``pow``)."""
    ip = int(p)
    if ip == p and 0 < ip <= IPOW_MAX:
        return _ipow(1.0 / r, ip)
    return r ** (-p)


@njit(cache=True, inline="always", error_model="numpy")
def _force(law, r, laws):
    """Bond force [N] at length ``r`` (positive = repulsive): Eq. 15, Eq. 1 or softening."""
    kind = laws[law, _KIND]
    if kind == 0.0:  # Eq. 15
        return -laws[law, _S0] * (r - laws[law, _R0])
    if kind == 2.0:  # Eq. 15 up to the peak at r_p, then linear softening to 0 at r_t
        rp = laws[law, _RP]
        if r <= rp:
            return -laws[law, _S0] * (r - laws[law, _R0])
        rt = laws[law, _RT]
        return -laws[law, _S0] * (rp - laws[law, _R0]) * (rt - r) / (rt - rp)
    return -laws[law, _G] * _pow_neg(r, laws[law, _P]) + laws[law, _H] * _pow_neg(
        r, laws[law, _Q]
    )  # Eq. 1


@njit(cache=True, error_model="numpy")
def _phi(law, r, laws):
    """Bond potential [J] at length ``r``, zero at ``r0``."""
    kind = laws[law, _KIND]
    if kind == 0.0 or (kind == 2.0 and r <= laws[law, _RP]):
        dr = r - laws[law, _R0]
        return 0.5 * laws[law, _S0] * dr * dr
    if kind == 2.0:  # the integral of the softening branch from r_p (materials.softening)
        rp = laws[law, _RP]
        dp = rp - laws[law, _R0]
        s = r - rp
        F_p = laws[law, _S0] * dp
        return 0.5 * laws[law, _S0] * dp * dp + F_p * (s - 0.5 * s * s / (laws[law, _RT] - rp))
    G = laws[law, _G]
    H = laws[law, _H]
    p = laws[law, _P]
    q = laws[law, _Q]
    if p == 1.0:
        phi = G * math.log(r) - H * r ** (-q) * r / (1.0 - q)
    else:
        phi = G * r ** (-p) * r / (1.0 - p) - H * r ** (-q) * r / (1.0 - q)
    return phi - laws[law, _PHI0]


# --------------------------------------------------------------------------
# bond forces: each bond once ("push"), or both endpoints ("pull")
# --------------------------------------------------------------------------
# Order of the sum. The force on particle i is summed over its bonds in a
# fixed order: first the *backward* bonds (partner with a smaller global id)
# in increasing partner id, then the *forward* bonds in slot order. Global
# ids are ordered like the lattice coordinates (pmpar.lattice), so "backward"
# and "increasing partner id" are properties of the slot alone; see
# Lattice.slot_order. Two ways to evaluate the same sum:
#
# * push (bond_forces_push): rows in increasing id compute their forward
#   bonds once and add -F to the partner's row (Newton's third law). Partners
#   therefore receive their backward terms in increasing id, before their own
#   forward terms: exactly the order above.
# * pull (bond_forces_pull): a row computes every bond itself, in that order.
#
# The term a bond adds to its two endpoints is c*(x_i - x_j) and
# c*(x_j - x_i) with the same c (r^2 is the same sum of the same squares), so
# push and pull give bitwise the same force. (The separation is written out in
# each loop: a tuple-returning helper made numba's loops 3x slower.) That is
# what lets a rank push over the rows that need no ghost (while ghost
# positions are in flight) and pull over the rest, and still get what one rank
# would get.
#
# Vectorised push (bond_runs, _make_run_kernels): in a run of rows whose
# partner in each forward slot is a fixed number of rows further on, the terms
# of one slot are a loop over contiguous rows. run_sum then subtracts them
# from the partners slot by slot in decreasing offset (a partner gets its
# backward terms in increasing id: smaller ids sit further back) and adds each
# row's own terms in slot order: per row, the same operations in the same
# order as the scalar push. Slots that are not intact contribute +0.0 (chosen
# after the product: a non-finite position of a row that is not a partner
# does not leak in), which changes no bit of a sum as long as f holds no -0.0
# (in a Simulation it cannot: f starts at +0.0 and only accumulates).


@njit(cache=True, inline="always")
def _fail_energy(law, r, laws):
    """Energy a bond breaking at length ``r`` takes out of the system [J].

    The jump of the pair potential at the failure length it crossed (``r_t`` or
    ``r_c``: the bond never carried force beyond it), from the bond's to the
    contact's that takes the pair over in the same step
    (:meth:`pmpar.materials.BondLaw.break_energy`).
    """
    return laws[law, _EBT] if r > laws[law, _RT] else laws[law, _EBC]


@njit(cache=True, inline="always", error_model="numpy")
def _advance_row(x, v, f, i, fc0, fc1, fc2, m, dt, b, bc_vel, x_ref, x_org, d, exact):
    """Leapfrog of row ``i`` under force ``fc`` (Eqs. 17-18), bitwise as :func:`leapfrog`.

    Zeroes ``f[i]`` (used up: the next step accumulates into it). Returns the
    rebuild measure (with ``exact``: the squared displacement since ``x_ref``
    [m^2]; without: the largest squared velocity component [m^2/s^2], see
    :func:`leapfrog`) and the work of a held particle's support in this step [J].
    """
    disp2 = 0.0
    w_ext = 0.0
    for c in range(d):
        f[i, c] = 0.0
        fc = fc0 if c == 0 else (fc1 if c == 1 else fc2)
        a = fc / m
        vn = v[i, c] + dt * a
        if b >= 0:
            w_ext += m * (bc_vel[b, c] - vn) * bc_vel[b, c]
            vn = bc_vel[b, c]
        v[i, c] = vn
        xn = x[i, c] + dt * vn
        x[i, c] = xn
        if exact:
            dd = (xn - x_org[c]) - x_ref[i, c]
            disp2 += dd * dd
        else:
            disp2 = max(disp2, vn * vn)
    return disp2, w_ext


@njit(cache=True, inline="always")
def _bonded(st):
    """Is a slot in state ``st`` an intact bond (INTACT, or WRAP across a period)?"""
    return st == INTACT or st == WRAP


@njit(cache=True, inline="always")
def _sep(x, i, j, c, per):
    """Component ``c`` of ``x_i - x_j`` [m], the nearest image along a periodic axis.

    ``d - L rint(d / L)`` where ``L = per[c] > 0``: exactly the negative of
    what ``(j, i)`` gives (IEEE negation commutes with every rounding here).
    """
    a = x[i, c] - x[j, c]
    if per[c] > 0.0:
        a -= per[c] * np.rint(a / per[c])
    return a


@njit(cache=True, inline="always")
def _sep_into(x, i, j, per, dd):
    """``dd = x_i - x_j`` (nearest image along periodic axes, :func:`_sep`); returns ``|dd|^2``."""
    r2 = 0.0
    for c in range(x.shape[1]):
        a = _sep(x, i, j, c, per)
        dd[c] = a
        r2 += a * a
    return r2


@njit(cache=True, inline="always")
def _watched(state, i, everyone, z):
    """Does row ``i``'s displacement count for the rebuild check (see :func:`leapfrog`)?"""
    if everyone:
        return True
    for s in range(z):
        if _bonded(state[i, s]):
            return True
    return False


def _make_run_kernels(D):
    """Compile the vectorised run loops of the push kernel for dimension ``D``.

    Module-level functions (not closures of the push kernel): a compiled
    function referenced from a closure cell would change numba's cache key in
    every process, and the push kernel would be recompiled at every start.
    The two run loops are inlined into the push kernel (numba IR): called per
    run, each call paid an atomic NRT incref and decref for every array
    passed, 8 % of a step. ``advance_rows`` (the row-by-row fused leapfrog of
    a run with held, boundary or mixed-material rows) is an ordinary call.
    """
    Z = 6 if D == 2 else 12
    ZH = Z // 2

    @njit(cache=True, error_model="numpy", inline="always")
    def run_terms(xf, sf, a, m, fwd, offs, span, b, S0, r0, rt, rc, lj, G, H, ip, iq, soft, rp,
                  T):  # fmt: skip
        """Terms of the forward bonds of rows ``a..a+m-1`` (one run, one law), into ``T``.

        The law is Eq. 15 (``S0``, ``r0``), with ``lj`` Eq. 1 with integer
        exponents ``ip, iq <= IPOW_MAX`` (``G``, ``H``), or with ``soft`` the
        softening law (Eq. 15 to the peak at ``rp``, then linear to zero at
        ``rt``), as the scalar rows compute them (:func:`_force`, :func:`_ipow`):
        bitwise the same terms.

        Rows of run ``b`` find the partner in slot ``fwd[t]`` at the row
        ``offs[b, t]`` further on (:func:`bond_runs`), so every slot is a loop over
        contiguous rows that the compiler vectorises (sqrt and divide included).
        Slots that are not intact get a zero term. Where slot ``t`` is intact
        exactly in rows ``span[b, t, 0]..span[b, t, 1]-1`` of the run (a lattice
        line: all rows but those at its ends, :func:`bond_runs`), the states
        are not read: read from ``state[i, s]``, ``Z`` bytes apart, they cost
        a scalar load and insert per row. Returns False if a bond of the run
        breaks now (``T`` is then incomplete; nothing else is written).
        """
        d = D
        n_break = 0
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
                    if lj:  # Eq. 1, Eq. 5 (lj is the same for the whole loop: hoisted)
                        ir = 1.0 / r
                        c = (-G * _ipow(ir, ip) + H * _ipow(ir, iq)) / r
                    elif soft and r > rp:  # the softening branch, as _force writes it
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
                continue
            # the intact rows not one range: the same arithmetic with the states read
            # (written out twice on purpose, so that each loop vectorises on its own;
            # the scalar rows' copies are explained above _fail_energy)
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
                if lj:
                    ir = 1.0 / r
                    c = (-G * _ipow(ir, ip) + H * _ipow(ir, iq)) / r
                elif soft and r > rp:
                    c = -S0 * (rp - r0) * (rt - r) / (rt - rp) / r
                else:
                    c = -S0 * (r - r0) / r
                intact = sf[np.uint64(Z) * i + s] == INTACT
                n_break += intact & ((r > rt) | (r < rc))
                # zero chosen after the product, so that a non-finite position of a
                # row that is not a partner cannot leak in (0 * nan = nan)
                kk = np.uint64(d * k)
                T[t, kk] = c * d0 if intact else 0.0
                T[t, kk + 1] = c * d1 if intact else 0.0
                if d == 3:
                    T[t, kk + 2] = c * d2 if intact else 0.0
        return n_break == 0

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
    def advance_rows(
        x, v, f, a, e, mat, mass_of_mat, dt, bc, bc_vel, x_ref, x_org, hold, state, everyone,
        max_disp2, w_ext, exact,
    ):  # fmt: skip
        """Fused leapfrog of the rows ``a..e-1`` that are not held, row by row.

        Bitwise :func:`_advance_row`, which it calls.

        Returns the updated ``max_disp2`` and ``w_ext``.
        """
        d = D
        for i in range(a, e):
            if hold[i] != 0:
                continue
            fc2 = f[i, 2] if d == 3 else 0.0
            disp2, w = _advance_row(
                x, v, f, i, f[i, 0], f[i, 1], fc2, mass_of_mat[mat[i]], dt, bc[i], bc_vel,
                x_ref, x_org, d, exact,
            )  # fmt: skip
            w_ext += w
            if disp2 > max_disp2 and _watched(state, i, everyone, Z):
                max_disp2 = disp2
        return max_disp2, w_ext

    return run_terms, run_sum, advance_rows


_run_terms2, _run_sum2, _advance_rows2 = _make_run_kernels(2)
_run_terms3, _run_sum3, _advance_rows3 = _make_run_kernels(3)


def _make_bond_kernels(D):
    """Compile pull and push for dimension ``D`` (2 or 3)."""
    Z = 6 if D == 2 else 12  # slots (fixed trip counts: the slot loops unroll)
    ZH = Z // 2  # backward or forward slots

    @njit(cache=True, error_model="numpy")
    def pull(x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, order, forward):
        d = D  # a compile-time constant: no dimension tests in the loops
        # one material: the law's constants in registers (the table could alias f)
        single = pair_law.shape[0] == 1
        rt1, rc1 = laws[0, _RT], laws[0, _RC]
        linear1 = single and laws[0, _KIND] == 0.0
        S01, r01 = laws[0, _S0], laws[0, _R0]
        z = Z
        pe = 0.0
        e_broken = 0.0
        n_broken = 0
        n_slots = 0
        for i in range(lo, hi):
            # f holds the external forces (loads) already: bonds add to them
            fi0 = f[i, 0]
            fi1 = f[i, 1]
            fi2 = f[i, 2] if d == 3 else 0.0
            mi = mat[i]
            # own position in registers (the compiler cannot prove f does not alias x)
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if d == 3 else 0.0
            for t in range(z):
                s = order[t]
                if state[i, s] != INTACT:
                    continue
                j = nbr[i, s]
                law = 0 if single else pair_law[mi, mat[j]]
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                r2 = d0 * d0 + d1 * d1
                d2 = 0.0
                if d == 3:
                    d2 = xi2 - x[j, 2]
                    r2 += d2 * d2
                r = math.sqrt(r2)
                rt = rt1 if single else laws[law, _RT]
                rc = rc1 if single else laws[law, _RC]
                if r > rt or r < rc:
                    state[i, s] = BROKEN_NOW
                    n_slots += 1
                    if forward[s]:
                        n_broken += 1
                        e_broken += _fail_energy(law, r, laws)
                    continue
                if linear1:
                    c = -S01 * (r - r01) / r  # Eq. 15, Eq. 5: F along r_ij / r_ij
                else:
                    c = _force(law, r, laws) / r  # Eq. 5
                fi0 += c * d0
                fi1 += c * d1
                fi2 += c * d2
                if want_energy and forward[s]:
                    pe += _phi(law, r, laws)
            f[i, 0] = fi0
            f[i, 1] = fi1
            if d == 3:
                f[i, 2] = fi2
        return pe, n_broken, e_broken, n_slots

    @njit(cache=True, error_model="numpy")
    def push(
        x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, pull_rows, backward, fwd,
        opposite, starts, offs, order, vec, span, run_law, T, X_ORG, D2, fuse, v, mass_of_mat, dt,
        bc, bc_vel, x_ref, x_org, hold, everyone, exact,
    ):  # fmt: skip
        d = D
        max_disp2 = 0.0
        w_ext = 0.0
        # one material: the law's constants in registers (the table could alias f)
        single = pair_law.shape[0] == 1
        rt1, rc1 = laws[0, _RT], laws[0, _RC]
        linear1 = single and laws[0, _KIND] == 0.0
        S01, r01 = laws[0, _S0], laws[0, _R0]
        pe = 0.0
        e_broken = 0.0
        n_broken = 0
        n_slots = 0
        # backward bonds to rows < lo come first in the sum (smaller ids)
        for k in range(pull_rows.shape[0]):
            i = pull_rows[k]
            fi0 = f[i, 0]
            fi1 = f[i, 1]
            fi2 = f[i, 2] if d == 3 else 0.0
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if d == 3 else 0.0
            for t in range(ZH):
                s = backward[t]
                if state[i, s] != INTACT:
                    continue
                j = nbr[i, s]
                if j >= lo:
                    continue  # pushed below, later in the order
                law = 0 if single else pair_law[mat[i], mat[j]]
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                r2 = d0 * d0 + d1 * d1
                d2 = 0.0
                if d == 3:
                    d2 = xi2 - x[j, 2]
                    r2 += d2 * d2
                r = math.sqrt(r2)
                # (a bond that breaks here is counted by row j, its smaller-id end)
                rt = rt1 if single else laws[law, _RT]
                rc = rc1 if single else laws[law, _RC]
                if r > rt or r < rc:
                    state[i, s] = BROKEN_NOW
                    n_slots += 1
                    continue
                if linear1:
                    c = -S01 * (r - r01) / r  # Eq. 15, Eq. 5: F along r_ij / r_ij
                else:
                    c = _force(law, r, laws) / r  # Eq. 5
                fi0 += c * d0
                fi1 += c * d1
                fi2 += c * d2
            f[i, 0] = fi0
            f[i, 1] = fi1
            if d == 3:
                f[i, 2] = fi2
        # the vector path: runs of one linear law (one material, partners included:
        # run_law, found at the rebuild), no energies (the scalar rows sum pe in row
        # order)
        vector = not want_energy
        # flat views for it, made once (a reshape per run costs a C call)
        D2i = D2.view(np.int64)
        xf = x.reshape(-1)
        sf = state.reshape(-1)
        ff = f.reshape(-1)
        vf = v.reshape(-1)
        rf = x_ref.reshape(-1)
        for b in range(starts.shape[0] - 1):
            a = starts[b]
            e = starts[b + 1]
            if vector and vec[b] and run_law[b] >= 0:
                m = e - a
                lw = run_law[b]  # its constants, as _force and the scalar rows read them
                S0b, r0b, rtb, rcb = laws[lw, _S0], laws[lw, _R0], laws[lw, _RT], laws[lw, _RC]
                ljb = laws[lw, _KIND] == 1.0
                softb, rpb = laws[lw, _KIND] == 2.0, laws[lw, _RP]
                Gb, Hb = laws[lw, _G], laws[lw, _H]
                ipb, iqb = int(laws[lw, _P]), int(laws[lw, _Q])
                if D == 3:  # a constant: numba prunes the other branch
                    whole = _run_terms3(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb, rcb,
                                        ljb, Gb, Hb, ipb, iqb, softb, rpb, T)  # fmt: skip
                else:
                    whole = _run_terms2(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb, rcb,
                                        ljb, Gb, Hb, ipb, iqb, softb, rpb, T)  # fmt: skip
                if whole:
                    if D == 3:
                        _run_sum3(ff, a, m, offs, order, b, T)
                    else:
                        _run_sum2(ff, a, m, offs, order, b, T)
                    if fuse:
                        # fused leapfrog (Eqs. 17-18) of the run, bitwise _advance_row: written
                        # out here, since an inlined call increfs and decrefs every array it
                        # is passed, atomically, once per run
                        odd = 0  # rows held, with a boundary velocity or another material
                        m0 = mat[a]
                        for i in range(a, e):
                            odd += (hold[i] != 0) | (bc[i] >= 0) | (mat[i] != m0)
                        if odd and D == 3:  # (D a constant: numba prunes the other branch)
                            max_disp2, w_ext = _advance_rows3(
                                x, v, f, a, e, mat, mass_of_mat, dt, bc, bc_vel, x_ref, x_org,
                                hold, state, everyone, max_disp2, w_ext, exact,
                            )  # fmt: skip
                        elif odd:
                            max_disp2, w_ext = _advance_rows2(
                                x, v, f, a, e, mat, mass_of_mat, dt, bc, bc_vel, x_ref, x_org,
                                hold, state, everyone, max_disp2, w_ext, exact,
                            )  # fmt: skip
                        else:
                            # flat loops over the row-interleaved components (vectorised);
                            # X_ORG is x_org tiled RUN_MAX times, D2 scratch (one spare slot)
                            mass = mass_of_mat[m0]
                            base = d * a
                            if exact:
                                for q in range(d * m):
                                    g = np.uint64(base + q)
                                    # all loads before the stores: x, v and f lie at the same
                                    # offsets modulo 4 kB, and a load after a store there waits
                                    fq = ff[g]
                                    vq = vf[g]
                                    xq = xf[g]
                                    rq = rf[g]
                                    acc = fq / mass
                                    vn = vq + dt * acc
                                    xn = xq + dt * vn
                                    dd = (xn - X_ORG[q]) - rq
                                    ff[g] = 0.0  # used up: the next step accumulates into it
                                    vf[g] = vn
                                    xf[g] = xn
                                    D2[q] = dd * dd
                            else:  # the same update; no x_ref read, velocities kept instead
                                for q in range(d * m):
                                    g = np.uint64(base + q)
                                    fq = ff[g]
                                    vq = vf[g]
                                    xq = xf[g]
                                    acc = fq / mass
                                    vn = vq + dt * acc
                                    xn = xq + dt * vn
                                    ff[g] = 0.0
                                    vf[g] = vn
                                    xf[g] = xn
                                    D2[q] = vn * vn
                            # in bound mode first a vectorised look at the bit patterns
                            # (non-negative doubles order like int64): no entry above
                            # the running max and none negative as int64 (so no NaN,
                            # no -0.0), then no row can raise it, and the row-by-row
                            # pass below is skipped
                            look = not exact
                            if look:
                                D2[d * m] = max_disp2
                                top = D2i[d * m]
                                hi_b = np.int64(0)
                                lo_b = np.int64(0)
                                for q in range(d * m):
                                    hi_b = max(hi_b, D2i[q])
                                    lo_b = min(lo_b, D2i[q])
                                look = lo_b >= 0 and hi_b <= top
                            for k in range(0 if look else m):
                                q = d * k
                                if exact:  # = 0 + dd0^2 + dd1^2 (+ dd2^2), as row by row
                                    disp2 = D2[q] + D2[q + 1]
                                    if d == 3:
                                        disp2 += D2[q + 2]
                                else:
                                    disp2 = max(max(0.0, D2[q]), D2[q + 1])  # as row by row
                                    if d == 3:
                                        disp2 = max(disp2, D2[q + 2])
                                if disp2 > max_disp2 and _watched(state, a + k, everyone, Z):
                                    max_disp2 = disp2
                    continue
                # a bond of the run breaks now: the scalar rows below take the run
            for i in range(a, e):
                fi0 = f[i, 0]
                fi1 = f[i, 1]
                fi2 = f[i, 2] if d == 3 else 0.0
                mi = mat[i]
                # own position in registers (the compiler cannot prove f does not alias x)
                xi0 = x[i, 0]
                xi1 = x[i, 1]
                xi2 = x[i, 2] if d == 3 else 0.0
                broke = False
                for t in range(ZH):
                    s = fwd[t]
                    if state[i, s] != INTACT:
                        continue
                    j = nbr[i, s]
                    law = 0 if single else pair_law[mi, mat[j]]
                    d0 = xi0 - x[j, 0]
                    d1 = xi1 - x[j, 1]
                    r2 = d0 * d0 + d1 * d1
                    d2 = 0.0
                    if d == 3:
                        d2 = xi2 - x[j, 2]
                        r2 += d2 * d2
                    r = math.sqrt(r2)
                    rt = rt1 if single else laws[law, _RT]
                    rc = rc1 if single else laws[law, _RC]
                    if r > rt or r < rc:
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
                        continue
                    if linear1:
                        c = -S01 * (r - r01) / r
                    else:
                        c = _force(law, r, laws) / r
                    t0 = c * d0
                    t1 = c * d1
                    t2 = c * d2
                    fi0 += t0
                    fi1 += t1
                    fi2 += t2
                    if j < hi:  # Newton's third law; rows >= hi pull their own
                        f[j, 0] -= t0
                        f[j, 1] -= t1
                        if d == 3:
                            f[j, 2] -= t2
                    if want_energy:
                        pe += _phi(law, r, laws)
                f[i, 0] = fi0
                f[i, 1] = fi1
                if d == 3:
                    f[i, 2] = fi2
                if broke:
                    # the intact rows of the run's slots are no longer a known range
                    span[b, :, 0] = -1
                if fuse and hold[i] == 0 and broke:
                    hold[i] = 2  # a bond broke: the log wants x_k; leapfrog() advances it
                elif fuse and hold[i] == 0:
                    # f_i is complete and no later row reads x_i: leapfrog (Eqs. 17-18)
                    # now, while the row is in cache; the same arithmetic as leapfrog()
                    disp2, w = _advance_row(
                        x, v, f, i, fi0, fi1, fi2, mass_of_mat[mi], dt, bc[i], bc_vel, x_ref,
                        x_org, d, exact,
                    )  # fmt: skip
                    w_ext += w
                    if disp2 > max_disp2 and _watched(state, i, everyone, Z):
                        max_disp2 = disp2
        return pe, n_broken, e_broken, n_slots, max_disp2, w_ext

    return pull, push


_BOND_KERNELS = {D: _make_bond_kernels(D) for D in (2, 3)}


#: placeholder leapfrog arguments of an unfused push (typed like the real ones,
#: so both calls use one compiled kernel), built once per dimension
_NOT_FUSED = {
    d: (
        np.zeros(1),
        1.0,
        np.zeros(0, np.int16),
        np.zeros((0, d)),
        np.zeros((0, d), np.float32),
        np.zeros(d),
        np.zeros(0, np.uint8),
        False,
        False,
    )  # fmt: skip
    for d in (2, 3)
}


#: term buffer of the vectorised push, one per dimension (pmpar runs one thread per rank)
_TERMS = {d: np.zeros((3 if d == 2 else 6, d * RUN_MAX)) for d in (2, 3)}
#: scratch of the fused vectorised leapfrog: x_org tiled RUN_MAX times, and the
#: per-component displacement measures of a run plus one slot (D2[d * m] holds
#: max_disp2 for the bit-pattern comparison)
_SCRATCH = {d: (np.zeros(d * RUN_MAX), np.zeros(d * RUN_MAX + 1)) for d in (2, 3)}


def _check_slots(x, nbr):
    if nbr.shape[1] != (6 if x.shape[1] == 2 else 12):
        raise ValueError(f"{x.shape[1]}D bond kernels need 6 or 12 slots, got {nbr.shape[1]}")


def bond_forces_pull(x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, order, forward):
    """Bond forces on owned rows ``lo..hi-1``, every bond computed at this end.

    Parameters
    ----------
    x : (n, d) float64
        Positions of owned and ghost rows [m].
    mat : (n,) int32
        Material index.
    lo, hi : int
        Rows to compute.
    nbr : (n_owned, z) int32
        Local row of the partner in each slot (-1: none).
    state : (n_owned, z) int8
        Bond states, updated in place (INTACT -> BROKEN_NOW).
    pair_law : (n_mat, n_mat) int32
        Law index of a bond between two materials.
    laws : (n_laws, len(COLUMNS)) float64
        Law table (pmpar.materials.base.COLUMNS).
    f : (n_owned, d) float64
        Forces [N], rows ``lo..hi-1`` overwritten.
    want_energy : bool
        Accumulate the potential energy (only on thermo steps).
    order : (z,) int64
        Slots in summation order (backward by partner id, then forward).
    forward : (z,) bool
        Slot's partner has the larger id: the bond is counted at this end.

    Returns
    -------
    pe : float
        Potential energy of intact bonds counted at their smaller-id end [J].
    n_broken : int
        Bonds that broke now, counted at their smaller-id end.
    e_broken : float
        Energy those bonds took out of the system (the jump to contact, :func:`_fail_energy`) [J].
    n_slots : int
        Slots of these rows that broke now.
    """
    _check_slots(x, nbr)
    return _BOND_KERNELS[x.shape[1]][0](
        x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, order, forward
    )


def bond_forces_push(
    x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, pull_rows, backward, fwd, opposite,
    runs=None, fused=None,
):  # fmt: skip
    """Bond forces on owned rows ``lo..hi-1``, each bond among them computed once.

    Needs only the positions of owned rows: the caller guarantees that no row
    in ``lo..hi-1`` has an intact bond to a ghost (:func:`bond_plan`). Bonds to
    rows ``>= hi`` are computed here for this end only (those rows pull);
    bonds from rows ``< lo`` are pulled first by the rows in ``pull_rows``.

    Parameters
    ----------
    pull_rows : (m,) int64
        Rows in ``lo..hi-1`` with an intact bond to a row ``< lo``, increasing.
    backward : (z_b,) int64
        Backward slots in increasing partner id.
    fwd : (z_f,) int64
        Forward slots in slot order.
    opposite : (z,) int64
        Slot in which the partner sees the same bond.
    runs : tuple or None
        :func:`bond_runs` of these rows (built here if None). With one linear
        law and no energy wanted, the regular runs are computed by vectorised
        loops, bitwise what the scalar rows give. Valid between rebuilds: the
        kernel updates their ``span`` when a bond breaks (in place); any other
        change of the bond states needs new runs.
    fused : tuple or None
        ``(v, mass_of_mat, dt, bc, bc_vel, x_ref, x_org, hold, everyone, exact)``: also
        advance every row with ``hold[i] == 0`` by leapfrog (as :func:`leapfrog`,
        bitwise) as soon as its force is complete; the caller advances the
        others (:func:`leapfrog` with the same ``lo, hi, hold``). Rows whose
        position another row still needs this step (bonds leaving
        ``lo..hi-1``, contact partners) must be held. Rows with a bond that
        breaks now are not advanced either (marked ``hold = 2``, which the
        caller resets after :func:`leapfrog`), so that the broken-bond log sees
        every endpoint at ``x_k``. Only for steps after the first that need no
        whole-step velocities or energies.

    Returns
    -------
    pe, n_broken, e_broken, n_slots
        As :func:`bond_forces_pull`; with ``fused`` also ``max_disp2`` and
        ``w_ext`` of the advanced rows (see :func:`leapfrog`).
    """
    _check_slots(x, nbr)
    d = x.shape[1]
    if runs is None:
        runs = bond_runs(nbr, state, fwd, lo, hi, mat, pair_law, laws)
    if runs[0][0] != lo or runs[0][-1] != hi:  # the kernel trusts them: no bounds checks
        raise ValueError(f"runs cover rows {runs[0][0]}..{runs[0][-1]}, not {lo}..{hi}")
    fuse = fused is not None
    if not fuse:
        fused = (x,) + _NOT_FUSED[d]
    else:
        _SCRATCH[d][0].reshape(RUN_MAX, d)[:] = fused[6]  # x_org per interleaved component
    out = _BOND_KERNELS[d][1](
        x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, pull_rows, backward, fwd,
        opposite, *runs, _TERMS[d], *_SCRATCH[d], fuse, *fused,
    )  # fmt: skip
    return out if fuse else out[:4]


@njit(cache=True)
def wrap_rows(state, n_owned):
    """Owned rows with a bond across a periodic boundary (a WRAP slot), increasing."""
    m = 0
    for i in range(n_owned):
        for s in range(state.shape[1]):
            if state[i, s] == WRAP:
                m += 1
                break
    out = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(n_owned):
        for s in range(state.shape[1]):
            if state[i, s] == WRAP:
                out[m] = i
                m += 1
                break
    return out


@njit(cache=True, error_model="numpy")
def wrap_bond_forces(x, gid, mat, rows, nbr, state, pair_law, laws, f, want_energy, order, per):
    """Bonds across a periodic boundary (WRAP slots) of ``rows``, added to ``f`` last.

    Each endpoint computes its own term, after every other bond of its row
    (the fused push holds these rows: :func:`hold_rows`), in the slot order
    ``order``, from the nearest-image separation: ``d = x_i - x_j``, then
    ``d_c -= L_c rint(d_c / L_c)`` along periodic axes (``per[c] = L_c > 0``
    [m]). The partner computes ``-d`` exactly (IEEE negation commutes with
    both roundings), so both ends get the same length, the same force with
    the opposite sign and the same breaking decision, on whichever rank each
    lives. Rank-count independent: the order depends on the slots only.
    Bonds are counted (energy, breaks) at the endpoint with the smaller
    global id.

    Returns
    -------
    pe, n_broken, e_broken, n_slots
        As :func:`bond_forces_pull`.
    """
    d = x.shape[1]
    z = state.shape[1]
    pe = 0.0
    e_broken = 0.0
    n_broken = 0
    n_slots = 0
    dd = np.empty(3)
    for k in range(rows.shape[0]):
        i = rows[k]
        for t in range(z):
            s = order[t]
            if state[i, s] != WRAP:
                continue
            j = nbr[i, s]
            law = pair_law[mat[i], mat[j]]
            r = math.sqrt(_sep_into(x, i, j, per, dd))
            mine = gid[i] < gid[j]
            if r > laws[law, _RT] or r < laws[law, _RC]:
                state[i, s] = BROKEN_NOW
                n_slots += 1
                if mine:
                    n_broken += 1
                    e_broken += _fail_energy(law, r, laws)
                continue
            if laws[law, _KIND] == 0.0:
                c0 = -laws[law, _S0] * (r - laws[law, _R0]) / r  # Eq. 15, Eq. 5
            else:
                c0 = _force(law, r, laws) / r  # Eq. 1, Eq. 5
            for c in range(d):
                f[i, c] += c0 * dd[c]
            if want_energy and mine:
                pe += _phi(law, r, laws)
    return pe, n_broken, e_broken, n_slots


@njit(cache=True)
def bond_plan(nbr, state, n_owned, backward):
    """Split the owned rows for the overlapped force computation.

    Returns ``(lo, hi, pull_rows)``: ``lo..hi-1`` is the longest run of rows
    without an intact bond to a ghost (computed by push while ghost positions
    travel), ``pull_rows`` those of its rows with an intact bond to a row
    ``< lo``. Bonds only ever break, so the plan stays valid until the next
    rebuild.
    """
    z = nbr.shape[1]
    best_lo = 0
    best_hi = 0
    run_lo = 0
    for i in range(n_owned + 1):
        ghost = False
        if i < n_owned:
            for s in range(z):
                if state[i, s] == INTACT and nbr[i, s] >= n_owned:
                    ghost = True
                    break
        if i == n_owned or ghost:
            if i - run_lo > best_hi - best_lo:
                best_lo = run_lo
                best_hi = i
            run_lo = i + 1
    return best_lo, best_hi, rows_pulling_below(nbr, state, best_lo, best_hi, backward)


@njit(cache=True)
def _scan_runs(nbr, state, fwd, lo, hi, mat, starts, offs, vec, span, fill):
    """Cut ``lo..hi-1`` into runs (see :func:`bond_runs`); count them, or also fill the arrays."""
    zh = fwd.shape[0]
    cur = np.full(zh, -1, np.int64)  # partner offset per slot in the open run (-1: none yet)
    # per slot in the open run: first and last+1 intact row, how many, and whether
    # a NO_BOND row came after the last intact one
    first = np.zeros(zh, np.int64)
    last = np.zeros(zh, np.int64)
    count = np.zeros(zh, np.int64)
    nobond = np.zeros(zh, np.bool_)
    nr = 0
    a = lo
    regular = True  # the open run [a, i) is regular
    for i in range(lo, hi + 1):
        # can row i be in a regular run at all (no intact bond leaving lo..hi-1)?
        # (and no intact bond to another material: a material interface is
        # computed by the scalar rows, which look the pair's law up per bond)
        ok_row = i < hi
        for t in range(zh if i < hi else 0):
            s = fwd[t]
            if state[i, s] == INTACT and not i < nbr[i, s] < hi:
                ok_row = False
            elif state[i, s] == INTACT and mat[nbr[i, s]] != mat[i]:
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
                if state[i, s] == INTACT:
                    join = join and nbr[i, s] - i == cur[t]
                    # a lattice line ends where a slot had no bond at all (NO_BOND rows
                    # since its last intact row): the run ends there too, so that the
                    # intact rows of a pristine line are one range; broken bonds in
                    # between do not cut it (damaged material keeps long runs, with
                    # the states read)
                    join = join and not (last[t] < i and nobond[t])
                else:  # the zero term still loads and stores row i + cur[t]
                    join = join and i + cur[t] < hi
        if not join:
            if i > a:  # close [a, i)
                if fill:
                    starts[nr] = a
                    vec[nr] = regular and i - a >= RUN_MIN
                    for t in range(zh):
                        offs[nr, t] = max(cur[t], 0)  # offset 0: the row itself, zero terms
                        # the slot's intact rows when they are one range (or none), else -1
                        k0 = first[t] - a if count[t] > 0 else 0
                        k1 = last[t] - a if count[t] > 0 else 0
                        span[nr, t, 0] = k0 if count[t] == k1 - k0 else -1
                        span[nr, t, 1] = k1
                nr += 1
            a = i
            regular = ok_row
            cur[:] = -1
            count[:] = 0
            nobond[:] = False
        if i < hi and regular:
            for t in range(zh):
                if cur[t] < 0 and state[i, fwd[t]] == INTACT:
                    cur[t] = nbr[i, fwd[t]] - i
                if state[i, fwd[t]] == INTACT:
                    if count[t] == 0:
                        first[t] = i
                    last[t] = i + 1
                    count[t] += 1
                    nobond[t] = False
                elif state[i, fwd[t]] == NO_BOND and count[t] > 0:
                    nobond[t] = True
    if fill:
        starts[nr] = hi
    return nr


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


def bond_runs(nbr, state, fwd, lo, hi, mat, pair_law, laws):
    """Cut the push rows ``lo..hi-1`` into runs for the vectorised bond kernel.

    In a run ``b`` of consecutive rows, the partner in forward slot ``fwd[t]``
    is always the row ``offs[b, t]`` further on (a line of the lattice: its partners
    are the same line in the next plane or layer); slots that are not intact
    may point anywhere inside ``0..hi-1`` (their terms are zero). A run ends
    where a lattice line does (a slot with no bond at all), so that in a
    pristine line the intact rows of each slot are one range, which the kernel
    knows without reading the states, and where the material changes. Rows
    with an intact bond to a row ``>= hi`` form scalar runs. Bonds only ever
    break, so the runs stay valid until the next rebuild.

    Returns
    -------
    starts : (n_runs + 1,) int64
        Run ``b`` is rows ``starts[b]..starts[b+1]-1``.
    offs : (n_runs, z_f) int64
        Row offset of the partner per forward slot.
    order : (n_runs, z_f) int64
        Forward slots by decreasing offset (the order partners receive terms).
    vec : (n_runs,) bool
        The run is computed vectorised (regular and at least RUN_MIN rows).
    span : (n_runs, z_f, 2) int64
        For a vectorised run with ``span[b, t, 0] >= 0``: the slot is intact
        exactly in rows ``span[b, t, 0]..span[b, t, 1]-1`` of the run (counted
        from its start); -1: the intact rows are not one range (broken bonds),
        the kernel reads the states. The push kernel changes it in place: it
        sets ``span[b, :, 0] = -1`` when a bond of run ``b`` breaks. Anything
        else that changes bond states must build the runs anew.
    law : (n_runs,) int32
        For a vectorised run (one material, no intact bond to another): its
        material's law if linear (Eq. 15; the vectorised loops take its
        constants); -1 otherwise (the scalar rows, which take every law).
    """
    e = np.zeros(0, np.int64)
    e2 = e.reshape(0, 0)
    nr = _scan_runs(nbr, state, fwd, lo, hi, mat, e, e2, np.zeros(0, np.bool_),
                    e.reshape(0, 0, 2), False)  # fmt: skip
    starts = np.empty(nr + 1, np.int64)
    offs = np.empty((nr, len(fwd)), np.int64)
    vec = np.empty(nr, np.bool_)
    span = np.empty((nr, len(fwd), 2), np.int64)
    _scan_runs(nbr, state, fwd, lo, hi, mat, starts, offs, vec, span, True)
    if nr == 0:
        starts[0] = hi
    law = _run_laws(starts, vec, mat, pair_law, laws)
    return starts, offs, _decreasing(offs), vec, span, law


@njit(cache=True, inline="always")
def _pulls_below(nbr, state, i, lo, backward):
    for t in range(backward.shape[0]):
        s = backward[t]
        if state[i, s] == INTACT and nbr[i, s] < lo:
            return 1
    return 0


@njit(cache=True)
def rows_pulling_below(nbr, state, lo, hi, backward):
    """Rows in ``lo..hi-1`` with an intact backward bond to a row ``< lo``, increasing."""
    m = 0
    for i in range(lo, hi):  # count first: no row-sized temporary
        m += _pulls_below(nbr, state, i, lo, backward)
    rows = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(lo, hi):
        if _pulls_below(nbr, state, i, lo, backward):
            rows[m] = i
            m += 1
    return rows


@njit(cache=True)
def hold_rows(nbr, state, lo, hi, contact_rows, hold):
    """Mark (1) rows of ``lo..hi-1`` that a fused push must not advance.

    A row is held if it has an intact bond to a row outside ``lo..hi-1`` (that
    row reads its position after the push), a bond across a periodic
    boundary (WRAP: added after the push), or contact candidates
    (``contact_rows``; contact forces are added after the push). ``hold`` is
    reset first.
    """
    hold[:] = 0
    for i in range(lo, hi):
        for s in range(nbr.shape[1]):
            j = nbr[i, s]
            # a WRAP bond's force is added after the push (wrap_bond_forces)
            if (state[i, s] == INTACT and (j < lo or j >= hi)) or state[i, s] == WRAP:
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


@njit(cache=True, inline="always")
def _none_held(hold, a, b):
    h = 0
    for k in range(a, b):
        h |= hold[k]
    return h == 0


@njit(cache=True, error_model="numpy")
def leapfrog(
    x, v, f, mat, mass_of_mat, n_owned, dt, first, bc, bc_vel, x_ref, x_org, state, everyone,
    lo, hi, hold, exact=True,
):  # fmt: skip
    """One leapfrog step (Eqs. 16-18) of the owned particles, in place.

    Rows ``lo <= i < hi`` with ``hold[i] == 0`` are skipped (a fused
    :func:`bond_forces_push` advanced them already; ``lo = hi = 0``: none).

    On entry ``v`` holds ``v_{k-1/2}`` (or ``v_0`` when ``first``), ``f`` the
    force at ``x_k``. On exit ``v = v_{k+1/2}``, ``x = x_{k+1}``, and ``f`` is
    zero in the rows advanced (the next step accumulates into it without a
    separate zeroing pass over the array).

    Particles with ``bc[i] >= 0`` have their velocity held at ``bc_vel[bc[i]]``.

    Returns
    -------
    ke : float
        Kinetic energy at the whole step ``k`` from ``v_k = v_{k-1/2} + dt/2 a_k`` [J].
    max_disp2 : float
        With ``exact``: largest squared displacement since ``x_ref`` (float32,
        relative to ``x_org``) of a particle that still has an intact bond
        [m^2] (for halo rebuilds; the caller allows for the float32 rounding of
        ``x_ref``). Without: the largest squared component of ``v_{k+1/2}`` of
        those particles [m^2/s^2], from which the caller bounds their drift
        (``x_ref`` is not read).
    w_ext : float
        Work done on the body by the held (boundary) particles' supports in this
        step [J]: ``sum m (v_held - v_free) . v_held``.
    """
    d = x.shape[1]
    ke = 0.0
    max_disp2 = 0.0
    w_ext = 0.0
    half = 0.5 * dt
    i = -1
    while i + 1 < n_owned:
        i += 1
        if lo <= i < hi and hold[i] == 0:
            # advanced by the fused push: skip 64 rows at a time while none is held
            while i + 65 <= hi and _none_held(hold, i + 1, i + 65):
                i += 64
            continue
        m = mass_of_mat[mat[i]]
        b = bc[i]
        v2 = 0.0
        disp2 = 0.0
        for c in range(d):
            a = f[i, c] / m
            f[i, c] = 0.0  # used up: the next step accumulates into it
            if first:
                vk = v[i, c]
                vn = vk + half * a  # Eq. 16 (starter)
            else:
                vk = v[i, c] + half * a
                vn = v[i, c] + dt * a  # Eq. 17
            if b >= 0:
                # the support supplies the impulse m (v_held - v_free) and moves
                # with its particle over the drift: work (impulse) . v_held
                w_ext += m * (bc_vel[b, c] - vn) * bc_vel[b, c]
                vk = bc_vel[b, c]
                vn = bc_vel[b, c]
            v[i, c] = vn
            x[i, c] = x[i, c] + dt * vn  # Eq. 18
            v2 += vk * vk
            if exact:
                dd = (x[i, c] - x_org[c]) - x_ref[i, c]
                disp2 += dd * dd
            else:
                disp2 = max(disp2, vn * vn)
        ke += 0.5 * m * v2
        if disp2 > max_disp2:
            if everyone:  # contact: every particle needs fresh neighbour lists
                max_disp2 = disp2
                continue
            # without contact only bonded particles need fresh ghosts: a lone
            # particle flying away does not force rebuilds (it migrates at the next)
            for s in range(state.shape[1]):
                if _bonded(state[i, s]):
                    max_disp2 = disp2
                    break
    return ke, max_disp2, w_ext


@njit(cache=True)
def gather_rows(src, idx, out):
    """``out[k] = src[idx[k]]`` for 2-D ``src`` without temporaries."""
    for k in range(idx.shape[0]):
        for c in range(src.shape[1]):
            out[k, c] = src[idx[k], c]


# --------------------------------------------------------------------------
# counter-based random numbers: a pure function of (seed, purpose, id, k)
# --------------------------------------------------------------------------
_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(z: np.ndarray) -> np.ndarray:
    z = (z + np.uint64(0x9E3779B97F4A7C15)) & _M64
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _M64
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _M64
    return z ^ (z >> np.uint64(31))


def uniform(seed: int, purpose: int, ids: np.ndarray, k: int) -> np.ndarray:
    """Uniform numbers in [0, 1) keyed by (seed, purpose, global id, k).

    The same particle gets the same number on any rank count (HOOMD's
    RandomNumbers idea): nothing depends on which rank draws it.
    """
    with np.errstate(over="ignore"):
        h = _splitmix64(np.full(1, seed, dtype=np.uint64))
        h = _splitmix64(h ^ np.uint64(purpose))
        h = _splitmix64(h ^ np.uint64(k))
        z = _splitmix64(h ^ np.asarray(ids, dtype=np.uint64))
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


# --------------------------------------------------------------------------
# contact between particles that are not (or no longer) bonded
# --------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _cell_index(x, i, c, lo, cw, nc, per):
    """Cell of row ``i`` along axis ``c`` (periodic axes: modulo the period)."""
    u = x[i, c] - lo[c]
    if per[c] > 0.0:
        u -= per[c] * math.floor(u / per[c])
    return max(min(int(u / cw[c]), nc[c] - 1), 0)


@njit(cache=True, inline="always")
def _cell_of(x, i, lo, cw, nc, per, d):
    k = 0
    for c in range(d):
        k = k * nc[c] + _cell_index(x, i, c, lo, cw, nc, per)
    return k


@njit(cache=True)
def set_reference(x, x_org, x_ref, state, everyone):
    """``x_ref = float32(x - x_org)`` in place; returns the largest rounding [m].

    The rounding counts only for the rows the rebuild check looks at: every
    row if ``everyone`` (contact), else rows with an intact bond.
    """
    err = 0.0
    for i in range(x_ref.shape[0]):
        counts = everyone
        if not counts:
            for s in range(state.shape[1]):
                if _bonded(state[i, s]):
                    counts = True
                    break
        for c in range(x_ref.shape[1]):
            rel = x[i, c] - x_org[c]
            x_ref[i, c] = rel
            e = abs(rel - x_ref[i, c])
            if counts and e > err:
                err = e
    return err


@njit(cache=True)
def max_displacement2(x, x_org, x_ref, state, everyone, n_owned):
    """Largest squared displacement since ``x_ref`` of a watched row [m^2] (as :func:`leapfrog`)."""
    d = x.shape[1]
    z = state.shape[1]
    out = 0.0
    for i in range(n_owned):
        disp2 = 0.0
        for c in range(d):
            dd = (x[i, c] - x_org[c]) - x_ref[i, c]
            disp2 += dd * dd
        if disp2 > out and _watched(state, i, everyone, z):
            out = disp2
    return out


@njit(cache=True)
def unsorted_rows(gid, n):
    """Owned rows whose id is not larger than the previous row's (0: strictly increasing)."""
    bad = 0
    for i in range(1, n):
        if gid[i] <= gid[i - 1]:
            bad += 1
    return bad


@njit(cache=True)
def contact_candidates(x, gid, n_owned, reach, nbr, state, scratch, per):
    """Verlet lists: for each owned particle, every unbonded particle closer than ``reach``.

    Built on a cell grid over owned and ghost particles. Pairs joined by an
    intact bond are left out (the bond acts instead; in an unbroken solid the
    lists are empty); bonds that break before the next build are added by the
    caller (:func:`contact_forces`' ``ex_row``/``ex_j``). Each list is sorted by
    global id, so the contact forces summed over it do not depend on which
    rank holds which particle (or on when the lists were built: pairs beyond
    the contact distance contribute nothing). The positions are copied in cell
    order into ``scratch`` (float64, ``d`` columns, at least as many rows as
    ``x``, not sharing memory with it; a new array if it is smaller), in a
    Simulation the force array's buffer, which is free during a rebuild: that
    copy was the largest temporary of a run.

    Along a periodic axis (``per[c] > 0``, the period [m], at least twice
    ``reach``) the grid covers one period, positions are binned modulo it,
    neighbour cells wrap around and separations are the nearest image.

    Returns
    -------
    rows : (r,) int32
        Owned rows that have candidates, increasing (none in an unbroken solid:
        the lists cost nothing there).
    start : (r + 1,) int64
        CSR offsets of their lists.
    cand : (m,) int32
        Local rows of the candidates.
    """
    n, d = x.shape
    lo = np.empty(d)
    hi = np.empty(d)
    for c in range(d):
        lo[c] = x[0, c] if n else 0.0
        hi[c] = lo[c]
    for i in range(n):
        for c in range(d):
            lo[c] = min(lo[c], x[i, c])
            hi[c] = max(hi[c], x[i, c])
    for c in range(d):
        if per[c] > 0.0:  # one period, from wherever: positions are binned modulo it
            hi[c] = lo[c] + per[c]
    # cells at least `reach` wide, and no more cells than about half the rows
    # (debris flying far apart would otherwise ask for an enormous grid)
    nc = np.empty(d, dtype=np.int64)
    cw = np.empty(d)  # cell width per axis
    cs = reach
    cap = n // 2 + 64
    while True:
        fcell = 1.0  # the product in floating point: no integer overflow
        for c in range(d):
            fcell *= (hi[c] - lo[c]) / cs + 1.0
        if fcell <= cap:
            break
        cs *= (fcell / cap) ** (1.0 / d) * 1.01
    ncell = 1
    for c in range(d):
        if per[c] > 0.0:  # whole cells in the period, each at least cs wide
            nc[c] = max(1, int(per[c] / cs))
            cw[c] = per[c] / nc[c]
        else:
            nc[c] = max(1, int((hi[c] - lo[c]) / cs) + 1)
            cw[c] = cs
        ncell *= nc[c]
    # rows sorted by cell by counting (int32 order, no per-row cell array):
    # head[k + 1] counts, then ends, then (filled from the back) starts of cell k
    head = np.zeros(ncell + 2, dtype=np.int32)
    for i in range(n):
        head[_cell_of(x, i, lo, cw, nc, per, d) + 1] += 1
    for k in range(ncell):
        head[k + 1] += head[k]
    order = np.empty(n, dtype=np.int32)
    for i in range(n - 1, -1, -1):
        k = _cell_of(x, i, lo, cw, nc, per, d)
        head[k + 1] -= 1
        order[head[k + 1]] = i
    head = head[1:]  # cell k: head[k]..head[k+1]-1
    head[ncell] = n
    # positions in cell order: a cell's members are contiguous in memory
    xs = scratch[:n] if scratch.shape[0] >= n and scratch.shape[1] == d else np.empty((n, d))
    for p in range(n):
        for c in range(d):
            xs[p, c] = x[order[p], c]
    periodic = False
    for c in range(d):
        periodic |= per[c] > 0.0
    reach2 = reach * reach
    cap_r = 64
    rows = np.empty(cap_r, dtype=np.int32)
    start = np.zeros(cap_r + 1, dtype=np.int64)
    n_r = 0
    cap = 256  # both grow by doubling; an unbroken solid has no candidates
    cand = np.empty(cap, dtype=np.int32)
    m = 0
    idx = np.zeros(3, dtype=np.int64)
    # the neighbour cells along each axis as up to two ranges [r_lo, r_hi) (two
    # where a periodic axis wraps), and a dummy third axis in 2D
    r_lo = np.zeros((3, 2), dtype=np.int64)
    r_hi = np.zeros((3, 2), dtype=np.int64)
    n_rg = np.ones(3, dtype=np.int64)
    ncz = nc[2] if d == 3 else 1
    for i in range(n_owned):
        for c in range(d):
            idx[c] = _cell_index(x, i, c, lo, cw, nc, per)
        for c in range(d):
            a0, a1 = idx[c] - 1, idx[c] + 2
            n_rg[c] = 1
            if per[c] > 0.0 and nc[c] < 3:  # every cell of the period, once
                r_lo[c, 0], r_hi[c, 0] = 0, nc[c]
            elif per[c] > 0.0 and a0 < 0:
                r_lo[c, 0], r_hi[c, 0] = 0, a1
                r_lo[c, 1], r_hi[c, 1] = nc[c] - 1, nc[c]
                n_rg[c] = 2
            elif per[c] > 0.0 and a1 > nc[c]:
                r_lo[c, 0], r_hi[c, 0] = 0, 1
                r_lo[c, 1], r_hi[c, 1] = a0, nc[c]
                n_rg[c] = 2
            else:
                r_lo[c, 0], r_hi[c, 0] = max(a0, 0), min(a1, nc[c])
        if d == 2:
            r_lo[2, 0], r_hi[2, 0], n_rg[2] = 0, 1, 1
        first = m
        # the 3^d neighbour cells (cell index: x slowest, as in _cell_of); the
        # cells of one range along the last axis are consecutive cells, so their
        # members are one contiguous range of xs
        last = d - 1
        for g0 in range(n_rg[0]):
            for q0 in range(r_lo[0, g0], r_hi[0, g0]):
                for g1 in range(n_rg[1] if d == 3 else 1):
                    q1_lo = r_lo[1, g1] if d == 3 else 0
                    q1_hi = r_hi[1, g1] if d == 3 else 1
                    for q1 in range(q1_lo, q1_hi):
                        k = (q0 * nc[1] + q1) * ncz if d == 3 else q0 * nc[1]
                        for g2 in range(n_rg[last]):
                            e_lo, e_hi = r_lo[last, g2], r_hi[last, g2]
                            for p in range(head[k + e_lo], head[k + e_hi]):
                                r2 = 0.0
                                for c in range(d):
                                    dd = x[i, c] - xs[p, c]
                                    if periodic and per[c] > 0.0:
                                        dd -= per[c] * np.rint(dd / per[c])
                                    r2 += dd * dd
                                if not r2 < reach2:
                                    continue
                                j = order[p]
                                if j == i:
                                    continue
                                if i < nbr.shape[0]:
                                    bonded = False
                                    for s in range(nbr.shape[1]):
                                        if nbr[i, s] == j and _bonded(state[i, s]):
                                            bonded = True
                                            break
                                    if bonded:
                                        continue
                                if m == cap:
                                    cap *= 2
                                    grown = np.empty(cap, dtype=np.int32)
                                    grown[:m] = cand[:m]
                                    cand = grown
                                cand[m] = j
                                m += 1
        # sort this particle's candidates by global id (insertion sort: short lists)
        for a in range(first + 1, m):
            v = cand[a]
            g = gid[v]
            b = a - 1
            while b >= first and gid[cand[b]] > g:
                cand[b + 1] = cand[b]
                b -= 1
            cand[b + 1] = v
        if m > first:
            if n_r == cap_r:
                cap_r *= 2
                grown_r = np.empty(cap_r, dtype=np.int32)
                grown_r[:n_r] = rows[:n_r]
                rows = grown_r
                grown_s = np.zeros(cap_r + 1, dtype=np.int64)
                grown_s[: n_r + 1] = start[: n_r + 1]
                start = grown_s
            rows[n_r] = i
            n_r += 1
            start[n_r] = m
    return rows[:n_r].copy(), start[: n_r + 1].copy(), cand[:m].copy()


@njit(cache=True, inline="always")
def _contact_pair(x, i, j, d, mat, pair_law, laws, distance, factor, f, per, periodic):
    """Add the repulsion of pair (i, j) to ``f[i]``; return its energy (0 if apart) [J].

    With ``periodic`` the separation along axes with ``per[c] > 0`` is the
    nearest image (exactly the negative of the one ``j`` sees).
    """
    r2 = 0.0
    for c in range(d):
        dd = _sep(x, i, j, c, per) if periodic else x[i, c] - x[j, c]
        r2 += dd * dd
    if r2 >= distance * distance:
        return 0.0
    r = math.sqrt(r2)
    k = factor * laws[pair_law[mat[i], mat[j]], _S0]
    over = distance - r
    if r > 0.0:
        c0 = k * over / r
        for c in range(d):
            # (again: a scratch array here would be allocated per pair)
            dd = _sep(x, i, j, c, per) if periodic else x[i, c] - x[j, c]
            f[i, c] += c0 * dd
    return 0.5 * k * over * over


@njit(cache=True)
def merged_contact_lists(gid, rows, start, cand, ex_row, ex_j):
    """The contact lists merged with the pairs broken since they were built, as CSR.

    The same walk as :func:`contact_forces` (which keeps it inline: a per-step
    allocation of every pair would cost more than its pair loop): the rows of
    ``rows`` and ``ex_row`` in increasing order, each row's partners from
    ``cand`` and ``ex_j`` in increasing global id. Returns ``(visit, vstart,
    partner)``: row ``visit[t]`` has partners ``partner[vstart[t]:vstart[t+1]]``
    (a row of ``rows`` with an empty list is visited too). Used where the pairs
    are walked once more after the forces (friction, the stability estimate).
    """
    big = np.iinfo(np.int64).max
    n_rows = rows.shape[0]
    n_ex = ex_row.shape[0]
    visit = np.empty(n_rows + n_ex, dtype=np.int64)
    vstart = np.empty(n_rows + n_ex + 1, dtype=np.int64)
    partner = np.empty(cand.shape[0] + n_ex, dtype=np.int64)
    t = 0
    m = 0
    a = 0  # next entry of rows
    q = 0  # next entry of ex_row
    vstart[0] = 0
    while a < n_rows or q < n_ex:
        ra = rows[a] if a < n_rows else big
        rq = ex_row[q] if q < n_ex else big
        i = min(ra, rq)
        p, p_end = 0, 0
        if ra == i:
            p, p_end = start[a], start[a + 1]
            a += 1
        while p < p_end or (q < n_ex and ex_row[q] == i):
            take_ex = q < n_ex and ex_row[q] == i
            if take_ex and p < p_end:
                take_ex = gid[ex_j[q]] < gid[cand[p]]
            if take_ex:
                partner[m] = ex_j[q]
                q += 1
            else:
                partner[m] = cand[p]
                p += 1
            m += 1
        visit[t] = i
        t += 1
        vstart[t] = m
    return visit[:t], vstart[: t + 1], partner[:m]


@njit(cache=True)
def contact_forces(
    x, gid, mat, rows, start, cand, ex_row, ex_j, pair_law, laws, distance, factor, f,
    want_energy, per,
):  # fmt: skip
    """Repulsion between unbonded particles closer than ``distance``, added to ``f``.

    ``F = k (distance - r)`` along the pair, ``k = factor * S0`` of the pair's law.
    Partners are the Verlet lists (:func:`contact_candidates`: ``rows``,
    ``start``, ``cand``) merged with the pairs whose bond broke since they were
    built (``ex_row`` increasing, then ``gid[ex_j]`` increasing), in increasing
    global id. Returns the contact energy ``k (distance - r)^2 / 2`` counted at
    the smaller-id particle. ``per``: the period along each axis [m], 0 where
    not periodic (nearest-image separations).
    """
    d = x.shape[1]
    periodic = False
    for c in range(d):
        periodic |= per[c] > 0.0
    pe = 0.0
    big = np.iinfo(np.int64).max
    n_rows = rows.shape[0]
    n_ex = ex_row.shape[0]
    a = 0  # next entry of rows
    q = 0  # next entry of ex_row
    while a < n_rows or q < n_ex:
        ra = rows[a] if a < n_rows else big
        rq = ex_row[q] if q < n_ex else big
        i = min(ra, rq)
        p, p_end = 0, 0
        if ra == i:
            p, p_end = start[a], start[a + 1]
            a += 1
        gi = gid[i]
        while p < p_end or (q < n_ex and ex_row[q] == i):
            # next partner in global-id order from the two sorted lists
            take_ex = q < n_ex and ex_row[q] == i
            if take_ex and p < p_end:
                take_ex = gid[ex_j[q]] < gid[cand[p]]
            if take_ex:
                j = ex_j[q]
                q += 1
            else:
                j = cand[p]
                p += 1
            e = _contact_pair(x, i, j, d, mat, pair_law, laws, distance, factor, f, per, periodic)
            if want_energy and gi < gid[j]:
                pe += e
    return pe


@njit(cache=True)
def take_broken_now(state):
    """Rows and slots of the bonds marked BROKEN_NOW, which become BROKEN (in place)."""
    m = 0
    for i in range(state.shape[0]):
        for s in range(state.shape[1]):
            if state[i, s] == BROKEN_NOW:
                m += 1
    rows = np.empty(m, dtype=np.int64)
    slots = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(state.shape[0]):
        for s in range(state.shape[1]):
            if state[i, s] == BROKEN_NOW:
                state[i, s] = BROKEN
                rows[m] = i
                slots[m] = s
                m += 1
    return rows, slots


# --------------------------------------------------------------------------
# fragments: connected components over intact bonds
# --------------------------------------------------------------------------
@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def local_components(n_rows, n_owned, nbr, state):
    """Union-find over owned and ghost rows, joined by the owned particles' intact bonds.

    Returns the root row of every local row.
    """
    parent = np.arange(n_rows)
    for i in range(n_owned):
        for s in range(nbr.shape[1]):
            if _bonded(state[i, s]):
                a = _find(parent, i)
                b = _find(parent, nbr[i, s])
                if a != b:
                    if a < b:
                        parent[b] = a
                    else:
                        parent[a] = b
    for r in range(n_rows):
        parent[r] = _find(parent, r)
    return parent


@njit(cache=True)
def min_label_per_root(root, label):
    """``label[r] = min(label over rows with the same root)``, in place; True if any changed."""
    n = root.shape[0]
    best = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
    for r in range(n):
        if label[r] < best[root[r]]:
            best[root[r]] = label[r]
    changed = False
    for r in range(n):
        b = best[root[r]]
        if b != label[r]:
            label[r] = b
            changed = True
    return changed
