"""Run the three 3D wall strips and write docs/results_wall3d.md with its figures.

usage: python docs/make_wall3d_results.py [--ranks 2] [--workdir DIR] [--skip-runs]

Runs jobs/wall3d_homogeneous.toml, jobs/wall3d_retrofit.toml and
jobs/wall3d_retrofit_fig9.toml as written (their physics and default sizes;
``output.every`` and ``run.thermo_every`` set so that a frame falls on the
paper's t = 0.296 ms) under ``mpirun``, then reads the
runs and writes, beside the paper's claims for its Figs. 7-9: the picture at
t = 0.296 ms (a section through the strip's mid-plane and the back face,
coloured by fracture density), the right mid-point displacement histories
from the structure-following probe, debris beyond the structure's back
surface, the impulse delivered against Eq. 21 and the energy balance.
``--skip-runs`` reuses the runs in the work directory (their wall times are
kept in ``WORKDIR/runs.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from make_results import mpi_env  # (docs/: the same environment as the 2D results)

ROOT = Path(__file__).resolve().parents[1]
FIGDIR = ROOT / "docs" / "results"
PAGE = ROOT / "docs" / "results_wall3d.md"
DPI = 100
WALLS = ("wall3d_homogeneous", "wall3d_retrofit", "wall3d_retrofit_fig9")
LABEL = {
    "wall3d_homogeneous": "homogeneous concrete",
    "wall3d_retrofit": "retrofit (3,5)/(5,10)/(7,14)",
    "wall3d_retrofit_fig9": "retrofit, Fig. 9 order (7,14)/(3,5)/(5,10)",
}
COLOR = {"wall3d_homogeneous": "C3", "wall3d_retrofit": "C0", "wall3d_retrofit_fig9": "C2"}
T_FIG7 = 0.296e-3  # the paper's Fig. 7 time [s]


def frame_every(name: str) -> int:
    """Steps between frames so that the fourth falls on the paper's 0.296 ms (the deck's dt)."""
    from mpi4py import MPI

    from pmpar import deck as deckmod
    from pmpar.sim import Simulation

    sim = Simulation(deckmod.load(ROOT / "jobs" / f"{name}.toml"), MPI.COMM_SELF, log=None)
    return max(1, round(T_FIG7 / sim.dt / 4))


def run_walls(args, work: Path) -> dict:
    info_path = work / "runs.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {}
    for name in WALLS:
        if args.skip_runs and (work / name / "particles.h5").exists():
            continue
        every = frame_every(name)
        cmd = ["mpirun", "-n", str(args.ranks), sys.executable, "-m", "pmpar", "run"]
        cmd += [str(ROOT / "jobs" / f"{name}.toml"), "-o", str(work / name), "--overwrite"]
        cmd += ["--quiet", "--set", f"output.every={every}", "--set", f"run.thermo_every={every}"]
        print(f"make_wall3d_results: running {name} ...", flush=True)
        t0 = time.perf_counter()
        with open(work / f"{name}.log", "w") as f:
            p = subprocess.run(cmd, cwd=ROOT, env=mpi_env(), stdout=f, stderr=subprocess.STDOUT)
        if p.returncode != 0:
            sys.exit(f"make_wall3d_results: {name} failed; see {work / f'{name}.log'}")
        info[name] = {"wall_s": time.perf_counter() - t0, "ranks": args.ranks}
        info_path.write_text(json.dumps(info, indent=1))
    return info


def analyse(run) -> dict:
    """The numbers of one wall run."""
    from pmpar.loads.blast import impulse

    deck = run.deck
    bl = next(ld for ld in deck["load"] if ld["kind"] == "blast")
    P0, td = float(bl["P0"]), float(bl["td"])
    t, u = run.series("right_mid")
    _, count = run.series("right_mid_count")
    _, area = run.series("blast_loaded_area")
    _, jpos = run.series("blast_impulse_positive")
    _, total = run.series("total")
    _, bal = run.series("balance")
    _, work = run.series("external_work")
    _, broken = run.series("broken_bonds")
    _, m_conc = run.series("behind_mass")
    _, m_all = run.series("behind_all_mass")
    _, n_conc = run.series("behind_count")
    _, f_conc = run.series("behind_fragments")
    scale = np.maximum.accumulate(np.maximum(np.abs(work), abs(total[0])))
    rel = np.where(scale > 0, bal / np.where(scale > 0, scale, 1.0), 0.0)
    k7 = int(np.argmin(np.abs(t - T_FIG7)))
    a0 = float(area[0])
    return {
        "t": t,
        "u": u[:, 0],
        "count": count,
        "m_conc": m_conc,
        "m_all": m_all,
        "n_conc": n_conc,
        "f_conc": f_conc,
        "impulse": jpos,
        "impulse_eq21": a0 * impulse(t, P0, td),
        "balance_rel": rel,
        "broken": broken,
        "k7": k7,
        "area0": a0,
        "n": run.n_particles,
        "dt": float(run.dt),
        "steps": int(run.steps[-1]) if len(run.steps) else 0,
        "frame7": int(np.argmin(np.abs(run.times - T_FIG7))),
    }


def fig_bodies(runs, res) -> list[Path]:
    from pmpar.io.plot import body_view, plot_body

    out = []
    for name in WALLS:
        run, r = runs[name], res[name]
        k = r["frame7"]
        for tag, view in (
            ("section", body_view(run, section=f"z={0.5 * run.box[2]}")),
            ("back", body_view(run, face="x+")),
        ):
            p = FIGDIR / f"{name}_{tag}.png"
            plot_body(run, k, p, dpi=DPI, view=view)
            out.append(p)
    return out


def fig_histories(res) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5), dpi=DPI, layout="constrained")
    for name in WALLS:
        r = res[name]
        ms = r["t"] * 1e3
        c, lab = COLOR[name], LABEL[name]
        ax[0, 0].plot(ms, r["u"] * 1e3, color=c, label=lab)
        ax[0, 1].plot(ms, r["m_conc"], color=c, label=f"{lab}: concrete")
        ax[0, 1].plot(ms, r["m_all"], "--", color=c, label=f"{lab}: all materials")
        ax[1, 0].plot(ms, r["impulse"], color=c, label=f"{lab}: delivered (positive phase)")
        ax[1, 0].plot(ms, r["impulse_eq21"], ":", color="k")
        ax[1, 1].plot(ms, 100 * r["balance_rel"], color=c, label=lab)
    ax[0, 0].set(ylabel="right mid-point displacement x [mm]", title="Figs. 8-9: back face")
    ax[0, 1].set(ylabel="mass beyond the back surface [kg]", title="debris behind the structure")
    ax[1, 0].set(ylabel="impulse [N s]", title="impulse delivered; dotted: Eq. 21 x loaded area")
    ax[1, 1].set(ylabel="balance [% of the work done]", title="energy ledger")
    for a in ax.ravel():
        a.set_xlabel("time [ms]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    p = FIGDIR / "wall3d_histories.png"
    fig.savefig(p, dpi=DPI)
    plt.close(fig)
    return p


def _at(r, key, t):
    k = int(np.argmin(np.abs(r["t"] - t)))
    return float(r[key][k])


def write_page(info, runs, res, bodies, hist) -> None:
    h = res["wall3d_homogeneous"]
    end = float(min(r["t"][-1] for r in res.values()))
    L = []
    w = L.append
    w("# The wall under blast in 3D: results\n")
    w(
        "Generated by `docs/make_wall3d_results.py` from runs of `jobs/wall3d_*.toml` at "
        f"their default size ({platform.node()}, {os.cpu_count()} cores, "
        f"{info[WALLS[0]]['ranks']} MPI ranks). The decks are the paper's PM in 3D (f.c.c.): "
        "a strip of the wall, 0.30 m of concrete (plus three 2 cm retrofit layers), "
        "1.20 m high, fixed at the top and bottom, periodic along its width (15 close-packed "
        "layers, 12.2 r0 at r0 = 1 cm), the blast of Eq. 21 (P0 = 4 kpsi, td = 25 ms) on the "
        "left face as it erodes. Material constants and their sources are in each deck: "
        "the concrete is the softening law and the layers the Eq. 1 laws with the "
        "constants `pmpar lab --fit` finds on this FCC lattice for handbook targets "
        "(concrete: E 30 GPa, f_t 3 MPa, G_F 143 N/m, f_c 30 MPa, fib MC2010 C30/37; "
        "docs/materials.md). No constant was tuned to the paper's figures.\n"
    )
    w(
        'The decks take the step from the body (`run.dt_from = "body"`, docs/deck.md): '
        "`dt_safety` = 0.5 of the body's stability limit `2 / sqrt(lambda_max)`, "
        "`lambda_max` the largest eigenvalue of its `M^-1 K`, at t = 0 and followed as "
        "the wall deforms; the last column is the step the lattice bound "
        "would give (the Eq. 1 layers taken at 0.9 r0).\n"
    )
    w("| wall | particles | dt [s] | steps | wall time [s] | broken bonds at the end "
      "| dt of the lattice bound [s] |")  # fmt: skip
    w("|---|---|---|---|---|---|---|")
    for name in WALLS:
        r = res[name]
        lat = 0.5 * float(runs[name].parameters["dt_limit"])
        w(
            f"| {LABEL[name]} | {r['n']} | {r['dt']:.3g} | {r['steps']} | "
            f"{info[name]['wall_s']:.0f} | {int(r['broken'][-1])} | {lat:.3g} |"
        )
    w("\n## Fig. 7: the walls at t = 0.296 ms\n")
    w(
        "Each wall at the frame nearest 0.296 ms, coloured by fracture density (Eq. 20): "
        "a section through the strip's mid-plane (z = const, the blast from the left) and "
        "the back face seen from behind (x+).\n"
    )
    for name in WALLS:
        t7 = float(runs[name].times[res[name]["frame7"]])
        w(f"**{LABEL[name]}** (t = {t7 * 1e3:.3f} ms)\n")
        w(f"![{name} section](results/{name}_section.png)")
        w(f"![{name} back face](results/{name}_back.png)\n")
    w("## Figs. 8-9, debris, impulse and the energy ledger\n")
    w(f"![histories](results/{hist.name})\n")
    w("| | " + " | ".join(LABEL[n] for n in WALLS) + " |\n|---|" + "---|" * len(WALLS))
    rows = [
        ("right mid-point x at 0.296 ms [mm]", lambda r: f"{1e3 * _at(r, 'u', T_FIG7):.3f}"),
        (f"right mid-point x at {end * 1e3:.2f} ms [mm]",
         lambda r: f"{1e3 * _at(r, 'u', end):.3f}"),
        ("particles the probe averages at the end", lambda r: f"{int(_at(r, 'count', end))}"),
        (f"concrete beyond the back surface at {end * 1e3:.2f} ms [kg]",
         lambda r: f"{_at(r, 'm_conc', end):.4g}"),
        ("... its fragments", lambda r: f"{int(_at(r, 'f_conc', end))}"),
        (f"all material beyond the back surface at {end * 1e3:.2f} ms [kg]",
         lambda r: f"{_at(r, 'm_all', end):.4g}"),
        ("impulse delivered / Eq. 21 x loaded area, at the end",
         lambda r: f"{r['impulse'][-1] / r['impulse_eq21'][-1]:.4f}"),
        ("energy balance, largest over the run [% of the work done]",
         lambda r: f"{100 * np.max(np.abs(r['balance_rel'])):.3f}"),
    ]  # fmt: skip
    for label, f in rows:
        w(f"| {label} | " + " | ".join(f(res[n]) for n in WALLS) + " |")
    w("\n## The paper's claims, measured\n")
    ok = np.isfinite(h["u"]) & (h["count"] > 0)
    k_last = int(np.nonzero(ok)[0][-1]) if ok.any() else 0
    t_last = float(h["t"][k_last])
    gone = h["t"][~ok & (h["t"] > t_last)]
    w(
        "**Mid-point displacement (Figs. 8-9).** The probe is the mean displacement of the "
        "particles within 3 cm of the back face's mid-line that are still connected to the "
        "supports. In the bare wall that set is empty from "
        f"{(gone[0] if len(gone) else end) * 1e3:.3f} ms on: the concrete around the mid-point "
        "has broken away from the supports (the blast, 27.6 MPa, is 9 times the concrete's "
        "tensile strength, and the reflected wave spalls the back), so the bare wall has no "
        "mid-point displacement after that; it is rubble moving at the speed the impulse gives it."
    )
    for name in WALLS[1:]:
        r = res[name]
        ur, uh = _at(r, "u", t_last), float(h["u"][k_last])
        w(
            f"* {LABEL[name]}: at {t_last * 1e3:.3f} ms (the bare wall's last value) "
            f"{1e3 * ur:.3f} mm against {1e3 * uh:.3f} mm ({ur / uh:.2f} times the bare "
            f"wall's); at 0.296 ms {1e3 * _at(r, 'u', T_FIG7):.3f} against "
            f"{1e3 * _at(h, 'u', T_FIG7):.3f} mm; at {end * 1e3:.2f} ms still a structure: "
            f"{1e3 * _at(r, 'u', end):.3f} mm, {int(_at(r, 'count', end))} particles averaged."
        )
    r1, r2 = res[WALLS[1]], res[WALLS[2]]
    d296 = abs(_at(r1, "u", T_FIG7) / _at(r2, "u", T_FIG7) - 1.0)
    dend = abs(_at(r1, "u", end) / _at(r2, "u", end) - 1.0)
    w(
        "\nSo the retrofit keeps the mid-point displacement smaller while both walls stand, "
        "and keeps the back of the wall attached to the supports where the bare wall's "
        f"comes apart. The two layer orders differ by {100 * d296:.1f} % at 0.296 ms and "
        f"{100 * dend:.1f} % at {end * 1e3:.2f} ms; without a resolution study at this "
        "coarse lattice (r0 = 1 cm, two particles across a layer) that difference is not "
        "a measured ranking of the orders.\n"
    )
    m_h = float(np.max(h["m_conc"]))
    w(
        "**Debris (Fig. 7).** Concrete beyond the structure's back surface (not connected to "
        f"the supports and beyond the structure on its lattice line): bare wall up to {m_h:.3g} kg "
        f"({_at(h, 'm_conc', end):.3g} kg, {int(_at(h, 'f_conc', end))} fragments at "
        f"{end * 1e3:.2f} ms); retrofits "
        + ", ".join(f"{float(np.max(res[n]['m_conc'])):.3g} kg" for n in WALLS[1:])
        + " at any time. The retrofit keeps the concrete debris in: its layers stay bonded "
        "(their Lennard-Jones bonds break only past r_d = 1.10-1.29 r0) and hold the "
        "crushed concrete behind them. The bare wall's curve falls after its peak most "
        "likely because of how the back surface is found, not because debris returns "
        "(not checked particle by particle): once the lines "
        "through the rubble have no structure left, the surface there is the structure's "
        "furthest particle anywhere, which moves out with the pieces still connected to "
        "the supports at the top and bottom.\n"
    )
    jr = [r["impulse"][-1] / r["impulse_eq21"][-1] for r in res.values()]
    bal = max(100 * float(np.max(np.abs(r["balance_rel"]))) for r in res.values())
    w(
        "**Impulse and energy.** The walls receive "
        + ", ".join(f"{j:.4f}" for j in jr)
        + " of the impulse of Eq. 21 on their loaded area (period x height), through the "
        f"rubble; the energy ledger closes to {bal:.3f} % of the work done or better in "
        "every run.\n"
    )
    w(
        "\nWhat this run length can and cannot say: the blast lasts 25 ms and these runs "
        f"end at {end * 1e3:.2f} ms, so the walls are early in their response (the paper's "
        "Figs. 8-9 run to the same few-millisecond range only at their start). A claim "
        "stated above is what the runs show at that time, not at the end of the pulse.\n"
    )
    PAGE.write_text("\n".join(L) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--workdir", default="/tmp/pmpar-wall3d")
    ap.add_argument("--skip-runs", action="store_true")
    args = ap.parse_args(argv)
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    FIGDIR.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(ROOT))
    info = run_walls(args, work)
    from pmpar.io import open_run

    runs = {n: open_run(work / n) for n in WALLS}
    try:
        res = {n: analyse(runs[n]) for n in WALLS}
        bodies = fig_bodies(runs, res)
        hist = fig_histories(res)
        write_page(info, runs, res, bodies, hist)
    finally:
        for r in runs.values():
            r.close()
    print(f"make_wall3d_results: {PAGE.relative_to(ROOT)}")
    return 0 if all(math.isfinite(res[n]["area0"]) for n in WALLS) else 1


if __name__ == "__main__":
    sys.exit(main())
