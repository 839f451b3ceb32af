"""The common shape of a bond law (see :mod:`pmpar.materials`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..calibrate import lj_force, lj_potential, lj_stiffness

LAW_LINEAR = 0
LAW_LJ = 1
LAW_SOFTENING = 2

#: Columns of the kernel law table, in order.
COLUMNS = (
    "kind", "r0", "S0", "G", "H", "p", "q", "r_t", "r_c", "phi_r0", "e_break_t", "e_break_c",
    "r_p",
)  # fmt: skip


@dataclass(frozen=True)
class BondLaw:
    """Constants of one bond law, all in SI units.

    Attributes
    ----------
    name : str
        Material name.
    kind : int
        ``LAW_LINEAR`` (Eq. 15) or ``LAW_LJ`` (Eq. 1).
    r0 : float
        Equilibrium bond length = lattice spacing [m].
    S0 : float
        Bond stiffness ``-dF/dr`` at ``r0`` [N/m] (Eq. 2: ``S0 = E r0``).
    E : float
        Young's modulus in the Ashby-Jones sense, ``S0 / r0`` [Pa] (Eq. 2).
    G, H, p, q : float
        Eq. 1 constants (0 for the linear law).
    r_t, r_c : float
        Bond breaks when its length leaves ``[r_c, r_t]`` [m]; ``r_c = 0`` never breaks
        in compression.
    r_d : float
        Point of maximum attraction (Eq. 4) [m]; ``r_t`` for the linear law.
    tensile_strength : float
        ``N |F(r_d)|`` with ``N = 1/r0^2`` (Eqs. 3-4) [Pa]; for the linear law
        ``N |F(r_t)|``; for the softening law ``N |F(r_p)|``.
    r_p : float
        Softening law: the length of the peak tension [m] (0 for the others).
    """

    name: str
    index: int
    kind: int
    r0: float
    S0: float
    E: float
    G: float
    H: float
    p: float
    q: float
    r_t: float
    r_c: float
    r_d: float
    tensile_strength: float
    r_p: float = 0.0

    # numpy versions of the kernel formulas ---------------------------------
    def force(self, r):
        """Bond force [N] at length ``r`` [m], positive = repulsive (Eq. 1 / Eq. 15)."""
        r = np.asarray(r, dtype=np.float64)
        if self.kind == LAW_LINEAR:
            return -self.S0 * (r - self.r0)
        if self.kind == LAW_SOFTENING:
            F_p = self.S0 * (self.r_p - self.r0)
            soft = -F_p * (self.r_t - r) / (self.r_t - self.r_p)
            return np.where(r <= self.r_p, -self.S0 * (r - self.r0), soft)
        return lj_force(r, self.p, self.q, self.G, self.H)

    def phi(self, r):
        """Bond potential energy [J], zero at ``r0``; ``F = -dphi/dr``."""
        r = np.asarray(r, dtype=np.float64)
        if self.kind == LAW_LINEAR:
            return 0.5 * self.S0 * (r - self.r0) ** 2
        if self.kind == LAW_SOFTENING:
            F_p = self.S0 * (self.r_p - self.r0)
            s = r - self.r_p
            soft = 0.5 * self.S0 * (self.r_p - self.r0) ** 2 + F_p * (
                s - 0.5 * s * s / (self.r_t - self.r_p)
            )
            return np.where(r <= self.r_p, 0.5 * self.S0 * (r - self.r0) ** 2, soft)
        return lj_potential(r, self.p, self.q, self.G, self.H) - lj_potential(
            self.r0, self.p, self.q, self.G, self.H
        )

    def stiffness(self, r):
        """``-dF/dr`` [N/m] at length ``r``."""
        r = np.asarray(r, dtype=np.float64)
        if self.kind == LAW_LINEAR:
            return np.full_like(r, self.S0)
        if self.kind == LAW_SOFTENING:
            k_soft = -self.S0 * (self.r_p - self.r0) / (self.r_t - self.r_p)
            return np.where(r <= self.r_p, self.S0, k_soft)
        return lj_stiffness(r, self.p, self.q, self.G, self.H)

    @property
    def failure_force(self) -> float:
        """``|F(r_t)|`` [N]: the tension a bond carries when it breaks (softening law:
        its peak, ``|F(r_p)|``; it carries none when it breaks)."""
        if self.kind == LAW_SOFTENING:
            return float(abs(self.force(self.r_p)))
        return float(abs(self.force(self.r_t)))

    def max_stiffness(self) -> float:
        """Largest ``|dF/dr|`` [N/m] over the lengths an intact bond can have.

        Compression is bounded by ``r_c``; without one, the automatic time step
        assumes no bond is compressed below ``0.9 r0`` (documented in docs/deck.md).
        """
        if self.kind == LAW_LINEAR:
            return self.S0
        if self.kind == LAW_SOFTENING:  # (the softening branch's slope is negative)
            return max(self.S0, self.S0 * (self.r_p - self.r0) / (self.r_t - self.r_p))
        lo = self.r_c if self.r_c > 0 else 0.9 * self.r0
        r = np.linspace(lo, self.r_t, 2001)
        return float(np.abs(self.stiffness(r)).max())

    def row(self) -> list[float]:
        return [
            float(self.kind),
            self.r0,
            self.S0,
            self.G,
            self.H,
            self.p,
            self.q,
            self.r_t,
            self.r_c,
            0.0
            if self.kind != LAW_LJ
            else float(lj_potential(self.r0, self.p, self.q, self.G, self.H)),
            self.break_energy(self.r_t),
            self.break_energy(self.r_c) if self.r_c > 0 else 0.0,
            self.r_p,
        ]

    def break_energy(self, r: float, contact_distance: float = 0.0, contact_factor: float = 0.0):
        """Energy that leaves the system when the bond breaks at length ``r`` [J].

        The pair's potential jumps there from the bond's ``phi(r)`` to that of
        the contact that takes the pair over, ``k (d_c - r)^2 / 2`` for
        ``r < d_c`` with ``k = contact_factor * S0`` (0 without contact):
        the difference is what the breaking takes out. A crushed linear bond
        handed to a contact with ``d_c = r0`` and ``k = S0`` loses nothing:
        its spring lives on as the contact (see docs/output.md). Negative if
        the contact holds more energy than the bond did at ``r``.
        """
        over = max(contact_distance - r, 0.0)
        return float(self.phi(r)) - 0.5 * contact_factor * self.S0 * over * over
