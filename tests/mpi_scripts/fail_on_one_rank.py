"""An exception on the last rank only, while the others wait in a collective.

With pmpar's excepthook the job must abort (MPI_Abort) instead of hanging.
"""

import sys

from mpi4py import MPI

from pmpar.sim import excepthook_abort

comm = MPI.COMM_WORLD
excepthook_abort(comm)
if comm.Get_rank() == comm.Get_size() - 1:
    raise RuntimeError("injected failure on the last rank")
comm.Barrier()  # the other ranks would wait here forever without the abort
sys.exit(0)
