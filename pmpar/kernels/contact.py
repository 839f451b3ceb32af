"""Contact between particles that are not (or no longer) bonded.

* :func:`contact_candidates`: Verlet lists built on a cell grid at a rebuild
  (pairs joined by an intact bond left out, and optionally those of a broken
  bond, whose contact the bond kernels sum in its slot), each sorted by global
  id; :func:`force_lists` and :func:`pairs_in_slots` tell the two kinds apart;
* :func:`contact_forces`: the repulsion ``F = k (distance - r)`` over those
  lists merged with the pairs added since (bonds across a period broken since,
  a refresh's pairs), in increasing global id, so the sum does not depend on
  the rank count;
* :func:`merged_contact_lists`: the same merge as CSR, for the walks after the
  forces (friction, the stability estimate);
* :func:`merge_pairs`: the pairs whose bond broke this step, merged into the
  sorted lists of those broken since the build;
* :func:`refresh_pairs`: between builds, the pairs that a few fast rows
  (flying debris) have come into reach of and the lists lack.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .laws import _S0
from .separation import _half, _wrap
from .state import _bonded, _broken


@njit(cache=True, inline="always")
def _cell_index(u, nc, per, iper, icw):
    """Cell along an axis of a coordinate ``u`` from the grid's low corner [m] (periodic
    axes, ``per > 0``: modulo the period ``per``).

    ``icw`` and ``iper`` are the reciprocal cell width and period: products,
    not divides (any binning that every row and search uses alike finds the
    same pairs; the lists are sorted by global id after). Scalars only: an
    inlined helper that is passed arrays increfs and decrefs each of them,
    atomically, at every call (the binning took 20 ms of 50 on an 82 000-row
    plate that way).
    """
    if per > 0.0:
        u -= per * math.floor(u * iper)
    return max(min(int(u * icw), nc - 1), 0)


@njit(cache=True)
def _grown(a, m, cap):
    """A copy of ``a[:m]`` in a new array of ``cap`` entries of its dtype (lists that double)."""
    out = np.empty(cap, dtype=a.dtype)
    out[:m] = a[:m]
    return out


@njit(cache=True)
def contact_candidates(x, gid, n_owned, reach, nbr, state, scratch, per, skip_slots=False):
    """Verlet lists: for each owned particle, every unbonded particle closer than ``reach``.

    Built on a cell grid over owned and ghost particles, each pair measured
    once (from its member earlier in cell order) and handed to both owned
    ends; 1.6-2.5x faster than a search per row (3D dart plate, 2D rubble, the
    cracked 3D wall: 61 -> 32, 7.4 -> 4.3, 99 -> 64 ms). Pairs joined by an
    intact bond are left out (the bond acts instead; in an unbroken solid the
    lists are empty); pairs that come into reach before the next build (a
    refresh's, and bonds that break: with ``skip_slots`` only those across a
    period) are added by the caller (:func:`contact_forces`'
    ``ex_row``/``ex_j``). Each list is sorted by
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

    With ``skip_slots`` the pairs of broken bonds whose contact the bond
    kernels sum are left out too (:func:`force_lists`: a slot names the
    partner, broken, and the separation is not across a period).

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
    # cells at least `reach` wide, and no more cells than about twice the rows
    # (debris flying far apart would otherwise ask for an enormous grid; with half
    # the rows, the cracked 3D dart plate's cells were 1.33x the reach, and its
    # search took 20 ms instead of 13-15 ms for 42 000 rows; the cell heads, int32,
    # take 8 B per row instead of 2)
    nc = np.empty(d, dtype=np.int64)
    cw = np.empty(d)  # cell width per axis
    cs = reach
    cap = 2 * n + 64
    while True:
        fcell = 1.0  # the product in floating point: no integer overflow
        for c in range(d):
            fcell *= (hi[c] - lo[c]) / cs + 1.0
        if fcell <= cap:
            break
        cs *= (fcell / cap) ** (1.0 / d) * 1.01
    ncell = 1
    icw = np.empty(d)
    iper = np.zeros(d)
    for c in range(d):
        if per[c] > 0.0:  # whole cells in the period, each at least cs wide
            nc[c] = max(1, int(per[c] / cs))
            cw[c] = per[c] / nc[c]
            iper[c] = 1.0 / per[c]
        else:
            nc[c] = max(1, int((hi[c] - lo[c]) / cs) + 1)
            cw[c] = cs
        # (a product with 1/cw may put a row on a cell edge one cell over: the cells
        # are still cw wide to rounding, cw >= reach, and the search below bins alike)
        icw[c] = 1.0 / cw[c]
        ncell *= nc[c]
    # rows sorted by cell by counting: head[k + 1] counts, then ends, then (filled
    # from the back) starts of cell k; each row's cell computed once (int32)
    head = np.zeros(ncell + 2, dtype=np.int32)
    cell = np.empty(n, dtype=np.int32)
    for i in range(n):
        k = 0  # x slowest
        for c in range(d):
            k = k * nc[c] + _cell_index(x[i, c] - lo[c], nc[c], per[c], iper[c], icw[c])
        cell[i] = k
        head[k + 1] += 1
    for k in range(ncell):
        head[k + 1] += head[k]
    order = np.empty(n, dtype=np.int32)
    for i in range(n - 1, -1, -1):
        k = cell[i]
        head[k + 1] -= 1
        order[head[k + 1]] = i
    head = head[1:]  # cell k: head[k]..head[k+1]-1
    head[ncell] = n
    # positions in cell order: a cell's members are contiguous in memory
    xs = scratch[:n] if scratch.shape[0] >= n and scratch.shape[1] == d else np.empty((n, d))
    for p in range(n):
        for c in range(d):
            xs[p, c] = x[order[p], c]
    reach2 = reach * reach
    # Each pair once: from the member of lower position p in cell order, the
    # members q > p of its 3^d neighbour cells (a cell's neighbourhood is
    # symmetric, and so are the separation and its square, bitwise: _wrap(-a)
    # is -_wrap(a)). A pair becomes a directed entry (row, partner) for each
    # owned end that is not bonded to the other (each end asks its own slots),
    # gathered per row after.
    cap = 256  # grows by doubling; an unbroken solid has no candidates
    e_row = np.empty(cap, dtype=np.int32)
    e_par = np.empty(cap, dtype=np.int32)
    m = 0
    idx = np.zeros(3, dtype=np.int64)
    # the neighbour cells along each axis as up to two ranges [r_lo, r_hi) (two
    # where a periodic axis wraps), and a dummy third axis in 2D
    r_lo = np.zeros((3, 2), dtype=np.int64)
    r_hi = np.zeros((3, 2), dtype=np.int64)
    n_rg = np.ones(3, dtype=np.int64)
    ncz = nc[2] if d == 3 else 1
    three = d == 3
    L0 = per[0]
    L1 = per[1]
    L2 = per[2] if three else 0.0
    H0, H1, H2 = _half(L0), _half(L1), _half(L2)
    z_slots = nbr.shape[1]
    n_nbr = nbr.shape[0]
    for k_cell in range(ncell):
        if head[k_cell] == head[k_cell + 1]:
            continue
        k = k_cell  # back into axes (x slowest, as binned)
        for c in range(d - 1, -1, -1):
            idx[c] = k % nc[c]
            k //= nc[c]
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
        last = d - 1
        for p in range(head[k_cell], head[k_cell + 1]):
            i = order[p]
            i_owned = i < n_owned
            xi0 = xs[p, 0]
            xi1 = xs[p, 1]
            xi2 = xs[p, 2] if three else 0.0
            # the neighbour cells (cell index: x slowest); the cells of one range
            # along the last axis are consecutive, so their members are one
            # contiguous range of xs, cut to q > p
            for g0 in range(n_rg[0]):
                for q0 in range(r_lo[0, g0], r_hi[0, g0]):
                    for g1 in range(n_rg[1] if d == 3 else 1):
                        q1_lo = r_lo[1, g1] if d == 3 else 0
                        q1_hi = r_hi[1, g1] if d == 3 else 1
                        for q1 in range(q1_lo, q1_hi):
                            kq = (q0 * nc[1] + q1) * ncz if d == 3 else q0 * nc[1]
                            for g2 in range(n_rg[last]):
                                e_lo, e_hi = r_lo[last, g2], r_hi[last, g2]
                                for q in range(max(head[kq + e_lo], p + 1), head[kq + e_hi]):
                                    # |x_i - x_j|^2 in axis order, the nearest image
                                    s0 = _wrap(xi0 - xs[q, 0], L0, H0)
                                    s1 = _wrap(xi1 - xs[q, 1], L1, H1)
                                    s2 = 0.0
                                    r2 = 0.0 + s0 * s0 + s1 * s1
                                    if three:
                                        s2 = _wrap(xi2 - xs[q, 2], L2, H2)
                                        r2 += s2 * s2
                                    if not r2 < reach2:
                                        continue
                                    j = order[q]
                                    j_owned = j < n_owned
                                    if not (i_owned or j_owned):
                                        continue  # two ghosts
                                    # each owned end, unless its own slots bond the two
                                    # (or, skip_slots, name them in a broken bond that
                                    # is not across a period: the bond kernels' contact)
                                    plain = skip_slots and s0 == xi0 - xs[q, 0]
                                    plain = plain and s1 == xi1 - xs[q, 1]
                                    if three:
                                        plain = plain and s2 == xi2 - xs[q, 2]
                                    to_i = i_owned
                                    if to_i and i < n_nbr:
                                        for s in range(z_slots):
                                            if nbr[i, s] == j and (
                                                _bonded(state[i, s])
                                                or (plain and _broken(state[i, s]))
                                            ):
                                                to_i = False
                                                break
                                    to_j = j_owned
                                    if to_j and j < n_nbr:
                                        for s in range(z_slots):
                                            if nbr[j, s] == i and (
                                                _bonded(state[j, s])
                                                or (plain and _broken(state[j, s]))
                                            ):
                                                to_j = False
                                                break
                                    if not (to_i or to_j):
                                        continue
                                    if m + 2 > cap:
                                        cap *= 2
                                        e_row = _grown(e_row, m, cap)
                                        e_par = _grown(e_par, m, cap)
                                    if to_i:
                                        e_row[m] = i
                                        e_par[m] = j
                                        m += 1
                                    if to_j:
                                        e_row[m] = j
                                        e_par[m] = i
                                        m += 1
    if m == 0:  # an unbroken solid: no per-row temporaries
        return np.zeros(0, dtype=np.int32), np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32)
    # per owned row (counting sort by row), then each list by global id
    cnt = np.zeros(n_owned + 1, dtype=np.int64)
    for e in range(m):
        cnt[e_row[e] + 1] += 1
    n_r = 0
    for i in range(n_owned):
        n_r += cnt[i + 1] > 0
        cnt[i + 1] += cnt[i]
    cand = np.empty(m, dtype=np.int32)
    fill = cnt[:n_owned].copy()
    for e in range(m):
        r = e_row[e]
        cand[fill[r]] = e_par[e]
        fill[r] += 1
    rows = np.empty(n_r, dtype=np.int32)
    start = np.zeros(n_r + 1, dtype=np.int64)
    t = 0
    for i in range(n_owned):
        first, end = cnt[i], cnt[i + 1]
        if end == first:
            continue
        rows[t] = i
        start[t + 1] = end
        t += 1
        for a in range(first + 1, end):  # insertion sort by global id: short lists
            v = cand[a]
            g = gid[v]
            b = a - 1
            while b >= first and gid[cand[b]] > g:
                cand[b + 1] = cand[b]
                b -= 1
            cand[b + 1] = v
    return rows, start, cand


