r"""The time step from the body: the largest eigenvalue of ``M^-1 K`` as it is.

Leapfrog is stable while ``omega_max dt < 2`` (Eq. 19), with ``omega_max^2``
the largest eigenvalue of ``M^-1 K``, ``K`` the tangent stiffness of the body
at its current positions. :func:`pmpar.sim.stability` bounds it from the
lattice alone (stiffest law at its stiffest allowed length, lightest
particle); here it is estimated from the body as it is: every intact bond
with its own law and current length, the two masses it joins, the active
contacts, rigid-body contacts.

Sign conventions
----------------
A pair force law ``F(r)`` is positive when repulsive (Eq. 1, Eq. 15). With
``d = x_i - x_j``, ``r = |d|``, ``n = d / r`` the force on ``i`` is
``f_i = F(r) n`` (Eq. 5) and on ``j`` ``-F(r) n``. The pair's tangent
stiffness is the Hessian of its potential ``phi`` (``F = -phi'``):

.. math::

    K_b = -\frac{\partial f_i}{\partial x_i}
        = k_n\, n n^T + g\, (I - n n^T), \qquad
    k_n = -\frac{dF}{dr} = \phi''(r), \qquad g = -\frac{F}{r} = \frac{\phi'(r)}{r},

and ``K`` has the blocks ``K_ii += K_b``, ``K_jj += K_b``, ``K_ij = K_ji -= K_b``.
A stretched bond (``F < 0``) stiffens transversally (``g > 0``, the tension
of a string); a compressed one (``F > 0``) softens (``g < 0``). For the
linear law ``k_n = S0`` (Eq. 15), for Eq. 1

.. math::  k_n = -p\,G\,r^{-p-1} + q\,H\,r^{-q-1}.

A contact between unbonded particles closer than ``d_c`` is the linear
spring ``F = k (d_c - r)`` with ``k = factor * S0`` of the pair's law:
``k_n = k``, ``g = -k (d_c - r) / r < 0``. A rigid body of radius ``R``
(:mod:`pmpar.loads.rigid`) pushes particle ``i`` at distance ``rho`` from
its centre (axis) with ``K delta^2 n``, ``delta = R - rho``: a diagonal block
``2 K delta n n^T - (K delta^2 / rho) (P - n n^T)`` (``P`` the projection
onto the plane normal to a cylinder's axis, ``I`` otherwise). A moving
indenter is treated as held: its own degree of freedom (mass ``M``, much
heavier than a particle) is not part of the estimate.

Held particles
--------------
Particles on a boundary (``bc >= 0``) have their velocity prescribed: they
do not take part in the dynamics, so their rows and columns are dropped. By
Cauchy interlacing this can only lower the largest eigenvalue; the estimate
is the one of the free particles.

The estimate
------------
:func:`estimate` runs Lanczos on ``A = M^-1/2 K M^-1/2`` restricted to the
free rows (matrix-free: one :meth:`Tangent.apply` per step, 0.5-1 force
evaluation's worth of work, over a compact list of the intact bonds and the
active contacts; the per-step vector work, two fused passes and three
exact dot products with their reductions, takes about half as long again
on the cracked 3D retrofit wall) from a counter-based random start vector (the
same on any number of ranks, :func:`pmpar.kernels.uniform`). Its largest
Ritz value ``theta`` is never above ``lambda_max``; the returned value is

.. math::  \lambda = \min\left(\theta + \|r\|,\ \lambda_{loc}\right), \qquad
           \|r\| = \beta_{k+1} |e_k^T z|,

``||r||`` the residual norm of the top Ritz pair (Parlett, *The Symmetric
Eigenvalue Problem*, Sec. 13.2: an eigenvalue lies within ``||r||`` of
``theta``), and ``lambda_loc`` the rigorous per-particle bound

.. math::  \lambda_{max} \le \lambda_{loc} = \max_i \frac{1}{m_i}\,
    \lambda_{max}\Big(\sum_{b \ni i} 2 A_b^+ + R_i^+\Big), \quad
    A_b^+ = k_n^+ n n^T + g^+ (I - n n^T),

(``x^+ = max(x, 0)``; from ``(a - b)^T A (a - b) <= 2 a^T A a + 2 b^T A b``
for positive semi-definite ``A``; ``R_i^+`` the rigid-contact block without
its negative geometric part), which for a bulk lattice of one material is
the lattice bound of :func:`pmpar.sim.stability` at the current stiffness.
``lambda_loc`` caps the estimate where Lanczos has not converged.

``theta + ||r||`` bounds *some* eigenvalue, not necessarily the largest: a
start vector with little weight on the top mode (a mode localised at an
interface or a contact, above a band of others) lets ``theta`` settle near
the next eigenvalue with a small residual for a while, and then jump when
the top mode emerges. Measured on the small bodies of
tests/test_stability.py, 12 start vectors each: stopping as soon as
``||r|| <= 0.005 theta`` gave 6 estimates of 96 below the dense
eigenvalue (by up to 0.9 %); continuing for as many steps again after that
(``extra = 1``, the default) gave none of 192 (24 start vectors each) below,
at most 0.42 % above, at about twice the cost. On the retrofit walls (2e4
and 7.6e4 particles, at rest and compressed by 2-10 %) the default estimate
is 0.09-0.30 % above the Ritz value of a 460-500 step run (a lower bound).
So the value is an upper bound *in practice*, tested, not proven; the proven
bound is ``lambda_loc`` (9-39 % higher on those walls).

Determinism: ``K u`` of a row is summed in a fixed order (bonds, and the
contacts of broken bonds, in the simulation's slot order; then the contact
lists' pairs in partner global-id order), and global
dot products are exact integer sums of fixed-point products
(:func:`_fixed_point_dot`), so every Lanczos coefficient, and the result,
is bitwise the same on any number of ranks.

The compiled kernels below take plain arrays (no MPI); the functions after
them do the exchanges and reductions.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from numba import njit

from .errors import RunError
from .kernels.contact import merged_contact_lists
from .kernels.laws import _G, _H, _KIND, _P, _Q, _R0, _RP, _RT, _S0, _force, _pow_neg
from .kernels.rng import uniform
from .kernels.separation import _half, _sep, _sep_into, _wrap
from .kernels.state import INTACT, WRAP, _broken

#: counter-based random stream of the Lanczos start vector (pmpar.kernels.uniform)
PURPOSE_START = 16


# --------------------------------------------------------------------------
# compiled kernels
# --------------------------------------------------------------------------
@njit(cache=True, inline="always", error_model="numpy")
def _stiffness(law, r, laws):
    """``k_n = -dF/dr`` [N/m] at length ``r``: ``S0`` (Eq. 15) or Eq. 1's derivative."""
    if laws[law, _KIND] == 0.0:
        return laws[law, _S0]
    if laws[law, _KIND] == 2.0:  # softening: negative slope past the peak
        rp = laws[law, _RP]
        if r <= rp:
            return laws[law, _S0]
        return -laws[law, _S0] * (rp - laws[law, _R0]) / (laws[law, _RT] - rp)
    p = laws[law, _P]
    q = laws[law, _Q]
    return -p * laws[law, _G] * _pow_neg(r, p + 1.0) + q * laws[law, _H] * _pow_neg(r, q + 1.0)


