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
