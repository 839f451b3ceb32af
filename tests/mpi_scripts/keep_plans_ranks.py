"""Crushing blocks, periodic across their width (bonds across the period break), with
the bond plans kept at rebuilds and without (for the rank test of tests/test_contact.py).

At every rebuild of the run that keeps them, on every rank, the plan and the runs
must be those a new plan and new runs give (or it fails). Prints ``state <hash>``
of each run's final state gathered by global id (the two must agree), and
``kept <n>``: the rebuilds, summed over the ranks, that kept a plan.
"""

import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import make_sim  # noqa: E402
from test_contact import _crush_deck  # noqa: E402
from test_refresh import state_hash  # noqa: E402

from pmpar import kernels  # noqa: E402
from pmpar.sim import excepthook_abort  # noqa: E402

comm = MPI.COMM_WORLD
excepthook_abort(comm)
text = _crush_deck("triangular", periodic=True, steps=300)
text += '[decomposition]\naxis = "x"\n'


def checked(sim):
    rebuild = sim.rebuild

    def run():
        rebuild()
        st = sim.store
        n, on = st.n_owned, sim.contact.enabled
        plan = kernels.bond_plan(st.nbr, st.state, n, sim.backward, on)
        runs = kernels.bond_runs(st.nbr, st.state, sim.forward_slots, plan[0], plan[1], st.mat,
                                 sim.pair_law, sim.law_table, n_own=n, contact=on)  # fmt: skip
        assert sim.plan[:2] == plan[:2] and np.array_equal(sim.plan[2], plan[2])
        for a, b in zip(sim.runs[:4], runs[:4], strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(sim.runs[5], runs[5])
        vec = runs[3]
        assert np.array_equal(sim.runs[4][vec], runs[4][vec])

    sim.rebuild = run


for keep in (True, False):
    sim = make_sim(text, comm=comm)
    sim.keep_plans = keep
    if keep:
        checked(sim)
    for _ in range(sim.n_steps):
        sim.step()
    st = sim.store
    n = st.n_owned
    parts = comm.gather((st.gid[:n], st.x[:n], st.v[:n], st.state[:n]), root=0)
    kept = comm.allreduce(sim.n_plans_kept, op=MPI.SUM)
    broken = comm.allreduce(sim.broken_local, op=MPI.SUM)
    if comm.rank == 0:
        gid = np.concatenate([p[0] for p in parts])
        o = np.argsort(gid)
        h = state_hash([gid[o]] + [np.concatenate([p[k] for p in parts])[o] for k in (1, 2, 3)])
        print(f"state {h}")
        print(f"kept {kept} broken {broken} rebuilds {sim.n_rebuilds}")
