"""What every benchmark under scaling/ records: machine, commit, date, and the block it runs.

Imported by the scripts next to it (``python scaling/bench_x.py`` puts this
directory on ``sys.path``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import time
from pathlib import Path

#: the benchmark block: linear law, no breaking (r_t far away), a small random
#: velocity so that every bond is stretched; no output
DECK = """
[lattice]
kind = "{kind}"
spacing = 0.001
size = {size}
[[material]]
name = "m"
density = 2000.0
{law}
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


def block_size(kind: str, n: float, r0: float = 0.001) -> list[float]:
    """Box [m] of a block of about ``n`` particles, 2:1:1/2 (fcc) or 4:1 (triangular)."""
    if kind == "fcc":
        side = (n * r0**3 / math.sqrt(2)) ** (1 / 3)  # volume per site r0^3/sqrt2
        size = [2 * side, side, side / 2]
    else:
        side = (n * math.sqrt(3) / 2 * r0**2) ** 0.5
        size = [2 * side, side / 2]
    return [round(s, 6) for s in size]


#: the block's bond law: Eq. 15, or Eq. 1 with the paper's integer exponents
LAWS = {"linear": 'law = "linear"', "lj": 'law = "lj"\np = 6\nq = 12',
        "softening": 'law = "softening"\nr_p = 1.05'}  # fmt: skip


def block_deck(kind: str, n: float, steps: int, law: str = "linear") -> str:
    """Deck text of the benchmark block (``law``: a key of :data:`LAWS`)."""
    return DECK.format(kind=kind, size=block_size(kind, n), steps=steps, law=LAWS[law])


def commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def record(rec: dict, path: str | None) -> dict:
    """Add machine, cpu, commit and date to ``rec``, print it as JSON, append it to ``path``."""
    rec = rec | {
        "machine": platform.node(),
        "cpu": cpu_model(),
        "commit": commit(),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(json.dumps(rec))
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        with p.open("a") as fh:
            fh.write(json.dumps(rec) + "\n")
    return rec


def mpi_env() -> dict:
    """Environment of the ``mpirun`` children.

    Returns
    -------
    dict
        ``os.environ`` plus, unless already set, Open MPI's switches for running
        as root and for more ranks than detected slots.
    """
    env = dict(os.environ)
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    env.setdefault("OMPI_MCA_rmaps_base_oversubscribe", "1")
    return env
