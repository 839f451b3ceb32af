"""pmpar against LAMMPS (BPM package) on the same bonded FCC block, side by side.

usage: .venv/bin/python scaling/bench_lammps.py [--n 1e6] [--steps 100] [--repeat 3]
       [--rounds 1] [--ranks 1,2] [--json scaling/results/lammps.json]
       [--lammps-venv DIR] [--workdir DIR] [--lammps-newton-pair on|off]

A plain Python driver (it imports neither MPI nor pmpar). For every rank count P
of ``--ranks`` it runs

* **pmpar**: ``mpirun -n P python scaling/bench_throughput.py --kind fcc --n N
  --steps S --repeat R`` (Open MPI, pmpar's ``.venv``);
* **LAMMPS**: ``mpiexec -n P lmp -in in.bench`` with the MPICH ``mpiexec`` and the
  ``lmp`` executable of the separate venv made by ``tools/lammps_env.sh``
  (``pip install lammps mpich``; never in pmpar's ``.venv``, whose mpi4py and h5py
  are built against Open MPI);

and prints a table of particle-steps per second and the ratio pmpar / LAMMPS
(> 1: pmpar is faster), and records one JSON line per rank count (both codes,
``_common.record``).

The same block
--------------
The LAMMPS atoms are pmpar's particles: a helper (this script with
``--write-data``, under ``mpirun -n 1`` in pmpar's venv) builds the benchmark
deck of ``bench_throughput.py`` (``_common.block_deck("fcc", N, ...)``) with
``pmpar.sim.Simulation`` and writes its positions, initial velocities and mass
to a LAMMPS data file (atom ID = pmpar gid + 1, in gid order). So both codes
have the same N, the same orientation (x along a nearest-neighbour row,
close-packed layers in x-y, ABC stacking along z), the same velocities and the
same ``dt`` (pmpar's ``dt = "auto"``, 0.5 of the stability limit). LAMMPS
makes the bonds itself, ``create_bonds many`` between atoms 0.9..1.05 r0 apart
(nearest neighbours only: the second shell is at 1.41 r0); the script checks
that this gives pmpar's bond count.

Model: pmpar's linear law ``F = -S0 (r - r0)``, ``S0 = E r0 = 1e6 N/m``, breaks
at ``r > r_t = 1.1 r0``. LAMMPS: ``bond_style bpm/spring smooth no`` with
``bond_coeff 1 1e6 0.1 0.0``: ``normalize no`` (the default) makes ``k`` a force
per unit stretch [N/m], so ``k = S0``; ``ecrit = 0.1`` is the same breaking
strain (no bond comes near it); ``gamma = 0`` (no damping, but the damping term
is still evaluated). A huge ``ecrit`` would be wrong here: LAMMPS sizes the
bond communication cutoff as ``(1 + ecrit) r0_max``. ``smooth no``: pmpar's law
has no smoothing factor. ``pair_style zero`` with the cutoff ``r_t`` and
``neighbor`` skin = pmpar's skin (0.3 r0) make LAMMPS's ghost cutoff (1.4 r0) and
its rebuild trigger (a move > skin/2) those of pmpar. ``newton on off`` (pair on,
bond off: BPM bonds that can break require newton bond off), ``processors * 1 1``
(slabs along x, as pmpar cuts this block), ``boundary s s s`` (a free block),
``units si``, ``fix nve``, ``thermo_style custom step`` and no output.

What each code does per step
----------------------------
pmpar (``Simulation.step``, one thread per rank, float64, no fastmath):

1. rebuild check: the largest move since the last build, one
   ``Allreduce(LOR)``; a rebuild (migration, ghost lists) only after a move
   > skin/2: never in this block;
2. halo exchange of ghost *positions* with the two slab neighbours (none on
   1 rank), overlapped with the bonds that need no ghost;
3. bond forces, each bond computed once (both ends updated) except the bonds
   that cross a slab face, which both ranks compute for their own end; a
   breaking check ``r > r_t`` or ``r < r_c`` per bond;
4. leapfrog: one kick and one drift (one pass over v and x).

LAMMPS (``Verlet::run``, one OpenMP thread, float64):

1. ``fix nve`` initial integrate: half kick and drift;
2. ``Neighbor::decide``: the largest move since the last build and one
   ``Allreduce``; a rebuild (exchange, borders, pair neighbour list, bond list,
   atom sort) only after a move > skin/2: never in this block;
3. forward communication of ghost positions *and velocities*
   (``comm_modify vel yes``, which bpm/spring requires; none on 1 rank);
4. force clear, ``pair zero`` (a no-op; its neighbour list is built once, in
   setup), ``bond bpm/spring`` over the bond list: with newton bond off each bond
   is listed once if both atoms are owned and on both ranks if it crosses the
   sub-domain face, i.e. the same split as pmpar. Per bond: reference length
   from the bond history, breaking check ``|r - r0| / r0 > ecrit``, spring force,
   the velocity difference and damping term (gamma = 0), tag comparison;
5. reverse communication of ghost forces, because newton pair is on (the
   forces sent are zero: pair zero adds none and newton bond off puts no bond
   force on ghosts; ``--lammps-newton-pair off`` drops this exchange);
6. ``fix nve`` final integrate: the second half kick (a second pass over v).

So the physics per step is the same; LAMMPS moves more data per step on 2 ranks
(6 instead of 3 doubles per ghost, plus the reverse exchange) and makes two
passes over v. Neither code rebuilds during the timed steps. Leapfrog started
with a half kick is velocity Verlet: on a 2049-particle block the positions of
the two codes after 100 steps agree to 2e-17 m (1e-8 of the displacement).
Builds: pmpar's kernels are compiled by numba for this CPU; the ``lammps``
wheel is a generic manylinux x86-64 build (GCC 14), so a LAMMPS compiled with
``-march=native`` may be somewhat faster. LAMMPS sorts atoms spatially in
set-up (``atom_modify sort``, default); pmpar keeps its id order (planes along
x). Timed: the
step loop only. pmpar: best of ``--repeat`` loops of ``--steps`` steps after 3
warm-up steps (``bench_throughput.py``); LAMMPS: ``run 3`` (set-up, first
neighbour list), then ``--repeat`` times ``run S pre no post yes``, the best
"Loop time" kept (set-up, ``read_data`` and ``create_bonds`` excluded).
LAMMPS's per-section times (Pair, Bond, Neigh, Comm, Modify, ...) of that run
are recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import block_deck, mpi_env, record

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BENCH = HERE / "bench_throughput.py"
DEFAULT_VENV = Path(
    os.environ.get(
        "PMPAR_LAMMPS_VENV",
        Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "pmpar" / "lammps-venv",
    )
)
#: window of create_bonds [r0]: the first shell is at 1, the second at sqrt(2)
BOND_WINDOW = (0.9, 1.05)
WARMUP = 3

LAMMPS_INPUT = """\
# pmpar benchmark block ({particles} particles), written by scaling/bench_lammps.py
units           si
atom_style      bond
atom_modify     map array
boundary        s s s
newton          {newton_pair} off
processors      * 1 1
# ghost cutoff = pmpar's halo width r_t + skin (a hair more: LAMMPS's bond
# estimate of the same number rounds above it and warns)
comm_modify     vel yes cutoff {ghost_cut:.17g}
read_data       {data} extra/bond/per/atom 12 extra/special/per/atom 12

