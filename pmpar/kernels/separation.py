"""Separations ``x_i - x_j`` of two rows, the nearest image along periodic axes.

``per[c]`` is the period along axis ``c`` [m], 0 where the axis is not
periodic. The nearest image ``d - L rint(d / L)`` is exactly the negative of
what the pair ``(j, i)`` gives, so both endpoints of a bond across a periodic
boundary, or of a contact pair, see the same length. Used by the bonds across
a periodic boundary (:func:`pmpar.kernels.bonds.wrap_bond_forces`), friction
and the stability estimate; :func:`pmpar.kernels.contact.contact_forces` and
:func:`pmpar.stability.active_contacts` write the same arithmetic out in their
loops (tests/test_contact.py holds them to it).
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
