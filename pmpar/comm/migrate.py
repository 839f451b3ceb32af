"""Particle migration: owned particles go to the rank whose slab holds them.

A particle may have crossed any number of slabs (a fragment in flight), so
the exchange is all-to-all (``Alltoall`` of counts, ``Alltoallv`` of each
travelling array as bytes), done only on rebuild steps. Every travelling
array of :data:`pmpar.comm.store.TRAVEL` goes with the particle, bond states
and partner ids included, so a bond's state is never lost or duplicated.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from .store import TRAVEL


def migrate(comm, decomp, store) -> tuple[int, int]:
    """Move owned particles to their owners; leaves owned-only arrays sorted by gid.

    Returns the number of particles this rank sent away, and how many all
    ranks sent (0: every rank owns the same rows as before, in the same order).
    """
    n = store.n_owned
    owned = {k: getattr(store, k)[:n] for k in TRAVEL}
    size, rank = comm.Get_size(), comm.Get_rank()
    dest = decomp.owner(owned["x"][:, decomp.axis]) if size > 1 else np.zeros(n, np.int64)
    leaving = dest != rank
    n_out = int(np.count_nonzero(leaving))
    total = comm.allreduce(n_out, op=MPI.SUM) if size > 1 else 0
    if not total:
        # nobody moves: the owned rows are already sorted by id; drop the ghosts
        # without copying (views into the arrays the halo build will extend)
        store.set_owned(owned)
        return 0, 0
    order = np.nonzero(leaving)[0]
    order = order[np.argsort(dest[order], kind="stable")]
    send_counts = np.bincount(dest[order], minlength=size).astype(np.int64)
    recv_counts = np.empty(size, dtype=np.int64)
    comm.Alltoall(send_counts, recv_counts)
    keep = np.flatnonzero(~leaving)
    new = {}
    for k, a in owned.items():
        rows = np.ascontiguousarray(a[order])
        rowbytes = rows.itemsize * (int(np.prod(a.shape[1:])) if a.ndim > 1 else 1)
        recv = np.empty((int(recv_counts.sum()),) + a.shape[1:], dtype=a.dtype)
        sc = send_counts * rowbytes
        rc = recv_counts * rowbytes
        sd = np.concatenate([[0], np.cumsum(sc)[:-1]])
        rd = np.concatenate([[0], np.cumsum(rc)[:-1]])
        comm.Alltoallv(
            [rows.view(np.uint8).reshape(-1), (sc, sd), MPI.BYTE],
            [recv.view(np.uint8).reshape(-1), (rc, rd), MPI.BYTE],
        )
        new[k] = recv
    # the rows that stay are in increasing id already (every build leaves them so,
    # and the rebuild checks it after): merge the arrivals in, one copy of each
    # array instead of a sort of all
    stay = owned["gid"][keep]
    arrive = np.argsort(new["gid"], kind="stable")
    at = np.searchsorted(stay, new["gid"][arrive]) + np.arange(len(arrive))
    put = np.ones(len(keep) + len(arrive), dtype=bool)
    put[at] = False
    merged = {}
    for k, a in owned.items():
        out = np.empty((len(put),) + a.shape[1:], dtype=a.dtype)
        out[put] = a[keep]
        out[at] = new[k][arrive]
        merged[k] = out
    store.set_owned(merged)
    return n_out, total
