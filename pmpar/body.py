"""Build this rank's part of the body straight from lattice indices.

No rank ever holds the whole body. The steps are

1. a global per-plane particle histogram along the decomposition axis: each
   rank counts an equal share of planes (regions and voids applied), then one
   ``Allreduce``;
2. balanced slab cuts from that histogram (:class:`SlabDecomposition`);
3. each rank generates its own planes plus the planes one bond reach beyond,
   a chunk of planes at a time and already in global-id order (plane, then
   lattice key: :func:`pmpar.build_kernels.plane_sites`). Dense global ids
   are the plane offsets from the histogram plus the rank within the plane,
   independent of the number of ranks. Owned particles go straight into the
   output arrays; which sites around them hold a particle goes into a small
   ring of per-plane grids, from which each particle's bond states are read
   (:func:`pmpar.build_kernels.bond_states`). Nothing of the size of the body
   is sorted or copied: the start-up holds the outputs plus a few chunks.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from . import build_kernels as bk
from .comm.decomp import SlabDecomposition
from .comm.store import Store
from .errors import DeckError
from .kernels import uniform
from .lattice import Lattice

#: purpose keys of the counter-based generator
RNG_VELOCITY = 1


def make_lattice(deck) -> Lattice:
    lt = deck.lattice
    return Lattice(lt.kind, lt.spacing, lt.size, lt.origin, lt.thickness, lt.periodic)


def choose_axis(deck) -> int:
    """The slab axis: as the deck says, or the longest axis that is not periodic."""
    a = deck.decomposition.axis
    if a != "auto":
        return "xyz".index(a)
    size = np.array(deck.lattice.size, dtype=np.float64)
    size[list(deck.lattice.periodic)] = -np.inf  # a slab never cuts a period
    return int(np.argmax(size))  # the longest; ties -> lowest axis


def assign_materials(deck, x: np.ndarray) -> np.ndarray:
    """Material index per point (-1: no particle). Later regions override earlier ones."""
    names = [m.name for m in deck.materials]
    mat = np.full(len(x), -1, dtype=np.int32)
    for reg in deck.regions:
        inside = reg.shape.contains(x)
        mat[inside] = -1 if reg.material == "void" else names.index(reg.material)
    return mat


def initial_velocity(deck, gid: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``[initial]`` velocity, region overrides, the seeded random field, then held velocities.

    The random field draws each component uniformly in ``[-A, A]`` from a
    counter-based generator keyed by (seed, global id, component), so it is the
    same on any number of ranks. A particle of a ``[[boundary]]`` starts at its
    held velocity: ``v_0`` is the state the run begins in (the energy ledger's
    ``E0``), not a jump its support would have to supply at the first step.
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
    bc, bc_vel = boundary_index(deck, x)
    held = bc >= 0
    v[held] = bc_vel[bc[held]]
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


#: lattice sites generated and evaluated at a time: bounds the start-up temporaries
#: (about a hundred bytes per site of a chunk) independently of the body size
CHUNK_SITES = 1 << 17


def _other_axes(dim: int, axis: int) -> tuple[int, int]:
    """The axes of a plane's dense grid: ``(u, v)``, ``v = -1`` in 2D."""
    others = [a for a in range(dim) if a != axis]
    return others[0], (others[1] if dim == 3 else -1)


