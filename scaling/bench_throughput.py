"""Throughput benchmark: a bonded block, linear law, no breaking.

usage: mpirun -n P python scaling/bench_throughput.py [--kind fcc|triangular]
       [--n 1e6] [--steps 200] [--json scaling/results/throughput.json]

Prints machine, commit, ranks, particles and particle-steps per second of the
step loop (start-up and the first, compiling, step excluded), and appends a
JSON record that plots read.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import time
from pathlib import Path

from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.sim import Simulation

DECK = """
[lattice]
kind = "{kind}"
spacing = 0.001
size = {size}
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 1.0e9
r_t = 1.1
[initial]
random_velocity = 1e-3
[run]
steps = {steps}
thermo_every = 1000000
[output]
every = 0
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="fcc", choices=("fcc", "triangular"))
    ap.add_argument("--n", type=float, default=1e5, help="target particle count")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    r0 = 0.001
    if a.kind == "fcc":
        side = (a.n * r0**3 / math.sqrt(2)) ** (1 / 3)  # volume per site r0^3/sqrt2
        size = [2 * side, side, side / 2]
    else:
        side = (a.n * math.sqrt(3) / 2 * r0**2) ** 0.5
        size = [2 * side, side / 2]
    text = DECK.format(kind=a.kind, size=[round(s, 6) for s in size], steps=a.steps)
    sim = Simulation(deckmod.loads(text), comm, log=None)
    sim.step()  # compile
    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(a.steps):
        sim.step()
    comm.Barrier()
    wall = time.perf_counter() - t0
    rate = sim.n_total * a.steps / wall
    if comm.Get_rank() == 0:
        try:
            commit = subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                capture_output=True,
                text=True,
                cwd=Path(__file__).parent,
            ).stdout.strip()
        except OSError:
            commit = "unknown"
        rec = {
            "benchmark": "throughput",
            "kind": a.kind,
            "particles": sim.n_total,
            "ranks": comm.Get_size(),
            "steps": a.steps,
            "wall_s": wall,
            "particle_steps_per_s": rate,
            "startup_s": sim.startup_seconds,
            "machine": platform.node(),
            "cpu": platform.processor() or platform.machine(),
            "commit": commit,
            "date": time.strftime("%Y-%m-%d"),
        }
        print(json.dumps(rec))
        if a.json:
            p = Path(a.json)
            p.parent.mkdir(parents=True, exist_ok=True)
            with p.open("a") as f:
                f.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
