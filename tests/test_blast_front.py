"""The blast's front search: sharing a line's force with depth, and series names that collide."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import make_sim

from pmpar.errors import DeckError

PLATE = """
[lattice]
kind = "{kind}"
spacing = 0.01
size = {size}
[[material]]
name = "light"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[material]]
name = "heavy"
density = 3000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[region]]
material = "light"
shape = "all"
[[region]]
material = "heavy"
shape = "box"
min = {hmin}
max = {hmax}
[[load]]
kind = "blast"
name = "blast"
face = "{face}"
P0 = 1.0e6
td = 1.0e-3
depth = 2.5
[run]
steps = 3
"""

CASES = {
    "tri-xmin": dict(
        kind="triangular", size="[0.2, 0.1]", face="xmin", hmin="[0.0, 0.0]", hmax="[0.012, 0.05]"
    ),  # fmt: skip
    "fcc-zmax": dict(
        kind="fcc",
        size="[0.06, 0.06, 0.08]",
        face="zmax",
        hmin="[0.0, 0.0, 0.07]",
        hmax="[0.03, 0.06, 0.08]",
    ),  # fmt: skip
}


@pytest.mark.parametrize("case", list(CASES))
def test_depth_shares_each_lines_force_by_mass_among_the_particles_behind_its_front(case):
    sim = make_sim(PLATE.format(**CASES[case]))
    blast = sim.loads[0]
    sim.step()
    st = sim.store
    rows, f = blast.rows_now, blast.f_now
    ax, sign = blast.axis, blast.sign
    lines = blast._lines(st.x0, st.n_owned)[rows]  # the step acted at x_0
    m = sim.mass_of_mat[st.mat[rows]]
    per_line = {}
    for k, fk, mk in zip(lines, f, m, strict=True):
        per_line.setdefault(k, []).append((fk, mk, k))
    assert len(per_line) == blast.n_loaded > 0
    depth = 2.5 * sim.lattice.r0
    for k, items in per_line.items():
        fk = np.array([a for a, _, _ in items])
        mk = np.array([b for _, b, _ in items])
        assert fk.sum() == pytest.approx(sign * 1.0e6 * blast.area_per_line, rel=1e-12)
        np.testing.assert_allclose(fk / mk, fk[0] / mk[0], rtol=1e-12)  # by mass
        on = blast._lines(st.x0, st.n_owned) == k
        c = sign * st.x0[:, ax]
        assert len(items) == np.count_nonzero(on & (c <= c[on].min() + depth)) >= 2
    assert np.any(st.mat[rows] == 1) and np.any(st.mat[rows] == 0)  # both materials loaded


def test_a_series_name_that_collides_is_refused():
    text = PLATE.format(**CASES["tri-xmin"])
    with pytest.raises(DeckError, match=r"probe\[0\]\.name: its series 'blast_work'"):
        make_sim(text + '[[probe]]\nname = "blast_work"\npoint = [0.1, 0.05]\n')
    with pytest.raises(DeckError, match=r"load\[0\]\.name: 'external' is the name"):
        make_sim(text.replace('name = "blast"', 'name = "external"'))


def _crumbling(kind: str) -> str:
    """The two-material plate of CASES, with bonds that the pulse breaks at once."""
    text = PLATE.format(**CASES[kind]).replace("r_t = 1.5", "r_t = 1.002\nr_c = 0.995")
    return text.replace("P0 = 1.0e6", "P0 = 3.0e7").replace("steps = 3", "steps = 1")


@pytest.mark.parametrize("case", list(CASES))
def test_the_fronts_searched_within_a_limit_are_those_over_every_row(case, monkeypatch):
    """The blast's front search looks at the rows no deeper than a limit, and
    searches every row again where a line has no row within it: whatever the
    limit, the fronts, their ids and rows, and so the run, are bit for bit those
    of a search over every row, while the crumbling face's rubble leaves lines and
    deep rows come to the front. Both searches must happen in the run."""
    import math

    from pmpar.loads.blast import Blast

    limits = []
    search = Blast._search
    rows_for = Blast._rows_for
    lists = []  # the lengths of the row lists made for the searches within a limit

    def spy(self, sim, x, n, limit):
        limits.append(limit)
        return search(self, sim, x, n, limit)

    def spy_rows(self, sim, x, n, limit):
        key = self._rows_key, self._rows_reach
        rows = rows_for(self, sim, x, n, limit)
        if (self._rows_key, self._rows_reach) != key:
            lists.append(len(rows))
        # every row within the limit is among them
        within = np.flatnonzero(~(self.sign * x[:n, self.axis] > limit))
        assert np.all(np.isin(within, rows)), (limit, self._rows_reach)
        return rows

    monkeypatch.setattr(Blast, "_search", spy)
    monkeypatch.setattr(Blast, "_rows_for", spy_rows)
    fast = make_sim(_crumbling(case))
    every = make_sim(_crumbling(case))
    every.loads[0]._margin = math.inf  # its limit is always inf: every row is searched
    blast, st = fast.loads[0], fast.store
    steps = 0
    ax, sign, depth = blast.axis, blast.sign, blast.depth
    while fast.time < 2.0e-4:
        x = st.x[: st.n_owned].copy()
        fast.step()
        every.step()
        steps += 1
        # the rows that carried the force: within depth behind their line's front
        lines = blast._lines(x, len(x))
        c = sign * x[:, ax]
        on = (lines >= 0) & blast.loaded[np.maximum(lines, 0)]
        front = np.full(blast.n_lines, np.inf)
        np.minimum.at(front, lines[on], c[on])
        want = np.flatnonzero(on & (c <= front[np.maximum(lines, 0)] + depth))
        np.testing.assert_array_equal(np.sort(blast.rows_now), want)
        if steps % 10 == 0:  # any limit gives the same fronts as a search of every row
            # (copies: the fronts, ids and rows are views of the search's buffers)
            want = [a.copy() for a in blast._fronts(fast, st.x, st.n_owned)]
            deepest = blast._deepest
            for lim in (-math.inf, deepest - fast.lattice.r0, deepest, deepest + 1e-3, math.inf):
                blast._limit = lim
                got = blast._fronts(fast, st.x, st.n_owned)
                for g, w in zip(got, want, strict=True):
                    np.testing.assert_array_equal(g, w)
    row = fast.totals(*fast.step(want_energy=True))
    every.step(want_energy=True)
    n = st.n_owned
    assert np.array_equal(st.x[:n], every.store.x[:n])
    assert np.array_equal(st.v[:n], every.store.v[:n])
    assert row["broken_bonds"] > 50  # the face crumbled
    finite = [lim for lim in limits if lim != math.inf]
    assert len(finite) > steps // 2  # the search within the limit did the work ...
    # ... and where a line had no row within it, every row was searched again
    pairs = zip(limits[:-1], limits[1:], strict=True)
    redone = sum(a != math.inf and b == math.inf for a, b in pairs)
    assert redone > 0
    # the searches within a limit read lists of the rows near the face, made again as
    # the front went deeper (and after rebuilds)
    assert len(lists) > 3 and min(lists) < n, (lists, n)


def test_the_rows_a_search_within_a_limit_reads_hold_every_row_within_it():
    """The blast's list of rows near the face: every row no deeper than the limit is in it,
    it is made once while the limit moves less than a skin, and made again past that and
    after a rebuild; beyond the current positions, or a limit of inf, every row."""
    import math

    sim = make_sim(PLATE.format(**CASES["tri-xmin"]))
    sim.step()
    blast, st = sim.loads[0], sim.store
    n, skin = st.n_owned, sim.skin
    c = blast.sign * st.x[:n, blast.axis]
    limit = blast._rows_reach + 2.0 * skin  # past the list the step made

    def check(lim):
        rows = blast._rows_for(sim, st.x, n, lim)
        assert np.all(np.isin(np.flatnonzero(c <= lim), rows)), lim
        assert len(rows) < n
        return rows

    first = check(limit)
    assert check(limit + 0.5 * skin) is first  # the same list
    again = check(limit + 3.0 * skin)  # past what the list was made for
    assert again is not first and len(again) > len(first)
    sim.rebuild()
    assert check(limit + 3.0 * skin) is not again
    assert len(blast._rows_for(sim, st.x, n, math.inf)) == n
    assert len(blast._rows_for(sim, st.x.copy(), n, limit)) == n