pair_style      zero {pair_cut:.17g}
pair_coeff      * *
neighbor        {skin:.17g} bin
neigh_modify    delay 0 every 1 check yes
# create_bonds wants 1-2 weights 0 (and comes before bond_style, as in
# examples/bpm); BPM bonds that can break then want coul 1 1 1
special_bonds   lj/coul 0 1 1
create_bonds    many all all 1 {rmin:.17g} {rmax:.17g}
special_bonds   lj 0 1 1 coul 1 1 1
bond_style      bpm/spring smooth no
bond_coeff      1 {k:.17g} {ecrit:.17g} 0.0

fix             1 all nve
timestep        {dt:.17g}
thermo_style    custom step
thermo          0

run             {warmup}
{timed}
# check afterwards (untimed): all bonds still intact (c_nbs = 2 x bonds)
compute         nb all nbond/atom
compute         nbs all reduce sum c_nb
thermo_style    custom step c_nbs
run             0 post no
"""


def write_data(path: str, n: float, steps: int) -> dict:
    """Write pmpar's benchmark block as a LAMMPS data file (atom style bond).

    Runs in pmpar's venv on one rank.

    Parameters
    ----------
    path : str
        Data file to write.
    n : float
        Target particle count (``_common.block_deck``).
    steps : int
        ``run.steps`` of the deck (only sets the deck; nothing is run).

    Returns
    -------
    dict
        ``particles``, ``bonds`` (intact bonds, each counted once), ``dt`` [s],
        ``mass`` [kg], ``r0`` [m], ``S0`` [N/m], ``r_t`` [m], ``skin`` [m],
        ``halo_width`` [m], ``seconds`` (build and write).
    """
    import numpy as np
    from mpi4py import MPI

    from pmpar import deck as deckmod
    from pmpar.kernels import INTACT
    from pmpar.sim import Simulation

    t0 = time.perf_counter()
    sim = Simulation(deckmod.loads(block_deck("fcc", n, steps)), MPI.COMM_SELF, log=None)
    st = sim.store
    no = st.n_owned
    order = np.argsort(st.gid[:no], kind="stable")
    gid, x, v = st.gid[:no][order], st.x[:no][order], st.v[:no][order]
    mass = float(sim.mass_of_mat[0])
    law = sim.laws[0]
    r0 = sim.lattice.r0
    lo, hi = x.min(axis=0) - 0.5 * r0, x.max(axis=0) + 0.5 * r0
    with open(path, "w") as fh:
        fh.write("pmpar benchmark block (scaling/bench_lammps.py)\n\n")
        fh.write(f"{no} atoms\n1 atom types\n0 bonds\n1 bond types\n\n")
        for c, ax in enumerate("xyz"):
            fh.write(f"{lo[c]:.17g} {hi[c]:.17g} {ax}lo {ax}hi\n")
        fh.write(f"\nMasses\n\n1 {mass:.17g}\n\nAtoms # bond\n\n")
        ids = (gid + 1).astype(np.int64)
        cols = np.column_stack([ids, np.zeros(no, np.int64), np.ones(no, np.int64)])
        np.savetxt(fh, np.column_stack([cols, x]), fmt="%d %d %d %.17g %.17g %.17g")
        fh.write("\nVelocities\n\n")
        np.savetxt(fh, np.column_stack([ids, v]), fmt="%d %.17g %.17g %.17g")
    return {
        "particles": int(sim.n_total),
        "bonds": int(np.count_nonzero(st.state[:no] == INTACT)) // 2,
        "dt": float(sim.dt),
        "mass": mass,
        "r0": float(r0),
        "S0": float(law.S0),
        "r_t": float(law.r_t),
        "skin": float(sim.skin),
        "halo_width": float(sim.halo_width),
        "seconds": time.perf_counter() - t0,
    }


def lammps_input(info: dict, data: str, steps: int, repeat: int, newton_pair: str) -> str:
    """Text of the LAMMPS input for the block described by ``info``.

    Parameters
    ----------
    info : dict
        From :func:`write_data`.
    data : str
        Path of the data file.
    steps, repeat : int
        ``repeat`` timed runs of ``steps`` steps each.
    newton_pair : {"on", "off"}
        First argument of ``newton`` (newton bond is always off).

    Returns
    -------
    str
    """
    r0 = info["r0"]
    timed = "\n".join([f"run             {steps} pre no post yes"] * repeat)
    return LAMMPS_INPUT.format(
        particles=info["particles"],
        data=data,
        newton_pair=newton_pair,
        pair_cut=info["r_t"],
        ghost_cut=info["halo_width"] * (1 + 1e-9),
        k=info["S0"],
        ecrit=round(info["r_t"] / r0 - 1.0, 12),
        skin=info["skin"],
        rmin=BOND_WINDOW[0] * r0,
        rmax=BOND_WINDOW[1] * r0,
        dt=info["dt"],
        warmup=WARMUP,
        timed=timed,
    )


_LOOP = re.compile(
    r"Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms(.*?)(?=\nLoop time|\Z)",
    re.S,
)
_ROW = re.compile(r"^(Pair|Bond|Neigh|Comm|Output|Modify|Other)\s*\|(.*)$", re.M)


def _section(cols: str) -> dict:
    """min / avg / max [s] and % of the loop of one row of LAMMPS's timing table."""
    c = [x.strip() for x in cols.split("|")]
    num = [float(x) if x else None for x in c]
    return {"min": num[0], "avg": num[1], "max": num[2], "pct": num[4]}


