"""Collective HDF5 helpers shared by the H5MD writer and checkpoints.

Rows of per-particle datasets are global ids. A rank's owned ids are sorted,
so they form a few contiguous runs; those are selected together as one
hyperslab union and written (or read) in a single collective call.
"""

from __future__ import annotations

import h5py
import numpy as np
from mpi4py import MPI


def _collective():
    dxpl = h5py.h5p.create(h5py.h5p.DATASET_XFER)
    dxpl.set_dxpl_mpio(h5py.h5fd.MPIO_COLLECTIVE)
    return dxpl


def _select(dset, lead: tuple, gid: np.ndarray):
    fspace = dset.id.get_space()
    fspace.select_none()
    tail = dset.shape[len(lead) + 1 :]
    if len(gid):
        brk = np.nonzero(np.diff(gid) != 1)[0] + 1
        starts = np.concatenate([[0], brk])
        ends = np.concatenate([brk, [len(gid)]])
        for a, b in zip(starts, ends, strict=True):
            start = lead + (int(gid[a]),) + (0,) * len(tail)
            count = (1,) * len(lead) + (int(b - a),) + tuple(tail)
            fspace.select_hyperslab(start, count, op=h5py.h5s.SELECT_OR)
    mshape = (max(len(gid), 1),) + tuple(tail)
    mspace = h5py.h5s.create_simple(mshape)
    if not len(gid):
        mspace.select_none()
    return fspace, mspace, mshape


def write_rows(dset, gid: np.ndarray, data: np.ndarray, frame: int | None = None) -> None:
    """Collectively write ``data`` into rows ``gid`` (sorted, unique) of ``dset``.

    With ``frame``, ``dset`` is ``[T][N]...`` and row ``gid`` of frame ``frame`` is written.
    Every rank of the file's communicator must call this (possibly with no rows).
    """
    lead = () if frame is None else (int(frame),)
    fspace, mspace, mshape = _select(dset, lead, gid)
    if len(gid):
        buf = np.ascontiguousarray(data, dtype=dset.dtype)
    else:
        buf = np.zeros(mshape, dtype=dset.dtype)
    dset.id.write(mspace, fspace, buf, dxpl=_collective())


def read_rows(dset, gid: np.ndarray) -> np.ndarray:
    """Collectively read rows ``gid`` (sorted, unique) of a static ``[N]...`` dataset."""
    fspace, mspace, mshape = _select(dset, (), gid)
    buf = np.empty(mshape, dtype=dset.dtype)
    dset.id.read(mspace, fspace, buf, dxpl=_collective())
    return buf[: len(gid)]


def append_table(dset, rows: np.ndarray, comm) -> None:
    """Append this rank's ``rows`` to a ``[M][k]`` table, all ranks together.

    Rows land in rank order (rank 0's first); the reader sorts them.
    """
    n = np.array([len(rows)], dtype=np.int64)
    total = np.empty_like(n)
    comm.Allreduce(n, total, op=MPI.SUM)
    if total[0] == 0:
        return
    before = np.zeros_like(n)
    comm.Exscan(n, before, op=MPI.SUM)
    if comm.Get_rank() == 0:
        before[0] = 0
    m0 = dset.shape[0]
    dset.resize(m0 + int(total[0]), axis=0)
    gid = np.arange(m0 + before[0], m0 + before[0] + len(rows), dtype=np.int64)
    write_rows(dset, gid, rows.reshape(len(rows), *dset.shape[1:]))
