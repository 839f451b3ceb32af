"""Contact between unbonded particles: rebound, momentum, energy, rank-count independence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import run_pmpar
from helpers import make_sim

from pmpar import kernels

TWO_BLOCKS = """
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
[[region]]
material = "m"
shape = "box"
min = {a_min}
max = {a_max}
[[region]]
material = "m"
shape = "box"
min = {b_min}
max = {b_max}
[[initial.region]]
shape = "box"
min = {a_min}
max = {a_max}
velocity = {va}
[[initial.region]]
shape = "box"
min = {b_min}
max = {b_max}
velocity = {vb}
[run]
steps = 1
thermo_every = 1
"""


def _deck(kind="triangular", v=20.0):
    if kind == "triangular":
        return TWO_BLOCKS.format(
            kind=kind, size="[0.205, 0.1]", a_min="[0.0, 0.0]", a_max="[0.08, 0.1]",
            b_min="[0.125, 0.0]", b_max="[0.205, 0.1]", va=f"[{v}, 0.0]", vb=f"[{-v}, 0.0]",
        )  # fmt: skip
    return TWO_BLOCKS.format(
        kind=kind, size="[0.105, 0.04, 0.04]", a_min="[0.0, 0.0, 0.0]",
        a_max="[0.04, 0.04, 0.04]", b_min="[0.065, 0.0, 0.0]", b_max="[0.105, 0.04, 0.04]",
        va=f"[{v}, 0.0, 0.0]", vb=f"[{-v}, 0.0, 0.0]",
    )  # fmt: skip


def _closest_unbonded(sim):
    st = sim.store
    n = st.n_owned
    x = st.x[:n]
    left = st.x0[:, 0] < 0.1 if sim.lattice.dim == 2 else st.x0[:, 0] < 0.05
    a, b = x[left], x[~left]
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    return d.min()


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_blocks_rebound_and_conserve_momentum_and_energy(kind):
    sim = make_sim(_deck(kind))
    st = sim.store
    m = sim.mass_of_mat[0]
    p0 = m * st.v.sum(axis=0)
    rows = []
    closest = np.inf
    n = int(round(5e-3 / sim.dt))
    for k in range(n + 1):
        ke, pe = sim.step(want_energy=True, advance=k < n)
        rows.append(sim.totals(ke, pe))
        if k % 20 == 0:
            closest = min(closest, _closest_unbonded(sim))
    left = st.x0[:, 0] < (0.1 if kind == "triangular" else 0.05)
    # they met and bounced: the left block now moves left
    assert st.v[left, 0].mean() < 0 < st.v[~left, 0].mean()
    assert closest > 0.5 * sim.contact_distance
    np.testing.assert_allclose(m * st.v.sum(axis=0), p0, atol=1e-12 * m * len(st.v) * 20)
    e = np.array([r["total"] for r in rows])
    assert rows[-1]["broken_bonds"] == 0
    assert np.abs(e - e[0]).max() < 0.02 * e[0]


def test_without_contact_the_blocks_pass_through_each_other():
    sim = make_sim(_deck() + "\n[contact]\nenabled = false\n")
    n = int(round(5e-3 / sim.dt))
    for _ in range(n):
        sim.step()
    st = sim.store
    left = st.x0[:, 0] < 0.1
    assert st.v[left, 0].mean() > 0  # nothing stopped them


def _frames_on_1_2_3_ranks(tmp_path, text, every):
    """The deck run on 1, 2 and 3 ranks (slabs along x): its frames' positions and
    velocities per rank count, asserted bitwise the same; returns those of 1 rank."""
    import h5py

    deck = tmp_path / "deck.toml"
    deck.write_text(text)
    x = {}
    for n in (1, 2, 3):
        out = tmp_path / f"o{n}"
        run_pmpar(n, deck, out, 'decomposition.axis="x"', f"output.every={every}")
        with h5py.File(out / "particles.h5", "r") as f:
            x[n] = f["particles/all/position/value"][()], f["particles/all/velocity/value"][()]
    for n in (2, 3):
        assert np.array_equal(x[1][0], x[n][0]) and np.array_equal(x[1][1], x[n][1])
    return x[1]


@pytest.mark.mpi
def test_contact_is_bitwise_the_same_on_1_2_3_ranks(tmp_path):
    x1 = _frames_on_1_2_3_ranks(tmp_path, _deck(v=40.0).replace("steps = 1", "steps = 1500"), 500)
    v_last = x1[1][-1]
    assert v_last[: len(v_last) // 2, 0].mean() < 0  # the collision happened


def test_merge_pairs_is_the_sort_of_both_lists():
    # the pairs broken this step merged into the sorted lists: the order a sort of
    # all of them (by row, then the partner's global id) gives
    from pmpar.kernels import merge_pairs

    rng = np.random.default_rng(7)
    gid = rng.permutation(5000).astype(np.int64)
    pairs = {(int(r), int(j)) for r, j in rng.integers(0, 5000, size=(3000, 2)) if r != j}
    pairs = np.array(sorted(pairs), dtype=np.int64)
    old = rng.random(len(pairs)) < 0.8
    for take in (old, np.zeros(len(pairs), bool), np.ones(len(pairs), bool)):
        a, b = pairs[take], pairs[~take]
        a = a[np.lexsort((gid[a[:, 1]], a[:, 0]))]
        b = b[np.lexsort((gid[b[:, 1]], b[:, 0]))]
        r, j = merge_pairs(gid, a[:, 0].copy(), a[:, 1].copy(), b[:, 0].copy(), b[:, 1].copy())
        o = np.lexsort((gid[pairs[:, 1]], pairs[:, 0]))
        assert np.array_equal(r, pairs[o, 0]) and np.array_equal(j, pairs[o, 1])


def _reference_contact_forces(x, gid, mat, rows, start, cand, ex_row, ex_j, pair_law, laws,
                              distance, factor, f, per):  # fmt: skip
    """The contact sum as it was written before the register walk: f[i] per pair."""
    from pmpar.kernels.laws import _S0

    pe = 0.0
    pairs = {}
    for a, i in enumerate(rows):
        pairs.setdefault(int(i), []).extend(int(j) for j in cand[start[a] : start[a + 1]])
    for i, j in zip(ex_row, ex_j, strict=True):
        pairs.setdefault(int(i), []).append(int(j))
    for i in sorted(pairs):
        for j in sorted(pairs[i], key=lambda j: gid[j]):
            dd = x[i] - x[j]
            for c in range(x.shape[1]):
                if per[c] > 0:
                    dd[c] -= per[c] * np.rint(dd[c] / per[c])
            r2 = 0.0
            for c in range(x.shape[1]):
                r2 += dd[c] * dd[c]
            if r2 >= distance * distance:
                continue
            r = math.sqrt(r2)
            k = factor * laws[pair_law[mat[i], mat[j]], _S0]
            over = distance - r
            if r > 0.0:
                for c in range(x.shape[1]):
                    f[i, c] += k * over / r * dd[c]
            if gid[i] < gid[j]:
                pe += 0.5 * k * over * over
    return pe


def test_contact_forces_are_the_pair_by_pair_sum_bitwise():
    # the register walk adds each pair's term to f[i] in the same order as adding
    # to f[i] pair by pair: bitwise the same forces and energy, 2D and 3D,
    # periodic or not, with pairs broken since the build (the merging walk)
    from pmpar.kernels import contact_forces

    rng = np.random.default_rng(11)
    laws = np.zeros((2, 20))
    laws[:, 2] = (3.0e5, 7.0e5)  # S0 of two laws (column _S0)
    pair_law = np.array([[0, 1], [1, 0]], dtype=np.int64)
    from pmpar.kernels.laws import _S0

    assert _S0 == 2
    for d, per in ((2, [0.0, 0.0]), (3, [0.0, 0.0, 0.0]), (3, [0.0, 0.0, 0.5])):
        n = 400
        x = rng.uniform(0.0, 1.0, size=(n, d))
        gid = rng.permutation(n).astype(np.int64)
        mat = rng.integers(0, 2, size=n).astype(np.int32)
        rows = np.sort(rng.choice(n, 150, replace=False)).astype(np.int32)
        cand, start = [], [0]
        for i in rows:
            js = [j for j in rng.choice(n, 12, replace=False) if j != i]
            cand += sorted(js, key=lambda j: gid[j])
            start.append(len(cand))
        cand = np.array(cand, dtype=np.int32)
        start = np.array(start, dtype=np.int64)
        ex = {(int(i), int(j)) for i, j in rng.integers(0, n, size=(60, 2)) if i != j}
        ex = sorted(ex, key=lambda p: (p[0], gid[p[1]]))
        ex_row = np.array([p[0] for p in ex], dtype=np.int64)
        ex_j = np.array([p[1] for p in ex], dtype=np.int64)
        per = np.array(per)
        f0 = rng.normal(size=(n, d))
        got, want = f0.copy(), f0.copy()
        args = (x, gid, mat, rows, start, cand, ex_row, ex_j, pair_law, laws, 0.12, 2.0)
        pe = contact_forces(*args, got, True, per)
        pe_want = _reference_contact_forces(*args, want, per)
        assert np.array_equal(got, want), (d, per)
        assert pe == pe_want and pe > 0.0
        assert not np.array_equal(got, f0)


def test_nearest_image_skips_the_divide_only_where_it_gives_d_itself():
    # _wrap divides only where |d| > L/2; below, d - L rint(d/L) is d itself: the same
    # bits as the formula for every separation (zeros compared as numbers: the formula
    # turns -0.0 into +0.0), periods that are not powers of two, the edges of L/2
    from numba import njit

    from pmpar.kernels import _half, _wrap

    @njit
    def wrap_all(a, L):
        out = np.empty_like(a)
        for k in range(a.shape[0]):
            out[k] = _wrap(a[k], L, _half(L))
        return out

    rng = np.random.default_rng(5)
    for L in (0.12247448713915890, 1.0, 0.3, 7.0e-3):
        h = 0.5 * L
        edges = [h, -h, 1.5 * L, -1.5 * L, L, -L, 0.0, 2.5 * L]
        edges += [np.nextafter(e, s) for e in edges for s in (-np.inf, np.inf)]
        a = np.concatenate([rng.uniform(-3.0 * L, 3.0 * L, 20000), np.array(edges)])
        got = wrap_all(a, L)
        want = a - L * np.rint(a / L)
        assert np.array_equal(got, want), L
        nz = want != 0.0
        assert got[nz].tobytes() == want[nz].tobytes()
        assert np.array_equal(wrap_all(a, 0.0), a)  # not periodic: d itself


def _reference_candidates(x, gid, n_owned, reach, nbr, state, per):
    """Every owned row's unbonded partners closer than ``reach``, sorted by gid, brute force."""
    from pmpar.kernels import INTACT, WRAP

    n, d = x.shape
    lists = {}
    for i in range(n_owned):
        sep = x[i] - x  # the nearest image where periodic (the formula _wrap gives)
        for c in range(d):
            if per[c] > 0.0:
                sep[:, c] -= per[c] * np.rint(sep[:, c] / per[c])
        r2 = np.zeros(n)
        for c in range(d):  # in axis order, as the kernel sums
            r2 = r2 + sep[:, c] * sep[:, c]
        bonded = {int(nbr[i, s]) for s in range(nbr.shape[1]) if state[i, s] in (INTACT, WRAP)}
        js = [j for j in np.flatnonzero(r2 < reach * reach) if j != i and j not in bonded]
        if js:
            lists[i] = sorted(js, key=lambda j: gid[j])
    return lists


