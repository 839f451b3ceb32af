"""The two evaluations of the bond forces (push: each bond once; pull: at both
ends) give bitwise the same forces, states and counts, for any split of the
rows; and the slot order the kernels sum in is the global-id order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from helpers import contact_pairs, make_sim

from pmpar import kernels
from pmpar.comm import halo

DECK = """
[lattice]
kind = "{kind}"
spacing = 0.01
size = {size}
[[material]]
name = "a"
density = 1000.0
{law}
E = 1.0e9
r_t = 1.02
r_c = 0.97
[[material]]
name = "b"
density = 3000.0
law = "linear"
E = 3.0e9
r_t = 1.03
[[region]]
shape = "box"
min = {lo0}
max = {size}
material = "a"
[[region]]
shape = "box"
min = {lo}
max = {hi}
material = "b"
[run]
steps = 10
"""

CASES = {
    "triangular": dict(size=[0.2, 0.1], lo=[0.0, 0.0], hi=[0.1, 0.05]),
    "fcc": dict(size=[0.1, 0.06, 0.05], lo=[0.0, 0.0, 0.0], hi=[0.05, 0.03, 0.02]),
}


def _sim(kind, law, extra=""):
    """Two materials (``law``: material a's law), one linear material (``law="one"``), or
    two linear materials in a body three times as large (``law="two"``). ``extra``:
    deck text added to the one-material deck (boundaries)."""
    c = CASES[kind]
    if law in ("one", "one_lj", "one_soft"):  # the vectorised push: one law, Eq. 15,
        # Eq. 1 (6, 12) or the softening law (peak at 1.004 r0, zero at 1.02 r0)
        one = DECK.split('[[material]]\nname = "b"')[0] + extra + "[run]\nsteps = 10\n"
        size = [3 * v for v in c["size"]]  # lines long enough for runs
        text = {"one": 'law = "linear"', "one_lj": 'law = "lj"\np = 6\nq = 12',
                "one_soft": 'law = "softening"\nr_p = 1.004'}[law]  # fmt: skip
        return make_sim(one.format(kind=kind, law=text, size=size))
    if law == "two":  # two layers: vectorised runs of either material's law
        size = [3 * v for v in c["size"]]
        lo0 = [0.0] * len(size)
        hi = [size[0] / 2] + size[1:]
        deck = DECK.format(kind=kind, law='law = "linear"', lo0=lo0, size=size, lo=lo0, hi=hi)
        return make_sim(deck)
    law = 'law = "lj"\np = 3\nq = 5' if law == "lj" else 'law = "linear"'
    return make_sim(DECK.format(kind=kind, law=law, lo0=[0.0] * len(c["size"]), **c))


def _forces(sim, x, split, f_ext=None, want_energy=True, n_own=None, scalar=False):
    """Forces, states and counts with rows split as pull [0, lo), push [lo, hi), pull [hi, n).

    The kernels add the bond forces to ``f_ext`` (external forces; zero if None),
    and the contact of the broken bonds' pairs (the deck's contact distance and
    stiffness, as a Simulation passes them).
    With ``n_own`` the runs vectorise rows bonded to the pull rows ``hi..n_own-1``
    (as a Simulation's do); with ``scalar`` the push takes every run by its
    scalar rows (the same runs, none vectorised).
    """
    st = sim.store
    n = st.n_owned
    state = st.state.copy()
    f = np.zeros((n, x.shape[1])) if f_ext is None else f_ext.copy()
    common = (st.nbr, state, sim.pair_law, sim.law_table, f, want_energy)
    if split is None:
        out = kernels.bond_forces_pull(
            x, st.mat, 0, n, *common, sim.sum_order, sim.forward, contact=sim._slot_contact
        )
        return f, state, out
    lo, hi = split
    rows = kernels.rows_pulling_below(st.nbr, state, lo, hi, sim.backward)
    runs = None
    if n_own is not None or scalar:
        runs = kernels.bond_runs(st.nbr, state, sim.forward_slots, lo, hi, st.mat,
                                 sim.pair_law, sim.law_table, n_own=n_own)  # fmt: skip
    if scalar:
        runs = runs[:3] + (np.zeros_like(runs[3]),) + runs[4:]
    tot = np.array(
        kernels.bond_forces_push(
            x,
            st.mat,
            lo,
            hi,
            *common,
            rows,
            sim.backward,
            sim.forward_slots,
            sim.opposite,
            runs=runs,
            contact=sim._slot_contact,
        ),
        dtype=float,
    )
    for a, b in ((0, lo), (hi, n)):
        tot += kernels.bond_forces_pull(
            x, st.mat, a, b, *common, sim.sum_order, sim.forward, contact=sim._slot_contact
        )
    return f, state, tuple(tot)


@pytest.mark.parametrize("law", ["one", "one_lj", "one_soft"])
@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_vectorised_push_is_bitwise_the_scalar_rows(kind, law):
    """One law (Eq. 15, Eq. 1 with p, q = 6, 12, or the softening law with bonds on both
    branches), no energies: regular runs of rows go through the vectorised loops.

    Same forces, states and counts as pulling every bond row by row, for any
    split of the rows, with bonds breaking in some runs (those runs stay
    vectorised: the breaks are taken in the run) and external forces already in
    f; and the failure energy summed bitwise as the push's scalar rows sum it.
    """
    sim = _sim(kind, law)
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    rng = np.random.default_rng(7)
    x = st.x + rng.normal(scale=0.005 * sim.lattice.r0, size=st.x.shape)
    f_ext = rng.normal(size=(n, x.shape[1]))
    ref = _forces(sim, x, None, f_ext, want_energy=False)
    breaks = np.any(ref[1][:, sim.forward_slots] == kernels.BROKEN_NOW, axis=1)
    if law == "one_soft":  # bonds on the softening branch, intact ones among them
        j = st.nbr[:, sim.forward_slots]
        ok = (j >= 0) & (ref[1][:, sim.forward_slots] == kernels.INTACT)
        r = np.linalg.norm(x[:n, None, :] - x[np.where(ok, j, 0)], axis=2)[ok]
        assert np.count_nonzero(r > 1.004 * sim.lattice.r0) > 20
    for split in [(0, n), (n // 3, 2 * n // 3), (5, n - 7)]:
        starts, offs, order, vec, span, run_law = kernels.bond_runs(
            st.nbr, st.state, sim.forward_slots, *split, st.mat, sim.pair_law, sim.law_table
        )
        assert np.all(run_law[vec] == 0)  # one material, its law vectorised
        assert np.array_equal(np.diff(starts) > 0, np.ones(len(vec), bool))  # no empty runs
        assert starts[0] == split[0] and starts[-1] == split[1]
        # most rows are in vectorised runs; some of those runs break a bond, others
        # do not
        assert np.diff(starts)[vec].sum() > 0.6 * (split[1] - split[0]), split
        assert np.all(span[vec, :, 0] >= 0), split  # lattice lines: the intact rows are one range
        broke = np.add.reduceat(breaks[split[0] : split[1]], starts[:-1] - split[0]) > 0
        assert 0 < broke[vec].sum() < vec.sum(), split
        # rows bonded to the pull rows above hi: scalar, or vectorised without pushing
        # to those partners (n_own, as a Simulation builds them)
        pulled = kernels.bond_runs(st.nbr, st.state, sim.forward_slots, *split, st.mat,
                                   sim.pair_law, sim.law_table, n_own=n)[2]  # fmt: skip
        if split[1] < n:
            assert (pulled == -1).any(), split
        for own in (None, n):
            f, s2, c = _forces(sim, x, split, f_ext, want_energy=False, n_own=own)
            assert np.array_equal(f.view(np.int64), ref[0].view(np.int64)), (split, own)
            assert np.array_equal(s2, ref[1]), (split, own)
            assert (c[1], c[3]) == (ref[2][1], ref[2][3]), (split, own)
            assert c[2] == pytest.approx(ref[2][2], rel=1e-12), (split, own)
            # (pull sums the failure energies in another order; the push's scalar rows
            # in the vectorised runs' order)
            f_s, s_s, c_s = _forces(sim, x, split, f_ext, want_energy=False, n_own=own,
                                    scalar=True)  # fmt: skip
            assert np.array_equal(f_s.view(np.int64), f.view(np.int64)), (split, own)
            assert np.array_equal(s_s, s2) and c_s[1:4] == c[1:4], (split, own)
    # bonds breaking stretched and crushed in one call (two failure energies, so that the
    # order of their sum shows): a band of the body pressed by 3 % along x besides
    c0 = x[:, 0].min() + 0.3 * np.ptp(x[:, 0])
    x2 = x.copy()
    band = x2[:, 0] < c0
    x2[band, 0] = c0 + 0.97 * (x2[band, 0] - c0)
    s_ref = _forces(sim, x2, None, f_ext, want_energy=False)[1]
    rows, slots = np.nonzero(s_ref[:n] == kernels.BROKEN_NOW)
    r_brk = np.linalg.norm(x2[rows] - x2[st.nbr[rows, slots]], axis=1) / sim.lattice.r0
    assert np.count_nonzero(r_brk > 1.02) > 5 and np.count_nonzero(r_brk < 0.97) > 5
    for own in (None, n):
        f, s2, c = _forces(sim, x2, (0, n), f_ext, want_energy=False, n_own=own)
        f_s, s_s, c_s = _forces(sim, x2, (0, n), f_ext, want_energy=False, n_own=own,
                                scalar=True)  # fmt: skip
        assert np.array_equal(f_s.view(np.int64), f.view(np.int64)), own
        assert np.array_equal(s_s, s2) and c_s[1:4] == c[1:4], own


def test_short_2d_runs_of_a_thin_beam_are_vectorised_bitwise():
    """A 2D beam 14 rows thick, cut along its length: ids run across the beam, and
    in a plane of the decomposition axis every other row of the triangular lattice
    lies, so every lattice line is a run of 7 rows. Runs that short are vectorised
    in 2D (from RUN_MIN_2D rows), bitwise the scalar rows."""
    beam = DECK.replace(
        '[[region]]\nshape = "box"\nmin = {lo}\nmax = {hi}\nmaterial = "b"\n', ""
    ).format(kind="triangular", law='law = "linear"', size=[1.0, 0.11], lo0=[0.0, 0.0])
    sim = make_sim(beam)
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    starts, offs, order, vec, span, run_law = sim.runs
    length = np.diff(starts)
    assert kernels.RUN_MIN_2D <= 7 < kernels.RUN_MIN_3D
    assert np.median(length) == 7 and length[vec].sum() > 0.9 * n  # short and vectorised
    rng = np.random.default_rng(11)
    x = st.x + rng.normal(scale=0.005 * sim.lattice.r0, size=st.x.shape)
    f_ext = rng.normal(size=(n, 2))
    ref = _forces(sim, x, None, f_ext, want_energy=False)
    assert np.any(ref[1] == kernels.BROKEN_NOW)  # bonds break in some runs
    for split in [(0, n), (n // 3, 2 * n // 3)]:
        f, s2, c = _forces(sim, x, split, f_ext, want_energy=False, n_own=n)
        assert np.array_equal(f.view(np.int64), ref[0].view(np.int64)), split
        assert np.array_equal(s2, ref[1]), split
        assert (c[1], c[3]) == (ref[2][1], ref[2][3]), split


@pytest.mark.parametrize("want_energy", [False, True])
@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_run_flags_follow_breaking_bonds(kind, want_energy):
    """Runs are built once per rebuild; a bond that breaks voids its slot's intact-row span.

    The push kernel is called twice with the same runs, as between two
    rebuilds: the first call breaks bonds inside vectorised runs whose slots
    had known intact rows, the second must then leave the broken bonds out, bitwise
    as pulling every bond with the new states. With the stale spans put back
    the forces differ (the check can fail). The breaking call is made with and
    without energies (with them, every run takes the scalar rows).
    """
    sim = _sim(kind, "one")
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    r0 = sim.lattice.r0
    rng = np.random.default_rng(11)
    state = st.state.copy()
    mats = (st.mat, sim.pair_law, sim.law_table)
    runs = kernels.bond_runs(st.nbr, state, sim.forward_slots, 0, n, *mats)
    starts, vec, span = runs[0], runs[3], runs[4]
    span0 = span.copy()
    none = np.zeros(0, np.int64)
    args = (st.nbr, state, sim.pair_law, sim.law_table)
    tail = (none, sim.backward, sim.forward_slots, sim.opposite)
    x1 = st.x + rng.normal(scale=0.005 * r0, size=st.x.shape)
    f1 = np.zeros_like(x1)
    kernels.bond_forces_push(x1, st.mat, 0, n, *args, f1, want_energy, *tail, runs=runs)
    broke_slots = state[:, sim.forward_slots] == kernels.BROKEN_NOW  # (row, t)
    state[state == kernels.BROKEN_NOW] = kernels.BROKEN  # as the simulation logs them
    broke_t = np.add.reduceat(broke_slots, starts[:-1], axis=0) > 0  # (run, t)
    broke = broke_t.any(axis=1)
    hit = broke & vec
    assert np.all(span0[vec, :, 0] >= 0)  # a pristine block: every span known
    assert hit.sum() > 2 and (vec & ~broke).sum() > 2
    # a slot in which a bond broke lost its span; the run's other slots kept theirs
    assert (broke_t[hit] & ~broke_t[hit].all(axis=1)[:, None]).any()  # some slots kept
    assert np.all(span[:, :, 0][broke_t] == -1)
    assert np.array_equal(span[~broke_t], span0[~broke_t])
    # second call: gentle positions, no new break
    x2 = st.x + rng.normal(scale=1e-4 * r0, size=st.x.shape)
    ref = np.zeros_like(x2)
    s_ref = state.copy()
    kernels.bond_forces_pull(x2, st.mat, 0, n, st.nbr, s_ref, sim.pair_law, sim.law_table, ref,
                             False, sim.sum_order, sim.forward)  # fmt: skip
    assert np.array_equal(s_ref, state)
    for spans, same in ((span.copy(), True), (span0, False)):
        span[:] = spans
        f = np.zeros_like(x2)
        kernels.bond_forces_push(x2, st.mat, 0, n, *args, f, False, *tail, runs=runs)
        assert np.array_equal(f.view(np.int64), ref.view(np.int64)) == same


@pytest.mark.parametrize("law", ["one", "one_lj", "one_soft"])
@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_vectorised_push_is_bitwise_the_scalar_rows_in_crushed_material(kind, law):
    """A third of the bonds broken (both ends) before the runs are built, and every bond
    of the rows in the first fifth of the ids (rubble: slots of a run with broken rows
    only, which the runs compute without the states), the body then pressed together
    by 1.5 % and shaken: the vectorised runs sum the broken bonds' contact as the
    scalar rows do, bit for bit, for any split of the rows."""
    sim = _sim(kind, law)
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    rng = np.random.default_rng(11)
    for i, s in zip(*np.nonzero(st.state[:n] == kernels.INTACT), strict=True):
        j = st.nbr[i, s]
        if sim.forward[s] and j < n and (rng.random() < 0.3 or i < n // 5):
            st.state[i, s] = st.state[j, sim.opposite[s]] = kernels.BROKEN
    c = st.x.mean(axis=0)
    x = c + 0.985 * (st.x - c) + rng.normal(scale=0.003 * sim.lattice.r0, size=st.x.shape)
    rows, slots = np.nonzero(st.state[:n] == kernels.BROKEN)
    r = np.linalg.norm(x[rows] - x[st.nbr[rows, slots]], axis=1)
    assert np.count_nonzero(r < sim.contact_distance) > n // 4  # broken pairs in contact
    f_ext = rng.normal(size=(n, x.shape[1]))
    ref = _forces(sim, x, None, f_ext, want_energy=False)
    for split in [(0, n), (n // 3, 2 * n // 3), (5, n - 7)]:
        starts, offs, order, vec, span, run_law = kernels.bond_runs(
            st.nbr, st.state, sim.forward_slots, *split, st.mat, sim.pair_law, sim.law_table
        )
        # most rows in vectorised runs, which read the states (broken bonds in them)
        assert np.diff(starts)[vec].sum() > 0.5 * (split[1] - split[0]), split
        assert np.mean(span[vec, :, 0] < 0) > 0.5, split
        # and slots of broken rows only: exactly those rows broken, none intact
        rubble = 0
        for b, t in zip(*np.nonzero(vec[:, None] & (span[:, :, 0] <= -2)), strict=True):
            rows = np.arange(starts[b], starts[b + 1])
            k = np.arange(len(rows))
            sv = st.state[rows, sim.forward_slots[t]]
            inside = (k >= -2 - span[b, t, 0]) & (k < span[b, t, 1])
            assert np.array_equal(sv == kernels.BROKEN, inside), (split, b, t)
            assert not np.any(sv == kernels.INTACT), (split, b, t)
            rubble += len(rows)
        assert rubble > n // 20 or split[0] > n // 5, split  # (rubble: the first ids)
        for own in (None, n):
            f, s2, cnt = _forces(sim, x, split, f_ext, want_energy=False, n_own=own)
            assert np.array_equal(f.view(np.int64), ref[0].view(np.int64)), (split, own)
            assert np.array_equal(s2, ref[1]), (split, own)
            assert (cnt[1], cnt[3]) == (ref[2][1], ref[2][3]), (split, own)


def test_bond_runs_partner_offsets():
    """In a run, every intact or broken forward partner sits at the run's offset (the
    run computes a broken bond's contact); zero terms stay inside."""
    sim = _sim("fcc", "one")
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    hi0 = n - n // 4
    mats = (st.mat, sim.pair_law, sim.law_table)
    pristine = kernels.bond_runs(st.nbr, st.state, sim.forward_slots, 0, hi0, *mats)
    st.state[np.random.default_rng(3).random(st.state.shape) < 0.05] = kernels.BROKEN
    hi = n - n // 4  # rows below hi with partners at or above it: scalar runs
    starts, offs, order, vec, span, law = kernels.bond_runs(
        st.nbr, st.state, sim.forward_slots, 0, hi, *mats
    )
    assert vec.any() and not vec.all()
    assert starts[0] == 0 and starts[-1] == hi and np.all(np.diff(starts) > 0)
    for b in range(len(vec)):
        rows = np.arange(starts[b], starts[b + 1])
        intact = st.state[rows][:, sim.forward_slots] == kernels.INTACT
        broken = st.state[rows][:, sim.forward_slots] == kernels.BROKEN
        partner = st.nbr[rows][:, sim.forward_slots]
        if not vec[b]:
            continue
        run_min = kernels.RUN_MIN_2D if st.x.shape[1] == 2 else kernels.RUN_MIN_3D
        assert run_min <= len(rows) <= kernels.RUN_MAX
        assert np.all(offs[b] >= 0) and np.all(partner[intact] < hi)
        k = np.arange(len(rows))
        for t in range(len(sim.forward_slots)):  # span: the intact rows, when one range
            k0, k1 = span[b, t]
            if k0 >= 0:
                assert np.array_equal(intact[:, t], (k >= k0) & (k < k1)), (b, t)
                assert not broken[:, t].any(), (b, t)  # (whose contact needs the states)
            else:  # several blocks of intact rows, or broken ones
                edges = np.count_nonzero(np.diff(intact[:, t].astype(int)))
                assert edges > 2 - int(intact[0, t]) or broken[:, t].any(), (b, t)
        paired = intact | broken
        assert np.all(paired[:, offs[b] == 0] == 0)  # offset 0: a slot never paired here
        for t in range(len(sim.forward_slots)):
            ok = paired[:, t]
            assert np.all(partner[ok, t] == rows[ok] + offs[b, t])
            assert np.all(rows + offs[b, t] < hi)
        assert np.all(np.diff(offs[b, order[b]]) <= 0)
    # a row with a bond to a row >= hi is never in a vectorised run
    leaving = np.any((st.state[:hi][:, sim.forward_slots] == kernels.INTACT)
                     & (st.nbr[:hi][:, sim.forward_slots] >= hi), axis=1)  # fmt: skip
    in_vec = np.repeat(vec, np.diff(starts))
    assert leaving.any() and not np.any(leaving & in_vec)
    # broken bonds do not cut lattice lines into shorter runs; their states are read
    assert (span[vec, :, 0] < 0).any()
    length0 = np.diff(pristine[0])[pristine[3]].mean()
    assert np.diff(starts)[vec].mean() > 0.9 * length0


@pytest.mark.parametrize("law", ["linear", "lj"])
@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_push_and_pull_agree_bitwise(kind, law):
    sim = _sim(kind, law)
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    rng = np.random.default_rng(5)
    # shake hard enough that bonds break in tension and compression
    x = st.x + rng.normal(scale=0.012 * sim.lattice.r0, size=st.x.shape)
    f_ref, s_ref, c_ref = _forces(sim, x, None)
    assert np.all(np.isfinite(f_ref))
    assert c_ref[1] > 10 and c_ref[3] > 20  # bonds broke
    # every bond that broke is marked at both ends
    i, s = np.nonzero(s_ref == kernels.BROKEN_NOW)
    j = st.nbr[i, s]
    assert np.all(s_ref[j, sim.opposite[s]] == kernels.BROKEN_NOW)
    f_ext = rng.normal(size=f_ref.shape)
    f_ext_ref = _forces(sim, x, None, f_ext)[0]
    for split in [(0, n), (n // 3, 2 * n // 3), (0, n // 2), (n // 2, n), (5, n - 7)]:
        f, s2, c = _forces(sim, x, split)
        assert np.array_equal(f, f_ref), split
        assert np.array_equal(_forces(sim, x, split, f_ext)[0], f_ext_ref), split
        assert np.array_equal(s2, s_ref), split
        assert (c[1], c[3]) == (c_ref[1], c_ref[3]), split  # broken bonds, broken slots
        # energies are sums over the parts: equal up to rounding
        assert c[0] == pytest.approx(c_ref[0], rel=1e-12), split
        assert c[2] == pytest.approx(c_ref[2], rel=1e-12), split


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_slot_order_is_the_id_order(kind):
    sim = _sim(kind, "linear")
    sim.rebuild()
    st = sim.store
    nbr = st.nbr
    assert kernels.check_slot_order(st.gid, nbr, sim.forward, st.state) == 0
    # backward slots: partner ids increase along sim.backward for every particle
    full = np.all(nbr[:, sim.backward] >= 0, axis=1)
    assert full.sum() > 10
    assert np.all(np.diff(st.gid[nbr[full][:, sim.backward]], axis=1) > 0)
    # a contradiction is found
    flipped = ~sim.forward
    assert kernels.check_slot_order(st.gid, nbr, flipped, st.state) == np.count_nonzero(nbr >= 0)


@pytest.mark.parametrize("law", ["lj", "one"])
@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_fused_step_is_bitwise_the_plain_step(kind, law):
    """A fused step (most rows advanced inside the push kernel) equals force + leapfrog.

    With ``law="one"`` (one linear law) the regular runs are advanced by the
    vectorised loops. The break log sees both ends of every bond that breaks at
    ``x_k`` in either (the fused push holds them: the same midpoints).
    """
    runs = []
    for fuse in (False, True):
        sim = _sim(kind, law)
        rng = np.random.default_rng(2)
        sim.rebuild()
        st = sim.store
        events = []

        def log(sim, where, events=events):
            rows, slots = where
            ev = np.empty((len(rows), 4 + sim.store.x.shape[1]))
            st = sim.store
            m = kernels.break_events(st.gid, st.x, st.nbr, rows, slots, 0.0, 0.0, ev)
            events.append(ev[:m].copy())

        sim.on_break = log
        st.v[:] = rng.normal(scale=30.0, size=st.v.shape)  # fast enough to break bonds
        for _ in range(60):
            if fuse:
                sim.step(want_energy=False, advance=True)
            else:
                sim.compute_forces(False, fuse=False)
                sim.integrate(True)
        assert sim.n_rebuilds + sim.n_refreshes > 2  # list updates on the way
        assert contact_pairs(sim) > 0  # and contacts
        assert law != "one" or sim.runs[3].any()  # vectorised runs
        runs.append((st.x[: st.n_owned].copy(), st.v.copy(), st.state.copy(), sim.broken_local,
                     np.concatenate(events)))  # fmt: skip
    (x0, v0, s0, b0, e0), (x1, v1, s1, b1, e1) = runs
    assert b0 > 0  # bonds broke, contact pairs were added on the way
    assert np.array_equal(x0, x1) and np.array_equal(v0, v1) and np.array_equal(s0, s1)
    assert b0 == b1 and len(e0) == b0
    assert np.array_equal(e0.view(np.int64), e1.view(np.int64))  # the same midpoints


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_vectorised_fused_update_is_bitwise_the_plain_step(kind):
    """Gentle motion (few breaks): runs go through the vectorised fused leapfrog.

    Positions, velocities, states, rebuild decisions and the support work equal
    the plain step bit for bit, and every step leaves f zero (the next one
    skips zeroing it). The low-x end is held at a velocity along x (a support
    that pushes): its work is nonzero.
    """
    d = 2 if kind == "triangular" else 3
    lo, hi = [0.0] * d, [0.015] + [1.0] * (d - 1)
    held = f'[[boundary]]\nkind = "velocity"\nvelocity = {[2.0] + [0.0] * (d - 1)}\n'
    held += f'shape = "box"\nmin = {lo}\nmax = {hi}\n'
    out = []
    for fuse in (False, True):
        sim = _sim(kind, "one", held.replace("{", "{{").replace("}", "}}"))
        assert np.count_nonzero(sim.store.bc >= 0) > 10
        sim.rebuild()
        st = sim.store
        st.v[:] = np.random.default_rng(2).normal(scale=3.0, size=st.v.shape)
        d = st.x.shape[1]
        fast = 0
        rebuilds = []
        for _ in range(40):
            if fuse:
                kernels._SCRATCH[d][1][:] = np.nan  # written only by the vectorised update
                sim.step(want_energy=False, advance=True)
                fast += np.isfinite(kernels._SCRATCH[d][1]).any()
            else:
                sim.compute_forces(False, fuse=False)
                sim.integrate(True)
            rebuilds.append(sim._need_rebuild)
            assert np.all(sim.f == 0)
        if fuse:
            assert fast > 30  # the vectorised update ran on most steps
        out.append((st.x[: st.n_owned].copy(), st.v.copy(), st.state.copy(), rebuilds,
                    sim.broken_local, sim.w_bc_local))  # fmt: skip
    (x0, v0, s0, *r0, w0), (x1, v1, s1, *r1, w1) = out
    assert np.array_equal(x0.view(np.int64), x1.view(np.int64))
    assert np.array_equal(v0.view(np.int64), v1.view(np.int64))
    assert np.array_equal(s0, s1) and r0 == r1
    assert w0 != 0.0 and np.float64(w0).view(np.int64) == np.float64(w1).view(np.int64)


@pytest.mark.parametrize("law", ["one", "one_lj", "one_soft", "two"])
@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_vectorised_runs_follow_a_breaking_body_bitwise(kind, law, monkeypatch):
    """Many steps between rebuilds while bonds break inside vectorised runs.

    The same trajectory, bit for bit, as a run whose push goes through the
    scalar rows only (runs built with ``vec`` all False): spans voided by a
    break keep the broken bonds out on all later steps, fused and plain. With
    two linear materials the runs inside either one are vectorised with its
    own law, the runs across the interface take the scalar rows.
    """
    out = []
    for vectorised in (True, False):
        if not vectorised:
            real = kernels.bond_runs

            def scalar_runs(*a, real=real, **kw):
                starts, offs, order, vec, span, law = real(*a, **kw)
                return starts, offs, order, np.zeros_like(vec), span, law

            monkeypatch.setattr(kernels, "bond_runs", scalar_runs)
        sim = _sim(kind, law)
        sim.rebuild()
        st = sim.store
        st.v[:] = np.random.default_rng(4).normal(scale=12.0, size=st.v.shape)
        if vectorised and law == "two":  # runs of each material's own law; the interface
            vec, run_law = sim.runs[3], sim.runs[5]  # rows (a bond to the other one) scalar
            assert set(run_law[vec].tolist()) == {int(sim.pair_law[0, 0]), int(sim.pair_law[1, 1])}
            assert (~vec).any()
            starts, fwd = sim.runs[0], sim.forward_slots
            for b in np.flatnonzero(vec):  # one material, partners included
                rows = np.arange(starts[b], starts[b + 1])
                ok = st.state[rows][:, fwd] == kernels.INTACT
                mats = np.concatenate([st.mat[rows], st.mat[st.nbr[rows][:, fwd][ok]]])
                assert np.all(mats == mats[0]) and run_law[b] == sim.pair_law[mats[0], mats[0]]
        voided = 0
        for k in range(80):
            sim.step(want_energy=k % 7 == 0, advance=True)
            vec, span = sim.runs[3], sim.runs[4]
            voided += np.any(span[vec, :, 0] < 0)
        out.append((st.x[: st.n_owned].copy(), st.v.copy(), st.state.copy(), sim.broken_local,
                    voided, sim.runs[3].any(), sim.e_broken_local))  # fmt: skip
    (x0, v0, s0, b0, vd0, any0, e0), (x1, v1, s1, b1, _, any1, e1) = out
    assert any0 and not any1 and vd0 > 10  # vectorised runs lost bonds and went on
    assert b0 > 0 and b0 == b1
    # the failure energies summed in the same order (breaks inside the runs, also
    # in slots whose states the runs read)
    assert e0 > 0.0 and np.float64(e0).view(np.int64) == np.float64(e1).view(np.int64)
    assert np.array_equal(x0.view(np.int64), x1.view(np.int64))
    assert np.array_equal(v0.view(np.int64), v1.view(np.int64))
    assert np.array_equal(s0, s1)


def test_contact_grid_survives_debris_far_away():
    """A few particles astronomically far apart: the cell grid stays small, pairs are found."""
    x = np.array([[0.0, 0.0, 0.0], [0.5e-3, 0.0, 0.0], [1e12, -1e12, 3e11], [1e12, -1e12, 3e11]])
    x[3, 0] += 0.4e-3
    gid = np.arange(4, dtype=np.int64)
    nbr = np.full((4, 12), -1, dtype=np.int32)
    state = np.zeros((4, 12), dtype=np.int8)
    for scratch in (np.zeros((0, 3)), np.full((9, 3), np.nan)):  # its own copy, or given
        rows, start, cand = kernels.contact_candidates(
            x, gid, 4, 1e-3, nbr, state, scratch, np.zeros(3)
        )
        lists = [cand[start[k] : start[k + 1]] for k in range(len(rows))]
        pairs = {(int(r), int(c)) for r, cs in zip(rows, lists, strict=True) for c in cs}
        assert pairs == {(0, 1), (1, 0), (2, 3), (3, 2)}


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_map_partners_finds_every_site(kind):
    """The merge search gives each slot the row on site key + dkey[s] (a dict as reference)."""
    sim = _sim(kind, "lj")
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    st.state[np.random.default_rng(4).random(st.state.shape) < 0.1] = kernels.BROKEN
    halo.map_partners(st)
    where = {int(k): r for r, k in enumerate(st.key)}
    dkey = sim.lattice.slot_key_offsets()
    want = np.full((n, len(dkey)), -1, dtype=np.int64)
    for i in range(n):
        for s, dk in enumerate(dkey):
            if st.state[i, s] != kernels.NO_BOND:
                want[i, s] = where.get(int(st.key[i] + dk), -1)
    assert np.array_equal(st.nbr[:n], want)
    assert np.count_nonzero(want >= 0) > 5 * n  # most slots have a partner


def test_take_broken_now_finds_every_mark_in_row_and_slot_order():
    # against numpy, on sizes that are not whole words (nor whole blocks of four),
    # marks in the tail bytes, in every byte of a word, next to other states, and none
    from pmpar.kernels import BROKEN, BROKEN_NOW, take_broken_now

    rng = np.random.default_rng(7)
    cases = ((1, 6, 6), (7, 6, 5), (333, 12, 40), (1001, 12, 2000), (50, 12, 0), (45, 6, 3))
    for rows, z, k in cases:
        st = rng.choice(np.array([0, 1, 2, 4], dtype=np.uint8), size=(rows, z))
        flat = st.reshape(-1)
        flat[rng.choice(flat.size, size=min(k, flat.size), replace=False)] = BROKEN_NOW
        if k:
            flat[-1] = BROKEN_NOW  # the last byte, past the whole words
        want_rows, want_slots = np.nonzero(st == BROKEN_NOW)
        after = np.where(st == BROKEN_NOW, BROKEN, st)
        for m in (-1, len(want_rows)):  # counted, or the count given (the kernels')
            s2 = st.copy()
            got_rows, got_slots = take_broken_now(s2, m)
            assert np.array_equal(got_rows, want_rows) and np.array_equal(got_slots, want_slots)
            assert np.array_equal(s2, after)
        if k:  # a count below the marks is an error, not a write past the arrays
            with pytest.raises(ValueError, match="more BROKEN_NOW marks"):
                take_broken_now(st.copy(), len(want_rows) - 1)


def _leapfrog_rows(x, v, f, mat, mass_of_mat, n, dt, bc, bc_vel, x_ref, x_org, lo, hi, hold, exact,
                   watched):  # fmt: skip
    """leapfrog() after the first step, row by row in Python (the same IEEE operations)."""
    ke = md2 = w_ext = 0.0
    for i in range(n):
        if lo <= i < hi and hold[i] == 0:
            continue
        m = mass_of_mat[mat[i]]
        b = bc[i]
        v2 = disp2 = 0.0
        for c in range(x.shape[1]):
            a = f[i, c] / m
            f[i, c] = 0.0
            vk = v[i, c] + 0.5 * dt * a
            vn = v[i, c] + dt * a
            if b >= 0:
                w_ext += m * (bc_vel[b, c] - vn) * bc_vel[b, c]
                vk = vn = bc_vel[b, c]
            v[i, c] = vn
            x[i, c] = x[i, c] + dt * vn
            v2 += vk * vk
            if exact:
                dd = (x[i, c] - x_org[c]) - float(x_ref[i, c])
                disp2 += dd * dd
            else:
                disp2 = max(disp2, vn * vn)
        ke += 0.5 * m * v2
        if watched[i]:
            md2 = max(md2, disp2)
    return ke, md2, w_ext


@pytest.mark.parametrize("d", [2, 3])
def test_leapfrog_blocks_are_the_rows_bitwise(d):
    """The flat loops over blocks of free rows give what row by row gives (contact: every
    row watched), held rows, other materials and rows the fused push advanced between."""
    from pmpar.kernels import leapfrog

    rng = np.random.default_rng(5)
    n = 700
    x = rng.normal(size=(n, d))
    v = rng.normal(size=(n, d))
    f = rng.normal(size=(n, d))
    mat = (rng.random(n) < 0.1).astype(np.int32)  # blocks cut by another material
    mass = np.array([1.3, 0.7])
    bc = np.where(rng.random(n) < 0.03, 0, -1).astype(np.int16)  # and by held rows
    bc_vel = np.array([[0.5, -0.25, 0.125][:d]])
    x_org = rng.normal(size=d)
    x_ref = (x - x_org).astype(np.float32)
    hold = (rng.random(n) < 0.5).astype(np.uint8)  # advanced by the push unless held
    state = np.ones((n, 6 if d == 2 else 12), np.int8)
    state[rng.random(n) < 0.3] = 2  # loose rows: watched only with contact (everyone)
    bonded = np.any(state == 1, axis=1)
    dt = 1e-3
    for exact, want_ke, everyone in itertools.product((True, False), repeat=3):
        a = [u.copy() for u in (x, v, f)]
        b = [u.copy() for u in (x, v, f)]
        got = leapfrog(*a, mat, mass, n, dt, False, bc, bc_vel, x_ref, x_org, state,
                       everyone, 200, 450, hold, exact, want_ke)  # fmt: skip
        want = _leapfrog_rows(*b, mat, mass, n, dt, bc, bc_vel, x_ref, x_org, 200, 450,
                              hold, exact, bonded | everyone)  # fmt: skip
        for p, q in zip(a, b, strict=True):
            assert p.tobytes() == q.tobytes()
        assert got[1:] == want[1:]
        if want_ke:
            assert got[0] == want[0]


def test_slot_classes_name_what_the_plan_reads_of_each_slot():
    """Against a plain reference: a bond across a period, a slot without a partner the row
    needs, and a needed partner owned, a ghost or not here (with and without contact)."""
    rng = np.random.default_rng(5)
    n, z, n_ghost = 200, 6, 40
    nbr = rng.integers(-1, n + n_ghost, size=(n, z)).astype(np.int32)
    states = [kernels.NO_BOND, kernels.INTACT, kernels.BROKEN, kernels.BROKEN_NOW, kernels.WRAP]
    state = rng.choice(np.array(states, dtype=np.int8), size=(n, z))
    for contact in (True, False):
        bits, other = kernels.slot_classes(nbr, state, n, contact)
        paired = (state == kernels.INTACT) | (
            contact & ((state == kernels.BROKEN) | (state == kernels.BROKEN_NOW))
        )
        ref = np.where(nbr < 0, 3, np.where(nbr >= n, 2, 1))
        ref = np.where(paired, ref, 0)
        ref = np.where(state == kernels.WRAP, 4, ref).reshape(-1)
        assert np.array_equal(np.unpackbits(bits, bitorder="little")[: n * z], ref == 1)
        k = np.nonzero(ref > 1)[0]
        assert np.array_equal(other, 8 * k + ref[k]), contact
        assert {0, 1, 2, 3, 4} <= set(np.unique(ref).tolist()) or not contact
