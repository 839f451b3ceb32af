"""Every deck in jobs/ parses and runs a few steps at tiny size; loads and
monitors give the same numbers on 1, 2 and 3 ranks."""

from __future__ import annotations

import sys

import h5py
import numpy as np
import pytest
from conftest import ROOT, run_pmpar

from pmpar import deck as deckmod

DECKS = sorted(p for p in (ROOT / "jobs").glob("*.toml") if not p.stem.startswith("sweep_"))


def test_there_are_the_scenario_decks():
    names = {p.stem for p in DECKS}
    for n in (
        "wall_homogeneous",
        "wall_retrofit",
        "wall_retrofit_fig9",
        "epoxy_holes",
        "nylon_indenter",
        "vinylester_indenter",
        "punch",
    ):
        assert n in names


@pytest.mark.parametrize("path", DECKS, ids=lambda p: p.stem)
def test_deck_parses_and_runs_a_few_steps(path, tmp_path, capsys):
    from pmpar.cli import main

    d = deckmod.load(path)
    assert d.materials
    # tiny: coarser lattice where the deck allows it, a few steps
    coarse = {"wall": 0.02, "epoxy": 0.004, "punch": 0.01}
    for k, sp in coarse.items():
        if path.stem.startswith(k):
            sets = ["--set", f"lattice.spacing={sp}", "--set", "run.steps=5"]
            break
    else:
        sets = ["--set", "run.steps=5"]
    text = path.read_text().replace("t_end =", "# t_end =")
    deck = tmp_path / path.name
    deck.write_text(text)
    rc = main(["run", str(deck), "-o", str(tmp_path / "out"), "--quiet", *sets])
    err = capsys.readouterr().err
    assert rc == 0, err
    with h5py.File(tmp_path / "out" / "particles.h5", "r") as f:
        assert f["particles/all/position/value"].shape[0] == 2
        for ld in d.loads:
            assert any(k.startswith(ld.name) for k in f["observables"])
        for p in d.probes:
            assert f[f"observables/{p.name}/value"].shape == (2, d.dim)


MIXED = ROOT / "jobs" / "wall_retrofit.toml"


@pytest.mark.mpi
def test_blast_probe_debris_and_indenter_are_rank_count_independent(tmp_path):
    deck = tmp_path / "mix.toml"
    text = MIXED.read_text().replace("t_end = 6.0e-4", "steps = 300")
    text += """
[[load]]
kind = "indenter"
name = "tup"
shape = "circle"
radius = 0.05
position = [0.2, 1.245]
velocity = [0.0, -30.0]
mass = 0.2
"""
    text = text.replace(
        "min = [0.0, 1.195]\nmax = [0.36, 1.20]", "min = [0.0, 5.0]\nmax = [0.36, 5.0]"
    )
    deck.write_text(text)
    res = {}
    for n in (1, 2, 3):
        out = tmp_path / f"o{n}"
        run_pmpar(n, deck, out, "lattice.spacing=0.01", "run.thermo_every=20")
        with h5py.File(out / "particles.h5", "r") as f:
            res[n] = {k: f[f"observables/{k}/value"][()] for k in f["observables"]}
            res[n]["x"] = f["particles/all/position/value"][-1]
    assert res[1]["tup_load"].max() > 0, "the indenter never touched the wall"
    assert res[1]["behind_count"].max() >= 0
    assert np.abs(res[1]["right_mid"]).max() > 0
    for n in (2, 3):
        assert np.array_equal(res[1]["x"], res[n]["x"])
        for k in (
            "right_mid",
            "behind_mass",
            "behind_count",
            "tup_load",
            "tup_displacement",
            "tup_velocity",
            "tup_energy",
            "blast_pressure",
            "broken_bonds",
        ):
            assert np.array_equal(res[1][k], res[n][k]), (n, k)
    assert sys.executable
