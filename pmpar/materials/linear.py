"""Linear elastic-brittle bond, Eq. 15: ``F = -S0 (r - r0)`` for ``r_c <= r <= r_t``, else 0."""

from __future__ import annotations

from . import register
from .base import LAW_LINEAR, BondLaw


@register("linear")
def from_deck(m, index: int, r0: float) -> BondLaw:
    """``S0`` given, or from ``E`` by Eq. 2 (``S0 = E r0``)."""
    S0 = m.S0 if m.S0 is not None else m.E * r0
    r_t = m.r_t * r0
    r_c = (m.r_c or 0.0) * r0
    return BondLaw(
        name=m.name,
        index=index,
        kind=LAW_LINEAR,
        r0=r0,
        S0=S0,
        E=S0 / r0,
        G=0.0,
        H=0.0,
        p=0.0,
        q=0.0,
        r_t=r_t,
        r_c=r_c,
        r_d=r_t,
        tensile_strength=S0 * (r_t - r0) / r0**2,
    )
