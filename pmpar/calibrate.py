"""Calibration of the Lennard-Jones-type PM force law (paper Eqs. 1-14).

Force law (Eq. 1), positive = repulsive, all quantities SI::

    F(r) = -G r**-p + H r**-q            [N],  q > p >= 1,  G, H > 0

Conditions used (derived here; the printed closed forms of Eqs. 13-14 are not copied):

* Eq. 12, ``F(r0) = 0``               ->  ``G = H r0**(p - q)``
* Eq. 2, ``S0 = -dF/dr(r0) = (q - p) H r0**(-q - 1)``, ``E = S0 / r0``
* ``dF/dr(r_d) = 0``                  ->  ``r_d = r0 (q/p)**(1/(q - p))``
* Eqs. 3-4, ``sigma_TS = |F(r_d)| / r0**2``; ``sigma_TS / E = (p/q)**(p/(q - p)) / q``
* potential with ``F = -dphi/dr`` (the H sign of the printed Eq. 8 is corrected)::

      phi = G r**(1-p)/(1-p) - H r**(1-q)/(1-q)   (p > 1, phi(inf) = 0)
      phi = G ln(r)          - H r**(1-q)/(1-q)   (p = 1, r in metres)

  For p = 1 the logarithm makes phi depend on the length unit: r is always taken in metres.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pmpar.errors import CalibrationError

__all__ = [
    "AtomicCalibration",
    "Calibration",
    "fcc_count",
    "from_atomic",
    "lj_force",
    "lj_from_constants",
    "lj_from_modulus",
    "lj_potential",
    "lj_stiffness",
    "main",
    "search_pq",
    "search_pq_atomic",
    "strength_ratio",
]


@dataclass(frozen=True)
class Calibration:
    """A calibrated force law (Eq. 1) and the properties it implies (SI units).

    Attributes
    ----------
    p, q, G, H : float
        Exponents ``q > p >= 1`` [-] and coefficients [N m^p], [N m^q] of Eq. 1.
    r0, r_d : float
        Equilibrium spacing ``F(r0) = 0`` and spacing of maximum attraction [m].
    S0, E : float
        Bond stiffness ``-dF/dr(r0)`` [N/m] and Young's modulus ``S0/r0`` [Pa] (Eq. 2).
    tensile_strength : float
        ``|F(r_d)| / r0^2`` [Pa] (Eq. 4), positive.
    residual : float
        Relative mismatch to the targets of a search, 0 for exact calibrations [-].
    """

    p: float
    q: float
    G: float
    H: float
    r0: float
    S0: float
    E: float
    r_d: float
    tensile_strength: float
    residual: float = 0.0

    def as_dict(self) -> dict:
        """Return all fields as a plain ``dict`` of Python numbers (SI)."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class AtomicCalibration(Calibration):
    """A :class:`Calibration` from MD equivalence (Eqs. 6-14), with the extra data.

    Extra attributes: ``mass`` = ``N* m_a / N`` [kg] (Eq. 10), ``n_atoms`` = ``N*`` (Eq. 7),
    ``n_particles`` = ``N`` (Eq. 9), ``r_a`` [m] and ``atomic_energy`` = ``N* phi_a(r_a)`` =
    ``N phi(r0)`` [J] (Eq. 11).
    """

    mass: float = 0.0
    n_atoms: int = 0
    n_particles: int = 0
    r_a: float = 0.0
    atomic_energy: float = 0.0


