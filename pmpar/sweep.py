"""``pmpar sweep SWEEP.toml``: a base deck, the parameters to vary, one table of results.

A sweep file::

    base = "wall_retrofit.toml"          # relative to the sweep file
    outdir = "sweep"                     # default: the sweep file's name
    set = ["run.t_end=1e-3"]             # applied to every case (optional)

    [[axis]]                             # the cases are the product of the axes
    name = "order"
    keys = ["region.1.material", "region.2.material", "region.3.material"]
    permutations = ["polyurea_like", "epoxy_like", "gfrp_like"]   # every order

    [[axis]]
    name = "pq_outer"
    key = "material.3.p"
    values = [5, 7]

An axis is either ``key`` + ``values`` (one deck key, its alternatives),
``keys`` + ``values`` (each value a list, one entry per key), or ``keys`` +
``permutations`` (every ordering of the list over the keys: the layer order of
a retrofit). Cases run one after another, each on all ranks of the job, into
``OUTDIR/<case>/``; a finished case leaves ``summary.json``, so an
interrupted sweep started again skips what is done and reruns only the case
that was cut off. ``--emit slurm|pbs`` writes a job-array script instead
(one case per array task, ``--case K``), and ``--collect`` builds the tables
from whatever cases are finished.

Each case's summary: the largest displacement of every probe [m], mass, count
and fragments of every debris monitor at the end, broken bonds, wall time;
collected into ``OUTDIR/summary.csv``, ``summary.md`` and a ranking plot
``ranking.png`` (by the first probe's largest displacement, smallest first).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DeckError, PmparError


@dataclass(frozen=True)
class Case:
    index: int
    label: str
    sets: tuple


@dataclass(frozen=True)
class Sweep:
    path: Path
    base: Path
    outdir: Path
    cases: tuple


def _axis(t: dict, i: int) -> list[tuple[str, list[str]]]:
    """Alternatives of one axis: (label, --set assignments)."""
    w = f"axis[{i}]"
    name = t.get("name", f"axis{i}")
    unknown = set(t) - {"name", "key", "keys", "values", "permutations"}
    if unknown:
        raise DeckError(f"{w}.{sorted(unknown)[0]}", "unknown key")

    def fmt(v):
        return json.dumps(v) if not isinstance(v, str) else json.dumps(v)

    if "key" in t:
        vals = t.get("values")
        if not isinstance(vals, list) or not vals:
            raise DeckError(f"{w}.values", "must be a non-empty list")
        return [(f"{name}={v}", [f"{t['key']}={fmt(v)}"]) for v in vals]
    keys = t.get("keys")
    if not isinstance(keys, list) or not keys or not all(isinstance(k, str) for k in keys):
        raise DeckError(f"{w}.key", "give key (one deck key) or keys (a list of deck keys)")
    if "permutations" in t:
        items = t["permutations"]
        if not isinstance(items, list) or len(items) != len(keys):
            raise DeckError(f"{w}.permutations", f"must be a list of {len(keys)} values")
        combos = list(itertools.permutations(items))
    else:
        combos = t.get("values")
        if not isinstance(combos, list) or not all(
            isinstance(c, list) and len(c) == len(keys) for c in combos
        ):
            raise DeckError(f"{w}.values", f"must be a list of lists of {len(keys)} values")
    out = []
    for c in combos:
        label = f"{name}=" + "-".join(str(v) for v in c)
        out.append((label, [f"{k}={fmt(v)}" for k, v in zip(keys, c, strict=True)]))
    return out


def load(path) -> Sweep:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise DeckError(str(path), "sweep file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise DeckError(str(path), f"TOML syntax error: {e}") from None
    unknown = set(raw) - {"base", "outdir", "set", "axis"}
    if unknown:
        raise DeckError(sorted(unknown)[0], "unknown key in the sweep file")
    if not isinstance(raw.get("base"), str):
        raise DeckError("base", "missing: the deck the sweep starts from")
    base = (path.parent / raw["base"]).resolve()
    if not base.exists():
        raise DeckError("base", f"deck {base} not found")
    common = raw.get("set", [])
    if not isinstance(common, list) or not all(isinstance(s, str) for s in common):
        raise DeckError("set", "must be a list of 'section.key=value' strings")
    axes = raw.get("axis", [])
    if not isinstance(axes, list) or not axes:
        raise DeckError("axis", "missing: at least one [[axis]] to vary")
    alternatives = [_axis(t, i) for i, t in enumerate(axes)]
    cases = []
    for k, combo in enumerate(itertools.product(*alternatives)):
        label = ",".join(c[0] for c in combo)
        sets = tuple(common) + tuple(s for c in combo for s in c[1])
        cases.append(Case(k, label, sets))
    outdir = Path(raw.get("outdir", path.stem))
    if not outdir.is_absolute():
        outdir = path.parent / outdir
    return Sweep(path, base, outdir, tuple(cases))


def case_dir(sw: Sweep, case: Case) -> Path:
    return sw.outdir / f"case{case.index:03d}"


def summarize(sim, wall: float, last: dict, case: Case) -> dict:
    """The numbers a sweep compares (collective: every rank calls it)."""
    row = {"case": case.index, "label": case.label, "sets": " ".join(case.sets)}
    hist = sim.thermo_rows
    for p in sim.deck.probes:
        u = np.array([r[p.name] for r in hist if p.name in r])
        row[f"{p.name}_max_displacement"] = (
            float(np.sqrt((u**2).sum(axis=1)).max()) if len(u) else 0.0
        )
    for m in sim.deck.monitors:
        for q in ("mass", "count", "fragments"):
            row[f"{m.name}_{q}"] = float(last.get(f"{m.name}_{q}", 0.0))
    row["broken_bonds"] = int(last["broken_bonds"])
    # the energy ledger at the end, in % of the work done (docs/output.md)
    row["balance_percent"] = round(100.0 * float(last["balance_rel"]), 4)
    row["wall_seconds"] = round(wall, 3)
    return row


def run_case(sw: Sweep, case: Case, comm, log=print) -> dict:
    """Run one case (all ranks) unless its summary exists; returns the summary."""
    from . import deck as deckmod
    from .runner import run_deck

    cdir = case_dir(sw, case)
    done = cdir / "summary.json"
    if done.exists():
        if log:
            log(f"sweep: case {case.index} ({case.label}) done before, skipped")
        return json.loads(done.read_text())
    if log:
        log(f"sweep: case {case.index} ({case.label}) ...")
    d = deckmod.load(sw.base, list(case.sets))
    t0 = time.perf_counter()
    sim, _, last = run_deck(d, cdir, comm, overwrite=True, log=None)
    row = summarize(sim, time.perf_counter() - t0, last, case)
    comm.Barrier()
    if comm.Get_rank() == 0:
        tmp = done.with_suffix(".tmp")
        tmp.write_text(json.dumps(row, indent=1))
        os.replace(tmp, done)  # the case counts as finished only now
        if log:
            log(f"sweep: case {case.index} finished in {row['wall_seconds']:.1f} s")
    comm.Barrier()
    return row


def collect(sw: Sweep) -> list[dict]:
    """Write summary.csv, summary.md and ranking.png from the finished cases (rank 0)."""
    rows = []
    for c in sw.cases:
        f = case_dir(sw, c) / "summary.json"
        if f.exists():
            rows.append(json.loads(f.read_text()))
    if not rows:
        return rows
    cols = list(rows[0])
    sw.outdir.mkdir(parents=True, exist_ok=True)
    with (sw.outdir / "summary.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    metric = next((c for c in cols if c.endswith("_max_displacement")), "broken_bonds")
    ranked = sorted(rows, key=lambda r: r[metric])
    shown = [c for c in cols if c != "sets"]
    lines = [
        f"Sweep of `{sw.base.name}` ({len(rows)} of {len(sw.cases)} cases), "
        f"ranked by `{metric}` (smallest first).",
        "",
        "| rank | " + " | ".join(shown) + " |",
        "|" + "---|" * (len(shown) + 1),
    ]
    for k, r in enumerate(ranked, 1):
        cells = [f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in shown]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    (sw.outdir / "summary.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 0.45 * len(ranked) + 1.5), layout="constrained")
    ax.barh([r["label"] for r in ranked][::-1], [r[metric] for r in ranked][::-1], color="C0")
    unit = " [m]" if metric.endswith("_displacement") else ""
    ax.set_xlabel(metric.replace("_", " ") + unit)
    ax.set_title(f"sweep of {sw.base.name}: smaller is better", fontsize=10)
    fig.savefig(sw.outdir / "ranking.png", dpi=110)
    plt.close(fig)
    return rows


ARRAY = {
    "slurm": """#!/bin/bash
