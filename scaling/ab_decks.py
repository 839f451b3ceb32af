"""Two versions of pmpar on the same deck, in one process, interleaved: a low-noise A/B.

usage: mpirun -n P python scaling/ab_decks.py --base DIR [--decks jobs/a.toml ...]
       [--block 200] [--steps N] [--json FILE]

Separate runs of a deck on a shared VM drift by 10-30 % from one minute to the
next, more than most single changes are worth. This script copies the
``pmpar`` package of another checkout (``--base``: a git worktree of the older
commit) to a scratch directory as ``pmpar_base`` (its absolute imports
renamed), builds each deck with both versions in one process, and steps the
two alternately in blocks of ``--block`` steps to the deck's end (or for
``--steps``), timing each block between barriers; the first block of each,
which compiles or loads the kernels, is not counted. So both versions see the
same machine at nearly the same moments. It then compares the final
positions bit for bit, by global id (``bitwise``: the change is a pure speed-up).

Numba compiles lazily: a kernel first needed late in a run (contact after
the first break, the body's dt estimate) is compiled inside a timed block if
the cache is cold. Run the script twice after a code change and keep the
second pass.

Only the step loop is timed (``Simulation.step``, no thermo or output): the
code, not the deck's I/O. One JSON line per deck: steps, particles, seconds
of each version, the speed-up (base / HEAD), ``bitwise``, and the loads
timer of each.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import importlib
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

ROOT = Path(__file__).resolve().parents[1]


def _copy_as_base(base: Path, comm) -> Path:
    """``base/pmpar`` copied as ``pmpar_base`` into a scratch directory (rank 0 writes).

    The directory is the same for the same ``base`` on every run, and a file
    is written only where its text changed: numba's cache keys a kernel by
    its source file's path and modification time, so the base's kernels
    compiled in one pass are loaded in the next. (Until session 15 the copy
    went to a new directory each run: the base compiled the kernels it first
    needs late in a deck, contact after the first break, the body's dt
    estimate, inside timed blocks on every pass, which flattered HEAD.)
    """
    key = hashlib.sha256(str(base.resolve()).encode()).hexdigest()[:12]
    tmp = Path(tempfile.gettempdir()) / f"pmpar-ab-{key}"
    if comm.rank == 0:
        src_root = base / "pmpar"
        dest = tmp / "pmpar_base"
        dest.mkdir(parents=True, exist_ok=True)
        wanted = set()
        for f in src_root.rglob("*.py"):
            if "__pycache__" in f.parts:
                continue
            rel = f.relative_to(src_root)
            wanted.add(rel)
            text = f.read_text()
            new = re.sub(r"\b(from|import) pmpar\.", r"\1 pmpar_base.", text)
            new = re.sub(r"\bfrom pmpar import", "from pmpar_base import", new)
            out = dest / rel
            if not out.exists() or out.read_text() != new:
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_text(new)
        for f in dest.rglob("*.py"):  # files the base no longer has
            if "__pycache__" not in f.parts and f.relative_to(dest) not in wanted:
                f.unlink()
    comm.Barrier()
    return tmp


def _by_id(sim, comm) -> bytes | None:
    """Every rank's owned ``(gid, x)`` on rank 0, sorted by global id, as bytes (elsewhere None).

    Compared by id, not row by row: which rank owns a particle that has just
    crossed a slab cut depends on when the last rebuild migrated it.
    """
    n = sim.store.n_owned
    parts = comm.gather((sim.store.gid[:n], sim.store.x[:n]), root=0)
    if comm.rank != 0:
        return None
    gid = np.concatenate([p[0] for p in parts])
    x = np.concatenate([p[1] for p in parts])
    o = np.argsort(gid)
    return gid[o].tobytes() + x[o].tobytes()


def run_pair(path: str, block: int, steps: int | None, comm) -> dict:
    deck_a = importlib.import_module("pmpar.deck")
    sim_a = importlib.import_module("pmpar.sim")
    deck_b = importlib.import_module("pmpar_base.deck")
    sim_b = importlib.import_module("pmpar_base.sim")
    text = Path(path).read_text()
    a = sim_a.Simulation(deck_a.loads(text), comm, log=None)
    b = sim_b.Simulation(deck_b.loads(text), comm, log=None)
    end = min(a.n_steps, steps) if steps else a.n_steps
    end_b = min(b.n_steps, steps) if steps else b.n_steps
    seconds = {"head": 0.0, "base": 0.0}
    first = True
    while a.step_index < end or b.step_index < end_b:
        for sim, key, stop in ((a, "head", end), (b, "base", end_b)):
            comm.Barrier()
            t = time.perf_counter()
            for _ in range(block):
                if sim.step_index >= stop:
                    break
                sim.step()
            comm.Barrier()
            if not first:
                seconds[key] += time.perf_counter() - t
        first = False
    same = _by_id(a, comm) == _by_id(b, comm)
    return {
        "deck": Path(path).stem,
        "steps": a.step_index,
        "particles": a.n_total,
        "ranks": comm.size,
        "head_s": round(seconds["head"], 3),
        "base_s": round(seconds["base"], 3),
        "speedup": round(seconds["base"] / seconds["head"], 3) if seconds["head"] else None,
        "bitwise": same,
        "loads_head_s": round(a.timers["loads"], 3),
        "loads_base_s": round(b.timers["loads"], 3),
        "force_head_s": round(a.timers["force"], 3),
        "force_base_s": round(b.timers["force"], 3),
        "rebuilds": [a.n_rebuilds, b.n_rebuilds],
        "refreshes": [getattr(a, "n_refreshes", 0), getattr(b, "n_refreshes", 0)],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="checkout of the older version")
    ap.add_argument("--decks", nargs="*", default=None, help="default: jobs/*.toml but sweeps")
    ap.add_argument("--block", type=int, default=200, help="steps per timed block")
    ap.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    ap.add_argument("--json", default=None, help="append the records to this file")
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    tmp = _copy_as_base(a.base.resolve(), comm)
    sys.path.insert(0, str(tmp))
    decks = a.decks or sorted(d for d in glob.glob(str(ROOT / "jobs" / "*.toml"))
                              if "sweep" not in Path(d).name)  # fmt: skip
    for d in decks:  # (the copy is kept for the next pass: its compiled kernels with it)
        rec = run_pair(d, a.block, a.steps, comm)
        if comm.rank == 0:
            print(json.dumps(rec), flush=True)
            if a.json:
                with open(a.json, "a") as f:
                    f.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
