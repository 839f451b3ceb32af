"""Tests of pmpar.calibrate: the calibrated constants must satisfy the paper's conditions.

The checks are written against the conditions (Eqs. 1-14 of the PM blasting paper, with the
corrections stated in the module docstring), evaluated with formulas and finite differences
written out here, not against the module's own closed forms.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pmpar import calibrate as cal
from pmpar.errors import CalibrationError, PmparError

PQ = [(3, 5), (5, 10), (7, 14), (1, 2), (6, 12), (2.5, 7.25)]
R0 = 0.005  # m
E = 3.0e10  # Pa

# Argon-like Lennard-Jones 6-12 atoms (force exponents p_a = 7, q_a = 13), SI units.
EPS_A = 1.65e-21  # J
SIGMA_A = 3.4e-10  # m
M_A = 6.63e-26  # kg
G_A = 24.0 * EPS_A * SIGMA_A**6
H_A = 48.0 * EPS_A * SIGMA_A**12
R_A = 2.0 ** (1.0 / 6.0) * SIGMA_A
BOX = (0.01, 0.012, 0.008)  # m


def force(r, p, q, G, H):
    """Eq. 1 written out independently of the module."""
    return -G / r**p + H / r**q


def phi(r, p, q, G, H):
    """Potential with F = -dphi/dr (corrected Eq. 8), SI metres for the log."""
    rep = -H * r ** (1 - q) / (1 - q)
    return (G * math.log(r) if p == 1 else G * r ** (1 - p) / (1 - p)) + rep


def fd(f, x, h):
    """Central finite difference of f at x."""
    return (f(x + h) - f(x - h)) / (2 * h)


def eq7_count(volume, s):
    """Eq. 7 (SI: no 1e8 factor) with whole lattice rows: prod(floor(L/d) + 1)."""
    d = (s, s * math.sin(math.radians(60)), s * math.sqrt(6) / 3)
    return math.prod(math.floor(L / di * (1 + 1e-12)) + 1 for L, di in zip(volume, d, strict=True))


@pytest.mark.parametrize(("p", "q"), PQ)
def test_modulus_calibration_satisfies_conditions(p, q):
    c = cal.lj_from_modulus(p, q, R0, E)
    f = lambda r: force(r, p, q, c.G, c.H)  # noqa: E731
    scale = c.G / R0**p
    assert c.r0 == R0
    assert abs(f(R0)) <= 1e-12 * scale  # Eq. 12
    h = 1e-5 * R0
    assert -fd(f, R0, h) == pytest.approx(c.S0, rel=1e-7)  # S0 = -dF/dr(r0)
    assert c.S0 == pytest.approx(E * R0, rel=1e-12)  # Eq. 2
    assert c.E == pytest.approx(E, rel=1e-12)
    assert abs(fd(f, c.r_d, h)) <= 1e-7 * c.S0  # dF/dr(r_d) = 0
    grid = np.linspace(0.95 * R0, 4.0 * R0, 200001)
    fg = force(grid, p, q, c.G, c.H)
    assert fg.min() >= f(c.r_d) * (1 + 1e-9)  # F(r_d) is the minimum
    assert abs(grid[np.argmin(fg)] - c.r_d) <= 2 * (grid[1] - grid[0])
    assert c.tensile_strength == pytest.approx(abs(f(c.r_d)) / R0**2, rel=1e-12)  # Eq. 4
    assert c.tensile_strength > 0
    assert c.tensile_strength / c.E == pytest.approx(cal.strength_ratio(p, q), rel=1e-12)


@pytest.mark.parametrize(("p", "q"), PQ)
def test_helpers_match_force_law(p, q):
    c = cal.lj_from_modulus(p, q, R0, E)
    r = np.array([0.9, 1.0, 1.3, 2.0]) * R0
    assert np.allclose(cal.lj_force(r, p, q, c.G, c.H), force(r, p, q, c.G, c.H), rtol=1e-13)
    h = 1e-6 * R0
    for x in r:
        f = lambda y: force(y, p, q, c.G, c.H)  # noqa: E731
        s = float(cal.lj_stiffness(x, p, q, c.G, c.H))
        assert s == pytest.approx(-fd(f, x, h), rel=1e-6, abs=1e-6 * c.S0)
    assert float(cal.lj_stiffness(R0, p, q, c.G, c.H)) == pytest.approx(c.S0, rel=1e-12)


@pytest.mark.parametrize(("p", "q"), PQ)
def test_constants_invert_modulus(p, q):
    a = cal.lj_from_modulus(p, q, R0, E)
    b = cal.lj_from_constants(p, q, a.G, a.H)
    for key in ("r0", "S0", "E", "r_d", "tensile_strength", "G", "H"):
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-12)


@pytest.mark.parametrize(("p", "q"), [(1, 2), (1, 7), (3, 5), (7, 14)])
def test_potential_derivative_is_minus_force(p, q):
    c = cal.lj_from_modulus(p, q, R0, E)
    for x in np.array([0.9, 1.0, 1.2, 2.5]) * R0:
        pot = lambda y: float(cal.lj_potential(y, p, q, c.G, c.H))  # noqa: E731
        assert pot(x) == pytest.approx(phi(x, p, q, c.G, c.H), rel=1e-12)
        dphi = fd(pot, x, 1e-5 * x)
        assert -dphi == pytest.approx(force(x, p, q, c.G, c.H), rel=1e-6, abs=1e-6 * c.S0 * R0)


def test_search_recovers_integer_pair():
    target = cal.lj_from_modulus(5, 10, R0, E)
    found = cal.search_pq(E, target.tensile_strength, R0)
    assert (found.p, found.q) == (5, 10)
    assert found.residual <= 1e-12
    assert found.E == pytest.approx(E, rel=1e-12)


def test_search_nearest_integer_pair_reports_residual():
    st = 0.9 * cal.lj_from_modulus(5, 10, R0, E).tensile_strength
    found = cal.search_pq(E, st, R0)
    assert found.residual == pytest.approx(abs(found.tensile_strength - st) / st)
    assert 0 < found.residual < 0.1


@pytest.mark.parametrize("ratio", [0.05, 0.0371, 0.1234])
def test_continuous_search_matches_target(ratio):
    st = ratio * E
    found = cal.search_pq(E, st, R0, q_over_p=2)
    assert found.q == pytest.approx(2 * found.p, rel=1e-15)
    assert abs(found.tensile_strength - st) / st <= 1e-10
    assert found.residual <= 1e-10
    assert found.E == pytest.approx(E, rel=1e-12)


def test_search_impossible_targets():
    with pytest.raises(CalibrationError, match="tensile_strength"):
        cal.search_pq(E, 1e-4 * E, R0)  # concrete-like ratio: beyond any LJ pair
    with pytest.raises(CalibrationError, match="tensile_strength"):
        cal.search_pq(E, 1e-4 * E, R0, q_over_p=2)
    with pytest.raises(CalibrationError, match="tensile_strength"):
        cal.search_pq(E, 0.5 * E, R0, q_over_p=1.5)
    with pytest.raises(CalibrationError, match="q_over_p"):
        cal.search_pq(E, 0.05 * E, R0, integer=False)
    with pytest.raises(CalibrationError, match="tensile_strength"):
        cal.search_pq(E, 0.9 * E / 20, R0, rtol=1e-6)


def test_bad_arguments_name_the_argument():
    with pytest.raises(CalibrationError, match=r"^p: must be >= 1 and < q, got p=5, q=3$"):
        cal.lj_from_modulus(5, 3, R0, E)
    with pytest.raises(CalibrationError, match="^p:"):
        cal.lj_from_modulus(0.5, 3, R0, E)
    with pytest.raises(CalibrationError, match="^r0:"):
        cal.lj_from_modulus(7, 14, -1.0, E)
    with pytest.raises(CalibrationError, match="^E:"):
        cal.lj_from_modulus(7, 14, R0, float("nan"))
    with pytest.raises(CalibrationError, match="^G:"):
        cal.lj_from_constants(7, 14, 0.0, 1.0)
    assert issubclass(CalibrationError, PmparError)


def _atomic(p, q, r0, **kw):
    return cal.from_atomic(p, q, r0, p_a=7, q_a=13, m_a=M_A, volume=BOX, G_a=G_A, H_a=H_A, **kw)


@pytest.mark.parametrize(
    ("p", "q", "r0"), [(7, 14, 1e-3), (3, 5, 5e-4), (1, 2, 1e-3), (1, 6, 2e-3), (2.5, 9, 1e-3)]
)
def test_atomic_equivalence_conditions(p, q, r0):
    c = _atomic(p, q, r0)
    n_star, n = eq7_count(BOX, R_A), eq7_count(BOX, r0)
    assert c.n_atoms == n_star and c.n_particles == n  # Eqs. 7, 9
    assert c.r_a == pytest.approx(R_A, rel=1e-12)
    phi_a = phi(R_A, 7, 13, G_A, H_A)
    assert phi_a == pytest.approx(-EPS_A, rel=1e-12)  # LJ well depth
    lhs, rhs = n * phi(r0, p, q, c.G, c.H), n_star * phi_a
    assert lhs == pytest.approx(rhs, rel=1e-12)  # Eq. 11
    assert c.atomic_energy == pytest.approx(rhs, rel=1e-12)
    assert abs(force(r0, p, q, c.G, c.H)) <= 1e-12 * c.G / r0**p  # Eq. 12
    assert c.mass * n == pytest.approx(n_star * M_A, rel=1e-12)  # Eq. 10
    assert c.E == pytest.approx(c.S0 / r0, rel=1e-12)  # Eq. 2
    assert -fd(lambda y: force(y, p, q, c.G, c.H), r0, 1e-5 * r0) == pytest.approx(c.S0, rel=1e-7)
    rd = c.r_d
    assert c.tensile_strength == pytest.approx(abs(force(rd, p, q, c.G, c.H)) / r0**2, rel=1e-12)
    d = c.as_dict()
    assert d["mass"] == c.mass and d["residual"] == 0.0


def test_atomic_inputs_equivalent_and_n_pm():
    a = _atomic(5, 10, 1e-3)
    b = cal.from_atomic(5, 10, 1e-3, p_a=7, q_a=13, m_a=M_A, volume=BOX, r_a=R_A, epsilon_a=EPS_A)
    for key in ("G", "H", "E", "tensile_strength", "mass"):
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-10)
    c = _atomic(5, 10, 1e-3, n_pm=1000)
    assert c.n_particles == 1000
    assert 1000 * phi(1e-3, 5, 10, c.G, c.H) == pytest.approx(a.atomic_energy, rel=1e-12)
    with pytest.raises(CalibrationError, match="G_a"):
        cal.from_atomic(5, 10, 1e-3, p_a=7, q_a=13, m_a=M_A, volume=BOX, G_a=G_A)
    with pytest.raises(CalibrationError, match="volume"):
        cal.from_atomic(5, 10, 1e-3, p_a=7, q_a=13, m_a=M_A, volume=(1, 2), G_a=G_A, H_a=H_A)


def test_atomic_p1_without_positive_h_is_an_error():
    # p = 1: phi(r0)/H = r0^(1-q) (ln r0 + 1/(q-1)) > 0 for r0 > exp(-1/(q-1)) m, while
    # N* phi_a(r_a) < 0: no positive H solves Eq. 11.
    with pytest.raises(CalibrationError, match="^r0:"):
        cal.from_atomic(1, 2, 0.5, p_a=7, q_a=13, m_a=M_A, volume=(1, 1, 1), G_a=G_A, H_a=H_A)


@pytest.mark.parametrize(("p", "q"), [(7, 14), (3, 5), (2, 9), (1, 2), (1, 5)])
def test_printed_eqs_13_14(p, q):
    """Printed H of Eqs. 13-14 agrees; printed G = H r0^(1-q) breaks F(r0)=0 unless p = 1."""
    r0 = 1e-3
    c = _atomic(p, q, r0)
    W, N = c.atomic_energy, c.n_particles
    if p == 1:  # Eq. 13 with N multiplying the whole denominator
        h13 = W * (1 - q) / (N * ((1 - q) * r0 ** (1 - q) * math.log(r0) - r0 ** (1 - q)))
        assert c.H == pytest.approx(h13, rel=1e-12)
    else:  # Eq. 14
        h14 = W * (1 - p) * (1 - q) / (N * (p - q)) * r0 ** (q - 1)
        assert c.H == pytest.approx(h14, rel=1e-12)
    g_printed = c.H * r0 ** (1 - q)
    residual = abs(force(r0, p, q, g_printed, c.H)) / (c.H / r0**q)
    if p == 1:
        assert g_printed == pytest.approx(c.G, rel=1e-12)
        assert residual <= 1e-12
    else:
        assert residual > 0.5  # printed G: F(r0) far from 0 (relative to each term)
        # printed E of Eq. 14, evaluated with the consistent G, equals S0/r0
        e14 = -p * c.G * r0 ** (-p - 2) + q * c.H * r0 ** (-q - 2)
        assert e14 == pytest.approx(c.E, rel=1e-12)


def test_search_pq_atomic_recovers_pair():
    kw = dict(p_a=7, q_a=13, m_a=M_A, volume=BOX, G_a=G_A, H_a=H_A)
    ref = cal.from_atomic(6, 11, 1e-3, **kw)
    found = cal.search_pq_atomic(ref.E, ref.tensile_strength, 1e-3, **kw)
    assert (found.p, found.q) == (6, 11)
    assert found.residual <= 1e-12
    with pytest.raises(CalibrationError, match="tensile_strength"):
        cal.search_pq_atomic(ref.E, 1e-4 * ref.E, 1e-3, rtol=1e-3, **kw)


KEYS = {"p", "q", "G", "H", "r0", "S0", "E", "r_d", "tensile_strength"}


def test_main_json(capsys):
    assert cal.main(["--p", "7", "--q", "14", "--r0", "0.005", "--E", "3e10", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert KEYS <= set(out)
    ref = cal.lj_from_modulus(7, 14, 0.005, 3e10)
    assert out["H"] == pytest.approx(ref.H, rel=1e-15) and out["E"] == pytest.approx(3e10)


def test_main_table_search_and_atomic(capsys):
    assert cal.main(["--p", "7", "--q", "14", "--r0", "0.005", "--E", "3e10"]) == 0
    text = capsys.readouterr().out
    assert "tensile_strength" in text and "Pa" in text and "N/m" in text
    st = cal.lj_from_modulus(5, 10, 0.005, 3e10).tensile_strength
    cal.main(["--E", "3e10", "--tensile-strength", repr(st), "--r0", "0.005", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert (out["p"], out["q"]) == (5, 10)
    cal.main(
        ["--E", "3e10", "--tensile-strength", "1.5e9", "--r0", "0.005", "--q-over-p", "2", "--json"]
    )
    assert json.loads(capsys.readouterr().out)["p"] == pytest.approx(5, rel=1e-10)
    cal.main(
        [
            "--atomic",
            "--p",
            "7",
            "--q",
            "14",
            "--r0",
            "1e-3",
            "--m-a",
            repr(M_A),
            "--volume",
            *map(repr, BOX),
            "--r-a",
            repr(R_A),
            "--epsilon-a",
            repr(EPS_A),
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert KEYS | {"mass", "residual"} <= set(out)
    assert out["mass"] == pytest.approx(_atomic(7, 14, 1e-3).mass, rel=1e-10)


@pytest.mark.parametrize(
    "argv",
    [
        ["--p", "7", "--r0", "0.005", "--E", "3e10"],
        ["--p", "14", "--q", "7", "--r0", "0.005", "--E", "3e10"],
        ["--E", "3e10", "--tensile-strength", "3e6", "--r0", "0.005"],
        ["--E", "3e10"],
        ["--bogus"],
        ["--p", "seven"],
        ["--atomic", "--p", "7", "--q", "14", "--r0", "1e-3"],
    ],
)
def test_main_bad_arguments_raise(argv, capsys):
    with pytest.raises(CalibrationError) as info:
        cal.main(argv)
    assert "\n" not in str(info.value)
