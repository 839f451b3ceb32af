"""Run the 3D falling-dart rig and write docs/results_dart3d.md with its figures.

usage: python docs/make_dart3d_results.py [--ranks 2] [--workdir DIR] [--skip-runs]
                                          [--cases default,mass,fine]

Runs jobs/nylon_dart3d.toml and jobs/vinylester_dart3d.toml as written (the
paper's Figs. 4-5 as ASTM D3763 runs the test: docs in the decks and in
jobs/make_dart3d.py), the same decks with twice the crosshead mass, and the
decks at 1.5x the resolution (``make_dart3d.py --layers 9``, with their own lab
fits), under ``mpirun``. Then reads the runs and writes, beside the measured
figures the paper quotes: the tup's load, deflection, speed and absorbed energy
against time (Fig. 5), the time of the load peak, the deflection and absorbed
energy at the peak and at the end, the plates at the peak and at the end from
below and in a section through the impact point coloured by fracture density
(Fig. 4), the mass and resolution checks and the energy balance.
``--skip-runs`` reuses the runs in the work directory (their wall times are
kept in ``WORKDIR/runs.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
from make_results import pmpar_run  # (docs/: the same runner as the 2D results)

R_OPEN = 0.0381  # the clamp opening's radius [m] (jobs/make_dart3d.py)

ROOT = Path(__file__).resolve().parents[1]
FIGDIR = ROOT / "docs" / "results"
PAGE = ROOT / "docs" / "results_dart3d.md"
DPI = 100
PLATES = {"nylon66": "nylon_dart3d", "vinylester": "vinylester_dart3d"}
LABEL = {"nylon66": "nylon-6,6", "vinylester": "vinyl ester"}
#: the measured figures the paper quotes (Sec. 4, Figs. 4-5: University of Mississippi
#: drop tests) and its PM's: peak-load time [s], deflection at the peak [m], energy [J]
MEASURED = {
    "nylon66": {"speed": 1.87, "t_peak": 1.70e-3, "d_peak": 3.03e-3, "energy": 1.2},
    "vinylester": {"speed": 1.91, "t_peak": 1.38e-3, "d_peak": 2.60e-3, "energy": 0.7},
}
PAPER_PM = {
    "nylon66": {"t_peak": 1.66e-3, "d_peak": 3.0e-3, "energy": 1.2},
    "vinylester": {"t_peak": 1.42e-3, "d_peak": 2.66e-3, "energy": 0.76},
}
#: thermo (observables) every this many steps: the peak's time to ~0.5 %
THERMO = 25
CASES = ("default", "mass", "fine")


#: the 1.5x finer runs end after the first crack and the load's fall: what the
#: resolution study compares is the failure (what follows is not converged, as
#: the crack energy falls with r0: see the page), and a whole run takes 20-60 min
FINE_T_END = {"nylon66": 2.4e-3, "vinylester": 2.2e-3}


def case_runs(cases) -> list[tuple[str, str, Path | None, list[str]]]:
    """(run name, material, deck path or None for a generated one, extra --set)."""
    out = []
    for want in ("default", "mass", "fine"):
        if want not in cases:
            continue
        for mat, stem in PLATES.items():
            deck = ROOT / "jobs" / f"{stem}.toml"
            if want == "default":
                out.append((stem, mat, deck, []))
            elif want == "mass":
                out.append((f"{stem}_mass2", mat, deck, ["load.0.mass=20.0"]))
            else:
                out.append((f"{stem}_9layers", mat, None, [f"run.t_end={FINE_T_END[mat]}"]))
    return out


def run_all(args, work: Path) -> dict:
    info_path = work / "runs.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {}
    decks = work / "decks"
    subprocess.run([sys.executable, str(ROOT / "jobs" / "make_dart3d.py"), "--layers", "9",
                    "--outdir", str(decks)], check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    for name, _mat, deck, sets in case_runs(args.cases):
        if deck is None:
            deck = decks / f"{name}.toml"
        if args.skip_runs and (work / name / "particles.h5").exists():
            continue
        sets = [f"run.thermo_every={THERMO}", *sets]
        print(f"make_dart3d_results: running {name} ...", flush=True)
        wall = pmpar_run(args, name, work / name, sets, work / f"{name}.log", deck=deck)
        info[name] = {"wall_s": wall, "ranks": args.ranks}
        info_path.write_text(json.dumps(info, indent=1))
    return info


def analyse(run) -> dict:
    """Fig. 5's curves of one run and the figures read off them."""
    t, load = run.series("tup_load")
    _, disp = run.series("tup_displacement")
    _, vel = run.series("tup_velocity")
    _, energy = run.series("tup_energy")
    _, bal = run.series("balance")
    _, work = run.series("external_work")
    _, total = run.series("total")
    _, broken = run.series("broken_bonds")
    k = int(np.argmax(load))
    # the plate's first crack: the first thermo row with a broken bond
    cracked = np.nonzero(broken > 0)[0]
    kf = int(cracked[0]) if len(cracked) else len(t) - 1
    # drop-tower software's absorbed energy: the trapezoidal integral of F d(delta)
    fd = np.concatenate([[0.0], np.cumsum(0.5 * (load[1:] + load[:-1]) * np.diff(disp))])
    # the balance as a fraction of the work done so far (at least 1 % of the run's
    # total, so that the first rows, where both are ~0, do not divide by ~0)
    scale = np.maximum(np.maximum.accumulate(np.abs(work)), 0.01 * np.max(np.abs(work)))
    rel = np.where(scale > 0, bal / np.where(scale > 0, scale, 1.0), 0.0)
    # after the peak: the load's lowest value later on, as a fraction of the peak
    drop = float(np.min(load[k:]) / load[k]) if load[k] > 0 else float("nan")
    # the load's fall after the first crack: its lowest value in the next 0.3 ms over the
    # largest value from the crack to that lowest point
    win = np.nonzero((t >= t[kf]) & (t <= t[kf] + 3e-4))[0]
    lo = int(win[np.argmin(load[win])]) if len(win) else kf
    fall = float(load[lo] / np.max(load[kf : lo + 1])) if lo > kf else float("nan")
    # the cracked plate's load: the largest from 0.3 ms after the first crack on
    late = np.nonzero(t >= t[kf] + 3e-4)[0]
    kl = int(late[np.argmax(load[late])]) if len(late) else len(t) - 1
    # where the first crack is: the bonds broken at the first breaking step, located by
    # their ends' initial positions (rows of per-particle arrays are global ids)
    bb = run.broken_bonds()
    x0 = run.position(0)
    first = bb[bb["step"] == bb["step"][0]] if len(bb) else bb
    mid0 = 0.5 * (x0[first["id_i"]] + x0[first["id_j"]])
    axis = np.array(run.deck["load"][0]["position"][:2])
    return {
        "first_n": len(first),
        "first_z": float(np.max(mid0[:, 2])) if len(first) else float("nan"),
        "first_rho": float(np.max(np.hypot(*(mid0[:, :2] - axis).T))) if len(first) else 0.0,
        "t": t,
        "load": load,
        "disp": disp,
        "vel": vel,
        "energy": energy,
        "fd": fd,
        "broken": broken,
        "balance_rel": rel,
        "k": k,
        "t_peak": float(t[k]),
        "P_peak": float(load[k]),
        "d_peak": float(disp[k]),
        "e_peak": float(energy[k]),
        "e_end": float(energy[-1]),
        "d_end": float(disp[-1]),
        "v_peak": float(vel[k]),
        "v0": float(vel[0]),
        "drop_after": drop,
        "fall_after_crack": fall,
        "t_late": float(t[kl]),
        "P_late": float(load[kl]),
        "broken_peak": int(broken[k]),
        "kf": kf,
        "t_crack": float(t[kf]),
        "P_crack": float(np.max(load[: kf + 1])),
        "d_crack": float(disp[kf]),
        "e_crack": float(energy[kf]),
        "n": run.n_particles,
        "dt": float(run.dt),
        "steps": int(run.steps[-1]) if len(run.steps) else 0,
        "frame_peak": int(np.argmin(np.abs(run.times - t[k]))),
        "v_ratio": float(vel[kf] / vel[0]),
        "k_elastic": _k_elastic(load[: kf + 1], disp[: kf + 1]),
    }