@pytest.mark.parametrize("d", [2, 3])
def test_candidate_lists_are_the_brute_force_ones(d):
    # owned rows and ghosts, bonds intact, broken and across a period, a periodic axis
    # with only 3-4 cells, rows on cell edges and at the same place: the Verlet lists
    # (rows, CSR offsets, partners) are those of an all-pairs search
    from pmpar.kernels import BROKEN, INTACT, NO_BOND, WRAP, contact_candidates

    rng = np.random.default_rng(11 + d)
    reach = 1.3e-3
    box = np.array([9e-3, 4.5e-3, 3.2e-3][:d])
    n, n_owned = 700, 520
    # periodic along no axis, along one of 6 cells, of 3 cells, of 2 (each cell once)
    for per_axis in (None, 0, 1) + ((2,) if d == 3 else ()):
        per = np.zeros(d)
        if per_axis is not None:
            per[per_axis] = box[per_axis]
        x = rng.uniform(0.0, 1.0, (n, d)) * box
        x[10] = x[11]  # two rows at the same place
        x[20, 0] = x[21, 0] + reach  # cell edges, one reach apart
        x[30:40, 0] = np.round(x[30:40, 0] / reach) * reach
        gid = rng.permutation(10 * n)[:n].astype(np.int64)
        z = 6 if d == 2 else 12
        nbr = np.full((n_owned, z), -1, dtype=np.int32)
        state = np.full((n_owned, z), NO_BOND, dtype=np.int8)
        for i in range(n_owned):  # partners among the nearest rows, in every state
            near = np.argsort(np.sum((x - x[i]) ** 2, axis=1))[1 : z + 1]
            nbr[i] = near
            state[i] = rng.choice([NO_BOND, INTACT, INTACT, BROKEN, WRAP], size=z)
        for scratch in (np.zeros((0, d)), np.full((n + 5, d), np.nan)):
            rows, start, cand = contact_candidates(x, gid, n_owned, reach, nbr, state, scratch, per)
            got = {int(r): list(cand[start[k] : start[k + 1]]) for k, r in enumerate(rows)}
            want = _reference_candidates(x, gid, n_owned, reach, nbr, state, per)
            assert got == want, per_axis
            assert list(rows) == sorted(want) and start[0] == 0 and start[-1] == len(cand)
        assert sum(len(v) for v in want.values()) > 2 * n_owned  # the test sees pairs


