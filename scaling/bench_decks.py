"""Time to solution of the decks users run: every deck of jobs/, as ``pmpar run`` runs it.

usage: python scaling/bench_decks.py [--ranks 2] [--decks jobs/a.toml ...]
       [--set key=value ...] [--upscale N] [--root DIR] [--json FILE]

Runs each deck (all of ``ROOT/jobs/*.toml`` but sweeps) under ``mpirun -n
RANKS`` with ``pmpar run`` in a scratch directory, output and thermo as the
deck asks, and reads from its log: particles, dt, steps, the loop's wall time
and particle-steps/s, rebuilds, and the timing table's sections (in % of the
loop). ``outside`` is the share of the loop outside the force, contact and
leapfrog kernels (loads, probes, halo waits, rebuilds, output, dt checks, the
rest of the Python step).

``--root DIR`` runs the code and the decks of another checkout (a git
worktree of an older commit, with ``PYTHONPATH=DIR``): the "before" of a
before/after table, measured back to back with the same interpreter.
``--upscale N`` raises each deck's resolution with ``--set
lattice.spacing=r0/f`` so that it has about ``N`` particles (2D: ``f =
sqrt(N/n)``, 3D: ``f = (N/n)^(1/3)``; the physics of the deck is unchanged,
its constants are not refitted: a throughput run, not a result) and stops it
after ``--steps`` steps (the first steps of the run, before most of the
damage: say so), or runs it to its end with ``--steps 0``.

Each record (JSON lines in ``--json``) also has the full-size estimate where
the deck states one (``FULL`` below): particles and steps at that spacing
(the step scales with r0) and the core-hours at this run's particle-steps per
core, which assumes the weak-scaling efficiency of scaling/README.md's
"Strong and weak scaling".
"""

from __future__ import annotations

import argparse
import glob
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import mpi_env, record

#: the full-size settings the decks name in their comments (spacing [m], t_end [s]
#: or None for the deck's own); decks that state none are left out of the estimate
FULL = {
    "wall_homogeneous": (5e-4, None),
    "wall_retrofit": (5e-4, None),
    "wall_retrofit_fig9": (5e-4, None),
    "wall3d_homogeneous": (1.25e-3, 0.025),
    "wall3d_retrofit": (1.25e-3, 0.025),
    "wall3d_retrofit_fig9": (1.25e-3, 0.025),
    "punch": (2.5e-4, None),
    "epoxy_holes": (2e-4, None),
    "nylon_indenter": (1e-4, None),
    "vinylester_indenter": (1e-4, None),
}

_NUM = r"([-+0-9.eE]+)"


def parse_log(text: str) -> dict:
    """Particles, dt, steps, loop time, rate and the timing table from a ``pmpar run`` log."""
    out: dict = {}
    m = re.search(r"pmpar: (\d+) particles \((\w+), r0 = " + _NUM + r" m\) on (\d+) rank", text)
    if m:
        out |= {"particles": int(m[1]), "kind": m[2], "r0": float(m[3]), "ranks": int(m[4])}
    m = re.search(r"\n  dt = " + _NUM + r" s \(", text)
    if m:
        out["dt"] = float(m[1])
    m = re.search(
        r"loop time " + _NUM + r" s for (\d+) steps of (\d+) particles \(" + _NUM
        + r" particle-steps/s\), (\d+) rebuilds, start-up " + _NUM + " s",
        text,
    )  # fmt: skip
    if m:
        out |= {"loop_s": float(m[1]), "steps": int(m[2]), "rate": float(m[4]),
                "rebuilds": int(m[5]), "startup_s": float(m[6])}  # fmt: skip
    sections = {}
    if "\nsection " in text:
        for line in text.split("\nsection ", 1)[1].splitlines()[1:]:
            parts = line.split()
            if len(parts) < 2 or not re.fullmatch(r"[a-z_]+", parts[0]):
                break
            if parts[0] == "other":
                sections["other"] = float(parts[1])
                break
            sections[parts[0]] = float(parts[2])  # the mean over ranks [s]
    if sections and "loop_s" in out:
        loop = out["loop_s"]
        if "other" not in sections:  # an older table: the rest is the loop's remainder
            sections["other"] = max(loop - sum(sections.values()), 0.0)
        out["sections_pct"] = {k: round(100 * v / loop, 1) for k, v in sections.items()}
        kernels = sum(sections.get(k, 0.0) for k in ("force", "contact", "integrate"))
        # an older table counts contact and loads' apply inside "force" and left the
        # thermo sums, measurements and dt checks untimed (so in the remainder)
        out["outside_pct"] = round(100 * (1 - kernels / loop), 1)
        out["old_table"] = "contact" not in sections
    m = re.search(r"results: \S+ +\((\d+) bonds broken\)", text)
    if m:
        out["broken"] = int(m[1])
    return out


