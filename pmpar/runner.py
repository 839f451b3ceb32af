"""Putting a run together: kernel warm-up, output directory, the step loop, the writer.

The one place where a run is assembled, used by ``pmpar run``
(:mod:`pmpar.cli`) and ``pmpar sweep`` (:mod:`pmpar.sweep`); both import it,
neither imports the other. Communication (:mod:`pmpar.comm`) does not know
the step loop: the warm-up that runs it lives here.

numba compiles the kernels into an on-disk cache the first time; if every rank
compiles at once, N processes write the same cache files (a storm on a shared
file system). :func:`warm_kernels` lets rank 0 compile first; the others then
load the cached machine code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def run_deck(d, outdir, comm, overwrite=False, restart=None, unsafe_dt=False, log=print):
    """Run a validated deck into ``outdir`` on ``comm`` (collective).

    Parameters
    ----------
    d : pmpar.deck.Deck
        A loaded, checked deck.
    outdir : str or os.PathLike
        Output directory.
    comm : mpi4py.MPI.Comm
        The ranks that run it.
    overwrite : bool, optional
        Replace an existing ``particles.h5``.
    restart : str or os.PathLike, optional
        Checkpoint to continue from (appending to its run).
    unsafe_dt : bool, optional
        Accept an explicit ``run.dt`` above the stability limit.
    log : callable or None, optional
        Where thermo lines go (``None``: nowhere).

    Returns
    -------
    sim : pmpar.sim.Simulation
    path : pathlib.Path
        The ``particles.h5`` written.
    last : dict
        The last thermo row.
    """
    from .io import checkpoint
    from .io.writer import H5MDWriter, check_outdir
    from .sim import Simulation

    outdir = Path(outdir)
    # before the expensive set-up: refuse to clobber, or find the run to continue
    check_outdir(comm, outdir, overwrite, append=bool(restart))
    warm_kernels(comm)
    sim = Simulation(d, comm, unsafe_dt=unsafe_dt, log=log)
    resume = checkpoint.read(sim, Path(restart)) if restart else None
    writer = H5MDWriter(sim, outdir, overwrite=overwrite, resume=resume)
    # a full disk fails on some rank as an OutputError, printed by that rank; it
    # exits with status 2 and mpirun ends the others
    last = sim.run(writer, checkpoint_path=outdir / "checkpoint.h5")
    writer.close()
    return sim, writer.path, last


def warm_kernels(comm) -> None:
    """Compile (or load) the numba kernels, rank 0 first (collective)."""
    if comm.Get_rank() == 0:
        _touch()
    comm.Barrier()
    if comm.Get_rank() != 0:
        _touch()


_TINY = """
[lattice]
kind = "{kind}"
spacing = 1.0
size = {size}
[[material]]
name = "m"
density = 1.0
law = "linear"
E = 1.0
r_t = 1.1
[initial]
random_velocity = 0.1
[[load]]
kind = "blast"
face = "xmin"
P0 = 0.1
td = 1.0
depth = 1.0
[run]
steps = 2
"""


def _touch() -> None:
    """Run two steps of a tiny 2D and 3D body on this rank alone, and call the kernels of
    rigid bodies, the blast and contact it does not reach: the kernels most steps of a
    run use are compiled or loaded from the cache, with the signatures the step loop
    really uses.

    Not all of them: those that only some runs reach (bonds across a period, the
    refresh of fast rows, the scan of broken bonds, friction, fragments, the body's
    dt checks) compile or load where a run first needs them, each rank at once.
    Loading them all here would cost every run's start-up about 10 ms a kernel.
    """
    from mpi4py import MPI

    from . import kernels
    from .deck import loads
    from .loads.blast import gather_axis, push_fronts
    from .loads.rigid import (
        contact_power,
        kick,
        most_contacts,
        moved2,
        pack_contacts,
        rigid_contacts,
        rigid_push,
        sum_reaction,
    )
    from .sim import Simulation

    for kind, size in (("triangular", "[3.0, 3.0]"), ("fcc", "[2.0, 2.0, 2.0]")):
        sim = Simulation(loads(_TINY.format(kind=kind, size=size)), MPI.COMM_SELF, log=None)
        sim.step(want_energy=True)
        sim.step()
        # kernels the tiny body does not reach: rigid bodies, bonds breaking into contact
        st = sim.store
        d = st.x.shape[1]
        rows, fv = np.empty(st.n_owned, dtype=np.int64), np.empty((st.n_owned, d))
        every = np.arange(st.n_owned, dtype=np.int64)
        m = rigid_contacts(st.x, every, st.n_owned, np.zeros(d), 0.5, 1.0,
                           np.ones(d, dtype=np.bool_), np.zeros(d), np.zeros_like(st.x), rows,
                           fv, True)  # fmt: skip
        contact_power(fv[:m], st.v, rows[:m])
        mask, zero = np.ones(d, dtype=np.bool_), np.zeros(d)
        rigid_push(st.x, st.v, every, st.n_owned, zero, 0.5, 1.0, mask, zero,
                   np.zeros_like(st.x), rows, fv)  # fmt: skip
        moved2(zero, zero, mask)
        kick(np.zeros(d), zero, 1.0, zero)
        buf = np.empty((1, 1 + m * (1 + d)))
        pack_contacts(buf[0], st.gid, rows[:m], fv[:m], m)
        most_contacts(buf)
        sum_reaction(buf, d, np.zeros(d))
        # the blast's push without depth (the tiny body's has one)
        push_fronts(np.zeros_like(st.x), st.v, every[:1], 0, 1.0, np.empty(1), np.empty(1))
        gather_axis(st.v, every[:1], 0, np.empty(1))
        none = np.zeros(0, dtype=np.int64)
        kernels.merge_pairs(st.gid, none, none, none, none)
        # the contact forces, and which of a step's new pairs the bond kernels sum
        n = st.n_owned
        e32, e64 = np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int64)
        kernels.contact_forces(
            st.x, st.gid, st.mat, e32, np.zeros(1, dtype=np.int64), e32, e64, e64, sim.pair_law,
            sim.law_table, 1.0, 1.0, np.zeros((n, d)), False, sim.period, e64,
            np.zeros(n, dtype=np.uint8),
        )  # fmt: skip
        kernels.pairs_in_slots(st.x, st.nbr, st.state, sim.period, e64, e64)
        if sim.contact.enabled:  # (with friction: the lists' share of the contact kernel)
            lists = (sim.c_rows, sim.c_start, sim.c_cand)
            kernels.force_lists(st.x, st.nbr, st.state, sim.period, *lists)
