"""The pellets deck of tests/test_refresh.py with and without refreshes (for the rank test).

Prints ``state <hash>`` of the final state gathered by global id (the same
with and without refreshes, or it fails), ``refreshes <n>`` of the run with
them, and ``missed <n>``: over every step of that run, the unbonded pairs
closer than the contact distance that an owned row's lists lack, or whose
partner is not on the row's rank (as owned row or ghost).

Then ``teleport <missed> <named> <rebuilt>``: after the first build, one
pellet row of rank 0 that rank 1 holds as a ghost is put just above the plate
at the cut between them, next to plate rows of both, and the rebuild request
is met by a refresh: the unbonded pairs within the contact distance the lists
then lack, or that are not on the rank (0), and how many ghosts rank 1 was
told to search (1). Then a row that rank 1 does not hold is put there: the
request must rebuild (``rebuilt`` 1), and the lists are complete again.
"""

import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import make_sim  # noqa: E402
from test_refresh import pellets_deck, state_hash, unlisted_contacts  # noqa: E402

from pmpar.sim import excepthook_abort  # noqa: E402

comm = MPI.COMM_WORLD
excepthook_abort(comm)


def missing_partners(sim, x) -> int:
    """Owned rows' neighbours within the contact distance (all ranks) not on this rank."""
    n = sim.store.n_owned
    x_all = np.concatenate(comm.allgather(x[:n]))
    dc2 = sim.contact_distance**2
    near_all = (((x[:n, None, :] - x_all[None, :, :]) ** 2).sum(-1) < dc2).sum(1)
    near_here = (((x[:n, None, :] - x[None, :, :]) ** 2).sum(-1) < dc2).sum(1)
    return int(np.count_nonzero(near_all != near_here))


hashes = []
for refresh in (False, True):
    sim = make_sim(pellets_deck("fcc"), comm=comm)
    sim.refresh_lists = refresh
    missed = 0
    for _ in range(sim.n_steps):
        sim.step(want_energy=sim.step_index % 50 == 0)
        pending = comm.allreduce(int(sim._need_rebuild), op=MPI.MAX)  # (all ranks alike)
        assert pending == int(sim._need_rebuild)
        if refresh and not sim._need_rebuild:
            x = sim.store.x.copy()
            sim.halo.update(x)  # the ghosts at x_{k+1} too
            missed += unlisted_contacts(sim, x) + missing_partners(sim, x)
    st = sim.store
    n = st.n_owned
    parts = comm.gather((st.gid[:n], st.x[:n], st.v[:n], st.state[:n]), root=0)
    if comm.rank == 0:
        gid = np.concatenate([p[0] for p in parts])
        o = np.argsort(gid)
        hashes.append(state_hash([gid[o]] + [np.concatenate([p[k] for p in parts])[o]
                                             for k in (1, 2, 3)]))  # fmt: skip
    refreshes = comm.allreduce(sim.n_refreshes, op=MPI.MAX)
    missed = comm.allreduce(missed, op=MPI.SUM)
# the teleport
sim = make_sim(pellets_deck("fcc"), comm=comm)
sim.step()
st = sim.store
h = sim.halo
r0 = sim.lattice.r0
named = 0
if comm.size > 1:
    cut = comm.bcast(h.hi if comm.rank == 0 else None, root=0)
    if comm.rank == 0:
        pellet = np.flatnonzero(
            (st.x[h.send_r, 2] > 0.04) & (st.x[h.send_r, 0] < cut) & (st.x[h.send_r, 0] > cut - r0)
        )
        assert len(pellet), "no pellet row within a r0 of the cut"
        i = h.send_r[pellet[0]]
        st.x[i] = [cut - 0.05 * r0, 0.03, 0.025 + 0.7 * r0]  # above the plate, at the cut
    sim._need_rebuild = sim._refresh_ok = sim._exact = True
    sim.update_lists()
    assert sim.n_refreshes == 1 and sim.n_rebuilds == 1
    x = st.x.copy()
    sim.halo.update(x)
    t_missed = comm.allreduce(unlisted_contacts(sim, x) + missing_partners(sim, x), op=MPI.SUM)
    named = comm.allreduce(sim.n_refreshed_ghosts if comm.rank == 1 else 0, op=MPI.SUM)
    if comm.rank == 0:  # a row deeper in rank 0, not a ghost of rank 1's
        sent = np.zeros(st.n_owned, dtype=bool)
        sent[h.send_r] = True
        deep = np.flatnonzero((st.x[: st.n_owned, 2] > 0.04) & ~sent)
        st.x[deep[0]] = [cut - 0.05 * r0, 0.03 + 0.9 * r0, 0.025 + 0.7 * r0]
    sim._need_rebuild = sim._refresh_ok = sim._exact = True
    sim.update_lists()
    rebuilt = sim.n_rebuilds - 1
    x = st.x.copy()
    sim.halo.update(x)
    t_missed += comm.allreduce(unlisted_contacts(sim, x) + missing_partners(sim, x), op=MPI.SUM)
else:
    t_missed, rebuilt = 0, 1
if comm.rank == 0:
    print("teleport", t_missed, named, rebuilt)
    assert hashes[0] == hashes[1], hashes
    print("state", hashes[0])
    print("refreshes", refreshes)
    print("missed", missed)
