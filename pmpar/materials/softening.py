"""Linear elastic bond with linear softening, for quasi-brittle materials (concrete).

::

    F(r) = -S0 (r - r0)                         r <= r_p   (Eq. 15)
    F(r) = -F_p (r_t - r) / (r_t - r_p)         r_p < r <= r_t,   F_p = S0 (r_p - r0)

and the bond breaks for good past ``r_t``, where its force has fallen to zero
(in compression it is Eq. 15, crushing below ``r_c`` if set). The peak
tension ``F_p`` sets the tensile strength (``sigma = N F_p``, Eqs. 3-4), and
the energy a bond takes to break,

::

    phi(r_t) = S0 (r_p - r0)^2 / 2 + F_p (r_t - r_p) / 2,

sets the fracture energy: ``r_t`` is where a calibration puts the energy per
unit crack area (``pmpar lab --test notched``). The potential is
``phi = -int F dr`` along the same curve, so the softening branch is elastic:
a bond that unloads before ``r_t`` gives its energy back along it (there is
no damage variable; the law is a nonlinear elastic bond that ends in a
break, like Eq. 1 beyond ``r_d``). Only a break takes energy out.
"""

from __future__ import annotations

import dataclasses

from . import linear, register
from .base import LAW_SOFTENING, BondLaw


@register("softening")
def from_deck(m, index: int, r0: float) -> BondLaw:
    """The linear law's constants (``S0`` or ``E``, ``r_t``, ``r_c``), with the peak at
    ``r_p`` (units of ``r0``, ``1 < r_p < r_t``)."""
    law = linear.from_deck(m, index, r0)
    r_p = m.r_p * r0
    return dataclasses.replace(
        law, kind=LAW_SOFTENING, r_d=r_p, r_p=r_p, tensile_strength=law.S0 * (r_p - r0) / r0**2
    )
