"""The chunked start-up (:func:`pmpar.body.build`) against straightforward references.

* :func:`reference_build` is the whole-slab algorithm the chunked build
  replaced (all sites of the slab and its reach planes at once, lexsort, a
  sorted search per slot, a final sort by id): the new build must give
  bitwise the same arrays, for every axis and for chunks down to one site;
* bond states are also checked against a brute-force search by positions;
* on 2 and 3 ranks the owned arrays, concatenated in rank order, are the
  1-rank build.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from conftest import ROOT, run_mpi
from mpi4py import MPI

from pmpar import body
from pmpar import deck as deckmod
from pmpar.build_kernels import plane_sites
from pmpar.comm.decomp import SlabDecomposition
from pmpar.comm.store import TRAVEL
from pmpar.kernels import INTACT, NO_BOND
from pmpar.lattice import Lattice

sys.path.insert(0, str(ROOT / "scaling"))
from _common import block_deck  # noqa: E402
from test_body import DECK  # noqa: E402

#: 2D: two materials, a circular void, two boundaries (both holding particles), a
#: velocity region, random velocity
DECK_2D = DECK.replace("min = [0.0, 0.299]", "min = [0.0, 0.28]")

#: 3D: two materials, a spherical and a box void, a part of the lattice box
#: outside every region, two boundaries, a velocity region, random velocity
DECK_3D = """
[lattice]
kind = "fcc"
spacing = 0.01
size = [0.13, 0.1, 0.07]
origin = [-0.02, 0.01, 0.003]
[[material]]
name = "a"
density = 1000.0
law = "linear"
E = 1e9
r_t = 1.1
[[material]]
name = "b"
density = 2000.0
law = "linear"
E = 2e9
r_t = 1.1
[[region]]
material = "a"
shape = "box"
min = [-0.02, 0.01, 0.003]
max = [0.1, 0.11, 0.073]
[[region]]
material = "b"
shape = "sphere"
center = [0.06, 0.06, 0.04]
radius = 0.035
[[region]]
material = "void"
shape = "sphere"
center = [0.0, 0.05, 0.03]
radius = 0.022
[[region]]
material = "void"
shape = "box"
min = [0.07, 0.02, 0.0]
max = [0.09, 0.05, 0.03]
[[boundary]]
kind = "fixed"
shape = "box"
min = [-1.0, -1.0, -1.0]
max = [-0.015, 1.0, 1.0]
[[boundary]]
kind = "velocity"
velocity = [0.0, 0.0, -1.5]
shape = "sphere"
center = [0.06, 0.06, 0.07]
radius = 0.02
[initial]
velocity = [0.5, 0.0, 0.0]
random_velocity = 0.3
seed = 11
[[initial.region]]
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.05, 0.05, 0.05]
velocity = [0.0, 2.0, 0.0]
[run]
steps = 1
"""

DECKS = {
    "2d": DECK_2D,
    "3d": DECK_3D,
    "block_fcc": block_deck("fcc", 4000, 1),
    "block_tri": block_deck("triangular", 3000, 1),
    "punch": (ROOT / "jobs" / "punch.toml").read_text(),
}
FIELDS = ("gid", "key", "x", "v", "mat", "state", "n_bonds0", "bc")


# --------------------------------------------------------------------------
# the whole-slab algorithm the chunked build replaced
# --------------------------------------------------------------------------
def _reference_sites(deck, lat: Lattice, axis: int, a: int, b: int):
    ic = lat.sites(axis, a, b)
    x = lat.positions(ic)
    mat = body.assign_materials(deck, x)
    keep = mat >= 0
    return ic[keep], x[keep], mat[keep]


def reference_build(deck, lat: Lattice, comm, axis: int, halo_width: float):
    """``(decomp, arrays, n_total)``: the owned arrays of this rank, by the old algorithm."""
    n_planes = int(lat.n_planes[axis])
    p, r = comm.Get_size(), comm.Get_rank()
    ic, _, _ = _reference_sites(deck, lat, axis, (n_planes * r) // p, (n_planes * (r + 1)) // p)
    local = np.bincount(ic[:, axis], minlength=n_planes).astype(np.int64)
    counts = np.empty_like(local)
    comm.Allreduce(local, counts, op=MPI.SUM)
    decomp = SlabDecomposition(
        counts, lambda c: lat.plane_coordinate(axis, c), axis, comm.Get_size(), halo_width
    )
    pl, ph = decomp.planes(comm.Get_rank())
    reach = int(lat.plane_reach[axis])
    ic, x, mat = _reference_sites(deck, lat, axis, pl - reach, ph + reach)
    key = lat.key(ic)
    plane = ic[:, axis]
    order = np.lexsort((key, plane))
    ic, x, mat, key, plane = ic[order], x[order], mat[order], key[order], plane[order]
    first = np.searchsorted(plane, plane, side="left")
    gid = decomp.plane_offset[plane] + (np.arange(len(plane)) - first)
    own = (plane >= pl) & (plane < ph)
    skey = np.sort(key)
    io = np.nonzero(own)[0]
    k_own = key[io]
    state = np.full((len(io), lat.z), NO_BOND, dtype=np.int8)
    for s, dk in enumerate(lat.slot_key_offsets()):
        kq = k_own + dk
        pos = np.minimum(np.searchsorted(skey, kq), len(skey) - 1)
        state[skey[pos] == kq, s] = INTACT
    x_own = np.ascontiguousarray(x[io])
    g_own = gid[io].astype(np.int64)
    out = dict(
        gid=g_own,
        key=k_own,
        x=x_own,
        v=body.initial_velocity(deck, g_own, x_own),
        mat=mat[io].astype(np.int32),
        state=state,
        n_bonds0=np.count_nonzero(state == INTACT, axis=1).astype(np.int8),
        bc=body.boundary_index(deck, x_own)[0],
    )
    srt = np.argsort(out["gid"], kind="stable")
    return decomp, {k: a[srt] for k, a in out.items()}, int(counts.sum())


def _build(deck, axis):
    lat = body.make_lattice(deck)
    return body.build(deck, lat, MPI.COMM_SELF, axis, 0.0)


def _assert_same(store, ref: dict):
    for k in FIELDS:
        a, b = getattr(store, k), ref[k]
        assert a.dtype == b.dtype, (k, a.dtype, b.dtype)
        assert a.shape == b.shape, (k, a.shape, b.shape)
        assert a.flags.c_contiguous, k
        assert np.array_equal(a, b), k


# --------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["triangular", "fcc"])
@pytest.mark.parametrize("size", [(0.05, 0.04, 0.03), (0.013, 0.1, 0.0071), (0.001, 0.001, 0.001)])
def test_plane_sites_are_the_lattice_sites_in_id_order(kind, size):
    d = 2 if kind == "triangular" else 3
    lat = Lattice(kind, 0.002, size[:d], (0.0,) * d, 0.002)
    for axis in range(d):
        n = int(lat.n_planes[axis])
        for a, b in ((0, n), (1, 3), (n - 2, n + 5), (-3, 2), (5, 5)):
            ref = lat.sites(axis, a, b)
            ref = ref[np.lexsort((lat.key(ref), ref[:, axis]))]
            got = plane_sites(kind == "fcc", lat.imax, axis, a, b)
            assert got.dtype == np.int64 and np.array_equal(got, ref), (axis, a, b)


@pytest.mark.parametrize("name", list(DECKS))
@pytest.mark.parametrize("chunk", [None, 1, 37, 2000])
def test_build_is_bitwise_the_whole_slab_build(name, chunk, monkeypatch):
    if chunk is not None:  # chunks of one plane, with the ring far smaller than the body
        monkeypatch.setattr(body, "CHUNK_SITES", chunk)
    deck = deckmod.loads(DECKS[name])
    lat = body.make_lattice(deck)
    for axis in range(lat.dim):
        decomp, store, n_total = _build(deck, axis)
        ref_decomp, ref, ref_total = reference_build(deck, lat, MPI.COMM_SELF, axis, 0.0)
        assert n_total == ref_total == store.n_owned
        assert np.array_equal(decomp.plane_offset, ref_decomp.plane_offset)
        assert np.array_equal(decomp.cuts, ref_decomp.cuts)
        _assert_same(store, ref)
        assert store.lattice == lat and store.nbr is None
        assert np.array_equal(store.x, store.x0), "x is not bitwise the lattice position"


def test_the_decks_exercise_voids_materials_and_boundaries():
    for name in ("2d", "3d"):
        store = _build(deckmod.loads(DECKS[name]), 0)[1]
        assert set(np.unique(store.mat)) == {0, 1}
        assert set(np.unique(store.bc)) == {-1, 0, 1}
        z = store.state.shape[1]
        assert store.n_bonds0.min() < z // 2 and store.n_bonds0.max() == z


@pytest.mark.parametrize("name", ["2d", "3d"])
def test_bond_states_by_brute_force_on_positions(name):
    deck = deckmod.loads(DECKS[name])
    lat = body.make_lattice(deck)
    store = _build(deck, lat.dim - 1)[1]
    x = store.x
    bond = lat.offsets * lat.unit  # bond vector per slot [m]
    tol = 1e-6 * lat.r0
    want = np.zeros_like(store.state)
    for s in range(lat.z):
        target = x + bond[s]
        for lo in range(0, len(x), 512):  # any particle where the bond ends?
            dist = np.abs(target[lo : lo + 512, None, :] - x[None, :, :]).max(axis=2)
            want[lo : lo + 512, s] = np.where(dist.min(axis=1) < tol, INTACT, NO_BOND)
    assert np.array_equal(store.state, want)
    assert np.array_equal(store.n_bonds0, np.count_nonzero(want == INTACT, axis=1))


def test_every_plane_count_and_id_is_consistent():
    deck = deckmod.loads(DECKS["3d"])
    lat = body.make_lattice(deck)
    for axis in range(3):
        decomp, store, n_total = _build(deck, axis)
        ic = lat.coords(store.key)
        assert np.array_equal(store.gid, np.arange(n_total))
        counts = np.bincount(ic[:, axis], minlength=int(lat.n_planes[axis]))
        assert np.array_equal(counts, body.plane_histogram(deck, lat, axis, MPI.COMM_SELF))
        order = np.lexsort((store.key, ic[:, axis]))
        assert np.array_equal(order, np.arange(n_total)), "ids are not in (plane, key) order"


# --------------------------------------------------------------------------
# several ranks
# --------------------------------------------------------------------------
_DUMP = """
import sys
import numpy as np
from mpi4py import MPI
from pmpar import body, deck as deckmod
from pmpar.comm.store import TRAVEL