@pytest.mark.parametrize("d", [2, 3])
def test_pushed_contact_pairs_give_the_pulled_sums_bitwise(d):
    # each pair between rows without a ghost partner computed once, minus its term added
    # to the partner: the same forces and energy, bit for bit, as every row computing
    # every pair; with ghosts, pairs broken since the build (some to ghosts: those rows
    # pull from then on), a periodic axis, and rows at one place
    from pmpar.kernels import INTACT, contact_candidates, contact_forces, contact_push_plan
    from pmpar.kernels.laws import _S0

    rng = np.random.default_rng(3 + d)
    n, n_owned, reach, distance = 900, 700, 1.3e-3, 1.0e-3
    box = np.array([9e-3, 6e-3, 4e-3][:d])
    laws = np.zeros((2, 20))
    laws[:, _S0] = (3.0e5, 7.0e5)
    pair_law = np.array([[0, 1], [1, 0]], dtype=np.int64)
    for per_axis in (None, 1):
        per = np.zeros(d)
        if per_axis is not None:
            per[per_axis] = box[per_axis]
        x = rng.uniform(0.0, 1.0, (n, d)) * box
        x = x[np.argsort(x[:, 0])]  # the ghosts beyond the owned rows along x, as a slab's
        x[5] = x[6]
        # and a few ghosts next to rows far from the others, bonded to them at the build:
        # when the bond breaks, the row gains a ghost partner and must pull from then on
        lone = np.array([40, 200, 360])  # (2 mm apart along x: beyond reach of each other)
        x[n_owned : n_owned + len(lone)] = x[lone] + 0.05 * distance / np.sqrt(d)
        # owned rows in id order; the ghosts' ids below and above theirs (two neighbours)
        ids = np.sort(rng.permutation(10 * n)[:n]).astype(np.int64)
        gid = np.concatenate(
            [ids[100 : 100 + n_owned], rng.permutation(np.r_[ids[:100], ids[100 + n_owned :]])]
        )
        mat = rng.integers(0, 2, size=n).astype(np.int32)
        # pairs bonded at the build that broke since (the merged lists): close pairs,
        # both ends where both are owned, one end where the partner is a ghost
        z = 6 if d == 2 else 12
        nbr = np.full((n_owned, z), -1, dtype=np.int32)
        state = np.zeros((n_owned, z), dtype=np.int8)
        used = np.zeros(n_owned, dtype=np.int64)
        broke = []
        for i in np.concatenate([lone, rng.permutation(n_owned)[:150]]):
            r = np.sqrt(np.sum((x - x[i]) ** 2, axis=1))
            close = np.flatnonzero((r < 0.9 * distance) & (np.arange(n) != i))
            for j in close[np.argsort(r[close])][:2]:  # the nearest two
                if used[i] == z or (j < n_owned and used[j] == z) or (i, j) in broke:
                    continue
                for a, b in ((i, j), (j, i)) if j < n_owned else ((i, j),):
                    nbr[a, used[a]], state[a, used[a]] = b, INTACT
                    used[a] += 1
                    broke.append((int(a), int(b)))
        rows, start, cand = contact_candidates(
            x, gid, n_owned, reach, nbr, state, np.zeros((0, d)), per
        )
        lists = {int(i): set(cand[start[t] : start[t + 1]]) for t, i in enumerate(rows)}
        for i, js in lists.items():  # symmetric between owned rows, as the push needs
            assert all(i in lists[j] for j in js if j < n_owned)
        fwd, pull = contact_push_plan(gid, n_owned, rows, start, cand)
        assert 0 < np.count_nonzero(pull) < len(rows)  # rows of both kinds
        broke.sort(key=lambda p: (p[0], gid[p[1]]))
        ex_row = np.array([p[0] for p in broke], dtype=np.int64)
        ex_j = np.array([p[1] for p in broke], dtype=np.int64)
        to_ghost = ex_row[ex_j >= n_owned]
        assert np.any(pull[to_ghost] == 0) and len(ex_row) > 100  # rows that now pull
        pull[to_ghost] = 1  # as Simulation._add_contact_pairs
        f0 = rng.normal(size=(n_owned, d))
        pushed, pulled = f0.copy(), f0.copy()
        args = (x, gid, mat, rows, start, cand, ex_row, ex_j, pair_law, laws, distance, 2.0)
        pe_push = contact_forces(*args, pushed, True, per, fwd, pull)
        pe_pull = contact_forces(*args, pulled, True, per)
        assert pulled.tobytes() == pushed.tobytes(), per_axis
        assert pe_push == pe_pull > 0.0
        assert not np.array_equal(pushed, f0)


