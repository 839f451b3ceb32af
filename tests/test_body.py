"""Building the body: regions, voids, materials, boundaries, initial velocities."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import make_sim

from pmpar.kernels import uniform

DECK = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.4, 0.3]
[[material]]
name = "a"
density = 1000.0
law = "linear"
E = 1e9
r_t = 1.01
[[material]]
name = "b"
density = 3000.0
law = "lj"
p = 3
q = 5
E = 2e9
[[region]]
material = "a"
shape = "all"
[[region]]
material = "b"
shape = "box"
min = [0.2, 0.0]
max = [0.4, 0.3]
[[region]]
material = "void"
shape = "circle"
center = [0.1, 0.15]
radius = 0.05
[[boundary]]
kind = "fixed"
shape = "box"
min = [0.0, 0.0]
max = [0.4, 0.001]
[[boundary]]
kind = "velocity"
velocity = [0.0, 2.0]
shape = "box"
min = [0.0, 0.299]
max = [0.4, 0.3]
[initial]
velocity = [1.0, 0.0]
random_velocity = 0.25
seed = 7
[[initial.region]]
shape = "box"
min = [0.3, 0.0]
max = [0.4, 0.3]
velocity = [0.0, -3.0]
[run]
steps = 1
"""


def test_regions_voids_and_materials():
    sim = make_sim(DECK)
    st = sim.store
    x = st.x0
    lat = sim.lattice
    allx = lat.positions(lat.sites(0, 0, 10**9))
    in_hole = np.sum((allx - [0.1, 0.15]) ** 2, axis=1) <= 0.05**2
    assert st.n_owned == sim.n_total == np.count_nonzero(~in_hole)
    assert np.array_equal(st.gid, np.arange(sim.n_total))
    assert np.all(st.mat[x[:, 0] >= 0.2] == 1) and np.all(st.mat[x[:, 0] < 0.2] == 0)
    # masses: density times the site volume (sqrt3/2 r0^2 t, t = r0 by default)
    vol = np.sqrt(3) / 2 * 0.01**2 * 0.01
    np.testing.assert_allclose(sim.mass_of_mat, [1000 * vol, 3000 * vol])
    # particles at the hole's edge lost bonds, interior ones have 6
    assert st.n_bonds0.max() == 6 and st.n_bonds0.min() >= 2


def test_boundaries_hold_their_velocity():
    sim = make_sim(DECK)
    st = sim.store
    bottom = st.x0[:, 1] <= 0.001
    top = st.x0[:, 1] >= 0.299
    assert np.all(st.bc[bottom] == 0) and np.all(st.bc[top] == 1)
    for _ in range(5):
        sim.step()
    np.testing.assert_array_equal(st.x[: st.n_owned][bottom], st.x0[bottom])
    np.testing.assert_array_equal(st.v[top], np.broadcast_to([0.0, 2.0], st.v[top].shape))


DISC = """
[lattice]
kind = "fcc"
spacing = 0.01
size = [0.2, 0.2, 0.04]
[[material]]
name = "a"
density = 1000.0
law = "linear"
E = 1e9
r_t = 1.01
[[region]]
material = "void"
[[region]]
material = "a"
shape = "cylinder"
center = [0.1, 0.1, 0.0]
radius = 0.08
axis = "z"
[[boundary]]
kind = "fixed"
shape = "cylinder"
center = [0.1, 0.1, 0.0]
radius = 0.06
outside = true
[run]
steps = 1
"""


def test_cylinder_region_and_a_clamp_outside_a_cylinder():
    """A disc plate (cylinder along z) held outside a smaller radius (a clamp ring): the
    particles and the held ones are the lattice sites at those distances from the axis."""
    sim = make_sim(DISC)
    st = sim.store
    lat = sim.lattice
    allx = lat.positions(lat.sites(0, 0, 10**9))
    r2 = np.sum((allx[:, :2] - [0.1, 0.1]) ** 2, axis=1)
    assert sim.n_total == np.count_nonzero(r2 <= 0.08**2)
    r2_body = np.sum((st.x0[:, :2] - [0.1, 0.1]) ** 2, axis=1)
    held = st.bc >= 0
    np.testing.assert_array_equal(held, r2_body > 0.06**2)
    assert 0 < np.count_nonzero(held) < sim.n_total
    # every z layer of the plate is in it: the cylinder is infinite along its axis
    assert len(np.unique(np.round(st.x0[:, 2], 9))) == len(np.unique(np.round(allx[:, 2], 9)))


def test_initial_velocity_field_is_keyed_by_global_id():
    sim = make_sim(DECK)
    st = sim.store
    base = np.where((st.x0[:, 0] >= 0.3)[:, None], [0.0, -3.0], [1.0, 0.0])
    rnd = np.stack([0.25 * (2 * uniform(7, 1, st.gid, c) - 1) for c in range(2)], axis=1)
    want = base + rnd
    # last, boundary particles start at their held velocity (docs/deck.md, [initial])
    want[st.x0[:, 1] <= 0.001] = 0.0
    want[st.x0[:, 1] >= 0.299] = [0.0, 2.0]
    assert np.count_nonzero(st.bc >= 0) > 0
    np.testing.assert_array_equal(st.v, want)
    assert np.abs(rnd).max() <= 0.25 and np.abs(rnd).max() > 0.2


def test_uniform_is_a_pure_function_of_its_key():
    ids = np.arange(1000)
    a = uniform(1, 1, ids, 0)
    assert np.array_equal(a[500:], uniform(1, 1, ids[500:], 0))
    assert not np.array_equal(a, uniform(2, 1, ids, 0))
    assert 0.0 <= a.min() and a.max() < 1.0
    assert abs(a.mean() - 0.5) < 0.05


def test_stability_limit_uses_the_stiffest_law_and_lightest_particle():
    sim = make_sim(DECK)
    k = max(law.max_stiffness() for law in sim.laws)
    m = sim.mass_of_mat.min()
    assert sim.dt_limit == pytest.approx(2 / np.sqrt(6 * k / m))
    assert sim.dt == pytest.approx(0.5 * sim.dt_limit)
