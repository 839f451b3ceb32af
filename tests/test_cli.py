"""Command line: info, a failing rank aborts the job, demo deck runs on 2 ranks."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from conftest import ROOT, SCRIPTS


def test_info_reports_parallel_hdf5(capsys):
    from pmpar.cli import main

    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "parallel (MPI): yes" in out
    assert "Open MPI" in out or "MPI" in out
    assert "numba threads" in out


@pytest.mark.mpi
def test_exception_on_one_rank_aborts_the_job(mpirun):
    r = mpirun(2, [str(SCRIPTS / "fail_on_one_rank.py")], timeout=120)
    assert r.returncode != 0
    assert "injected failure on the last rank" in r.stderr


@pytest.mark.mpi
def test_too_many_ranks_for_the_body_is_a_clean_error(tmp_path, mpirun):
    deck = tmp_path / "thin.toml"
    deck.write_text(
        (ROOT / "jobs" / "punch.toml")
        .read_text()
        .replace("t_end = 4.0e-4", "steps = 2")
        .replace("size = [0.20, 0.30]", "size = [0.20, 0.006]")
    )
    r = mpirun(
        3,
        [
            "-m",
            "pmpar",
            "run",
            str(deck),
            "-o",
            str(tmp_path / "o"),
            "--quiet",
            "--set",
            'decomposition.axis="y"',
        ],
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    # mpirun adds its own banner about the non-zero exit; pmpar says one line, once
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("pmpar:")]
    assert lines == [lines[0]] and lines[0].startswith("pmpar: error: decomposition:"), r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.mpi
def test_demo_deck_runs_on_two_ranks_and_reports_progress(tmp_path, mpirun):
    r = mpirun(
        2,
        [
            "-m",
            "pmpar",
            "run",
            str(ROOT / "jobs" / "punch.toml"),
            "-o",
            str(tmp_path / "demo"),
            "--set",
            "run.t_end=2e-5",
        ],
        timeout=240,
    )
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "p-steps/s" in out and "ETA" in out
    for section in ("force", "integrate", "halo", "rebuild", "output"):
        assert f"\n{section} " in out
    assert f"results: {tmp_path / 'demo' / 'particles.h5'}" in out
    # the progress lines report the run: each thermo line holds the numbers written to
    # /observables at its step (to the 6 digits printed)
    rows = [ln.split() for ln in out.splitlines() if ln.split() and ln.split()[0].isdigit()]
    rows = [r for r in rows if len(r) == 11]
    from pmpar.io import open_run

    with open_run(tmp_path / "demo") as run:
        steps = run.series_steps("total")
        assert [int(r[0]) for r in rows] == list(steps) and len(steps) >= 2
        for col, name in enumerate(
            ("time", "kinetic", "potential", "total", "broken_energy", "external_work"), 1
        ):
            want = run.series("total")[0] if name == "time" else run.series(name)[1]
            got = [float(r[col]) for r in rows]
            rtol = 1e-4 if name == "time" else 1e-5
            np.testing.assert_allclose(got, want, rtol=rtol, atol=1e-300, err_msg=name)
        # balance: % of the larger of |E0| and the largest |external_work| so far
        work = np.maximum.accumulate(np.abs(run.series("external_work")[1]))
        pct = 100 * run.series("balance")[1] / np.maximum(abs(run.series("total")[1][0]), work)
        np.testing.assert_allclose([float(r[7].rstrip("%")) for r in rows], pct, atol=0.006)
        assert [int(r[8]) for r in rows] == list(run.series("broken_bonds")[1].astype(int))
        assert run.series("broken_bonds")[1][-1] > 0 and run.series("kinetic")[1][0] > 0


@pytest.mark.mpi
def test_migration_across_several_slabs(mpirun):
    r = mpirun(3, [str(SCRIPTS / "migrate_far.py"), str(ROOT / "jobs" / "punch.toml")])
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ok" in r.stdout


def test_n_copies_of_a_one_rank_job_are_refused(tmp_path):
    """srun with an MPI lacking PMI support starts N singletons: each must refuse."""
    import os
    import subprocess

    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_"))}
    env.update(SLURM_STEP_NUM_TASKS="4", SLURM_PROCID="2", PYTHONPATH=str(ROOT))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pmpar",
            "run",
            str(ROOT / "jobs" / "punch.toml"),
            "-o",
            str(tmp_path / "o"),
            "--quiet",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.startswith("pmpar: error: launch: the launcher started 4 tasks")
    assert not (tmp_path / "o").exists()


def test_launcher_environment_is_read():
    from pmpar.comm.launch import expected_ranks

    assert expected_ranks({}) is None
    assert expected_ranks({"OMPI_COMM_WORLD_SIZE": "3"}) == ("OMPI_COMM_WORLD_SIZE", 3)
    assert expected_ranks({"SLURM_STEP_NUM_TASKS": "8", "PMI_SIZE": "8"})[1] == 8