@njit(cache=True)
def _listed(gid, i, k, rows, start, cand, ex_row, ex_j):
    """Is the pair (row ``i``, partner ``k``) in row ``i``'s list or among the pairs added since?

    Both are sorted (``rows``, ``ex_row`` increasing; each row's partners by
    global id): binary searches for the row, a walk of its short list.
    """
    t = np.searchsorted(rows, i)
    if t < rows.shape[0] and rows[t] == i:
        for p in range(start[t], start[t + 1]):
            if cand[p] == k:
                return True
            if gid[cand[p]] > gid[k]:
                break
    q = np.searchsorted(ex_row, i)
    while q < ex_row.shape[0] and ex_row[q] == i:
        if ex_j[q] == k:
            return True
        q += 1
    return False


@njit(cache=True, inline="always")
def _bonded_to(nbr, state, i, k):
    """Does an intact bond of row ``i``'s slots join it to row ``k``?"""
    for s in range(nbr.shape[1]):
        if nbr[i, s] == k and _bonded(state[i, s]):
            return True
    return False


@njit(cache=True)
def refresh_pairs(x, gid, n_owned, reach, nbr, state, per, query, g_query, rows, start, cand,
                  ex_row, ex_j):  # fmt: skip
    """The unbonded pairs of the rows ``query`` closer than ``reach`` that the lists lack.

    Between two builds of the lists a few fast rows (debris) may be refreshed
    instead of rebuilding every list (``Simulation._refresh``). Each owned
    query row is measured against every row, owned and ghost; each ghost row
    of ``g_query`` (a row that its owner refreshes) against every owned row
    that is not a query row itself (``O((len(query) + len(g_query)) n)``, for
    a few dozen rows; the nearest image along periodic axes, as the search).
    A pair closer than ``reach`` that no intact bond joins and that is in
    neither the Verlet lists (``rows``, ``start``, ``cand``) nor the pairs
    added since (``ex_row``, ``ex_j``) becomes a directed entry for each
    owned end: both for two owned rows (found once if both are query rows),
    one for an owned row and a ghost. Each rank so adds the entries of its own
    rows, and the owner of a ghost query row adds its side.

    Returns ``(new_row, new_j)``: int64 rows and partners, unsorted.
    """
    n, d = x.shape
    three = d == 3
    L0 = per[0]
    L1 = per[1]
    L2 = per[2] if three else 0.0
    H0, H1, H2 = _half(L0), _half(L1), _half(L2)
    reach2 = reach * reach
    is_q = np.zeros(n_owned, dtype=np.uint8)
    for t in range(query.shape[0]):
        is_q[query[t]] = 1
    cap = 16
    new_row = np.empty(cap, dtype=np.int64)
    new_j = np.empty(cap, dtype=np.int64)
    m = 0
    n_q = query.shape[0]
    for t in range(n_q + g_query.shape[0]):
        i = query[t] if t < n_q else g_query[t - n_q]
        ghost_i = t >= n_q
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2] if three else 0.0
        for k in range(n_owned if ghost_i else n):
            # |x_i - x_k|^2 in axis order, the nearest image (scalars: no helper is passed
            # an array in this loop, see pmpar.kernels)
            s0 = _wrap(xi0 - x[k, 0], L0, H0)
            s1 = _wrap(xi1 - x[k, 1], L1, H1)
            r2 = 0.0 + s0 * s0 + s1 * s1
            if three:
                s2 = _wrap(xi2 - x[k, 2], L2, H2)
                r2 += s2 * s2
            if k == i or not r2 < reach2:
                continue
            if ghost_i:  # the pair (k, i) of owned row k, unless k's own search finds it
                if is_q[k] or _bonded_to(nbr, state, k, i):
                    continue
                if _listed(gid, k, i, rows, start, cand, ex_row, ex_j):
                    continue
            else:
                owned_k = k < n_owned
                if owned_k and is_q[k] and k < i:
                    continue  # (found from k)
                if _bonded_to(nbr, state, i, k):
                    continue
                if _listed(gid, i, k, rows, start, cand, ex_row, ex_j):
                    continue
            if m + 2 > cap:
                cap *= 2
                new_row = _grown(new_row, m, cap)
                new_j = _grown(new_j, m, cap)
            if ghost_i:
                new_row[m] = k
                new_j[m] = i
                m += 1
            else:
                new_row[m] = i
                new_j[m] = k
                m += 1
                if k < n_owned:
                    new_row[m] = k
                    new_j[m] = i
                    m += 1
    return new_row[:m], new_j[:m]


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


