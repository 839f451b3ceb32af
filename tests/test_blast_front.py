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