def _num(name: str, value, *, minimum: float | None = 0.0) -> float:
    """Return ``value`` as a finite float (``> minimum`` if given) or raise."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise CalibrationError(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(x) or (minimum is not None and not x > minimum):
        bound = "" if minimum is None else f" > {minimum:g}"
        raise CalibrationError(f"{name}: must be a finite number{bound}, got {value!r}")
    return x


def _check_pq(p, q) -> tuple[float, float]:
    p, q = _num("p", p, minimum=None), _num("q", q, minimum=None)
    if not 1.0 <= p < q:
        raise CalibrationError(f"p: must be >= 1 and < q, got p={p:g}, q={q:g}")
    return p, q


def lj_force(r, p, q, G, H):
    """Pair force of Eq. 1, ``F = -G r^-p + H r^-q`` [N], positive = repulsive (vectorized).

    Parameters
    ----------
    r : array_like
        Particle distance(s) [m].
    p, q, G, H : float
        Exponents [-] and coefficients [N m^p], [N m^q] of Eq. 1.
    """
    r = np.asarray(r, dtype=float)
    return -G * r ** (-p) + H * r ** (-q)


def lj_stiffness(r, p, q, G, H):
    """Tangent bond stiffness ``-dF/dr = -p G r^(-p-1) + q H r^(-q-1)`` [N/m] (vectorized).

    Parameters
    ----------
    r : array_like
        Particle distance(s) [m].
    p, q, G, H : float
        Exponents [-] and coefficients [N m^p], [N m^q] of Eq. 1.
    """
    r = np.asarray(r, dtype=float)
    return -p * G * r ** (-p - 1.0) + q * H * r ** (-q - 1.0)


def lj_potential(r, p, q, G, H):
    """Pair potential with ``F = -dphi/dr`` [J] (corrected Eq. 8; vectorized).

    ``phi = G r^(1-p)/(1-p) - H r^(1-q)/(1-q)`` for p > 1 (zero at infinity) and
    ``phi = G ln(r) - H r^(1-q)/(1-q)`` for p = 1, with r in metres (the log term is unit
    dependent, so the SI metre is the fixed convention).

    Parameters
    ----------
    r : array_like
        Particle distance(s) [m].
    p, q, G, H : float
        Exponents [-] and coefficients [N m^p], [N m^q] of Eq. 1.
    """
    r = np.asarray(r, dtype=float)
    rep = -H * r ** (1.0 - q) / (1.0 - q)
    if p == 1:
        return G * np.log(r) + rep
    return G * r ** (1.0 - p) / (1.0 - p) + rep


def strength_ratio(p, q) -> float:
    """Return ``sigma_TS / E`` of the law, a function of ``(p, q)`` only [-].

    With ``x = r_d/r0 = (q/p)^(1/(q-p))`` and ``G r0^-p = H r0^-q``:
    ``sigma_TS = H r0^(-q-2) (x^-p - x^-q) = H r0^(-q-2) x^-p (q-p)/q`` and
    ``E = (q-p) H r0^(-q-2)``, hence ``sigma_TS/E = (p/q)^(p/(q-p)) / q``.

    Parameters
    ----------
    p, q : float
        Exponents of Eq. 1, ``q > p >= 1`` [-].
    """
    return (p / q) ** (p / (q - p)) / q


def _build(p: float, q: float, G: float, H: float, r0: float) -> Calibration:
    if not (math.isfinite(G) and math.isfinite(H) and G > 0 and H > 0):
        raise CalibrationError(f"r0: G, H over/underflow for p={p:g}, q={q:g}, r0={r0:g}")
    S0 = (q - p) * H * r0 ** (-q - 1.0)  # -dF/dr at r0 with Eq. 12
    r_d = r0 * (q / p) ** (1.0 / (q - p))  # dF/dr(r_d) = 0
    sigma = abs(float(lj_force(r_d, p, q, G, H))) / r0**2  # Eqs. 3-4, N = 1/r0^2
    return Calibration(
        float(p),
        float(q),
        float(G),
        float(H),
        float(r0),
        float(S0),
        float(S0 / r0),
        float(r_d),
        float(sigma),
    )  # E: Eq. 2


def lj_from_modulus(p, q, r0, E) -> Calibration:
    """Calibrate G, H from ``F(r0) = 0`` (Eq. 12) and ``E = S0/r0`` (Eq. 2).

    Parameters
    ----------
    p, q : float
        Exponents, ``q > p >= 1`` [-].
    r0, E : float
        Equilibrium spacing [m] and Young's modulus [Pa].

    Returns
    -------
    Calibration
        With ``H = E r0^(q+2) / (q-p)`` [N m^q] and ``G = H r0^(p-q)`` [N m^p].
    """
    p, q = _check_pq(p, q)
    r0, E = _num("r0", r0), _num("E", E)
    H = E * r0 ** (q + 2.0) / (q - p)  # E = (q-p) H r0^(-q-2)
    return _build(p, q, H * r0 ** (p - q), H, r0)  # Eq. 12


def lj_from_constants(p, q, G, H) -> Calibration:
    """Complete a law given its constants: ``r0 = (H/G)^(1/(q-p))`` from Eq. 12.

    Parameters
    ----------
    p, q, G, H : float
        Exponents ``q > p >= 1`` [-] and coefficients [N m^p], [N m^q].
    """
    p, q = _check_pq(p, q)
    G, H = _num("G", G), _num("H", H)
    r0 = (H / G) ** (1.0 / (q - p))
    return _build(p, q, G, H, r0)


def search_pq(
    E, tensile_strength, r0, *, integer=True, p_range=(1, 20), q_max=40, q_over_p=None, rtol=None
) -> Calibration:
    """Find ``(p, q)`` matching a target modulus and tensile strength.

    E is matched exactly by :func:`lj_from_modulus`, so only ``sigma_TS/E = f(p, q)``
    (:func:`strength_ratio`) constrains ``(p, q)``.

    Parameters
    ----------
    E, tensile_strength, r0 : float
        Targets [Pa] and equilibrium spacing [m].
    integer : bool
        Scan integer pairs ``p`` in ``p_range`` (inclusive), ``p < q <= q_max``; the best
        residual wins (ties: smallest p, then q). ``False`` requires ``q_over_p``.
    p_range, q_max : tuple of float, int
        Search range of p and largest q of the integer scan [-].
    q_over_p : float, optional
        If given (``k > 1``), solve ``f(p, k p) = target`` for real p in ``p_range`` by
        bisection instead (overrides ``integer``).
    rtol : float, optional
        Raise if the best residual ``|sigma_model - sigma_target| / sigma_target`` exceeds it.

    Raises
    ------
    CalibrationError
        Bad arguments, or a target ratio outside what the range can reach.
    """
    E, st, r0 = _num("E", E), _num("tensile_strength", tensile_strength), _num("r0", r0)
    target = st / E
    lo, hi = max(1.0, float(p_range[0])), float(p_range[1])
    if not lo < hi:
        raise CalibrationError(f"p_range: must be increasing with max > 1, got {p_range!r}")
    if q_over_p is not None:
        k = _num("q_over_p", q_over_p, minimum=1.0)
        # f(p, k p) = k^(-1/(k-1)) / (k p): strictly decreasing in p; checked numerically too.
        samples = [strength_ratio(x, k * x) for x in np.linspace(lo, hi, 33)]
        if not np.all(np.diff(samples) < 0):
            raise CalibrationError(f"q_over_p: f(p, {k:g} p) not monotone on {p_range!r}")
        f_lo, f_hi = strength_ratio(lo, k * lo), strength_ratio(hi, k * hi)
        if not f_hi <= target <= f_lo:
            raise CalibrationError(
                f"tensile_strength: sigma_TS/E = {target:.4g} not reachable with q = {k:g} p, "
                f"p in [{lo:g}, {hi:g}] (attainable {f_hi:.4g} .. {f_lo:.4g})"
            )
        for _ in range(200):  # bisection on g(p) = f(p, k p) - target
            mid = 0.5 * (lo + hi)
            g = strength_ratio(mid, k * mid) - target
            if g == 0.0 or hi - lo <= 2e-16 * mid:
                break
            lo, hi = (mid, hi) if g > 0 else (lo, mid)
        cal = lj_from_modulus(mid, k * mid, r0, E)
    elif not integer:
        raise CalibrationError("q_over_p: required when integer=False (one equation, p and q)")
    else:
        q_max = int(q_max)
        pairs = [
            (a, b)
            for a in range(math.ceil(lo), math.floor(hi) + 1)
            for b in range(a + 1, q_max + 1)
        ]
        if not pairs:
            raise CalibrationError(f"q_max: no integer pairs p < q <= {q_max} in {p_range!r}")
        ratios = [strength_ratio(a, b) for a, b in pairs]
        if not min(ratios) <= target <= max(ratios):
            raise CalibrationError(
                f"tensile_strength: sigma_TS/E = {target:.4g} outside the attainable "
                f"{min(ratios):.4g} .. {max(ratios):.4g} of integer p < q <= {q_max}"
            )
        best = min(range(len(pairs)), key=lambda i: (abs(ratios[i] - target), i))
        cal = lj_from_modulus(*pairs[best], r0, E)
    cal = dataclasses.replace(cal, residual=abs(cal.tensile_strength - st) / st)
    if rtol is not None and cal.residual > rtol:
        raise CalibrationError(f"tensile_strength: best residual {cal.residual:.3g} > {rtol:g}")
    return cal


def fcc_count(volume: Sequence[float], spacing: float) -> int:
    """Lattice points of a close-packed (f.c.c.) lattice of spacing ``spacing`` in a box.

    Row, row-to-row and layer spacings are ``s``, ``s sin 60``, ``s sqrt(6)/3`` (Eq. 7 in
    SI metres, no 1e8 cm->Angstrom factor; Eq. 9). Each factor is ``floor(L/d) + 1``.
    """
    s = _num("spacing", spacing)
    dims = [_num("volume", v) for v in volume]
    if len(dims) != 3:
        raise CalibrationError(f"volume: need three lengths A, B, C [m], got {volume!r}")
    steps = (s, s * math.sin(math.pi / 3), s * math.sqrt(6.0) / 3.0)
    return math.prod(math.floor(L / d * (1 + 1e-12)) + 1 for L, d in zip(dims, steps, strict=True))


def _unit_energy(p: float, q: float, r0: float) -> float:
    """``phi(r0) / H`` when ``G = H r0^(p-q)`` (Eq. 12), i.e. the derived form of Eqs. 13-14.

    p > 1: ``r0^(1-q) (p-q) / ((1-p)(1-q))``;  p = 1: ``r0^(1-q) (ln r0 + 1/(q-1))``.
    """
    if p == 1:
        return r0 ** (1.0 - q) * (math.log(r0) + 1.0 / (q - 1.0))
    return r0 ** (1.0 - q) * (p - q) / ((1.0 - p) * (1.0 - q))


def _atomic(r0, p_a, q_a, m_a, volume, G_a, H_a, r_a, epsilon_a, n_pm) -> tuple:
    """Return ``(W = N* phi_a(r_a), N*, N, m_a, r_a)`` (SI form of Eqs. 6, 7, 9)."""
    p_a, q_a = _check_pq(p_a, q_a)
    m_a = _num("m_a", m_a)
    if G_a is not None and H_a is not None and r_a is None and epsilon_a is None:
        G_a, H_a = _num("G_a", G_a), _num("H_a", H_a)
        r_a = (H_a / G_a) ** (1.0 / (q_a - p_a))  # F_a(r_a) = 0
    elif r_a is not None and epsilon_a is not None and G_a is None and H_a is None:
        r_a, eps = _num("r_a", r_a), _num("epsilon_a", epsilon_a)
        unit = _unit_energy(p_a, q_a, r_a)  # phi_a(r_a) = -epsilon_a
        if not unit < 0:
            raise CalibrationError(f"r_a: no bound well for p_a=1 at r_a={r_a:g} m")
        H_a = -eps / unit
        G_a = H_a * r_a ** (p_a - q_a)
    else:
        raise CalibrationError("G_a: give either (G_a, H_a) or (r_a, epsilon_a)")
    n_atoms = fcc_count(volume, r_a)  # Eq. 7
    n = fcc_count(volume, r0) if n_pm is None else int(_num("n_pm", n_pm))  # Eq. 9
    W = n_atoms * float(lj_potential(r_a, p_a, q_a, G_a, H_a))
    return W, n_atoms, n, m_a, r_a


def _equivalent(p, q, r0, W, n_atoms, n_pm, m_a, r_a) -> AtomicCalibration:
    # Eq. 11: N phi(r0) = W = N* phi_a(r_a), with phi(r0) = H * unit (Eq. 12):
    #   p > 1:  H = W (1-p)(1-q) r0^(q-1) / (N (p-q))       (= printed Eq. 14 H)
    #   p = 1:  H = W (q-1) / (N r0^(1-q) ((q-1) ln r0 + 1))  (= printed Eq. 13 H)
    # then G = H r0^(p-q) (printed "G = H r0^(1-q)" holds for p = 1 only).
    unit = _unit_energy(p, q, r0)
    H = W / (n_pm * unit) if unit != 0 else math.nan
    if not H > 0:
        raise CalibrationError(
            f"r0: no positive H for p={p:g}, q={q:g}, r0={r0:g} m (phi(r0)/H={unit:.3g}, "
            f"N* phi_a(r_a)={W:.3g} J; p=1 needs r0 < exp(-1/(q-1)) m)"
        )
    base = _build(p, q, H * r0 ** (p - q), H, r0)
    return AtomicCalibration(
        **base.as_dict(),
        mass=n_atoms * m_a / n_pm,
        n_atoms=n_atoms,
        n_particles=n_pm,
        r_a=r_a,
        atomic_energy=W,
    )  # Eq. 10


def from_atomic(
    p, q, r0, *, p_a, q_a, m_a, volume, G_a=None, H_a=None, r_a=None, epsilon_a=None, n_pm=None
) -> AtomicCalibration:
    """Calibrate G, H by MD equivalence of mass and energy (Eqs. 6-14, SI units).

    Parameters
    ----------
    p, q, r0 : float
        PM exponents ``q > p >= 1`` [-] and PM lattice spacing [m].
    p_a, q_a : float
        Atomic exponents (Lennard-Jones 6-12 potential: 7, 13) [-].
    m_a, volume : float, sequence of 3 float
        Atomic mass [kg] and box lengths ``A, B, C`` [m].
    G_a, H_a : float, optional
        Atomic force coefficients [N m^p_a], [N m^q_a]; ``r_a`` follows from F_a(r_a) = 0.
    r_a, epsilon_a : float, optional
        Alternative to (G_a, H_a): atomic spacing [m] and well depth
        ``epsilon_a = -phi_a(r_a)`` [J] (for p_a = 1, the log is taken of r in metres).
    n_pm : int, optional
        Number N of PM particles; default :func:`fcc_count` of the box at spacing r0 (Eq. 9).

    Returns
    -------
    AtomicCalibration
        Constants satisfying Eqs. 11-12, E (Eq. 2), sigma_TS (Eq. 4) and the mass (Eq. 10).
    """
    p, q = _check_pq(p, q)
    r0 = _num("r0", r0)
    return _equivalent(
        p, q, r0, *_atomic(r0, p_a, q_a, m_a, volume, G_a, H_a, r_a, epsilon_a, n_pm)
    )


def search_pq_atomic(
    E, tensile_strength, r0, *, p_range=(1, 20), q_max=40, rtol=None, **atomic
) -> AtomicCalibration:
    """Find integer ``(p, q)`` matching E and sigma_TS under MD equivalence.

    Here E is not free (it follows from Eq. 11), so E and sigma_TS are two conditions on
    ``(p, q)``: the paper's "unique (p, q)". ``residual`` is the larger relative mismatch of
    E and sigma_TS; ties go to the smallest p, then q; pairs without a solution are skipped.

    Parameters
    ----------
    E, tensile_strength, r0 : float
        Targets [Pa] and PM spacing [m].
    p_range, q_max, rtol
        As in :func:`search_pq`.
    **atomic
        Keyword arguments of :func:`from_atomic` (``p_a, q_a, m_a, volume, ...``).
    """
    E, st, r0 = _num("E", E), _num("tensile_strength", tensile_strength), _num("r0", r0)
    keys = ("p_a", "q_a", "m_a", "volume", "G_a", "H_a", "r_a", "epsilon_a", "n_pm")
    if set(atomic) - set(keys):
        raise CalibrationError(f"atomic: unknown arguments {sorted(set(atomic) - set(keys))}")
    setup = _atomic(r0, *(atomic.get(k) for k in keys))  # validated once
    best = None
    for a in range(max(1, math.ceil(p_range[0])), math.floor(p_range[1]) + 1):
        for b in range(a + 1, int(q_max) + 1):
            try:
                cal = _equivalent(float(a), float(b), r0, *setup)
            except CalibrationError:  # e.g. p = 1 without positive H
                continue
            res = max(abs(cal.E - E) / E, abs(cal.tensile_strength - st) / st)
            if best is None or res < best.residual:
                best = dataclasses.replace(cal, residual=res)
    if best is None:
        raise CalibrationError(f"r0: no (p, q) in {p_range!r}, q <= {q_max} has a solution")
    if rtol is not None and best.residual > rtol:
        raise CalibrationError(f"tensile_strength: best residual {best.residual:.3g} > {rtol:g}")
    return best


_UNITS = {
    "p": "-",
    "q": "-",
    "G": "N m^p",
    "H": "N m^q",
    "r0": "m",
    "S0": "N/m",
    "E": "Pa",
    "r_d": "m",
    "tensile_strength": "Pa",
    "residual": "-",
    "mass": "kg",
    "n_atoms": "-",
    "n_particles": "-",
    "r_a": "m",
    "atomic_energy": "J",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # bad arguments -> exit status 2 upstream
        raise CalibrationError(f"{self.prog}: {message}")


def main(argv: list[str] | None = None) -> int:
    """Run ``pmpar calibrate``; print the calibration (table or ``--json``) and return 0.

    Raises
    ------
    CalibrationError
        Bad or incomplete arguments, or no solution (the outer CLI exits with status 2).
    """
    ap = _Parser(
        prog="pmpar calibrate",
        allow_abbrev=False,
        description="Calibrate the PM force law (Eq. 1), SI units.",
    )
    for name, hlp in [
        ("--p", "attractive exponent"),
        ("--q", "repulsive exponent"),
        ("--r0", "PM spacing [m]"),
        ("--E", "Young's modulus [Pa]"),
        ("--tensile-strength", "tensile strength [Pa]"),
        ("--G", "[N m^p]"),
        ("--H", "[N m^q]"),
        ("--q-over-p", "continuous search with q = k p"),
        ("--p-a", "atomic p (default 7)"),
        ("--q-a", "atomic q (default 13)"),
        ("--G-a", "[N m^p_a]"),
        ("--H-a", "[N m^q_a]"),
        ("--r-a", "[m]"),
        ("--epsilon-a", "atomic well depth [J]"),
        ("--m-a", "atomic mass [kg]"),
        ("--rtol", "max residual of a search"),
    ]:
        ap.add_argument(name, type=float, help=hlp)
    ap.add_argument("--p-max", type=float, default=20.0, help="largest p of a search")
    ap.add_argument("--q-max", type=int, default=40, help="largest q of an integer search")
    ap.add_argument("--volume", type=float, nargs=3, metavar=("A", "B", "C"), help="box [m]")
    ap.add_argument("--n-pm", type=int, help="number of PM particles (default: f.c.c. count)")
    ap.add_argument("--atomic", action="store_true", help="MD equivalence, Eqs. 6-14")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    has_pq = a.p is not None or a.q is not None
    search = dict(p_range=(1.0, a.p_max), q_max=a.q_max, rtol=a.rtol)
    if has_pq and (a.p is None or a.q is None):
        raise CalibrationError("--p: give both --p and --q")
    if a.atomic:
        atomic = dict(
            p_a=7.0 if a.p_a is None else a.p_a,
            q_a=13.0 if a.q_a is None else a.q_a,
            m_a=a.m_a,
            volume=a.volume,
            G_a=a.G_a,
            H_a=a.H_a,
            r_a=a.r_a,
            epsilon_a=a.epsilon_a,
            n_pm=a.n_pm,
        )
        if a.m_a is None or a.volume is None or a.r0 is None:
            raise CalibrationError("--atomic: needs --r0, --m-a and --volume A B C")
        if has_pq:
            cal = from_atomic(a.p, a.q, a.r0, **atomic)
        elif a.E is not None and a.tensile_strength is not None:
            cal = search_pq_atomic(a.E, a.tensile_strength, a.r0, **search, **atomic)
        else:
            raise CalibrationError("--atomic: give --p/--q, or --E and --tensile-strength")
    elif has_pq and a.G is not None and a.H is not None:
        cal = lj_from_constants(a.p, a.q, a.G, a.H)
    elif has_pq:
        if a.r0 is None or a.E is None or a.tensile_strength is not None:
            raise CalibrationError("--p: with --p/--q give --r0 and --E (not --tensile-strength)")
        cal = lj_from_modulus(a.p, a.q, a.r0, a.E)
    elif a.E is not None and a.tensile_strength is not None and a.r0 is not None:
        cal = search_pq(a.E, a.tensile_strength, a.r0, q_over_p=a.q_over_p, **search)
    else:
        raise CalibrationError("--E: give --p --q --r0 --E, or --E --tensile-strength --r0")
    d = cal.as_dict()
    if a.json:
        print(json.dumps(d))
    else:
        for key, value in d.items():
            print(f"{key:<18}{value:>14.6g}  {_UNITS.get(key, '')}")
    return 0
