"""Migration across several slabs at once: a particle of the first slab is moved
into the last one and must arrive there, with all its travelling arrays."""

import numpy as np
from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.comm.migrate import migrate
from pmpar.sim import Simulation, excepthook_abort

comm = MPI.COMM_WORLD
excepthook_abort(comm)
text = open(__import__("sys").argv[1]).read().replace("t_end = 4.0e-4", "steps = 1")
sim = Simulation(deckmod.loads(text, ["lattice.spacing=0.005"]), comm, log=None)
st = sim.store
n_before = comm.allreduce(st.n_owned)
moved = None
if comm.Get_rank() == 0:
    k = st.n_owned // 2
    moved = int(st.gid[k])
    st.x[k, sim.axis] = 10.0  # far beyond the last cut
    st.state[k, :] = 7  # a marker that must travel with it
moved = comm.bcast(moved)
migrate(comm, sim.decomp, st)
n_after = comm.allreduce(st.n_owned)
here = np.nonzero(st.gid[: st.n_owned] == moved)[0]
owner = comm.allgather(len(here))
assert n_after == n_before, (n_before, n_after)
assert owner == [0] * (comm.Get_size() - 1) + [1], owner
if len(here):
    assert np.all(st.state[here[0]] == 7)
    assert st.x[here[0], sim.axis] == 10.0
    assert np.all(np.diff(st.gid[: st.n_owned]) > 0)
if comm.Get_rank() == 0:
    print("ok")
