"""pmpar sweep: cases from axes, a table, a ranking, resume without re-running."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from conftest import ROOT, run_mpi

from pmpar import sweep


def _sweep(tmp_path, steps=20):
    """The retrofit-order sweep at r0 = 2 cm; at 300 steps (0.2 ms) the pulse has
    crossed the wall and the six orders differ at its back face."""
    p = tmp_path / "sw.toml"
    text = (ROOT / "jobs" / "sweep_retrofit_order.toml").read_text()
    text = text.replace(
        'base = "wall_retrofit.toml"', f'base = "{ROOT / "jobs" / "wall_retrofit.toml"}"'
    )
    text = text.replace(
        'set = ["output.every=1000"]',
        f'set = ["lattice.spacing=0.02", "run.steps={steps}", "run.t_end=0"]',
    )
    p.write_text(text.replace('"run.t_end=0"', '"output.every=0", "run.thermo_every=10"'))
    return p


def test_set_of_steps_replaces_t_end():
    from pmpar import deck

    d = deck.load(ROOT / "jobs" / "wall_retrofit.toml", ["run.steps=7"])
    assert d.run.steps == 7 and d.run.t_end is None


def test_cases_are_the_six_orders(tmp_path):
    sw = sweep.load(_sweep(tmp_path))
    assert len(sw.cases) == 6
    assert len({c.label for c in sw.cases}) == 6
    assert all(any(s.startswith("region.1.material=") for s in c.sets) for c in sw.cases)


def test_sweep_runs_ranks_by_the_metric_and_resumes(tmp_path, capsys):
    from pmpar.cli import main
    from pmpar.io import open_run

    path = _sweep(tmp_path, steps=300)
    # the base deck has t_end; the sweep sets steps: drop t_end via a local copy, and
    # take the lattice bound's step (the 52 us of blast these 300 steps were chosen for:
    # at the body's 3.3x longer step two of the orders come within 0.03 % of each other)
    base = tmp_path / "wall_retrofit.toml"
    base.write_text(
        (ROOT / "jobs" / "wall_retrofit.toml")
        .read_text()
        .replace("t_end =", "# t_end =")
        .replace('dt_from = "body"', 'dt_from = "lattice"')
    )
    path.write_text(path.read_text().replace(str(ROOT / "jobs" / "wall_retrofit.toml"), str(base)))
    assert main(["sweep", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.count("finished in") == 6
    sw = sweep.load(path)
    rows = list(csv.DictReader((sw.outdir / "summary.csv").open()))
    assert len(rows) == 6
    assert {
        "right_mid_max_displacement",
        "behind_mass",
        "behind_fragments",
        "broken_bonds",
        "wall_seconds",
    } <= set(rows[0])
    md = (sw.outdir / "summary.md").read_text()
    assert md.count("\n| ") == 7  # header + six ranked rows
    assert (sw.outdir / "ranking.png").stat().st_size > 5000
    # the metric of each case is its probe's largest displacement, from its own output
    metric = "right_mid_max_displacement"
    assert f"ranked by `{metric}`" in md
    by_label = {}
    for case, row in zip(sw.cases, rows, strict=True):
        assert row["label"] == case.label
        with open_run(sweep.case_dir(sw, case)) as run:
            u = run.series("right_mid")[1]
        assert float(row[metric]) == pytest.approx(np.sqrt((u**2).sum(axis=1)).max(), rel=1e-12)
        by_label[case.label] = float(row[metric])
    # the cases differ (the pulse has reached the back face) ...
    vals = sorted(by_label.values())
    assert min(np.diff(vals)) > 1e-3 * vals[-1], vals
    # ... and summary.md lists them from the smallest metric to the largest
    table = [ln.split("|") for ln in md.splitlines() if ln.startswith("| ") and "rank" not in ln]
    head = next(ln for ln in md.splitlines() if ln.startswith("| rank"))
    col = [c.strip() for c in head.split("|")].index("label")
    ranked = [cells[col].strip() for cells in table]
    assert [int(cells[1]) for cells in table] == [1, 2, 3, 4, 5, 6]
    assert ranked == sorted(by_label, key=by_label.get), (ranked, by_label)
    # resume: nothing finished is run again; a case cut off is
    (sweep.case_dir(sw, sw.cases[2]) / "summary.json").unlink()
    assert main(["sweep", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.count("skipped") == 5 and out.count("finished in") == 1


def test_emit_a_job_array(tmp_path, capsys):
    from pmpar.cli import main

    path = _sweep(tmp_path)
    assert main(["sweep", str(path), "--emit", "slurm", "--ranks", "8"]) == 0
    sw = sweep.load(path)
    script = (sw.outdir / "sweep.slurm.sh").read_text()
    assert "#SBATCH --array=0-5" in script and '--case "$SLURM_ARRAY_TASK_ID"' in script


def test_bad_sweep_files(tmp_path, capsys):
    from pmpar.cli import main

    p = tmp_path / "bad.toml"
    p.write_text('base = "nope.toml"\n[[axis]]\nkey = "run.steps"\nvalues = [1]\n')
    assert main(["sweep", str(p)]) == 2
    assert "base" in capsys.readouterr().err


@pytest.mark.mpi
def test_one_case_on_two_ranks(tmp_path):
    path = _sweep(tmp_path)
    base = tmp_path / "wall_retrofit.toml"
    base.write_text(
        (ROOT / "jobs" / "wall_retrofit.toml").read_text().replace("t_end =", "# t_end =")
    )
    path.write_text(path.read_text().replace(str(ROOT / "jobs" / "wall_retrofit.toml"), str(base)))
    r = run_mpi(2, ["-m", "pmpar", "sweep", str(path), "--case", "3"])
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.count("finished in") == 1
    sw = sweep.load(path)
    assert (sweep.case_dir(sw, sw.cases[3]) / "summary.json").exists()
