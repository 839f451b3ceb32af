"""Shared test helpers.

Tests marked ``mpi`` launch their body under ``mpirun -n N`` themselves (with
a timeout, so a hang fails instead of blocking CI); the rest are serial and
run in the pytest process (MPI initialised as a singleton, COMM_SELF used).
What the suite checks against theory, what only against other runs, and what
it does not check: docs/testing.md.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = Path(__file__).resolve().parent / "mpi_scripts"


def mpi_env() -> dict:
    env = dict(os.environ)
    env.update(
        OMPI_ALLOW_RUN_AS_ROOT="1",
        OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
        OMPI_MCA_rmaps_base_oversubscribe="1",
        OMPI_MCA_btl_vader_single_copy_mechanism="none",
        OPENBLAS_NUM_THREADS="1",
        OMP_NUM_THREADS="1",
        PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""),
    )
    return env


def run_mpi(n: int, args: list[str], timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Run ``python ARGS`` on ``n`` ranks; a hang past ``timeout`` fails the test."""
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        pytest.fail("mpirun not found: run 'make env'")
    cmd = [mpirun, "-n", str(n), sys.executable] + list(args)
    try:
        return subprocess.run(
            cmd, env=mpi_env(), capture_output=True, text=True, timeout=timeout, cwd=ROOT
        )
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"mpirun -n {n} hung for more than {timeout} s: {' '.join(cmd)}\n{e.stdout}")


def run_pmpar(n: int, deck, out, *sets: str, timeout: float = 240.0):
    """``pmpar run DECK -o OUT --quiet --set S ...`` on ``n`` ranks; fails the test on error."""
    args = ["-m", "pmpar", "run", str(deck), "-o", str(out), "--quiet"]
    for s in sets:
        args += ["--set", s]
    r = run_mpi(n, args, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.fixture
def mpirun():
    return run_mpi
