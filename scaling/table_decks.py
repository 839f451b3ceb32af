"""Markdown tables of ``bench_decks.py`` records (scaling/README.md, "The decks users run").

usage: python scaling/table_decks.py DECKS.jsonl [--upscaled UP.jsonl] [--blocks BLOCK.jsonl]
       [--labels c1dcabc,a3e5064,HEAD]

Prints, per deck, the loop rate (particle-steps/s), wall time and the share of
the loop outside the force, contact and leapfrog kernels for each label
(measured back to back), the ratio of the last label's rate to each other's,
the sections of the last label, and the full-size core-hours; with
``--upscaled`` the rates at about 1e5 particles per rank against the pristine
block of the same dimension (``--blocks``: ``bench_throughput.py`` records).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _load(path: str) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def _g(x: float) -> str:
    return f"{x:.3g}" if x is not None else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("decks")
    ap.add_argument("--upscaled", default=None)
    ap.add_argument("--blocks", default=None)
    ap.add_argument("--labels", default="c1dcabc,a3e5064,HEAD")
    a = ap.parse_args()
    labels = a.labels.split(",")
    recs = {(r["label"], r["deck"]): r for r in _load(a.decks) if "rate" in r}
    decks = sorted({d for _, d in recs})
    last = labels[-1]

    head = " | ".join(f"{lb}: p-steps/s, wall, outside" for lb in labels)
    ratios = " | ".join(f"{last} / {lb}" for lb in labels[:-1])
    print(f"| deck | particles (at {last}) | steps | {head} | {ratios} |")
    print("|---|---:|---:|" + "---|" * len(labels) + "---:|" * (len(labels) - 1))
    for d in decks:
        r_last = recs.get((last, d))
        cells = []
        for lb in labels:
            r = recs.get((lb, d))
            cells.append(
                f"{_g(r['rate'])}, {r['loop_s']:.1f} s, {r['outside_pct']:.0f} %" if r else "-"
            )
        ratio = " | ".join(
            f"{r_last['rate'] / recs[(lb, d)]['rate']:.2f}×" if r_last and (lb, d) in recs else "-"
            for lb in labels[:-1]
        )
        n = r_last["particles"] if r_last else "-"
        steps = r_last["steps"] if r_last else "-"
        print(f"| {d} | {n} | {steps} | " + " | ".join(cells) + f" | {ratio} |")

    print()
    sec = None
    for d in decks:
        r = recs.get((last, d))
        if not r:
            continue
        if sec is None:
            sec = list(r["sections_pct"])
            print(f"| deck ({last}) | " + " | ".join(sec) + " | rebuilds | dt [s] |")
            print("|---|" + "---:|" * (len(sec) + 2))
        pct = r["sections_pct"]
        print(
            f"| {d} | " + " | ".join(f"{pct.get(k, 0):.1f}" for k in sec)
            + f" | {r['rebuilds']} | {r['dt']:.3g} |"
        )  # fmt: skip

    print()
    print("| deck | full-size spacing [m] | particles | steps | core-hours (at the rate above) |")
    print("|---|---:|---:|---:|---:|")
    for d in decks:
        r = recs.get((last, d))
        if r and "full_core_hours" in r:
            print(
                f"| {d} | {r['full_spacing']:g} | {r['full_particles']:.3g} | "
                f"{r['full_steps']:.3g} | {r['full_core_hours']:.3g} |"
            )

    if a.upscaled:
        blocks = _load(a.blocks) if a.blocks else []
        print()
        print("| deck | particles | steps | p-steps/s | outside | pristine block | share |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for r in sorted(_load(a.upscaled), key=lambda r: r["deck"]):
            if "rate" not in r:  # (failed or stopped: said in the text)
                continue
            # the block of this dimension nearest in size
            same = [b for b in blocks if b.get("kind") == r["kind"]]
            b = min(same, key=lambda b: abs(b["particles"] - r["particles"]), default=None)
            rate_b = b["particle_steps_per_s"] if b else None
            share = f"{100 * r['rate'] / rate_b:.0f} %" if rate_b else "-"
            print(
                f"| {r['deck']} | {r['particles']} | {r['steps']} | {_g(r['rate'])} | "
                f"{r['outside_pct']:.0f} % | {_g(rate_b)} | {share} |"
            )


if __name__ == "__main__":
    main()