def _crush_deck(kind, v=40.0, steps=300, periodic=False):
    """Two blocks colliding fast enough that the wave crushes them (bonds break at 0.3 %).

    ``periodic``: periodic across the blocks' width, y (a whole number of periods).
    """
    if periodic and kind == "triangular":
        w = 0.103923048
        text = TWO_BLOCKS.format(
            kind=kind, size=f"[0.205, {w}]", a_min="[0.0, 0.0]", a_max=f"[0.08, {w}]",
            b_min="[0.125, 0.0]", b_max=f"[0.205, {w}]", va=f"[{v}, 0.0]", vb=f"[{-v}, 0.0]",
        )  # fmt: skip
    elif periodic:
        w = 0.0692820323
        text = TWO_BLOCKS.format(
            kind=kind, size=f"[0.105, {w}, 0.04]", a_min="[0.0, 0.0, 0.0]",
            a_max=f"[0.04, {w}, 0.04]", b_min="[0.065, 0.0, 0.0]", b_max=f"[0.105, {w}, 0.04]",
            va=f"[{v}, 0.0, 0.0]", vb=f"[{-v}, 0.0, 0.0]",
        )  # fmt: skip
    else:
        text = _deck(kind, v)
    if periodic:
        text = text.replace("[lattice]\n", '[lattice]\nperiodic = ["y"]\n')
    text = text.replace("r_t = 1.5", "r_t = 1.003\nr_c = 0.997")
    return text.replace("steps = 1\n", f"steps = {steps}\n")