def _make_contact_forces(D):
    """Compile :func:`contact_forces` for dimension ``D`` (2 or 3).

    With ``D`` a compile-time constant the positions are read flat at a
    constant stride and no axis test is left in the pair loops (1.5x faster
    on a cracked periodic 3D wall than the same loops with ``x.shape[1]``).
    """

    @njit(cache=True, error_model="numpy")
    def kernel(x, gid, mat, rows, start, cand, ex_row, ex_j, pair_law, laws, distance, factor,
               f, want_energy, per, fwd, pull):  # fmt: skip
        three = D == 3
        xf = x.reshape(-1)  # flat, at the compile-time stride D
        ff = f.reshape(-1)
        dd = np.uint64(D)
        n_owned = f.shape[0]
        L0 = per[0]
        L1 = per[1]
        L2 = per[2] if three else 0.0
        H0, H1, H2 = _half(L0), _half(L1), _half(L2)
        dist2 = distance * distance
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
            pushing = pull[i] == 0  # its backward pairs were pushed into f[i] already
            p, p_end = 0, 0
            if ra == i:
                p, p_end = start[a], start[a + 1]
                if pushing and rq != i:
                    p = fwd[a]  # the list alone: its forward partners start there
                a += 1
            gi = gid[i]
            mi = mat[i]
            f0 = f[i, 0]  # the row's running force, in registers
            f1 = f[i, 1]
            f2 = f[i, 2] if three else 0.0
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if three else 0.0
            # the pair term below is written twice, in the two loops: numba keeps the
            # running force in registers only when it is inline (an inline helper
            # returning it, or a 3-array, is 3x slower)
            if rq != i:  # no pair broken since the build: the list alone
                for t in range(p, p_end):
                    j = cand[t]
                    pj = np.uint64(j) * dd
                    # x_i - x_j, the nearest image along periodic axes (_sep)
                    d0 = _wrap(xi0 - xf[pj], L0, H0)
                    d1 = _wrap(xi1 - xf[pj + np.uint64(1)], L1, H1)
                    d2 = _wrap(xi2 - xf[pj + np.uint64(2)], L2, H2) if three else 0.0
                    r2 = 0.0 + d0 * d0 + d1 * d1  # (the order of a sum over the axes)
                    if three:
                        r2 += d2 * d2
                    if r2 >= dist2:
                        continue
                    r = math.sqrt(r2)
                    k = factor * laws[pair_law[mi, mat[j]], _S0]
                    over = distance - r
                    forward = gi < gid[j]
                    if r > 0.0:
                        c0 = k * over / r
                        f0 += c0 * d0
                        f1 += c0 * d1
                        if three:
                            f2 += c0 * d2
                        # Newton's third law into a forward partner that adds no
                        # backward pair itself: -c0 d exactly its own term
                        if forward and j < n_owned and pull[j] == 0:
                            ff[pj] -= c0 * d0
                            ff[pj + np.uint64(1)] -= c0 * d1
                            if three:
                                ff[pj + np.uint64(2)] -= c0 * d2
                    if want_energy and forward:
                        pe += 0.5 * k * over * over
            else:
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
                    forward = gi < gid[j]
                    if pushing and not forward:
                        continue  # (pushed into f[i] by j)
                    pj = np.uint64(j) * dd
                    d0 = _wrap(xi0 - xf[pj], L0, H0)
                    d1 = _wrap(xi1 - xf[pj + np.uint64(1)], L1, H1)
                    d2 = _wrap(xi2 - xf[pj + np.uint64(2)], L2, H2) if three else 0.0
                    r2 = 0.0 + d0 * d0 + d1 * d1
                    if three:
                        r2 += d2 * d2
                    if r2 >= dist2:
                        continue
                    r = math.sqrt(r2)
                    k = factor * laws[pair_law[mi, mat[j]], _S0]
                    over = distance - r
                    if r > 0.0:
                        c0 = k * over / r
                        f0 += c0 * d0
                        f1 += c0 * d1
                        if three:
                            f2 += c0 * d2
                        if forward and j < n_owned and pull[j] == 0:
                            ff[pj] -= c0 * d0
                            ff[pj + np.uint64(1)] -= c0 * d1
                            if three:
                                ff[pj + np.uint64(2)] -= c0 * d2
                    if want_energy and forward:
                        pe += 0.5 * k * over * over
            f[i, 0] = f0
            f[i, 1] = f1
            if three:
                f[i, 2] = f2
        return pe

    return kernel


