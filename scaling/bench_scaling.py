"""Strong and weak scaling of the step loop: ``bench_throughput.py`` on 1, 2, ... ranks.

usage: python scaling/bench_scaling.py [--kinds fcc,triangular] [--ranks 1,2]
       [--n-strong 1e6] [--n-weak-per-rank 5e5] [--steps 100] [--repeat 3]
       [--out scaling/results/scaling.json] [--quick] [--dry-run]

A plain Python driver (it does not import MPI). For every lattice kind it runs

* **strong** scaling: the same block of ``--n-strong`` particles on every rank
  count P of ``--ranks``;
* **weak** scaling: ``--n-weak-per-rank`` particles per rank, a block of
  ``P * n`` particles on P ranks;

each point as ``mpirun -n P python scaling/bench_throughput.py ...`` (same
``--steps`` and ``--repeat`` everywhere). A weak point whose block is the same as
a strong point's (same kind, ranks and particle target; with the defaults, 10^6
particles on 2 ranks) is measured once and recorded for both studies
(``"shared": true`` on the weak record).

Every point is appended, as soon as it is measured, to ``--out`` as one JSON line:
the record of ``bench_throughput.py`` plus ``study`` (``"strong"`` or ``"weak"``),
``target_n``, ``repeat``, ``run_id`` (start time of this driver run), ``shared``,
``driver_wall_s`` (wall time of the whole ``mpirun``, start-up and
compilation included), ``dirty`` and ``tree_sha1`` (uncommitted changes of the
measured code, see :func:`tree_state`) and ``other_busy_cores`` (cores that other
processes used while the point ran, see :func:`run_point`; a warning is printed
above 0.1, and another one when the code changes during the study). At the end it
prints the efficiency tables and the per-section breakdown of this run.
``plot_scaling.py`` makes the figures and the Markdown tables from the same file.

Efficiencies use the rate r = particle-steps/s of the best loop, relative to the
smallest rank count P0 of ``--ranks`` (normally 1):

* strong: ``E(P) = r(P) P0 / (P r(P0))``
* weak: ``E(P) = (r(P) / P) / (r(P0) / P0)``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import mpi_env

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BENCH = HERE / "bench_throughput.py"
#: sections of ``Simulation.timers`` shown in the breakdown ("output" is always
#: zero in the benchmark block; it is counted in the sum, not shown)
SECTIONS = ("force", "integrate", "halo", "rebuild")
#: every timed section (pmpar.sim.PHASES; not imported: this driver starts no MPI)
ALL_SECTIONS = ("force", "contact", "integrate", "loads", "halo", "rebuild", "dt", "output")
KINDS = ("fcc", "triangular")
QUICK = {"n_strong": 5e4, "n_weak_per_rank": 2.5e4, "steps": 20}
DEFAULTS = {"n_strong": 1e6, "n_weak_per_rank": 5e5, "steps": 100}


# ---------------------------------------------------------------------------
# the measurement
def plan(kinds, ranks, n_strong, n_weak_per_rank):
    """The points of a study, in the order they are run.

    Parameters
    ----------
    kinds : sequence of str
        Lattice kinds (``"fcc"``, ``"triangular"``).
    ranks : sequence of int
        Rank counts.
    n_strong : float
        Particle target of every strong-scaling point.
    n_weak_per_rank : float
        Particle target per rank of the weak-scaling points.

    Returns
    -------
    list of dict
        One dict per point with keys ``study``, ``kind``, ``ranks``, ``target_n``
        and ``shared_with`` (index of an earlier point that runs the same block,
        or ``None``).
    """
    points = []
    for kind in kinds:
        for study in ("strong", "weak"):
            for p in ranks:
                n = n_strong if study == "strong" else n_weak_per_rank * p
                same = [
                    i
                    for i, q in enumerate(points)
                    if q["shared_with"] is None
                    and (q["kind"], q["ranks"], q["target_n"]) == (kind, p, n)
                ]
                points.append(
                    {
                        "study": study,
                        "kind": kind,
                        "ranks": p,
                        "target_n": n,
                        "shared_with": same[0] if same else None,
                    }
                )
    return points


def command(point, steps, repeat, json_path, python, mpirun):
    """The ``mpirun`` command line of one point.

    Parameters
    ----------
    point : dict
        A point of :func:`plan`.
    steps, repeat : int
        Passed on to ``bench_throughput.py``.
    json_path : str
        File that ``bench_throughput.py`` appends its record to.
    python : str
        Interpreter the ranks run.
    mpirun : str
        The ``mpirun`` command (split like a shell would).

    Returns
    -------
    list of str
        The argument vector.
    """
    return [
        *shlex.split(mpirun),
        "-n",
        str(point["ranks"]),
        python,
        str(BENCH),
        "--kind",
        point["kind"],
        "--n",
        f"{point['target_n']:g}",
        "--steps",
        str(steps),
        "--repeat",
        str(repeat),
        "--json",
        json_path,
    ]


#: what a throughput number depends on: the package and the benchmark itself
TRACKED = ("pmpar", "scaling/bench_throughput.py", "scaling/_common.py")


def tree_state():
    """Uncommitted changes of the code that a point measures.

    The ``commit`` field of a record is ``HEAD`` only; this tells whether the
    working tree differed from it, and whether it changed between points.

    Returns
    -------
    dict
        ``dirty``: paths under :data:`TRACKED` that differ from ``HEAD`` or are
        untracked (empty list: clean, ``None``: not a git checkout);
        ``tree_sha1``: first 12 hex digits of a SHA-1 over ``git diff HEAD`` and
        the untracked files of those paths (equal values: same code).
    """
    try:
        st = subprocess.run(
            ["git", "status", "--porcelain", "--", *TRACKED],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
        diff = subprocess.run(
            ["git", "diff", "HEAD", "--", *TRACKED],
            cwd=ROOT, capture_output=True, check=True,
        ).stdout  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return {"dirty": None, "tree_sha1": None}
    dirty = [line[3:] for line in st.splitlines() if line.strip()]
    h = hashlib.sha1(diff)
    for line in st.splitlines():
        if line.startswith("??"):
            path = ROOT / line[3:]
            for f in sorted(path.rglob("*")) if path.is_dir() else [path]:
                if f.is_file() and "__pycache__" not in f.parts:
                    h.update(str(f.relative_to(ROOT)).encode() + f.read_bytes())
    return {"dirty": dirty, "tree_sha1": h.hexdigest()[:12]}


def cpu_seconds():
    """Non-idle CPU time of the whole machine so far, from ``/proc/stat``.

    Returns
    -------
    float or None
        Seconds summed over all cores (user, nice, system, irq, softirq, steal),
        ``None`` where ``/proc/stat`` cannot be read.
    """
    try:
        f = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
        return (sum(f) - f[3] - f[4]) / os.sysconf("SC_CLK_TCK")  # minus idle, iowait
    except (OSError, ValueError, IndexError):
        return None


def children_cpu_seconds():
    """User + system CPU time of the finished children of this process (``mpirun`` and ranks).

    Returns
    -------
    float
        Seconds.
    """
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_point(cmd, env, timeout):
    """Run one point and return the record ``bench_throughput.py`` wrote.

    Parameters
    ----------
    cmd : list of str
        From :func:`command`; its ``--json`` file must be empty or missing.
    env : dict
        Environment of the child.
    timeout : float or None
        Seconds before the point is given up.

    Returns
    -------
    rec : dict
        The JSON record, with ``driver_wall_s`` (wall time of ``mpirun``) and
        ``other_busy_cores`` (average number of cores that other processes used
        meanwhile: non-idle CPU time of the machine minus that of ``mpirun`` and
        its ranks, over the wall time; ``None`` without ``/proc/stat``) added.

    Raises
    ------
    RuntimeError
        If ``mpirun`` fails, writes no record or times out (then its process
        group is stopped).
    """
    json_path = Path(cmd[cmd.index("--json") + 1])
    m0, c0 = cpu_seconds(), children_cpu_seconds()
    t0 = time.perf_counter()
    # own process group, so that a timeout can stop mpirun and its ranks together
    proc = subprocess.Popen(
        cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(proc.pid, sig)
                proc.communicate(timeout=10)
                break
            except ProcessLookupError:
                break
            except subprocess.TimeoutExpired:
                continue
        raise RuntimeError(f"{shlex.join(cmd)}: no result after {timeout:g} s, stopped") from None
    wall = time.perf_counter() - t0
    m1, c1 = cpu_seconds(), children_cpu_seconds()
    # cores kept busy by everything else while the point ran (this driver included, ~0)
    other = None if m0 is None or m1 is None else max(0.0, (m1 - m0) - (c1 - c0)) / wall
    lines = json_path.read_text().splitlines() if json_path.exists() else []
    if proc.returncode != 0 or not lines:
        tail = "\n".join((stdout + stderr).splitlines()[-30:])
        raise RuntimeError(f"{shlex.join(cmd)} failed (exit {proc.returncode}):\n{tail}")
    return json.loads(lines[-1]) | {"driver_wall_s": wall, "other_busy_cores": other}


# ---------------------------------------------------------------------------
# tables (shared with plot_scaling.py)
def load(path, run_id=None):
    """Read the scaling records of a file, the latest one of every point.

    Parameters
    ----------
    path : str or Path
        JSON-lines file written by this driver.
    run_id : str, optional
        Keep only the records of this driver run.

    Returns
    -------
    list of dict
        One record per (study, kind, ranks), the last one in the file (later
        runs replace earlier ones), sorted by study, kind and ranks.
    """
    latest = {}
    for line in Path(path).read_text().splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        if "study" not in rec or (run_id is not None and rec.get("run_id") != run_id):
            continue
        latest[(rec["study"], rec["kind"], rec["ranks"])] = rec
    order = {"strong": 0, "weak": 1}
    return sorted(latest.values(), key=lambda r: (order[r["study"]], r["kind"], r["ranks"]))


def efficiency(records):
    """Scaling efficiency of every record, relative to the fewest ranks of its series.

    Parameters
    ----------
    records : list of dict
        Scaling records (see :func:`load`).

    Returns
    -------
    dict
        ``id(rec) -> E`` (1 at the base point). Strong: ``r(P) P0 / (P r(P0))``; weak:
        ``(r(P) / P) / (r(P0) / P0)``; ``r`` is particle-steps/s and ``P0`` the
        smallest rank count of the (study, kind) series. Both reduce to the same
        expression because ``r`` is already per particle.
    """
    base = {}
    for r in records:
        key = (r["study"], r["kind"])
        if key not in base or r["ranks"] < base[key]["ranks"]:
            base[key] = r
    out = {}
    for r in records:
        b = base[(r["study"], r["kind"])]
        rate, rate0 = r["particle_steps_per_s"], b["particle_steps_per_s"]
        out[id(r)] = (rate / r["ranks"]) / (rate0 / b["ranks"])
    return out


def breakdown(rec):
    """Seconds per step of every section of one record.

    Parameters
    ----------
    rec : dict
        A ``bench_throughput.py`` record.

    Returns
    -------
    dict
        ``section -> seconds per step`` for :data:`SECTIONS` and ``"other"``
        (loop wall time minus the sum of all timed sections, output included),
        plus ``"total"`` (wall time per step). Every section is the maximum
        over ranks, so on several ranks the sum can exceed the wall time and
        ``"other"`` can be negative.
    """
    steps = rec["steps"]
    sec = rec.get("sections_s_avg", rec["sections_s_max"])  # average over ranks: sums to the loop
    out = {s: sec.get(s, 0.0) / steps for s in SECTIONS}
    timed = sum(sec.get(s, 0.0) for s in ALL_SECTIONS)
    out["other"] = (rec["wall_s"] - timed) / steps
    out["total"] = rec["wall_s"] / steps
    return out


def table_rows(records):
    """Rows of the efficiency and breakdown tables.

    Parameters
    ----------
    records : list of dict
        Scaling records (see :func:`load`).

    Returns
    -------
    eff : list of list of str
        study, lattice, ranks, particles, particle-steps/s, particle-steps/s per
        rank, efficiency, cores used by other processes during the point.
    brk : list of list of str
        study, lattice, ranks, ms/step, then ``"ms (pct %)"`` for every section
        of :data:`SECTIONS` and other, then rebuilds in the whole run.
    """
    eff_of = efficiency(records)
    eff, brk = [], []
    for r in records:
        e = eff_of[id(r)]
        rate = r["particle_steps_per_s"]
        study = r["study"] + (" (=strong)" if r.get("shared") else "")
        eff.append(
            [
                study,
                r["kind"],
                str(r["ranks"]),
                f"{r['particles']:,}".replace(",", " "),
                f"{rate:.3g}",
                f"{rate / r['ranks']:.3g}",
                f"{100 * e:.0f} %",
                "" if r.get("other_busy_cores") is None else f"{r['other_busy_cores']:.2f}",
            ]
        )
        b = breakdown(r)
        cells = [
            f"{1e3 * b[s]:.2f} ({100 * b[s] / b['total']:.0f} %)" for s in (*SECTIONS, "other")
        ]
        brk.append(
            [
                study,
                r["kind"],
                str(r["ranks"]),
                f"{1e3 * b['total']:.2f}",
                *cells,
                str(r.get("rebuilds", "")),
            ]
        )
    return eff, brk


EFF_HEAD = [
    "study",
    "lattice",
    "ranks",
    "particles",
    "particle-steps/s",
    "per rank",
    "efficiency",
    "others' cores",
]
BRK_HEAD = ["study", "lattice", "ranks", "ms/step", *SECTIONS, "other", "rebuilds"]


def text_table(head, rows):
    """A plain-text table with aligned columns.

    Parameters
    ----------
    head : list of str
        Column titles.
    rows : list of list of str
        Cells.

    Returns
    -------
    str
        The table.
    """
    w = [max(len(c) for c in col) for col in zip(head, *rows, strict=True)]
    lines = ["  ".join(c.rjust(n) for c, n in zip(row, w, strict=True)) for row in [head, *rows]]
    lines.insert(1, "  ".join("-" * n for n in w))
    return "\n".join(lines)


def print_tables(records, file=sys.stdout):
    """Print the efficiency table and the per-section breakdown.

    Parameters
    ----------
    records : list of dict
        Scaling records (see :func:`load`).
    file : file-like
        Where to print.
    """
    eff, brk = table_rows(records)
    print(
        "\nscaling efficiency (rate = particle-steps/s of the best loop; others' cores: "
        "cores other processes used meanwhile)",
        file=file,
    )
    print(text_table(EFF_HEAD, eff), file=file)
    print(
        "\nper-section time, ms per step (% of the loop), max over ranks; "
        "other = wall - sum of sections; rebuilds in the whole run (warm-up and all loops)",
        file=file,
    )
    print(text_table(BRK_HEAD, brk), file=file)


# ---------------------------------------------------------------------------
def parse_args(argv=None):
    """Command-line options, with the ``--quick`` preset resolved.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    argparse.Namespace
        The options.
    """
    ap = argparse.ArgumentParser(
        description="Strong and weak scaling of bench_throughput.py on 1, 2, ... ranks.",
    )
    ap.add_argument(
        "--kinds",
        default=",".join(KINDS),
        help="comma-separated lattice kinds (default: %(default)s)",
    )
    ap.add_argument(
        "--ranks", default="1,2", help="comma-separated rank counts (default: %(default)s)"
    )
    ap.add_argument(
        "--n-strong",
        type=float,
        default=None,
        help=f"particles of every strong point (default {DEFAULTS['n_strong']:g}, "
        f"--quick {QUICK['n_strong']:g})",
    )
    ap.add_argument(
        "--n-weak-per-rank",
        type=float,
        default=None,
        help=f"particles per rank of the weak points (default {DEFAULTS['n_weak_per_rank']:g}, "
        f"--quick {QUICK['n_weak_per_rank']:g})",
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"steps per timed loop (default {DEFAULTS['steps']}, --quick {QUICK['steps']})",
    )
    ap.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="timed loops per point, the best is kept (default: %(default)s)",
    )
    ap.add_argument(
        "--out",
        default=str(HERE / "results" / "scaling.json"),
        help="JSON-lines file the records are appended to (default: %(default)s)",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="smoke-run preset (small blocks, few steps); explicit options win",
    )
    ap.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    ap.add_argument(
        "--python", default=sys.executable, help="interpreter of the ranks (default: %(default)s)"
    )
    ap.add_argument(
        "--mpirun",
        default="mpirun",
        help="mpirun command, e.g. 'mpirun --bind-to none' (default: %(default)s)",
    )
    ap.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="give up a point after this many seconds (default: no limit)",
    )
    a = ap.parse_args(argv)
    preset = QUICK if a.quick else DEFAULTS
    for k, v in preset.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    a.kinds = [k.strip() for k in a.kinds.split(",") if k.strip()]
    bad = [k for k in a.kinds if k not in KINDS]
    if bad:
        ap.error(f"--kinds: unknown kind(s) {bad}; choose from {KINDS}")
    try:
        a.ranks = sorted({int(p) for p in a.ranks.split(",") if p.strip()})
    except ValueError:
        ap.error(f"--ranks: {a.ranks!r} is not a comma-separated list of integers")
    if not a.ranks or a.ranks[0] < 1:
        ap.error("--ranks: need positive rank counts")
    if a.steps < 1 or a.repeat < 1:
        ap.error("--steps and --repeat must be positive")
    return a


def main(argv=None) -> None:
    """Run (or print) every point, append the records to ``--out``, print the tables.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).
    """
    a = parse_args(argv)
    points = plan(a.kinds, a.ranks, a.n_strong, a.n_weak_per_rank)
    run_id = time.strftime("%Y-%m-%dT%H:%M:%S")
    env = mpi_env()
    if a.dry_run:
        set_env = {k: v for k, v in env.items() if os.environ.get(k) != v}
        print("# environment: " + (" ".join(f"{k}={v}" for k, v in set_env.items()) or "as is"))
        for pt in points:
            if pt["shared_with"] is not None:
                p = pt["ranks"]
                print(f"# {pt['study']} {pt['kind']} P={p}: the run of strong P={p}")
                continue
            cmd = command(pt, a.steps, a.repeat, "POINT.json", a.python, a.mpirun)
            print(f"# {pt['study']} {pt['kind']} P={pt['ranks']}")
            print(shlex.join(cmd))
        print(f"# records -> {a.out}")
        return
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = []
    with tempfile.TemporaryDirectory(prefix="pmpar-scaling-") as tmp:
        for i, pt in enumerate(points):
            label = f"[{i + 1}/{len(points)}] {pt['study']:6s} {pt['kind']:10s} P={pt['ranks']}"
            extra = {
                "study": pt["study"],
                "target_n": pt["target_n"],
                "repeat": a.repeat,
                "run_id": run_id,
                "shared": pt["shared_with"] is not None,
            }
            if pt["shared_with"] is not None:
                rec = done[pt["shared_with"]] | extra
            else:
                json_path = str(Path(tmp) / f"point{i}.json")
                cmd = command(pt, a.steps, a.repeat, json_path, a.python, a.mpirun)
                print(f"{label} N={pt['target_n']:g}: {shlex.join(cmd)}", flush=True)
                before = tree_state()
                try:
                    rec = run_point(cmd, env, a.timeout) | extra | before
                except RuntimeError as e:
                    sys.exit(f"{label}: {e}\n{len(done)} earlier records are in {out}")
                if (rec["other_busy_cores"] or 0.0) > 0.1:
                    print(
                        f"{label} warning: other processes used {rec['other_busy_cores']:.2f} "
                        "cores meanwhile",
                        flush=True,
                    )
                if tree_state() != before:
                    print(f"{label} warning: the code changed while this point ran", flush=True)
                if done and rec["tree_sha1"] != done[0]["tree_sha1"]:
                    print(f"{label} warning: not the code of the first point", flush=True)
            done.append(rec)
            with out.open("a") as fh:
                fh.write(json.dumps(rec) + "\n")
            how = "same run as strong" if rec["shared"] else f"mpirun {rec['driver_wall_s']:.1f} s"
            print(
                f"{label} {rec['particles']} particles: "
                f"{rec['particle_steps_per_s']:.3g} particle-steps/s ({how})",
                flush=True,
            )
    print(f"\nrun {run_id}: {len(done)} records appended to {out}")
    print_tables(load(out, run_id=run_id))


if __name__ == "__main__":
    main()
