"""Python overhead of the step loop: time outside compiled kernels and MPI calls.

usage: mpirun -n P python scaling/profile_step.py [--kind fcc] [--n-per-rank 1e5]
       [--steps 300] [--json scaling/results/overhead.json]

Profiles ``--steps`` steps of the benchmark block with cProfile on every rank
and splits each rank's loop time into numba kernels (functions of
the ``pmpar.kernels`` package and ``pmpar.comm.halo`` compiled with numba), MPI calls
(the halo's non-blocking posts and waits, the rebuild check's all-reduce),
numpy array operations (zeroing the forces) and the rest: Python glue, array
views, numba dispatch. The rest is the overhead the issue bounds (5 % at 1e5
particles per rank). cProfile adds its own cost to every Python call, so the
figure is an upper bound.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import pkgutil
import pstats
import time

from _common import block_deck, record
from mpi4py import MPI
from numba.core.registry import CPUDispatcher

from pmpar import deck as deckmod
from pmpar import kernels
from pmpar import sim as sim_module
from pmpar.comm import halo
from pmpar.sim import Simulation


def _compiled_names() -> set:
    """(file, function name) of every numba dispatcher the step can call."""
    names = set()
    # every module of the kernels package (its private kernels too: bond_runs calls some)
    subs = [
        importlib.import_module(f"{kernels.__name__}.{m.name}")
        for m in pkgutil.iter_modules(kernels.__path__)
    ]
    for mod in (*subs, halo):
        # (and the kernels compiled per dimension, held in dicts)
        per_dim = [k for pair in kernels._BOND_KERNELS.values() for k in pair]
        per_dim += list(kernels.contact._CONTACT_FORCES.values())
        for obj in list(vars(mod).values()) + per_dim:
            if isinstance(obj, CPUDispatcher):
                code = obj.py_func.__code__
                names.add((code.co_filename, code.co_name))
    return names


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="fcc", choices=("fcc", "triangular"))
    ap.add_argument("--n-per-rank", type=float, default=1e5)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--json", default=None)
    ap.add_argument("--verbose", action="store_true", help="print the last rank's profile")
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    n = a.n_per_rank * comm.Get_size()
    sim = Simulation(deckmod.loads(block_deck(a.kind, n, a.steps + 10)), comm, log=None)
    for _ in range(3):
        sim.step()
    prof = cProfile.Profile()
    comm.Barrier()
    t0 = time.perf_counter()
    prof.enable()
    for _ in range(a.steps):
        sim.step()
    prof.disable()
    wall = time.perf_counter() - t0
    compiled = _compiled_names()
    # mpi4py's methods are C code called from these thin wrappers, so their
    # own (tottime) time is the MPI call
    mpi_wrappers = {
        (halo.__file__, "start"),
        (halo.__file__, "finish"),
        (sim_module.__file__, "_rebuild_check"),
    }
    kernel = mpi = numpy = 0.0
    for (file, _line, name), (_cc, _nc, tt, _ct, _callers) in pstats.Stats(prof).stats.items():
        if (file, name) in compiled:
            kernel += tt
        elif (file, name) in mpi_wrappers or (file == "~" and "mpi4py" in name):
            mpi += tt
        elif file == "~" and "numpy" in name:
            numpy += tt  # compiled array operations (e.g. zeroing the forces)
    other = wall - kernel - mpi - numpy
    if a.verbose and comm.Get_rank() == comm.Get_size() - 1:
        pstats.Stats(prof).sort_stats("tottime").print_stats(12)
    rows = comm.gather((wall, kernel, mpi, numpy, other), root=0)
    if comm.Get_rank() == 0:
        for r, (w, k, m, npy, o) in enumerate(rows):
            print(
                f"rank {r}: loop {w:.3f} s, kernels {100 * k / w:5.1f} %, "
                f"numpy {100 * npy / w:4.1f} %, MPI {100 * m / w:5.1f} %, "
                f"Python {100 * o / w:4.1f} %"
            )
        worst = max(o / w for w, _k, _m, _n, o in rows)
        record(
            {
                "benchmark": "overhead",
                "kind": a.kind,
                "particles": sim.n_total,
                "ranks": comm.Get_size(),
                "steps": a.steps,
                "per_rank": [
                    {"wall_s": w, "kernels_s": k, "mpi_s": m, "numpy_s": npy, "python_s": o}
                    for w, k, m, npy, o in rows
                ],
                "overhead_fraction_max": worst,
            },
            a.json,
        )


if __name__ == "__main__":
    main()
