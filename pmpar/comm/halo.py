"""Ghost particles: who is sent where, and the per-step position exchange.

Invariant: every slab between the first and the last is at least
``width`` thick (checked by :class:`~pmpar.comm.decomp.SlabDecomposition`),
``width = max bond length + skin``, and ghost lists are rebuilt before any
particle has moved more than ``skin/2`` since the last build. Hence every
intact bond of an owned particle has its partner present on this rank, as an
owned particle or as a ghost from one of the two neighbouring slabs, during
the whole interval between two builds.

The per-step exchange uses mpi4py's buffer interface (upper-case
``Isend``/``Irecv``) on preallocated arrays: no pickling and no allocation in
the step loop, and the owned rows' forces are computed while the positions
travel (:meth:`Halo.start` / :meth:`Halo.finish`). Ghost rows are laid out
``[from the left neighbour][from the right neighbour]`` after the owned rows,
and each block is received in place.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI
from numba import njit

from ..kernels import WRAP, gather_rows

_TAG_LEFT, _TAG_RIGHT = 11, 12


class Halo:
    """Ghost exchange between neighbouring slabs."""

    def __init__(self, comm, decomp, width: float):
        self.comm = comm
        self.decomp = decomp
        self.width = width
        r, p = comm.Get_rank(), comm.Get_size()
        self.left = r - 1 if r > 0 else MPI.PROC_NULL
        self.right = r + 1 if r < p - 1 else MPI.PROC_NULL

    def _sendrecv(self, send, dest, recv, source, tag):
        self.comm.Sendrecv(send, dest, tag, recv, source, tag)

    def _exchange_counts(self, to_l: int, to_r: int) -> tuple[int, int]:
        """Send counts left and right, return those that came (from left, from right)."""
        got_l, got_r = self._exchange(
            np.array([to_l], dtype=np.int64), np.array([to_r], dtype=np.int64),
            1 if self.left >= 0 else 0, 1 if self.right >= 0 else 0, np.int64, (),
        )  # fmt: skip
        return (int(got_l[0]) if len(got_l) else 0), (int(got_r[0]) if len(got_r) else 0)

    def _exchange(self, a_l, a_r, n_from_l, n_from_r, dtype, tail):
        """Send rows ``a_l`` left and ``a_r`` right, return (from left, from right)."""
        from_r = np.empty((n_from_r,) + tail, dtype=dtype)
        from_l = np.empty((n_from_l,) + tail, dtype=dtype)
        self._sendrecv(np.ascontiguousarray(a_l), self.left, from_r, self.right, _TAG_LEFT)
        self._sendrecv(np.ascontiguousarray(a_r), self.right, from_l, self.left, _TAG_RIGHT)
        return from_l, from_r

    def build(self, store) -> None:
        """Choose ghosts from the owned particles' current positions and send them.

        ``store`` must hold owned particles only; on return ``gid``, ``x`` and
        ``mat`` carry the ghosts after the owned rows.
        """
        n = store.n_owned
        coord = store.x[:n, self.decomp.axis]
        self.lo, self.hi = self.decomp.bounds(self.comm.Get_rank())  # cuts may have moved
        none = np.zeros(0, dtype=np.int64)
        self.send_l = np.nonzero(coord < self.lo + self.width)[0] if self.left >= 0 else none
        self.send_r = np.nonzero(coord >= self.hi - self.width)[0] if self.right >= 0 else none
        n_l, n_r = self._exchange_counts(len(self.send_l), len(self.send_r))
        d = store.x.shape[1]
        gl, gr = self._exchange(
            store.gid[:n][self.send_l], store.gid[:n][self.send_r], n_l, n_r, np.int64, ()
        )
        ml, mr = self._exchange(
            store.mat[:n][self.send_l], store.mat[:n][self.send_r], n_l, n_r, np.int32, ()
        )
        kl, kr = self._exchange(
            store.key[:n][self.send_l], store.key[:n][self.send_r], n_l, n_r, np.int64, ()
        )
        xl, xr = self._exchange(
            store.x[:n][self.send_l], store.x[:n][self.send_r], n_l, n_r, np.float64, (d,)
        )
        rows = n + n_l + n_r
        for name, gl_, gr_ in (("gid", gl, gr), ("mat", ml, mr), ("key", kl, kr), ("x", xl, xr)):
            a = _with_rows(getattr(store, name), n, rows)
            a[n : n + n_l] = gl_
            a[n + n_l : rows] = gr_
            setattr(store, name, a)
        self.slice_l = slice(n, n + n_l)
        self.slice_r = slice(n + n_l, n + n_l + n_r)
        self.buf_l = np.empty((len(self.send_l), d))
        self.buf_r = np.empty((len(self.send_r), d))

    def exchange(self, a: np.ndarray) -> None:
        """Copy the owners' values of a per-row array (owned + ghost rows) into the ghosts.

        Not for the step loop (allocates); used for fragment labels at output times.
        """
        self._sendrecv(
            np.ascontiguousarray(a[self.send_l]), self.left, a[self.slice_r], self.right, _TAG_LEFT
        )
        self._sendrecv(
            np.ascontiguousarray(a[self.send_r]), self.right, a[self.slice_l], self.left, _TAG_RIGHT
        )

    def _places(self, rows: np.ndarray) -> tuple:
        """For each send list (left, right): which of ``rows`` are in it, and where."""
        out = []
        for send in (self.send_l, self.send_r):
            k = np.searchsorted(send, rows)
            ok = k < len(send)
            ok[ok] = send[k[ok]] == rows[ok]
            out.append((ok, k[ok].astype(np.int64)))
        return tuple(out)

    def sent(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which of the owned ``rows`` (increasing) each neighbour holds as a ghost.

        Returns two boolean masks over ``rows``: in the left and in the right
        send list of the last :meth:`build`.
        """
        (in_l, _), (in_r, _) = self._places(rows)
        return in_l, in_r

    def ghosts_named(self, rows: np.ndarray) -> np.ndarray:
        """Tell the neighbours which of their ghosts are the owned ``rows``; hear theirs.

        ``rows``: owned rows, increasing. Each neighbour is sent the places in
        its ghost block of those of ``rows`` it holds (from the send lists of
        the last :meth:`build`); returns this rank's ghost rows that the
        neighbours named, increasing (collective between neighbours: every
        rank calls it).
        """
        (_, at_l), (_, at_r) = self._places(rows)
        n_l, n_r = self._exchange_counts(len(at_l), len(at_r))
        from_l, from_r = self._exchange(at_l, at_r, n_l, n_r, np.int64, ())
        # the left neighbour's send_r rows are this rank's first ghost block, in order
        return np.concatenate([self.slice_l.start + from_l, self.slice_r.start + from_r])

    def update(self, x: np.ndarray) -> None:
        """Copy the owners' current positions into the ghost rows of ``x`` (blocking)."""
        self.finish(self.start(x))

    def start(self, x: np.ndarray) -> list:
        """Post the position exchange (non-blocking); return the requests for :meth:`finish`.

        Until :meth:`finish` returns, the ghost rows of ``x`` are being written
        by MPI; the owned rows were copied into the send buffers, so they may
        change meanwhile (the fused step advances them).
        """
        gather_rows(x, self.send_l, self.buf_l)
        gather_rows(x, self.send_r, self.buf_r)
        c = self.comm
        return [
            c.Irecv(x[self.slice_r], self.right, _TAG_LEFT),
            c.Irecv(x[self.slice_l], self.left, _TAG_RIGHT),
            c.Isend(self.buf_l, self.left, _TAG_LEFT),
            c.Isend(self.buf_r, self.right, _TAG_RIGHT),
        ]

    @staticmethod
    def finish(requests: list) -> None:
        """Wait for the exchange posted by :meth:`start`."""
        MPI.Request.Waitall(requests)


