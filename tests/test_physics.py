"""Physics against theory: force laws in the kernel, energy conservation and its
order in dt, the bar wave speed of the lattice, momentum, breaking rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import TRI_LJ, make_sim

from pmpar import kernels, materials
from pmpar.deck import ContactDeck, MaterialDeck


def _two_particle_force(law_table, pair, r, d=2, push=False):
    """Two particles on the x axis of a triangular lattice: slot 0 = +x, slot 3 = -x."""
    x = np.zeros((2, d))
    x[1, 0] = r
    nbr = np.full((2, 6), -1, dtype=np.int32)
    state = np.zeros((2, 6), dtype=np.int8)
    nbr[0, 0], nbr[1, 3] = 1, 0
    state[0, 0] = state[1, 3] = kernels.INTACT
    f = np.zeros((2, d))
    common = (nbr, state, pair, law_table, f, True)
    mat = np.zeros(2, np.int32)
    # slots 3, 4, 2 are backward (partner id smaller), 0, 1, 5 forward
    backward, fwd = np.array([3, 4, 2]), np.array([0, 1, 5])
    if push:
        opposite = np.array([3, 4, 5, 0, 1, 2])
        out = kernels.bond_forces_push(
            x, mat, 0, 2, *common, np.zeros(0, np.int64), backward, fwd, opposite
        )
    else:
        forward = np.isin(np.arange(6), fwd)
        out = kernels.bond_forces_pull(
            x, mat, 0, 2, *common, np.concatenate([backward, fwd]), forward
        )
    pe, nb, eb, ns, _ = out
    return f, pe, state, nb, eb


@pytest.mark.parametrize(
    "m",
    [
        MaterialDeck("lin", 1000.0, "linear", E=2e9, r_t=1.01, r_c=0.95),
        MaterialDeck("lj", 1000.0, "lj", E=2e9, p=3, q=5),
        MaterialDeck("lj1", 1000.0, "lj", E=2e9, p=1, q=2),
        MaterialDeck("lj7", 1000.0, "lj", E=2e9, p=7, q=14, r_t=1.05, r_c=0.9),
        MaterialDeck("soft", 1000.0, "softening", E=2e9, r_t=1.01, r_c=0.95, r_p=1.002),
    ],
    ids=lambda m: m.name,
)
@pytest.mark.parametrize("push", [False, True], ids=["pull", "push"])
def test_kernel_force_law_matches_equation(m, push):
    r0 = 0.01
    laws, table, pair = materials.build([m], r0)
    law = laws[0]
    # S0 = E r0 (Eq. 2) and F(r0) = 0 (Eq. 12)
    assert law.S0 == pytest.approx(m.E * r0)
    assert law.force(r0) == pytest.approx(0.0, abs=1e-9 * law.S0 * r0)
    for r in np.linspace(max(law.r_c, 0.97 * r0) * 1.0001, law.r_t * 0.9999, 7):
        f, pe, state, nb, _ = _two_particle_force(table, pair, r, push=push)
        F = law.force(r)
        # Eq. 5: force on particle 0 is F * r_10 / r = -F e_x (particle 1 at +x)
        assert f[0, 0] == pytest.approx(-F, rel=1e-12, abs=1e-12 * law.S0 * r0)
        assert f[1, 0] == pytest.approx(F, rel=1e-12, abs=1e-12 * law.S0 * r0)
        assert pe == pytest.approx(float(law.phi(r)), rel=1e-9, abs=1e-15)
        assert state[0, 0] == state[1, 3] == kernels.INTACT and nb == 0
        # F = -dphi/dr
        h = 1e-7 * r0
        assert F == pytest.approx(
            -(law.phi(r + h) - law.phi(r - h)) / (2 * h), rel=1e-4, abs=1e-6 * law.S0 * r0
        )
    # breaking past r_t (and below r_c if set), counted once, the energy booked that
    # leaves the pair: the bond's phi at the failure length less what the contact that
    # takes the pair over holds there (docs/output.md); here without contact
    f, pe, state, nb, eb = _two_particle_force(table, pair, law.r_t * 1.0001, push=push)
    assert state[0, 0] == state[1, 3] == kernels.BROKEN_NOW and nb == 1 and np.all(f == 0.0)
    assert eb == pytest.approx(float(law.phi(law.r_t)), rel=1e-9)
    # with the default contact (d_c = r0, k = S0): it holds nothing in tension
    _, table_c, _ = materials.build([m], r0, ContactDeck(True, 1.0, 1.0))
    *_, eb_c = _two_particle_force(table_c, pair, law.r_t * 1.0001, push=push)
    assert eb_c == pytest.approx(float(law.phi(law.r_t)), rel=1e-9)
    if law.r_c > 0:
        r = law.r_c * 0.9999
        _, _, state, nb, eb = _two_particle_force(table, pair, r, push=push)
        assert state[0, 0] == state[1, 3] == kernels.BROKEN_NOW and nb == 1
        # contact off: the bond's whole energy at r_c leaves (Eq. 15: S0 (r0 - r_c)^2 / 2)
        phi_c = float(law.phi(law.r_c))
        if m.law in ("linear", "softening"):
            assert phi_c == pytest.approx(0.5 * law.S0 * ((1 - m.r_c) * r0) ** 2, rel=1e-12)
        assert eb == pytest.approx(phi_c, rel=1e-9) and eb > 0
        # default contact: it holds S0 (r0 - r_c)^2 / 2 there, so a crushed linear bond
        # books nothing; a crushed Eq. 1 bond books the difference to its own phi
        _, _, state, nb, eb_c = _two_particle_force(table_c, pair, r, push=push)
        assert state[0, 0] == state[1, 3] == kernels.BROKEN_NOW and nb == 1
        held = 0.5 * law.S0 * (r0 - law.r_c) ** 2
        assert eb_c == pytest.approx(phi_c - held, rel=1e-9, abs=1e-12 * phi_c)
        if m.law in ("linear", "softening"):  # (Eq. 15 in compression, both)
            assert abs(eb_c) < 1e-12 * phi_c
        else:
            assert eb_c > 0.01 * phi_c  # Eq. 1 is stiffer in compression than the contact


def test_softening_law_is_the_bilinear_cohesive_curve():
    """Eq. 15 up to the peak at r_p, linear to zero force at r_t, then broken; the energy
    to break a bond is the area under the curve, written out here."""
    r0, E, rp, rt = 0.01, 3e10, 1.0001, 1.0011
    m = MaterialDeck("c", 2400.0, "softening", E=E, r_t=rt, r_p=rp)
    law = materials.build([m], r0)[0][0]
    S0, F_p = E * r0, E * r0 * (rp - 1.0) * r0
    assert law.force(rp * r0) == pytest.approx(-F_p, rel=1e-12)
    assert law.force(0.5 * (rp + rt) * r0) == pytest.approx(-0.5 * F_p, rel=1e-9)
    assert abs(law.force(rt * r0)) < 1e-9 * F_p
    assert law.tensile_strength == pytest.approx(F_p / r0**2, rel=1e-12)  # Eqs. 3-4
    area = 0.5 * S0 * ((rp - 1.0) * r0) ** 2 + 0.5 * F_p * (rt - rp) * r0
    assert float(law.phi(rt * r0)) == pytest.approx(area, rel=1e-12)
    r = np.linspace(r0, rt * r0, 4001)  # and the area by quadrature of -F
    assert np.trapezoid(-law.force(r), r) == pytest.approx(area, rel=1e-5)
    assert law.failure_force == pytest.approx(F_p)  # the peak ranks interface strength
    # the kernels: a pair at the peak and half-way down, broken past r_t
    table, pair = materials.build([m], r0)[1:]
    for x in (rp, 0.5 * (rp + rt)):
        f, pe, *_ = _two_particle_force(table, pair, x * r0)
        assert f[1, 0] == pytest.approx(float(law.force(x * r0)), rel=1e-12)
        assert pe == pytest.approx(float(law.phi(x * r0)), rel=1e-9)
    f, pe, state, nb, eb = _two_particle_force(table, pair, rt * r0 * 1.00001)
    assert nb == 1 and eb == pytest.approx(area, rel=1e-9)


def test_lj_breaks_at_point_of_maximum_attraction_by_default():
    r0 = 0.01
    laws, _, _ = materials.build([MaterialDeck("lj", 1000.0, "lj", E=1e9, p=5, q=10)], r0)
    law = laws[0]
    assert law.r_t == pytest.approx(r0 * 2 ** (1 / 5))  # r_d = r0 (q/p)^(1/(q-p))
    assert law.stiffness(law.r_t) == pytest.approx(0.0, abs=1e-9 * law.S0)  # dF/dr = 0 (Eq. 4)


def test_interface_bond_takes_the_weaker_material():
    r0 = 0.01
    strong = MaterialDeck("strong", 1000.0, "linear", E=3e9, r_t=1.01)
    weak = MaterialDeck("weak", 1000.0, "linear", E=1e9, r_t=1.01)
    laws, table, pair = materials.build([strong, weak], r0)
    assert pair[0, 1] == pair[1, 0] == 1
    assert pair[0, 0] == 0 and pair[1, 1] == 1


def _energy_error(dt_factor):
    sim = make_sim(TRI_LJ, [f"run.dt_safety={0.4 * dt_factor}", "run.steps=1"])
    dt = sim.dt
    n = int(round(4e-4 / dt))
    sim.n_steps = n
    e = []
    for k in range(n + 1):
        ke, pe = sim.step(want_energy=True, advance=k < n)
        e.append(sim.totals(ke, pe))
    tot = np.array([r["total"] for r in e])
    assert e[-1]["broken_bonds"] == 0
    return np.abs(tot - tot[0]).max(), tot[0]


def test_energy_conserved_to_second_order_in_dt():
    err1, e0 = _energy_error(1.0)
    err2, _ = _energy_error(0.5)
    assert err1 < 2e-2 * e0  # bounded and small
    ratio = err1 / err2
    assert 3.2 < ratio < 4.8, ratio  # leapfrog: O(dt^2)


def test_momentum_conserved_without_boundaries():
    sim = make_sim(TRI_LJ, ["run.steps=200"])
    m = sim.mass_of_mat[sim.store.mat]
    p0 = (m[:, None] * sim.store.v).sum(axis=0)
    for _ in range(200):
        sim.step()
    # v is at the half step; momentum of the half-step velocities is conserved exactly
    # up to rounding because internal forces cancel pairwise
    p1 = (m[:, None] * sim.store.v).sum(axis=0)
    scale = (m[:, None] * np.abs(sim.store.v)).sum()
    assert np.all(np.abs(p1 - p0) < 1e-12 * scale)


BAR = """
[lattice]
kind = "{kind}"
spacing = 0.01
size = {size}
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[initial]
velocity = {vzero}
[run]
steps = 1
dt_safety = 0.3
"""


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_bar_wave_speed_matches_lattice_theory(kind):
    """Fundamental free-free longitudinal mode of a thin bar: omega = pi c / L, c = sqrt(E_bar/rho).

    E_bar is the lattice's Young's modulus along x (Cauchy-Born, nearest-neighbour
    springs S0 = E r0), rho = m / site volume; L = (sites per row) r0.
    """
    n_row = 100
    r0 = 0.01
    if kind == "triangular":
        size, vzero = f"[{(n_row - 1) * r0}, {2 * r0 * math.sqrt(3) / 2}]", "[0.0, 0.0]"
    else:
        size, vzero = f"[{(n_row - 1) * r0}, {r0 * 1.2}, {r0 * 1.7}]", "[0.0, 0.0, 0.0]"
    sim = make_sim(BAR.format(kind=kind, size=size, vzero=vzero))
    st = sim.store
    L = n_row * r0
    x0 = st.x0[:, 0] + 0.5 * r0
    shape = np.cos(math.pi * x0 / L)
    st.v[:, 0] = 1e-3 * shape  # small amplitude: linear regime
    law = sim.laws[0]
    E_bar = sim.lattice.elastic_constants(law.S0)["E_bar"]
    rho = sim.mass_of_mat[0] / sim.lattice.site_volume
    c = math.sqrt(E_bar / rho)
    omega = math.pi * c / L
    period = 2 * math.pi / omega
    n = int(0.75 * period / sim.dt)
    sim.n_steps = n
    q = []
    for _ in range(n):
        sim.step()
        q.append(np.dot(st.x[: st.n_owned, 0] - st.x0[:, 0], shape))
    q = np.array(q)
    t = (np.arange(n) + 1) * sim.dt
    # the modal displacement is A sin(omega t): first zero crossing after the start at T/2
    s = np.nonzero((q[:-1] > 0) & (q[1:] <= 0))[0][0]
    t_half = t[s] + (t[s + 1] - t[s]) * q[s] / (q[s] - q[s + 1])
    omega_meas = math.pi / t_half
    assert omega_meas == pytest.approx(omega, rel=0.01 if kind == "triangular" else 0.03)


def test_explicit_dt_above_limit_is_refused():
    from pmpar.errors import StabilityError

    with pytest.raises(StabilityError, match="run.dt"):
        make_sim(TRI_LJ, ["run.dt=1.0"])
    sim = make_sim(TRI_LJ, ["run.dt=1e-9"])
    assert sim.dt == 1e-9 < sim.dt_limit


LINEAR = TRI_LJ.replace('law = "lj"\np = 6\nq = 12', 'law = "linear"\nr_t = 1.5')


def test_stability_limit_is_the_real_one():
    """Leapfrog at 0.95 of the computed limit stays bounded; at 1.1 of it the highest mode grows.

    The linear law has k = S0 exactly, so the limit 2/omega_max is sharp.
    """
    assert 'law = "linear"' in LINEAR

    def run(factor):
        sim = make_sim(LINEAR, ["run.steps=1", "initial.random_velocity=1e-3"])
        dt = factor * sim.dt_limit
        sim.dt = dt
        for _ in range(400):
            sim.step()
        return np.abs(sim.store.v).max()

    assert run(0.95) < 1e-2
    assert run(1.1) > 1e3


PULL = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.3, 0.1]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[boundary]]
kind = "velocity"
velocity = [-0.5, 0.0]
shape = "box"
min = [0.0, 0.0]
max = [0.001, 0.1]
[[boundary]]
kind = "velocity"
velocity = [0.5, 0.0]
shape = "box"
min = [0.299, 0.0]
max = [0.3, 0.1]
[run]
steps = 1
dt_safety = {safety}
"""


def _pull_balance(safety):
    sim = make_sim(PULL.format(safety=safety))
    n = int(round(2e-3 / sim.dt))
    sim.n_steps = n
    rows = []
    for k in range(n + 1):
        ke, pe = sim.step(want_energy=True, advance=k < n)
        rows.append(sim.totals(ke, pe))
    e = np.array([r["total"] - rows[0]["total"] for r in rows])
    w = np.array([r["external_work"] for r in rows])
    return e, w


def test_work_of_moving_supports_balances_the_energy():
    """A plate pulled at both ends: E(t) - E(0) = W_ext(t).

    The supports start impulsively (a velocity jump at t = 0), which leaves a
    small error floor (~3e-4 of W at small dt); the rest shrinks with dt.
    """
    e1, w1 = _pull_balance(0.4)
    e2, w2 = _pull_balance(0.2)
    assert w1[-1] > 0 and e1[-1] > 0.5 * w1[-1]
    err1 = np.abs(e1 - w1).max() / w1[-1]
    err2 = np.abs(e2 - w2).max() / w2[-1]
    assert err1 < 3e-3
    assert err2 < 0.6 * err1, (err1, err2)
