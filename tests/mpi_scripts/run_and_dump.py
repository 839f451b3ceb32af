"""Run a deck on all ranks of COMM_WORLD and dump the final state by global id.

usage: run_and_dump.py DECK OUT.npz [DECK OUT.npz ...] [--set k=v ...]

(several decks one after the other in one launch, each with the same ``--set``s)

Also checks, on the full gathered state, that both endpoints of every bond
agree on whether it is intact, and counts broken bonds whose endpoints
started on different ranks and particles that migrated. Records the slab
cuts at the start and at the end, how often they were re-placed and how many
particles each rank owns at the end.
"""

import sys

import numpy as np
from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.body import make_lattice
from pmpar.comm import fragments
from pmpar.sim import Simulation, excepthook_abort

comm = MPI.COMM_WORLD
excepthook_abort(comm)
args = sys.argv[1:]
first_set = args.index("--set") if "--set" in args else len(args)
runs = list(zip(args[:first_set:2], args[1:first_set:2], strict=True))
sets = [a for a in args[first_set:] if a != "--set"]


def run_and_dump(deck_path, out):
    d = deckmod.load(deck_path, sets)
    sim = Simulation(d, comm, log=None)
    x0_owner_cuts = sim.decomp.cuts.copy()
    sim.run()
    migrated = comm.allreduce(sim.n_migrated, op=MPI.SUM)
    owned_end = comm.gather(sim.store.n_owned, root=0)
    labels = fragments.labels(sim)
    parts = comm.gather((sim.store.gid[: sim.store.n_owned].copy(), labels), root=0)
    g = sim.gather()
    if comm.Get_rank() == 0:
        lat = make_lattice(d)
        opp = lat.opposite
        gid, state, nbr = g["gid"], g["state"], g["nbr_gid"]
        assert np.array_equal(gid, np.arange(len(gid))), "global ids are not dense"
        i, s = np.nonzero(nbr >= 0)
        j = nbr[i, s]
        # the partner's slot for the same bond is the opposite direction
        assert np.array_equal(nbr[j, opp[s]], gid[i]), "bond tables are not symmetric"
        disagree = int(np.count_nonzero(state[i, s] != state[j, opp[s]]))
        broken = (state[i, s] == 2) & (gid[i] < j)
        lg = np.concatenate([p_[0] for p_ in parts])
        lab = np.concatenate([p_[1] for p_ in parts])[np.argsort(lg)]
        np.savez(
            out,
            fragment=lab,
            x=g["x"],
            v=g["v"],
            x0=g["x0"],
            state=state,
            nbr_gid=nbr,
            disagree=disagree,
            n_broken=int(np.count_nonzero(broken)),
            migrated=migrated,
            ranks=comm.Get_size(),
            cuts=x0_owner_cuts,
            cuts_end=sim.decomp.cuts,
            rebalances=sim.n_rebalances,
            owned_end=np.array(owned_end),
            bi=gid[i][broken],
            bj=j[broken],
        )


for deck_path, out in runs:
    run_and_dump(deck_path, out)
