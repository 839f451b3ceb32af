"""Memory per particle: peak and steady-state RSS at two sizes, and where the bytes go.

usage: python scaling/bench_memory.py [--kind fcc|triangular] [--n 5e5,2e6] [--steps 20]
       [--json scaling/results/memory.json]

Each size runs in a fresh process (one rank; the per-rank footprint of a
P-rank run is the same plus its ghost rows): build the benchmark block, run
``--steps`` steps (a rebuild included), then read the peak RSS (``ru_maxrss``:
start-up temporaries included) and the current RSS (``VmRSS``: steady state).
The slope between the two sizes is the cost of one more particle, without
the interpreter, numba and MPI. The table lists every per-particle array of
the run (the store, the force and reference arrays, the contact lists, the
halo buffers) in bytes per owned particle.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _vm_rss() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def child(kind: str, n: float, steps: int) -> dict:
    """Run one size in this process; return RSS figures and the array table."""
    import resource

    import numpy as np
    from _common import block_deck
    from mpi4py import MPI

    from pmpar import deck as deckmod
    from pmpar.sim import Simulation

    sim = Simulation(deckmod.loads(block_deck(kind, n, steps + 1)), MPI.COMM_WORLD, log=None)
    peak_startup = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    sim._need_rebuild = True
    for k in range(steps):
        sim.step()
        if k == steps // 2:
            sim._need_rebuild = True  # a rebuild at steady state: its temporaries count
    n_owned = sim.store.n_owned
    arrays = {}
    for name, a in vars(sim.store).items():
        if isinstance(a, np.ndarray):
            arrays["store." + name] = a.nbytes
    for name, a in vars(sim).items():
        # (sim.f is a view of sim._f_buf, which also holds the contact search's scratch)
        if isinstance(a, np.ndarray) and a.nbytes > 1000 and name != "f":
            arrays["sim." + name] = a.nbytes
    for name, a in vars(sim.halo).items():
        if isinstance(a, np.ndarray) and a.nbytes > 1000:
            arrays["halo." + name] = a.nbytes
    return {
        "particles": int(sim.n_total),
        "peak_rss_startup": peak_startup,
        "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "rss": _vm_rss(),
        "arrays_per_particle": {k: v / n_owned for k, v in sorted(arrays.items())},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="fcc", choices=("fcc", "triangular"))
    ap.add_argument("--n", default="5e5,2e6", help="two particle counts")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json", default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    sizes = [float(s) for s in a.n.split(",")]
    if a.child:
        print(json.dumps(child(a.kind, sizes[0], a.steps)))
        return
    from _common import record

    runs = []
    for n in sizes:
        out = subprocess.run(
            [sys.executable, __file__, "--child", "--kind", a.kind, "--n", str(n),
             "--steps", str(a.steps)],
            capture_output=True, text=True, check=True, env=os.environ | {"PYTHONPATH": str(HERE)},
        )  # fmt: skip
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    lo, hi = runs[0], runs[-1]
    dn = hi["particles"] - lo["particles"]
    peak = (hi["peak_rss"] - lo["peak_rss"]) / dn
    peak_startup = (hi["peak_rss_startup"] - lo["peak_rss_startup"]) / dn
    steady = (hi["rss"] - lo["rss"]) / dn
    table = hi["arrays_per_particle"]
    print(f"{a.kind}: {lo['particles']} and {hi['particles']} particles")
    print(f"  peak RSS slope   {peak:7.1f} B/particle (start-up and rebuild temporaries included)")
    print(f"  of which start-up {peak_startup:7.1f} B/particle (peak when the body is built)")
    print(f"  steady RSS slope {steady:7.1f} B/particle")
    print(f"  arrays (at {hi['particles']}), bytes per owned particle:")
    for k, v in table.items():
        print(f"    {k:<22} {v:7.1f}")
    print(f"    {'sum':<22} {sum(table.values()):7.1f}")
    record(
        {
            "benchmark": "memory",
            "kind": a.kind,
            "particles": [lo["particles"], hi["particles"]],
            "peak_rss_bytes": [lo["peak_rss"], hi["peak_rss"]],
            "rss_bytes": [lo["rss"], hi["rss"]],
            "peak_slope_bytes_per_particle": peak,
            "startup_peak_slope_bytes_per_particle": peak_startup,
            "steady_slope_bytes_per_particle": steady,
            "arrays_bytes_per_particle": table,
        },
        a.json,
    )


if __name__ == "__main__":
    main()