comm = MPI.COMM_WORLD
deck = deckmod.load(sys.argv[1])
lat = body.make_lattice(deck)
out = {}
for axis in range(lat.dim):
    decomp, store, n_total = body.build(deck, lat, comm, axis, 0.0)
    parts = comm.gather({k: getattr(store, k) for k in TRAVEL}, root=0)
    if comm.Get_rank() == 0:
        for k in TRAVEL:
            out[f"{axis}_{k}"] = np.concatenate([p[k] for p in parts])
        out[f"{axis}_n_total"] = n_total
        out[f"{axis}_counts"] = np.array([len(p["gid"]) for p in parts])
if comm.Get_rank() == 0:
    np.savez(sys.argv[2], **out)
"""


@pytest.mark.mpi
@pytest.mark.parametrize("name", ["2d", "3d"])
@pytest.mark.parametrize("n", [2, 3])
def test_owned_arrays_on_several_ranks_are_the_one_rank_build(tmp_path, name, n):
    script = tmp_path / "dump.py"
    script.write_text(_DUMP)
    deck_path = tmp_path / "deck.toml"
    deck_path.write_text(DECKS[name])
    out = tmp_path / "dump.npz"
    r = run_mpi(n, [str(script), str(deck_path), str(out)], timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    got = np.load(out)
    deck = deckmod.loads(DECKS[name])
    lat = body.make_lattice(deck)
    for axis in range(lat.dim):
        _, store, n_total = _build(deck, axis)
        assert int(got[f"{axis}_n_total"]) == n_total
        counts = got[f"{axis}_counts"]
        assert len(counts) == n and counts.min() > 0 and counts.sum() == n_total
        for k in TRAVEL:
            a = got[f"{axis}_{k}"]
            assert a.dtype == getattr(store, k).dtype, (axis, k)
            assert np.array_equal(a, getattr(store, k)), (axis, k)
