"""Checks at start-up that the job is the MPI job the launcher meant to start.

An MPI library without Slurm/PMI support under ``srun`` (or an mpi4py built
against another MPI than the ``mpirun`` used) silently starts N copies of a
one-rank job: each would compute the whole body and write the same files.
The launchers leave the intended task count in the environment; if MPI sees
fewer ranks, pmpar refuses to start.

(The kernel warm-up, which runs the step loop, is in :mod:`pmpar.runner`:
communication does not import the loop.)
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