@njit(cache=True, error_model="numpy")
def bond_list(x, mat, n_owned, nbr, state, order, pair_law, laws, per, distance=0.0, factor=0.0):
    """The intact bonds of the owned rows with their blocks' coefficients, as CSR.

    Row ``i``'s bonds (INTACT and WRAP, in the slot order ``order``) are
    entries ``start[i]..start[i+1]-1``: the partner row ``part[e]`` (``-1 - j``
    for a WRAP bond to row ``j``: the nearest image ``d_c - per_c rint(d_c /
    per_c)``) and ``coef[e] = (g, (k_n - g) / r^2)``, ``g = -F/r`` [N/m],
    [N/m^3]. The products then walk only the intact bonds (on the cracked 3D
    wall most slots are broken; walking them cost a branch each), 20 B per
    bond and end while the estimate lives. Broken bonds whose pair is closer
    than ``distance`` [m] are entries too, with the contact's ``k_n = k``,
    ``g = -k (d_c - r) / r`` (``k = factor * S0``): the contact the bond
    kernels sum in their slots (the plain separation; a pair across a period
    is the contact lists').

    Parameters
    ----------
    x : (n, d) float64
        Positions of owned and ghost rows [m] (ghosts current).
    mat : (n,) int32
        Material index.
    n_owned : int
        Rows to list.
    nbr, state : (n_owned, z)
        Partner rows and bond states.
    order : (z,) int64
        The slots in the order a row sums its bonds.
    pair_law, laws
        Pair-law and law tables (:func:`pmpar.materials.build`).
    per : (d,) float64
        Period along each axis [m], 0 where not periodic.

    Returns
    -------
    start : (n_owned + 1,) int64
    part : (m,) int32
    coef : (m, 2) float64
    """
    d = x.shape[1]
    z = state.shape[1]
    dist2 = distance * distance
    m = 0
    for i in range(n_owned):
        for s in range(z):
            m += _slot_pair(x, i, nbr[i, s], state[i, s], dist2) != -1.0  # (NaN counts)
    start = np.empty(n_owned + 1, dtype=np.int64)
    part = np.empty(m, dtype=np.int32)
    coef = np.empty((m, 2))
    e = 0
    for i in range(n_owned):
        start[i] = e
        for t in range(z):
            s = order[t]
            st = state[i, s]
            j = nbr[i, s]
            r2 = _slot_pair(x, i, j, st, dist2)
            if r2 == -1.0:  # (a NaN is listed, as the count above has it)
                continue
            if st == WRAP:
                r2 = 0.0
                for c in range(d):
                    a = _sep(x, i, j, c, per)
                    r2 += a * a
            r = math.sqrt(r2)
            law = pair_law[mat[i], mat[j]]
            if _broken(st):  # the pair's contact
                k = factor * laws[law, _S0]
                kn, g = k, -k * (distance - r) / r
            else:
                kn, g = _stiffness(law, r, laws), -_force(law, r, laws) / r
            coef[e, 0] = g
            coef[e, 1] = (kn - g) / r2
            part[e] = j if st != WRAP else -1 - j
            e += 1
    start[n_owned] = e
    return start, part, coef


@njit(cache=True, inline="always")
def _slot_pair(x, i, j, st, dist2):
    """``r^2`` of a slot's pair if it is a bond (INTACT; WRAP: 0.0, its separation is the
    nearest image) or a broken bond in contact (plain separation closer than
    ``sqrt(dist2)``, not zero); -1.0 if neither."""
    if st == INTACT or (_broken(st) and j >= 0):
        r2 = 0.0
        for c in range(x.shape[1]):
            a = x[i, c] - x[j, c]
            r2 += a * a
        return r2 if st == INTACT or (r2 < dist2 and r2 > 0.0) else -1.0
    return 0.0 if st == WRAP else -1.0


