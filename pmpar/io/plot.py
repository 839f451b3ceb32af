"""``pmpar plot OUTDIR``: PNG pictures of a run (serial, no MPI needed).

Writes, by default into ``OUTDIR/plots/``:

``body_<step>.png``
    The particles in the x-y plane, coloured by fracture density (broken over
    original bonds, 0..1, the quantity of the paper's crack-pattern figures),
    for the chosen frames (default: first, middle and last). Each particle is
    drawn as the hexagonal Voronoi cell of the triangular lattice (side to side
    one lattice spacing), so the intact body looks solid and an opening crack
    shows as a gap. A 3D body is shown as a slice: the one fcc layer (a
    triangular lattice in x-y) nearest mid z, chosen at t = 0 so the same
    particles are followed. The title gives the time [ms] and the number of
    bonds broken up to the frame (a frame at step ``k`` is written after the
    bond forces of step ``k``, so it includes the bonds they broke). Without a
    ``fracture_density`` field the fracture density is rebuilt from the
    broken-bond log (it is the same number); if even that fails, the particles
    are coloured by material.
``energy.png``
    Kinetic, potential, total, broken-bond and external-work energies [J]
    against time [ms], and the balance total + broken - external (constant
    if energy is conserved).
``broken_bonds.png``
    Cumulative number of broken bonds against time [ms].
``fragments.png``
    Number of fragments and mass of the largest one against time [ms].
``probes.png``
    Every other time series of ``/observables`` (only if there are any).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

from ..errors import PmparError, RunError
from .reader import STANDARD_SERIES, Run, open_run

#: largest figure side given to the body [in]
BODY_INCHES = 7.0
#: hexagon marker size (circumradius * 2) per lattice spacing: flat-to-flat = 1 spacing
_HEX = 2.0 / math.sqrt(3.0)
_ENERGIES = (
    ("kinetic", "kinetic", "C0", "-"),
    ("potential", "potential", "C1", "-"),
    ("total", "total (kinetic + potential)", "k", "-"),
    ("broken_energy", "broken bonds", "C3", "-"),
    ("external_work", "external work", "C2", "-"),
)


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are :class:`PmparError` (one line, status 2)."""

    def error(self, message):
        raise PmparError(f"{self.prog}: {message} (see '{self.prog} --help')")


