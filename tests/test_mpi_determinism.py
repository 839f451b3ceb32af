"""Bitwise-identical runs on 1, 2 and 3 ranks, with bonds breaking across slab
boundaries and particles migrating; both endpoints of every bond agree."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from conftest import ROOT, SCRIPTS, run_mpi, run_pmpar


@pytest.fixture(scope="module")
def dumps(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("det")
    deck = tmp / "punch.toml"
    text = (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", "steps = 300")
    deck.write_text(text)
    out = {}
    for n in (1, 2, 3):
        path = tmp / f"dump{n}.npz"
        r = run_mpi(
            n,
            [
                str(SCRIPTS / "run_and_dump.py"),
                str(deck),
                str(path),
                "--set",
                "lattice.spacing=0.005",
                "--set",
                "initial.random_velocity=2.0",
                "--set",
                "initial.region.0.velocity=[0.0, -400.0]",  # fast: fragments migrate
            ],
        )
        assert r.returncode == 0, r.stderr[-3000:]
        out[n] = dict(np.load(path))
    return out


@pytest.mark.mpi
@pytest.mark.parametrize("n", [2, 3])
def test_bitwise_identical_to_one_rank(dumps, n):
    a, b = dumps[1], dumps[n]
    assert int(b["ranks"]) == n
    assert a["x"].shape == b["x"].shape
    assert np.array_equal(a["x"], b["x"]), "positions differ (by global id)"
    assert np.array_equal(a["v"], b["v"]), "velocities differ (by global id)"
    assert np.array_equal(a["state"], b["state"]), "bond states differ"
    assert np.array_equal(a["x0"], b["x0"]), "global ids name different lattice sites"
    assert np.array_equal(a["fragment"], b["fragment"]), "fragment labels differ"


@pytest.mark.mpi
@pytest.mark.parametrize("n", [1, 2, 3])
def test_endpoints_agree_and_the_run_exercises_the_parallel_paths(dumps, n):
    d = dumps[n]
    assert int(d["disagree"]) == 0
    from test_fragments import components

    assert np.array_equal(d["fragment"], components(d["nbr_gid"], d["state"]))
    assert len(np.unique(d["fragment"])) > 10
    assert int(d["n_broken"]) > 100
    if n > 1:
        assert int(d["migrated"]) > 0, "no particle migrated: the test does not cover migration"
        cuts = d["cuts"]
        axis = 1  # punch.toml is longest along y
        own_i = np.searchsorted(cuts[1:-1], d["x0"][d["bi"], axis], side="right")
        own_j = np.searchsorted(cuts[1:-1], d["x0"][d["bj"], axis], side="right")
        assert np.count_nonzero(own_i != own_j) > 0, "no broken bond straddles a slab boundary"


@pytest.mark.mpi
def test_h5md_output_identical_on_1_2_3_ranks(tmp_path):
    deck = tmp_path / "punch.toml"
    deck.write_text(
        (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", "steps = 200")
    )
    frames = {}
    for n in (1, 2, 3):
        out = tmp_path / f"out{n}"
        run_pmpar(n, deck, out, "lattice.spacing=0.005", "output.every=100")
        with h5py.File(out / "particles.h5", "r") as f:
            frames[n] = {
                k: f[f"particles/all/{k}/value"][()]
                for k in ("position", "velocity", "fracture_density", "fragment")
            }
            frames[n]["id"] = f["particles/all/id"][()]
            frames[n]["step"] = f["particles/all/position/step"][()]
            assert f["parameters"].attrs["ranks"] == n
    assert list(frames[1]["step"]) == [0, 100, 200]
    assert np.array_equal(frames[1]["id"], np.arange(len(frames[1]["id"])))
    for n in (2, 3):
        for k in frames[1]:
            assert np.array_equal(frames[1][k], frames[n][k]), (n, k)
    assert frames[1]["fracture_density"][-1].max() > 0