def parse_lammps(out: str, steps: int) -> dict:
    """The best timed run of a LAMMPS screen output.

    Parameters
    ----------
    out : str
        Screen output of the input of :func:`lammps_input`.
    steps : int
        Steps of a timed run (the warm-up and the final ``run 0`` are skipped).

    Returns
    -------
    dict
        ``loop_s`` (best), ``loops_s`` (all timed runs), ``atoms``, ``procs``,
        ``performance`` (LAMMPS's line, if any), ``cpu_use_pct`` (LAMMPS's "% CPU
        use": below 100 when other jobs share the cores), ``sections_s``
        (section: min, avg, max [s] and pct of the best run), ``neighbor_builds``
        (during that run), ``bonds_created``,
        ``bonds_final``
        (``c_nbs / 2`` after the runs), ``version``, ``ghost_cutoff``.
    """
    runs = []
    for m in _LOOP.finditer(out):
        if int(m.group(3)) != steps:
            continue
        body = m.group(5)
        perf = re.search(r"^Performance:.*$", body, re.M)  # not printed for units si
        cpu = re.search(r"^([\d.]+)% CPU use", body, re.M)
        builds = re.search(r"^Neighbor list builds = (\d+)", body, re.M)
        sections = {r.group(1): _section(r.group(2)) for r in _ROW.finditer(body)}
        runs.append(
            {
                "loop_s": float(m.group(1)),
                "procs": int(m.group(2)),
                "atoms": int(m.group(4)),
                "performance": perf.group(0) if perf else None,
                "cpu_use_pct": float(cpu.group(1)) if cpu else None,
                "neighbor_builds": int(builds.group(1)) if builds else None,
                "sections_s": sections,
            }
        )
    if not runs:
        raise RuntimeError("no timed 'Loop time' in the LAMMPS output")
    best = min(runs, key=lambda r: r["loop_s"])
    added = re.search(r"Added (\d+) bonds", out)
    version = re.search(r"^LAMMPS \((.*)\)", out, re.M)
    ghost = re.search(r"ghost atom cutoff = (\S+)", out)
    nbs = re.findall(r"^\s+\d+\s+(\S+)\s*$", out.split("c_nbs")[-1], re.M)
    return best | {
        "loops_s": [r["loop_s"] for r in runs],
        "bonds_created": int(added.group(1)) if added else None,
        "bonds_final": int(float(nbs[-1])) // 2 if nbs else None,
        "version": version.group(1) if version else None,
        "ghost_cutoff": float(ghost.group(1)) if ghost else None,
    }