def _k_elastic(load, disp, up_to=1.5e-3) -> float:
    """Least-squares slope of load on deflection through the origin, up to ``up_to`` [N/m]."""
    sel = disp <= up_to
    return float(np.sum(load[sel] * disp[sel]) / np.sum(disp[sel] ** 2))


def fig_curves(res, names) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5), dpi=DPI, layout="constrained")
    for mat, c in zip(PLATES, ("C0", "C3"), strict=True):
        r, m = res[names[mat]], MEASURED[mat]
        ms = r["t"] * 1e3
        lab = LABEL[mat]
        ax[0, 0].plot(ms, r["load"], color=c, label=lab)
        ax[0, 1].plot(ms, r["disp"] * 1e3, color=c, label=lab)
        ax[1, 0].plot(ms, r["vel"], color=c, label=lab)
        ax[1, 1].plot(ms, r["energy"], color=c, label=f"{lab}: crosshead's energy lost")
        ax[1, 1].plot(ms, r["fd"], ":", color="k", lw=1)
        tp = m["t_peak"] * 1e3
        for a in ax.ravel():
            a.axvline(tp, color=c, ls="--", lw=0.8)
        ax[0, 1].plot([tp], [m["d_peak"] * 1e3], "o", color=c, mfc="none", ms=9,
                      label=f"{lab}: measured at the peak")  # fmt: skip
        ax[1, 1].axhline(m["energy"], color=c, ls="--", lw=0.8)
        ax[0, 0].plot([r["t_peak"] * 1e3], [r["P_peak"]], "v", color=c,
                      label=f"{lab}: largest load")  # fmt: skip
        ax[0, 0].plot([r["t_crack"] * 1e3], [r["load"][r["kf"]]], "x", color="k", ms=9,
                      label="first crack" if c == "C0" else None)  # fmt: skip
    ax[0, 0].set(ylabel="tup load [N]", title="load (dashed: measured peak times)")
    ax[0, 1].set(ylabel="tup deflection [mm]", title="deflection (circles: measured at the peak)")
    ax[1, 0].set(ylabel="tup speed [m/s]", title="speed")
    ax[1, 1].set(ylabel="energy [J]", title="absorbed (dashed: measured; dotted: F d(delta))")
    for a in ax.ravel():
        a.set_xlabel("time [ms]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    p = FIGDIR / "dart3d_curves.png"
    fig.savefig(p, dpi=DPI)
    plt.close(fig)
    return p


def fig_plates(runs, res, names) -> dict:
    from pmpar.io.plot import body_view, plot_body

    out = {}
    for mat in PLATES:
        name = names[mat]
        run, r = runs[name], res[name]
        c = float(run.deck["load"][0]["position"][1])  # the plane through the tup's axis
        moments = (
            ("crack", int(np.searchsorted(run.times, r["t_crack"]))),  # the first frame after
            ("peak", r["frame_peak"]),
            ("end", len(run.times) - 1),
        )
        for when, k in moments:
            for tag, view in (
                ("below", body_view(run, face="z-")),
                ("section", body_view(run, section=f"y={c}")),
            ):
                p = FIGDIR / f"{name}_{when}_{tag}.png"
                plot_body(run, k, p, dpi=DPI, view=view)
                out[(mat, when, tag)] = (p, float(run.times[k]))
    return out


def plate_theory(run, layers: int) -> tuple[float, float, float]:
    """Kirchhoff's stiffness of the clamped disc under a central load, ``16 pi D / a^2``
    [N/m], with the lattice's own in-plane E and nu (nearest-neighbour FCC, z = [111]).

    The elastic tensor of the lattice is ``C_ijkl = S0 r0^2 / (2 V) sum_b n_i n_j n_k
    n_l`` over a site's 12 bonds (``V = r0^3 / sqrt 2``); the plate (plane stress in
    x-y) takes ``E = 1 / S_11`` and ``nu = -S_12 / S_11`` of its compliance. The
    thickness is the layers' ``N r0 sqrt(2/3)``, and N discrete layers bend with
    ``(N^2 - 1) / N^2`` of the continuous plate's D.
    """
    from pmpar.lattice import _FCC_OFFSETS

    r0 = float(run.spacing)
    S0 = float(run.parameters["S0_max"]) if "S0_max" in run.parameters else None
    if S0 is None:
        law = run.deck["material"][0]
        S0 = float(law["E"]) * r0
    n = _FCC_OFFSETS * np.array([0.5, np.sqrt(3.0) / 6.0, np.sqrt(2.0 / 3.0)])
    C = np.einsum("bi,bj,bk,bl->ijkl", n, n, n, n) * S0 * r0**2 / (2.0 * r0**3 / np.sqrt(2.0))
    pairs = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    Cv = np.array([[C[i, j, k, m] for (k, m) in pairs] for (i, j) in pairs])  # Voigt
    S = np.linalg.inv(Cv)
    E, nu = 1.0 / S[0, 0], -S[0, 1] / S[0, 0]
    h = layers * r0 * np.sqrt(2.0 / 3.0)
    D = E * h**3 / (12.0 * (1.0 - nu * nu)) * (layers * layers - 1.0) / layers**2
    return 16.0 * np.pi * D / R_OPEN**2, E, nu


def _l_ch(md, name) -> float:
    """The material's characteristic length ``E G_f / f_t^2`` [m]."""
    mat = md.MATERIALS[name]
    return mat["E"] * md.g_f(mat) / mat["f_t"] ** 2


def _energy_at(r, t) -> float:
    """The absorbed energy of run ``r`` at time ``t`` (linear between rows) [J]."""
    return float(np.interp(t, r["t"], r["energy"]))


def _balance(res, name) -> str:
    if name not in res:
        return "-"
    return f"{100 * np.max(np.abs(res[name]['balance_rel'])):.3f}"


def _pct(a, b) -> str:
    return f"{100 * (a / b - 1):+.1f} %"


def write_page(info, runs, res, names, cases, curves, plates) -> None:
    L = []
    w = L.append
    w("# The falling-dart impact of polymer plates in 3D: results\n")
    first = next(iter(info.values()))
    w(
        "Generated by `docs/make_dart3d_results.py` from runs of `jobs/nylon_dart3d.toml` and "
        f"`jobs/vinylester_dart3d.toml` ({platform.node()}, {os.cpu_count()} cores, "
        f"{first['ranks']} MPI ranks). The paper's indenter validation (Figs. 4-5) built as "
        "an instrumented falling-dart test is run (ASTM D3763): a 3.2 mm plate clamped over "
        "a 76.2 mm opening, struck at its centre by a 12.7 mm hemispherical tup on a 10 kg "
        "crosshead at the paper's drop speeds (1.87 and 1.91 m/s). The paper gives neither "
        "the plate's thickness nor the rig: every dimension is the standard's, every "
        "material constant a handbook's, calibrated on the lattice by `pmpar lab --fit` "
        "(sources in the decks and in `jobs/make_dart3d.py`). **No constant was chosen "
        "from the measured curves.**\n"
    )
    w(
        "**Where this stands.** The first crack, the model's onset of failure, comes within "
        "10 % of the measured peak in time and deflection for both plates, and in absorbed "
        "energy for nylon-6,6; vinyl ester's absorbed energy up to it is 73 % high, and the "
        "total absorbed energy of both plates is 4-5 times the measured, because the cracked "
        "lattice plates keep carrying the tup (below). Closing that gap takes what these bond "
        "laws do not have: a bond that yields and tears (nylon-6,6), and for vinyl ester a "
        "lattice fine enough to carry its handbook crack energy at its strength (r0 below "
        "about 0.05 mm: some 2e8 particles and 13 times the steps, a cluster run). So the "
        "validation of the total absorbed energy is not met, and nothing was changed to meet "
        "it.\n"
    )
    w("| run | particles | r0 [mm] | dt [s] | steps | wall time [s] |")
    w("|---|---|---|---|---|---|")
    for name, r in res.items():
        w(f"| {name} | {r['n']} | {float(runs[name].spacing) * 1e3:.3f} | {r['dt']:.3g} | "
          f"{r['steps']} | {info[name]['wall_s']:.0f} |")  # fmt: skip
    rates = [r["n"] * r["steps"] / info[name]["wall_s"] for name, r in res.items()]
    w(
        "\nWall time is that of the whole `mpirun`: start-up, thermo every "
        f"{THERMO} steps and output included, and in the first run the compiling of the "
        "kernels if the numba cache is empty. Over the whole runs that is "
        f"{min(rates):.2g}-{max(rates):.2g} particle-steps/s.\n"
    )
    w("\n## Fig. 5: load, deflection, speed and absorbed energy\n")
    w(f"![curves](results/{curves.name})\n")
    w("The measured figures (the paper, Sec. 4) are for the load peak, which in these "
      "tests is the plate's failure. The model's plates first crack, the load drops, "
      "and the cracked plates keep carrying the tup (below), so the table gives both "
      "the model's first crack and its largest load.\n")  # fmt: skip
    w("| | " + " | ".join(f"{LABEL[m]}: model | measured" for m in PLATES) + " |")
    w("|---|" + "---|---|" * len(PLATES))

    def line(label, fmt, key, meas_key=None, f=1.0):
        cells = []
        for mat in PLATES:
            r, m = res[names[mat]], MEASURED[mat]
            v = f * r[key]
            cell = fmt.format(v)
            if meas_key:
                cell += f" ({_pct(r[key], m[meas_key])})"
                cells.append(f"{cell} | {fmt.format(f * m[meas_key])}")
            else:
                cells.append(f"{cell} | ")
        w(f"| {label} | " + " | ".join(cells) + " |")

    line("first crack: time [ms]", "{:.3f}", "t_crack", "t_peak", 1e3)
    line("first crack: largest load up to it [N]", "{:.0f}", "P_crack")
    line("first crack: deflection [mm]", "{:.2f}", "d_crack", "d_peak", 1e3)
    line("first crack: absorbed energy [J]", "{:.3f}", "e_crack", "energy")
    line("largest load: time [ms]", "{:.3f}", "t_peak", "t_peak", 1e3)
    line("largest load [N]", "{:.0f}", "P_peak")
    line("largest load: deflection [mm]", "{:.2f}", "d_peak", "d_peak", 1e3)
    line("largest load: absorbed energy [J]", "{:.3f}", "e_peak", "energy")
    line("cracked plate, from 0.3 ms after the first crack: largest load [N]", "{:.0f}", "P_late")
    line("... its time [ms]", "{:.3f}", "t_late", None, 1e3)
    line("deflection at the end of the run [mm]", "{:.2f}", "d_end", None, 1e3)
    line("absorbed energy at the end of the run [J]", "{:.3f}", "e_end", "energy")
    line("tup speed at the first crack / at impact", "{:.3f}", "v_ratio")
    w("")
    for mat in PLATES:
        r = res[names[mat]]
        k_th, E_l, nu_l = r["plate_theory"]
        w(f"* {LABEL[mat]}: elastic stiffness before the first crack (least squares of load "
          f"on deflection up to 1.5 mm) {r['k_elastic'] / 1e3:.0f} kN/m; Kirchhoff plate "
          f"theory with the lattice's in-plane E = {E_l / 1e9:.3g} GPa, nu = {nu_l:.3f}: "
          f"{k_th / 1e3:.0f} kN/m ({_pct(r['k_elastic'], k_th)}). The measured figures "
          f"imply {2 * MEASURED[mat]['energy'] / MEASURED[mat]['d_peak'] ** 2 / 1e3:.0f} "
          "kN/m (twice the energy over the deflection squared at the peak, a linear "
          "plate).")  # fmt: skip
    w("\nKirchhoff's plate has no transverse shear, which for h / a = 0.084 makes the "
      "real plate's deflection under a central load some 5 % larger (Reissner-Mindlin: "
      "P ln(a / c) / (2 pi kappa G h), c the contact radius), and no local indentation "
      "under the tup; the lattice plate's 11 % is within what these two and the load's "
      "chatter (the average over its oscillations) allow, not a tested bound.")  # fmt: skip
    w("\n## Fig. 4: the plates, coloured by fracture density\n")
    for mat in PLATES:
        for when, what in (("crack", "at the first crack"), ("peak", "at the largest load"),
                           ("end", "at the end of the run")):  # fmt: skip
            (pb, tb), (ps, _) = plates[(mat, when, "below")], plates[(mat, when, "section")]
            w(f"**{LABEL[mat]} {what}** (the frame at t = {tb * 1e3:.2f} ms): from below, "
              "and the section through the impact point\n")  # fmt: skip
            w(f"![{mat} {when} below](results/{pb.name})")
            w(f"![{mat} {when} section](results/{ps.name})\n")
    w("## Checks\n")
    w("| check | " + " | ".join(LABEL[m] for m in PLATES) + " |\n|---|" + "---|" * len(PLATES))
    checks = []
    if "mass" in cases:
        for lab, key in (("first crack", "t_crack"), ("largest load", "t_peak")):
            checks.append((f"twice the crosshead mass: time of the {lab} moves by",
                           lambda m, key=key: _pct(res[f"{PLATES[m]}_mass2"][key],
                                                   res[names[m]][key])))  # fmt: skip
    if "fine" in cases:
        for lab, key in (("first crack: time", "t_crack"), ("first crack: deflection", "d_crack"),
                         ("first crack: energy", "e_crack"),
                         ("first crack: largest load up to it", "P_crack")):  # fmt: skip
            checks.append((f"1.5x finer (9 layers): {lab} moves by", lambda m, key=key: _pct(
                res[f"{PLATES[m]}_9layers"][key], res[names[m]][key])))  # fmt: skip
        checks.append(("1.5x finer: absorbed energy at the fine run's end (2.4 / 2.2 ms) moves by",
                       lambda m: _pct(res[f"{PLATES[m]}_9layers"]["e_end"],
                                      _energy_at(res[names[m]], FINE_T_END[m]))))  # fmt: skip
    checks.append(
        (
            "trapezoid of F d(delta) / crosshead energy lost, at the end",
            lambda m: f"{res[names[m]]['fd'][-1] / res[names[m]]['e_end']:.4f}",
        )
    )
    for suffix, lab in (("", "as written"), ("_mass2", "twice the mass"),
                        ("_9layers", "9 layers")):  # fmt: skip
        if any(f"{s}{suffix}" in res for s in PLATES.values()):
            checks.append(
                (
                    f"energy balance, largest [% of the work done] ({lab})",
                    lambda m, suffix=suffix: _balance(res, PLATES[m] + suffix),
                )
            )
    for label, f in checks:
        w(f"| {label} | " + " | ".join(f(m) for m in PLATES) + " |")
    w("\nThe energy ledgers of the runs as written (docs/output.md; the balance line is "
      "total + broken + damping - external):\n")  # fmt: skip
    for mat in PLATES:
        w(f"![{mat} energy](results/{names[mat]}_energy.png)")
    w("")
    w(discussion(res, names, cases))
    PAGE.write_text("\n".join(L) + "\n")


def discussion(res, names, cases) -> str:
    """What the runs show, what they miss and why (numbers from the runs)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_dart3d", ROOT / "jobs" / "make_dart3d.py")
    md = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(md)
    ny, ve = res[names["nylon66"]], res[names["vinylester"]]
    L = ["## What the runs show\n"]
    w = L.append
    mn, mv = MEASURED["nylon66"], MEASURED["vinylester"]
    w(
        "**The first crack against the measured peak.** In these tests the load peak is "
        "the plate's failure (the tup still moves at 85-95 % of its impact speed); the "
        "model's plates begin to fail when the first bond breaks under the tup, at "
        f"{ny['t_crack'] * 1e3:.3f} ms (nylon-6,6, measured peak {mn['t_peak'] * 1e3:.2f} ms, "
        f"{_pct(ny['t_crack'], mn['t_peak'])}) and {ve['t_crack'] * 1e3:.3f} ms (vinyl ester, "
        f"{mv['t_peak'] * 1e3:.2f} ms, {_pct(ve['t_crack'], mv['t_peak'])}), with the "
        f"deflection {ny['d_crack'] * 1e3:.2f} and {ve['d_crack'] * 1e3:.2f} mm "
        f"({_pct(ny['d_crack'], mn['d_peak'])}, {_pct(ve['d_crack'], mv['d_peak'])}) and the "
        f"absorbed energy {ny['e_crack']:.2f} and {ve['e_crack']:.2f} J "
        f"({_pct(ny['e_crack'], mn['energy'])}, {_pct(ve['e_crack'], mv['energy'])}). The first "
        f"bonds to break ({ny['first_n']} and {ve['first_n']}) lie in the bottom layer "
        f"(midpoints at z = {ny['first_z'] * 1e3:.2f} and {ve['first_z'] * 1e3:.2f} mm "
        f"initially) within {ny['first_rho'] * 1e3:.2f} and {ve['first_rho'] * 1e3:.2f} mm of "
        "the tup's axis: the plate cracks at its bottom face under the tup, where bending "
        "stretches it most. The first "
        "crack is where the model's failure starts, not its load peak: in the burst of "
        "breaking bonds that follows the load still rises (nylon-6,6: from "
        f"{ny['P_crack']:.0f} N to its largest, {ny['P_peak']:.0f} N, at "
        f"{ny['t_peak'] * 1e3:.3f} ms), then falls (within 0.3 ms of the first crack to "
        f"{ny['fall_after_crack']:.2f} and {ve['fall_after_crack']:.2f} of its value in "
        "the burst). Up to the first crack the plates are elastic clamped plates (the "
        "list under the table); the first crack comes where the stress under the tup "
        "reaches the lattice's strength, and it comes 5-8 % earlier at 1.5x the "
        "resolution (below): the onset depends on how sharply the lattice resolves the "
        "stress under the tup, so these figures carry that much uncertainty.\n"
    )
    kn = 2 * ny["e_crack"] / ny["d_crack"] ** 2
    kv = 2 * ve["e_crack"] / ve["d_crack"] ** 2
    kmn = 2 * mn["energy"] / mn["d_peak"] ** 2
    kmv = 2 * mv["energy"] / mv["d_peak"] ** 2
    w(
        "**The plates' stiffness against the tests'.** Twice the energy over the "
        "deflection squared (a linear plate's stiffness) at the measured peak is "
        f"{kmn / 1e3:.0f} kN/m for nylon-6,6 and {kmv / 1e3:.0f} kN/m for vinyl ester; the "
        f"same at the model's first crack, {kn / 1e3:.0f} and {kv / 1e3:.0f} kN/m. So "
        f"the tested nylon plate was {100 * (1 - kmn / kn):.0f} % and the vinyl ester plate "
        f"{100 * (1 - kmv / kv):.0f} % less stiff than the modelled 3.2 mm plates: as thin "
        f"as {3.2 * (kmn / kn) ** (1 / 3):.2f} and {3.2 * (kmv / kv) ** (1 / 3):.2f} mm at the "
        "handbook moduli, or less stiff materials. That is most of the vinyl ester "
        "plate's energy miss. The paper gives neither plate's thickness; nothing was "
        "changed to follow this.\n"
    )
    g_ny, g_ve = md.LATTICE_G[("nylon66", 6)], md.LATTICE_G[("vinylester", 6)]
    G_ny, G_ve = md.g_f(md.MATERIALS["nylon66"]), md.g_f(md.MATERIALS["vinylester"])
    w(
        "**What the model misses: the plate after its first crack.** The cracks run "
        "radially from the impact point along the lattice's close-packed rows (0, 60 and "
        "120 degrees: a regular lattice's preferred paths), and the petals between them, "
        "clamped at the rim, go on carrying the tup: from 0.3 ms after the first crack "
        f"the load comes back to {ny['P_late']:.0f} N ({ny['P_late'] / ny['P_peak']:.2f} of "
        f"the largest load) at {ny['t_late'] * 1e3:.2f} ms (nylon-6,6) and "
        f"{ve['P_late']:.0f} N ({ve['P_late'] / ve['P_peak']:.2f}) at "
        f"{ve['t_late'] * 1e3:.2f} ms (vinyl ester), so the time of the largest load "
        f"({ny['t_peak'] * 1e3:.3f} and {ve['t_peak'] * 1e3:.3f} ms, "
        f"{_pct(ny['t_peak'], mn['t_peak'])} and {_pct(ve['t_peak'], mv['t_peak'])}) depends on "
        "which of a train of similar maxima is highest, and the absorbed energy keeps "
        f"growing to the end of the runs ({ny['e_end']:.2f} and {ve['e_end']:.2f} J "
        "against the measured 1.2 "
        "and 0.7 J). Two reasons, both outside what the bond law can do at this "
        "resolution:\n"
    )
    w(
        f"1. The lattice's cracks take more energy than the materials': {g_ny:.0f} J/m^2 "
        f"against {G_ny:.0f} J/m^2 for nylon-6,6 ({g_ny / G_ny:.1f} x) and {g_ve:.0f} "
        f"against {G_ve:.0f} J/m^2 for vinyl ester ({g_ve / G_ve:.0f} x; K_IC taken as "
        "epoxy's, the data sheet gives none). A lattice of spacing r0 gives a crack at the "
        "strength f_t at least about 2 r0 f_t^2 / E (docs/lab.md), so it can carry both "
        "the strength and the fracture energy only below about half the characteristic "
        f"length E G_f / f_t^2: {_l_ch(md, 'nylon66') * 1e3:.2f} "
        f"mm for nylon-6,6, {_l_ch(md, 'vinylester') * 1e3:.3f} mm "
        f"for vinyl ester, against r0 = {md.spacing(6) * 1e3:.3f} mm (at 9 layers, "
        f"{md.spacing(9) * 1e3:.3f} mm, nylon-6,6's G_f is within reach; the deck keeps the "
        "6-layer law so that the resolution study changes r0 only). These energies are "
        "for a crack along a close-packed layer; the plate's radial cracks run through "
        "the layers, off those planes, where a crack takes more per area (docs/lab.md), "
        "so the ratios are lower bounds. The decks keep the strength (which "
        "sets the failure of an unnotched plate) and state the crack energy they get.\n"
        "2. Nylon-6,6 yields (the handbook's elongation at break is 15-300 %) and its "
        "petals would bend about plastic hinges and tear; the bonds are linear to a "
        "brittle break, so the petals stay elastic and keep pushing back.\n"
    )
    if "fine" in cases:
        nf, vf = res[f"{PLATES['nylon66']}_9layers"], res[f"{PLATES['vinylester']}_9layers"]
        w(
            f"**Resolution.** At 1.5x the resolution (9 layers, r0 = {md.spacing(9) * 1e3:.3f} "
            "mm, 3.3x the "
            "particles; run to 2.4 / 2.2 ms, past the first crack and the load's fall), "
            "the first crack moves by "
            f"{_pct(nf['t_crack'], ny['t_crack'])} / {_pct(vf['t_crack'], ve['t_crack'])} "
            f"in time, {_pct(nf['d_crack'], ny['d_crack'])} / "
            f"{_pct(vf['d_crack'], ve['d_crack'])} in deflection and "
            f"{_pct(nf['e_crack'], ny['e_crack'])} / {_pct(vf['e_crack'], ve['e_crack'])} "
            "in energy (nylon-6,6 / vinyl ester): the finer plate cracks a little earlier "
            "(the stress under the tup is resolved more sharply). What follows the first "
            "crack depends on the crack energy, which falls with r0 "
            f"({md.LATTICE_G[('nylon66', 9)]:.0f} and {md.LATTICE_G[('vinylester', 9)]:.0f} "
            "J/m^2 at 9 layers), so it cannot converge to the material's; up to the fine "
            "runs' end the absorbed energy moves by "
            f"{_pct(nf['e_end'], _energy_at(ny, FINE_T_END['nylon66']))} / "
            f"{_pct(vf['e_end'], _energy_at(ve, FINE_T_END['vinylester']))}.\n"
        )
    if "mass" in cases:
        nm, vm = res[f"{PLATES['nylon66']}_mass2"], res[f"{PLATES['vinylester']}_mass2"]
        w(
            "**The crosshead mass.** With 20 kg instead of 10 kg the first crack moves by "
            f"{_pct(nm['t_crack'], ny['t_crack'])} (nylon-6,6) and "
            f"{_pct(vm['t_crack'], ve['t_crack'])} (vinyl ester): the tup slows by "
            f"{100 * (1 - ny['v_ratio']):.1f} % and {100 * (1 - ve['v_ratio']):.1f} % to "
            "the first crack with 10 kg, so the mass hardly moves the onset of failure. The "
            f"largest load moves by {_pct(nm['t_peak'], ny['t_peak'])} and "
            f"{_pct(vm['t_peak'], ve['t_peak'])}: another maximum of the cracked plate's train "
            "becomes the highest (vinyl ester's is outside the issue's 3 %).\n"
        )
    w(
        "**Energy.** The crosshead's lost kinetic energy is the plate's absorbed energy "
        "(the trapezoid of F d(delta) on the recorded rows agrees to the ratio in the "
        "checks). The energy ledger closes to the largest balance in the checks: bonds "
        "that snap inside a step leave an error that shrinks about fivefold per halving "
        "of dt (measured on the vinyl ester plate at 1.65 ms: 0.56 % at dt_safety 0.5, "
        "0.11 % at 0.25), which is why the decks run at dt_safety 0.35. Gravity is left "
        "out: it would add g t^2 / 2 = 0.014 mm to the 3 mm deflection at 1.7 ms.\n"
    )
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--mpirun", default="mpirun", help="MPI launcher command (mpirun)")
    ap.add_argument("--workdir", default="/tmp/pmpar-dart3d")
    ap.add_argument("--skip-runs", action="store_true")
    ap.add_argument("--cases", default=",".join(CASES), help="default,mass,fine")
    args = ap.parse_args(argv)
    args.cases = tuple(c for c in args.cases.split(",") if c)
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    FIGDIR.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(ROOT))
    info = run_all(args, work)
    from pmpar.io import open_run

    names = {m: s for m, s in PLATES.items()}
    todo = [n for n, *_ in case_runs(args.cases)]
    runs = {n: open_run(work / n) for n in todo}
    try:
        res = {n: analyse(runs[n]) for n in todo}
        for n in todo:
            res[n]["plate_theory"] = plate_theory(runs[n], 9 if n.endswith("_9layers") else 6)
        curves = fig_curves(res, names)
        plates = fig_plates(runs, res, names)
        from pmpar.io.plot import plot_energy

        for n in todo:
            plot_energy(runs[n], FIGDIR / f"{n}_energy.png", dpi=DPI)
        write_page(info, runs, res, names, args.cases, curves, plates)
    finally:
        for r in runs.values():
            r.close()
    print(f"make_dart3d_results: {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
