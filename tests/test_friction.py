"""Coulomb friction between unbonded particles (``contact.friction``, pmpar.friction).

Against theory (numbers written out here, not taken from the code):

* a pair pressed together by a constant force ``F`` and sliding: the relative
  tangential speed ``u`` follows the regularised law's solution, a linear
  deceleration at ``mu F / M`` (``M = m_eff`` for two free particles, ``m``
  against a held one) down to ``v_reg = mu F / (gamma_t m_eff)``, then
  ``exp(-gamma_t (m_eff / M) t)``; second order in dt; the friction takes out
  exactly the kinetic energy of the relative motion, ``M u0^2 / 2``; momentum
  to round-off;
* two held particles sliding past each other at a constant speed: at every
  step ``|F_t| = mu F_n`` (``F_n = k (d_c - r)`` from the positions), or the
  dashpot ``gamma_t m_eff |v_t|`` below ``v_reg``, against the sliding, the
  two ends' forces exactly opposite, and the supports' work is the friction's
  plus the contact energy (the ledger);
* the step limit of the dashpot branch (:func:`pmpar.friction.dt_limit`) on a
  confined rubble in full contact: bounded at 0.95 of it, growing at 1.1; the
  automatic step follows it; the default rate leaves the lattice's limit.

Against other runs: ``friction = 0`` is the frictionless run bitwise; the same
bits on 1, 2 and 3 ranks (also across a periodic boundary); a restart on
another rank count continues bitwise; a checkpoint of format 4 (before
friction) is still read.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from conftest import SCRIPTS, run_mpi, run_pmpar
from helpers import make_sim
from ledger_cases import deck_text

from pmpar import kernels
from pmpar.errors import StabilityError
from pmpar.io import open_run

MU = 0.5
BETA = 0.25  # the default contact.friction_rate

#: two particles of a one-row triangular lattice (x = 0 and x = r0); their bond is
#: broken by the tests, which place them where they want them
PAIR = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.015, 0.005]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.5
{extra}
[contact]
friction = 0.5
[run]
steps = 1
dt_safety = {safety}
thermo_every = 1
"""
HOLD_A = (
    '[[boundary]]\nkind = "fixed"\nshape = "box"\nmin = [-0.001, -0.001]\nmax = [0.005, 0.005]\n'
)
MOVE_B = (
    '[[boundary]]\nkind = "velocity"\nvelocity = [0.0, {V!r}]\nshape = "box"\n'
    "min = [0.005, -0.001]\nmax = [0.016, 0.005]\n"
)


class Push:
    """A constant force ``F`` [N] along x pressing particle 0 onto particle 1 (test-only load)."""

    def __init__(self, F):
        self.F = F

    def apply(self, sim):
        st = sim.store
        for i in range(st.n_owned):
            sim.f[i, 0] += self.F if st.gid[i] == 0 else -self.F

    def after_integrate(self, sim):
        pass

    def measure(self, sim):
        return {}

    def observables(self):
        return []


def _pair(extra: str, safety: float, eps: float):
    """The pair unbonded, particle 1 at ``(1 - eps) r0`` from particle 0 along x."""
    sim = make_sim(PAIR.format(extra=extra, safety=safety))
    st = sim.store
    assert st.n_owned == 2
    st.state[st.state == kernels.INTACT] = kernels.BROKEN
    a, b = np.argsort(st.gid)
    st.x[b] = st.x[a] + np.array([(1.0 - eps) * sim.lattice.r0, 0.0])
    k = sim.law_table[0, kernels._S0]  # contact.stiffness = 1: k = S0
    m = sim.mass_of_mat[0]
    return sim, a, b, k, m


def _steps(sim, n):
    """Step by step: (whole-step velocities, positions, forces, thermo row) at each step."""
    out = []
    for k in range(n + 1):
        pe = sim.compute_forces(want_energy=True)
        vk = sim.whole_step_velocity()
        rec = (vk, sim.store.x[:2].copy(), sim.f.copy(), sim.time)
        ke = sim.integrate(advance=k < n)
        out.append(rec + (sim.totals(ke, pe),))
    return out