#: a 2D block periodic along x, shaken apart: the slabs go along y, so a bond across
#: the period joins a row to one further on through a backward slot (a review of the
#: contact runs found them losing such a pair's contact once the bond broke after a
#: build)
SHAKEN_PERIODIC_X = """
[lattice]
kind = "triangular"
periodic = ["x"]
spacing = 0.01
size = [0.2, 0.2]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.003
r_c = 0.997
[initial]
random_velocity = 5.0
[run]
steps = 400
thermo_every = 1
"""


def _reference_forces(sim):
    """Bond and contact forces on the owned rows (one rank) by brute force, the contact
    energy and the pairs in contact: every intact bond by its law (the nearest image
    across a period), and every pair not joined by one and closer than the contact
    distance, ``F = k (d_c - r)``, broken bond or not (the step's kernels sum the former
    in the bond's slot, the others from the lists)."""
    from pmpar.kernels import INTACT, WRAP, _force
    from pmpar.kernels.laws import _S0

    st = sim.store
    n = st.n_owned
    x = st.x[:n]
    per = sim.period
    d = x[:, None, :] - x[None, :, :]  # d[i, j] = x_i - x_j
    for c in range(x.shape[1]):
        if per[c] > 0.0:
            d[..., c] -= per[c] * np.rint(d[..., c] / per[c])
    r = np.sqrt((d * d).sum(-1))
    bonded = np.zeros((n, n), bool)
    f = np.zeros_like(x)
    for i in range(n):
        for s in range(st.nbr.shape[1]):
            if st.state[i, s] in (INTACT, WRAP):
                j = st.nbr[i, s]
                bonded[i, j] = True
                law = sim.pair_law[st.mat[i], st.mat[j]]
                f[i] += _force(law, r[i, j], sim.law_table) / r[i, j] * d[i, j]
    dc = sim.contact_distance
    k = sim.contact.stiffness * sim.law_table[sim.pair_law[st.mat][:, st.mat], _S0]
    touch = (r < dc) & ~bonded & ~np.eye(n, dtype=bool)
    c = np.where(touch, k * (dc - r) / np.where(touch, r, 1.0), 0.0)
    f += (c[..., None] * d).sum(1)
    pe = 0.25 * np.sum(np.where(touch, k * (dc - r) ** 2, 0.0))  # (each pair twice)
    return f, pe, int(np.count_nonzero(touch)) // 2


