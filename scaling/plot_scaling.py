"""Figures and Markdown tables of the scaling study of ``bench_scaling.py``.

usage: python scaling/plot_scaling.py [--json scaling/results/scaling.json]
       [--outdir scaling/figures] [--run-id ID] [--markdown]

Reads the JSON-lines file of ``bench_scaling.py`` (the latest record of every
(study, kind, ranks) point, so a re-run replaces the points it measured) and
writes, with matplotlib's Agg backend,

* ``strong.png`` and ``weak.png``: efficiency against ranks (with the ideal,
  1) and particle-steps/s against ranks (with the ideal, linear in the ranks
  from the point of fewest ranks); one line per lattice kind;
* ``breakdown.png``: stacked bars of the seconds per step of every section
  (force, integrate, halo, rebuild, other = loop wall time minus the timed
  sections) for every (study, kind, ranks) point, and the same as a share of the loop.

With ``--markdown`` it also prints the tables for ``scaling/README.md``: a
header line with the date, machine, cpu and commit of the records, the
efficiency table, the per-section breakdown and links to the figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from bench_scaling import (  # noqa: E402
    BRK_HEAD,
    EFF_HEAD,
    SECTIONS,
    breakdown,
    efficiency,
    load,
    print_tables,
    table_rows,
)

HERE = Path(__file__).resolve().parent
COLORS = {
    "force": "tab:blue",
    "integrate": "tab:orange",
    "halo": "tab:green",
    "rebuild": "tab:red",
    "other": "tab:gray",
}
MARKERS = {"fcc": "o", "triangular": "s"}


def series(records, study):
    """The points of one study, grouped by lattice kind.

    Parameters
    ----------
    records : list of dict
        Scaling records (see ``bench_scaling.load``).
    study : str
        ``"strong"`` or ``"weak"``.

    Returns
    -------
    dict
        ``kind -> records`` sorted by ranks.
    """
    out = defaultdict(list)
    for r in records:
        if r["study"] == study:
            out[r["kind"]].append(r)
    return {k: sorted(v, key=lambda r: r["ranks"]) for k, v in sorted(out.items())}


def plot_study(records, study, path):
    """Efficiency and rate against ranks of one study.

    Parameters
    ----------
    records : list of dict
        Scaling records.
    study : str
        ``"strong"`` or ``"weak"``.
    path : Path
        PNG to write.

    Returns
    -------
    bool
        Whether there was anything to plot.
    """
    by_kind = series(records, study)
    if not by_kind:
        return False
    eff = efficiency(records)
    fig, (ax_e, ax_r) = plt.subplots(1, 2, figsize=(10, 4.2))
    ranks = sorted({r["ranks"] for v in by_kind.values() for r in v})
    for kind, recs in by_kind.items():
        p = [r["ranks"] for r in recs]
        rate = [r["particle_steps_per_s"] for r in recs]
        m = MARKERS.get(kind, "^")
        (line,) = ax_e.plot(p, [eff[id(r)] for r in recs], marker=m, label=kind)
        n = recs[0]["particles"] if study == "strong" else recs[0]["particles"] // recs[0]["ranks"]
        ax_r.plot(p, rate, marker=m, color=line.get_color(), label=f"{kind} ({n:.3g})")
        ax_r.plot(
            p,
            [rate[0] * q / p[0] for q in p],
            ls="--",
            lw=1,
            color=line.get_color(),
            label=f"{kind}, ideal",
        )
    ax_e.axhline(1.0, color="k", ls="--", lw=1, label="ideal")
    ax_e.set_ylim(0, max(1.2, max(eff[id(r)] for v in by_kind.values() for r in v) * 1.1))
    ax_e.set_ylabel("efficiency")
    ax_r.set_ylabel("particle-steps/s")
    ax_r.set_ylim(bottom=0)
    for ax in (ax_e, ax_r):
        ax.set_xlabel("MPI ranks")
        ax.set_xticks(ranks)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    what = "particles" if study == "strong" else "particles per rank"
    ax_r.set_title(f"rate (legend: {what})", fontsize=10)
    ax_e.set_title(
        "strong: r(P) / (P r(1))" if study == "strong" else "weak: (r(P) / P) / r(1)",
        fontsize=10,
    )
    fig.suptitle(textwrap.fill(f"{study} scaling, {header(records)}", 140), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_breakdown(records, path):
    """Stacked bars of the per-section time of every point.

    Parameters
    ----------
    records : list of dict
        Scaling records.
    path : Path
        PNG to write.
    """
    labels = [f"{r['study']}\n{r['kind']}\nP={r['ranks']}" for r in records]
    parts = [breakdown(r) for r in records]
    fig, (ax_s, ax_p) = plt.subplots(
        2, 1, figsize=(max(7.0, 1.1 * len(records) + 3), 7.5), sharex=True
    )
    x = range(len(records))
    bottom_s = [0.0] * len(records)
    bottom_p = [0.0] * len(records)
    for s in (*SECTIONS, "other"):
        # "other" can come out slightly negative (timer rounding, or records with
        # per-rank maxima); a bar cannot show that, so it is drawn as zero
        ms = [1e3 * max(b[s], 0.0) for b in parts]
        pct = [100 * max(b[s], 0.0) / b["total"] for b in parts]
        ax_s.bar(x, ms, bottom=bottom_s, color=COLORS[s], label=s)
        ax_p.bar(x, pct, bottom=bottom_p, color=COLORS[s], label=s)
        bottom_s = [a + b for a, b in zip(bottom_s, ms, strict=True)]
        bottom_p = [a + b for a, b in zip(bottom_p, pct, strict=True)]
    ax_s.plot(x, [1e3 * b["total"] for b in parts], "k_", ms=30, mew=2, label="loop wall")
    ax_s.set_ylabel("ms per step")
    ax_p.set_ylabel("% of the loop")
    ax_p.set_ylim(0, max(105.0, 1.03 * max(bottom_p)))
    ax_p.set_xticks(list(x), labels, fontsize=8)
    ax_s.set_ylim(0, 1.12 * max(*bottom_s, *(1e3 * b["total"] for b in parts)))
    ax_s.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax in (ax_s, ax_p):
        ax.grid(axis="y", alpha=0.3)
    ax_s.set_title(
        "per-section time, average over ranks (other = wall - sum)",
        fontsize=9,
    )
    fig.suptitle(textwrap.fill(header(records), 140), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def distinct(records, key):
    """The distinct values of one field, in the order of first appearance.

    Parameters
    ----------
    records : list of dict
        Scaling records.
    key : str
        Field name.

    Returns
    -------
    str
        The values joined by ``", "`` (``"?"`` if the field is missing).
    """
    vals = []
    for r in records:
        v = str(r.get(key, "?"))
        if v not in vals:
            vals.append(v)
    return ", ".join(vals)


def code(records):
    """The commit of the records, and whether the working tree differed from it.

    Parameters
    ----------
    records : list of dict
        Scaling records.

    Returns
    -------
    str
        E.g. ``"c76fe02"`` or ``"c76fe02 + uncommitted changes (pmpar/sim.py; tree
        6f9d2e16dc68)"``; several trees are listed when the code changed between points.
    """
    text = distinct(records, "commit")
    dirty = sorted({f for r in records for f in (r.get("dirty") or [])})
    trees = distinct([r for r in records if r.get("dirty")], "tree_sha1")
    if dirty:
        text += f" + uncommitted changes ({', '.join(dirty)}; tree {trees})"
    return text


def header(records):
    """One line naming where and when the records were measured.

    Parameters
    ----------
    records : list of dict
        Scaling records.

    Returns
    -------
    str
        Date, machine, cpu, commit, steps and repeats (several values are
        listed when the records differ).
    """
    return (
        f"{distinct(records, 'date')}, machine {distinct(records, 'machine')} "
        f"({distinct(records, 'cpu')}), commit {code(records)}, "
        f"{distinct(records, 'steps')} steps per loop, best of {distinct(records, 'repeat')}"
    )


def markdown(records, figdir):
    """Markdown block for ``scaling/README.md``.

    Parameters
    ----------
    records : list of dict
        Scaling records.
    figdir : str
        Directory of the PNGs, relative to ``scaling/``.

    Returns
    -------
    str
        Header line, efficiency table, breakdown table and figure links.
    """

    def md(head, rows, right):
        out = ["| " + " | ".join(head) + " |"]
        out.append("|" + "|".join("---:" if i in right else "---" for i in range(len(head))) + "|")
        out += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(out)

    eff, brk = table_rows(records)
    lines = [
        f"Measured {distinct(records, 'date')} on `{distinct(records, 'machine')}` "
        f"({distinct(records, 'cpu')}), commit "
        f"{code(records)}; `bench_throughput.py`, "
        f"{distinct(records, 'steps')} steps per loop, best of {distinct(records, 'repeat')} "
        "loops. Efficiency: strong r(P) / (P r(1)), weak (r(P) / P) / r(1), "
        'r = particle-steps/s. "weak (=strong)": the same run as the strong point. '
        "Others' cores: cores that other processes used while the point ran.",
        "",
        md(EFF_HEAD, eff, right=set(range(2, len(EFF_HEAD)))),
        "",
        "Per-section time, ms per step (% of the loop), each section the average over "
        "ranks (a rank waiting for its neighbour shows it as halo time); other = loop "
        "wall time - sum of the sections; rebuilds over the whole run.",
        "",
        md(BRK_HEAD, brk, right=set(range(2, len(BRK_HEAD)))),
        "",
    ]
    for name in ("strong", "weak", "breakdown"):
        lines.append(f"![{name}]({figdir}/{name}.png)")
    return "\n".join(lines)


def main(argv=None) -> None:
    """Write the PNGs, print the tables (and the Markdown with ``--markdown``).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description="Plots and tables of bench_scaling.py results.")
    ap.add_argument(
        "--json",
        default=str(HERE / "results" / "scaling.json"),
        help="JSON lines of bench_scaling.py (default: %(default)s)",
    )
    ap.add_argument(
        "--outdir",
        default=str(HERE / "figures"),
        help="where the PNGs go (default: %(default)s)",
    )
    ap.add_argument("--run-id", default=None, help="only the records of this bench_scaling.py run")
    ap.add_argument(
        "--markdown", action="store_true", help="print Markdown tables for scaling/README.md"
    )
    a = ap.parse_args(argv)
    records = load(a.json, run_id=a.run_id)
    if not records:
        ap.error(f"{a.json}: no scaling records" + (f" of run {a.run_id}" if a.run_id else ""))
    out = Path(a.outdir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for study in ("strong", "weak"):
        if plot_study(records, study, out / f"{study}.png"):
            written.append(out / f"{study}.png")
    plot_breakdown(records, out / "breakdown.png")
    written.append(out / "breakdown.png")
    if a.markdown:
        rel = os.path.relpath(out.resolve(), HERE)
        print(markdown(records, Path(rel).as_posix()))
    else:
        print(header(records))
        print_tables(records)
    print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)


if __name__ == "__main__":
    main()