def _sliding_pair(safety: float, u0_over_reg: float, held: bool) -> dict:
    eps = 1e-7  # overlap [r0]: the pair slides 1e-5 r0 at most, its normal stays put
    sim, a, b, k, m = _pair(HOLD_A if held else "", safety, eps)
    st = sim.store
    F = k * eps * sim.lattice.r0  # the contact's force at the overlap: the pair rests along x
    meff = 0.5 * m
    gamma = BETA * math.sqrt(k / meff)
    v_reg = MU * F / (gamma * meff)
    u0 = u0_over_reg * v_reg
    M = m if held else meff
    if held:
        st.v[a], st.v[b] = 0.0, (0.0, u0)
    else:
        st.v[a], st.v[b] = (0.0, -0.5 * u0), (0.0, 0.5 * u0)
    sim.loads.append(Push(F))
    p0 = m * st.v[:2].sum(axis=0)
    n = int(round(40.0 / gamma / sim.dt))
    recs = _steps(sim, n)
    t = np.array([r[3] for r in recs])
    u = np.array([r[0][b, 1] - r[0][a, 1] for r in recs])
    # the law's solution: Coulomb down to v_reg, then the dashpot (rate gamma m_eff / M)
    acc, rate = MU * F / M, gamma * meff / M
    if u0 > v_reg:
        t1 = (u0 - v_reg) / acc
        exact = np.where(t < t1, u0 - acc * t, v_reg * np.exp(-rate * (t - t1)))
    else:
        t1 = 0.0
        exact = u0 * np.exp(-rate * t)
    coulomb = t < t1
    slope = np.diff(u)[coulomb[1:]] / sim.dt
    return {
        "err": float(np.max(np.abs(u - exact)) / u0),
        "slope": slope / -acc,
        "dp": np.abs(m * recs[-1][0][:2].sum(axis=0) - p0).max() / (m * u0),
        "fw": recs[-1][4]["friction_work"] / (0.5 * M * u0 * u0),
        "fw_series": np.array([r[4]["friction_work"] for r in recs]),
        "steps": n,
    }


@pytest.mark.parametrize("held", [False, True], ids=["free-pair", "on-a-held-one"])
@pytest.mark.parametrize("u0_over_reg", [3.0, 0.5], ids=["sliding", "regularised"])
def test_a_pressed_pair_slides_and_stops_as_the_law_says(held, u0_over_reg):
    runs = [_sliding_pair(s, u0_over_reg, held) for s in (0.4, 0.2, 0.1)]
    errs = [r["err"] for r in runs]
    assert errs[0] < 2e-3, errs
    assert errs[0] > 6.0 * errs[2], errs  # second order (16 x): the pair's term is implicit
    for r in runs:
        if u0_over_reg > 1.0:  # the Coulomb phase: deceleration mu F / M, an impulse mu F dt a step
            assert len(r["slope"]) > 10
            np.testing.assert_allclose(r["slope"], 1.0, rtol=1e-4)
        if not held:
            assert r["dp"] < 1e-12, r["dp"]  # equal and opposite, to round-off
        # friction takes out the kinetic energy of the relative motion, and never gives back
        assert abs(r["fw"] - 1.0) < 4e-3, r["fw"]
        assert np.all(np.diff(r["fw_series"]) >= 0.0)
    assert abs(runs[2]["fw"] - 1.0) < 0.1 * abs(runs[0]["fw"] - 1.0) + 1e-5


def _held_sliding(V_over_reg: float, steps: int = 300):
    """Particle 0 fixed, particle 1 driven past it at V along y: the forces at every step."""
    eps = 1e-5
    probe = _pair("", 0.4, eps)
    _, _, _, k, m = probe
    meff = 0.5 * m
    gamma = BETA * math.sqrt(k / meff)
    F0 = k * eps * 0.01
    V = V_over_reg * MU * F0 / (gamma * meff)
    sim, a, b, k, m = _pair(HOLD_A + MOVE_B.format(V=float(V)), 0.4, eps)
    return sim, a, b, k, meff, gamma, V, _steps(sim, steps)


@pytest.mark.parametrize("V_over_reg", [4.0, 0.3])
def test_two_held_particles_sliding_at_constant_speed(V_over_reg):
    sim, a, b, k, meff, gamma, V, recs = _held_sliding(V_over_reg)
    d_c = sim.contact_distance
    branches = {"coulomb": 0, "dashpot": 0}
    for vk, x, f, _, _ in recs:
        d = x[a] - x[b]
        r = np.linalg.norm(d)
        if r >= d_c:
            continue
        n = d / r
        fn = k * (d_c - r)  # the contact's normal force from the positions
        assert f[a] @ n == pytest.approx(fn, rel=1e-9)
        ft = f[a] - (f[a] @ n) * n
        vrel = vk[a] - vk[b]
        vt = vrel - (vrel @ n) * n
        assert np.all(f[b] == -f[a])  # equal and opposite, bitwise
        assert ft @ vt < 0.0  # against the sliding
        coulomb = MU * fn < gamma * meff * np.linalg.norm(vt)
        branches["coulomb" if coulomb else "dashpot"] += 1
        want = MU * fn if coulomb else gamma * meff * np.linalg.norm(vt)
        assert np.linalg.norm(ft) == pytest.approx(want, rel=1e-9)
    if V_over_reg > 1.0:
        assert branches == {"coulomb": branches["coulomb"], "dashpot": 0}
        assert branches["coulomb"] > 100
    else:
        assert branches["dashpot"] > 100, branches
    # the ledger: the supports' work is what friction took out plus the contact energy
    last = recs[-1][4]
    assert last["friction_work"] > 0.0
    assert abs(last["balance"]) < 1e-3 * last["friction_work"], last