def _chunk_planes(lat: Lattice, axis: int) -> int:
    """Planes per chunk: about :data:`CHUNK_SITES` sites, at least one plane."""
    cells = int(np.prod([lat.n_planes[a] for a in range(lat.dim) if a != axis]))
    per_plane = cells // (6 if lat.dim == 3 else 2) + 1  # sites per cell: 1/6 (FCC), 1/2
    return max(1, CHUNK_SITES // per_plane)


def _chunks(lat: Lattice, axis: int, a: int, b: int):
    """``(q0, q1)`` ranges of whole planes covering ``[a, b)`` clipped to the box."""
    a, b = max(int(a), 0), min(int(b), int(lat.n_planes[axis]))
    step = _chunk_planes(lat, axis)
    for q0 in range(a, b, step):
        yield q0, min(q0 + step, b)


def _sites(deck, lat: Lattice, axis: int, a: int, b: int):
    """All box sites of planes ``[a, b)`` along ``axis``, in global-id order.

    Returns
    -------
    ic : ndarray of int64, shape (n, d)
        Integer coordinates, sorted by (plane, :meth:`Lattice.key`).
    x : ndarray of float64, shape (n, d)
        Positions [m] (:meth:`Lattice.positions`).
    mat : ndarray of int32, shape (n,)
        Material index, -1: void or outside every region (no particle).
    """
    ic = bk.plane_sites(lat.kind == "fcc", lat.imax, axis, int(a), int(b))
    x = lat.positions(ic)
    return ic, x, assign_materials(deck, x)


def plane_histogram(deck, lat: Lattice, axis: int, comm) -> np.ndarray:
    """Particles per lattice plane along ``axis``, identical on every rank.

    Each rank counts an equal share of the planes, a chunk of planes at a
    time, then one ``Allreduce``.
    """
    n_planes = int(lat.n_planes[axis])
    p, r = comm.Get_size(), comm.Get_rank()
    a, b = (n_planes * r) // p, (n_planes * (r + 1)) // p
    local = np.zeros(n_planes, dtype=np.int64)
    for q0, q1 in _chunks(lat, axis, a, b):
        ic, _, mat = _sites(deck, lat, axis, q0, q1)
        bk.plane_counts(ic, mat, axis, 0, local)
    counts = np.empty_like(local)
    comm.Allreduce(local, counts, op=MPI.SUM)
    return counts


def build(deck, lat: Lattice, comm, axis: int, halo_width: float):
    """Decompose and generate this rank's particles.

    The owned planes and the planes one bond reach beyond them are generated
    a chunk of planes at a time, in global-id order, straight into the output
    arrays (no sort, no copy of the body). The planes beyond the owned ones
    live only in a small ring of per-plane occupancy grids, from which the
    bond states are read.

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
    offset = np.append(decomp.plane_offset, n_total)  # first id of each plane, and the end
    g0 = int(offset[pl])
    n = int(counts[pl:ph].sum())
    d, z = lat.dim, lat.z
    gid = np.arange(g0, g0 + n, dtype=np.int64)
    key = np.empty(n, dtype=np.int64)
    x = np.empty((n, d))
    v = np.empty((n, d))
    mat = np.empty(n, dtype=np.int32)
    state = np.empty((n, z), dtype=np.int8)
    n_bonds0 = np.empty(n, dtype=np.int8)
    bc = np.empty(n, dtype=np.int16)

    # ring of dense occupancy grids, plane q in slot (q - q_lo) % w. After the chunk
    # [q0, q1) the states of the owned planes up to q1 - reach are read; the oldest of
    # them is q0 - reach, whose lowest neighbour plane q0 - 2 reach must still be in
    # the ring: w = planes per chunk + 2 reach
    imax = lat.imax
    u_ax, v_ax = _other_axes(d, axis)
    n_u, n_v = int(lat.n_planes[u_ax]), (int(lat.n_planes[v_ax]) if v_ax >= 0 else 1)
    w = _chunk_planes(lat, axis) + 2 * reach
    ring = np.zeros((w, n_u, n_v), dtype=np.int8)
    n_key = lat.n_planes + 4
    offsets = np.ascontiguousarray(lat.offsets, dtype=np.int64)

    q_lo, q_hi = max(pl - reach, 0), min(ph + reach, int(lat.n_planes[axis]))
    done = pl  # first owned plane whose bond states are still to be read
    for q0, q1 in _chunks(lat, axis, q_lo, q_hi):
        ic, xs, ms = _sites(deck, lat, axis, q0, q1)
        ring[(np.arange(q0, q1) - q_lo) % w] = 0
        bk.scatter_planes(ring, q_lo, ic, ms, axis, u_ax, v_ax)
        o0, o1 = max(q0, pl), min(q1, ph)
        if o1 > o0:  # owned planes: straight into the outputs, already in id order
            plane = ic[:, axis]
            r0, r1 = np.searchsorted(plane, [o0, o1])
            lo, hi = int(offset[o0]) - g0, int(offset[o1]) - g0
            if np.count_nonzero(ms[r0:r1] >= 0) != hi - lo:
                raise RuntimeError("build: the planes hold other particles than counted")
            bk.compact_rows(ic, ms, xs, r0, r1, n_key, key[lo:hi], x[lo:hi], mat[lo:hi])
            v[lo:hi] = initial_velocity(deck, gid[lo:hi], x[lo:hi])
            bc[lo:hi] = boundary_index(deck, x[lo:hi])[0]
        del ic, xs, ms
        # owned planes whose neighbour planes are all in the ring now
        f1 = ph if q1 >= q_hi else min(ph, q1 - reach)
        if f1 > done:
            lo, hi = int(offset[done]) - g0, int(offset[f1]) - g0
            bk.bond_states(
                key[lo:hi], n_key, imax, offsets, ring, q_lo, axis, u_ax, v_ax, lat.period,
                state[lo:hi], n_bonds0[lo:hi],
            )  # fmt: skip
            done = f1
    store = Store(
        gid=gid,
        key=key,
        x=x,
        v=v,
        mat=mat,
        state=state,
        n_bonds0=n_bonds0,
        bc=bc,
        n_owned=n,
        lattice=lat,
    )
    return decomp, store, n_total