@njit(cache=True, error_model="numpy")
def bond_tangent(x, n_owned, start, part, coef, per, u, out):
    """``out[i] = sum_b K_b (u_i - u_j)`` over the intact bonds of owned rows ``i``.

    ``K_b (u_i - u_j) = g du + ((k_n - g) / r^2) (d . du) d`` with ``du = u_i - u_j``,
    ``d = x_i - x_j`` (nearest image for WRAP) and the list of :func:`bond_list`,
    summed in its order.

    Parameters
    ----------
    u : (n, d) float64
        Displacement-like vector on owned and ghost rows [m].
    out : (n_owned, d) float64
        Overwritten with the bond part of ``K u`` [N].
    """
    three = x.shape[1] == 3
    L0 = per[0]
    L1 = per[1]
    L2 = per[2] if three else 0.0
    H0, H1, H2 = _half(L0), _half(L1), _half(L2)
    for i in range(n_owned):
        # in registers: the row's sum, its position and u
        o0 = 0.0
        o1 = 0.0
        o2 = 0.0
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2] if three else 0.0
        ui0 = u[i, 0]
        ui1 = u[i, 1]
        ui2 = u[i, 2] if three else 0.0
        for e in range(start[i], start[i + 1]):
            j = part[e]
            wrap = j < 0
            if wrap:
                j = -1 - j
            d0 = xi0 - x[j, 0]
            d1 = xi1 - x[j, 1]
            d2 = xi2 - x[j, 2] if three else 0.0
            if wrap:  # the nearest image (_sep)
                d0 = _wrap(d0, L0, H0)
                d1 = _wrap(d1, L1, H1)
                d2 = _wrap(d2, L2, H2) if three else 0.0
            du0 = ui0 - u[j, 0]
            du1 = ui1 - u[j, 1]
            du2 = ui2 - u[j, 2] if three else 0.0
            nd = 0.0 + d0 * du0 + d1 * du1
            if three:
                nd += d2 * du2
            g = coef[e, 0]
            kg = coef[e, 1] * nd
            o0 += g * du0 + kg * d0
            o1 += g * du1 + kg * d1
            if three:
                o2 += g * du2 + kg * d2
        out[i, 0] = o0
        out[i, 1] = o1
        if three:
            out[i, 2] = o2


@njit(cache=True)
def active_contacts(x, gid, rows, start, cand, ex_row, ex_j, distance, per):
    """Pairs (owned row, partner row) of the contact lists closer than ``distance`` now.

    The lists as :func:`pmpar.kernels.contact_forces` merges them (rows
    increasing, partners in global-id order within a row).
    """
    d = x.shape[1]
    three = d == 3
    L0 = per[0]
    L1 = per[1]
    L2 = per[2] if three else 0.0
    H0, H1, H2 = _half(L0), _half(L1), _half(L2)
    dist2 = distance * distance
    visit, vstart, partner = merged_contact_lists(gid, rows, start, cand, ex_row, ex_j)
    pi = np.empty(partner.shape[0], dtype=np.int64)
    pj = np.empty(partner.shape[0], dtype=np.int64)
    m = 0
    for t in range(visit.shape[0]):
        i = visit[t]
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2] if three else 0.0
        for p in range(vstart[t], vstart[t + 1]):
            j = partner[p]
            # |x_i - x_j|^2 summed in axis order, the nearest image as _sep (in
            # registers: a call of _sep per axis is 3x slower)
            d0 = _wrap(xi0 - x[j, 0], L0, H0)
            d1 = _wrap(xi1 - x[j, 1], L1, H1)
            d2 = _wrap(xi2 - x[j, 2], L2, H2) if three else 0.0
            r2 = 0.0 + d0 * d0 + d1 * d1
            if three:
                r2 += d2 * d2
            if r2 >= dist2 or r2 == 0.0:
                continue
            pi[m] = i
            pj[m] = j
            m += 1
    return pi[:m].copy(), pj[:m].copy()


@njit(cache=True, inline="always", error_model="numpy")
def _contact_kn_g(mat, i, j, pair_law, laws, distance, factor, r):
    """A contact spring's ``k_n = k = factor * S0`` and ``g = -k (d_c - r) / r`` [N/m]."""
    k = factor * laws[pair_law[mat[i], mat[j]], _S0]
    return k, -k * (distance - r) / r


@njit(cache=True, error_model="numpy")
def contact_coefficients(x, mat, pi, pj, pair_law, laws, distance, factor, per):
    """Per active contact pair ``(pi, pj)``: ``d = x_i - x_j`` (nearest image), ``g`` and
    ``(k - g) / r^2`` of ``K_c = k n n^T + g (I - n n^T)``, ``k = factor * S0``,
    ``g = -k (d_c - r) / r`` (positions fixed while an estimate lives: computed once)."""
    d = x.shape[1]
    m = pi.shape[0]
    sep = np.empty((m, d))
    coef = np.empty((m, 2))
    dd = np.empty(3)
    for e in range(m):
        i = pi[e]
        j = pj[e]
        r2 = _sep_into(x, i, j, per, dd)
        k, g = _contact_kn_g(mat, i, j, pair_law, laws, distance, factor, math.sqrt(r2))
        for c in range(d):
            sep[e, c] = dd[c]
        coef[e, 0] = g
        coef[e, 1] = (k - g) / r2
    return sep, coef


@njit(cache=True, error_model="numpy")
def contact_tangent(pi, pj, sep, coef, u, out):
    """Add ``K_c (u_i - u_j)`` of the active contact pairs ``(pi, pj)`` to ``out[pi]``.

    ``pi`` increasing (:func:`active_contacts`). ``K_c du = g du + ((k - g) / r^2)
    (d . du) d`` with the separations and coefficients of :func:`contact_coefficients`.
    """
    three = u.shape[1] == 3
    m = pi.shape[0]
    e = 0
    while e < m:
        # the pairs of row i are consecutive (pi increasing): its sum in registers, the
        # same additions in the same order as into out[i] pair by pair
        i = pi[e]
        o0 = out[i, 0]
        o1 = out[i, 1]
        o2 = out[i, 2] if three else 0.0
        ui0 = u[i, 0]
        ui1 = u[i, 1]
        ui2 = u[i, 2] if three else 0.0
        while e < m and pi[e] == i:
            j = pj[e]
            g = coef[e, 0]
            kg = coef[e, 1]
            du0 = ui0 - u[j, 0]
            du1 = ui1 - u[j, 1]
            du2 = ui2 - u[j, 2] if three else 0.0
            nd = 0.0 + sep[e, 0] * du0 + sep[e, 1] * du1
            if three:
                nd += sep[e, 2] * du2
            o0 += g * du0 + kg * nd * sep[e, 0]
            o1 += g * du1 + kg * nd * sep[e, 1]
            if three:
                o2 += g * du2 + kg * nd * sep[e, 2]
            e += 1
        out[i, 0] = o0
        out[i, 1] = o1
        if three:
            out[i, 2] = o2


