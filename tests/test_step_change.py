"""A time step that changes during a run (:meth:`pmpar.sim.Simulation.set_dt`).

Checked against theory: two particles joined by one linear bond oscillate
as ``r(t) = r0 + (v_rel / omega) sin(omega t)``, ``omega^2 = 2 k / m``; run
with a step that changes twice, leapfrog's error at the end is second order
(it falls 4x when every step is halved) and the energy is conserved to
second order across the changes. A kick that took only the new step at the
change would make the error first order, and the test fails. The energy
ledger of loads, supports and rigid bodies (tests/ledger_cases.py) closes as
tightly with step changes as without, and a restart after a change continues
bitwise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import make_sim
from ledger_cases import CASES, SAFETIES, deck_text, run
from test_stability import LAYERS

from pmpar import stability
from pmpar.io import checkpoint

PAIR = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.01, 1e-6]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e8
r_t = 2.0
[[initial.region]]
shape = "box"
min = [-1.0, -1.0]
max = [0.005, 1.0]
velocity = [-1.0, 0.0]
[[initial.region]]
shape = "box"
min = [0.005, -1.0]
max = [1.0, 1.0]
velocity = [1.0, 0.0]
[contact]
enabled = false
[run]
steps = 1
"""


def _pair_run(n: int):
    """The pair over T = 1.3 periods: n steps of h, then T/3 at 0.6 h, then n steps of h."""
    sim = make_sim(PAIR)
    assert sim.n_total == 2
    k, m = sim.laws[0].S0, sim.mass_of_mat[0]
    omega = math.sqrt(2.0 * k / m)
    T = 1.3 * 2.0 * math.pi / omega
    h = T / (3 * n)
    n2 = round(n / 0.6)
    sim.set_dt(h)
    energies = []
    for steps, dt in ((n, h), (n2, (T / 3) / n2), (n, h)):
        sim.set_dt(dt)
        for _ in range(steps):
            ke, pe = sim.step(want_energy=True)
            energies.append(ke + pe)
    sim.compute_forces(want_energy=True)
    g = sim.gather()
    r = g["x"][1, 0] - g["x"][0, 0]
    exact = sim.lattice.r0 + (2.0 / omega) * math.sin(omega * T)
    return sim, abs(r - exact), np.array(energies), T


def test_a_changing_step_keeps_leapfrog_second_order():
    errs, drift = [], []
    for n in (40, 80, 160):
        sim, err, e, T = _pair_run(n)
        assert sim.time == pytest.approx(T, rel=1e-12)
        assert sim.n_dt_changes == 3  # (the first set_dt before step 0 counts too)
        errs.append(err)
        drift.append(np.max(np.abs(e - e[0])) / e[0])
    # second order: the error falls by 4 per halving (first order would give 2)
    assert errs[0] / errs[1] > 3.5 and errs[1] / errs[2] > 3.5, errs
    assert drift[0] / drift[1] > 3.5 and drift[1] / drift[2] > 3.5, drift


@pytest.mark.parametrize("name", ["blast", "indenter", "velocity_boundary", "damped_tension"])
def test_the_ledger_closes_across_step_changes(name):
    """Loads, supports, rigid bodies and damping: the step drops to 0.6 and comes back."""
    errs = []
    for s in SAFETIES:
        r = run(name, s, dt_changes=((0.3, 0.6), (0.65, 1.0)))
        assert r["dt_changes"] == 2
        errs.append(float(np.max(np.abs(r["balance_rel"]))))
    assert errs[0] < 0.01, errs
    assert errs[0] > 8.0 * errs[2], errs