#: a confined rubble: every bond broken (by the test), the body squeezed by 1 % inside
#: its fixed frame, every neighbour pair in contact and sliding slowly (dashpot branch)
RUBBLE = """
[lattice]
kind = "{kind}"
spacing = 0.01
size = {size}
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.5
{frame}
[initial]
random_velocity = 1.0e-3
seed = 2
[contact]
friction = 0.5
friction_rate = {rate}
[run]
steps = {steps}
dt = {dt}
thermo_every = 25
"""


def _frame(kind: str) -> tuple[str, str]:
    L = (0.2, 0.18) if kind == "triangular" else (0.08, 0.08, 0.08)
    t = 0.012  # 1-2 layers
    boxes = []
    for ax in range(len(L)):
        for lo_side in (True, False):
            lo = [0.0] * len(L)
            hi = list(L)
            if lo_side:
                hi[ax] = t
            else:
                lo[ax] = L[ax] - t
            boxes.append(f'[[boundary]]\nkind = "fixed"\nshape = "box"\nmin = {lo}\nmax = {hi}\n')
    return str(list(L)), "".join(boxes)


def _rubble(kind: str, rate: float, dt, steps: int = 600, **kw):
    size, frame = _frame(kind)
    text = RUBBLE.format(kind=kind, size=size, frame=frame, rate=rate, dt=dt, steps=steps)
    return make_sim(text, **kw)


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_the_dashpot_step_limit_is_where_it_is(kind):
    rate = 2.0  # a stiff dashpot: its limit is below the lattice's (0.43 and 0.2 of it)
    probe = _rubble(kind, rate, '"auto"', steps=1)
    lim = probe.dt_limit_friction
    assert lim < 0.5 * probe.dt_limit_lattice
    assert probe.dt_limit == lim and probe.dt == pytest.approx(0.5 * lim)  # dt = "auto" follows
    with pytest.raises(StabilityError, match="friction_rate"):
        _rubble(kind, rate, repr(1.1 * lim), steps=1)
    grow = {}
    for frac in (0.95, 1.1):
        sim = _rubble(kind, rate, repr(frac * lim), unsafe_dt=True)
        st = sim.store
        n = st.n_owned
        st.state[st.state == kernels.INTACT] = kernels.BROKEN
        c = st.x[:n].mean(axis=0)
        st.x[:n] = c + 0.99 * (st.x[:n] - c)
        sim.run()
        ke = np.array([r["kinetic"] for r in sim.thermo_rows])
        grow[frac] = ke.max() / ke[0]
        if frac < 1.0:
            assert sim.thermo_rows[-1]["friction_work"] > 0.5 * ke[0]
    assert grow[0.95] <= 1.0 + 1e-9, grow  # friction only took energy out
    assert grow[1.1] > 100.0, grow


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_the_default_rate_leaves_the_lattice_step(kind):
    sim = _rubble(kind, BETA, '"auto"', steps=1)
    # the limit of module pmpar.friction: 2 / (gamma (lambda_t / 2 - 1)), gamma = beta sqrt(2 k / m)
    k = sim.law_table[0, kernels._S0]
    m = sim.mass_of_mat[0]
    lam_t = 6.0 if kind == "triangular" else 12.25
    want = 2.0 / (BETA * math.sqrt(2.0 * k / m) * (lam_t / 2.0 - 1.0))
    assert sim.dt_limit_friction == pytest.approx(want, rel=1e-3)
    ratio = sim.dt_limit_friction / sim.dt_limit_lattice
    assert ratio > 1.5, ratio  # 3.46 and 1.56
    assert sim.dt_limit == sim.dt_limit_lattice


def test_no_friction_is_the_frictionless_run_bitwise():
    text = deck_text("friction_oblique", 0.4)
    assert "friction = 0.5" in text
    runs = {}
    for label, t in (
        ("absent", text.replace("friction = 0.5\n", "")),
        ("zero", text.replace("friction = 0.5\n", "friction = 0.0\nfriction_rate = 3.0\n")),
        ("on", text),
    ):
        sim = make_sim(t, ["run.steps=120"])
        sim.run()
        runs[label] = (sim.store.x.copy(), sim.store.v.copy(), sim.thermo_rows[-1])
    assert np.array_equal(runs["absent"][0], runs["zero"][0])
    assert np.array_equal(runs["absent"][1], runs["zero"][1])
    assert runs["zero"][2]["friction_work"] == 0.0
    assert runs["on"][2]["friction_work"] > 0.0
    assert not np.array_equal(runs["absent"][1], runs["on"][1])


