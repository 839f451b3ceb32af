"""Slab decomposition along one axis, with cuts that balance particle counts.

The body is cut into ``P`` slabs along ``axis``; the cuts lie half-way
between lattice planes, placed from the global per-plane particle histogram
(so holes and voids count) so that every slab holds as nearly as possible
``N/P`` particles. A particle belongs to the slab that contains its current
coordinate along the axis; the first and last slabs extend to infinity, so a
fragment that flies off is still owned by someone.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from ..errors import RunError


class SlabDecomposition:
    """Cuts of ``n_planes`` lattice planes among ``size`` ranks.

    Parameters
    ----------
    counts : ndarray of int64
        Particles per plane (global histogram, identical on all ranks).
    plane_coord : callable
        ``plane_coord(c)`` gives the coordinate [m] of plane index ``c``.
    axis : int
        Decomposition axis.
    size : int
        Number of ranks.
    halo_width : float
        Minimum slab thickness [m]: ghosts must come from the next slab only.
    """

    def __init__(self, counts, plane_coord, axis: int, size: int, halo_width: float):
        self.axis = axis
        self.size = size
        counts = np.asarray(counts, dtype=np.int64)
        n_planes = len(counts)
        cum = np.concatenate([[0], np.cumsum(counts)])  # particles before plane c
        total = int(cum[-1])
        bounds = [0]
        for r in range(1, size):
            target = r * total / size
            c = int(np.searchsorted(cum, target, side="left"))
            c = min(max(c, 1), n_planes - 1)
            if c > 1 and abs(cum[c - 1] - target) <= abs(cum[c] - target):
                c -= 1
            bounds.append(max(c, bounds[-1] + 1))
        bounds.append(n_planes)
        self.plane_bounds = np.array(bounds, dtype=np.int64)
        if np.any(np.diff(self.plane_bounds) <= 0):
            raise RunError(
                f"decomposition: {size} ranks for {n_planes} lattice planes along "
                f"axis {'xyz'[axis]}: use fewer ranks"
            )
        inner = plane_coord(self.plane_bounds[1:-1] - 0.5)
        self.cuts = np.concatenate([[-np.inf], inner, [np.inf]])
        widths = np.diff(plane_coord(self.plane_bounds - 0.5))[1:-1] if size > 2 else []
        if len(widths) and min(widths) < halo_width:
            raise RunError(
                f"decomposition: with {size} ranks the thinnest inner slab is {min(widths):.3g} m, "
                f"thinner than the halo ({halo_width:.3g} m): use fewer ranks"
            )
        self.counts = np.diff(cum[self.plane_bounds])
        self.plane_offset = cum[:-1]  # global id of the first particle of each plane

    def owner(self, coord: np.ndarray) -> np.ndarray:
        """Rank owning each coordinate along the axis."""
        return np.searchsorted(self.cuts[1:-1], coord, side="right")  # intp: no copy

    def planes(self, rank: int) -> tuple[int, int]:
        return int(self.plane_bounds[rank]), int(self.plane_bounds[rank + 1])

    def bounds(self, rank: int) -> tuple[float, float]:
        return float(self.cuts[rank]), float(self.cuts[rank + 1])


def recut(decomp, comm, coord: np.ndarray, min_width: float, bins_per_rank: int = 4096) -> bool:
    """Re-place the inner cuts so that every slab holds about N/P of the *current* particles.

    From a global histogram of the owned particles' coordinates (``Allreduce``,
    identical on every rank), the cuts go to the bin edges nearest the
    quantiles ``r/P``. Inner slabs must stay at least ``min_width`` thick (the
    halo); if the balanced cuts would violate that, the cuts stay as they are.
    Only where particles live changes, never what they do: results stay
    bitwise the same. Returns True if the cuts moved.
    """
    p = comm.Get_size()
    if p == 1:
        return False
    lo = comm.allreduce(float(coord.min()) if len(coord) else np.inf, op=MPI.MIN)
    hi = comm.allreduce(float(coord.max()) if len(coord) else -np.inf, op=MPI.MAX)
    nb = bins_per_rank * p
    edges = np.linspace(lo, hi, nb + 1)
    local = np.histogram(coord, bins=edges)[0].astype(np.int64)
    counts = np.empty_like(local)
    comm.Allreduce(local, counts, op=MPI.SUM)
    cum = np.concatenate([[0], np.cumsum(counts)])
    total = cum[-1]
    idx = [int(np.searchsorted(cum, r * total / p)) for r in range(1, p)]
    inner = edges[np.clip(idx, 1, nb - 1)]
    if np.any(np.diff(inner) <= 0) or (p > 2 and np.diff(inner).min() < min_width):
        return False
    decomp.cuts = np.concatenate([[-np.inf], inner, [np.inf]])
    return True