def lammps_tools(venv: Path) -> tuple[Path, Path, dict]:
    """``mpiexec``, ``lmp`` and the environment of the LAMMPS venv.

    Parameters
    ----------
    venv : pathlib.Path
        The venv of ``tools/lammps_env.sh``.

    Returns
    -------
    mpiexec, lmp : pathlib.Path
    env : dict
        ``os.environ`` with the venv's ``lib`` (MPICH's ``libmpi.so.12``) first in
        ``LD_LIBRARY_PATH`` and ``OMP_NUM_THREADS=1``.
    """
    mpiexec = venv / "bin" / "mpiexec"
    lmps = sorted(venv.glob("lib/python3*/site-packages/lammps/lmp"))
    if not mpiexec.exists() or not lmps:
        raise SystemExit(f"no LAMMPS/MPICH in {venv}: run tools/lammps_env.sh first")
    env = dict(os.environ)
    ld = env.get("LD_LIBRARY_PATH")
    env["LD_LIBRARY_PATH"] = str(venv / "lib") + (f":{ld}" if ld else "")
    env["OMP_NUM_THREADS"] = "1"
    for k in list(env):  # Open MPI settings mean nothing to MPICH's hydra
        if k.startswith(("OMPI_", "PMIX_")):
            del env[k]
    return mpiexec, lmps[-1], env


