"""Compiled kernels: bond forces with breaking, and the leapfrog update.

No MPI and no Python objects in here: plain arrays in, plain arrays out.
Particles ``0..n_owned-1`` are owned, the rest are ghosts (positions only).

Bond states (``state[i, s]`` for slot ``s`` of particle ``i``):

* ``NO_BOND`` (0): no neighbour in that lattice direction at the start,
* ``INTACT`` (1),
* ``BROKEN_NOW`` (3): broke in the force call just made (the caller logs it and
  turns it into ``BROKEN``),
* ``BROKEN`` (2): broken for good.

Determinism: the force on a particle is the sum over its slots in slot order
of terms computed from the two endpoint positions only, and ``x_i - x_j`` is
exactly ``-(x_j - x_i)`` in IEEE arithmetic, so both endpoints of a bond
compute the bitwise-same length and take the same breaking decision — on
whichever rank each of them lives. Reductions (energies, counts) count a bond
once, at its endpoint with the smaller global id.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NO_BOND = 0
INTACT = 1
BROKEN = 2
BROKEN_NOW = 3

# law table columns (see pmpar.materials.base.COLUMNS)
_KIND, _R0, _S0, _G, _H, _P, _Q, _RT, _RC, _PHI0 = range(10)


@njit(cache=True, inline="always")
def _force_and_phi(law, r, laws):
    """Bond force [N] (positive = repulsive) and potential [J] at length r."""
    if laws[law, _KIND] == 0.0:  # Eq. 15
        dr = r - laws[law, _R0]
        return -laws[law, _S0] * dr, 0.5 * laws[law, _S0] * dr * dr
    G = laws[law, _G]
    H = laws[law, _H]
    p = laws[law, _P]
    q = laws[law, _Q]
    rp = r ** (-p)
    rq = r ** (-q)
    F = -G * rp + H * rq  # Eq. 1
    if p == 1.0:
        phi = G * math.log(r) - H * rq * r / (1.0 - q)
    else:
        phi = G * rp * r / (1.0 - p) - H * rq * r / (1.0 - q)
    return F, phi - laws[law, _PHI0]


@njit(cache=True)
def bond_forces(x, gid, mat, n_owned, nbr, state, pair_law, laws, f, want_energy):
    """Bond forces on the owned particles; break bonds that left ``[r_c, r_t]``.

    Parameters
    ----------
    x : (n, d) float64
        Positions of owned and ghost particles [m].
    gid : (n,) int64
        Global ids.
    mat : (n,) int32
        Material index.
    n_owned : int
        Number of owned particles (the first rows).
    nbr : (n_owned, z) int32
        Local row of the partner in each slot (-1: none).
    state : (n_owned, z) int8
        Bond states, updated in place (INTACT -> BROKEN_NOW).
    pair_law : (n_mat, n_mat) int32
        Law index of a bond between two materials.
    laws : (n_laws, 10) float64
        Law table.
    f : (n_owned, d) float64
        Output forces [N].
    want_energy : bool
        Accumulate potential energy (costs a little; only on thermo steps).

    Returns
    -------
    pe : float
        Potential energy of intact bonds counted at their smaller-id endpoint [J].
    n_broken : int
        Bonds that broke now, counted at their smaller-id endpoint.
    e_broken : float
        Potential energy those bonds held at their failure length (``r_t`` or
        ``r_c``) [J]: the fracture energy taken out of the system.
    n_slots_broken : int
        Slots of owned particles that broke now (both endpoints counted).
    """
    d = x.shape[1]
    z = nbr.shape[1]
    pe = 0.0
    e_broken = 0.0
    n_broken = 0
    n_slots = 0
    for i in range(n_owned):
        fi0 = 0.0
        fi1 = 0.0
        fi2 = 0.0
        mi = mat[i]
        for s in range(z):
            if state[i, s] != INTACT:
                continue
            j = nbr[i, s]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            r2 = d0 * d0 + d1 * d1
            d2 = 0.0
            if d == 3:
                d2 = x[i, 2] - x[j, 2]
                r2 += d2 * d2
            r = math.sqrt(r2)
            law = pair_law[mi, mat[j]]
            F, phi = _force_and_phi(law, r, laws)
            if r > laws[law, _RT] or r < laws[law, _RC]:
                state[i, s] = BROKEN_NOW
                n_slots += 1
                if gid[i] < gid[j]:
                    n_broken += 1
                    # the energy the bond held at its failure length: a bond can
                    # overshoot r_t within one step, but never carried force there
                    r_fail = laws[law, _RT] if r > laws[law, _RT] else laws[law, _RC]
                    e_broken += _force_and_phi(law, r_fail, laws)[1]
                continue
            c = F / r  # Eq. 5: F along r_ji / r_ij
            fi0 += c * d0
            fi1 += c * d1
            fi2 += c * d2
            if want_energy and gid[i] < gid[j]:
                pe += phi
        f[i, 0] = fi0
        f[i, 1] = fi1
        if d == 3:
            f[i, 2] = fi2
    return pe, n_broken, e_broken, n_slots


@njit(cache=True)
def leapfrog(x, v, f, mat, mass_of_mat, n_owned, dt, first, bc, bc_vel, x_ref, state, everyone):
    """One leapfrog step (Eqs. 16-18) of the owned particles, in place.

    On entry ``v`` holds ``v_{k-1/2}`` (or ``v_0`` when ``first``), ``f`` the
    force at ``x_k``. On exit ``v = v_{k+1/2}``, ``x = x_{k+1}``.

    Particles with ``bc[i] >= 0`` have their velocity held at ``bc_vel[bc[i]]``.

    Returns
    -------
    ke : float
        Kinetic energy at the whole step ``k`` from ``v_k = v_{k-1/2} + dt/2 a_k`` [J].
    max_disp2 : float
        Largest squared displacement since ``x_ref`` of a particle that still has
        an intact bond [m^2] (for halo rebuilds).
    w_ext : float
        Work done on the body by the held (boundary) particles' supports in this
        step [J]: ``sum m (v_held - v_free) . v_held``.
    """
    d = x.shape[1]
    ke = 0.0
    max_disp2 = 0.0
    w_ext = 0.0
    half = 0.5 * dt
    for i in range(n_owned):
        m = mass_of_mat[mat[i]]
        b = bc[i]
        v2 = 0.0
        disp2 = 0.0
        for c in range(d):
            a = f[i, c] / m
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
            dd = x[i, c] - x_ref[i, c]
            disp2 += dd * dd
        ke += 0.5 * m * v2
        if disp2 > max_disp2:
            if everyone:  # contact: every particle needs fresh neighbour lists
                max_disp2 = disp2
                continue
            # without contact only bonded particles need fresh ghosts: a lone
            # particle flying away does not force rebuilds (it migrates at the next)
            for s in range(state.shape[1]):
                if state[i, s] == INTACT:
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
@njit(cache=True)
def contact_candidates(x, gid, n_owned, reach):
    """Verlet lists: for each owned particle, every other particle closer than ``reach``.

    Built on a cell grid over owned and ghost particles. Each list is sorted by
    global id, so the contact forces summed over it do not depend on which
    rank holds which particle (or on when the lists were built: pairs beyond
    the contact distance contribute nothing).

    Returns
    -------
    start : (n_owned + 1,) int64
        CSR offsets.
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
    nc = np.empty(d, dtype=np.int64)
    for c in range(d):
        nc[c] = max(1, min(int((hi[c] - lo[c]) / reach) + 1, 1 << 20))
    ncell = 1
    for c in range(d):
        ncell *= nc[c]
    cell = np.empty(n, dtype=np.int64)
    for i in range(n):
        k = 0
        for c in range(d):
            ic = min(int((x[i, c] - lo[c]) / reach), nc[c] - 1)
            k = k * nc[c] + ic
        cell[i] = k
    order = np.argsort(cell)
    head = np.full(ncell + 1, 0, dtype=np.int64)
    for i in range(n):
        head[cell[i] + 1] += 1
    for k in range(ncell):
        head[k + 1] += head[k]
    reach2 = reach * reach
    start = np.zeros(n_owned + 1, dtype=np.int64)
    cap = 16 * n_owned + 16
    cand = np.empty(cap, dtype=np.int32)
    m = 0
    idx = np.empty(d, dtype=np.int64)
    for i in range(n_owned):
        for c in range(d):
            idx[c] = min(int((x[i, c] - lo[c]) / reach), nc[c] - 1)
        first = m
        n_nb = 3**d
        for t in range(n_nb):
            # neighbour cell: offsets (t // 3^c) % 3 - 1 per axis, indexed as in `cell`
            k = 0
            ok = True
            p3 = 1
            for c in range(d):
                q = idx[c] + (t // p3) % 3 - 1
                p3 *= 3
                if q < 0 or q >= nc[c]:
                    ok = False
                    break
                k = k * nc[c] + q
            if not ok:
                continue
            for p in range(head[k], head[k + 1]):
                j = order[p]
                if j == i:
                    continue
                r2 = 0.0
                for c in range(d):
                    dd = x[i, c] - x[j, c]
                    r2 += dd * dd
                if r2 < reach2:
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
        start[i + 1] = m
    return start, cand[:m].copy()


@njit(cache=True)
def contact_forces(
    x,
    gid,
    mat,
    n_owned,
    start,
    cand,
    nbr_gid,
    state,
    pair_law,
    laws,
    distance,
    factor,
    f,
    want_energy,
):
    """Repulsion between unbonded particles closer than ``distance``, added to ``f``.

    ``F = k (distance - r)`` along the pair, ``k = factor * S0`` of the pair's law.
    A bonded pair (intact bond) is skipped: the bond acts instead. Returns the
    contact energy ``k (distance - r)^2 / 2`` counted at the smaller-id particle.
    """
    d = x.shape[1]
    z = nbr_gid.shape[1]
    pe = 0.0
    for i in range(n_owned):
        gi = gid[i]
        for p in range(start[i], start[i + 1]):
            j = cand[p]
            r2 = 0.0
            for c in range(d):
                dd = x[i, c] - x[j, c]
                r2 += dd * dd
            if r2 >= distance * distance:
                continue
            gj = gid[j]
            bonded = False
            for s in range(z):
                if nbr_gid[i, s] == gj and state[i, s] == INTACT:
                    bonded = True
                    break
            if bonded:
                continue
            r = math.sqrt(r2)
            k = factor * laws[pair_law[mat[i], mat[j]], _S0]
            over = distance - r
            if r > 0.0:
                c0 = k * over / r
                for c in range(d):
                    f[i, c] += c0 * (x[i, c] - x[j, c])
            if want_energy and gi < gj:
                pe += 0.5 * k * over * over
    return pe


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
            if state[i, s] == INTACT:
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
