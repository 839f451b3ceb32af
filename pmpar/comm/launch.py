"""Checks at start-up that the job is the MPI job the launcher meant to start.

An MPI library without Slurm/PMI support under ``srun`` (or an mpi4py built
against another MPI than the ``mpirun`` used) silently starts N copies of a
one-rank job: each would compute the whole body and write the same files.
The launchers leave the intended task count in the environment; if MPI sees
fewer ranks, pmpar refuses to start.

numba compiles the kernels into an on-disk cache the first time; if every rank
compiles at once, N processes write the same cache files (a storm on a shared
file system). :func:`warm_kernels` lets rank 0 compile first; the others then
load the cached machine code.
"""

from __future__ import annotations

import os

from ..errors import RunError

#: environment variables in which launchers give the number of tasks they started
LAUNCHER_SIZE = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE")


def expected_ranks(env=None) -> tuple[str, int] | None:
    """``(variable, tasks)`` the launcher says it started, or ``None``."""
    env = os.environ if env is None else env
    for k in LAUNCHER_SIZE:
        v = env.get(k, "")
        if v.strip().isdigit() and int(v) > 0:
            return k, int(v)
    return None


def check_world(comm, env=None) -> None:
    """Refuse to run when MPI sees another number of ranks than the launcher started."""
    exp = expected_ranks(env)
    if exp is not None and exp[1] != comm.Get_size():
        raise RunError(
            f"launch: the launcher started {exp[1]} tasks ({exp[0]}={exp[1]}) but MPI sees "
            f"{comm.Get_size()} rank(s): this MPI lacks the launcher's PMI support, or mpi4py "
            f"was built against another MPI; use the matching mpirun or srun --mpi=pmix"
        )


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
[run]
steps = 2
"""


def _touch() -> None:
    """Run two steps of a tiny 2D and 3D body on this rank alone: every kernel, with
    the signatures the step loop really uses, is compiled or loaded from the cache."""
    from mpi4py import MPI

    from ..deck import loads
    from ..sim import Simulation

    for kind, size in (("triangular", "[3.0, 3.0]"), ("fcc", "[2.0, 2.0, 2.0]")):
        sim = Simulation(loads(_TINY.format(kind=kind, size=size)), MPI.COMM_SELF, log=None)
        sim.step(want_energy=True)
        sim.step()