def full_size(name: str, rec: dict) -> dict:
    """Particles, steps and core-hours of the deck's full-size setting (``FULL``)."""
    if name not in FULL or "rate" not in rec:
        return {}
    r0_full, t_full = FULL[name]
    dim = 3 if rec["kind"] == "fcc" else 2
    f = rec["r0"] / r0_full
    n = rec["particles"] * f**dim
    t_end = rec["steps"] * rec["dt"]
    steps = rec["steps"] * f * (t_full / t_end if t_full else 1.0)
    per_core = rec["rate"] / rec["ranks"]
    return {"full_particles": n, "full_steps": steps, "full_spacing": r0_full,
            "full_core_hours": n * steps / per_core / 3600.0}  # fmt: skip


def run_deck(path: Path, a, root: Path, scratch: Path) -> dict:
    """One deck under mpirun; its log parsed (stdout and stderr kept on failure)."""
    sets = list(a.set)
    if a.upscale:
        if path.stem not in a.sizes:
            raise SystemExit(f"--upscale: no particle count of {path.stem} in --sizes")
        kind, r0, n = a.sizes[path.stem]
        f = (a.upscale / n) ** (1.0 / (3 if kind == "fcc" else 2))
        sets += [f"lattice.spacing={r0 / f:.6g}"]
        if a.steps:  # (0: to the deck's own end)
            sets += [f"run.steps={a.steps}"]
    env = mpi_env()
    env["PYTHONPATH"] = str(root)
    cmd = ["mpirun", "-n", str(a.ranks), sys.executable, "-m", "pmpar", "run", str(path),
           "-o", str(scratch / path.stem), "--overwrite"]  # fmt: skip
    for s in sets:
        cmd += ["--set", s]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=scratch)
    wall = time.perf_counter() - t
    code = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()  # fmt: skip
    rec = {"deck": path.stem, "code": code or str(root), "sets": sets, "wall_s": round(wall, 1),
           "returncode": r.returncode}  # fmt: skip
    rec |= parse_log(r.stdout)
    if r.returncode != 0 or "rate" not in rec:
        rec["error"] = (r.stderr or r.stdout)[-400:]
    if not a.upscale:
        rec |= full_size(path.stem, rec)
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--decks", nargs="*", default=None, help="deck files (default: ROOT/jobs/*)")
    ap.add_argument("--set", action="append", default=[], help="override for every deck")
    ap.add_argument("--upscale", type=float, default=0.0, help="about this many particles")
    ap.add_argument("--steps", type=int, default=400, help="steps of an --upscale run (0: all)")
    ap.add_argument("--sizes", default=None, help="JSON lines of a default-size run (--upscale)")
    ap.add_argument("--root", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--json", default=None)
    ap.add_argument("--label", default="", help="a name for this set of runs (before, after)")
    a = ap.parse_args()
    root = Path(a.root).resolve()
    decks = [Path(p).resolve() for p in (a.decks or sorted(glob.glob(str(root / "jobs/*.toml"))))]
    decks = [p for p in decks if "sweep" not in p.stem]
    sizes = {}
    if a.upscale:
        if not a.sizes:
            raise SystemExit("--upscale needs --sizes FILE: the records of a default-size run")
        for line in Path(a.sizes).read_text().splitlines():
            r = json.loads(line)
            if "particles" in r and not r.get("sets"):
                sizes[r["deck"]] = (r["kind"], r["r0"], r["particles"])
    a.sizes = sizes
    with tempfile.TemporaryDirectory(prefix="pmpar-bench-decks-") as tmp:
        for p in decks:
            rec = run_deck(p, a, root, Path(tmp))
            rec["label"] = a.label
            record(rec, a.json)


if __name__ == "__main__":
    main()
