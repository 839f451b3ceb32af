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
