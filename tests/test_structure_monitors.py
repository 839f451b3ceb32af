"""Probes that follow the structure and debris counted behind it (pmpar.loads.monitors)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_pmpar
from helpers import make_sim

from pmpar.comm import fragments
from pmpar.io import open_run

# a plate held at both ends, moving at (1, 0); a loose block B above it flying
# up; a loose block C beside it (no structure on its lines, below the back)
BODIES = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.3, 0.2]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[region]]
material = "m"
shape = "box"
min = [0.0, 0.0]
max = [0.2, 0.1]
[[region]]
material = "m"
shape = "box"
min = [0.05, 0.14]
max = [0.09, 0.18]
[[region]]
material = "m"
shape = "box"
min = [0.25, 0.03]
max = [0.3, 0.07]
[[boundary]]
kind = "velocity"
velocity = [1.0, 0.0]
shape = "box"
min = [0.0, 0.0]
max = [0.015, 0.1]
[[boundary]]
kind = "velocity"
velocity = [1.0, 0.0]
shape = "box"
min = [0.185, 0.0]
max = [0.2, 0.1]
[[initial.region]]
velocity = [1.0, 0.0]
shape = "box"
min = [0.0, 0.0]
max = [0.2, 0.1]
[[initial.region]]
velocity = [0.0, 10.0]
shape = "box"
min = [0.05, 0.14]
max = [0.09, 0.18]
[[probe]]
name = "mid"
point = [0.07, 0.1]
radius = 0.06
[[monitor]]
kind = "debris"
name = "behind"
axis = "y"
[[monitor]]
kind = "debris"
name = "plane"
axis = "y"
position = 0.05
[contact]
enabled = false
[run]
steps = 60
thermo_every = 20
"""


def test_structure_is_what_holds_a_support_and_the_probe_averages_it():
    sim = make_sim(BODIES)
    sim.run()
    st = sim.store
    n = st.n_owned
    x0 = st.x0
    part = fragments.structure(sim)
    in_a = (x0[:, 0] <= 0.2 + 1e-9) & (x0[:, 1] <= 0.1 + 1e-9)
    assert np.array_equal(part, in_a[:n])
    row = sim.thermo_rows[-1]
    near = np.sum((x0 - [0.07, 0.1]) ** 2, axis=1) <= 0.06**2
    assert row["mid_count"] == np.count_nonzero(near & in_a) > 0
    assert np.count_nonzero(near & ~in_a) > 0  # block B is near the point, and left out
    t = sim.thermo_rows[-1]["time"]
    np.testing.assert_allclose(row["mid"], [1.0 * t, 0.0], atol=1e-12)


def test_debris_behind_the_structure_counts_loose_material_beyond_its_back(tmp_path):
    """B (above the plate's back, loose) counts; C (beside it, below the back) does not."""
    deck = tmp_path / "bodies.toml"
    deck.write_text(BODIES)
    for n in (1, 2):
        run_pmpar(n, deck, tmp_path / f"o{n}")
        with open_run(tmp_path / f"o{n}") as r:
            x0 = r.position(0)
            b = (x0[:, 1] > 0.12) & (x0[:, 0] < 0.2)
            c = x0[:, 0] > 0.22
            _, count = r.series("behind_count")
            _, mass = r.series("behind_mass")
            _, frags = r.series("behind_fragments")
            _, plane = r.series("plane_count")
            m = r.mass
        assert count[-1] == np.count_nonzero(b) > 0
        assert mass[-1] == pytest.approx(float(np.sum(m[b])), rel=1e-12)
        assert frags[-1] == 1
        # the fixed plane y = 0.05 counts the upper half of the plate, B and the top of C
        assert plane[-1] > count[-1] + np.count_nonzero(c & (x0[:, 1] > 0.05))
