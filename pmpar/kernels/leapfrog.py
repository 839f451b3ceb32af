"""The leapfrog update (Eqs. 16-18) and the positions around it.

* :func:`leapfrog`: one step of every owned row not advanced already, with the
  kinetic energy at the whole step, the support work of held particles and
  the rebuild measure;
* :func:`_advance`: the same update of one component of a row, which the
  fused push (:mod:`pmpar.kernels.bonds`, :mod:`pmpar.kernels.runs`) inlines
  as soon as a row's force is complete: bitwise :func:`leapfrog`;
* the rebuild check: the reference positions (:func:`set_reference`), the
  displacement since them (:func:`max_displacement2`) and which rows count
  (:func:`_watched`); for a refresh of the few rows that moved far
  (``Simulation._refresh``), those rows (:func:`displaced_rows`) and their
  new reference (:func:`reset_reference`);
* :func:`gather_rows`: the copy of selected rows (the ghost positions a rank
  sends, :mod:`pmpar.comm.halo`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .state import _bonded


@njit(cache=True, inline="always", error_model="numpy")
def _advance(xc, vc, fc, m, dt, held, bcv):
    """Leapfrog (Eqs. 17-18) of one component of a row, bitwise as :func:`leapfrog`.

    ``xc`` [m], ``vc = v_{k-1/2}`` [m/s] and the force ``fc`` [N] on mass ``m``
    [kg]; ``held``: the velocity is prescribed, ``bcv`` [m/s]. Returns
    ``x_{k+1}``, ``v_{k+1/2}`` and the work of the support in this step [J]
    (0 where free). The fused push (:mod:`pmpar.kernels.bonds`,
    :mod:`pmpar.kernels.runs`) calls it for a row as soon as the row's force
    is complete, and stores the results itself: scalars only, since an
    inlined helper that is passed arrays increfs and decrefs each of them,
    atomically, at every call.
    """
    a = fc / m
    vn = vc + dt * a
    w = 0.0
    if held:
        w = m * (bcv - vn) * bcv
        vn = bcv
    return xc + dt * vn, vn, w


@njit(cache=True, inline="always")
def _watched(state, i, everyone, z):
    """Does row ``i``'s displacement count for the rebuild check (see :func:`leapfrog`)?"""
    if everyone:
        return True
    for s in range(z):
        if _bonded(state[i, s]):
            return True
    return False


@njit(cache=True, inline="always")
def _none_held(hold, a, b):
    h = 0
    for k in range(a, b):
        h |= hold[k]
    return h == 0


#: rows per block of :func:`leapfrog`'s flat loops at most, and at least
_BLOCK = 256
_BLOCK_MIN = 4


