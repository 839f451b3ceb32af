"""Separations ``x_i - x_j`` of two rows, the nearest image along periodic axes.

``per[c]`` is the period along axis ``c`` [m], 0 where the axis is not
periodic. The nearest image ``d - L rint(d / L)`` is exactly the negative of
what the pair ``(j, i)`` gives, so both endpoints of a bond across a periodic
boundary, or of a contact pair, see the same length. The division is done
only where ``|d| > L / 2``: below, ``rint(d / L)`` is 0 (``|d / L| <= 1/2``
after rounding, and ``rint`` rounds a half to even), so ``d`` is the result
bitwise (up to the sign of a zero), and a divide per axis and pair was 40 % of a
periodic wall's contact forces. :func:`_sep` and :func:`_sep_into` serve the
bonds across a periodic boundary (:func:`pmpar.kernels.bonds.wrap_bond_forces`),
friction and the stability estimate's contact coefficients; the loops that
keep the separation in registers call :func:`_wrap` per axis with the
threshold :func:`_half` hoisted (:func:`pmpar.kernels.contact.contact_forces`,
:func:`pmpar.kernels.contact.contact_candidates`, and in :mod:`pmpar.stability`
``active_contacts``, ``bond_tangent`` and ``local_bound_rows``);
tests/test_contact.py holds :func:`_wrap` to the formula.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _sep(x, i, j, c, per):
    """Component ``c`` of ``x_i - x_j`` [m], the nearest image along a periodic axis.

    ``d - L rint(d / L)`` where ``L = per[c] > 0``: exactly the negative of
    what ``(j, i)`` gives (IEEE negation commutes with every rounding here).
    Computed where ``|d| > L / 2`` only (below, the formula returns ``d``).
    """
    L = per[c]
    return _wrap(x[i, c] - x[j, c], L, _half(L))


@njit(cache=True, inline="always")
def _half(L):
    """Half the period ``L`` [m], infinite where the axis is not periodic (``L = 0``):
    the threshold of :func:`_wrap`, computed once per kernel call."""
    return 0.5 * L if L > 0.0 else np.inf


@njit(cache=True, inline="always")
def _wrap(a, L, h):
    """The nearest image ``a - L rint(a / L)`` of a separation ``a`` along an axis of
    period ``L`` [m], bitwise; ``h = _half(L)`` (infinite: not periodic, ``a`` itself).

    The formula gives ``a`` itself wherever ``|a| <= L / 2`` (``rint`` of a
    quotient of at most 1/2 is zero; ``0.5 * L`` is exact for a period that is
    not subnormal), so the divide is
    done only beyond, where a pair reaches across the boundary. (Written as two
    branches with ``h`` hoisted: with ``abs(a) > 0.5 * L``, or with
    ``a > h or a < -h``, LLVM computes the divide on every pair, and a contact
    walk of a periodic wall is 1.4x slower.)
    """
    if L > 0.0:  # (loop-invariant: LLVM unswitches it, and axes that are not periodic
        if a > h:  # cost a subtraction; without it, 2x the candidate search's time)
            a -= L * np.rint(a / L)
        elif a < -h:
            a -= L * np.rint(a / L)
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
