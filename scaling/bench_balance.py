"""Load-balance benchmark: a body that flies along the slab axis piles up in one slab.

usage: mpirun -n P python scaling/bench_balance.py [--steps 3000] [--spacing 0.0025]

Runs the same deck with decomposition.rebalance = 0 (never) and 1.25, prints
the loop time, particle-steps/s and the force time min/max over ranks, and
checks that the final positions are bitwise the same.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.sim import Simulation

DECK = """
[lattice]
kind = "triangular"
spacing = {spacing}
size = [0.3, 0.6]
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 3.0e10
r_t = 1.01
[initial]
velocity = [0.0, 400.0]
random_velocity = 5.0
[run]
steps = {steps}
thermo_every = 1000000
[output]
every = 0
[decomposition]
rebalance = {limit}
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--spacing", type=float, default=0.0025)
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    final = {}
    for limit in (0.0, 1.25):
        text = DECK.format(spacing=a.spacing, steps=a.steps, limit=limit)
        sim = Simulation(deckmod.loads(text), comm, log=None)
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(a.steps):
            sim.step()
        comm.Barrier()
        wall = time.perf_counter() - t0
        force = comm.allgather(sim.timers["force"])
        g = sim.gather()
        if comm.Get_rank() == 0:
            final[limit] = g["x"]
            print(
                json.dumps(
                    {
                        "benchmark": "balance",
                        "rebalance": limit,
                        "ranks": comm.Get_size(),
                        "particles": sim.n_total,
                        "steps": a.steps,
                        "wall_s": round(wall, 2),
                        "particle_steps_per_s": sim.n_total * a.steps / wall,
                        "force_s_min": round(min(force), 2),
                        "force_s_max": round(max(force), 2),
                        "rebalances": sim.n_rebalances,
                        "rebuilds": sim.n_rebuilds,
                    }
                )
            )
    if comm.Get_rank() == 0:
        print("bitwise identical:", bool(np.array_equal(final[0.0], final[1.25])))


if __name__ == "__main__":
    main()
