"""Lennard-Jones-like bond, Eq. 1: ``F = -G/r^p + H/r^q``.

The bond breaks past the point of maximum attraction ``r_d`` (``dF/dr = 0``,
Eq. 4) unless the deck sets ``r_t``; it breaks in compression below ``r_c``
only if the deck sets one.
"""

from __future__ import annotations

from .. import calibrate
from ..errors import DeckError
from . import register
from .base import LAW_LJ, BondLaw


@register("lj")
def from_deck(m, index: int, r0: float) -> BondLaw:
    """G and H from ``E`` at the lattice spacing (Eqs. 2, 12), or as given."""
    if m.E is not None:
        c = calibrate.lj_from_modulus(m.p, m.q, r0, m.E)
    else:
        c = calibrate.lj_from_constants(m.p, m.q, m.G, m.H)
        if abs(c.r0 - r0) > 1e-6 * r0:
            raise DeckError(
                f"material[{index}].G",
                f"G and H put the equilibrium F(r0)=0 at {c.r0:.6g} m, "
                f"not at lattice.spacing = {r0:.6g} m",
            )
    r_t = (m.r_t * r0) if m.r_t is not None else c.r_d
    return BondLaw(
        name=m.name,
        index=index,
        kind=LAW_LJ,
        r0=r0,
        S0=c.S0,
        E=c.E,
        G=c.G,
        H=c.H,
        p=float(m.p),
        q=float(m.q),
        r_t=r_t,
        r_c=(m.r_c or 0.0) * r0,
        r_d=c.r_d,
        tensile_strength=c.tensile_strength,
    )