@njit(cache=True, inline="always")
def _in_slots(x, nbr, state, per, i, j):
    """Is the pair ``(i, j)`` a broken bond of row ``i`` whose contact the bond kernels
    compute (a slot of ``i`` names ``j``, broken, and ``x_i - x_j`` is the nearest
    image: not across a periodic boundary)?"""
    if i >= nbr.shape[0]:
        return False
    for s in range(nbr.shape[1]):
        if nbr[i, s] == j and _broken(state[i, s]):
            for c in range(x.shape[1]):
                dd = x[i, c] - x[j, c]
                if _wrap(dd, per[c], _half(per[c])) != dd:
                    return False
            return True
    return False


@njit(cache=True)
def pairs_in_slots(x, nbr, state, per, row, j):
    """Per pair ``(row[k], j[k])``: is its contact the bond kernels' (see :func:`force_lists`)?"""
    out = np.zeros(row.shape[0], dtype=np.bool_)
    for k in range(row.shape[0]):
        out[k] = _in_slots(x, nbr, state, per, row[k], j[k])
    return out


@njit(cache=True)
def force_lists(x, nbr, state, per, rows, start, cand):
    """The contact lists without the pairs of broken bonds that the bond kernels compute.

    The bond kernels (:func:`pmpar.kernels.bond_forces_push`, ``_pull``) sum a
    broken bond's contact in the slot's place (a slot of row ``i`` names
    ``j``, BROKEN or BROKEN_NOW); the contact kernel takes every other pair:
    between particles that were never bonded, and bonds across a periodic
    boundary, whose separation in the slot is not the nearest image (and
    longer than the contact distance: a period is at least twice the lists'
    reach). Which side of that line a pair is on does not change before the
    next build (its ends move less than a skin).

    Returns
    -------
    rows, start, cand
        As :func:`contact_candidates`, rows with no pair left dropped.
    """
    n_rows = rows.shape[0]
    keep = np.zeros(cand.shape[0], dtype=np.bool_)
    m = 0
    r = 0
    for a in range(n_rows):
        i = rows[a]
        k = 0
        for p in range(start[a], start[a + 1]):
            if not _in_slots(x, nbr, state, per, i, cand[p]):
                keep[p] = True
                k += 1
        m += k
        r += k > 0
    out_rows = np.empty(r, dtype=rows.dtype)
    out_start = np.empty(r + 1, dtype=start.dtype)
    out_cand = np.empty(m, dtype=cand.dtype)
    out_start[0] = 0
    r = 0
    m = 0
    for a in range(n_rows):
        m0 = m
        for p in range(start[a], start[a + 1]):
            if keep[p]:
                out_cand[m] = cand[p]
                m += 1
        if m > m0:
            out_rows[r] = rows[a]
            r += 1
            out_start[r] = m
    return out_rows, out_start, out_cand