def _time(text: str) -> float:
    """A time with an optional unit (``2e-4``, ``2e-4s``, ``0.2ms``, ``200us``) in [s]."""
    m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*(s|ms|us|µs)?\s*", text)
    try:
        value = float(m.group(1)) if m else None
    except ValueError:
        value = None
    if value is None:
        raise argparse.ArgumentTypeError(f"not a time: {text!r} (e.g. 2e-4, 0.2ms)")
    scale = {None: 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}[m.group(2)]
    return value * scale


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="pmpar plot",
        description="PNG pictures of a run: the body coloured by fracture density, energies, "
        "broken bonds and any other time series.",
    )
    ap.add_argument("outdir", help="the run's output directory (holds particles.h5)")
    ap.add_argument(
        "--times",
        nargs="+",
        type=_time,
        default=[],
        metavar="T",
        help="draw the body at the frames nearest these times [s] (or with a unit: 0.2ms)",
    )
    ap.add_argument(
        "--frames",
        nargs="+",
        type=int,
        default=[],
        metavar="K",
        help="draw the body at these frame numbers (negative: from the end)",
    )
    ap.add_argument(
        "-o", "--pngdir", default=None, help="directory for the PNGs (default: OUTDIR/plots)"
    )
    ap.add_argument("--dpi", type=int, default=150, help="resolution [dots per inch] (150)")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run ``pmpar plot``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments after ``plot`` (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success; 2 for a user error (bad arguments, missing run), whose
        one-line message is printed to stderr.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
        if args.dpi < 20 or args.dpi > 1200:
            raise PmparError(f"pmpar plot: --dpi must be in 20..1200, got {args.dpi}")
        with open_run(args.outdir) as run:
            paths = plot_run(run, args.pngdir, frames=args.frames, times=args.times, dpi=args.dpi)
    except PmparError as e:
        print(f"pmpar: error: {e}", file=sys.stderr, flush=True)
        return e.exit_status
    except SystemExit as e:  # --help
        return int(e.code or 0)
    for p in paths:
        print(p)
    return 0


def plot_run(run: Run, pngdir=None, frames=(), times=(), dpi: int = 150) -> list[Path]:
    """Write all pictures of a run.

    Parameters
    ----------
    run : Run
        An open run (:func:`pmpar.io.reader.open_run`).
    pngdir : str or os.PathLike, optional
        Output directory (default: ``OUTDIR/plots``); created if needed.
    frames : sequence of int, optional
        Frames to draw the body at (negative from the end).
    times : sequence of float, optional
        Times [s]; the body is drawn at the nearest frame of each.
    dpi : int, optional
        Resolution [dots per inch].

    Returns
    -------
    list of pathlib.Path
        The PNG files written.
    """
    import matplotlib

    matplotlib.use("Agg")

    out = Path(pngdir) if pngdir is not None else run.outdir / "plots"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunError(f"pmpar plot: cannot create {out}: {e.strerror}") from None
    written = []
    chosen = choose_frames(run, frames, times)
    if not run.frames or "position" not in run.fields:
        print(
            f"pmpar plot: {run.path} has no position frames (output.fields): no body pictures",
            file=sys.stderr,
        )
        chosen = []
    bonds = run.broken_bonds()
    for k in chosen:
        written.append(plot_body(run, k, out / f"body_{int(run.steps[k])}.png", dpi, bonds))
    if any(n in run.series_names for n, *_ in _ENERGIES):
        written.append(plot_energy(run, out / "energy.png", dpi))
    if "broken_bonds" in run.series_names or len(bonds):
        written.append(plot_broken(run, out / "broken_bonds.png", dpi, bonds))
    frag = [n for n in ("fragments", "largest_fragment_mass") if n in run.series_names]
    if frag:
        written.append(plot_probes(run, frag, out / "fragments.png", dpi))
    skip = set(STANDARD_SERIES) | {"fragments", "largest_fragment_mass", "fragment_masses"}
    others = [n for n in run.series_names if n not in skip]
    if others:
        written.append(plot_probes(run, others, out / "probes.png", dpi))
    return written


def choose_frames(run: Run, frames=(), times=()) -> list[int]:
    """Frame indices to draw: the given frames and times, else first, middle and last.

    Returns
    -------
    list of int
        Sorted, distinct indices in ``0..run.frames-1``.
    """
    if not run.frames:
        return []
    picked = [run.frame_index(k) for k in frames] + [run.frame_at(t) for t in times]
    if not frames and not times:
        picked = [0, (run.frames - 1) // 2, run.frames - 1]
    return sorted(set(picked))


# ----------------------------------------------------------------------
def _slice_3d(run: Run) -> tuple[np.ndarray, str]:
    """Particles of the fcc layer nearest mid z at t = 0, and a caption."""
    z0 = run.position(0)[:, 2]
    layer = run.spacing * math.sqrt(2.0 / 3.0)  # distance between (111) layers [m]
    mid = 0.5 * (z0.min() + z0.max()) if len(z0) else 0.0
    if len(z0):
        mid = z0[np.argmin(np.abs(z0 - mid))]
    sel = np.nonzero(np.abs(z0 - mid) < 0.5 * layer)[0]
    caption = (
        f"3D body, slice: the lattice layer at z = {mid * 1e3:.3g} mm "
        f"({len(sel)} of {run.n_particles} particles, picked at t = 0)"
    )
    return sel, caption


def _count_before(bonds: np.ndarray, step: int) -> int:
    """Bonds broken up to a frame at ``step`` (those logged at that step or before)."""
    return int(np.searchsorted(bonds["step"], step, side="right")) if len(bonds) else 0


def _view(run: Run, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Limits [m] of the picture: the box and the particles, at most 50 % beyond the box."""
    r0 = run.spacing
    o = run.origin[:2]
    size = np.asarray(run.box[:2], dtype=float) if run.box is not None else np.ptp(xy, axis=0)
    lo = np.minimum(o, xy.min(axis=0)) if len(xy) else o
    hi = np.maximum(o + size, xy.max(axis=0)) if len(xy) else o + size
    lo = np.maximum(lo, o - 0.5 * size) - r0
    hi = np.minimum(hi, o + 1.5 * size) + r0
    return lo, hi


def plot_body(run: Run, frame: int, path: Path, dpi: int = 150, bonds=None) -> Path:
    """Draw the particles of one frame coloured by fracture density.

    Parameters
    ----------
    run : Run
    frame : int
        Frame index.
    path : pathlib.Path
        PNG to write.
    dpi : int, optional
        Resolution [dots per inch].
    bonds : ndarray, optional
        ``run.broken_bonds()`` (read if not given).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap

    k = run.frame_index(frame)
    step, t = int(run.steps[k]), float(run.times[k])
    bonds = run.broken_bonds() if bonds is None else bonds
    nb = _count_before(bonds, step)
    x = run.position(k)
    if run.dim == 3:
        sel, caption = _slice_3d(run)
    else:
        sel, caption = np.arange(run.n_particles), "2D body"
    xy = x[sel, :2]
    lo, hi = _view(run, xy)
    span = hi - lo
    outside = int(np.count_nonzero(np.any((xy < lo) | (xy > hi), axis=1)))

    # figure: the body as large as BODY_INCHES allows, colour bar on the right
    scale = BODY_INCHES / max(span)  # inches per metre
    axw, axh = max(span[0] * scale, 2.5), max(span[1] * scale, 2.5)
    left, right, bottom, top = 0.75, 1.45, 0.55, 1.0
    fw, fh = left + axw + right, bottom + axh + top
    fig = plt.figure(figsize=(fw, fh), dpi=dpi)
    ax = fig.add_axes((left / fw, bottom / fh, axw / fw, axh / fh))
    cax = fig.add_axes(((left + axw + 0.2) / fw, bottom / fh, 0.18 / fw, axh / fh))
    ax.set_xlim(lo[0] * 1e3, hi[0] * 1e3)
    ax.set_ylim(lo[1] * 1e3, hi[1] * 1e3)
    ax.set_aspect("equal", adjustable="box")  # never crop the limits
    ax.apply_aspect()
    bbox = ax.get_window_extent()
    px_per_mm = bbox.width / (ax.get_xlim()[1] - ax.get_xlim()[0])
    # hexagon flat-to-flat = one spacing (a little more, to close antialiasing seams); >= 1.2 px
    size_pt = max(_HEX * 1.04 * run.spacing * 1e3 * px_per_mm, 1.2) * 72.0 / dpi
    common = dict(s=size_pt**2, marker="h", linewidths=0, rasterized=True)

    c, what = None, "fracture density"
    if "fracture_density" in run.fields:
        c = run.fracture_density(k)[sel]
    else:
        try:
            c = run.fracture_density_from_log(k)[sel]
            what = "fracture density (from the broken-bond log)"
        except (PmparError, ValueError, KeyError):
            c = None
    if c is not None:
        order = np.argsort(c, kind="stable")  # damaged particles drawn last, on top
        sc = ax.scatter(
            xy[order, 0] * 1e3,
            xy[order, 1] * 1e3,
            c=c[order],
            cmap="viridis",
            vmin=0,
            vmax=1,
            **common,
        )
        cb = fig.colorbar(sc, cax=cax)
        cb.set_label("fracture density (broken / original bonds)")
    else:
        names = list(run.species_names) or ["material"]
        nm = len(names)
        base = plt.get_cmap("tab10" if nm <= 10 else "tab20")
        cmap = ListedColormap([base(i % base.N) for i in range(nm)])
        norm = BoundaryNorm(np.arange(nm + 1) - 0.5, nm)
        sc = ax.scatter(
            xy[:, 0] * 1e3, xy[:, 1] * 1e3, c=run.species[sel], cmap=cmap, norm=norm, **common
        )
        cb = fig.colorbar(sc, cax=cax, ticks=np.arange(nm))
        cb.ax.set_yticklabels(names)
        cb.set_label("material")
        what = "material (no fracture density)"

    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    extra = f"; {outside} particles outside the view" if outside else ""
    ax.set_title(
        f"t = {t * 1e3:.4g} ms (step {step}): {nb} broken bonds\n"
        f"{caption}\ncoloured by {what}{extra}",
        fontsize=9,
    )
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _ms(t: np.ndarray) -> np.ndarray:
    return np.asarray(t, dtype=float) * 1e3


def _style(n: int) -> dict:
    return dict(marker="o", ms=3) if n < 40 else {}


def plot_energy(run: Run, path: Path, dpi: int = 150) -> Path:
    """Energies [J] against time [ms] (``energy.png``); returns ``path``."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=dpi, layout="constrained")
    have = {}
    for name, label, color, ls in _ENERGIES:
        if name in run.series_names:
            t, v = run.series(name)
            have[name] = (t, v)
            # total under the others (it is kinetic + potential, often on top of kinetic)
            wide = dict(lw=3.5, alpha=0.35, zorder=1) if name == "total" else dict(zorder=2)
            ax.plot(_ms(t), v, ls, color=color, label=label, **wide, **_style(len(t)))
    if all(n in have for n in ("total", "broken_energy", "external_work")):
        t = have["total"][0]
        n = min(len(have[k][1]) for k in ("total", "broken_energy", "external_work"))
        bal = have["total"][1][:n] + have["broken_energy"][1][:n] - have["external_work"][1][:n]
        ax.plot(_ms(t[:n]), bal, "--", color="0.5", label="balance: total + broken - external")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("energy [J]")
    ax.set_title(f"energies: {run.outdir.name}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_broken(run: Run, path: Path, dpi: int = 150, bonds=None) -> Path:
    """Cumulative broken bonds against time [ms] (``broken_bonds.png``); returns ``path``."""
    import matplotlib.pyplot as plt

    bonds = run.broken_bonds() if bonds is None else bonds
    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=dpi, layout="constrained")
    if len(bonds):
        steps, first = np.unique(bonds["step"], return_index=True)
        count = np.searchsorted(bonds["step"], steps, side="right")
        t = np.concatenate([[0.0], bonds["time"][first]])
        ax.step(
            _ms(t),
            np.concatenate([[0], count]),
            where="post",
            color="C3",
            label="event log (every step)",
        )
    if "broken_bonds" in run.series_names:
        t, v = run.series("broken_bonds")
        ax.plot(_ms(t), v, "o", ms=4, color="k", mfc="none", label="thermo series")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("broken bonds (cumulative)")
    ax.set_title(f"broken bonds: {run.outdir.name}", fontsize=10)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_probes(run: Run, names: list[str], path: Path, dpi: int = 150) -> Path:
    """Non-standard time series, one panel each (``probes.png``); returns ``path``."""
    import matplotlib.pyplot as plt

    n = len(names)
    size = (7.5, 1.0 + 2.2 * n)
    fig, axes = plt.subplots(
        n, 1, figsize=size, dpi=dpi, sharex=True, layout="constrained", squeeze=False
    )
    for ax, name in zip(axes[:, 0], names, strict=True):
        t, v = run.series(name)
        v = np.asarray(v, dtype=float).reshape(len(t), -1)
        for j in range(v.shape[1]):
            label = f"[{j}]" if v.shape[1] > 1 else None
            ax.plot(_ms(t), v[:, j], label=label, **_style(len(t)))
        unit = run.series_unit(name)
        ax.set_ylabel(f"{name} [{unit}]" if unit else name)
        ax.grid(alpha=0.3)
        if v.shape[1] > 1:
            ax.legend(fontsize=7, ncols=min(v.shape[1], 6))
    axes[-1, 0].set_xlabel("time [ms]")
    fig.suptitle(f"other time series: {run.outdir.name}", fontsize=10)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
