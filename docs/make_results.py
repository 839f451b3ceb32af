"""Run the paper's scenarios with pmpar and write docs/results.md and docs/results/*.png.

Usage (from anywhere; the repository is found from this file's location)::

    .venv/bin/python docs/make_results.py [--ranks 2] [--quick] [--workdir DIR] [--skip-runs]

Every scenario deck of ``jobs/`` is run at its default size on ``--ranks`` MPI ranks
(``mpirun -n RANKS python -m pmpar run DECK -o WORKDIR/NAME --quiet``) into a scratch
directory outside the repository (default ``/tmp/pmpar-results``). Then the figures are
drawn into ``docs/results/`` and ``docs/results.md`` is generated, with the date, commit,
machine, the sizes and wall times of the runs, tables next to the paper's numbers and a
discussion.

``--quick`` is a smoke run: coarser lattices (``--set lattice.spacing=...``) and shorter
walls; its numbers mean nothing. ``--skip-runs`` reuses the runs already in the
work directory (their recorded wall times are kept in ``WORKDIR/runs.json``) and only
redraws the figures and the page.

Only ``--set`` keys of ``[run]`` and ``[output]`` (and, in ``--quick``, the lattice spacing
with the indenter mass and start position that depend on it) are changed; the decks'
physics are used as written.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FIGDIR = DOCS / "results"
PAGE = DOCS / "results.md"
DPI = 100
#: where pmpar and the decks are taken from (set in main: a snapshot of HEAD, or ROOT)
SRC = ROOT
#: the commit the runs use (set in main)
COMMIT = ""

#: the paper's Fig. 7 time [s]
T_FIG7 = 0.296e-3
#: simulated time of the wall runs [s] (the decks' default is 0.6 ms). Since the blast
#: pushes the rubble for the whole pulse, the rubble reaches hundreds of m/s within a few
#: ms and the runs rebuild every few steps: 8 ms took 520 s for the bare wall alone
WALL_T_END = 2.0e-3
#: an intermediate time of the wall runs shown and tabulated too [s]
WALL_T_MID = 1.0e-3
#: width of the plate the indenter slices represent [m] (deck comments)
PLATE_WIDTH = 0.1
#: moving-average window for the indenter load [s]
LOAD_WINDOW = 0.25e-3

WALLS = ("wall_homogeneous", "wall_retrofit", "wall_retrofit_fig9")
INDENTERS = ("nylon_indenter", "vinylester_indenter")
SCENARIOS = (*WALLS, *INDENTERS, "epoxy_holes")

LABEL = {
    "wall_homogeneous": "homogeneous concrete",
    "wall_retrofit": "retrofit (3,5)/(5,10)/(7,14)",
    "wall_retrofit_fig9": "retrofit, Fig. 9 order (7,14)/(3,5)/(5,10)",
    "nylon_indenter": "nylon-6,6",
    "vinylester_indenter": "vinyl ester",
    "epoxy_holes": "epoxy plate with holes",
}
COLOR = {
    "wall_homogeneous": "C3",
    "wall_retrofit": "C0",
    "wall_retrofit_fig9": "C2",
    "nylon_indenter": "C0",
    "vinylester_indenter": "C1",
}

#: the paper's numbers (measured, PM) for the indenters, Sec. "PM validation work"
PAPER = {
    "nylon_indenter": {"t_peak": (1.70, 1.66), "d_peak": (3.03, 3.0), "energy": (1.2, 1.2)},
    "vinylester_indenter": {"t_peak": (1.38, 1.42), "d_peak": (2.60, 2.66), "energy": (0.7, 0.76)},
}


# ----------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------
def python_exe() -> str:
    venv = ROOT / ".venv" / "bin" / "python"
    return str(venv) if venv.exists() else sys.executable


def mpi_env() -> dict:
    env = os.environ.copy()
    env["PYTHONPATH"] = os.pathsep.join(
        [str(SRC)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    )
    env.update(
        OMPI_ALLOW_RUN_AS_ROOT="1",
        OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
        OMPI_MCA_rmaps_base_oversubscribe="1",
        OMP_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
    )
    return env


def pmpar_run(args, name: str, outdir: Path, sets: list[str], log: Path, deck=None) -> float:
    """One ``pmpar run`` under mpirun (``args.mpirun``, ``args.ranks``) of ``deck``
    (default jobs/NAME.toml); returns the wall time [s]. Exits on failure."""
    deck = SRC / "jobs" / f"{name}.toml" if deck is None else deck
    cmd = [*shlex.split(args.mpirun), "-n", str(args.ranks), python_exe(), "-m", "pmpar"]
    cmd += ["run", str(deck), "-o", str(outdir), "--overwrite", "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    with open(log, "w") as f:
        f.write(" ".join(shlex.quote(c) for c in cmd) + "\n")
        f.flush()
        p = subprocess.run(cmd, cwd=SRC, env=mpi_env(), stdout=f, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        tail = log.read_text().splitlines()[-15:]
        msg = f"make_results: {name} failed (exit {p.returncode}); log {log}:\n"
        sys.exit(msg + "\n".join(tail))
    return wall


SWEEP_T_END = 1.0e-3  # the retrofit-order sweep runs each case to this time [s]


def run_sweep(args, work: Path) -> dict:
    """The retrofit layers in all six orders (jobs/sweep_retrofit_order.toml) under mpirun."""
    src = (SRC / "jobs" / "sweep_retrofit_order.toml").read_text()
    sw = work / "sweep_retrofit_order.toml"
    t_end = 1e-4 if args.quick else SWEEP_T_END
    extra = ', "lattice.spacing=0.02"' if args.quick else ""
    text = src.replace(
        'base = "wall_retrofit.toml"', f'base = "{SRC / "jobs" / "wall_retrofit.toml"}"'
    )
    text = text.replace('outdir = "sweep_retrofit_order"', f'outdir = "{work / "sweep"}"')
    text = text.replace(
        'set = ["output.every=1000"]', f'set = ["output.every=1000", "run.t_end={t_end:g}"{extra}]'
    )
    sw.write_text(text)
    cmd = [
        *shlex.split(args.mpirun),
        "-n",
        str(args.ranks),
        python_exe(),
        "-m",
        "pmpar",
        "sweep",
        str(sw),
    ]
    # a fresh sweep: pmpar sweep skips the cases already done in its directory, which in a
    # reused work directory are those of an older commit's decks
    shutil.rmtree(work / "sweep", ignore_errors=True)
    t0 = time.perf_counter()
    log = work / "sweep.log"
    with open(log, "w") as f:
        p = subprocess.run(cmd, cwd=SRC, env=mpi_env(), stdout=f, stderr=subprocess.STDOUT)
    if p.returncode != 0:
        sys.exit(f"make_results: the sweep failed (exit {p.returncode}); log {log}")
    out = work / "sweep"
    FIGDIR.mkdir(parents=True, exist_ok=True)
    fig = FIGDIR / "sweep_ranking.png"
    shutil.copyfile(out / "ranking.png", fig)
    import csv

    with open(out / "summary.csv") as f:
        metric = [float(r["right_mid_max_displacement"]) for r in csv.DictReader(f)]
    return {
        "table": (out / "summary.md").read_text(),
        "fig": fig,
        "t_end": t_end,
        "wall": time.perf_counter() - t0,
        "spread": (max(metric) - min(metric)) / min(metric) if metric else 0.0,
    }


def read_deck(name: str) -> dict:
    with open(SRC / "jobs" / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def quick_sets(name: str) -> list[str]:
    """Coarser lattices for a smoke run (and what depends on the spacing)."""
    if name in WALLS:
        return ["lattice.spacing=0.01"]
    if name == "epoxy_holes":
        return ["lattice.spacing=0.002"]
    deck = read_deck(name)
    r0_old = deck["lattice"]["spacing"]
    r0 = 0.001
    tup = deck["load"][0]
    h = r0 * math.sqrt(3.0) / 2.0
    top = math.floor(deck["lattice"]["size"][1] / h + 1e-9) * h
    mass = tup["mass"] * r0 / r0_old  # the slice is r0 thick
    return [
        f"lattice.spacing={r0}",
        f"load.0.mass={mass:.8g}",
        f"load.0.position=[{tup['position'][0]}, {top + tup['radius']:.8g}]",
    ]


def scenario_sets(args, name: str, work: Path) -> list[str]:
    sets = quick_sets(name) if args.quick else []
    if name in WALLS:
        t_end = 1.0e-3 if args.quick else WALL_T_END
        # a dry run of one step gives dt, so that frames fall on the paper's 0.296 ms
        dry = work / f"{name}.dt"
        pmpar_run(args, name, dry, [*sets, "run.t_end=1e-12"], work / f"{name}.dt.log")
        from pmpar.io.reader import open_run

        with open_run(dry) as run:
            dt = run.dt
        every = max(1, round(T_FIG7 / dt))
        sets += [f"run.t_end={t_end}", f"output.every={every}"]
    elif name == "epoxy_holes":
        sets += ["output.every=125"]
    elif name in INDENTERS:
        sets += ["run.thermo_every=10", "output.every=200"]
    return sets


def run_all(args, work: Path) -> dict:
    info_path = work / "runs.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {}
    for name in SCENARIOS:
        if args.skip_runs:
            if name not in info:
                sys.exit(f"make_results: --skip-runs but {work / name} was never run")
            continue
        sets = scenario_sets(args, name, work)
        print(f"make_results: running {name} {' '.join(sets)}", flush=True)
        load0 = os.getloadavg()[0]
        wall = pmpar_run(args, name, work / name, sets, work / f"{name}.log")
        load1 = os.getloadavg()[0]
        print(f"make_results:   {name}: {wall:.1f} s", flush=True)
        info[name] = {
            "sets": sets,
            "wall_s": wall,
            "ranks": args.ranks,
            "quick": args.quick,
            "src": str(SRC),
            "commit": COMMIT,
            "tree": args.source == "tree",
            "date": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "loadavg": [load0, load1],
        }
        info_path.write_text(json.dumps(info, indent=1))
    return info


# ----------------------------------------------------------------------------------------
# analysis
# ----------------------------------------------------------------------------------------
def run_sizes(run) -> dict:
    lat = run.deck.get("lattice", {})
    return {
        "n": run.n_particles,
        "r0": run.spacing,
        "thickness": float(lat.get("thickness", run.spacing)),
        "dt": run.dt,
        "steps": int(run.steps[-1]),
        "t_end": float(run.times[-1]),
        "frames": run.frames,
    }


def ledger(run) -> dict:
    """The energy ledger of a run: balance at the end and its largest magnitude [% of the work].

    ``balance = total + broken_energy - external_work - E0`` (docs/output.md, "The energy
    ledger"), over the larger of ``|E0|`` and the largest ``|external_work|`` of the run.
    """
    _, tot = run.series("total")
    _, brk = run.series("broken_energy")
    _, wext = run.series("external_work")
    bal = np.asarray(tot) + np.asarray(brk) - np.asarray(wext) - float(tot[0])
    scale = max(abs(float(tot[0])), float(np.max(np.abs(wext))), 1e-300)
    return {
        "end": 100.0 * float(bal[-1]) / scale,
        "worst": 100.0 * float(bal[np.argmax(np.abs(bal))]) / scale,
        "scale": scale,
    }


def fmt_ledger(r: dict) -> str:
    """``end (worst)`` in % of the work done."""
    return f"{r['ledger']['end']:+.3f} ({r['ledger']['worst']:+.3f})"


def probe_gid(run, point) -> int:
    """The particle a ``[[probe]]`` follows: nearest to ``point`` at t = 0, ties smaller id."""
    x0 = run.position(0)
    d2 = np.sum((x0 - np.asarray(point)) ** 2, axis=1)
    return int(np.lexsort((run.ids, d2))[0])


def detach_time(run, gid: int, bonds) -> float | None:
    """Time [s] at which particle ``gid`` lost its last bond (None if it kept one)."""
    nb0 = int(run.original_bonds()[gid])
    mine = bonds[(bonds["id_i"] == gid) | (bonds["id_j"] == gid)]
    if nb0 == 0 or len(mine) < nb0:
        return None
    return float(np.sort(mine["time"])[nb0 - 1])


def outside_layers(x, conc, xmon) -> np.ndarray:
    """Concrete particles beyond the outer surface of the retrofit layers (or the plane).

    The outer surface at height y is the largest x of any layer particle in the same 20 mm
    band of y; where a band holds no layer particle (no retrofit, or a torn-off part) the
    monitor plane ``xmon`` is used. A fixed plane would count the rubble that fills the
    bulge of the layers as debris.
    """
    bins = np.arange(x[:, 1].min() - 0.02, x[:, 1].max() + 0.04, 0.02)
    lay = ~conc
    outer = np.full(len(bins) + 1, -np.inf)
    np.maximum.at(outer, np.digitize(x[lay, 1], bins), x[lay, 0])
    band = np.digitize(x[:, 1], bins)
    limit = np.where(np.isfinite(outer[band]), outer[band], xmon)
    return conc & (x[:, 0] > np.maximum(limit, xmon))


def analyse_wall(run) -> dict:
    deck = run.deck
    mon = deck["monitor"][0]
    xmon = float(mon["position"])
    t, u = run.series("right_mid")
    ux = np.asarray(u)[:, 0]
    _, dmass = run.series("behind_mass")
    _, dcount = run.series("behind_count")
    tb, fb = run.series("blast_force")
    _, pb = run.series("blast_pressure")
    area = fb[0] / pb[0]  # loaded face area at t = 0 [m^2]
    attached = fb / np.where(pb != 0, pb * area, np.nan)
    impulse = float(np.trapezoid(fb, tb))
    t10 = float(tb[np.argmax(attached < 0.1)]) if np.any(attached < 0.1) else float("nan")
    blast = deck["load"][0]
    P0, td = float(blast["P0"]), float(blast["td"])
    impulse_full = P0 * tb[-1] * math.exp(-tb[-1] / td) * area
    bonds = run.broken_bonds()
    gid = probe_gid(run, deck["probe"][0]["point"])
    i_max = int(np.argmax(ux))
    k296 = run.frame_at(T_FIG7)

    # where the particles found behind the wall came from (initial x), frame by frame
    x0 = run.position(0)
    concrete = run.species_names.index("concrete") if "concrete" in run.species_names else 0
    back = (x0[:, 0] >= 0.15) & (run.species == concrete)  # back half of the concrete
    conc0 = run.species == concrete
    ft, f_all, f_back = [], [], []
    for k in range(run.frames):
        xk = run.position(k)
        beyond = xk[:, 0] > xmon
        ft.append(run.times[k])
        f_all.append(float(np.sum(run.mass[beyond])))
        f_back.append(float(np.sum(run.mass[outside_layers(xk, conc0, xmon)])))
    x_end = run.position(-1)
    beyond = x_end[:, 0] > xmon
    v_end = np.linalg.norm(run.velocity(-1), axis=1)
    ke = 0.5 * run.mass * v_end**2
    fast = v_end > 1000.0
    v_x = run.velocity(-1)[:, 0]
    conc = run.species == concrete
    k_mid = run.frame_at(WALL_T_MID)
    lb = bonds[~conc[bonds["id_i"]] & ~conc[bonds["id_j"]]]  # bonds inside the layers
    n_interface = int(np.count_nonzero(conc[bonds["id_i"]] ^ conc[bonds["id_j"]]))
    fd296 = run.fracture_density(k296)
    e_all = lattice_bonds(run)
    cc = e_all[conc[e_all[:, 0]] & conc[e_all[:, 1]]]
    n_p = run.n_particles
    concrete_bonds = len(cc)
    concrete_broken = int(
        np.count_nonzero(np.isin(cc[:, 0] * n_p + cc[:, 1], bonds["id_i"] * n_p + bonds["id_j"]))
    )
    fd_end = run.fracture_density(-1)
    _, kin = run.series("kinetic")
    _, wext = run.series("external_work")
    _, nbroken = run.series("broken_bonds")
    tn = run.series("broken_bonds")[0]
    return {
        "sizes": run_sizes(run),
        "xmon": xmon,
        "t": t,
        "ux": ux,
        "ux_max": float(ux[i_max]),
        "t_ux_max": float(t[i_max]),
        "ux_end": float(ux[-1]),
        "ux_296": float(np.interp(T_FIG7, t, ux)),
        "debris_t": t,
        "debris_mass_series": np.asarray(dmass, dtype=float),
        "debris_mass": float(dmass[-1]),
        "debris_count": int(round(float(dcount[-1]))),
        "debris_frames": (np.array(ft), np.array(f_all), np.array(f_back)),
        "debris_back_count": int(np.count_nonzero(beyond & back)),
        "debris_back_mass": float(np.sum(run.mass[beyond & back])),
        "debris_front_count": int(np.count_nonzero(beyond & ~back & (run.species == concrete))),
        "debris_face_count": int(np.count_nonzero(beyond & (x0[:, 0] < 0.01))),
        "debris_layer_count": int(np.count_nonzero(beyond & (run.species != concrete))),
        "attached_t": tb,
        "attached": attached,
        "attached_296": float(np.interp(T_FIG7, tb, attached)),
        "attached_end": float(attached[-1]),
        "t_attached_10": float(tb[np.argmax(attached < 0.1)])
        if np.any(attached < 0.1)
        else float("nan"),
        "damaged_296": float(np.mean(run.fracture_density(k296)[run.species == concrete] > 0.25)),
        "damaged_296_front": float(np.mean(fd296[conc & (x0[:, 0] < 0.15)] > 0.25)),
        "damaged_296_back": float(np.mean(fd296[conc & (x0[:, 0] >= 0.15)] > 0.25)),
        "concrete_broken_share": concrete_broken / max(concrete_bonds, 1),
        "t_broken_95": float(tn[np.argmax(np.asarray(nbroken) >= 0.95 * nbroken[-1])]),
        "wext_after_10": float(
            wext[-1] - np.interp(t10, tn, wext) if np.isfinite(t10) else float("nan")
        ),
        "v_concrete": float(np.sum(run.mass[conc] * v_x[conc]) / np.sum(run.mass[conc])),
        "v_probe_end": float(
            np.polyfit(t[-max(3, len(t) // 10) :], ux[-max(3, len(t) // 10) :], 1)[0]
        ),
        "layer_fd_max": float(fd_end[~conc].max()) if np.any(~conc) else float("nan"),
        "debris_concrete_count": int(np.count_nonzero(beyond & conc)),
        "escaped_end": int(np.count_nonzero(outside_layers(x_end, conc, xmon))),
        "escaped_mid": int(np.count_nonzero(outside_layers(run.position(k_mid), conc, xmon))),
        "escaped_max": int(round(max(f_back) / float(run.mass[conc].mean()))) if f_back else 0,
        "debris_concrete_mass": float(np.sum(run.mass[beyond & conc])),
        "wall_particles": int(np.count_nonzero(conc)),
        "contact": contact_of(run),
        "t_mid": float(run.times[k_mid]),
        "ux_mid": float(np.interp(run.times[k_mid], t, ux)),
        "debris_concrete_mid": int(np.count_nonzero((run.position(k_mid)[:, 0] > xmon) & conc)),
        "layer_broken": int(len(lb)),
        "interface_broken": n_interface,
        "layer_broken_first": float(lb["time"].min()) if len(lb) else None,
        "layer_broken_ends": (
            int(np.count_nonzero(lb["y"] < 0.1)),
            int(np.count_nonzero(lb["y"] > 1.1)),
        ),
        "impulse": impulse,
        "impulse_full": impulse_full,
        "probe_gid": gid,
        "probe_detach": detach_time(run, gid, bonds),
        "probe_fd_end": float(run.fracture_density(-1)[gid]),
        "broken_t": tn,
        "broken": np.asarray(nbroken, dtype=float),
        "broken_296": int(np.count_nonzero(bonds["step"] <= run.steps[k296])),
        "broken_end": int(len(bonds)),
        "frame_296": k296,
        "t_frame_296": float(run.times[k296]),
        "ke_end": float(kin[-1]),
        "wext_end": float(wext[-1]),
        "ke_fast_share": float(np.sum(ke[fast]) / max(np.sum(ke), 1e-300)),
        "n_fast": int(np.count_nonzero(fast)),
        "n_fast_face": int(np.count_nonzero(fast & (x0[:, 0] < x0[:, 0].min() + run.spacing))),
        "fd_fast": (
            (float(fd_end[fast].min()), float(fd_end[fast].max())) if fast.any() else (0.0, 0.0)
        ),
        "ledger": ledger(run),
        "v_max": float(v_end.max()),
        "n_particles_total": run.n_particles,
    }


def moving_average(v: np.ndarray, w: int) -> np.ndarray:
    if w <= 1:
        return np.asarray(v, dtype=float)
    k = np.ones(w)
    return np.convolve(v, k, mode="same") / np.convolve(np.ones(len(v)), k, mode="same")


def analyse_indenter(run, name: str) -> dict:
    sz = run_sizes(run)
    scale = PLATE_WIDTH / sz["thickness"]  # per slice -> per plate
    t, load = run.series("tup_load")
    _, d = run.series("tup_displacement")
    _, v = run.series("tup_velocity")
    _, e = run.series("tup_energy")
    load = np.asarray(load) * scale
    e = np.asarray(e) * scale
    dt_s = float(np.median(np.diff(t)))
    smooth = moving_average(load, max(1, round(LOAD_WINDOW / dt_s)))
    i_raw, i_s, i_d, i_e = (int(np.argmax(a)) for a in (load, smooth, d, e))
    contact = load > 0
    deck = run.deck
    tup = deck["load"][0]
    sup = [ld for ld in deck["load"] if ld["kind"] == "support"]
    span = abs(sup[1]["position"][0] - sup[0]["position"][0])
    mat = next(iter(run.materials.values()))
    E = float(mat["E"])
    E_lat = 2.0 / math.sqrt(3.0) * E
    h = float(deck["lattice"]["size"][1])
    inertia = PLATE_WIDTH * h**3 / 12.0
    k_beam = 48.0 * E_lat * inertia / span**3
    M = float(tup["mass"]) * scale
    v0 = abs(float(tup["velocity"][1]))
    E0 = 0.5 * M * v0**2
    return {
        "sizes": sz,
        "scale": scale,
        "t": t,
        "load": load,
        "load_smooth": smooth,
        "d": np.asarray(d),
        "v": np.asarray(v),
        "e": e,
        "raw_peak": (float(load[i_raw]), float(t[i_raw]), float(d[i_raw])),
        "smooth_peak": (float(smooth[i_s]), float(t[i_s]), float(d[i_s])),
        "d_max": (float(d[i_d]), float(t[i_d])),
        "e_max": (float(e[i_e]), float(t[i_e])),
        "e_end": float(e[-1]),
        "v_end": float(v[-1]),
        "first_contact": float(t[np.argmax(contact)]) if contact.any() else None,
        "contact_share": float(np.mean(contact[: i_d + 1])),
        "lost_contact": float(t[np.nonzero(contact)[0][-1]]) if contact.any() else None,
        "broken": int(len(run.broken_bonds())),
        "E0": E0,
        "M": M,
        "v0": v0,
        "E": E,
        "E_lat": E_lat,
        "k_beam": k_beam,
        "d_beam": math.sqrt(2.0 * E0 / k_beam),
        "t_beam": 0.5 * math.pi * math.sqrt(M / k_beam),
        "span": span,
        "h": h,
        "stress": 3.0 * float(smooth[i_s]) * span / (2.0 * PLATE_WIDTH * h**2),
        "strength": float(mat.get("tensile_strength", float("nan"))),
        "ledger": ledger(run),
        "support_end": float(
            sum(np.linalg.norm(np.asarray(run.series(f"{ld['name']}_force")[1])[-1]) for ld in sup)
        ),
    }


def lattice_bonds(run) -> np.ndarray:
    """The bonds at t = 0 as pairs of ids (i < j): Delaunay edges no longer than 1.01 r0."""
    from matplotlib.tri import Triangulation

    x0 = run.position(0)[:, :2]
    e = Triangulation(x0[:, 0], x0[:, 1]).edges
    ln = np.linalg.norm(x0[e[:, 0]] - x0[e[:, 1]], axis=1)
    return np.sort(e[ln < 1.01 * run.spacing], axis=1)


def contact_of(run) -> str:
    """How the run treated contact between unbonded particles, in words."""
    try:
        from pmpar.deck import parse

        c = getattr(parse(json.loads(run.parameters["deck_effective"])), "contact", None)
    except Exception:  # noqa: BLE001 - an older or newer deck format: say so
        return "unknown"
    if c is None:
        return "none (this pmpar has no contact between unbonded particles)"
    if not c.enabled:
        return "off ([contact] enabled = false)"
    return f"on, distance {c.distance:g} r0, stiffness {c.stiffness:g} S0"


def fragments(run, frame: int = -1) -> np.ndarray:
    """Sizes (particle counts, largest first) of the pieces held together by intact bonds.

    The bonds are the nearest-neighbour pairs of the t = 0 lattice (Delaunay edges of the
    initial positions no longer than 1.01 r0) minus those broken up to ``frame``.
    """
    e = lattice_bonds(run)
    bb = run.broken_bonds()
    bb = bb[bb["step"] <= run.steps[run.frame_index(frame)]]
    n = run.n_particles
    gone = np.isin(e[:, 0] * n + e[:, 1], bb["id_i"] * n + bb["id_j"])
    e = e[~gone]
    label = np.arange(n)
    while True:  # min-label propagation until every piece carries its smallest id
        m = np.minimum(label[e[:, 0]], label[e[:, 1]])
        new = label.copy()
        np.minimum.at(new, e[:, 0], m)
        np.minimum.at(new, e[:, 1], m)
        new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    return np.sort(np.bincount(label, minlength=n)[np.unique(label)])[::-1]


def analyse_epoxy(run) -> dict:
    bonds = run.broken_bonds()
    n_end = len(bonds)
    k_mid = run.frames - 1
    if n_end and run.frames > 2:
        counts = np.searchsorted(bonds["step"], run.steps, side="right")
        k_mid = int(np.argmin(np.abs(counts[:-1] - 0.5 * n_end)))
    return {
        "sizes": run_sizes(run),
        "broken": n_end,
        "first_break": float(bonds["time"].min()) if n_end else None,
        "frame_mid": k_mid,
        "t_mid": float(run.times[k_mid]),
        "broken_mid": int(np.count_nonzero(bonds["step"] <= run.steps[k_mid])),
        "pieces": fragments(run, -1),
        "grip_bonds": int(np.count_nonzero((bonds["y"] < 0.014) | (bonds["y"] > 0.3162))),
        "ledger": ledger(run),
    }


# ----------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, name: str) -> Path:
    """Write a figure as a 128-colour PNG (the particle pictures stay well under 250 kB)."""
    import io

    from PIL import Image

    path = FIGDIR / name
    buf = io.BytesIO()
    fig.savefig(buf, dpi=DPI, format="png")
    _plt().close(fig)
    buf.seek(0)
    with Image.open(buf) as im:
        im.convert("RGB").quantize(colors=128).save(path, optimize=True)
    return path


def hexes(ax, xy_mm, c, r0_mm, cmap="viridis", vmin=0.0, vmax=1.0, order=True, levels=20):
    """Particles as hexagons one lattice spacing across (flat to flat) on an equal-aspect ax.

    Colours are ``levels`` discrete steps between vmin and vmax (the pictures are written as
    palette PNGs; discrete levels keep them exact and small).
    """
    import matplotlib as mpl
    from matplotlib.colors import BoundaryNorm

    cm = mpl.colormaps[cmap].resampled(levels)
    norm = BoundaryNorm(np.linspace(vmin, vmax, levels + 1), levels)
    ax.apply_aspect()
    pos = ax.get_position()
    w_in = pos.width * ax.figure.get_figwidth()
    xl = ax.get_xlim()
    pt_per_mm = w_in * 72.0 / (xl[1] - xl[0])
    size = max(2.0 / math.sqrt(3.0) * 1.04 * r0_mm * pt_per_mm, 0.7)
    idx = np.argsort(c, kind="stable") if order else np.arange(len(c))
    return ax.scatter(
        xy_mm[idx, 0],
        xy_mm[idx, 1],
        c=c[idx],
        s=size**2,
        marker="h",
        linewidths=0,
        cmap=cm,
        norm=norm,
        rasterized=True,
    )


def panel_figure(n, xlim, ylim, height_in, top_in=0.85, cbar=True):
    """A figure of ``n`` equal-aspect panels in a row for data ranges xlim, ylim [mm]."""
    plt = _plt()
    w_in = height_in * (xlim[1] - xlim[0]) / (ylim[1] - ylim[0])
    left, gap, bottom, right = 0.75, 0.45, 0.55, (1.15 if cbar else 0.25)
    fw = left + n * w_in + (n - 1) * gap + right
    fh = bottom + height_in + top_in
    fig = plt.figure(figsize=(fw, fh))
    axes = []
    for i in range(n):
        x = left + i * (w_in + gap)
        ax = fig.add_axes((x / fw, bottom / fh, w_in / fw, height_in / fh))
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [mm]")
        if i == 0:
            ax.set_ylabel("y [mm]")
        ax.tick_params(labelsize=8)
        axes.append(ax)
    cax = None
    if cbar:
        x = left + n * w_in + (n - 1) * gap + 0.15
        cax = fig.add_axes((x / fw, bottom / fh, 0.15 / fw, height_in / fh))
    return fig, axes, cax


def outside(xy_mm, xlim, ylim) -> int:
    return int(
        np.count_nonzero(
            (xy_mm[:, 0] < xlim[0])
            | (xy_mm[:, 0] > xlim[1])
            | (xy_mm[:, 1] < ylim[0])
            | (xy_mm[:, 1] > ylim[1])
        )
    )


def fig_walls_bodies(runs, res, frame_of, fname, suptitle, xlim, height_in) -> Path:
    ylim = (-30.0, 1230.0)
    fig, axes, cax = panel_figure(len(WALLS), xlim, ylim, height_in)
    sc = None
    for ax, name in zip(axes, WALLS, strict=True):
        run = runs[name]
        k = frame_of(run)
        xy = run.position(k)[:, :2] * 1e3
        fd = run.fracture_density(k)
        sc = hexes(ax, xy, fd, run.spacing * 1e3)
        xmon = res[name]["xmon"] * 1e3
        ax.axvline(xmon, color="r", ls="--", lw=0.8)
        nout = outside(xy, xlim, ylim)
        nb = int(np.count_nonzero(run.broken_bonds()["step"] <= run.steps[k]))
        extra = f"\n{nout} particles outside the view" if nout else ""
        ax.set_title(
            f"{LABEL[name]}\nt = {run.times[k] * 1e3:.3f} ms, {nb} broken bonds{extra}", fontsize=8
        )
    cb = fig.colorbar(sc, cax=cax, ticks=np.linspace(0, 1, 6))
    cb.set_label("fracture density (broken / original bonds)")
    fig.suptitle(suptitle, fontsize=10)
    return save(fig, fname)


def fig_walls_histories(res) -> Path:
    plt = _plt()
    fig, axs = plt.subplots(2, 2, figsize=(11, 7.5), layout="constrained")
    a, b, c, d = axs.ravel()
    for name in WALLS:
        r = res[name]
        col, lab = COLOR[name], LABEL[name]
        a.plot(r["t"] * 1e3, r["ux"] * 1e3, color=col, label=lab)
        if r["probe_detach"] is not None:
            td = r["probe_detach"]
            a.plot(td * 1e3, np.interp(td, r["t"], r["ux"]) * 1e3, "x", color=col, ms=9, mew=2)
        b.plot(r["debris_t"] * 1e3, r["debris_mass_series"] * 1e3, color=col, label=lab)
        ft, _, fback = r["debris_frames"]
        b.plot(ft * 1e3, fback * 1e3, "o--", color=col, ms=3, lw=1)
        c.plot(r["attached_t"] * 1e3, r["attached"] * 100, color=col, label=lab)
        d.plot(r["broken_t"] * 1e3, r["broken"], color=col, label=lab)
    for ax in (a, b, c, d):
        ax.axvline(T_FIG7 * 1e3, color="0.5", ls=":", lw=1)
        ax.grid(alpha=0.3)
        ax.set_xlabel("time [ms]")
    a.set_ylabel("x displacement of the right mid-point [mm]")
    a.set_title(
        "right mid-point (probe right_mid), x component\n"
        "x: the probe particle has lost its last bond (it flies free)",
        fontsize=9,
    )
    a.legend(fontsize=8)
    b.set_ylabel("mass beyond the monitor plane [g per slice]")
    b.set_title(
        "debris behind the wall (monitor behind_mass)\n"
        "dashed o: concrete outside the retrofit layers (from the frames)",
        fontsize=9,
    )
    c.set_ylabel("blast-loaded face still attached [%]")
    c.set_title("share of the face area the blast still loads (Eq. 21 force / P(t) A0)", fontsize=9)
    c.set_ylim(0, 105)
    d.set_ylabel("broken bonds")
    d.set_title("broken bonds (cumulative)", fontsize=9)
    fig.suptitle(
        "Wall under blast (P0 = 4 kpsi, td = 25 ms): dotted line t = 0.296 ms", fontsize=10
    )
    return save(fig, "wall_histories.png")


def fig_indenter_curves(res) -> Path:
    plt = _plt()
    fig, axs = plt.subplots(2, 2, figsize=(11, 7.5), layout="constrained")
    a, b, c, d = axs.ravel()
    for name in INDENTERS:
        r = res[name]
        col, lab = COLOR[name], LABEL[name]
        tm = r["t"] * 1e3
        a.plot(tm, r["load"], color=col, lw=0.5, alpha=0.45)
        avg = f"{lab} ({LOAD_WINDOW * 1e3:g} ms avg.)"
        a.plot(tm, r["load_smooth"], color=col, lw=2, label=avg)
        b.plot(tm, r["d"] * 1e3, color=col, lw=2, label=f"{lab}, pmpar")
        c.plot(tm, r["v"], color=col, lw=2, label=lab)
        d.plot(tm, r["e"], color=col, lw=2, label=f"{lab}, pmpar")
        p = PAPER[name]
        b.plot(
            p["t_peak"][0],
            p["d_peak"][0],
            "s",
            color=col,
            mfc="none",
            ms=8,
            mew=1.5,
            label=f"{lab}, paper measured",
        )
        b.plot(
            p["t_peak"][1],
            p["d_peak"][1],
            "^",
            color=col,
            ms=8,
            label=f"{lab}, paper PM",
        )
        for val, ls, what in ((p["energy"][0], "--", "measured"), (p["energy"][1], ":", "PM")):
            d.axhline(val, color=col, ls=ls, lw=1, label=f"{lab}, paper {what} {val} J")
        for tp, ls in ((p["t_peak"][0], "--"), (p["t_peak"][1], ":")):
            a.axvline(tp, color=col, ls=ls, lw=1)
    a.set_ylabel("load on the plate [N] (per slice x 0.1 m / r0)")
    a.set_title(
        "load (thin: raw, every 10 steps; thick: moving average)\n"
        "vertical lines: paper's peak-load times (-- measured, : PM)",
        fontsize=9,
    )
    b.set_ylabel("deflection = indenter displacement [mm]")
    b.set_title("deflection; markers: the paper's deflection at its peak load", fontsize=9)
    c.set_ylabel("indenter speed [m/s] (positive = downward)")
    c.set_title("indenter speed", fontsize=9)
    d.set_ylabel("energy taken from the indenter [J] (whole plate)")
    d.set_title("energy = indenter kinetic energy lost", fontsize=9)
    # room for the legends where the curves are not
    dmin = min(float(res[nm]["d"].min()) for nm in INDENTERS) * 1e3
    b.set_ylim(min(dmin, 0.0) - 2.0, 4.0)
    emax = max(float(res[nm]["e"].max()) for nm in INDENTERS)
    d.set_ylim(0, 1.6 * max(emax, 1.2))
    for ax in (a, b, c, d):
        ax.grid(alpha=0.3)
        ax.set_xlabel("time [ms]")
    a.legend(fontsize=7, loc="upper right")
    b.legend(fontsize=7, loc="lower center", ncols=2)
    c.legend(fontsize=7, loc="upper right")
    d.legend(fontsize=7, loc="upper right", ncols=2)
    fig.suptitle(
        "Rigid indenter on a plate on two supports (cf. the paper's Fig. 5); "
        "2D slice scaled to the 100 mm wide plate",
        fontsize=10,
    )
    return save(fig, "indenter_curves.png")


def fig_indenter_bodies(runs, res) -> Path:
    plt = _plt()
    from matplotlib.patches import Circle

    xlim, ylim = (-2.0, 102.0), (-7.0, 20.0)
    w_in = 9.0
    h_in = w_in * (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    fw, fh = 0.75 + w_in + 1.2, 0.5 + 2 * h_in + 0.75 + 0.4
    fig = plt.figure(figsize=(fw, fh))
    sc = None
    for i, name in enumerate(INDENTERS):
        run, r = runs[name], res[name]
        k = run.frame_at(r["d_max"][1])
        y0 = 0.5 + (1 - i) * (h_in + 0.75)
        ax = fig.add_axes((0.75 / fw, y0 / fh, w_in / fw, h_in / fh))
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        x0, x = run.position(0), run.position(k)
        uy = (x[:, 1] - x0[:, 1]) * 1e3
        sc = hexes(
            ax,
            x[:, :2] * 1e3,
            uy,
            run.spacing * 1e3,
            cmap="plasma",
            vmin=-2.0,
            vmax=0.2,
            order=False,
        )
        step = run.steps[k]
        tups = run.series_steps("tup_displacement")
        j = int(np.argmin(np.abs(tups - step)))
        deck = run.deck
        for ld in deck["load"]:
            px, py = ld["position"]
            if ld["kind"] == "indenter":
                py = py - float(r["d"][j])
                ax.add_patch(
                    Circle((px * 1e3, py * 1e3), ld["radius"] * 1e3, fill=False, color="k", lw=1.2)
                )
            else:
                ax.add_patch(Circle((px * 1e3, py * 1e3), ld["radius"] * 1e3, color="0.6"))
        nb = int(np.count_nonzero(run.broken_bonds()["step"] <= step))
        ax.set_title(
            f"{LABEL[name]} at t = {run.times[k] * 1e3:.3f} ms (frame nearest the "
            f"largest deflection), {nb} broken bonds; circles: indenter and supports",
            fontsize=8,
        )
        ax.set_ylabel("y [mm]")
        ax.set_xlabel("x [mm]")
        ax.tick_params(labelsize=8)
    cax = fig.add_axes(((0.75 + w_in + 0.2) / fw, 0.5 / fh, 0.15 / fw, (2 * h_in + 0.75) / fh))
    cb = fig.colorbar(sc, cax=cax, ticks=np.arange(-2.0, 0.21, 0.4))
    cb.set_label("vertical displacement u_y [mm]")
    return save(fig, "indenter_bodies.png")


def fig_epoxy(run, r) -> Path:
    xlim, ylim = (-8.0, 92.0), (-10.0, 342.0)
    fig, axes, cax = panel_figure(3, xlim, ylim, 6.3, top_in=0.8)
    r0 = run.spacing * 1e3
    sc = None
    for ax, k in zip(axes[:2], (r["frame_mid"], run.frames - 1), strict=True):
        xy = run.position(k)[:, :2] * 1e3
        sc = hexes(ax, xy, run.fracture_density(k), r0)
        nb = int(np.count_nonzero(run.broken_bonds()["step"] <= run.steps[k]))
        ax.set_title(f"t = {run.times[k] * 1e3:.3f} ms\n{nb} broken bonds", fontsize=8)
    cb = fig.colorbar(sc, cax=cax, ticks=np.linspace(0, 1, 6))
    cb.set_label("fracture density (broken / original bonds)")
    ax = axes[2]
    x0 = run.position(0)[:, :2] * 1e3
    hexes(ax, x0, np.ones(len(x0)), r0, cmap="Greys", vmin=0.0, vmax=6.0)
    bb = run.broken_bonds()
    if len(bb):
        # broken bonds at their initial (t = 0) midpoints, coloured by when they broke
        mid = 0.5 * (x0[bb["id_i"]] + x0[bb["id_j"]])
        s2 = ax.scatter(
            mid[:, 0], mid[:, 1], c=bb["time"] * 1e3, s=2.5, cmap="plasma", linewidths=0
        )
        cb = fig.colorbar(s2, ax=ax, location="top", shrink=0.9, pad=0.02, aspect=25)
        cb.set_label("broken bonds at their initial place:\ntime of breaking [ms]", fontsize=7)
        cb.ax.tick_params(labelsize=6)
    fig.suptitle(
        "Epoxy plate with 12 holes pulled at 2 m/s per end (cf. the paper's Fig. 3)", fontsize=10
    )
    return save(fig, "epoxy_cracks.png")


# ----------------------------------------------------------------------------------------
# the page
# ----------------------------------------------------------------------------------------
def sh(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except OSError:
        return ""


def machine() -> str:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor()
    return f"{os.cpu_count()} cores (nproc {sh(['nproc']) or '?'}), {cpu}, {platform.platform()}"


def f3(x, unit="", nd=3) -> str:
    return "n/a" if x is None else f"{x:.{nd}g}{unit}"


def write_page(args, info, res, figs) -> None:
    head = sh(["git", "rev-parse", "--short", "HEAD"]) or "unknown"
    used = sorted({info[n].get("commit", "")[:7] or "unknown" for n in SCENARIOS})
    tree = any(info[n].get("tree") for n in SCENARIOS)
    dates = sorted(info[n].get("date", "?") for n in SCENARIOS)
    now = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    L = []
    w = L.append
    w("# pmpar against the paper: wall under blast, indenters, epoxy plate\n")
    w("Generated by `docs/make_results.py` — do not edit by hand; rerun it.")
    if args.quick:
        w(
            "\n**QUICK SMOKE RUN (`--quick`): coarse lattices, short walls. The numbers below "
            "mean nothing.**"
        )
    w("")
    w(f"* date: runs {dates[0]} to {dates[-1]}; page written {now}")
    w(
        "* commit: "
        + ", ".join(f"`{c}`" for c in used)
        + (" plus the uncommitted working tree (`--source tree`)" if tree else "")
        + (f" (HEAD is now `{head}`)" if used != [head] else "")
    )
    w(f"* machine: {machine()}")
    w(f"* MPI ranks: {args.ranks} (`mpirun -n {args.ranks} python -m pmpar run DECK --quiet`)")
    w(f"* scratch directory of the runs: `{args.workdir}` (not kept in the repository)")
    if tree:
        w("* code and decks: the working tree as it was (`--source tree`)")
    else:
        w(
            "* code and decks: a clean `git archive` copy of that commit in the scratch "
            "directory (`--source head`, the default), so that other people's uncommitted "
            "edits of the working tree do not enter the runs"
        )
    w(
        "* paper: Wang, Al-Ostaz, Cheng & Mantena, *Particle Modeling for Blasting Simulations* "
        "(`/work/shared/reference/pm-blasting-paper.txt`)\n"
    )
    w("## The runs\n")
    w(
        "| scenario | deck | `--set` | particles | r0 [mm] | dt [s] | steps | simulated [ms] "
        "| wall time [s] | load avg. before/after |"
    )
    w("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    total = 0.0
    for name in SCENARIOS:
        sz = res[name]["sizes"]
        sets = " ".join(f"`{s}`" for s in info[name]["sets"]) or "(none)"
        total += info[name]["wall_s"]
        la = "/".join(f"{x:.1f}" for x in info[name].get("loadavg", [])) or "?"
        w(
            f"| {LABEL[name]} | `jobs/{name}.toml` | {sets} | {sz['n']} | {sz['r0'] * 1e3:g} | "
            f"{sz['dt']:.4g} | {sz['steps']} | {sz['t_end'] * 1e3:.4g} | "
            f"{info[name]['wall_s']:.1f} | {la} |"
        )
    w(
        f"\nTotal wall time of the runs: {total:.0f} s ({total / 60:.1f} min). Wall time is "
        "that of the whole `mpirun` (start-up, numba compilation from cache, output). The walls' "
        "`output.every` is chosen from a one-step dry run so that a frame falls on the paper's "
        f"t = 0.296 ms; they run to {WALL_T_END * 1e3:g} ms instead of the decks' 0.6 ms (at "
        "0.6 ms the displacements are still growing; longer runs are the 3D walls' task, "
        "issue 13). The indenters record their observables every 10 "
        "steps (`run.thermo_every=10`, 1.2 µs) because the contact load chatters on a scale of "
        "tens of µs. "
        "No physics key of any deck was changed. 'load avg.' is the machine's 1-minute load "
        f"average before and after each run: above {args.ranks}, other jobs shared the "
        f"{os.cpu_count()} cores and the wall times are longer than on an idle machine.\n"
    )

    # ---------------------------------------------------------------- walls
    h, rf, r9 = (res[n] for n in WALLS)
    w("## 1. Wall under blast (paper: Figs. 6–9)\n")
    w(
        "**The paper's method is 3D: the 3D wall strips (f.c.c., periodic along the width) "
        "are on [results_wall3d.md](results_wall3d.md)** (`docs/make_wall3d_results.py`). "
        "The 2D cross-sections below stay as quick examples.\n"
    )
    w(
        "2D vertical cross-section, 0.30 m of concrete, 1.20 m high, fixed top and bottom, "
        "Eq. 21 with P0 = 4 kpsi and td = 25 ms on the left face; the retrofits add three 2 cm "
        "layers on the back (right) face. Colour: fracture density (Eq. 20). Red dashed line: "
        "the debris monitor plane (x = 0.32 m, or 0.38 m with a retrofit).\n"
    )
    w(f"![walls at 0.296 ms](results/{figs['wall_296'].name})\n")
    w(f"![walls at {WALL_T_MID * 1e3:g} ms](results/{figs['wall_mid'].name})\n")
    w(f"![walls at the end](results/{figs['wall_end'].name})\n")
    w(f"![wall histories](results/{figs['wall_hist'].name})\n")
    w(
        "| | homogeneous | retrofit (3,5)/(5,10)/(7,14) | retrofit Fig. 9 order "
        "(7,14)/(3,5)/(5,10) |"
    )
    w("|---|---:|---:|---:|")

    def row(label, fmt):
        w(f"| {label} | " + " | ".join(fmt(res[n]) for n in WALLS) + " |")

    T = h["sizes"]["t_end"] * 1e3
    row(
        "max x displacement of the right mid-point [mm] (at t [ms])",
        lambda r: f"{r['ux_max'] * 1e3:.2f} ({r['t_ux_max'] * 1e3:.2f})",
    )
    row(f"x displacement at the end, t = {T:.2f} ms [mm]", lambda r: f"{r['ux_end'] * 1e3:.2f}")
    row("x displacement at t = 0.296 ms [mm]", lambda r: f"{r['ux_296'] * 1e3:.3f}")
    row(
        f"x displacement at t = {WALL_T_MID * 1e3:g} ms [mm]",
        lambda r: f"{r['ux_mid'] * 1e3:.2f}",
    )
    row("x speed of the right mid-point at the end [m/s]", lambda r: f"{r['v_probe_end']:.1f}")
    row(
        "probe particle free (lost its last bond) at t [ms]",
        lambda r: "never" if r["probe_detach"] is None else f"{r['probe_detach'] * 1e3:.3f}",
    )
    row(
        "debris monitor at the end: mass [g per slice] / particles",
        lambda r: f"{r['debris_mass'] * 1e3:.1f} / {r['debris_count']}",
    )
    row(
        "... of which concrete [g per slice] / particles",
        lambda r: f"{r['debris_concrete_mass'] * 1e3:.1f} / {r['debris_concrete_count']}",
    )
    row(
        f"concrete particles beyond the monitor plane at {WALL_T_MID * 1e3:g} ms",
        lambda r: f"{r['debris_concrete_mid']}",
    )
    row(
        f"concrete outside the retrofit layers at {WALL_T_MID * 1e3:g} ms / at the end "
        "(homogeneous: beyond the plane)",
        lambda r: f"{r['escaped_mid']} / {r['escaped_end']}",
    )
    row(
        "... of which concrete from the back half (x0 >= 0.15 m) / from the front half",
        lambda r: f"{r['debris_back_count']} / {r['debris_front_count']}",
    )
    mon_layers = any(res[nm]["debris_count"] > res[nm]["debris_concrete_count"] for nm in WALLS[1:])
    row(
        "... of which retrofit-layer particles (the layers bulging past the plane)"
        if mon_layers
        else "retrofit-layer particles beyond the plane (bulging layers; not counted as debris)",
        lambda r: f"{r['debris_layer_count']}",
    )
    row("broken bonds at 0.296 ms / at the end", lambda r: f"{r['broken_296']} / {r['broken_end']}")
    row(
        "concrete-concrete bonds broken at the end [%] (95 % of the final count reached at [ms])",
        lambda r: f"{r['concrete_broken_share'] * 100:.1f} ({r['t_broken_95'] * 1e3:.2f})",
    )
    row(
        "concrete with fracture density > 0.25 at 0.296 ms: front half / back half [%]",
        lambda r: f"{r['damaged_296_front'] * 100:.0f} / {r['damaged_296_back'] * 100:.0f}",
    )
    row(
        "largest fracture density in the retrofit layers at the end",
        lambda r: "-" if not np.isfinite(r["layer_fd_max"]) else f"{r['layer_fd_max']:.2f}",
    )
    row(
        "face area still loaded at 0.296 ms / at the end [%] (below 10 % from [ms])",
        lambda r: (
            f"{r['attached_296'] * 100:.1f} / {r['attached_end'] * 100:.1f} "
            + (
                f"({r['t_attached_10'] * 1e3:.2f})"
                if np.isfinite(r["t_attached_10"])
                else "(never)"
            )
        ),
    )
    row(
        "blast impulse delivered / impulse of Eq. 21 on the intact face [%]",
        lambda r: f"{r['impulse'] / r['impulse_full'] * 100:.1f}",
    )
    row("mean x speed of the concrete at the end [m/s]", lambda r: f"{r['v_concrete']:.1f}")
    row(
        "kinetic energy at the end [J per slice] (external work done after the 10 % time)",
        lambda r: (
            f"{r['ke_end']:.3g} "
            + (f"({r['wext_after_10']:.3g})" if np.isfinite(r["wext_after_10"]) else "(-)")
        ),
    )
    row(
        "particles faster than 1 km/s at the end (their share of the kinetic energy)",
        lambda r: f"{r['n_fast']} ({r['ke_fast_share'] * 100:.0f} %)",
    )
    row("fastest particle at the end [m/s]", lambda r: f"{r['v_max']:.0f}")
    row(
        "energy balance at the end (largest) [% of the work done]",
        fmt_ledger,
    )
    slice_ = h["sizes"]["thickness"]
    w(
        f"\nMasses are per slice of thickness lattice.thickness = r0 = {slice_ * 1e3:g} mm "
        f"(multiply by 1 m / {slice_:g} m = {1 / slice_:g} for a metre of wall). The maximum "
        "displacement is the largest x displacement within the simulated time; where it is "
        "reached at the end of the run the wall is still moving. Contact between unbonded "
        f"particles: {h['contact']}.\n"
    )
    w("What the runs show:\n")
    back_first = h["damaged_296_back"] > h["damaged_296_front"]
    w(
        f"* **Damage at 0.296 ms (Fig. 7 time).** The homogeneous wall has {h['broken_296']} "
        f"broken bonds ({rf['broken_296']} and {r9['broken_296']} with the retrofits); "
        f"{h['damaged_296_front'] * 100:.0f} % of the front half and "
        f"{h['damaged_296_back'] * 100:.0f} % of the back half of the concrete have lost more "
        "than a quarter of their bonds"
        + (
            ": the back is hit hardest, where the compressive pulse reflects from the free "
            "back face as tension (spall). The 4 kpsi (27.6 MPa) pulse is ~9 times the 3 MPa "
            "tensile strength of the lab-calibrated concrete (docs/materials.md)."
            if back_first
            else ", the loaded side most."
        )
        + " The retrofit layers are intact at that time."
    )
    w(
        f"* **The concrete ends as rubble.** By {h['t_broken_95'] * 1e3:.2f} ms (homogeneous) "
        "95 % of the final broken-bond count is reached, and at the end "
        f"{h['concrete_broken_share'] * 100:.0f} % / {rf['concrete_broken_share'] * 100:.0f} % "
        f"/ {r9['concrete_broken_share'] * 100:.0f} % of all concrete-concrete bonds are "
        "broken: the concrete is ground down to single particles (fracture density 1 "
        "nearly everywhere in the end picture), far finer than the fragments of the paper's "
        "Fig. 7. The lab-calibrated concrete crushes at f_c = 30 MPa, which the 27.6 MPa "
        "pulse nearly reaches (with the decks' earlier one-bond constants the lattice's f_c "
        "was 65 MPa and it cracked first at the back), softens in tension only after "
        "3 MPa and has no friction or cohesion once broken; with that and the 5 mm "
        "resolution the lattice shatters completely."
    )
    pushed = all(res[nm]["attached_end"] > 0.99 for nm in WALLS)
    if pushed:
        w(
            "* **The blast keeps pushing.** The pressure acts on the exposed surface as it "
            "evolves: along every lattice line of the face, whatever particle is nearest the "
            "charge, bonded or loose, carries the line's share (docs/deck.md). Every line keeps "
            "a front, so the walls receive "
            f"{h['impulse'] / h['impulse_full'] * 100:.0f} / "
            f"{rf['impulse'] / rf['impulse_full'] * 100:.0f} / "
            f"{r9['impulse'] / r9['impulse_full'] * 100:.0f} % of the impulse of Eq. 21 over the "
            "run, through the rubble; the front grains push the rubble behind them, which "
            "pushes what is left of the wall and the layers. Up to commit c1dcabc the load "
            "stopped once the face particles had lost their bonds, and the walls received "
            "about 13 % of it."
        )
    else:
        w(
            "* **The blast load switches itself off.** Less than 10 % of the face is loaded "
            f"from {h['t_attached_10'] * 1e3:.2f} ms on (homogeneous), and the walls receive "
            f"only {h['impulse'] / h['impulse_full'] * 100:.0f} / "
            f"{rf['impulse'] / rf['impulse_full'] * 100:.0f} / "
            f"{r9['impulse'] / r9['impulse_full'] * 100:.0f} % of the impulse of Eq. 21."
        )
    probe = (
        f"the probe particle is loose from {h['probe_detach'] * 1e3:.2f} ms on"
        if h["probe_detach"] is not None
        else "the probe particle keeps a bond"
    )
    w(
        "* **Homogeneous wall: blown out.** The rubble moves away as a whole (mean x speed "
        f"{h['v_concrete']:.0f} m/s at the end); {probe} and moves at {h['v_probe_end']:.0f} "
        f"m/s, so its {h['ux_end'] * 1e3:.0f} mm at {T:.2g} ms is the flight of rubble, not a "
        f"deflection. {h['debris_concrete_count']} concrete particles "
        f"({h['debris_concrete_mass'] * 1e3:.0f} g per slice, "
        f"{h['debris_concrete_count'] / h['wall_particles'] * 100:.0f} % of the wall) are "
        f"beyond the plane x = {h['xmon']:g} m at the end, {h['debris_back_count']} of them "
        "from the back half: debris flow into the protected area, as in the paper's "
        "Fig. 7(a)."
    )
    tm = WALL_T_MID * 1e3

    def layers(r, label):
        if r["layer_broken"] == 0:
            return f"in the {label} wall no bond inside the layers breaks"
        nb, nt = r["layer_broken_ends"]
        return (
            f"in the {label} wall {r['layer_broken']} bonds inside the layers break (the first "
            f"at {r['layer_broken_first'] * 1e3:.2f} ms), {nb} of them within 0.1 m of the "
            f"bottom and {nt} within 0.1 m of the top anchorage"
        )

    torn = [nm for nm in WALLS[1:] if res[nm]["layer_broken"] > 0]
    held = [nm for nm in WALLS[1:] if res[nm]["layer_broken"] == 0]
    counts_layers = any(
        res[nm]["debris_count"] > res[nm]["debris_concrete_count"] for nm in WALLS[1:]
    )
    w(
        "* **Retrofit walls: the layers catch the rubble** (the paper's Fig. 7(b) shows no "
        "fragments behind the retrofit wall). The concrete-layer interface breaks like "
        f"concrete ({rf['interface_broken']} and {r9['interface_broken']} interface bonds "
        "broken); pushed by the rubble, the layers bulge like a membrane between the "
        f"fixed ends, and the rubble fills the bulge. Concrete that has got out past the "
        f"layers: {rf['escaped_mid']} and {r9['escaped_mid']} particles at {tm:g} ms, "
        f"{rf['escaped_end']} and {r9['escaped_end']} at the end ({T:.2g} ms), against "
        f"{h['debris_concrete_mid']} and {h['debris_concrete_count']} beyond x = "
        f"{h['xmon']:g} m for the bare wall. The monitor plane x = {rf['xmon']:g} m, being "
        "fixed, also counts the rubble inside the bulge ("
        f"{rf['debris_concrete_count']} and {r9['debris_concrete_count']} concrete particles "
        "at the end): those are behind the layers, not in the protected area. "
        f"{layers(rf, 'paper-order').capitalize()}; {layers(r9, 'Fig. 9-order')}."
        + (
            " A layer torn off an anchorage hangs from its other end (end picture: "
            + " and ".join(LABEL[nm] for nm in torn)
            + ") and no longer closes the wall there; by the end of the run "
            + " and ".join(str(res[nm]["escaped_end"]) for nm in torn)
            + " concrete particles have got out past it."
            if torn
            else ""
        )
        + (
            f" The monitor's totals ({rf['debris_count']} and {r9['debris_count']} particles) "
            f"include the layers themselves ({rf['debris_layer_count']} and "
            f"{r9['debris_layer_count']}), whose bulge has crossed the plane: the monitor "
            "counts every particle beyond it, debris or not."
            if counts_layers
            else ""
        )
    )

    def course(r, label):
        if r["t_ux_max"] < 0.95 * r["sizes"]["t_end"]:
            return (
                f"the {label} mid-point reaches its largest displacement, "
                f"{r['ux_max'] * 1e3:.0f} mm, at {r['t_ux_max'] * 1e3:.2f} ms and then springs "
                f"back ({r['ux_end'] * 1e3:.0f} mm at the end)"
            )
        return (
            f"the {label} mid-point is still moving outwards at {r['v_probe_end']:.0f} m/s at "
            f"the end ({r['ux_end'] * 1e3:.0f} mm; no maximum within the run)"
        )

    w(
        f"* **Right mid-point displacement (Figs. 8–9).** At {tm:g} ms: "
        f"{h['ux_mid'] * 1e3:.0f} mm without retrofit, {rf['ux_mid'] * 1e3:.0f} mm with the "
        f"paper's layer order, {r9['ux_mid'] * 1e3:.0f} mm with the Fig. 9 order. After that "
        f"the homogeneous rubble keeps flying ({h['ux_end'] * 1e3:.0f} mm at {T:.2g} ms), "
        f"{course(rf, 'paper-order')}, and {course(r9, 'Fig. 9-order')}. So the retrofit "
        "keeps the displacement smaller, as in the paper's Fig. 8, "
        + ("by a large margin only where the layers hold; " if torn else "and the layers hold; ")
        + (
            "the two layer orders differ clearly, as the paper says of its Figs. 8(b) and 9 "
            if abs(rf["ux_max"] - r9["ux_max"]) > 0.1 * max(rf["ux_max"], r9["ux_max"])
            else "the two layer orders barely differ within the run "
            f"({rf['ux_max'] * 1e3:.1f} and {r9['ux_max'] * 1e3:.1f} mm), unlike the paper's "
            "Figs. 8(b) and 9 "
        )
        + "(with one run of each, at one resolution, no claim about an optimum can be made)."
    )
    first = [
        float(r["debris_t"][np.argmax(r["debris_mass_series"] > 0)])
        for r in (h, rf, r9)
        if np.any(r["debris_mass_series"] > 0)
    ]
    if first:
        w(
            f"* Nothing crosses a monitor plane before {min(first) * 1e3:.2f} ms, so at the "
            "paper's 0.296 ms no wall has thrown anything into the protected area yet."
        )
    w(
        "* **Energy.** At the end the balance is "
        + " / ".join(f"{r['ledger']['end']:+.2f} %" for r in (h, rf, r9))
        + " of the work done (homogeneous / retrofit / Fig. 9 order), all three walls at the "
        "concrete's step (the retrofit walls take the body's, `dt_from = \"body\"`, 3.3 times "
        "the lattice bound's). It grows as the rubble flies and is a time-step error, not "
        "bookkeeping: it falls at least as fast as dt^4, while the probe's displacement at "
        "2 ms moves by at most 1.5 % and the broken bonds by 0.1 % (docs/deck.md, "
        '"The step from the body"; at 1 ms the Fig. 9 order\'s probe moved by 4.6 % when the '
        "step was changed from the lattice bound's to the body's)."
    )
    w("")

    # ---------------------------------------------------------------- indenters
    w("## 2. Rigid indenter on nylon-6,6 and vinyl ester plates (paper: Figs. 4–5)\n")
    w(
        "**The validation of Figs. 4-5 is the 3D falling-dart rig:** "
        "[results_dart3d.md](results_dart3d.md) (jobs/nylon_dart3d.toml, "
        "jobs/vinylester_dart3d.toml: a clamped 3D plate, a heavy crosshead, handbook "
        "materials). The 2D slices below are kept as quick examples of the indenter; "
        "they are not the test."
        "\n"
    )
    w(
        "2D slice (thickness r0) of a 6 mm plate on two supports 76 mm apart, struck at "
        "mid-span by a rigid 12.7 mm tup whose slice mass gives the paper's impact energy. "
        f"Load and energy are scaled to the 100 mm wide plate by 0.1 m / r0 = "
        f"{res['nylon_indenter']['scale']:g}. No gravity. The load is the contact force of "
        f"the particles on the tup; 'smoothed' = {LOAD_WINDOW * 1e3:g} ms moving average.\n"
    )
    w(f"![indenter curves](results/{figs['ind_curves'].name})\n")
    w(f"![indenter plates](results/{figs['ind_bodies'].name})\n")
    w(
        "| quantity | nylon-6,6: paper measured | paper PM | **pmpar** | vinyl ester: paper "
        "measured | paper PM | **pmpar** |"
    )
    w("|---|---:|---:|---:|---:|---:|---:|")
    n, v = res["nylon_indenter"], res["vinylester_indenter"]
    pn, pv = PAPER["nylon_indenter"], PAPER["vinylester_indenter"]

    def irow(label, key, unit, fmt):
        w(
            f"| {label} | {pn[key][0]} {unit} | {pn[key][1]} {unit} | **{fmt(n)}** | "
            f"{pv[key][0]} {unit} | {pv[key][1]} {unit} | **{fmt(v)}** |"
        )

    irow(
        "peak-load time, smoothed load [raw maximum]",
        "t_peak",
        "ms",
        lambda r: f"{r['smooth_peak'][1] * 1e3:.2f} ms [{r['raw_peak'][1] * 1e3:.2f} ms]",
    )
    irow(
        "deflection at peak load, smoothed [raw]",
        "d_peak",
        "mm",
        lambda r: f"{r['smooth_peak'][2] * 1e3:.2f} mm [{r['raw_peak'][2] * 1e3:.2f} mm]",
    )
    irow(
        "impact energy = max of tup_energy [at the end]",
        "energy",
        "J",
        lambda r: f"{r['e_max'][0]:.2f} J [{r['e_end']:.2f} J]",
    )
    w("")
    w("| more pmpar numbers | nylon-6,6 | vinyl ester |")
    w("|---|---:|---:|")

    def mrow(label, fmt):
        w(f"| {label} | {fmt(n)} | {fmt(v)} |")

    mrow(
        "peak load, smoothed [raw] (N, whole plate)",
        lambda r: f"{r['smooth_peak'][0]:.0f} [{r['raw_peak'][0]:.0f}]",
    )
    mrow(
        "largest deflection (at t)",
        lambda r: f"{r['d_max'][0] * 1e3:.2f} mm ({r['d_max'][1] * 1e3:.2f} ms)",
    )
    mrow(
        "tup_energy maximum (at t)",
        lambda r: f"{r['e_max'][0]:.3f} J ({r['e_max'][1] * 1e3:.2f} ms)",
    )
    mrow(
        "impact energy 1/2 M v0^2 of the deck (M whole tup)",
        lambda r: f"{r['E0']:.3f} J ({r['M']:.4g} kg, {r['v0']} m/s)",
    )
    mrow("tup speed at the end (negative = rebounding up)", lambda r: f"{r['v_end']:.2f} m/s")
    mrow("energy left in the plate at the end", lambda r: f"{r['e_end']:.3f} J")
    mrow(
        "share of the time in contact up to the largest deflection",
        lambda r: f"{r['contact_share'] * 100:.0f} %",
    )
    mrow("last contact at", lambda r: f3(r["lost_contact"] and r["lost_contact"] * 1e3, " ms"))
    mrow("broken bonds", lambda r: f"{r['broken']}")
    mrow("energy balance at the end (largest) [% of the work done]", fmt_ledger)
    mrow(
        "beam estimate: k = 48 E_lat I / L^3, E_lat = (2/sqrt 3) E",
        lambda r: f"{r['k_beam'] / 1e3:.0f} kN/m",
    )
    mrow(
        "beam estimate: deflection sqrt(2 E0 / k), quarter period (pi/2) sqrt(M/k)",
        lambda r: f"{r['d_beam'] * 1e3:.2f} mm, {r['t_beam'] * 1e3:.2f} ms",
    )
    w(
        "\n'Impact energy' here is the indenter's kinetic energy lost, `tup_energy`, at its "
        "maximum (the instant the tup stops, at the largest deflection); the value at the end "
        "is what the plate keeps after the tup has rebounded. The maximum equals 1/2 M v0^2 "
        "because the tup comes to rest; the decks chose M so that this is the paper's 1.2 J "
        "and 0.7 J, so agreement there is by construction, not a result.\n"
    )
    w("What the runs show:\n")
    w(
        f"* **The indenter does touch and is stopped by the plate**: first contact at "
        f"t = {f3(n['first_contact'] and n['first_contact'] * 1e3, ' ms')} (it starts touching "
        f"the top row), largest deflection {n['d_max'][0] * 1e3:.2f} mm at "
        f"{n['d_max'][1] * 1e3:.2f} ms (nylon) and {v['d_max'][0] * 1e3:.2f} mm at "
        f"{v['d_max'][1] * 1e3:.2f} ms (vinyl ester), then the tup rebounds "
        f"({n['v_end']:.2f} and {v['v_end']:.2f} m/s at the end). The motion is that of an "
        "elastic beam: the simple-beam estimate in the table is off by "
        + " and ".join(
            f"{(r['d_max'][0] / r['d_beam'] - 1) * 100:+.0f} % in deflection, "
            f"{(r['d_max'][1] / r['t_beam'] - 1) * 100:+.0f} % in time ({LABEL[nm]})"
            for nm, r in (("nylon_indenter", n), ("vinylester_indenter", v))
        )
        + "."
    )
    w(
        f"* **Timing is close, deflection is not.** The smoothed load peaks at "
        f"{n['smooth_peak'][1] * 1e3:.2f} ms (nylon; paper 1.70 / 1.66 ms) and "
        f"{v['smooth_peak'][1] * 1e3:.2f} ms (vinyl ester; paper 1.38 / 1.42 ms), but the "
        f"deflection there is {n['smooth_peak'][2] * 1e3:.2f} and {v['smooth_peak'][2] * 1e3:.2f}"
        f" mm against the paper's {pn['d_peak'][0]} and {pv['d_peak'][0]} mm measured: the "
        "pmpar plate is about "
        f"{(pn['d_peak'][0] / n['d_max'][0] / 1e3) ** 2:.1f} (nylon) and "
        f"{(pv['d_peak'][0] / v['d_max'][0] / 1e3) ** 2:.1f} (vinyl ester) times stiffer than "
        "the tested "
        "one (deflection^2 ratio at equal energy). The raw load maximum is a chatter spike and "
        "its time is not meaningful."
    )
    w(
        "* **The load chatters.** The tup loses and regains contact many times (contact only "
        f"{n['contact_share'] * 100:.0f} % and {v['contact_share'] * 100:.0f} % of the time up "
        "to the largest deflection), so the raw load is a train of spikes up to "
        f"{n['raw_peak'][0]:.0f} N; the paper also reports a fluctuating load with a similar "
        "character."
    )
    lifted = [LABEL[nm] for nm in INDENTERS if res[nm]["support_end"] == 0.0]
    w(
        (
            f"* **No fracture.** {n['broken']} (nylon) and {v['broken']} (vinyl ester) bonds "
            "break: the plates stay elastic, whereas the paper's Fig. 4 shows a fracture "
            "pattern in nylon-6,6. "
            if n["broken"] == 0 and v["broken"] == 0
            else f"* **Fracture.** {n['broken']} (nylon) and {v['broken']} (vinyl ester) bonds "
            "break. "
        )
        + "The peak bending stress of the beam estimate, 3 P L / (2 b h^2) with the "
        f"smoothed peak load, is {n['stress'] / 1e6:.0f} MPa (nylon) and "
        f"{v['stress'] / 1e6:.0f} MPa (vinyl ester), against bond-level strengths "
        f"E (r_t - 1) of {n['strength'] / 1e6:.0f} and {v['strength'] / 1e6:.0f} MPa in the "
        f"decks. The energy left in the plate at the end ({n['e_end']:.2f} J, "
        f"{v['e_end']:.2f} J) is vibration and rigid motion"
        + (
            f" (no gravity: after the rebound the {' and '.join(lifted)} plate has lifted off "
            "the supports, whose force is zero at the end)"
            if lifted
            else ""
        )
        + (", not damage." if n["broken"] == 0 and v["broken"] == 0 else ".")
    )
    w("")

    # ---------------------------------------------------------------- epoxy
    e = res["epoxy_holes"]
    pieces = e["pieces"]
    sizes = [int(k) for k in pieces if k >= 100]
    big_pieces = len(sizes)
    loose = int(np.count_nonzero(pieces < 100))
    w("## 3. Epoxy plate with holes in tension (paper: Fig. 3)\n")
    w(
        "8.25 cm x 33.02 cm plate, 12 holes (r = 4 mm, placed at random with seed 7), both ends "
        "pulled apart at 2 m/s each. Left and middle: the body at an intermediate frame (about "
        "half of the final broken bonds) and at the end, coloured by fracture density; right: "
        "every broken bond at its initial position, coloured by the time it broke.\n"
    )
    w(f"![epoxy cracks](results/{figs['epoxy'].name})\n")
    w(
        f"First bond broken at {f3(e['first_break'] and e['first_break'] * 1e3, ' ms')}, "
        f"{e['broken_mid']} broken bonds at {e['t_mid'] * 1e3:.2f} ms, {e['broken']} at the end "
        f"({e['sizes']['t_end'] * 1e3:.2f} ms). At the end the plate is in {big_pieces} "
        f"pieces of 100 particles or more (sizes {', '.join(str(k) for k in sizes)}) and "
        f"{loose} smaller bits (single particles and small flakes torn from the crack "
        "faces). The cracks run from hole to hole, roughly normal to the pull: the same kind "
        "of random hole-to-hole pattern as the paper's Fig. 3. The paper's hole layout is not "
        "given, so the two patterns can only be compared in character, not crack by crack. "
        f"{e['grip_bonds']} of the broken bonds lie within 1 cm of the ends, next to the rows "
        "held at the grip velocity: cracks along the rigid grips, an artefact of the "
        "loading (the experiment's grips are not modelled). Energy balance at the end "
        f"(largest over the run): {fmt_ledger(e)} % of the work done by the grips: the "
        "time step's error of bonds that snap inside a step, most of it when the plate "
        "breaks (measured once, at 2026-12-18's deck: +0.41 % at dt_safety 0.5, +0.08 % "
        "at 0.25).\n"
    )

    # ---------------------------------------------------------------- discussion
    contact_on = h["contact"].startswith("on")
    sw = res.get("sweep")
    if sw:
        w("## 4. Retrofit design: the three layer materials in all six orders\n")
        w(
            "`pmpar sweep jobs/sweep_retrofit_order.toml` on "
            f"{args.ranks} ranks: the wall of section 1 with the layers (3,5), (5,10), (7,14) "
            f"(the materials of `jobs/wall_retrofit.toml`) in every order, each case run to "
            f"{sw['t_end'] * 1e3:g} ms ({sw['wall']:.0f} s for all six). Ranked by the largest "
            "displacement of the right mid-point (smaller is better); the debris columns count "
            "concrete beyond the monitor plane, including rubble held inside a bulging layer. "
            "Cases are named by the materials from the concrete outwards.\n"
        )
        w(f"![sweep ranking](results/{sw['fig'].name})\n")
        w(sw["table"])
        w(
            f"The six orders span {100 * sw['spread']:.1f} % in the metric. The time step alone "
            "moved a retrofit wall's probe at 1 ms by up to 4.6 % (the lattice bound's step "
            'against the body\'s, docs/deck.md "The step from the body"), so orders closer than '
            "a few per cent are not told apart by this sweep: one run each, at one resolution "
            "and one step.\n"
        )
    w("## Where pmpar agrees with the paper, where it does not, and why\n")
    w("Agrees (qualitatively):\n")
    held_mid = all(res[nm]["escaped_end"] < 0.1 * max(h["escaped_end"], 1) for nm in WALLS[1:])
    w(
        "* Blast: the concrete is fragmented (Fig. 7); "
        + (
            "without retrofit the broken wall is thrown into the protected area "
            f"({h['escaped_end']} concrete particles beyond the plane at the end), while the "
            "retrofit layers keep the rubble behind them ("
            + " and ".join(str(res[nm]["escaped_end"]) for nm in WALLS[1:])
            + " particles outside at the end; Fig. 7)"
            + (
                "; the "
                + " and the ".join(LABEL[nm] for nm in held)
                + " holds to the end, and its mid-point stops at "
                + " and ".join(f"{res[nm]['ux_max'] * 1e3:.0f} mm" for nm in held)
                + f" while the bare wall's rubble flies on ({h['ux_end'] * 1e3:.0f} mm at "
                f"{h['sizes']['t_end'] * 1e3:.2g} ms): a much smaller maximum displacement, "
                "as in Fig. 8"
                if held
                else ""
            )
            if held_mid and h["escaped_end"] > 0
            else "the debris behind bare and retrofit walls is compared in section 1"
        )
        + (
            "; the two layer orders give different right mid-point displacements (Figs. 8–9)."
            if abs(res["wall_retrofit"]["ux_max"] - res["wall_retrofit_fig9"]["ux_max"])
            > 0.1 * max(res["wall_retrofit"]["ux_max"], res["wall_retrofit_fig9"]["ux_max"])
            else "."
        )
    )
    w(
        "* Indenters: the time of the smoothed load peak and of the largest deflection, "
        f"{n['smooth_peak'][1] * 1e3:.2f} / {n['d_max'][1] * 1e3:.2f} ms for nylon-6,6 and "
        f"{v['smooth_peak'][1] * 1e3:.2f} / {v['d_max'][1] * 1e3:.2f} ms for vinyl ester, "
        "against the paper's 1.70 / 1.66 ms and 1.38 / 1.42 ms (measured / PM peak-load times); "
        "the load fluctuates as in the paper; the impact energy equals the paper's by "
        "construction of the decks."
    )
    w("* Epoxy: cracks link the holes and cut across the plate in tension (Fig. 3).\n")
    w("Does not agree:\n")
    w(
        "* Indenters: the deflection at the (smoothed) peak load is "
        f"{n['smooth_peak'][2] * 1e3 / pn['d_peak'][0] * 100:.0f} % (nylon) and "
        f"{v['smooth_peak'][2] * 1e3 / pv['d_peak'][0] * 100:.0f} % (vinyl ester) of the "
        "paper's measured value"
        + (", and the plates do not break." if n["broken"] == 0 and v["broken"] == 0 else ".")
    )
    w(
        "* Blast: the concrete is ground to single particles instead of fragments"
        + (
            "; the "
            + " and the ".join(LABEL[nm] for nm in torn)
            + " tears off an anchorage and is still moving outwards at the end"
            + (
                " (this is the layer order of the paper's Figs. 7(b) and 8(b))"
                if "wall_retrofit" in torn
                else ""
            )
            if torn
            else ""
        )
        + f"; within the first {WALL_T_MID * 1e3:g} ms the retrofit barely changes the right "
        "mid-point "
        f"displacement ({h['ux_mid'] * 1e3:.0f} / {rf['ux_mid'] * 1e3:.0f} / "
        f"{r9['ux_mid'] * 1e3:.0f} mm).\n"
    )
    w("Why:\n")
    w(
        "* **2D slice vs 3D plate.** The indenter runs are one lattice-thickness slice of a "
        "plate, i.e. a beam in plane strain with no transverse curvature, no local 3D contact "
        "and no cracks running across the width; the wall is a 2D cross-section of infinite "
        "width (a one-way slab). The paper's PM is 3D (f.c.c.)."
    )
    w(
        "* **Lattice modulus.** A 2D triangular lattice with bond stiffness S0 = E r0 at "
        "thickness r0 has Young's modulus (2/sqrt 3) E = 1.155 E; the decks' E is the lab fit "
        "that makes that the handbook modulus (docs/materials.md; the beam estimate above "
        "uses (2/sqrt 3) E)."
    )
    w(
        "* **Material constants come from handbook values** (fib Model Code 2010 for the "
        "concrete, Callister, a Derakane data sheet, polyurea/epoxy/GFRP literature) through "
        "the lab's fits (docs/materials.md), not from the paper's unpublished (p, q), G, H; the "
        "retrofit materials are only stand-ins that obey the paper's rule 'larger (p, q), "
        "larger E'. The indenter plates' geometry (span 76 mm, 6 mm thick, 100 mm wide, tup "
        "mass) is also assumed; the paper gives only the drop speeds and energies. The measured "
        f"deflections ({pn['d_peak'][0]} and {pv['d_peak'][0]} mm at {pn['energy'][0]} and "
        f"{pv['energy'][0]} J) imply a plate "
        f"{(pn['d_peak'][0] / n['d_max'][0] / 1e3) ** 2:.1f} and "
        f"{(pv['d_peak'][0] / v['d_max'][0] / 1e3) ** 2:.1f} times more compliant than the "
        "modelled one (a longer span, a thinner plate, a lower modulus, compliant supports); "
        "none of that was tuned."
    )
    w(
        "* **Concrete law.** The concrete is the softening law calibrated in the virtual lab "
        "to E 30 GPa, f_t 3 MPa, G_F 143 N/m and f_c 30 MPa (fib MC2010 C30/37; "
        "docs/materials.md); its softening branch is elastic (no damage variable), and the "
        "broken pieces have no friction or cohesion"
        + (", only contact repulsion" if contact_on else "")
        + ", so under a pressure ~9 times the tensile strength the lattice shatters completely."
    )
    w(
        "* **Contact.** The tup and supports push particles with K delta^2 (LAMMPS-type), "
        "K = 5 S0 / r0 by default. "
        + (
            f"Unbonded particles repel each other (contact {h['contact']}; it became the "
            "default in pmpar while this page was being made), so rubble pushes on the "
            "retrofit and does not pass through it. "
            if contact_on
            else "Unbonded particles do not touch: fragments pass through each other and "
            "through the retrofit. "
        )
        + "The chattering indenter contact is partly a property of a stiff, undamped contact "
        "on a lattice with no dissipation."
    )
    w(
        "* **No gravity**, no damping, no rate effects: the elastic energy never dissipates, "
        "and after the rebound nothing holds the plates on the supports"
        + (
            " (the "
            + " and ".join(LABEL[nm] for nm in INDENTERS if res[nm]["support_end"] == 0.0)
            + " plate has lifted off them at the end)."
            if any(res[nm]["support_end"] == 0.0 for nm in INDENTERS)
            else "."
        )
    )
    if not pushed:
        w(
            "* **Blast model.** The load stops when the face is ground up (below 10 % of the "
            f"face loaded from {h['t_attached_10'] * 1e3:.2f} ms on, homogeneous). The paper "
            "does not describe how it loads a fractured face."
        )
    else:
        w(
            "* **Blast model.** The paper does not describe how it loads a fractured face; "
            "pmpar keeps the pressure on whatever faces the charge (docs/deck.md), so the "
            "whole Eq. 21 impulse of 4 kpsi over the run is delivered. That is an enormous "
            "load for a 0.30 m wall: the rubble is thrown at tens of m/s within 2 ms."
        )
    w(
        "* **Anchorage.** The walls are 'fully fixed' by holding the bottom and top rows of "
        "particles (5 mm); the layers can tear off there. The paper does not describe its "
        "supports beyond 'fully fixed'."
    )
    w(
        f"* **Resolution and size.** r0 = {h['sizes']['r0'] * 1e3:g} mm for the walls "
        f"({round(0.30 / h['sizes']['r0']) + 1} particles through the 0.30 m, 5 across each "
        f"2 cm layer), {n['sizes']['r0'] * 1e3:g} mm for the plates "
        f"({math.floor(n['h'] / (n['sizes']['r0'] * math.sqrt(3) / 2) + 1e-9) + 1} rows through "
        f"{n['h'] * 1e3:g} mm), {e['sizes']['r0'] * 1e3:g} mm for the epoxy plate; the decks "
        "list the full sizes for a cluster. The paper's wall dimensions and resolution are not "
        "given (0.30 m x 1.20 m is the decks' assumption), nor is its simulated time span of "
        "Figs. 8–9."
    )
    w("")

    # ---------------------------------------------------------------- problems
    w("## Physics problems seen\n")
    probs = []
    if h["n_fast"] + rf["n_fast"] + r9["n_fast"] > 0:
        probs.append(
            "**The blast accelerates small fragments without limit.** A fragment of a few "
            "face particles that keep a bond between them counts as 'attached' and keeps "
            "receiving P(t) times its face area while it flies. At the end "
            f"{h['n_fast']} / {rf['n_fast']} / {r9['n_fast']} particles (homogeneous / "
            "retrofit / Fig. 9 order) move faster than 1 km/s (fastest "
            f"{max(h['v_max'], rf['v_max'], r9['v_max']):.0f} m/s) and carry "
            f"{h['ke_fast_share'] * 100:.0f} / {rf['ke_fast_share'] * 100:.0f} / "
            f"{r9['ke_fast_share'] * 100:.0f} % of the kinetic energy. The load should stop "
            "acting on particles that have left the face."
        )
    if not all(res[nm]["attached_end"] > 0.99 for nm in WALLS):
        probs.append(
            "**The blast load stops when the face is ground up.** Less than 10 % of the face "
            f"is loaded after {h['t_attached_10'] * 1e3:.2f} ms (homogeneous), and only "
            f"{h['impulse'] / h['impulse_full'] * 100:.0f} % of the impulse of Eq. 21 reaches "
            "the wall."
        )
    probs.append(
        f"**The concrete is pulverised**: {h['concrete_broken_share'] * 100:.0f} % of the "
        "concrete bonds are broken at the end (homogeneous), 95 % of them by "
        f"{h['t_broken_95'] * 1e3:.2f} ms. This is what the lab-calibrated concrete (3 MPa, "
        "143 N/m) does under a pressure ~9 times its tensile strength held for 25 ms, with "
        "no friction between the broken pieces; it is not validated against a wall test "
        "(the paper gives pictures, not measurements)."
    )
    if torn:
        probs.append(
            "**Retrofit layers tear off their anchorage**: "
            + "; ".join(
                f"{LABEL[nm]}: {res[nm]['layer_broken']} bonds inside the layers break, "
                f"{res[nm]['layer_broken_ends'][0]} near the bottom and "
                f"{res[nm]['layer_broken_ends'][1]} near the top held rows"
                for nm in torn
            )
            + ". The layer then hangs from its other end and the wall is open there; whether "
            "that is physical depends on how a real retrofit is anchored (here: two held rows "
            "of particles)."
        )
    if h["probe_detach"] is not None:
        probs.append(
            "**The homogeneous right mid-point probe follows a particle that comes loose** "
            f"(at {h['probe_detach'] * 1e3:.2f} ms), so Fig. 8(a)'s 'displacement' becomes the "
            "flight of rubble. A probe that followed the wall (e.g. the mean of the bonded "
            "particles near the point) would be more meaningful."
        )
    if counts_layers:
        probs.append(
            "**The debris monitor counts the retrofit layers** once they bulge past its plane "
            "(table above); debris should be counted by material or by fragment."
        )
    if any(res[nm]["debris_concrete_count"] > res[nm]["escaped_end"] for nm in WALLS[1:]):
        probs.append(
            "**The debris plane is fixed**: behind a retrofit it counts the rubble inside the "
            "bulging layers as debris ("
            + "; ".join(
                f"{LABEL[nm]}: {res[nm]['debris_concrete_count']} counted, "
                f"{res[nm]['escaped_end']} really outside"
                for nm in WALLS[1:]
                if res[nm]["debris_concrete_count"] > res[nm]["escaped_end"]
            )
            + " at the end). Debris should be what lies beyond the outer surface of the "
            "structure, or fragments no longer touching it."
        )
    if not contact_on:
        probs.append(
            "**No contact between unbonded particles**: face material passes through the wall "
            "and the retrofit layers; the monitor counts cannot be taken at face value."
        )
    if n["broken"] == 0 and v["broken"] == 0:
        probs.append(
            "**The indenter plates do not break** at the paper's energies with the handbook "
            "strengths, and they are stiffer than the tested plates (section 2)."
        )
    probs.append(
        f"**Epoxy grips**: {e['grip_bonds']} broken bonds lie within 1 cm of the rows held "
        "at the grip velocity (section 3)."
    )
    plot_src = SRC / "pmpar" / "io" / "plot.py"
    crops = plot_src.exists() and 'adjustable="datalim"' in plot_src.read_text()
    if crops:
        probs.append(
            "**Tool: `pmpar plot` crops tall bodies** (at the commit of these runs): for the "
            "0.3 m x 1.2 m walls and the epoxy plate it draws only part of the height "
            "(matplotlib: 'Ignoring fixed y limits to fulfill fixed data aspect with "
            "adjustable data limits'); the body pictures here are drawn by this script instead."
        )
    for i, text in enumerate(probs, 1):
        w(f"{i}. {text}")
    w("")
    PAGE.write_text("\n".join(L))


# ----------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ranks", type=int, default=2, help="MPI ranks per run (2)")
    ap.add_argument("--quick", action="store_true", help="coarse smoke run")
    ap.add_argument("--workdir", default="/tmp/pmpar-results", help="scratch directory")
    ap.add_argument("--mpirun", default="mpirun", help="MPI launcher command (mpirun)")
    ap.add_argument("--skip-runs", action="store_true", help="reuse the runs in --workdir")
    ap.add_argument(
        "--source",
        choices=("head", "tree"),
        default="head",
        help="run the code and decks of the committed HEAD (a git archive copy in --workdir; "
        "default) or of the working tree as it is",
    )
    args = ap.parse_args(argv)
    if args.ranks < 1:
        ap.error("--ranks must be >= 1")
    work = Path(args.workdir).resolve()
    if work == ROOT or ROOT in work.parents:
        ap.error("--workdir must be outside the repository")
    work.mkdir(parents=True, exist_ok=True)
    FIGDIR.mkdir(parents=True, exist_ok=True)
    global SRC, COMMIT
    commit = sh(["git", "rev-parse", "HEAD"])
    COMMIT = commit
    old = work / "runs.json"
    srcs = {v.get("src") for v in json.loads(old.read_text()).values()} if old.exists() else set()
    if args.skip_runs and len(srcs) == 1 and Path(next(iter(srcs))).is_dir():
        SRC = Path(next(iter(srcs)))  # analyse with the code the runs were made with
    elif args.source == "head":
        if not commit:
            ap.error("--source head needs a git checkout (use --source tree)")
        SRC = work / f"src-{commit[:12]}"
        if not (SRC / "pmpar" / "__init__.py").exists():
            # a clean copy of the committed code and decks: other people's uncommitted
            # edits of the working tree cannot change (or break) the runs
            tmp = work / f"src-{commit[:12]}.tmp"
            subprocess.run(["rm", "-rf", str(tmp)], check=True)
            tmp.mkdir()
            arch = subprocess.Popen(["git", "archive", commit], cwd=ROOT, stdout=subprocess.PIPE)
            subprocess.run(["tar", "-x", "-C", str(tmp)], stdin=arch.stdout, check=True)
            if arch.wait() != 0:
                sys.exit("make_results: git archive failed")
            tmp.rename(SRC)
    else:
        SRC = ROOT
    sys.path.insert(0, str(SRC))
    from pmpar.io.reader import open_run

    info = run_all(args, work)
    runs = {name: open_run(work / name) for name in SCENARIOS}
    try:
        res = {name: analyse_wall(runs[name]) for name in WALLS}
        res.update({name: analyse_indenter(runs[name], name) for name in INDENTERS})
        res["epoxy_holes"] = analyse_epoxy(runs["epoxy_holes"])
        res["sweep"] = run_sweep(args, work)
        end = min(res[nm]["sizes"]["t_end"] for nm in WALLS)
        figs = {
            "wall_296": fig_walls_bodies(
                runs,
                res,
                lambda r: r.frame_at(T_FIG7),
                "wall_t0296ms.png",
                "Walls at t = 0.296 ms (the paper's Fig. 7 time), coloured by fracture density",
                (-30.0, 420.0),
                6.0,
            ),
            "wall_mid": fig_walls_bodies(
                runs,
                res,
                lambda r: r.frame_at(WALL_T_MID),
                "wall_mid.png",
                f"Walls at t = {WALL_T_MID * 1e3:g} ms (nearest frame)",
                (-30.0, 680.0),
                5.0,
            ),
            "wall_end": fig_walls_bodies(
                runs,
                res,
                lambda r: r.frames - 1,
                "wall_end.png",
                f"Walls at the end of the run (t = {end * 1e3:.2f} ms): fragments and debris",
                (-30.0, 930.0),
                4.8,
            ),
            "wall_hist": fig_walls_histories(res),
            "ind_curves": fig_indenter_curves(res),
            "ind_bodies": fig_indenter_bodies(runs, res),
            "epoxy": fig_epoxy(runs["epoxy_holes"], res["epoxy_holes"]),
        }
        write_page(args, info, res, figs)
    finally:
        for r in runs.values():
            r.close()
    for p in figs.values():
        print(f"make_results: {p.relative_to(ROOT)} ({p.stat().st_size / 1e3:.0f} kB)")
    print(f"make_results: {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
