"""Loads against theory: blast impulse (Eq. 21), indenter momentum, exposed faces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import run_pmpar
from helpers import make_sim

from pmpar.io import open_run
from pmpar.loads.blast import impulse, pressure

PLATE = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.2, 0.3]
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 1.0e9
r_t = 1.5
{extra}
[run]
steps = 1
thermo_every = 1
"""

BLAST = """
[[load]]
kind = "blast"
face = "xmin"
P0 = 2.0e6
td = 2.0e-4
negative_phase = {neg}
"""


def test_eq21_pressure_and_its_integral():
    P0, td = 3.0, 2.0
    t = np.linspace(0, 10, 20001)
    p = pressure(t, P0, td)
    assert p[0] == P0 and abs(pressure(td, P0, td)) < 1e-15  # zero crossing at td
    num = np.concatenate([[0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])
    np.testing.assert_allclose(num, impulse(t, P0, td), atol=1e-6)
    assert impulse(td, P0, td) == pytest.approx(P0 * td / math.e)  # positive-phase impulse
    assert impulse(1e3, P0, td) == pytest.approx(0.0, abs=1e-100)
    assert impulse(10 * td, P0, td, negative_phase=False) == pytest.approx(P0 * td / math.e)


@pytest.mark.parametrize("neg", ["true", "false"])
def test_blast_delivers_the_impulse_of_eq21(neg):
    sim = make_sim(PLATE.format(extra=BLAST.format(neg=neg)))
    blast = sim.loads[0]
    lat = sim.lattice
    h = lat.r0 * math.sqrt(3) / 2
    n_rows = int(lat.n_planes[1])
    # one loaded particle per lattice row, each with area h * thickness
    assert blast.loaded_area == pytest.approx(n_rows * h * lat.thickness)
    m = sim.mass_of_mat[0]
    n = int(round(3e-4 / sim.dt))
    for _ in range(n):
        sim.step()
    p = m * sim.store.v[:, 0].sum()  # momentum at t_{n-1/2}
    t_half = (n - 0.5) * sim.dt
    want = blast.loaded_area * impulse(t_half, 2.0e6, 2.0e-4, neg == "true")
    assert p == pytest.approx(want, rel=2e-3)
    assert abs(sim.store.v[:, 1].sum()) * m < 1e-9 * abs(want)


def test_exposed_face_ignores_holes_behind_it_and_follows_the_surface():
    hole = """
[[region]]
material = "m"
shape = "all"
[[region]]
material = "void"
shape = "box"
min = [0.0, 0.1]
max = [0.05, 0.2]
""" + BLAST.format(neg="true")
    sim = make_sim(PLATE.format(extra=hole))
    st = sim.store
    sim.step()  # the blast finds the face at x_0
    face = np.zeros(st.n_owned, dtype=bool)
    face[sim.loads[0].rows_now] = True
    # one face particle per row; rows crossing the notch start at x > 0.05
    y = np.round(st.x0[face, 1], 9)
    assert len(np.unique(y)) == face.sum() == int(sim.lattice.n_planes[1])
    notch = (st.x0[face, 1] > 0.1) & (st.x0[face, 1] < 0.2)
    assert np.all(st.x0[face][notch, 0] > 0.05) and np.all(st.x0[face][~notch, 0] < 0.006)


INDENTER = """
[[load]]
kind = "indenter"
shape = "circle"
radius = 0.03
position = [0.1, 0.325]
velocity = [0.0, -20.0]
mass = 0.5
"""


def test_indenter_and_body_conserve_momentum_and_the_indenter_slows():
    sim = make_sim(PLATE.format(extra=INDENTER))
    ind = sim.loads[0]
    m = sim.mass_of_mat[0]
    p0 = ind.M * ind.V.copy()
    n = int(round(4e-4 / sim.dt))
    contacts = 0
    for _ in range(n):
        sim.step()
        contacts = max(contacts, ind.n_contacts)
    assert contacts >= 2
    p_body = m * sim.store.v.sum(axis=0)
    p_ind = ind.M * ind.V
    np.testing.assert_allclose(p_body + p_ind, p0, atol=1e-9 * abs(p0[1]))
    assert -20.0 < ind.V[1] < 0  # slowed down by the plate
    assert p_body[1] < 0


def test_support_holds_a_plate_dropped_on_it():
    sup = """
[[load]]
kind = "support"
shape = "circle"
radius = 0.02
position = [0.1, -0.0195]
[initial]
velocity = [0.0, -1.0]
"""
    sim = make_sim(PLATE.format(extra=sup))
    n = int(round(2e-3 / sim.dt))
    for _ in range(n):
        sim.step()
    # the plate came down, was stopped and pushed back by the support
    assert sim.store.v[:, 1].mean() > -0.5
    assert np.min(sim.store.x[: sim.store.n_owned, 1]) > -0.003


PULVERISE = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.3, 0.1]
[[material]]
name = "weak"
density = 2000.0
law = "linear"
E = 1.0e9
r_t = 1.0005          # 0.05 % stretch: tensile strength 0.5 MPa
r_c = 0.999           # 0.1 % crush
[[load]]
kind = "blast"
name = "blast"
face = "xmin"
P0 = 2.0e7            # 40 times the strength
td = 2.0e-4
[run]
t_end = 2.0e-4
thermo_every = 10
[output]
every = 0
"""


def test_a_pulverised_face_still_takes_the_whole_impulse_on_1_2_3_ranks(tmp_path):
    """Rubble keeps being pushed: momentum at td = P0 td / e x loaded area (1 %), bitwise 1/2/3."""
    deck = tmp_path / "pulverise.toml"
    deck.write_text(PULVERISE)
    x = {}
    for n in (1, 2, 3):
        run_pmpar(n, deck, tmp_path / f"r{n}")
        with open_run(tmp_path / f"r{n}") as r:
            x[n] = r.position(-1)
            v = r.velocity(-1)
            m = r.mass
            t_end = r.times[-1]
            fd0 = r.fracture_density(-1)[r.position(0)[:, 0] < 0.001]
            _, area = r.series("blast_loaded_area")
            _, jp = r.series("blast_impulse_positive")
            _, bal = r.series("balance")
            _, work = r.series("blast_work")
        p = float(np.sum(m * v[:, 0]))
        want = area[0] * impulse(t_end, 2.0e7, 2.0e-4)
        assert p == pytest.approx(want, rel=0.01), (n, p, want)
        assert jp[-1] == pytest.approx(want, rel=1e-3)
        assert np.all(area == area[0]) and area[0] > 0  # every line keeps a front
        assert np.mean(fd0 >= 0.5) > 0.9  # the face has pulverised
        assert np.max(np.abs(bal)) < 0.01 * work[-1]
    assert np.array_equal(x[1], x[2]) and np.array_equal(x[1], x[3])


# ---------------------------------------------------------------------------
# the same loads on bodies that break


BREAKING = """
[lattice]
kind = "triangular"
spacing = 0.01
size = {size}
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 1.0e9
r_t = {r_t}
r_c = {r_c}
{extra}
[run]
steps = 1
dt_safety = 0.4
thermo_every = 1
"""


def test_blast_on_a_face_it_pulverises_delivers_the_impulse_of_the_whole_face():
    """Eq. 21 on the face of a free block whose face particles lose all their bonds.

    At every step every lattice row has a front (the particle nearest the
    charge, bonded or not), so the force is P(t) x the tributary area x all
    rows (docs/deck.md): the body's momentum is the impulse of Eq. 21 on the
    whole face, summed here from Eq. 21, although the face crumbles; and the
    energy ledger closes with the blast's work.
    """
    P0, td = 3.0e7, 2.0e-4
    blast = BLAST.format(neg="true").replace("P0 = 2.0e6", f"P0 = {P0}")
    sim = make_sim(BREAKING.format(size="[0.1, 0.1]", r_t=1.002, r_c=0.995, extra=blast))
    name = sim.loads[0].name
    st = sim.store
    lat = sim.lattice
    n = st.n_owned
    # the exposed face: in every row (lattice line along x) the particle of smallest x
    row = np.round(st.x0[:n, 1] / (1e-3 * lat.r0)).astype(np.int64)
    face_gid = np.array([st.gid[:n][row == r][np.argmin(st.x0[:n, 0][row == r])]
                         for r in np.unique(row)])  # fmt: skip
    area = math.sqrt(3) / 2 * lat.r0 * lat.thickness
    m = sim.mass_of_mat[0]
    dt = sim.dt
    steps = int(round(3e-4 / dt))
    impulse = 0.0
    attached_counts = []
    rows = []
    for k in range(steps):
        face = np.isin(st.gid[: st.n_owned], face_gid)
        attached_counts.append(int(np.count_nonzero(np.any(st.state[face] == 1, axis=1))))
        want = pressure(k * dt, P0, td) * area * len(face_gid)  # [N], along +x
        ke, pe = sim.step(want_energy=True)
        rows.append(sim.totals(ke, pe))
        impulse += (0.5 if k == 0 else 1.0) * dt * want  # p_{k+1/2} = dt (F_0/2 + ... + F_k)
        p = m * st.v[: st.n_owned].sum(axis=0)
        assert p[0] == pytest.approx(impulse, rel=1e-9), k
        assert abs(p[1]) < 1e-9 * abs(impulse)
    assert attached_counts[0] == len(face_gid) == int(lat.n_planes[1])
    # the face crumbled while the pressure was still on, and the load followed it
    assert min(attached_counts) < 0.5 * len(face_gid)
    # the ledger: kinetic + potential + broken - blast work - E0, at the leapfrog error
    work = max(abs(r[f"{name}_work"]) for r in rows)
    assert rows[-1]["broken_bonds"] > 50 and work > 0
    assert max(abs(r["balance"]) for r in rows) < 0.01 * work


def test_indenter_breaking_a_free_plate_conserves_momentum_and_energy():
    """A rigid indenter smashes a free plate: bonds break, pieces fly.

    The momentum of plate and indenter is that of the indenter at the start;
    the energy of everything (plate, broken bonds, the indenter's kinetic energy
    and its contact potential K delta^3 / 3 computed here from the positions)
    is conserved to the leapfrog error, and so the indenter's work on the plate
    is what it lost less what its contact holds.
    """
    extra = INDENTER.replace("velocity = [0.0, -20.0]", "velocity = [0.0, -40.0]")
    sim = make_sim(BREAKING.format(size="[0.2, 0.06]", r_t=1.003, r_c=0.99, extra=extra)
                   .replace("position = [0.1, 0.325]", "position = [0.1, 0.0905]"))  # fmt: skip
    ind = sim.loads[0]
    st = sim.store
    m = sim.mass_of_mat[0]
    p0 = ind.M * ind.V.copy()
    e_ind0 = 0.5 * ind.M * float(ind.V @ ind.V)
    dt = sim.dt
    steps = int(round(6e-4 / dt))
    ledger, closure, touched = [], [], 0
    work = f"{ind.name}_work"
    for _ in range(steps):
        pe = sim.compute_forces(want_energy=True)
        x = st.x[: st.n_owned]
        r = np.sqrt(np.sum((x - ind.X) ** 2, axis=1))
        delta = np.maximum(ind.R - r, 0.0)
        u_contact = ind.K * float(np.sum(delta**3)) / 3.0
        touched = max(touched, int(np.count_nonzero(delta > 0)))
        e_ind = 0.5 * ind.M * float(ind.Vk @ ind.Vk)
        ke = sim.integrate(True)
        row = sim.totals(ke, pe)
        ledger.append(row)
        closure.append(row["total"] + row["broken_energy"] + e_ind + u_contact)
        p = m * st.v[: st.n_owned].sum(axis=0) + ind.M * ind.V  # both at k + 1/2
        np.testing.assert_allclose(p, p0, rtol=0, atol=1e-9 * abs(p0[1]))
        # the work on the plate: what the indenter lost less what its contact holds
        assert row[work] == pytest.approx(e_ind0 - e_ind - u_contact, abs=0.01 * e_ind0)
    assert touched > 3 and ledger[-1]["broken_bonds"] > 50
    assert 0.2 * e_ind0 < ledger[-1][work]  # a large share of its energy went in
    drift = np.abs(np.array(closure) - closure[0])
    assert drift.max() < 0.01 * e_ind0, drift.max() / e_ind0
    assert max(abs(r["balance"]) for r in ledger) < 0.01 * e_ind0


def test_rigid_contacts_are_the_numpy_expression():
    # the compiled contact pass does the scalar operations of the numpy
    # expression it replaced (nearest image, masked axes, K delta^2 along x - X),
    # the squared distance summed in axis order
    from pmpar.loads.rigid import rigid_contacts

    rng = np.random.default_rng(3)
    for d, mask, per in (
        (2, [True, True], [0.0, 0.0]),
        (3, [True, True, True], [0.0, 0.0, 0.0]),
        (3, [True, False, True], [0.0, 0.0, 0.0]),  # a cylinder along y
        (3, [True, True, True], [0.0, 0.0, 1.0]),  # periodic along z
    ):
        x = rng.uniform(-1.0, 1.0, size=(4000, d))
        X = rng.uniform(-0.3, 0.3, size=d)
        R, K, n = 0.4, 3.0e7, 3500
        mask, per = np.array(mask), np.array(per)
        a = x[:n] - X
        for c in range(d):
            if per[c] > 0:
                a[:, c] -= per[c] * np.rint(a[:, c] / per[c])
        a[:, ~mask] = 0.0
        r2 = np.zeros(n)
        for c in range(d):  # in axis order
            r2 += a[:, c] * a[:, c]
        want = np.nonzero(r2 < R * R)[0]
        r = np.sqrt(r2[want])
        delta = R - r
        fv_want = (K * delta * delta / np.where(r > 0, r, 1.0))[:, None] * a[want]
        f0 = rng.normal(size=x.shape)
        f_want = f0.copy()
        f_want[want] += fv_want
        f = f0.copy()
        rows, fv = np.empty(4000, dtype=np.int64), np.empty((4000, d))
        m = rigid_contacts(x, np.arange(n), n, X, R, K, mask, per, f, rows, fv, True)
        assert m == len(want) > 50
        assert np.array_equal(rows[:m], want), (d, mask, per)
        assert np.array_equal(fv[:m], fv_want), (d, mask, per, np.sum(fv[:m] != fv_want))
        assert np.array_equal(f, f_want), (d, mask, per)
        # candidates: any increasing superset of the rows inside gives the same
        sub = np.union1d(want, rng.choice(n, size=n // 3, replace=False))
        f2, rows2, fv2 = f0.copy(), np.empty(4000, dtype=np.int64), np.empty((4000, d))
        m2 = rigid_contacts(x, sub, len(sub), X, R, K, mask, per, f2, rows2, fv2, True)
        assert m2 == m and np.array_equal(rows2[:m], want)
        assert np.array_equal(fv2[:m], fv_want) and np.array_equal(f2, f_want)
        # without push: the rows within R listed, nothing written
        f3, fv3 = f0.copy(), np.full((4000, d), 7.0)
        m3 = rigid_contacts(x, np.arange(n), n, X, R, K, mask, per, f3, rows2, fv3, False)
        assert m3 == m and np.array_equal(rows2[:m], want)
        assert np.array_equal(f3, f0) and np.all(fv3 == 7.0)


def test_rigid_candidates_give_the_pass_over_all_rows_bitwise(monkeypatch):
    # the indenter pass over its candidate rows (remade at rebuilds and when the
    # body has moved a skin) against the pass over every row: the same run, bit
    # for bit, through contacts, broken bonds and the indenter's slowing down
    from ledger_cases import deck_text

    from pmpar.loads.rigid import Rigid

    # the tup starts 6 mm higher and faster: it moves skins before it touches
    text = deck_text("indenter", 0.5).replace("[0.15, 0.0649]", "[0.15, 0.0709]")
    text = text.replace("[0.0, -10.0]", "[0.0, -30.0]")
    made = {"rebuild": 0, "moved": 0, "fewer": 0}
    orig = Rigid._candidates

    def counted(self, sim):
        key = self._cand_key
        cand, nc = orig(self, sim)
        if self._cand_key is not key:  # a list was made
            made["rebuild" if self._cand_key != key else "moved"] += 1
            made["fewer"] += nc < sim.store.n_owned // 4
        return cand, nc

    def everyone(self, sim):
        n = sim.store.n_owned
        return np.arange(n, dtype=np.int64), n

    runs = []
    for how in (counted, everyone):
        monkeypatch.setattr(Rigid, "_candidates", how)
        sim = make_sim(text)
        for _ in range(1500):
            sim.step()
        tup = sim.loads[0]
        runs.append((sim.store.x[: sim.store.n_owned].copy(), tup.X.copy(), tup.V.copy(),
                     sim.broken_local, sim.n_rebuilds))  # fmt: skip
    (xa, Xa, Va, ba, na), (xb, Xb, Vb, bb, nb) = runs
    assert na == nb > 3 and ba == bb > 0
    assert np.array_equal(xa, xb) and np.array_equal(Xa, Xb) and np.array_equal(Va, Vb)
    # both kinds of list were made, and they were short
    assert made["moved"] >= 2 and made["rebuild"] >= 3, made
    assert made["fewer"] == made["moved"] + made["rebuild"], made


def test_a_supports_reaction_is_summed_when_measured():
    # supports gather their reaction only in measure() (no collective per step): it is
    # the sum of this step's contact forces in global-id order, and the indenter's,
    # summed every step, is the same sum of its own contacts
    from ledger_cases import deck_text

    sim = make_sim(deck_text("indenter", 0.5))
    touched = set()
    for _ in range(1200):
        sim.compute_forces()
        got = {ld.name: ld.measure(sim) for ld in sim.loads}
        for ld in sim.loads:
            if len(ld.rows):
                touched.add(ld.name)
            order = np.argsort(sim.store.gid[ld.rows], kind="stable")
            want = np.sum(ld.fv[order], axis=0)
            if ld.moving:
                assert np.array_equal(ld.F, -want)
            else:
                assert np.array_equal(got[ld.name][f"{ld.name}_force"], want)
        sim.integrate()
    assert {"tup", "left", "right"} <= touched, touched


#: a heavy, nearly flat indenter (a circle of radius 200 m) on a long thin plate: its
#: whole top row, about 300 particles, is in contact at once
WIDE_PRESS = """
[lattice]
kind = "triangular"
spacing = 0.001
size = [0.3, 0.008]
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[load]]
kind = "indenter"
name = "tup"
shape = "circle"
radius = 200.0
position = [0.15, 200.0078]
velocity = [0.0, -5.0]
mass = 5.0
[run]
steps = 300
thermo_every = 20
[output]
every = 300
"""


def test_a_reaction_with_more_contacts_than_the_gather_holds_is_the_sorted_sum():
    # Rigid._reaction gathers a fixed number of contacts per rank; a rank with more
    # makes every rank gather again with room for them: the reaction is still the
    # contact forces summed in global-id order, and the body moves as Newton says
    sim = make_sim(WIDE_PRESS)
    tup = sim.loads[0]
    cap0 = tup._cap
    most, caps = 0, []
    for _ in range(300):
        sim.compute_forces()
        order = np.argsort(sim.store.gid[tup.rows], kind="stable")
        want = -np.sum(tup.fv[order], axis=0) if len(tup.rows) else np.zeros(2)
        assert np.array_equal(tup.F, want)
        assert tup.n_contacts == len(tup.rows) <= tup._cap
        most = max(most, tup.n_contacts)
        caps.append(tup._cap)
        sim.integrate()
    assert most > 2 * cap0 and max(caps) >= most, (most, cap0, max(caps))
    # once the plate has sprung off (no contact), the buffer is back to its first size
    assert tup.n_contacts == 0 and caps[-1] == cap0 == tup.GATHER_ROWS


@pytest.mark.mpi
def test_a_wide_indenter_runs_bitwise_on_1_2_3_ranks(tmp_path):
    # more contacts on each rank than the reaction's gather holds at first (the
    # gather grows): the run and the indenter's curves are bit for bit those of one rank
    deck = tmp_path / "press.toml"
    deck.write_text(WIDE_PRESS)
    got = {}
    for n in (1, 2, 3):
        run_pmpar(n, deck, tmp_path / f"r{n}")
        with open_run(tmp_path / f"r{n}") as r:
            x = r.position(-1)
            keys = ("load", "displacement", "velocity", "contacts")
            series = [r.series(f"tup_{k}")[1] for k in keys]
        got[n] = (x, series)
    x1, s1 = got[1]
    # nearly the whole top row (300 particles, 100 on each third of the plate, the
    # slabs of 3 ranks) is in contact at once: more than 64 on every rank
    assert s1[3].max() >= 270, s1[3].max()
    assert s1[0].max() > 0  # pressing
    for n in (2, 3):
        x, s = got[n]
        assert np.array_equal(x, x1), n
        for a, b in zip(s, s1, strict=True):
            assert np.array_equal(a, b), n


def test_the_gathered_reaction_is_the_sum_in_global_id_order_bitwise():
    # pack_contacts / sum_reaction against numpy: the rows of 1-4 "ranks" with their
    # global ids interleaved at random (so that rank order is not id order), forces
    # over 20 decades and signed zeros, the buffer as large as the largest count
    from pmpar.loads.rigid import pack_contacts, sum_reaction

    rng = np.random.default_rng(5)
    for trial in range(300):
        d, ranks = int(rng.choice([2, 3])), int(rng.integers(1, 5))
        counts = rng.integers(0, 150 if trial % 3 else 4, ranks)
        tot = int(counts.sum())
        gids = rng.permutation(10**6)[:tot]
        force = rng.standard_normal((tot, d)) * 10.0 ** rng.integers(-10, 10, (tot, 1))
        force[rng.random((tot, d)) < (0.3 if trial % 7 == 0 else 0.0)] = -0.0
        cap = 1 << int(max(counts.max(), 1)).bit_length()
        recv = np.empty((ranks, 1 + cap * (1 + d)))
        off = 0
        for p, c in enumerate(counts):
            pack_contacts(recv[p], gids[off : off + c], np.arange(c), force[off : off + c], cap)
            off += c
        out = np.zeros(d)
        assert sum_reaction(recv, d, out) == tot
        want = -np.sum(force[np.argsort(gids, kind="stable")], axis=0) if tot else np.zeros(d)
        assert np.array_equal(out.view(np.int64), want.view(np.int64)), trial
