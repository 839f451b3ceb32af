"""Build this rank's part of the body straight from lattice indices.

No rank ever holds the whole body. The steps are

1. a global per-plane particle histogram along the decomposition axis: each
   rank counts an equal share of planes (regions and voids applied), then one
   ``Allreduce``;
2. balanced slab cuts from that histogram (:class:`SlabDecomposition`);
3. each rank generates its own planes plus the planes one bond reach beyond,
   assigns dense global ids (plane offset from the histogram + rank within the
   plane by lattice key: independent of the number of ranks), and finds each
   owned particle's neighbours by lattice key.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from .comm.decomp import SlabDecomposition
from .comm.store import Store
from .errors import DeckError
from .kernels import INTACT, NO_BOND, uniform
from .lattice import Lattice

#: purpose keys of the counter-based generator
RNG_VELOCITY = 1


def make_lattice(deck) -> Lattice:
    lt = deck.lattice
    return Lattice(lt.kind, lt.spacing, lt.size, lt.origin, lt.thickness)


def choose_axis(deck) -> int:
    a = deck.decomposition.axis
    if a != "auto":
        return "xyz".index(a)
    return int(np.argmax(deck.lattice.size))  # the longest; ties -> lowest axis


def assign_materials(deck, x: np.ndarray) -> np.ndarray:
    """Material index per point (-1: no particle). Later regions override earlier ones."""
    names = [m.name for m in deck.materials]
    mat = np.full(len(x), -1, dtype=np.int32)
    for reg in deck.regions:
        inside = reg.shape.contains(x)
        mat[inside] = -1 if reg.material == "void" else names.index(reg.material)
    return mat


def initial_velocity(deck, gid: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``[initial]`` velocity, region overrides, then the seeded random field.

    The random field draws each component uniformly in ``[-A, A]`` from a
    counter-based generator keyed by (seed, global id, component), so it is the
    same on any number of ranks.
    """
    it = deck.initial
    v = np.empty_like(x)
    v[:] = np.asarray(it.velocity)
    for reg in it.regions:
        v[reg.shape.contains(x)] = np.asarray(reg.velocity)
    if it.random_velocity > 0.0:
        for c in range(x.shape[1]):
            u = uniform(it.seed, RNG_VELOCITY, gid, c)
            v[:, c] += it.random_velocity * (2.0 * u - 1.0)
    return v


def boundary_index(deck, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boundary index per particle (-1: free; later entries override) and their velocities."""
    bc = np.full(len(x), -1, dtype=np.int16)
    for b, bd in enumerate(deck.boundaries):
        bc[bd.shape.contains(x)] = b
    vel = np.array([bd.velocity for bd in deck.boundaries], dtype=np.float64).reshape(
        len(deck.boundaries), deck.dim
    )
    return bc, vel


def _sites(deck, lat: Lattice, axis: int, a: int, b: int):
    ic = lat.sites(axis, a, b)
    x = lat.positions(ic)
    mat = assign_materials(deck, x)
    keep = mat >= 0
    return ic[keep], x[keep], mat[keep]


def plane_histogram(deck, lat: Lattice, axis: int, comm) -> np.ndarray:
    """Particles per lattice plane along ``axis``, identical on every rank."""
    n_planes = int(lat.n_planes[axis])
    p, r = comm.Get_size(), comm.Get_rank()
    a, b = (n_planes * r) // p, (n_planes * (r + 1)) // p
    ic, _, _ = _sites(deck, lat, axis, a, b)
    local = np.bincount(ic[:, axis], minlength=n_planes).astype(np.int64)
    counts = np.empty_like(local)
    comm.Allreduce(local, counts, op=MPI.SUM)
    return counts


def build(deck, lat: Lattice, comm, axis: int, halo_width: float):
    """Decompose and generate this rank's particles.

    Returns
    -------
    decomp : SlabDecomposition
    store : Store
        Owned particles only, sorted by global id.
    n_total : int
        Number of particles in the body.
    """
    counts = plane_histogram(deck, lat, axis, comm)
    n_total = int(counts.sum())
    if n_total == 0:
        raise DeckError(
            "region", "the body holds no particles (check lattice.size and the regions)"
        )
    decomp = SlabDecomposition(
        counts, lambda c: lat.plane_coordinate(axis, c), axis, comm.Get_size(), halo_width
    )
    pl, ph = decomp.planes(comm.Get_rank())
    reach = int(lat.plane_reach[axis])
    ic, x, mat = _sites(deck, lat, axis, pl - reach, ph + reach)
    key = lat.key(ic)
    plane = ic[:, axis]
    order = np.lexsort((key, plane))
    ic, x, mat, key, plane = ic[order], x[order], mat[order], key[order], plane[order]
    first = np.searchsorted(plane, plane, side="left")
    gid = decomp.plane_offset[plane] + (np.arange(len(plane)) - first)

    own = (plane >= pl) & (plane < ph)
    skey = np.sort(key)
    z = lat.z
    io = np.nonzero(own)[0]
    k_own = key[io]
    state = np.full((len(io), z), NO_BOND, dtype=np.int8)
    for s, dk in enumerate(lat.slot_key_offsets()):
        kq = k_own + dk
        pos = np.minimum(np.searchsorted(skey, kq), len(skey) - 1)
        state[skey[pos] == kq, s] = INTACT
    x_own = np.ascontiguousarray(x[io])
    g_own = gid[io].astype(np.int64)
    bc, _ = boundary_index(deck, x_own)
    store = Store(
        gid=g_own,
        key=k_own,
        x=x_own,
        v=initial_velocity(deck, g_own, x_own),
        mat=mat[io].astype(np.int32),
        state=state,
        n_bonds0=np.count_nonzero(state == INTACT, axis=1).astype(np.int8),
        bc=bc,
        area=np.zeros((len(io), sum(ld.kind == "blast" for ld in deck.loads))),
        n_owned=len(io),
        lattice=lat,
    )
    srt = np.argsort(store.gid, kind="stable")
    from .comm.store import TRAVEL

    store.set_owned({k: np.ascontiguousarray(getattr(store, k)[srt]) for k in TRAVEL})
    return decomp, store, n_total