@njit(cache=True, error_model="numpy")
def leapfrog(
    x, v, f, mat, mass_of_mat, n_owned, dt, first, bc, bc_vel, x_ref, x_org, state, everyone,
    lo, hi, hold, exact=True, want_ke=True,
):  # fmt: skip
    """One leapfrog step (Eqs. 16-18) of the owned particles, in place.

    Rows ``lo <= i < hi`` with ``hold[i] == 0`` are skipped (a fused
    :func:`bond_forces_push` advanced them already; ``lo = hi = 0``: none).

    On entry ``v`` holds ``v_{k-1/2}`` (or ``v_0`` when ``first``), ``f`` the
    force at ``x_k``. On exit ``v = v_{k+1/2}``, ``x = x_{k+1}``, and ``f`` is
    zero in the rows advanced (the next step accumulates into it without a
    separate zeroing pass over the array).

    Particles with ``bc[i] >= 0`` have their velocity held at ``bc_vel[bc[i]]``.

    Blocks of at least ``_BLOCK_MIN`` consecutive free rows of one material
    (after the first step) are updated by flat loops over their components,
    which the compiler vectorises, and their energy and displacement summed
    per row after: the same operations as row by row, bitwise (1.4x faster on
    the crushed 2D wall, whose rows are all held from the fused push by their
    contacts). Without ``want_ke`` their kinetic energy is not summed.

    Returns
    -------
    ke : float
        Kinetic energy at the whole step ``k`` from ``v_k = v_{k-1/2} + dt/2 a_k`` [J]
        (with ``want_ke``; else only that of the rows outside the blocks below).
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
    # blocks of free rows of one material: flat loops over their components
    # (vectorised; the same operations per component as the rows below)
    xf = x.reshape(-1)
    vf = v.reshape(-1)
    ff = f.reshape(-1)
    rf = x_ref.reshape(-1)
    # their scratch in one allocation (each costs about 0.5 us: a 2D indenter's step,
    # whose rows the push advances, is 170 us)
    nb = d * _BLOCK
    scratch = np.empty(3 * nb + 1)
    X_ORG = scratch[:nb]
    for c in range(d if exact else 0):  # (read in exact mode only)
        X_ORG[c] = x_org[c]
    for q in range(d, nb if exact else 0):
        X_ORG[q] = X_ORG[q - d]
    V2 = scratch[nb : 2 * nb]
    D2 = scratch[2 * nb :]  # (and one slot: the running max, for the bit patterns)
    D2i = D2.view(np.int64)
    i = -1
    while i + 1 < n_owned:
        i += 1
        if lo <= i < hi and hold[i] == 0:
            # advanced by the fused push: skip 64 rows at a time while none is held,
            # then row by row to the next held one (not a 64-row look from every row:
            # in rubble, where every tenth row is held, that was 130 ns per held row)
            while i + 65 <= hi and _none_held(hold, i + 1, i + 65):
                i += 64
            while i + 1 < hi and hold[i + 1] == 0:
                i += 1
            continue
        if not first and bc[i] < 0:
            e = i + 1  # the block: rows not advanced already, free, of row i's material
            while (
                e < n_owned
                and e - i < _BLOCK
                and bc[e] < 0
                and mat[e] == mat[i]
                and not (lo <= e < hi and hold[e] == 0)
            ):
                e += 1
            if e - i >= _BLOCK_MIN:
                m = mass_of_mat[mat[i]]
                base = d * i
                n_q = d * (e - i)
                for q in range(n_q):
                    g = np.uint64(base + q)
                    a = ff[g] / m
                    ff[g] = 0.0  # used up: the next step accumulates into it
                    vk = vf[g] + half * a
                    vn = vf[g] + dt * a  # Eq. 17
                    xn = xf[g] + dt * vn  # Eq. 18
                    vf[g] = vn
                    xf[g] = xn
                    if want_ke:
                        V2[q] = vk * vk
                    if exact:
                        dd = (xn - X_ORG[q]) - rf[g]
                        D2[q] = dd * dd
                    else:
                        D2[q] = vn * vn
                # without the energy, in bound mode first a look at the bit patterns
                # (non-negative doubles order like int64): no entry above the running
                # max and none negative as int64 (no NaN, no -0.0), then no row can
                # raise it and the rows' pass is skipped (as the fused push does)
                look = not (want_ke or exact)
                if look:
                    D2[n_q] = max_disp2
                    top = D2i[n_q]
                    hi_b = np.int64(0)
                    lo_b = np.int64(0)
                    for q in range(n_q):
                        hi_b = max(hi_b, D2i[q])
                        lo_b = min(lo_b, D2i[q])
                    look = lo_b >= 0 and hi_b <= top
                for k in range(0 if look else e - i):
                    q = d * k
                    v2 = 0.0
                    disp2 = 0.0
                    for c in range(d):
                        if want_ke:
                            v2 += V2[q + c]
                        if exact:
                            disp2 += D2[q + c]
                        else:
                            disp2 = max(disp2, D2[q + c])
                    if want_ke:
                        ke += 0.5 * m * v2
                    if disp2 > max_disp2 and _watched(state, i + k, everyone, state.shape[1]):
                        max_disp2 = disp2
                i = e - 1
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
def displaced_rows(x, x_org, x_ref, state, everyone, n_owned, limit2):
    """Owned watched rows displaced more than ``sqrt(limit2)`` [m] since ``x_ref``, increasing.

    The displacement as :func:`max_displacement2` measures it (``x - x_org``
    against the float32 ``x_ref``), the rows as :func:`_watched` counts them.
    """
    d = x.shape[1]
    z = state.shape[1]
    out = np.empty(16, dtype=np.int64)
    m = 0
    for i in range(n_owned):
        disp2 = 0.0
        for c in range(d):
            dd = (x[i, c] - x_org[c]) - x_ref[i, c]
            disp2 += dd * dd
        if disp2 > limit2 and _watched(state, i, everyone, z):
            if m == out.shape[0]:
                grown = np.empty(2 * m, dtype=np.int64)
                grown[:m] = out
                out = grown
            out[m] = i
            m += 1
    return out[:m]


@njit(cache=True)
def reset_reference(x, x_org, x_ref, rows):
    """``x_ref[rows] = float32(x[rows] - x_org)``; returns the largest rounding [m].

    :func:`set_reference` for the rows ``rows`` only.
    """
    err = 0.0
    for t in range(rows.shape[0]):
        i = rows[t]
        for c in range(x_ref.shape[1]):
            rel = x[i, c] - x_org[c]
            x_ref[i, c] = rel
            err = max(err, abs(rel - x_ref[i, c]))
    return err


@njit(cache=True)
def gather_rows(src, idx, out):
    """``out[k] = src[idx[k]]`` for 2-D ``src`` without temporaries."""
    for k in range(idx.shape[0]):
        for c in range(src.shape[1]):
            out[k, c] = src[idx[k], c]
