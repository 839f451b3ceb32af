"""Periodic boundaries (``lattice.periodic``).

Checked against what a periodic lattice is, computed here independently of
the code: every site of a body periodic along an axis has its full lattice
coordination across the period (brute-force nearest-image search on the
reference positions); the bond forces equal a direct sum over nearest-image
pairs; a periodic body is invariant under a translation by one repeat of the
lattice pattern (the same motion, shifted, whatever the phase of the initial
wave); a blast on a periodic strip loads the whole period (loaded area =
period x height, momentum at td = P0 td / e x that area). Checked against
other runs: bitwise the same on 1, 2 and 3 ranks while bonds break across
the period and across slab cuts. The energy ledger of periodic bodies is in
tests/ledger_cases.py ("periodic", "periodic_fcc").
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SCRIPTS, run_mpi, run_pmpar
from helpers import make_sim

from pmpar.cli import main
from pmpar.io import open_run
from pmpar.loads.blast import impulse

R0 = 0.01
#: FCC layer spacing and a period of 12 layers (four ABC stacks) [m]
D_FCC = R0 * math.sqrt(2.0 / 3.0)
LZ = 12 * D_FCC

BODY = """
[lattice]
kind = "{kind}"
spacing = 0.01
size = {size}
periodic = {periodic}
[[material]]
name = "m"
density = 1000.0
{law}
E = 1.0e8
r_t = 1.05
r_c = 0.95
[run]
steps = 1
thermo_every = 1
"""

LAWS = {"linear": 'law = "linear"', "lj": 'law = "lj"\np = 6\nq = 12'}

#: (kind, size, periodic axes): 2D along x, along y; FCC along z, along x and z, along y
BODIES = [
    ("triangular", "[0.2, 0.1]", '["x"]'),
    ("triangular", f"[0.1, {8 * R0 * math.sqrt(3) / 2!r}]", '["y"]'),
    ("fcc", f"[0.05, 0.08, {LZ!r}]", '["z"]'),
    ("fcc", f"[0.06, 0.07, {LZ!r}]", '["x", "z"]'),
    ("fcc", f"[0.07, {2 * R0 * math.sqrt(3)!r}, 0.07]", '["y"]'),
]


def _sim(kind, size, periodic, law="linear", **kw):
    return make_sim(BODY.format(kind=kind, size=size, periodic=periodic, law=LAWS[law]), **kw)


def _nearest_image_pairs(x0, L):
    """All pairs closer than 1.2 r0 with nearest-image separations (brute force)."""
    d = x0[:, None, :] - x0[None, :, :]
    for a in range(x0.shape[1]):
        if L[a] > 0:
            d[..., a] -= L[a] * np.rint(d[..., a] / L[a])
    r = np.sqrt(np.einsum("ijc,ijc->ij", d, d))
    np.fill_diagonal(r, np.inf)
    return r < 1.2 * R0, d, r  # (next neighbours: sqrt(2) r0 in FCC, sqrt(3) r0 in 2D)


@pytest.mark.parametrize(("kind", "size", "periodic"), BODIES)
def test_every_site_has_its_lattice_neighbours_across_the_period(kind, size, periodic):
    sim = _sim(kind, size, periodic)
    sim.rebuild()
    g = sim.gather()
    lat = sim.lattice
    near, _, _ = _nearest_image_pairs(g["x0"], lat.period_length)
    # bonds = lattice neighbours at the nearest image, partner by partner
    i, s = np.nonzero(g["nbr_gid"] >= 0)
    want = set(zip(*np.nonzero(near), strict=True))
    got = set(zip(i.tolist(), g["nbr_gid"][i, s].tolist(), strict=True))
    assert got == want
    bonded = (g["state"] == 1) | (g["state"] == 4)
    assert np.array_equal(bonded, g["nbr_gid"] >= 0)
    # along a periodic axis nothing is a surface: particles away from the
    # non-periodic faces have full coordination, and WRAP slots exist
    assert np.count_nonzero(g["state"] == 4) > 0
    ic = lat.coords(g["key"])
    inner = np.ones(len(ic), dtype=bool)
    for a in range(lat.dim):
        if a not in lat.periodic:
            m = 2 * int(lat.plane_reach[a])
            inner &= (ic[:, a] >= m) & (ic[:, a] <= lat.imax[a] - m)
    assert inner.sum() > 20
    assert np.all(bonded[inner].sum(axis=1) == lat.z)


@pytest.mark.parametrize("law", ["linear", "lj"])
@pytest.mark.parametrize(("kind", "size", "periodic"), [BODIES[0], BODIES[3]])
def test_bond_forces_are_the_nearest_image_sum(kind, size, periodic, law):
    sim = _sim(kind, size, periodic, law=law)
    st = sim.store
    n = st.n_owned
    rng = np.random.default_rng(5)
    st.x[:n] += rng.normal(scale=3e-4 * R0, size=(n, st.x.shape[1]))
    pe = sim.compute_forces(want_energy=True)  # the first call rebuilds
    f = sim.f.copy()
    near, d, r = _nearest_image_pairs(st.x[:n], sim.lattice.period_length)
    law_ = sim.laws[0]
    F = np.zeros_like(f)
    i, j = np.nonzero(near)
    c = law_.force(r[i, j]) / r[i, j]  # Eq. 5, F > 0 repulsive
    np.add.at(F, i, c[:, None] * d[i, j])
    assert np.abs(f - F).max() <= 1e-9 * np.abs(F).max()
    assert pe == pytest.approx(0.5 * np.sum(law_.phi(r[i, j])), rel=1e-9)


WAVE = """
[lattice]
kind = "fcc"
spacing = 0.01
size = [0.04, 0.06, {lz!r}]
periodic = ["z"]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e8
r_t = 1.01
r_c = 0.995
[run]
steps = 150
thermo_every = 50
"""


def test_a_periodic_body_is_invariant_under_a_translation_by_one_stack():
    """The same wave shifted by three layers (one ABC stack) moves the body the same way,
    shifted: particle by particle, while bonds break across the period."""
    out = []
    for shift in (0, 3):
        sim = make_sim(WAVE.format(lz=LZ))
        st = sim.store
        n = st.n_owned
        z0 = st.x0[:n, 2]
        st.v[:n, 2] = -8.0 * np.sin(2 * np.pi * (z0 - shift * D_FCC) / LZ)
        st.v[:n, 0] = 2.0 * np.cos(2 * np.pi * (z0 - shift * D_FCC) / LZ)
        sim.run()
        g = sim.gather()
        out.append((g, int(sim.comm.allreduce(sim.broken_local))))
    (a, nb_a), (b, nb_b) = out
    assert nb_a == nb_b > 20
    lat = make_sim(WAVE.format(lz=LZ)).lattice
    # particle of site ic in run a <-> site ic + 3 layers (wrapped) in run b
    ic = lat.coords(a["key"])
    ic[:, 2] += 3
    key_b = lat.key(lat.wrap(ic))
    by_key = np.argsort(b["key"])
    o = by_key[np.searchsorted(b["key"][by_key], key_b)]
    assert np.array_equal(b["key"][o], key_b)
    ua = a["x"] - a["x0"]
    ub = b["x"][o] - b["x0"][o]
    assert np.abs(ua - ub).max() <= 1e-9 * np.abs(ua).max()
    assert np.array_equal(np.sort((a["state"] == 2).sum(1)), np.sort((b["state"] == 2).sum(1)))


STRIP = f"""
[lattice]
kind = "fcc"
spacing = 0.01
size = [0.05, 0.09, {LZ!r}]
periodic = ["z"]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e8
r_t = 1.01
r_c = 0.995
[initial]
random_velocity = 0.05
seed = 7
[[initial.region]]
shape = "box"
min = [-1.0, 0.02, -1.0]
max = [1.0, 0.07, {2.5 * D_FCC!r}]
velocity = [6.0, 0.0, 4.0]
[[load]]
kind = "blast"
name = "blast"
face = "xmin"
P0 = 1.0e6
td = 2.0e-4
depth = 1.5
[[probe]]
name = "mid"
point = [0.05, 0.045, 0.0]
radius = 0.02
[[monitor]]
kind = "debris"
name = "debris"
axis = "x"
[run]
steps = 250
thermo_every = 50
[output]
every = 125
"""


@pytest.mark.mpi
def test_bitwise_on_1_2_3_ranks_breaking_across_the_period_and_the_slabs(tmp_path):
    deck = tmp_path / "strip.toml"
    deck.write_text(STRIP)
    dumps = {}
    for n in (1, 2, 3):
        out = tmp_path / f"d{n}.npz"
        r = run_mpi(n, [str(SCRIPTS / "run_and_dump.py"), str(deck), str(out)], timeout=400)
        assert r.returncode == 0, r.stderr[-3000:]
        dumps[n] = np.load(out)
    a = dumps[1]
    for n in (2, 3):
        for k in ("x", "v", "state", "fragment"):
            assert np.array_equal(a[k], dumps[n][k]), (n, k)
        assert int(dumps[n]["disagree"]) == 0
    # the run breaks bonds across the period and across the 3-rank slab cuts
    x0, state, nbr = a["x0"], a["state"], a["nbr_gid"]
    i, s = np.nonzero(nbr >= 0)
    j = nbr[i, s]
    broken = (state[i, s] == 2) & (i < j)
    across_period = np.abs(x0[i, 2] - x0[j, 2]) > 0.5 * LZ
    assert np.count_nonzero(broken & across_period) > 10
    cuts = dumps[3]["cuts"][1:-1]
    ax = 1  # the slab axis: y, the longest axis that is not periodic
    lo, hi = np.minimum(x0[i, ax], x0[j, ax]), np.maximum(x0[i, ax], x0[j, ax])
    across_cut = np.zeros(len(i), dtype=bool)
    for c in cuts:
        across_cut |= (lo < c) & (hi >= c)
    assert np.count_nonzero(broken & across_cut) > 10


@pytest.mark.mpi
def test_blast_on_a_periodic_strip_loads_the_whole_period(tmp_path):
    """Momentum at td = P0 td / e x (period x height) within 1 %; H5MD says 'periodic'."""
    deck = tmp_path / "strip.toml"
    text = STRIP.replace("velocity = [6.0, 0.0, 4.0]", "velocity = [0.0, 0.0, 0.0]")
    text = text.replace("steps = 250", "t_end = 2.0e-4")
    deck.write_text(text)
    run_pmpar(2, deck, tmp_path / "r")
    sim = make_sim(text)
    lat = sim.lattice
    height = (lat.imax[1] + 1) * lat.unit[1]
    with open_run(tmp_path / "r") as r:
        _, area = r.series("blast_loaded_area")
        v, m, t_end = r.velocity(-1), r.mass, r.times[-1]
        assert r.periodic == (2,)
        np.testing.assert_array_equal(r.original_bonds(), _n0(sim))
        fd = r.fracture_density(-1)
        np.testing.assert_allclose(r.fracture_density_from_log(-1), fd, atol=1e-12)
    assert area[0] == pytest.approx(LZ * height, rel=1e-12)
    p = float(np.sum(m * v[:, 0]))
    assert p == pytest.approx(area[0] * impulse(t_end, 1.0e6, 2.0e-4), rel=0.01)


def _n0(sim):
    """Original bonds per particle in global-id order (serial sim)."""
    st = sim.store
    return st.n_bonds0[np.argsort(st.gid[: st.n_owned])].astype(np.int64)


def test_the_slab_axis_is_never_periodic():
    # z is the longest axis, but periodic: the slabs are cut along the longest other one
    sim = _sim("fcc", f"[0.05, 0.06, {3 * LZ!r}]", '["z"]')
    assert sim.axis == 1


# ---------------------------------------------------------------------------
# bad input: one line naming the key, exit 2

_BAD = [
    (BODY.format(kind="fcc", size=f"[0.05, 0.05, {LZ!r}]", periodic='["w"]', law=LAWS["linear"]),
     ["lattice.periodic", "unknown axis 'w'"]),
    (BODY.format(kind="triangular", size="[0.1, 0.1]", periodic='["z"]', law=LAWS["linear"]),
     ["lattice.periodic", "unknown axis 'z'"]),
    (BODY.format(kind="fcc", size="[0.05, 0.05, 0.1]", periodic='["z"]', law=LAWS["linear"]),
     ["lattice.size[2]", "ABC", "nearest valid sizes 0.0979", " or 0.1224"]),
    (BODY.format(kind="triangular", size="[0.105, 0.1]", periodic='["x"]', law=LAWS["linear"]),
     ["lattice.size[0]", "nearest valid sizes 0.1 or 0.11"]),
    (BODY.format(kind="triangular", size="[0.1, 0.1]", periodic='["x", "y"]', law=LAWS["linear"]),
     ["lattice.periodic", "every axis is periodic"]),
    (BODY.format(kind="fcc", size=f"[0.05, 0.05, {3 * D_FCC!r}]", periodic='["z"]',
                 law=LAWS["linear"]),
     ["lattice.size[2]", "shorter than twice the halo width"]),
    (BODY.format(kind="triangular", size="[0.1, 0.1]", periodic='["x"]', law=LAWS["linear"])
     + '[decomposition]\naxis = "x"\n',
     ["decomposition.axis", "periodic"]),
    (BODY.format(kind="triangular", size="[0.1, 0.1]", periodic='["x"]', law=LAWS["linear"])
     + '[[load]]\nkind = "blast"\nface = "xmin"\nP0 = 1e6\ntd = 1e-4\n',
     ["load[0].face", "periodic"]),
    (BODY.format(kind="triangular", size="[0.1, 0.1]", periodic='["x"]', law=LAWS["linear"])
     + '[[monitor]]\nkind = "debris"\naxis = "x"\n',
     ["monitor[0].axis", "periodic"]),
]  # fmt: skip


@pytest.mark.parametrize(("text", "needles"), _BAD)
def test_bad_periodic_input_is_one_line_naming_the_key(tmp_path, capsys, text, needles):
    p = tmp_path / "d.toml"
    p.write_text(text)
    rc = main(["run", str(p), "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"pmpar: error: {needles[0]}"), err
    for s in needles[1:]:
        assert s in lines[0], (s, lines[0])
    assert not (tmp_path / "out" / "particles.h5").exists()