def _with_rows(a: np.ndarray, n: int, rows: int) -> np.ndarray:
    """``a`` with ``rows`` rows whose first ``n`` are ``a[:n]``, reusing ``a``'s buffer.

    Ghost rows are appended after the owned rows at every rebuild; growing a
    buffer with 10 % headroom instead of concatenating keeps the rebuild from
    holding two copies of the position array.
    """
    base = a.base
    ok = (
        isinstance(base, np.ndarray)
        and base.ndim == a.ndim
        and base.shape[1:] == a.shape[1:]
        and base.dtype == a.dtype
    )
    buf = base if ok else a
    if buf.shape[0] >= rows and buf.flags.c_contiguous and buf.ctypes.data == a.ctypes.data:
        return buf[:rows]
    out = np.empty((rows + rows // 10 + 16,) + a.shape[1:], dtype=a.dtype)
    out[:n] = a[:n]
    return out[:rows]


def map_partners(store) -> int:
    """Set ``store.nbr`` (local row of every bond partner); return intact bonds missing one.

    The partner in slot ``s`` is the particle on lattice site ``key + dkey[s]``,
    found among owned and ghost rows by merging the sorted keys with
    themselves shifted by ``dkey[s]`` (no array of global size on any rank).
    """
    order = np.argsort(store.key)  # int64 already: no copy
    lat = store.lattice
    dkey = lat.slot_key_offsets()
    n = store.n_owned
    if store.nbr is None or store.nbr.shape != store.state.shape:
        store.nbr = np.empty(store.state.shape, dtype=np.int32)
    missing = int(_map_partners(store.key, order, n, dkey, store.state, store.nbr))
    if lat.periodic:
        missing += _map_wrapped(store, order)
    return missing


def _map_wrapped(store, order) -> int:
    """Partner rows of the bonds across a periodic boundary (WRAP slots); returns those missing.

    Their site is ``key + dkey[s]`` with the periodic coordinates wrapped
    (:meth:`pmpar.lattice.Lattice.partner_keys`), found by binary search in
    the sorted keys. Only rows at the period's ends have such slots.
    """
    rows, slots = np.nonzero(store.state[: store.n_owned] == WRAP)
    if not len(rows):
        return 0
    lat = store.lattice
    ic = lat.coords(store.key[rows]) + lat.offsets[slots]
    want = lat.key(lat.wrap(ic))
    sorted_keys = store.key[order]
    p = np.minimum(np.searchsorted(sorted_keys, want), len(sorted_keys) - 1)
    hit = sorted_keys[p] == want
    store.nbr[rows[hit], slots[hit]] = order[p[hit]]
    return int(np.count_nonzero(~hit))


@njit(cache=True)
def _map_partners(key, order, n_owned, dkey, state, nbr):
    """Partner rows by a merge: walking the rows in key order, the site wanted in
    slot ``s`` (``key + dkey[s]``) only increases, so one pointer per slot into
    the sorted keys moves forward only. O(rows x slots), sequential reads."""
    missing = 0
    m = order.shape[0]
    z = dkey.shape[0]
    # (the keys are read through order: rows are almost in key order already,
    # and a sorted copy of the keys would add 8 B/particle to a rebuild's peak)
    ptr = np.zeros(z, np.int64)
    for t in range(m):
        i = order[t]
        if i >= n_owned:
            continue  # ghosts have no partner slots
        for s in range(z):
            q = key[i] + dkey[s]
            p = ptr[s]
            while p < m and key[order[p]] < q:
                p += 1
            ptr[s] = p
            nbr[i, s] = -1
            if state[i, s] == 0:  # NO_BOND: no site there
                continue
            if p < m and key[order[p]] == q:
                nbr[i, s] = order[p]
            elif state[i, s] == 1:  # INTACT (WRAP slots: _map_wrapped)
                missing += 1
    return missing