def run(cmd: list, env: dict, log: Path) -> str:
    """Run ``cmd``, keep its output in ``log`` and return its stdout.

    Raises
    ------
    RuntimeError
        If the command fails.
    """
    res = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    log.write_text(res.stdout + res.stderr)
    if res.returncode != 0:
        tail = "\n".join((res.stdout + res.stderr).splitlines()[-30:])
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed (exit {res.returncode}):\n{tail}")
    return res.stdout


def last_json(text: str) -> dict:
    """The last line of ``text`` that is a JSON object."""
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    raise RuntimeError("no JSON record in the output")


def main() -> None:
    """Run both codes on every rank count of ``--ranks``; print the table, record JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=float, default=1e6, help="target particle count")
    ap.add_argument("--steps", type=int, default=100, help="steps of one timed loop")
    ap.add_argument("--repeat", type=int, default=3, help="timed loops; the best is kept")
    ap.add_argument("--rounds", type=int, default=1, help="runs of each code, alternating")
    ap.add_argument("--ranks", default="1,2", help="comma-separated rank counts")
    ap.add_argument("--json", default=None, help="append the records to this file")
    ap.add_argument("--lammps-venv", type=Path, default=DEFAULT_VENV)
    ap.add_argument("--lammps-newton-pair", choices=("on", "off"), default="on",
                    help="newton pair setting of LAMMPS (bond is always off)")  # fmt: skip
    ap.add_argument("--python", default=sys.executable, help="pmpar's interpreter")
    ap.add_argument("--mpirun", default="mpirun", help="pmpar's (Open MPI) mpirun")
    ap.add_argument("--workdir", default=None, help="keep data, input and logs here")
    ap.add_argument("--write-data", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.write_data:  # helper mode, under mpirun -n 1 in pmpar's venv
        print(json.dumps(write_data(a.write_data, a.n, a.steps)))
        return
    ranks = [int(r) for r in a.ranks.split(",")]
    mpiexec, lmp, lenv = lammps_tools(a.lammps_venv)
    penv = mpi_env()
    tmp = None
    if a.workdir:
        work = Path(a.workdir).resolve()
        work.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="pmpar-lammps-")
        work = Path(tmp.name)
    try:
        data = work / "block.data"
        wcmd = [a.mpirun, "-n", "1", a.python, __file__, "--write-data", str(data),
                "--n", f"{a.n:g}", "--steps", str(a.steps)]  # fmt: skip
        info = last_json(run(wcmd, penv, work / "write_data.log"))
        inp = work / "in.bench"
        inp.write_text(lammps_input(info, str(data), a.steps, a.repeat, a.lammps_newton_pair))
        print(
            f"block: {info['particles']} particles, {info['bonds']} bonds, "
            f"dt = {info['dt']:.4g} s, {a.steps} steps x {a.repeat} loops; files in {work}",
            flush=True,
        )
        rows = []
        for p in ranks:
            pcmd = [a.mpirun, "-n", str(p), a.python, str(BENCH), "--kind", "fcc", "--n",
                    f"{a.n:g}", "--steps", str(a.steps), "--repeat", str(a.repeat)]  # fmt: skip
            lcmd = [str(mpiexec), "-n", str(p), "-bind-to", "core", str(lmp),
                    "-in", str(inp), "-log", "none", "-nocite"]  # fmt: skip
            pm = lm = None
            for r in range(a.rounds):  # alternate the codes; keep the best of each
                pr = last_json(run(pcmd, penv, work / f"pmpar.{p}.{r}.log"))
                if pm is None or pr["particle_steps_per_s"] > pm["particle_steps_per_s"]:
                    pm = pr
                lr = parse_lammps(run(lcmd, lenv, work / f"lammps.{p}.{r}.log"), a.steps)
                if lm is None or lr["loop_s"] < lm["loop_s"]:
                    lm = lr
            if lm["atoms"] != pm["particles"] or lm["bonds_created"] != info["bonds"]:
                raise RuntimeError(
                    f"not the same block: pmpar {pm['particles']} particles / "
                    f"{info['bonds']} bonds, LAMMPS {lm['atoms']} atoms / "
                    f"{lm['bonds_created']} bonds"
                )
            if lm["bonds_final"] != info["bonds"]:
                print(f"warning: LAMMPS ended with {lm['bonds_final']} bonds", flush=True)
            lrate = lm["atoms"] * a.steps / lm["loop_s"]
            ratio = pm["particle_steps_per_s"] / lrate
            rows.append((p, pm["particles"], lm["atoms"], pm["particle_steps_per_s"], lrate, ratio))
            record(
                {
                    "benchmark": "vs_lammps",
                    "kind": "fcc",
                    "ranks": p,
                    "particles": pm["particles"],
                    "bonds": info["bonds"],
                    "steps": a.steps,
                    "repeat": a.repeat,
                    "rounds": a.rounds,
                    "dt": info["dt"],
                    "ratio_pmpar_over_lammps": ratio,
                    "pmpar": {
                        "particle_steps_per_s": pm["particle_steps_per_s"],
                        "wall_s": pm["wall_s"],
                        "sections_s_max": pm.get("sections_s_max"),
                        "rebuilds": pm.get("rebuilds"),  # 1 = the initial build
                        "commit": pm.get("commit"),
                    },
                    "lammps": {
                        "particle_steps_per_s": lrate,
                        "loop_s": lm["loop_s"],
                        "loops_s": lm["loops_s"],
                        "sections_s": lm["sections_s"],
                        "performance": lm["performance"],
                        "cpu_use_pct": lm["cpu_use_pct"],
                        "neighbor_builds": lm["neighbor_builds"],
                        "bonds_final": lm["bonds_final"],
                        "ghost_cutoff": lm["ghost_cutoff"],
                        "newton": f"{a.lammps_newton_pair} off",
                        "version": lm["version"],
                        "mpi": "MPICH (pip wheel), " + str(mpiexec),
                    },
                },
                a.json,
            )
        print()
        print(f"{'ranks':>5} {'particles pmpar / lammps':>25} {'p-steps/s pmpar':>16} "
              f"{'p-steps/s lammps':>17} {'ratio':>6}")  # fmt: skip
        for p, npm, nlm, rpm, rlm, ratio in rows:
            print(f"{p:>5} {f'{npm} / {nlm}':>25} {rpm:>16.4g} {rlm:>17.4g} {ratio:>6.2f}")
    finally:
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    main()