@pytest.mark.mpi
def test_friction_is_bitwise_the_same_on_1_2_3_ranks(tmp_path):
    """The oblique impact with slabs across the interface, and periodic along it (slabs in y).

    Along the period the interface runs across the periodic boundary, so some of its
    pairs are nearest images.
    """
    text = deck_text("friction_oblique", 0.4)
    decks = {
        "slabs-along-x": text,
        "periodic-x": text.replace("\n[run]", '\nperiodic = ["x"]\n[run]'),
    }
    args = []
    for name, t in decks.items():
        (tmp_path / f"{name}.toml").write_text(t)
        args += [str(tmp_path / f"{name}.toml"), str(tmp_path / f"{name}-{{n}}.npz")]
    for n in (1, 2, 3):
        r = run_mpi(n, [str(SCRIPTS / "run_and_dump.py")] + [a.format(n=n) for a in args])
        assert r.returncode == 0, r.stderr[-3000:]
    for name in decks:
        out = {n: dict(np.load(tmp_path / f"{name}-{n}.npz")) for n in (1, 2, 3)}
        assert int(out[1]["n_broken"]) > 100, name
        for n in (2, 3):
            for key in ("x", "v", "state"):
                assert np.array_equal(out[1][key], out[n][key]), (name, n, key)
        # the blocks slid on each other: their tangential velocities (30 m/s) came closer
        v, x0 = out[1]["v"], out[1]["x0"]
        low = x0[:, 1] < 0.07
        assert v[low, 0].mean() < 25.0 and v[~low, 0].mean() > -25.0, name


@pytest.mark.mpi
def test_restart_with_friction_is_bitwise_and_keeps_its_work(tmp_path):
    deck = tmp_path / "oblique.toml"
    deck.write_text(deck_text("friction_oblique", 0.4))
    sets = ("output.every=60", "run.thermo_every=20")
    run_pmpar(2, deck, tmp_path / "straight", *sets)
    run_pmpar(2, deck, tmp_path / "cut", *sets, "output.checkpoint_every=120", "run.steps=120")
    args = ["-m", "pmpar", "run", str(deck), "--restart", str(tmp_path / "cut" / "checkpoint.h5"),
            "--quiet"] + [a for s in sets for a in ("--set", s)]  # fmt: skip
    r = run_mpi(3, args)
    assert r.returncode == 0, r.stderr[-3000:]
    with open_run(tmp_path / "straight") as a, open_run(tmp_path / "cut") as b:
        ta, wa = a.series("friction_work")
        tb, wb = b.series("friction_work")
        assert np.array_equal(ta, tb)
        assert wa[len(wa) // 2] > 0.0 and wa[-1] > 0.2 * a.series("total")[1][0]
        np.testing.assert_allclose(wb, wa, rtol=1e-9)
        _, bal = b.series("balance")
        assert np.max(np.abs(bal)) < 0.01 * a.series("total")[1][0]
    with h5py.File(tmp_path / "straight" / "particles.h5") as fa:
        with h5py.File(tmp_path / "cut" / "particles.h5") as fb:
            for k in ("position", "velocity"):
                va = fa[f"particles/all/{k}/value"][()]
                assert np.array_equal(va, fb[f"particles/all/{k}/value"][()]), k


def test_a_checkpoint_of_format_4_is_still_read(tmp_path, capsys, monkeypatch):
    """Written before friction existed (no friction_work): continued as if it had 0."""
    import sys

    from pmpar.cli import main

    monkeypatch.setattr(sys, "excepthook", sys.excepthook)  # (pmpar run installs its own)
    deck = tmp_path / "oblique.toml"
    text = deck_text("friction_oblique", 0.4).replace("friction = 0.5\n", "")
    deck.write_text(text)
    out = tmp_path / "run"
    sets = ["--set", "run.steps=60", "--set", "output.checkpoint_every=30", "--quiet"]
    assert main(["run", str(deck), "-o", str(out), *sets]) == 0
    with h5py.File(out / "checkpoint.h5", "r+") as f:
        assert f.attrs["format_version"] == 5 and f.attrs["friction_work"] == 0.0
        f.attrs["format_version"] = 4
        del f.attrs["friction_work"]
    more = ["--set", "run.steps=90", "--set", "output.checkpoint_every=30", "--quiet"]
    assert main(["run", str(deck), "--restart", str(out / "checkpoint.h5"), *more]) == 0
    with h5py.File(out / "checkpoint.h5", "r+") as f:
        assert f.attrs["format_version"] == 5 and int(f.attrs["step"]) == 90
        f.attrs["format_version"] = 3
    assert main(["run", str(deck), "--restart", str(out / "checkpoint.h5"), *more]) == 2
    assert "checkpoint format 3" in capsys.readouterr().err