#SBATCH --job-name=pmpar-sweep
#SBATCH --array=0-{last}
#SBATCH --ntasks={ranks}
#SBATCH --time=04:00:00
# One case per array task; afterwards: pmpar sweep {sweep} --collect
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
srun --mpi=pmix pmpar sweep {sweep} --case "$SLURM_ARRAY_TASK_ID"
""",
    "pbs": """#!/bin/bash
#PBS -N pmpar-sweep
#PBS -J 0-{last}
#PBS -l select=1:ncpus={ranks}:mpiprocs={ranks}
#PBS -l walltime=04:00:00
# One case per array task; afterwards: pmpar sweep {sweep} --collect
cd "$PBS_O_WORKDIR"
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
mpirun -n {ranks} pmpar sweep {sweep} --case "$PBS_ARRAY_INDEX"
""",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise PmparError(f"pmpar sweep: {message}")


def main(argv=None) -> int:
    from mpi4py import MPI

    from .sim import excepthook_abort

    ap = _Parser(prog="pmpar sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep", help="sweep file (TOML)")
    ap.add_argument("--case", type=int, default=None, help="run only case K (job arrays)")
    ap.add_argument("--collect", action="store_true", help="only build the tables")
    ap.add_argument("--emit", choices=sorted(ARRAY), help="write a job-array script and stop")
    ap.add_argument("--ranks", type=int, default=64, help="ranks per case in --emit scripts")
    ap.add_argument("--list", action="store_true", help="list the cases and stop")
    a = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    excepthook_abort(comm)
    sw = load(a.sweep)
    root = comm.Get_rank() == 0
    log = print if root else None
    if a.list or a.emit:
        if root and a.list:
            for c in sw.cases:
                print(f"{c.index:4d}  {c.label}  [{' '.join(c.sets)}]")
        if root and a.emit:
            out = sw.outdir / f"sweep.{a.emit}.sh"
            sw.outdir.mkdir(parents=True, exist_ok=True)
            out.write_text(
                ARRAY[a.emit].format(last=len(sw.cases) - 1, ranks=a.ranks, sweep=sw.path)
            )
            print(f"sweep: job-array script {out} ({len(sw.cases)} cases)")
        return 0
    if not a.collect:
        todo = sw.cases if a.case is None else [c for c in sw.cases if c.index == a.case]
        if a.case is not None and not todo:
            raise PmparError(f"--case: no case {a.case} (0..{len(sw.cases) - 1})")
        for c in todo:
            run_case(sw, c, comm, log)
    if root:
        rows = collect(sw)
        print(f"sweep: {len(rows)} of {len(sw.cases)} cases done; table {sw.outdir / 'summary.md'}")
    return 0
