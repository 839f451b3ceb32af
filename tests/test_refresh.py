"""Refreshing the few fast rows' contact pairs instead of rebuilding every list.

``Simulation._refresh`` meets a rebuild request by searching new contact pairs
for the rows that moved more than skin/4 (pellets flying at a plate here) when
there are few of them and they lie away from the slab faces. The claims: no
contact is ever missed (every unbonded pair within the contact distance is in
the lists at every step, checked by brute force), a run is bitwise the same
with and without refreshes, on any number of ranks, and the kernel finds what
a brute-force search finds.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from conftest import SCRIPTS, run_mpi
from helpers import contact_pairs, make_sim

from pmpar import kernels
from pmpar.kernels.state import _bonded

# an FCC plate (z < 0.025 m) and three pellets 20 mm above it flying down at
# 150 m/s: a few dozen fast rows, far from the slab cut at x = 0.08 m on 2 ranks
# (the slab axis is x, the longest); they strike the plate and break bonds
PELLETS = """
[lattice]
kind = "{kind}"
spacing = 0.01
size = {size}
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.03
[[region]]
material = "m"
shape = "box"
min = {low}
max = {plate}
{pellets}
[[initial.region]]
shape = "box"
min = {fly_min}
max = {high}
velocity = {fly_v}
[initial]
random_velocity = 2.0
seed = 3
[contact]
enabled = true
[run]
steps = 300
thermo_every = 100
"""


def pellets_deck(kind: str = "fcc") -> str:
    if kind == "fcc":
        # wide ones in the slabs, slim ones (one cell) on either side of the cuts of
        # 2 ranks (x = 0.08 m) and 3 (0.053, 0.107 m): in the send lists of a face
        xs = [(0.015, 0.03), (0.044, 0.051), (0.071, 0.078), (0.082, 0.089), (0.109, 0.116),
              (0.125, 0.14)]  # fmt: skip
        boxes = [([a, 0.02, 0.045], [b, 0.035, 0.06]) for a, b in xs]
        size, plate, fly_min, fly_v = (
            "[0.16, 0.06, 0.06]",
            "[1.0, 1.0, 0.025]",
            "[-1.0, -1.0, 0.04]",
            "[0.0, 0.0, -150.0]",
        )
    else:
        boxes = [([0.015, 0.045], [0.035, 0.06]), ([0.05, 0.045], [0.07, 0.06]),
                 ([0.12, 0.045], [0.14, 0.06])]  # fmt: skip
        size, plate, fly_min, fly_v = (
            "[0.16, 0.06]",
            "[1.0, 0.025]",
            "[-1.0, 0.04]",
            "[0.0, -150.0]",
        )
    pellets = "".join(
        f'[[region]]\nmaterial = "m"\nshape = "box"\nmin = {lo}\nmax = {hi}\n' for lo, hi in boxes
    )
    d = 3 if kind == "fcc" else 2
    return PELLETS.format(kind=kind, size=size, plate=plate, pellets=pellets, fly_min=fly_min,
                          fly_v=fly_v, low=[-1.0] * d, high=[1.0] * d)  # fmt: skip


def _final(sim) -> tuple:
    st = sim.store
    n = st.n_owned
    o = np.argsort(st.gid[:n])
    return st.gid[:n][o], st.x[:n][o], st.v[:n][o], st.state[:n][o]


def unlisted_contacts(sim, x=None) -> int:
    """Unbonded pairs of owned rows within the contact distance that no list holds.

    (The partners among this rank's rows, owned and ghost; brute force. ``x``: the
    positions with the ghosts' current, st.x by default.)
    """
    st = sim.store
    n = st.n_owned
    x = st.x if x is None else x
    d2 = ((x[:n, None, :] - x[None, :, :]) ** 2).sum(-1)
    near = d2 < sim.contact_distance**2
    near[np.arange(n), np.arange(n)] = False
    for i in range(n):  # bonded pairs are not contacts
        for s in range(st.nbr.shape[1]):
            j = st.nbr[i, s]
            if j >= 0 and _bonded(st.state[i, s]):
                near[i, j] = False
    visit, vstart, partner = kernels.merged_contact_lists(
        st.gid, sim.c_rows, sim.c_start, sim.c_cand, sim.c_ex_row, sim.c_ex_j
    )
    listed = np.zeros_like(near)
    for t, i in enumerate(visit):
        listed[i, partner[vstart[t] : vstart[t + 1]]] = True
    # and the broken bonds' pairs, whose contact the bond kernels sum in the slot
    i, j = np.nonzero(near & ~listed)
    slots = kernels.pairs_in_slots(x, st.nbr, st.state, sim.period, i, j)
    return int(np.count_nonzero(~slots))


@pytest.mark.parametrize("kind", ["fcc", "triangular"])
def test_no_contact_is_missed_between_refreshes(kind):
    """At every step of a run with refreshes, every unbonded pair closer than the contact
    distance is in the lists (brute force over all pairs)."""
    sim = make_sim(pellets_deck(kind))
    missed = 0
    for _ in range(sim.n_steps):
        sim.step()
        if sim._need_rebuild:
            continue  # (the lists are brought up to date at the next step's start)
        missed += unlisted_contacts(sim)
    assert sim.n_refreshes > 20
    assert sim.broken_local > 0 and contact_pairs(sim) > 0
    assert missed == 0


@pytest.mark.parametrize("kind", ["fcc", "triangular"])
def test_refreshes_leave_the_run_bitwise_unchanged(kind):
    out = []
    for refresh in (False, True):
        sim = make_sim(pellets_deck(kind))
        sim.refresh_lists = refresh
        for _ in range(sim.n_steps):
            sim.step(want_energy=sim.step_index % 50 == 0)
        out.append((_final(sim), sim.n_rebuilds, sim.n_refreshes, sim.broken_local))
    (a, rb0, rf0, b0), (b, rb1, rf1, b1) = out
    assert rf0 == 0 and rf1 > 20 and rb1 < rb0 / 3  # most requests met by a refresh
    assert b0 == b1 > 0
    for u, w in zip(a, b, strict=True):
        assert np.array_equal(u, w)


def test_refresh_pairs_finds_what_brute_force_finds():
    """Rows moved far (into the plate, across a period) get every unbonded pair within
    the reach that the lists lack (the Verlet lists and the pairs added since, broken
    or refreshed), each once per end, none already listed."""
    text = pellets_deck("fcc").replace(
        "size = [0.16, 0.06, 0.06]", 'size = [0.16, 0.0692820323, 0.06]\nperiodic = ["y"]'
    )
    sim = make_sim(text)
    for _ in range(130):  # pellets strike: pairs broken and refreshed since the build
        sim.step()
    assert len(sim.c_ex_row) > 0 and sim.n_refreshes > 0
    st = sim.store
    n = st.n_owned
    per = sim.period
    assert per[1] > 0
    rng = np.random.default_rng(1)
    query = np.sort(rng.choice(n, size=12, replace=False)).astype(np.int64)
    # move them by up to 2 r0, some across the periodic boundary
    st.x[query] += rng.uniform(-2, 2, size=(12, 3)) * sim.lattice.r0
    st.x[query[:3], 1] += per[1] * 0.5
    reach = sim.contact_distance + sim.skin
    none = np.zeros(0, dtype=np.int64)
    rows, js = kernels.refresh_pairs(
        st.x, st.gid, n, reach, st.nbr, st.state, sim.period, query, none, sim.c_rows,
        sim.c_start, sim.c_cand, sim.c_ex_row, sim.c_ex_j,
    )  # fmt: skip
    found = set(zip(rows.tolist(), js.tolist(), strict=True))
    assert len(found) == len(rows)  # each directed pair once
    # brute force: nearest image, unbonded, not listed
    visit, vstart, partner = kernels.merged_contact_lists(
        st.gid, sim.c_rows, sim.c_start, sim.c_cand, sim.c_ex_row, sim.c_ex_j
    )
    listed = set()
    for t, i in enumerate(visit):
        listed |= {(int(i), int(p)) for p in partner[vstart[t] : vstart[t + 1]]}
    want = set()
    for i in query:
        s = st.x[:n] - st.x[i]
        for c in range(3):
            if per[c] > 0:
                s[:, c] -= per[c] * np.round(s[:, c] / per[c])
        for k in np.nonzero((s * s).sum(1) < reach * reach)[0]:
            bonded = any(st.nbr[i, q] == k and _bonded(st.state[i, q])
                         for q in range(st.nbr.shape[1]))  # fmt: skip
            if k != i and not bonded and (int(i), int(k)) not in listed:
                want.add((int(i), int(k)))
                want.add((int(k), int(i)))
    assert len(want) > 20
    assert found == want


def test_the_lowered_limit_keeps_the_worst_case_pair():
    """The case the limit (skin - s)/2 after a refresh is made for, built by hand.

    A plate row k has moved 0.99 s from its reference (not refreshed); a pellet
    row i is put just beyond the lists' reach from it, on the far side, and
    refreshed, so
    the pair is not listed. Then i closes by just under the new limit D and k
    moves back through its reference to D on the other side: the pair closes
    by 2 D + 0.99 s and ends just outside the contact distance, with no row
    past the limit. Had the limit stayed skin/2, it would be inside, unlisted.
    """
    sim = make_sim(pellets_deck("fcc"))
    sim.step()  # the build
    st = sim.store
    n = st.n_owned
    x = st.x[:n]
    r0 = sim.lattice.r0
    up = np.array([0.0, 0.0, 1.0])
    plate = np.flatnonzero((x[:, 2] < 0.03) & (np.abs(x[:, 0] - 0.1) < 0.006) & (x[:, 1] < 0.012))
    k = plate[np.argmax(x[plate, 2])]
    i = np.flatnonzero((x[:, 2] > 0.04) & (x[:, 0] < 0.035))[0]
    s = sim.REFRESH_SKINS * sim.skin
    reach = sim.contact_distance + sim.skin
    k_ref = sim.x_org + sim.x_ref[k].astype(np.float64)
    x[k] = k_ref - 0.99 * s * up  # away from where i will be
    x[i] = x[k] + (reach + 0.01 * r0) * up
    sim._need_rebuild = sim._refresh_ok = sim._exact = True
    sim.update_lists()
    assert sim.n_refreshes == 1 and sim.n_rebuilds == 1
    D = 0.99 * np.sqrt(sim._limit2)
    assert D < 0.5 * sim.skin - 0.1 * s  # lowered
    x[i] -= D * up
    x[k] = k_ref + D * up  # towards i: 0.99 s + D since the refresh
    m2 = kernels.max_displacement2(st.x, sim.x_org, sim.x_ref, st.state, True, n)
    assert m2 <= sim._limit2  # the check would not ask for a rebuild: the lists must hold
    gap = np.linalg.norm(x[i] - x[k]) - sim.contact_distance
    assert 0.0 < gap < 0.05 * sim.skin  # at the edge: the limit is sharp
    assert unlisted_contacts(sim) == 0


def test_refresh_needs_few_rows_away_from_the_faces():
    """A rebuild request with more fast rows than REFRESH_MAX_ROWS rebuilds every list."""
    sim = make_sim(pellets_deck("fcc"))
    sim.REFRESH_MAX_ROWS = 5  # (the pellets have more rows than that)
    for _ in range(120):
        sim.step()
    assert sim.n_refreshes == 0 and sim.n_rebuilds > 10


def _hash_line(stdout: str) -> str:
    lines = [ln for ln in stdout.splitlines() if ln.startswith("state ")]
    assert len(lines) == 1, stdout
    return lines[0]


def test_refreshes_on_1_2_3_ranks_bitwise():
    """The pellets on 1, 2 and 3 ranks, with refreshes and without: one final state, and
    no pair within the contact distance missing from the lists or the rank at any step.

    Slim pellets next to the cuts are refreshed while they are ghosts of the
    neighbouring slab (tests/mpi_scripts/refresh_ranks.py, which also moves a row to
    the cut by hand: without telling the neighbour, or refreshing a row that is not
    its ghost, a pair would be missed).
    """
    lines = []
    for n in (1, 2, 3):
        r = run_mpi(n, [str(SCRIPTS / "refresh_ranks.py")], timeout=240)
        assert r.returncode == 0, r.stderr[-3000:]
        lines.append(_hash_line(r.stdout))
        counts = [ln for ln in r.stdout.splitlines() if ln.startswith("refreshes ")]
        assert len(counts) == 1, r.stdout
        assert int(counts[0].split()[1]) > 20, r.stdout
        assert "missed 0" in r.stdout.splitlines(), r.stdout
        # a row refreshed next to the cut: named to the neighbour, no pair missed;
        # one the neighbour does not hold: a rebuild
        assert "teleport 0 1 1" in r.stdout.splitlines() or n == 1, r.stdout
    assert lines[0] == lines[1] == lines[2], lines


def state_hash(parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(np.ascontiguousarray(p).tobytes())
    return h.hexdigest()
