"""Throughput benchmark: a bonded block, linear law, no breaking.

usage: mpirun -n P python scaling/bench_throughput.py [--kind fcc|triangular]
       [--n 1e6] [--steps 100] [--repeat 3] [--json scaling/results/throughput.json]

Prints and records (JSON, one line per run) particle-steps per second of the
step loop (start-up and the first, compiling, steps excluded; best of
``--repeat`` loops, because other jobs on a shared machine only ever slow a
loop down), the start-up time, the per-section times (force, integrate,
halo, rebuild; max over ranks) and the peak RSS per rank.
"""

from __future__ import annotations

import argparse
import resource
import time

from _common import block_deck, record
from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.sim import PHASES, Simulation


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="fcc", choices=("fcc", "triangular"))
    ap.add_argument("--law", default="linear", choices=("linear", "lj", "softening"))
    ap.add_argument("--n", type=float, default=1e5, help="target particle count")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3, help="loops of --steps; the best is kept")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    text = block_deck(a.kind, a.n, a.steps * (a.repeat + 1), a.law)
    sim = Simulation(deckmod.loads(text), comm, log=None)
    for _ in range(3):  # compile, first rebuild
        sim.step()
    best = None
    for _ in range(a.repeat):
        for p in sim.timers:
            sim.timers[p] = 0.0
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(a.steps):
            sim.step()
        wall = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)  # the same on all ranks
        if best is None or wall < best[0]:
            best = (wall, dict(sim.timers))
    wall, timers = best
    sections = {p: comm.allreduce(timers[p], op=MPI.MAX) for p in PHASES}
    sections_avg = {p: comm.allreduce(timers[p], op=MPI.SUM) / comm.Get_size() for p in PHASES}
    rss = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, op=MPI.MAX)
    if comm.Get_rank() == 0:
        record(
            {
                "benchmark": "throughput",
                "kind": a.kind,
                "law": a.law,
                "particles": sim.n_total,
                "ranks": comm.Get_size(),
                "steps": a.steps,
                "wall_s": wall,
                "particle_steps_per_s": sim.n_total * a.steps / wall,
                "startup_s": sim.startup_seconds,
                "sections_s_max": sections,
                "sections_s_avg": sections_avg,
                "peak_rss_bytes_max_rank": rss,
                "rebuilds": sim.n_rebuilds,
            },
            a.json,
        )


if __name__ == "__main__":
    main()
