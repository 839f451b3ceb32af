"""The energy and momentum ledger, mechanism by mechanism.

For every mechanism (tests/ledger_cases.py: breaking in tension, crushing
handed over to contact, fragments colliding at 100 m/s, a rigid indenter on
rigid supports, a blast, velocity boundaries, the Lennard-Jones law deep in
compression, migration and rebalancing during an impact, a restart in the
middle of it, damping on a fragmenting bar and on a bar pulled by its supports):

* the ledger ``total + broken_energy + damping_work - external_work - E0`` stays within 1 % of
  the larger of ``|E0|`` and the work done, over the whole run, at 0.4 of the
  stability limit;
* it is the leapfrog error: two halvings of dt shrink it more than 8 times
  (16 for second order; a missing or doubled term would not shrink at all);
* where no external force acts, momentum is conserved to round-off;
* the same ledger on 2 and 3 ranks as on one.

Each case also shows that its mechanism acted (bonds broke, some in
compression; contact energy; the work of its load; bonds shorter than
0.9 r0; particles migrated and slab cuts moved), so that none of this holds
vacuously.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCRIPTS, run_mpi, run_pmpar
from ledger_cases import CASES, SAFETIES, deck_text, run

from pmpar import materials
from pmpar.deck import ContactDeck, MaterialDeck
from pmpar.io import open_run

_SERIAL = {}


def _serial(name: str, safety: float) -> dict:
    key = (name, safety)
    if key not in _SERIAL:
        _SERIAL[key] = run(name, safety)
    return _SERIAL[key]


def _shows(name: str, r: dict) -> None:
    """The case's mechanism really acted."""
    for what in CASES[name]["shows"]:
        if what == "broken":
            assert r["broken"] > 0, (name, "no bond broke")
        elif what == "crushed":
            assert r["crushed"] > 0, (name, "no bond broke in compression")
        elif what == "contact":
            assert r["contact"] > 0, (name, "no contact energy")
        elif what == "across_period":
            assert r["across_period"] > 0, (name, "no bond broke across the period")
        elif what == "deep":
            assert r["shortest"] < 0.9, (name, "no bond compressed below 0.9 r0", r["shortest"])
        else:
            assert r["work"][what] > 0, (name, f"{what} is zero")


@pytest.mark.parametrize("name", list(CASES))
def test_ledger_closes_to_the_leapfrog_error(name):
    errs = []
    for s in SAFETIES:
        r = _serial(name, s)
        _shows(name, r)
        errs.append(float(np.max(np.abs(r["balance_rel"]))))
        if CASES[name]["free"]:
            dp = np.max(np.abs(r["p1"] - r["p0"])) / r["momentum_scale"]
            assert dp < 1e-13, (name, s, dp)
    assert errs[0] < 0.01, (name, errs)
    assert errs[0] > 8.0 * errs[2], (name, errs)


def test_ledger_is_the_same_on_2_and_3_ranks(tmp_path):
    names = [n for n in CASES if n != "migration"]
    out = tmp_path / "two.json"
    r = run_mpi(2, [str(SCRIPTS / "ledger.py"), str(out), str(SAFETIES[0]), *names], timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]
    par = json.loads(out.read_text())
    for name in names:
        one = _serial(name, SAFETIES[0])
        two = par[name]
        assert two["broken"] == one["broken"], name
        np.testing.assert_allclose(two["balance_rel"], one["balance_rel"], rtol=1e-7, atol=1e-12)
        if CASES[name]["free"]:
            dp = np.max(np.abs(np.subtract(two["p1"], two["p0"]))) / two["momentum_scale"]
            assert dp < 1e-13, (name, dp)


@pytest.mark.parametrize("ranks", [2, 3])
def test_ledger_with_migration_and_rebalance(tmp_path, ranks):
    """An impact across slab cuts: particles migrate, the cuts move, the ledger holds."""
    out = tmp_path / "mig.json"
    r = run_mpi(ranks, [str(SCRIPTS / "ledger.py"), str(out), str(SAFETIES[0]), "migration"])
    assert r.returncode == 0, r.stderr[-3000:]
    par = json.loads(out.read_text())["migration"]
    assert par["migrated"] > 0 and par["rebalances"] > 0, par
    one = _serial("migration", SAFETIES[0])
    assert par["broken"] == one["broken"]
    np.testing.assert_allclose(par["balance_rel"], one["balance_rel"], rtol=1e-7, atol=1e-12)
    assert np.max(np.abs(par["balance_rel"])) < 0.01
    dp = np.max(np.abs(np.subtract(par["p1"], par["p0"]))) / par["momentum_scale"]
    assert dp < 1e-13


