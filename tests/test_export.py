"""pmpar export: GSD and extended XYZ read back with gsd, with a parser of our own, and
with OVITO's Python module; bad input is one line, exit 2, and no file left behind.

The runs: the demo deck at a coarse spacing (2D, 2778 particles, 5 frames) and
jobs/punch3d.toml (FCC, 6232 particles, 6 frames), made with ``python -m pmpar
run`` in a subprocess.
"""

from __future__ import annotations

import os
import shlex
import socket
import subprocess
import sys

import h5py
import numpy as np
import pytest
from conftest import ROOT, mpi_env

from pmpar.io import export
from pmpar.io.reader import WRITING, open_run

RUNS = {
    "2d": (
        "jobs/punch.toml",
        ("lattice.spacing=0.005", "run.t_end=1e-4", "output.every=100", "run.thermo_every=50"),
    ),
    "3d": ("jobs/punch3d.toml", ()),
}


def pmpar(*args, timeout=120):
    """``python -m pmpar ARGS`` in a subprocess (one process, no mpirun)."""
    try:
        return subprocess.run(
            [sys.executable, "-m", "pmpar", *map(str, args)],
            cwd=ROOT,
            env=mpi_env(),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"pmpar {' '.join(map(str, args))} hung for more than {timeout} s")


def make_run(outdir, deck, sets=()):
    cmd = ["run", deck, "-o", outdir, "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    r = pmpar(*cmd)
    assert r.returncode == 0, r.stderr
    return outdir


@pytest.fixture(scope="module", params=sorted(RUNS))
def run_dir(request, tmp_path_factory):
    deck, sets = RUNS[request.param]
    return make_run(tmp_path_factory.mktemp(f"run{request.param}") / "out", deck, sets)


def read_extxyz(path):
    """Frames of an extended XYZ file: a list of (header dict, {column: array})."""
    frames = []
    with open(path) as fh:
        while line := fh.readline():
            n = int(line)
            head = fh.readline()
            info = {}
            for tok in shlex.split(head):
                k, _, v = tok.partition("=")
                info[k] = v
            spec = info["Properties"].split(":")
            cols = [(spec[i], spec[i + 1], int(spec[i + 2])) for i in range(0, len(spec), 3)]
            rows = [fh.readline().split() for _ in range(n)]
            data, j = {}, 0
            for name, kind, w in cols:
                block = [r[j : j + w] for r in rows]
                conv = {"S": str, "I": int, "R": float}[kind]
                a = np.array(
                    [[conv(x) for x in b] for b in block], dtype=object if kind == "S" else None
                )
                data[name] = a[:, 0] if w == 1 else a
                j += w
            frames.append((info, data))
    return frames


def _pad(a, dim):
    return np.concatenate([a, np.zeros((len(a), 3 - dim))], axis=1) if dim == 2 else a


# ----------------------------------------------------------------------
def test_gsd_reads_back_with_gsd(run_dir, tmp_path):
    import gsd.hoomd

    out = tmp_path / "t.gsd"
    r = pmpar("export", run_dir, "--format", "gsd", "-o", out)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == str(out)
    with open_run(run_dir) as run, gsd.hoomd.open(str(out), "r") as traj:
        assert len(traj) == run.frames >= 3
        box = np.asarray(run.box, dtype=float)
        centre = run.origin + 0.5 * box
        for k in range(run.frames):
            fr = traj[k]
            assert fr.configuration.step == run.steps[k]
            assert fr.configuration.dimensions == run.dim
            np.testing.assert_allclose(fr.configuration.box[: run.dim], box, rtol=1e-7)
            assert fr.particles.N == run.n_particles
            assert fr.particles.types == run.species_names
            np.testing.assert_array_equal(fr.particles.typeid, run.species)
            np.testing.assert_allclose(
                fr.particles.position, _pad(run.position(k) - centre, run.dim), atol=1e-7
            )
            np.testing.assert_allclose(
                fr.particles.velocity, _pad(run.velocity(k), run.dim), rtol=1e-6, atol=1e-6
            )
            np.testing.assert_array_equal(
                fr.log["particles/fracture_density"], run.fracture_density(k)
            )
            np.testing.assert_array_equal(fr.log["particles/fragment"], run.field("fragment", k))
            np.testing.assert_array_equal(fr.log["particles/id"], run.ids)
            assert fr.log["pmpar/time"][0] == run.times[k]
        assert run.fracture_density(-1).max() > 0  # the values checked are not all zero


def test_extxyz_reads_back(run_dir, tmp_path):
    out = tmp_path / "t.xyz"
    r = pmpar("export", run_dir, "-o", out)  # format from the suffix
    assert r.returncode == 0, r.stderr
    frames = read_extxyz(out)
    with open_run(run_dir) as run:
        assert len(frames) == run.frames
        for k, (info, d) in enumerate(frames):
            assert int(info["Step"]) == run.steps[k]
            np.testing.assert_allclose(float(info["Time"]), run.times[k], rtol=1e-9)
            assert info["pbc"] == "F F F"
            cell = np.array(info["Lattice"].split(), dtype=float).reshape(3, 3)
            np.testing.assert_allclose(np.diag(cell)[: run.dim], run.box, rtol=1e-9)
            np.testing.assert_array_equal(d["id"], run.ids)
            assert list(d["species"]) == [run.species_names[s] for s in run.species]
            np.testing.assert_allclose(d["pos"], _pad(run.position(k), run.dim), atol=1e-12)
            np.testing.assert_allclose(d["velo"], _pad(run.velocity(k), run.dim), atol=1e-9)
            np.testing.assert_allclose(
                d["fracture_density"], run.fracture_density(k), rtol=1e-9, atol=1e-12
            )
            np.testing.assert_array_equal(d["fragment"], run.field("fragment", k))
            np.testing.assert_allclose(d["mass"], run.mass, rtol=1e-9)


@pytest.mark.parametrize("fmt", ["gsd", "extxyz"])
def test_ovito_opens_the_export(run_dir, tmp_path, fmt):
    """OVITO's own readers: frame count, particle count, a property's values."""
    ovito_io = pytest.importorskip("ovito.io")
    out = tmp_path / f"t.{export.SUFFIX[fmt][1:]}"
    assert export.main([str(run_dir), "--format", fmt, "-o", str(out)]) == 0
    pipe = ovito_io.import_file(str(out))
    with open_run(run_dir) as run:
        assert pipe.source.num_frames == run.frames
        for k in (0, run.frames - 1):
            d = pipe.compute(k)
            assert d.particles.count == run.n_particles
            fd = np.asarray(d.particles["fracture_density"][...])
            np.testing.assert_allclose(fd, run.fracture_density(k), rtol=1e-9, atol=1e-12)
            np.testing.assert_array_equal(d.particles["fragment"][...], run.field("fragment", k))
            v = np.asarray(d.particles.velocities[...])
            np.testing.assert_allclose(v, _pad(run.velocity(k), run.dim), rtol=1e-6, atol=1e-6)
            x = np.asarray(d.particles.positions[...])
            shift = run.origin + 0.5 * np.asarray(run.box) if fmt == "gsd" else 0.0
            np.testing.assert_allclose(x, _pad(run.position(k) - shift, run.dim), atol=1e-7)
            names = [t.name for t in d.particles.particle_types.types]
            assert names == run.species_names
            if fmt == "extxyz":
                np.testing.assert_array_equal(d.particles.identifiers[...], run.ids)
                assert int(d.attributes["Step"]) == run.steps[k]
            else:
                assert int(d.attributes["Timestep"]) == run.steps[k]
                assert d.attributes["pmpar/time"] == pytest.approx(run.times[k], rel=1e-12)


def test_chosen_frames_and_fields(run_dir, tmp_path):
    import gsd.hoomd

    out = tmp_path / "two.gsd"
    args = [str(run_dir), "--frames", "0", "-1", "--fields", "fracture_density", "-o", str(out)]
    assert export.main(args) == 0
    with open_run(run_dir) as run, gsd.hoomd.open(str(out), "r") as traj:
        assert [fr.configuration.step for fr in traj] == [run.steps[0], run.steps[-1]]
        assert "particles/fragment" not in traj[1].log
        np.testing.assert_array_equal(
            traj[1].log["particles/fracture_density"], run.fracture_density(-1)
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.gsd"]


# ----------------------------------------------------------------------
def _one_error_line(r):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and lines[0].startswith("pmpar: error: "), r.stderr
    return lines[0]


def test_bad_input_is_one_line_and_leaves_no_file(tmp_path):
    make_run(tmp_path / "run", *RUNS["2d"])
    before = sorted(os.listdir(tmp_path / "run"))
    empty = tmp_path / "empty"
    empty.mkdir()
    line = _one_error_line(pmpar("export", empty, "-o", tmp_path / "a.gsd"))
    assert "particles.h5 does not exist" in line and str(empty) in line
    line = _one_error_line(pmpar("export", tmp_path / "run", "--format", "pdb"))
    assert "unknown format 'pdb'" in line
    line = _one_error_line(pmpar("export", tmp_path / "run", "-o", tmp_path / "a.pdb"))
    assert "--format" in line
    line = _one_error_line(pmpar("export", tmp_path / "run", "--fields", "stress"))
    assert "no field 'stress'" in line
    line = _one_error_line(pmpar("export", tmp_path / "run", "--frames", "9"))
    assert "no frame 9" in line
    assert sorted(os.listdir(tmp_path / "run")) == before
    assert not list(tmp_path.glob("a.*"))


def test_a_run_still_being_written_is_refused(tmp_path):
    """The writer marks the file with its host and pid until it closes it."""
    run = make_run(tmp_path / "run", *RUNS["2d"])
    h5 = run / "particles.h5"
    with h5py.File(h5, "r") as f:
        assert WRITING not in f.attrs  # a finished run: the mark is gone
    with h5py.File(h5, "r+"):  # held open with an HDF5 lock
        line = _one_error_line(pmpar("export", run))
    assert "still being written" in line
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True
    )
    for mark, refused in (
        (f"{socket.gethostname()}:{os.getpid()}", True),  # alive: this test
        (f"{socket.gethostname()}:{int(dead.stdout)}", False),  # a run that died
        ("elsewhere.example:123", True),  # another host: cannot tell
    ):
        with h5py.File(h5, "r+") as f:
            f.attrs[WRITING] = mark
        r = pmpar("export", run, "-o", tmp_path / "x.gsd")
        if refused:
            line = _one_error_line(r)
            assert "still being written" in line and mark.split(":")[1] in line, line
            assert "--force" in line and not (tmp_path / "x.gsd").exists()
            r = pmpar("export", run, "-o", tmp_path / "x.gsd", "--force")
        assert r.returncode == 0, r.stderr
        (tmp_path / "x.gsd").unlink()
    assert not list(run.glob("*.gsd")) and not list(run.glob(".*tmp*"))


def test_an_error_while_writing_leaves_no_partial_file(tmp_path, monkeypatch):
    make_run(tmp_path / "run", *RUNS["2d"])
    calls = {"n": 0}
    with open_run(tmp_path / "run") as run:
        real = run.field

        def failing(name, frame=-1):
            calls["n"] += 1
            if calls["n"] > 3:
                raise OSError(28, "No space left on device")
            return real(name, frame)

        monkeypatch.setattr(run, "field", failing)
        for fmt in export.FORMATS:
            calls["n"] = 0
            with pytest.raises(export.RunError, match="No space left"):
                export.export_run(run, tmp_path / f"x{export.SUFFIX[fmt]}", fmt)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["run"], left
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == sorted(
        ["particles.h5", "particles.xmf"]
    )