BAR = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.2, 0.05]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e8
r_t = 1.01
[[boundary]]
kind = "velocity"
velocity = [-3.0, 0.0]
shape = "box"
min = [0.0, 0.0]
max = [0.01, 0.05]
[[boundary]]
kind = "velocity"
velocity = [3.0, 0.0]
shape = "box"
min = [0.19, 0.0]
max = [0.2, 0.05]
[run]
steps = 160
thermo_every = 20
"""


def test_a_restart_after_a_step_change_continues_bitwise(tmp_path):
    def going(sim, upto):
        while sim.step_index < upto:
            if sim.step_index == 30:
                sim.set_dt(0.7 * sim.dt0)
            sim.step()

    a = make_sim(BAR)
    going(a, 100)
    ck = tmp_path / "ck.h5"
    checkpoint.write(a, ck, {"frames": 0, "observations": 0, "broken_rows": 0})
    going(a, 160)
    b = make_sim(BAR)
    checkpoint.read(b, ck)
    assert b.dt == a.dt == 0.7 * a.dt0 and b.time == pytest.approx(100 * b.dt + 30 * 0.3 * b.dt0)
    going(b, 160)
    ga, gb = a.gather(), b.gather()
    assert a.broken_local > 0
    assert np.array_equal(ga["x"], gb["x"]) and np.array_equal(ga["v"], gb["v"])
    assert np.array_equal(ga["state"], gb["state"]) and a.time == b.time


# ---------------------------------------------------------------------------
# run.dt_from = "body": the step follows the body's own limit (pmpar.stability)


def _body(name: str) -> str:
    """Ledger case ``name`` with ``run.dt_from = "body"``."""
    case = dict(CASES[name])
    case["deck"] = case["deck"].replace(
        "thermo_every = {every}", 'thermo_every = {every}\ndt_from = "body"'
    )
    key = f"{name}_body"
    CASES[key] = case
    return key


def test_dt_from_the_body_is_safety_times_its_limit_at_the_start():
    """Eq. 1 layers on a linear block: the lattice bound takes the layers' stiffness at
    0.9 r0; the body's own limit (tests/test_stability.py) is over twice as long."""
    text = LAYERS.replace("[run]\nsteps = 1", '[run]\nt_end = 1e-4\ndt_from = "body"')
    sim = make_sim(text)
    ref = make_sim(LAYERS.replace("[run]\nsteps = 1", "[run]\nt_end = 1e-4"))
    limit = stability.dt_limit_from_body(ref)
    assert sim.dt_limit_body == limit and sim.dt == 0.5 * limit == sim.dt0
    assert sim.dt > 2.0 * ref.dt
    assert sim.n_steps == math.ceil(sim.deck.run.t_end / sim.dt - 1e-9)


def test_the_step_follows_a_body_that_stiffens_and_the_ledger_closes():
    """Lennard-Jones bodies driven into each other (bonds below 0.9 r0): the step falls
    as they stiffen, rises as they relax, and the ledger closes to second order."""
    name = _body("lj_compression")
    errs = []
    for s in (0.2, 0.1, 0.05):
        r = run(name, s)
        assert r["dt_changes"] >= 3, r["dt_changes"]
        assert r["shortest"] < 0.9  # the bonds really went deep into compression
        errs.append(float(np.max(np.abs(r["balance_rel"]))))
    assert errs[0] < 0.01, errs
    assert errs[0] > 8.0 * errs[2], errs


def test_a_restart_of_a_run_whose_step_follows_the_body_continues_bitwise(tmp_path):
    name = _body("lj_compression")
    text = deck_text(name, 0.2).replace("t_end = 0.0006", "steps = 300")
    a = make_sim(text)
    while a.step_index < 150:
        a.step()
    ck = tmp_path / "ck.h5"
    checkpoint.write(a, ck, {"frames": 0, "observations": 0, "broken_rows": 0})
    while a.step_index < 300:
        a.step()
    b = make_sim(text)
    checkpoint.read(b, ck)
    while b.step_index < 300:
        b.step()
    assert a.n_dt_changes > 0 and (a.dt, a.time) == (b.dt, b.time)
    ga, gb = a.gather(), b.gather()
    assert np.array_equal(ga["x"], gb["x"]) and np.array_equal(ga["v"], gb["v"])