@njit(cache=True)
def contact_push_plan(gid, n_owned, rows, start, cand):
    """Which rows push their contact pairs, and where each list's forward partners start.

    A row pushes (``pull[i] == 0``) when none of its candidates is a ghost
    (a row ``>= n_owned``): its pairs with larger-id partners are computed once
    and their terms added to both rows, the partner's added into ``f`` at
    once (Newton's third law). Rows with a ghost partner pull: they compute
    every pair themselves. ``fwd[t]`` is the first entry of row ``rows[t]``'s
    list (sorted by global id) whose partner has a larger id.

    Returns ``fwd`` (int64, per entry of ``rows``) and ``pull`` (uint8, per owned row).
    """
    pull = np.zeros(n_owned, dtype=np.uint8)
    fwd = np.empty(rows.shape[0], dtype=np.int64)
    for t in range(rows.shape[0]):
        i = rows[t]
        g = gid[i]
        fwd[t] = start[t + 1]
        found = False
        for p in range(start[t], start[t + 1]):
            j = cand[p]
            if j >= n_owned:
                pull[i] = 1
            if not found and gid[j] > g:
                fwd[t] = p
                found = True
    return fwd, pull


_CONTACT_FORCES = {D: _make_contact_forces(D) for D in (2, 3)}


def contact_forces(
    x, gid, mat, rows, start, cand, ex_row, ex_j, pair_law, laws, distance, factor, f,
    want_energy, per, fwd=None, pull=None,
):  # fmt: skip
    """Repulsion between unbonded particles closer than ``distance``, added to ``f``.

    ``F = k (distance - r)`` along the pair, ``k = factor * S0`` of the pair's law.
    Partners are the Verlet lists (:func:`contact_candidates`: ``rows``,
    ``start``, ``cand``) merged with the pairs whose bond broke since they were
    built (``ex_row`` increasing, then ``gid[ex_j]`` increasing), in increasing
    global id. Returns the contact energy ``k (distance - r)^2 / 2`` counted at
    the smaller-id particle. ``per``: the period along each axis [m], 0 where
    not periodic (nearest-image separations, :func:`pmpar.kernels.separation._wrap`).
    ``x`` must be C-contiguous (it is read flat).

    Each row's force is carried in registers over its pairs, starting from
    ``f[i]`` and adding each pair's term in partner order: the same additions
    in the same order as adding to ``f[i]`` pair by pair, so bitwise the same,
    without a store and reload of ``f[i]`` per pair (5x faster on rubble).

    With ``fwd`` and ``pull`` (:func:`contact_push_plan`, the lists' pairs
    broken since the build counted in ``pull`` too), each pair of two rows
    that push is computed once, at its smaller-id end, which adds minus its
    term to the partner's ``f`` (the partner's own term bitwise: the
    separation is the negated one). Rows are walked in increasing id, so a
    row has received its backward pairs' terms in increasing partner id
    before it adds its forward ones: the same additions in the same order as
    without, bitwise, in half the pair terms. Without them, every row computes
    every pair (``pull`` all ones).

    """
    if not x.flags.c_contiguous:
        raise ValueError("contact_forces: x must be C-contiguous (it is read flat)")
    if not f.flags.c_contiguous:
        raise ValueError("contact_forces: f must be C-contiguous (it is written flat)")
    if pull is None:
        fwd = np.zeros(len(rows), dtype=np.int64)
        pull = np.ones(f.shape[0], dtype=np.uint8)
    if len(pull) != f.shape[0] or len(fwd) != len(rows):  # (the kernel reads them unchecked)
        raise ValueError("contact_forces: pull needs a flag per row of f, fwd an entry per row")
    return _CONTACT_FORCES[x.shape[1]](
        x, gid, mat, rows, start, cand, ex_row, ex_j, pair_law, laws, distance, factor, f,
        want_energy, per, fwd, pull,
    )  # fmt: skip


@njit(cache=True)
def merge_pairs(gid, ex_row, ex_j, new_row, new_j):
    """The pairs ``(ex_row, ex_j)`` and ``(new_row, new_j)`` as one list, sorted.

    Both inputs are sorted by row, then by ``gid`` of the partner (the order
    :func:`contact_forces` walks them in); so is the result. A merge, linear in
    the pairs, instead of sorting every pair again each time bonds break (a
    lexsort of all the pairs broken since the build, per step, was a third of
    a breaking 3D wall's step). A pair is in at most one of the two lists.
    """
    n_a = ex_row.shape[0]
    n_b = new_row.shape[0]
    rows = np.empty(n_a + n_b, dtype=np.int64)
    js = np.empty(n_a + n_b, dtype=np.int64)
    a = 0
    b = 0
    for t in range(n_a + n_b):
        take_b = a == n_a
        if not take_b and b < n_b:
            ra, rb = ex_row[a], new_row[b]
            take_b = rb < ra or (rb == ra and gid[new_j[b]] < gid[ex_j[a]])
        if take_b:
            rows[t] = new_row[b]
            js[t] = new_j[b]
            b += 1
        else:
            rows[t] = ex_row[a]
            js[t] = ex_j[a]
            a += 1
    return rows, js