@pytest.mark.parametrize(
    "kind", ["triangular", "fcc", "periodic", "shaken_periodic_x", "with_friction"]
)
def test_contact_over_broken_bonds_is_the_brute_force_sum(kind):
    """Every pair in reach is pushed apart once, and only once: the broken bonds' contact
    in the bond kernels (vectorised runs and scalar rows, a bond across a period broken
    since the build) and the lists' pairs together give the brute-force sum of bonds and
    contacts, and its energy. (With friction the lists hold every pair, and the contact
    kernel takes its share of them: a friction of 1e-12 adds nothing measurable.)"""
    if kind == "shaken_periodic_x":
        text, steps = SHAKEN_PERIODIC_X, 400
    else:
        text = _crush_deck("fcc" if kind == "fcc" else "triangular", periodic=kind == "periodic")
        steps = 300
    if kind == "with_friction":
        text += "[contact]\nfriction = 1e-12\n"
    sim = make_sim(text)
    assert bool(sim.friction) == (kind == "with_friction")
    seen = 0
    for k in range(steps):
        if k % 50 == 49:
            # without energies (the vectorised runs), then with (the scalar rows; the
            # bonds that broke in the first call are broken bonds in contact now)
            sim.compute_forces(want_energy=False)
            f_runs = sim.f.copy()
            sim.compute_forces(want_energy=True)
            f_ref, pe_ref, pairs = _reference_forces(sim)
            scale = np.abs(f_ref).max()
            assert np.abs(f_runs - f_ref).max() <= 1e-9 * scale, k
            assert np.abs(sim.f - f_ref).max() <= 1e-9 * scale, k
            assert sim.pe_contact_local == pytest.approx(pe_ref, rel=1e-9, abs=1e-30), k
            seen = max(seen, pairs)
            sim.integrate(True)
        else:
            sim.step()
    n = sim.store.n_owned
    assert sim.broken_local > n // 4 and seen > n // 10, (sim.broken_local, seen, n)  # crushed


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_a_rebuild_keeps_the_bond_plan_only_as_a_new_one_would_be(kind):
    """Crushing blocks on one rank (no particle migrates): at every rebuild the bond
    plan, the runs' cuts and their spans (found again from the states) are those a new
    plan and new runs give; the kept spans do follow the bonds broken since."""
    sim = make_sim(_crush_deck(kind))
    st = sim.store
    on = sim.contact.enabled
    seen = {"kept": 0, "refreshed": 0}
    rebuild = sim.rebuild

    def checked_rebuild():
        kept = sim.n_plans_kept
        old = sim.runs[4].copy() if getattr(sim, "runs", None) is not None else None
        rebuild()
        n = st.n_owned
        plan = kernels.bond_plan(st.nbr, st.state, n, sim.backward, on)
        runs = kernels.bond_runs(st.nbr, st.state, sim.forward_slots, plan[0], plan[1], st.mat,
                                 sim.pair_law, sim.law_table, n_own=n, contact=on)  # fmt: skip
        assert sim.plan[:2] == plan[:2] and np.array_equal(sim.plan[2], plan[2])
        for a, b in zip(sim.runs, runs, strict=True):
            if a.ndim < 3:  # starts, offs, order, vec, law
                assert np.array_equal(a, b)
        vec = runs[3]
        assert np.array_equal(sim.runs[4][vec], runs[4][vec])
        if sim.n_plans_kept > kept:
            seen["kept"] += 1
            seen["refreshed"] += not np.array_equal(old[vec], runs[4][vec])

    sim.rebuild = checked_rebuild
    for _ in range(300):
        sim.step()
    assert sim.broken_local > st.n_owned // 4  # crushed
    assert seen["kept"] > 2 and seen["refreshed"] > 0, (seen, sim.n_rebuilds)
    kept = sim.n_plans_kept
    sim.rebuild()
    assert sim.n_plans_kept == kept + 1
    # a slot whose class changes (a bond the lattice never had, marked broken: a partner
    # the row would need, and that is not here) makes a new plan
    i, s = np.argwhere(st.state[: st.n_owned] == kernels.NO_BOND)[0]
    st.state[i, s] = kernels.BROKEN
    sim.rebuild()
    assert sim.n_plans_kept == kept + 1
    # and so does a partner the row needed and no longer does (an intact bond taken out,
    # both ends)
    i, s = np.argwhere(st.state[: st.n_owned] == kernels.INTACT)[0]
    st.state[i, s] = st.state[st.nbr[i, s], sim.opposite[s]] = kernels.NO_BOND
    sim.rebuild()
    assert sim.n_plans_kept == kept + 1


