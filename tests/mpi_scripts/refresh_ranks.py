"""The pellets deck of tests/test_refresh.py with and without refreshes (for the rank test).

Prints ``state <hash>`` of the final state gathered by global id (the same
with and without refreshes, or it fails) and ``refreshes <n>`` of the run
with them.
"""

import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import make_sim  # noqa: E402
from test_refresh import pellets_deck, state_hash  # noqa: E402

from pmpar.sim import excepthook_abort  # noqa: E402

comm = MPI.COMM_WORLD
excepthook_abort(comm)
hashes = []
for refresh in (False, True):
    sim = make_sim(pellets_deck("fcc"), comm=comm)
    sim.refresh_lists = refresh
    for _ in range(sim.n_steps):
        sim.step(want_energy=sim.step_index % 50 == 0)
    st = sim.store
    n = st.n_owned
    parts = comm.gather((st.gid[:n], st.x[:n], st.v[:n], st.state[:n]), root=0)
    if comm.rank == 0:
        gid = np.concatenate([p[0] for p in parts])
        o = np.argsort(gid)
        hashes.append(state_hash([gid[o]] + [np.concatenate([p[k] for p in parts])[o]
                                             for k in (1, 2, 3)]))  # fmt: skip
    refreshes = comm.allreduce(sim.n_refreshes, op=MPI.MAX)
if comm.rank == 0:
    assert hashes[0] == hashes[1], hashes
    print("state", hashes[0])
    print("refreshes", refreshes)