@njit(cache=True, error_model="numpy", inline="always")
def _sym_spread(a00, a01, a02, a11, a12, a22):
    """Mean ``qq``, squared spread ``p2`` (six times the variance of the eigenvalues),
    norm ``scale`` and the shifted diagonal of a symmetric 3x3 block (Smith 1961)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    qq = (a00 + a11 + a22) / 3.0
    scale = abs(a00) + abs(a11) + abs(a22) + 2.0 * (abs(a01) + abs(a02) + abs(a12))
    b00, b11, b22 = a00 - qq, a11 - qq, a22 - qq
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    return qq, p2, scale, b00, b11, b22


@njit(cache=True, error_model="numpy", inline="always")
def _sym_top(three, a00, a01, a02, a11, a12, a22):
    """Largest eigenvalue of a symmetric 2x2 (``a00, a01, a11``) or 3x3 block, closed form.

    The 3x3 by the trigonometric formula (Smith 1961), raised by ``1e-12`` of
    the block's norm for its rounding. (On an isotropic block it is about 2e-9
    high: the angle of a block with three equal eigenvalues is rounding.)
    """
    if not three:
        h = 0.5 * (a00 + a11)
        lam = h + math.sqrt(0.25 * (a00 - a11) * (a00 - a11) + a01 * a01)
        scale = abs(a00) + abs(a11) + 2.0 * abs(a01)
        return lam + 1e-12 * scale
    qq, p2, scale, b00, b11, b22 = _sym_spread(a00, a01, a02, a11, a12, a22)
    if p2 <= 0.0:
        lam = qq
    else:
        pp = math.sqrt(p2 / 6.0)
        det = (
            b00 * (b11 * b22 - a12 * a12)
            - a01 * (a01 * b22 - a12 * a02)
            + a02 * (a01 * a12 - b11 * a02)
        )
        rr = det / (2.0 * pp * pp * pp)
        rr = min(max(rr, -1.0), 1.0)
        lam = qq + 2.0 * pp * math.cos(math.acos(rr) / 3.0)
    return lam + 1e-12 * scale


@njit(cache=True, error_model="numpy", inline="always")
def _sym_top_above(three, a00, a01, a02, a11, a12, a22):
    """Never below what :func:`_sym_top` returns, in floating point too; no acos, no cos.

    3x3: ``qq + 2 pp``, :func:`_sym_top`'s value with the cosine taken as 1
    (the same ``qq`` and ``pp``; ``(2 pp) c <= 2 pp`` for ``c <= 1``, and a
    sum is monotone in its terms, so the bound holds after rounding). On
    a block near isotropic, as in the bulk of a lattice, it is close to the
    top eigenvalue. Not finite where the block holds a NaN or an infinity
    (then :func:`local_bound_rows` computes the closed form and counts it).
    """
    if not three:
        return _sym_top(three, a00, a01, a02, a11, a12, a22)
    qq, p2, scale, _, _, _ = _sym_spread(a00, a01, a02, a11, a12, a22)
    lam = qq if p2 <= 0.0 else qq + 2.0 * math.sqrt(p2 / 6.0)
    return lam + 1e-12 * scale


@njit(cache=True, error_model="numpy")
def local_bound_rows(
    x, gid, mat, n_owned, nbr, state, pair_law, laws, per, rows, start, cand, ex_row, ex_j,
    distance, factor, rig_rows, rig_plus, mass_of_mat, free,
):  # fmt: skip
    """``max_i lambda_max(sum 2 A_b^+ + R_i^+) / m_i`` over the owned rows with ``free[i]``.

    The per-particle bound of the module docstring in one pass: each row's
    block (its upper triangle, in registers) summed over its intact bonds
    (INTACT and WRAP, the nearest image across a period) and broken bonds in
    contact (slot by slot, as :func:`bond_list` and the bond kernels take
    them), its other active
    contacts (the lists the contact kernel walks, merged with the pairs added
    since the build, as :func:`pmpar.kernels.contact_forces` walks them; pairs
    closer than ``distance``, 0 without contact) and its rigid contacts (``rig_plus[t]`` for row
    ``rig_rows[t]``, increasing), then its top eigenvalue (:func:`_sym_top`)
    over its mass. Contacts: ``k_n = k = factor * S0``, ``g = -k (d_c - r) / r``.

    Returns the maximum [1/s^2] and the number of free rows whose value is not finite.
    """
    d = x.shape[1]
    three = d == 3
    z = state.shape[1]
    L0 = per[0]
    L1 = per[1]
    L2 = per[2] if three else 0.0
    H0, H1, H2 = _half(L0), _half(L1), _half(L2)
    dist2 = distance * distance
    n_rows = rows.shape[0]
    n_ex = ex_row.shape[0]
    a = 0  # next entry of rows (contact lists)
    q = 0  # next entry of ex_row
    g_r = 0  # next entry of rig_rows
    best = 0.0
    bad = 0
    for i in range(n_owned):
        # the contact lists of row i (rows and ex_row are increasing, and owned)
        p, p_end = 0, 0
        if a < n_rows and rows[a] == i:
            p, p_end = start[a], start[a + 1]
            a += 1
        if not free[i]:
            while q < n_ex and ex_row[q] == i:
                q += 1
            while g_r < rig_rows.shape[0] and rig_rows[g_r] == i:
                g_r += 1
            continue
        mi = mat[i]
        e00 = e01 = e02 = e11 = e12 = e22 = 0.0
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2] if three else 0.0
        # bonds, then contacts: one pair per pass of this loop
        t = 0
        while True:
            if t < z:  # bond slot t (or a broken bond's contact: the bond kernels')
                s = t
                t += 1
                st = state[i, s]
                j = nbr[i, s]
                brk = _broken(st) and j >= 0 and dist2 > 0.0
                if st != INTACT and st != WRAP and not brk:
                    continue
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                d2 = xi2 - x[j, 2] if three else 0.0
                if st == WRAP:
                    d0 = _wrap(d0, L0, H0)
                    d1 = _wrap(d1, L1, H1)
                    d2 = _wrap(d2, L2, H2) if three else 0.0
                r2 = 0.0 + d0 * d0 + d1 * d1
                if three:
                    r2 += d2 * d2
                if brk and (r2 >= dist2 or r2 == 0.0):
                    continue
                r = math.sqrt(r2)
                law = pair_law[mi, mat[j]]
                if brk:
                    kn = factor * laws[law, _S0]
                    g = -kn * (distance - r) / r
                else:
                    kn = _stiffness(law, r, laws)
                    g = -_force(law, r, laws) / r
            else:  # the next contact partner in global-id order
                take_ex = q < n_ex and ex_row[q] == i
                if not take_ex and p >= p_end:
                    break
                if take_ex and p < p_end:
                    take_ex = gid[ex_j[q]] < gid[cand[p]]
                if take_ex:
                    j = ex_j[q]
                    q += 1
                else:
                    j = cand[p]
                    p += 1
                d0 = _wrap(xi0 - x[j, 0], L0, H0)
                d1 = _wrap(xi1 - x[j, 1], L1, H1)
                d2 = _wrap(xi2 - x[j, 2], L2, H2) if three else 0.0
                r2 = 0.0 + d0 * d0 + d1 * d1
                if three:
                    r2 += d2 * d2
                if r2 >= dist2 or r2 == 0.0:
                    continue
                r = math.sqrt(r2)
                kn = factor * laws[pair_law[mi, mat[j]], _S0]
                g = -kn * (distance - r) / r
            # 2 A_b^+ = 2 (kn^+ n n^T + g^+ (I - n n^T))
            gp = 2.0 * max(g, 0.0)
            c = (2.0 * max(kn, 0.0) - gp) / r2
            e00 += gp + c * d0 * d0
            e01 += c * d0 * d1
            e11 += gp + c * d1 * d1
            if three:
                e02 += c * d0 * d2
                e12 += c * d1 * d2
                e22 += gp + c * d2 * d2
        while g_r < rig_rows.shape[0] and rig_rows[g_r] == i:
            e00 += rig_plus[g_r, 0, 0]
            e01 += rig_plus[g_r, 0, 1]
            e11 += rig_plus[g_r, 1, 1]
            if three:
                e02 += rig_plus[g_r, 0, 2]
                e12 += rig_plus[g_r, 1, 2]
                e22 += rig_plus[g_r, 2, 2]
            g_r += 1
        mass = mass_of_mat[mi]
        # a row whose bound cannot pass the largest value so far needs no eigenvalue
        # (the maximum and the count of non-finite values are unchanged: a non-finite
        # block has a non-finite bound, and a comparison with NaN is false)
        if _sym_top_above(three, e00, e01, e02, e11, e12, e22) / mass <= best:
            continue
        lam = _sym_top(three, e00, e01, e02, e11, e12, e22) / mass
        if not math.isfinite(lam):
            bad += 1
        elif lam > best:
            best = lam
    return best, bad


@njit(cache=True)
def _max_abs_product(a, b):
    """``max |a_m b_m|`` over the flattened arrays."""
    top = 0.0
    for m in range(a.shape[0]):
        top = max(top, abs(a[m] * b[m]))
    return top


@njit(cache=True, inline="always")
def _fixed_point_term(t, hi, lo):
    """One term of :func:`_fixed_point_dot`: ``hi + floor(t)``, ``lo + floor(frac(t) 2^32)``."""
    h = np.floor(t)  # (a float: 1.5x faster than math.floor's integer, the same sums)
    return hi + np.int64(h), lo + np.int64(np.floor((t - h) * 4294967296.0))


@njit(cache=True)
def _fixed_point_dot(a, b, e, out, k):
    """Add the fixed-point sum of the products ``a_m b_m`` scaled by ``2^e`` to ``out[2k:2k+2]``.

    Every term ``t = ldexp(a_m b_m, e)`` is split as ``h + l 2^-32 + rest``
    with ``h = floor(t)``, ``l = floor((t - h) 2^32)`` and the rest dropped: a
    rank-independent rounding of each term, then exact integer sums
    (associative), so the total does not depend on how the terms are split
    over ranks. The caller chooses ``e`` so that ``|sum h| < 2^62``.
    """
    hi = 0
    lo = 0
    if -1000 < e < 1000:  # the product with 2^e is exact (a power of two in range)
        scale = math.ldexp(1.0, e)
        for m in range(a.shape[0]):
            hi, lo = _fixed_point_term(a[m] * b[m] * scale, hi, lo)
    else:
        for m in range(a.shape[0]):
            hi, lo = _fixed_point_term(math.ldexp(a[m] * b[m], e), hi, lo)
    out[2 * k] += hi
    out[2 * k + 1] += lo


@njit(cache=True)
def _lanczos_scale(w, s, v):
    """``w *= s`` (row scale) in place; returns ``max |w_m v_m|`` (Lanczos: ``w = S K S v``)."""
    top = 0.0
    for i in range(w.shape[0]):
        for c in range(w.shape[1]):
            a = w[i, c] * s[i, 0]
            w[i, c] = a
            top = max(top, abs(a * v[i, c]))
    return top


@njit(cache=True)
def _lanczos_subtract(w, a, v, b, v_old, square):
    """``w = (w - a v) - b v_old`` in place (Gram-Schmidt against the last two vectors).

    Returns ``max |w_m v_m|`` and ``max |w_m v_old_m|``, or (``square``) ``max w_m^2``
    and 0: the scales of the dot products that follow (:func:`_dots`).
    """
    t1 = 0.0
    t2 = 0.0
    for i in range(w.shape[0]):
        for c in range(w.shape[1]):
            x = (w[i, c] - a * v[i, c]) - b * v_old[i, c]
            w[i, c] = x
            if square:
                t1 = max(t1, abs(x * x))
            else:
                t1 = max(t1, abs(x * v[i, c]))
                t2 = max(t2, abs(x * v_old[i, c]))
    return t1, t2


@njit(cache=True, error_model="numpy")
def tridiagonal_top(alpha, beta):
    """Largest eigenvalue of a symmetric tridiagonal matrix, last component of its eigenvector.

    Implicit QL with Wilkinson shifts (``tqli``, Numerical Recipes 11.4)
    carrying only the last row of the eigenvector matrix (the Golub-Welsch
    device): ``O(k^2)``, plain arithmetic, no LAPACK.

    Parameters
    ----------
    alpha : (k,) float64
        Diagonal.
    beta : (k-1,) float64
        Off-diagonal.

    Returns
    -------
    theta : float
        Largest eigenvalue.
    z_last : float
        ``|e_k^T z|`` of its unit eigenvector ``z``.
    """
    n = alpha.shape[0]
    d = alpha.copy()
    e = np.zeros(n)
    e[: n - 1] = beta
    z = np.zeros(n)
    z[n - 1] = 1.0
    eps = 2.220446049250313e-16
    for m0 in range(n):
        it = 0
        while True:
            m = m0
            while m < n - 1:
                dd = abs(d[m]) + abs(d[m + 1])
                if abs(e[m]) <= eps * dd:
                    break
                m += 1
            if m == m0 or it >= 60:
                break
            it += 1
            g = (d[m0 + 1] - d[m0]) / (2.0 * e[m0])
            r = math.hypot(g, 1.0)
            g = d[m] - d[m0] + e[m0] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            p = 0.0
            i = m - 1
            early = False
            while i >= m0:
                f = s * e[i]
                b = c * e[i]
                r = math.hypot(f, g)
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= p
                    e[m] = 0.0
                    early = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
                f = z[i + 1]
                z[i + 1] = s * z[i] + c * f
                z[i] = c * z[i] - s * f
                i -= 1
            if early:
                continue
            d[m0] -= p
            e[m0] = g
            e[m] = 0.0
    top = 0
    for i in range(1, n):
        if d[i] > d[top]:
            top = i
    return d[top], abs(z[top])


# --------------------------------------------------------------------------
# the operator and Lanczos (collective)
# --------------------------------------------------------------------------
def _dots(comm, pairs, n_terms: int) -> np.ndarray:
    """Global dot products of ``(a, b)`` pairs of owned-row arrays, bitwise on any rank count.

    ``n_terms``: the global number of terms of one product (sets the
    fixed-point exponent so that no integer sum can overflow). Two
    all-reduces for all the pairs.
    """
    flat = [(a.reshape(-1), b.reshape(-1)) for a, b in pairs]
    return _scaled_dots(comm, flat, [_max_abs_product(a, b) for a, b in flat], n_terms)


def _scaled_dots(comm, flat, tops, n_terms: int) -> np.ndarray:
    """:func:`_dots` of flattened pairs whose local ``max |a_m b_m|`` are ``tops``."""
    top = np.array(tops, dtype=np.float64)
    comm.Allreduce(MPI.IN_PLACE, top, op=MPI.MAX)
    sums = np.zeros(2 * len(flat), dtype=np.int64)
    exps = []
    headroom = max(1, math.ceil(math.log2(n_terms + 1))) + 2
    for k, (a, b) in enumerate(flat):
        if top[k] == 0.0 or not math.isfinite(top[k]):
            exps.append(None)
            continue
        e = 62 - headroom - math.frexp(top[k])[1]
        exps.append(e)
        _fixed_point_dot(a, b, e, sums, k)
    comm.Allreduce(MPI.IN_PLACE, sums, op=MPI.SUM)
    out = np.empty(len(flat))
    for k, e in enumerate(exps):
        if e is None:
            out[k] = top[k] if not math.isfinite(top[k]) else 0.0
        else:
            hi, lo = float(sums[2 * k]), float(sums[2 * k + 1])
            out[k] = math.ldexp(hi, -e) + math.ldexp(lo, -e - 32)
    return out


class Tangent:
    """The tangent stiffness of ``sim``'s body at its current positions (collective).

    Takes a copy of the positions with current ghosts (``sim.store.x`` is not
    touched; a pending rebuild is done first: the partner rows and contact
    lists must be current), the rigid-contact blocks and (with ``products``)
    the bonds' coefficients and the active contact pairs with theirs;
    :meth:`apply` then computes ``K u`` any number of times.

    Parameters
    ----------
    sim : pmpar.sim.Simulation
    products : bool
        False for :meth:`local_bound` alone: the bonds' coefficients and the
        active contact pairs that :meth:`apply` needs are not computed.
    """

    def __init__(self, sim, products: bool = True):
        if sim._need_rebuild:
            sim.update_lists()
        self.sim = sim
        st = sim.store
        self.n = n = st.n_owned
        self.d = d = st.x.shape[1]
        self.x = st.x.copy()
        sim.halo.update(self.x)
        self._u = np.zeros_like(self.x)
        #: the owned rows of the vector :meth:`apply_owned` multiplies (a view)
        self.u_owned = self._u[:n]
        self.per = np.ascontiguousarray(sim.period, dtype=np.float64)
        self.order = np.ascontiguousarray(sim.sum_order, dtype=np.int64)
        #: the intact bonds with g and (k_n - g)/r^2 (:func:`bond_list`; 20 B per bond
        #: and end while the estimate lives)
        self.bonds = None  # (products=False: the local bound only, which does not need them)
        self.factor = float(sim.contact.stiffness)
        if products:  # (with the broken bonds' contacts, which the bond kernels sum)
            self.bonds = bond_list(
                self.x, st.mat, n, st.nbr, st.state, self.order, sim.pair_law, sim.law_table,
                self.per, sim.contact_distance if sim.contact.enabled else 0.0, self.factor,
            )  # fmt: skip
        if sim.contact.enabled and products:  # (the local bound walks the lists itself)
            self.pi, self.pj = active_contacts(
                self.x, st.gid, sim.cf_rows, sim.cf_start, sim.cf_cand, sim.cf_ex_row,
                sim.cf_ex_j, sim.contact_distance, self.per,
            )  # fmt: skip
        else:
            self.pi = self.pj = np.zeros(0, dtype=np.int64)
        self.c_sep = self.c_coef = None
        if len(self.pi):  # (m (d + 2) doubles while the estimate lives)
            self.c_sep, self.c_coef = contact_coefficients(
                self.x, st.mat, self.pi, self.pj, sim.pair_law, sim.law_table,
                sim.contact_distance, self.factor, self.per,
            )  # fmt: skip
        # rigid bodies: one diagonal block per particle in contact
        from .loads.rigid import Rigid

        rows, blocks, plus = [], [], []
        for ld in sim.loads:
            if not isinstance(ld, Rigid):
                continue
            dv = self.x[:n] - ld.X
            if sim.lattice.periodic:
                dv = sim.lattice.min_image(dv)
            dv[:, ~ld.mask] = 0.0
            r2 = np.einsum("ij,ij->i", dv, dv)
            hit = np.nonzero((r2 < ld.R * ld.R) & (r2 > 0.0))[0]
            rho = np.sqrt(r2[hit])
            nv = dv[hit] / rho[:, None]
            delta = ld.R - rho
            nn = np.einsum("ia,ib->iab", nv, nv)
            proj = np.diag(ld.mask.astype(np.float64))[None] - nn
            kn = 2.0 * ld.K * delta
            geo = ld.K * delta * delta / rho
            rows.append(hit)
            blocks.append(kn[:, None, None] * nn - geo[:, None, None] * proj)
            plus.append(kn[:, None, None] * nn)
        self.r_rows = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        self.r_blocks = np.concatenate(blocks) if blocks else np.zeros((0, d, d))
        self.r_plus = np.concatenate(plus) if plus else np.zeros((0, d, d))
        self.products = 0

    def apply(self, u: np.ndarray, out: np.ndarray) -> None:
        """``out = K u`` on the owned rows [N] for ``u`` on the owned rows [m].

        Ghost values of ``u`` are exchanged on an internal copy (collective).
        """
        self.u_owned[:] = u
        self.apply_owned(out)

    def apply_owned(self, out: np.ndarray) -> None:
        """``out = K u`` [N] for the ``u`` written into :attr:`u_owned` [m] (collective)."""
        if self.bonds is None:
            raise RuntimeError("Tangent(sim, products=False) has no products: local_bound only")
        sim, n = self.sim, self.n
        w = self._u
        sim.halo.update(w)
        bond_tangent(self.x, n, *self.bonds, self.per, w, out)
        if len(self.pi):
            contact_tangent(self.pi, self.pj, self.c_sep, self.c_coef, w, out)
        if len(self.r_rows):
            np.add.at(out, self.r_rows, np.einsum("iab,ib->ia", self.r_blocks, w[self.r_rows]))
        self.products += 1

    def local_bound(self, free: np.ndarray) -> float:
        """``lambda_loc`` of the module docstring over the rows with ``free`` [1/s^2] (global)."""
        sim, st, n = self.sim, self.sim.store, self.n
        rig_rows, rig_plus = self.r_rows, self.r_plus
        if len(rig_rows):  # one block per row, rows increasing (bodies may share a row)
            rig_rows, inv = np.unique(rig_rows, return_inverse=True)
            rig_plus = np.zeros((len(rig_rows), self.d, self.d))
            np.add.at(rig_plus, inv, self.r_plus)
        distance = 0.0
        if sim.contact.enabled:  # (the broken bonds' pairs: in their slots)
            lists = (sim.cf_rows, sim.cf_start, sim.cf_cand, sim.cf_ex_row, sim.cf_ex_j)
            distance = sim.contact_distance
        else:  # (typed as the lists: one compiled kernel)
            none, none32 = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int32)
            lists = (none32, np.zeros(1, dtype=np.int64), none32, none, none)
        lam, bad = local_bound_rows(
            self.x, st.gid, st.mat, n, st.nbr, st.state, sim.pair_law, sim.law_table, self.per,
            *lists, distance, self.factor, rig_rows, rig_plus, sim.mass_of_mat, free,
        )  # fmt: skip
        if sim.comm.allreduce(bad):
            return math.nan
        return sim.comm.allreduce(lam, op=MPI.MAX)


def tangent_apply(sim, u: np.ndarray, out: np.ndarray) -> None:
    """``out = K u``: the body's tangent stiffness at ``sim.store.x`` times ``u`` (collective).

    Parameters
    ----------
    sim : pmpar.sim.Simulation
    u : (n_owned, d) float64
        Values on the owned rows [m].
    out : (n_owned, d) float64
        Overwritten with ``K u`` [N]: bonds (INTACT and WRAP), active contacts
        and rigid-body contacts, with the blocks of the module docstring.

    For many products build one :class:`Tangent` and call its ``apply``.
    """
    Tangent(sim).apply(u, out)


@dataclass(frozen=True)
class Spectrum:
    """Result of :func:`estimate`.

    Attributes
    ----------
    lam : float
        The upper estimate ``min(ritz + residual, local)`` of ``lambda_max(M^-1 K)`` [1/s^2].
    ritz : float
        Largest Ritz value (a lower bound) [1/s^2].
    residual : float
        Residual norm of the top Ritz pair [1/s^2].
    local : float
        Rigorous per-particle bound ``lambda_loc`` [1/s^2].
    products : int
        Products ``K u`` done (each about one force evaluation).
    seconds : float
        Wall time of the estimate [s].
    converged : bool
        The residual fell below ``tol * ritz``.
    """

    lam: float
    ritz: float
    residual: float
    local: float
    products: int
    seconds: float
    converged: bool

    @property
    def dt_limit(self) -> float:
        """``2 / sqrt(lam)`` [s] (Eq. 19)."""
        return 2.0 / math.sqrt(self.lam) if self.lam > 0 else math.inf


def estimate(
    sim,
    max_steps: int = 100,
    tol: float = 5e-3,
    min_steps: int = 10,
    seed: int = 0,
    extra: float = 1.0,
    local: float | None = None,
) -> Spectrum:
    """Largest eigenvalue of ``M^-1 K`` of the free particles, from above (collective).

    Lanczos on ``M^-1/2 K M^-1/2`` (three-term recurrence with a second
    Gram-Schmidt pass against the last two vectors) from the start vector
    ``uniform(seed, PURPOSE_START, gid, c) - 1/2`` on free rows. Once the
    residual of the top Ritz pair first falls below ``tol`` times its value
    (after ``k >= min_steps`` products), it goes on to ``k (1 + extra)``
    products and stops at the first step from there on where the residual
    is again below (at most ``max_steps`` products; see the module docstring
    for why). Bitwise the same on any number of ranks.

    Parameters
    ----------
    sim : pmpar.sim.Simulation
    max_steps, min_steps : int
        Bounds on the number of products ``K u``.
    tol : float
        Relative residual at which to stop (the estimate is then at most
        ``1 + tol`` times the Ritz value, unless capped lower).
    seed : int
        Key of the start vector.
    extra : float
        Steps after the first convergence, as a share of the steps it took.
    local : float, optional
        :func:`local_bound` of the body as it is now, if the caller has it (the
        same value; not computed again) [1/s^2].

    Returns
    -------
    Spectrum
    """
    t0 = time.perf_counter()
    comm = sim.comm
    op = Tangent(sim)
    st = sim.store
    n, d = op.n, op.d
    free = st.bc[:n] < 0
    s = np.where(free, 1.0 / np.sqrt(sim.mass_of_mat[st.mat[:n]]), 0.0)[:, None]
    n_terms = comm.allreduce(n * d)
    if local is None:
        local = op.local_bound(free)
    if not math.isfinite(local):
        raise RunError(
            f"stability: the body's stiffness is not finite at step {sim.step_index} "
            "(non-finite positions, or two bonded particles at the same place)"
        )

    v = np.empty((n, d))
    for c in range(d):
        v[:, c] = uniform(seed, PURPOSE_START, st.gid[:n], c) - 0.5
    v *= free[:, None]
    nrm = math.sqrt(_dots(comm, [(v, v)], n_terms)[0])
    if nrm == 0.0:  # nothing free
        return Spectrum(0.0, 0.0, 0.0, local, 0, time.perf_counter() - t0, True)
    v /= nrm
    v_old = np.zeros_like(v)
    w = np.empty_like(v)
    # flat views for the dot products (the three buffers rotate, their views with them)
    flat_w, flat_v, flat_old = w.reshape(-1), v.reshape(-1), v_old.reshape(-1)
    alphas, betas = [], []
    beta = 0.0
    ritz = resid = 0.0
    converged = False
    stop_at = None
    for k in range(max_steps):
        np.multiply(s, v, out=op.u_owned)
        op.apply_owned(w)
        # w = S K S v (the elementwise work of each line below and its dot
        # products' scales in one pass: the same operations as NumPy's)
        top = _lanczos_scale(w, s, v)
        alpha = _scaled_dots(comm, [(flat_w, flat_v)], [top], n_terms)[0]
        t1, t2 = _lanczos_subtract(w, alpha, v, beta, v_old, False)
        h1, h2 = _scaled_dots(comm, [(flat_w, flat_v), (flat_w, flat_old)], [t1, t2], n_terms)
        t1, _ = _lanczos_subtract(w, h1, v, h2, v_old, True)
        alpha += h1
        beta_next = math.sqrt(max(_scaled_dots(comm, [(flat_w, flat_w)], [t1], n_terms)[0], 0.0))
        alphas.append(alpha)
        theta, z_last = tridiagonal_top(np.array(alphas), np.array(betas))
        # one decision for all ranks (compiled code need not be bitwise across nodes)
        ritz, resid = comm.bcast((float(theta), beta_next * float(z_last)), root=0)
        ok = k + 1 >= min_steps and resid <= tol * abs(ritz)
        if ok and stop_at is None:
            stop_at = k + 1 + math.ceil(extra * (k + 1))
        if ok and k + 1 >= stop_at:
            converged = True
            break
        if beta_next <= 1e-14 * abs(ritz):  # invariant subspace: exact
            converged = True
            break
        betas.append(beta_next)
        np.divide(w, beta_next, out=w)
        v_old, v, w = v, w, v_old  # (the old v_old's memory becomes the next w)
        flat_old, flat_v, flat_w = flat_v, flat_w, flat_old
        beta = beta_next
    lam = min(ritz + resid, local)
    return Spectrum(lam, ritz, resid, local, op.products, time.perf_counter() - t0, converged)


def local_bound(sim) -> float:
    """The rigorous per-particle bound ``lambda_loc`` of ``lambda_max(M^-1 K)`` [1/s^2].

    Collective. One pass over the bonds and contacts (about one force evaluation): a
    cheap check between full estimates. Never below the true value; on the
    retrofit walls 9 % above it at rest, 15-39 % above when compressed by 5-10 %.
    """
    op = Tangent(sim, products=False)
    return op.local_bound(sim.store.bc[: op.n] < 0)


def lambda_max(sim, **kw) -> float:
    """Upper estimate of the largest eigenvalue of ``M^-1 K`` [1/s^2] (see :func:`estimate`)."""
    return estimate(sim, **kw).lam


def dt_limit_from_body(sim, **kw) -> float:
    """Leapfrog's stability limit of the body as it is, ``2 / sqrt(lambda_max)`` [s] (Eq. 19).

    Collective; the same value on every rank and on any number of ranks.
    """
    return estimate(sim, **kw).dt_limit