@pytest.mark.mpi
def test_kept_bond_plans_are_new_ones_on_1_2_3_ranks():
    """Crushing blocks periodic across their width, slabs across the blocks, on 1, 2
    and 3 ranks: at every rebuild that keeps its bond plan (ghost partners, broken bonds
    across the period and the slab faces) it is the one a new plan gives, and the run
    is bitwise the run that makes a new plan at every rebuild
    (tests/mpi_scripts/keep_plans_ranks.py)."""
    from conftest import SCRIPTS, run_mpi

    states = []
    for n in (1, 2, 3):
        r = run_mpi(n, [str(SCRIPTS / "keep_plans_ranks.py")], timeout=240)
        assert r.returncode == 0, r.stderr[-3000:]
        lines = r.stdout.splitlines()
        got = [ln for ln in lines if ln.startswith("state ")]
        assert len(got) == 2 and got[0] == got[1], r.stdout
        states.append(got[0])
        kept = [ln.split() for ln in lines if ln.startswith("kept ")][0]
        assert int(kept[1]) > 2 * n and int(kept[3]) > 200, r.stdout  # kept; bonds broke
    assert states[0] == states[1] == states[2], states


def test_a_checkpoint_read_makes_a_new_bond_plan(tmp_path):
    """The rows a checkpoint brings are not those the kept plan was made for: the next
    rebuild makes a new one."""
    from pmpar.io import checkpoint

    a = make_sim(_crush_deck("triangular"))
    for _ in range(100):
        a.step()
    ck = tmp_path / "ck.h5"
    checkpoint.write(a, ck, {"frames": 0, "observations": 0, "broken_rows": 0})
    b = make_sim(_crush_deck("triangular"))
    for _ in range(20):
        b.step()
    assert b._slot_cls is not None
    checkpoint.read(b, ck)
    kept = b.n_plans_kept
    b.step()
    assert b.n_plans_kept == kept and b.n_rebuilds > 0


@pytest.mark.mpi
def test_a_crushed_2d_block_is_bitwise_the_same_on_1_2_3_ranks(tmp_path):
    """Broken bonds in contact in the bond kernels' runs and rows, with ghosts, pulling rows
    and slab faces."""
    _frames_on_1_2_3_ranks(tmp_path, _crush_deck("triangular", steps=400), 200)
