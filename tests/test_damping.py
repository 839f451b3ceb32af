"""Mass-proportional damping (``run.damping``, pmpar/damping.py) against its equation.

* A free two-particle oscillator (one linear bond, stiffness ``k``, masses
  ``m``) with damping ``alpha``: the bond's stretch follows the solution of
  ``u'' + alpha u' + (2k/m) u = 0``, ``u = (w0/omega_d) exp(-alpha t/2)
  sin(omega_d t)`` with ``omega_d^2 = 2k/m - alpha^2/4``, and the centre of mass
  slows down as ``exp(-alpha t)``: the theory, not an earlier output of the
  code; the error is second order in dt.
* The ledger with damping: tests/test_ledger.py runs the ``damped_*`` cases of
  tests/ledger_cases.py (1 % at 0.4 of the stability limit, shrinking with dt,
  the same on 2 and 3 ranks).
* Bitwise the same positions and velocities on 1, 2 and 3 ranks, and across a
  restart on another rank count (``damping_work`` is in the checkpoint).
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from conftest import ROOT, SCRIPTS, run_mpi, run_pmpar
from helpers import make_sim

from pmpar.io import open_run

PAIR = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.01, 0.001]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[initial.region]]
velocity = [{v1}, 0.0]
shape = "box"
min = [0.0, 0.0]
max = [0.001, 0.001]
[[initial.region]]
velocity = [{v2}, 0.0]
shape = "box"
min = [0.009, 0.0]
max = [0.01, 0.001]
[contact]
enabled = false
[run]
steps = 1
dt_safety = {safety}
damping = {alpha}
thermo_every = 1
"""


def _pair(safety: float, zeta: float = 0.1, w0: float = 2.0, vc: float = 0.5):
    """Stretch and centre-of-mass velocity of the damped pair over 6 periods, and theory."""
    probe = make_sim(PAIR.format(v1=0.0, v2=0.0, safety=safety, alpha=0.0))
    m, k = probe.mass_of_mat[0], probe.laws[0].S0
    omega = math.sqrt(2.0 * k / m)  # the bond's relative mode, reduced mass m/2
    alpha = 2.0 * zeta * omega  # damping ratio zeta of that mode
    text = PAIR.format(v1=vc - 0.5 * w0, v2=vc + 0.5 * w0, safety=safety, alpha=alpha)
    sim = make_sim(text)
    st = sim.store
    assert st.n_owned == 2
    n = int(round(6 * 2 * math.pi / omega / sim.dt))
    u = np.empty(n)
    for j in range(n):
        u[j] = st.x[1, 0] - st.x[0, 0] - 0.01  # x_k
        sim.step(want_energy=(j == n - 1))
    sim.compute_forces(want_energy=True)  # the forces at x_n, damping included
    vk = sim.whole_step_velocity()  # the centred v_n
    t = np.arange(n) * sim.dt
    wd = math.sqrt(omega**2 - 0.25 * alpha**2)
    exact = w0 / wd * np.exp(-0.5 * alpha * t) * np.sin(wd * t)
    err = float(np.max(np.abs(u - exact)) / np.max(np.abs(exact)))
    v_com = 0.5 * (vk[0, 0] + vk[1, 0])
    com_err = abs(v_com - vc * math.exp(-alpha * n * sim.dt)) / vc
    return err, com_err, alpha * n * sim.dt


def test_damped_oscillator_decays_as_the_equation_says():
    errs = []
    for safety in (0.2, 0.1):
        err, com_err, at = _pair(safety)
        errs.append(err)
        assert at > 7.0  # the amplitude fell by exp(-at/2) < 3 %: decay really tested
        assert com_err < 1e-3, (safety, com_err)
    assert errs[1] < 5e-3, errs
    assert errs[0] > 3.5 * errs[1], errs  # second order in dt


def test_no_damping_is_the_undamped_leapfrog_bitwise():
    """``damping = 0`` is the plain scheme: the same bits as a deck without the key."""
    a = make_sim(PAIR.format(v1=-1.0, v2=1.0, safety=0.3, alpha=0.0))
    b = make_sim(PAIR.format(v1=-1.0, v2=1.0, safety=0.3, alpha=0.0).replace("damping = 0.0\n", ""))
    for _ in range(50):
        a.step()
        b.step()
    assert np.array_equal(a.store.x, b.store.x)


@pytest.mark.mpi
def test_damped_runs_are_bitwise_the_same_on_1_2_3_ranks(tmp_path):
    deck = tmp_path / "punch.toml"
    text = (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", "steps = 200")
    deck.write_text(text)
    sets = ["--set", "lattice.spacing=0.005", "--set", "run.damping=20000.0",
            "--set", "initial.random_velocity=2.0"]  # fmt: skip
    out = {}
    for n in (1, 2, 3):
        path = tmp_path / f"dump{n}.npz"
        r = run_mpi(n, [str(SCRIPTS / "run_and_dump.py"), str(deck), str(path), *sets])
        assert r.returncode == 0, r.stderr[-3000:]
        out[n] = dict(np.load(path))
    assert int(out[1]["n_broken"]) > 0
    for n in (2, 3):
        for k in ("x", "v", "state"):
            assert np.array_equal(out[1][k], out[n][k]), (n, k)


@pytest.mark.mpi
def test_restart_with_damping_is_bitwise_and_keeps_its_work(tmp_path):
    deck = tmp_path / "punch.toml"
    text = (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", "steps = 300")
    deck.write_text(text)
    sets = ("lattice.spacing=0.005", "run.damping=20000.0", "output.every=100",
            "run.thermo_every=50")  # fmt: skip
    run_pmpar(2, deck, tmp_path / "straight", *sets)
    run_pmpar(2, deck, tmp_path / "cut", *sets, "output.checkpoint_every=150", "run.steps=150")
    args = ["-m", "pmpar", "run", str(deck), "--restart", str(tmp_path / "cut" / "checkpoint.h5"),
            "--quiet"] + [a for s in sets for a in ("--set", s)]  # fmt: skip
    r = run_mpi(3, args)
    assert r.returncode == 0, r.stderr[-3000:]
    with open_run(tmp_path / "straight") as a, open_run(tmp_path / "cut") as b:
        ta, wa = a.series("damping_work")
        tb, wb = b.series("damping_work")
        assert np.array_equal(ta, tb)
        assert wa[-1] > 0.1 * abs(a.series("total")[1][0])  # damping did take energy out
        np.testing.assert_allclose(wb, wa, rtol=1e-9)
    with h5py.File(tmp_path / "straight" / "particles.h5") as fa:
        with h5py.File(tmp_path / "cut" / "particles.h5") as fb:
            pa = fa["particles/all/position/value"][-1]
            pb = fb["particles/all/position/value"][-1]
            assert np.array_equal(pa, pb)