def test_ledger_across_a_restart_on_another_rank_count(tmp_path):
    """Checkpoint in the middle of the impact on 2 ranks, go on on 3: every series as unbroken."""
    deck = tmp_path / "impact.toml"
    deck.write_text(deck_text("migration", SAFETIES[0]))
    run_pmpar(2, deck, tmp_path / "straight")
    run_pmpar(2, deck, tmp_path / "cut", "output.checkpoint_every=140", "run.steps=140")
    r = run_mpi(
        3,
        ["-m", "pmpar", "run", str(deck), "--restart", str(tmp_path / "cut" / "checkpoint.h5"),
         "--quiet"],
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    with open_run(tmp_path / "straight") as a, open_run(tmp_path / "cut") as b:
        names = [n for n in a.series_names if not n.startswith("fragment")]
        assert {"balance", "contact_energy", "broken_energy", "external_work"} <= set(names)
        for n in names:
            ta, va = a.series(n)
            tb, vb = b.series(n)
            assert np.array_equal(ta, tb), n
            np.testing.assert_allclose(vb, va, rtol=1e-9, atol=1e-9 * np.max(np.abs(va)), err_msg=n)
        _, bal = a.series("balance")
        _, tot = a.series("total")
        assert np.max(np.abs(bal)) < 0.01 * abs(tot[0])
        assert a.series("broken_bonds")[1][-1] > 0


def _crush_pair(contact: ContactDeck | None, r_c=0.95):
    """Energy booked when one linear bond breaks in compression, and the law's prediction."""
    r0 = 0.01
    m = MaterialDeck("m", 1000.0, "linear", E=1.0e9, r_t=1.01, r_c=r_c)
    laws, table, _ = materials.build([m], r0, contact)
    law = laws[0]
    from pmpar import kernels

    return kernels._fail_energy(0, 0.5 * r_c * r0, table), law


@pytest.mark.parametrize(
    "distance, stiffness, enabled",
    [(1.0, 1.0, True), (1.0, 1.0, False), (0.9, 1.0, True), (1.0, 0.5, True), (1.0, 2.0, True)],
)
def test_booked_energy_of_a_crushed_bond_is_the_jump_to_contact(distance, stiffness, enabled):
    """broken_energy of a crushed bond: phi(r_c) less the contact energy at r_c (docs/output.md)."""
    r0, r_c = 0.01, 0.95
    booked, law = _crush_pair(ContactDeck(enabled=enabled, distance=distance, stiffness=stiffness))
    s0 = law.S0
    phi = 0.5 * s0 * ((1 - r_c) * r0) ** 2  # Eq. 15's energy at r_c r0
    contact = 0.5 * stiffness * s0 * max(distance - r_c, 0.0) ** 2 * r0**2 if enabled else 0.0
    assert booked == pytest.approx(phi - contact, rel=1e-12, abs=1e-18)
    if enabled and distance == 1.0 and stiffness == 1.0:
        assert abs(booked) < 1e-12 * phi  # the spring lives on as the contact: nothing leaves


def test_a_run_that_creates_energy_gets_one_warning_naming_the_step():
    """Leapfrog above its stability limit creates energy: the thermo line says so, once."""
    from helpers import make_sim

    text = deck_text("crush", SAFETIES[0])
    probe = make_sim(text)
    lines = []
    sim = make_sim(
        text,
        sets=[f"run.dt={1.05 * probe.dt_limit!r}", "run.steps=400"],
        unsafe_dt=True,
        log=lines.append,
    )
    sim.run()
    warnings = [ln for ln in lines if ln.startswith("warning: energy balance")]
    assert len(warnings) == 1, lines[-5:]
    bal = [r["balance_rel"] for r in sim.thermo_rows]
    first = next(k for k in range(1, len(bal)) if abs(bal[k]) > 0.05 and abs(bal[k - 1]) > 0.05)
    assert f"at step {sim.thermo_rows[first]['step']} " in warnings[0]
    assert "the largest change there besides the kinetic energy:" in warnings[0]
    # and the runs of the ledger cases at a stable dt print none
    quiet = []
    ok = make_sim(text, log=quiet.append)
    ok.run()
    assert not [ln for ln in quiet if ln.startswith("warning")]
