"""open_run reads a real run's particles.h5; pmpar plot draws it.

The runs are the demo deck at a coarse spacing (2778 particles, ~190 steps),
made with ``python -m pmpar run`` in a subprocess (and under ``mpirun -n 2``
for the test marked ``mpi``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest
from conftest import ROOT, mpi_env

from pmpar import deck as deckmod
from pmpar.errors import RunError
from pmpar.io import plot
from pmpar.io.reader import STANDARD_SERIES, midpoints, open_run

SPACING = 0.005  # [m]
SIZE = (0.20, 0.30)  # [m], jobs/punch.toml
HOLE = ((0.10, 0.06), 0.02)  # void disc of jobs/punch.toml: centre [m], radius [m]
SETS = (
    f"lattice.spacing={SPACING}",
    "run.t_end=1e-4",
    "run.dt_safety=0.5",  # (the frames below: steps 0, 100 and the last)
    "output.every=100",
    "run.thermo_every=50",
)


def pmpar_run(outdir, sets=(), ranks: int = 1):
    """``python -m pmpar run jobs/punch.toml`` into ``outdir`` (on ``ranks`` ranks)."""
    cmd = [sys.executable, "-m", "pmpar", "run", "jobs/punch.toml", "-o", str(outdir), "--quiet"]
    for s in (*SETS, *sets):
        cmd += ["--set", s]
    if ranks > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            pytest.fail("mpirun not found: run 'make env'")
        cmd = [mpirun, "-n", str(ranks)] + cmd
    try:
        r = subprocess.run(
            cmd, cwd=ROOT, env=mpi_env(), capture_output=True, text=True, timeout=120
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"pmpar run hung for more than 120 s: {' '.join(cmd)}")
    assert r.returncode == 0, r.stderr
    return outdir


def lattice_sites() -> np.ndarray:
    """The deck's particles, computed independently: triangular sites minus the hole."""
    h = SPACING * np.sqrt(3.0) / 2.0
    j = np.arange(int(SIZE[1] / h + 1e-9) + 1)
    i = np.arange(int(SIZE[0] / SPACING) + 2)
    ii, jj = np.meshgrid(i, j)
    x = SPACING * (ii + (jj % 2) / 2.0)
    y = h * jj
    keep = (x <= SIZE[0] + 1e-12) & (np.hypot(x - HOLE[0][0], y - HOLE[0][1]) >= HOLE[1])
    return np.stack([x[keep], y[keep]], axis=-1)


def nearest_distances(x: np.ndarray) -> np.ndarray:
    """Distance of every point to its nearest other point [m] (chunked brute force)."""
    out = np.empty(len(x))
    for a in range(0, len(x), 512):
        d2 = np.sum((x[a : a + 512, None, :] - x[None, :, :]) ** 2, axis=-1)
        d2[np.arange(d2.shape[0]), np.arange(a, a + d2.shape[0])] = np.inf
        out[a : a + 512] = np.sqrt(d2.min(axis=1))
    return out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return pmpar_run(tmp_path_factory.mktemp("punch") / "out")


@pytest.fixture
def run(run_dir):
    with open_run(run_dir) as r:
        yield r


# ----------------------------------------------------------------------
def test_shapes_match_the_deck(run):
    n = len(lattice_sites())
    assert (run.n_particles, run.dim) == (n, 2)
    assert run.fields == ("position", "velocity", "fracture_density", "fragment")
    assert run.frames == 3 and run.steps[0] == 0 and run.steps[1] == 100
    assert np.all(np.diff(run.steps) > 0)
    np.testing.assert_allclose(run.times, run.steps * run.dt, rtol=1e-12)
    for k in range(run.frames):
        assert run.position(k).shape == (n, 2)
        assert run.field("velocity", k).shape == (n, 2)
        assert run.field("fracture_density", k).shape == (n,)
    assert run.ids.shape == run.mass.shape == run.species.shape == (n,)
    assert run.species_names == ["concrete"] and np.all(run.species == 0)
    np.testing.assert_allclose(run.box, SIZE)
    assert run.spacing == SPACING
    assert run.parameters["ranks"] == 1 and run.parameters["n_particles"] == n
    assert set(run.materials) == {"concrete"}
    deck_m = deckmod.load(ROOT / "jobs" / "punch.toml").materials[0]
    assert run.materials["concrete"]["E"] == deck_m.E  # the deck's (lab-fitted) E
    # the law by name, and the softening law's peak as the deck gives it (units of r0)
    assert run.materials["concrete"]["law"] == deck_m.law == "softening"
    assert run.materials["concrete"]["r_p_over_r0"] == pytest.approx(deck_m.r_p, rel=1e-12)
    np.testing.assert_allclose(run.mass, run.materials["concrete"]["mass"])


def test_frame_zero_is_the_lattice(run):
    x0 = run.position(0)
    np.testing.assert_array_equal(run.ids, np.arange(run.n_particles))
    assert nearest_distances(x0).min() >= 0.999 * SPACING
    want = lattice_sites()
    key = lambda p: np.lexsort((p[:, 0].round(9), p[:, 1].round(9)))  # noqa: E731
    np.testing.assert_allclose(x0[key(x0)], want[key(want)], atol=1e-12)


def test_negative_frames_count_from_the_end(run):
    np.testing.assert_array_equal(run.position(-1), run.position(run.frames - 1))
    np.testing.assert_array_equal(run.field("fracture_density"), run.field("fracture_density", 2))
    with pytest.raises(RunError, match="no frame 3"):
        run.position(3)
    with pytest.raises(RunError, match="no field 'stress'"):
        run.field("stress")


def test_fracture_density_is_a_fraction_that_grows(run):
    f0, f = run.field("fracture_density", 0), run.field("fracture_density", -1)
    assert np.all(f0 == 0.0)
    assert np.all((f >= 0.0) & (f <= 1.0)) and f.max() > 0.0
    np.testing.assert_array_equal(run.fracture_density_from_log(-1), f)


def test_series_have_the_standard_ones_and_the_ledger_closes(run):
    """The standard series in order, and the written ledger is that of the series.

    The fixture breaks about 1 200 bonds in tension at 30 m/s, with contact:
    ``balance = total + broken_energy - external_work - E0`` as read back must
    be what the series give, and stay within 5 % of E0 at the default dt
    (2.8 % here: a bond's failure stretch is crossed in a few steps, see
    docs/output.md; tests/test_ledger.py checks that this is the leapfrog error).
    """
    assert run.series_names[: len(STANDARD_SERIES)] == list(STANDARD_SERIES)
    for name in STANDARD_SERIES:
        t, v = run.series(name)
        assert len(t) == len(v) >= 3
        assert np.all(np.diff(t) > 0)
    tot, br, w, bal = (
        run.series(n)[1] for n in ("total", "broken_energy", "external_work", "balance")
    )
    np.testing.assert_allclose(bal, tot + br - w - tot[0], rtol=0, atol=1e-12 * tot[0])
    assert run.series("broken_bonds")[1][-1] > 500 and br[-1] > 0
    assert np.max(run.series("contact_energy")[1]) > 0
    assert np.max(np.abs(bal)) < 0.05 * tot[0]
    assert run.series_unit("kinetic") == "J"
    with pytest.raises(RunError, match="no series 'probe'"):
        run.series("probe")


def test_broken_bonds_are_sorted_and_match_the_count(run):
    bb = run.broken_bonds()
    key = np.stack([bb["step"], bb["id_i"], bb["id_j"]], axis=-1)
    assert np.all(np.diff(np.lexsort(key.T[::-1])) == 1)  # already in (step, i, j) order
    _, count = run.series("broken_bonds")
    assert len(bb) == int(count[-1]) > 0
    n = run.n_particles
    assert np.all((bb["id_i"] >= 0) & (bb["id_i"] < bb["id_j"]) & (bb["id_j"] < n))
    assert np.all((bb["step"] >= 1) & (bb["step"] <= run.steps[-1]))
    np.testing.assert_allclose(bb["time"], bb["step"] * run.dt, rtol=1e-12)
    mp = midpoints(bb)
    lo, hi = np.zeros(2), np.asarray(SIZE)
    margin = 0.1 * (hi - lo)
    assert np.all((mp >= lo - margin) & (mp <= hi + margin))
    # a bond joins two particles one spacing apart at t = 0
    x0 = run.position(0)
    r = np.linalg.norm(x0[bb["id_i"]] - x0[bb["id_j"]], axis=1)
    np.testing.assert_allclose(r, SPACING, rtol=1e-9)


def test_open_run_errors_name_the_path(tmp_path, run_dir):
    missing = tmp_path / "nope"
    with pytest.raises(RunError, match=str(missing)):
        open_run(missing)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RunError, match="particles.h5 does not exist"):
        open_run(empty)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "particles.h5").write_text("not hdf5")
    with pytest.raises(RunError, match="not an HDF5 file"):
        open_run(bad)
    other = tmp_path / "other"
    other.mkdir()
    with h5py.File(other / "particles.h5", "w") as f:
        f["x"] = 1
    with pytest.raises(RunError, match="not a pmpar H5MD file"):
        open_run(other)
    r = open_run(run_dir / "particles.h5")  # the file itself is accepted too
    r.close()
    with pytest.raises(RunError, match="closed"):
        r.position(0)


# ----------------------------------------------------------------------
def _check_png(path):
    import matplotlib.image

    assert path.is_file() and path.stat().st_size > 10_000, path
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and np.ptp(img[..., :3]) > 0.5, f"{path} looks uniform"


def test_plot_writes_the_pictures(run_dir, capsys):
    assert plot.main([str(run_dir)]) == 0
    printed = capsys.readouterr().out.split()
    with open_run(run_dir) as r:
        steps = r.steps
    names = [f"body_{s}.png" for s in steps] + ["energy.png", "broken_bonds.png"]
    for name in names:
        _check_png(run_dir / "plots" / name)
        assert str(run_dir / "plots" / name) in printed
    assert not (run_dir / "plots" / "probes.png").exists()


def test_plot_chosen_frames_and_extra_series(tmp_path, run_dir, capsys):
    f5 = tmp_path / "run"
    f5.mkdir()
    shutil.copy(run_dir / "particles.h5", f5 / "particles.h5")
    with h5py.File(f5 / "particles.h5", "r+") as f:
        t = f["observables/kinetic/time"][()]
        g = f.create_group("observables/probe_velocity")
        g["step"] = f["observables/kinetic/step"][()]
        g["time"] = t
        g["value"] = np.stack([np.sin(t * 1e4), np.cos(t * 1e4)], axis=-1)
        g["value"].attrs["unit"] = "m s-1"
    with open_run(f5) as r:
        assert r.series_names[-1] == "probe_velocity"
        step1 = r.steps[1]
    out = tmp_path / "png"
    assert plot.main([str(f5), "--frames", "-1", "--times", "5e-5", "-o", str(out)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in out.glob("body_*.png")) == sorted(
        [f"body_{step1}.png", f"body_{r.steps[-1]}.png"]
    )
    _check_png(out / "probes.png")


def test_plot_errors(tmp_path, capsys):
    assert plot.main([str(tmp_path / "nope")]) == 2
    assert str(tmp_path / "nope") in capsys.readouterr().err
    assert plot.main([]) == 2
    assert "pmpar plot" in capsys.readouterr().err


def test_position_only_run_reads_and_plots(tmp_path, capsys):
    out = pmpar_run(tmp_path / "pos", ['output.fields=["position"]', "output.every=0"])
    with open_run(out) as r:
        assert r.fields == ("position",) and r.frames == 2
        with pytest.raises(RunError, match="no field 'velocity'"):
            r.field("velocity")
        f = r.fracture_density_from_log(-1)  # the fallback of the body pictures
        assert 0.0 < f.max() <= 1.0
        steps = r.steps
    assert plot.main([str(out)]) == 0
    capsys.readouterr()
    for s in steps:
        _check_png(out / "plots" / f"body_{s}.png")


@pytest.mark.mpi
def test_two_ranks_give_the_same_arrays(tmp_path, run_dir):
    out = pmpar_run(tmp_path / "mpi2", ranks=2)
    with open_run(run_dir) as a, open_run(out) as b:
        assert b.parameters["ranks"] == 2
        assert (a.fields, a.n_particles) == (b.fields, b.n_particles)
        np.testing.assert_array_equal(a.steps, b.steps)
        np.testing.assert_array_equal(a.times, b.times)
        for name in ("ids", "mass", "species"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        for name in a.fields:
            for k in range(a.frames):
                np.testing.assert_array_equal(a.field(name, k), b.field(name, k), err_msg=name)
        assert a.series_names == b.series_names
        for name in a.series_names:
            ta, va = a.series(name)
            tb, vb = b.series(name)
            np.testing.assert_array_equal(ta, tb)
            # energies are sums over ranks (Allreduce): equal up to summation order
            np.testing.assert_allclose(va, vb, rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(a.broken_bonds(), b.broken_bonds())
        ua, ub = a.broken_bonds(sort=False), b.broken_bonds(sort=False)
        assert len(ua) == len(ub) and set(ua.tolist()) == set(ub.tolist())


def _punch_sim(steps, sets=()):
    from mpi4py import MPI

    from pmpar.sim import Simulation

    text = (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", f"steps = {steps}")
    d = deckmod.loads(text, sets=["lattice.spacing=0.01", *sets])
    return Simulation(d, MPI.COMM_SELF, log=None)


def test_series_at_the_same_steps_share_one_step_and_one_time(tmp_path):
    # H5MD hard links: every thermo series has the thermo rows' step and time, every
    # field and fragment series the frames'; a reader sees each series whole
    from pmpar.io.writer import FRAGMENT_SERIES, H5MDWriter

    sim = _punch_sim(30, ["run.thermo_every=4", "output.every=10"])
    w = H5MDWriter(sim, tmp_path / "o")
    sim.run(w)
    w.close()
    with h5py.File(tmp_path / "o" / "particles.h5", "r") as f:
        obs, part = f["observables"], f["particles/all"]
        thermo = [n for n in obs if n not in {name for name, _, _ in FRAGMENT_SERIES}]
        framed = [part[n] for n in ("position", "velocity", "fracture_density", "fragment")]
        framed += [obs[name] for name, _, _ in FRAGMENT_SERIES]
        assert len(thermo) > 10
        for key in ("step", "time"):
            assert len({obs[n][key].id for n in thermo}) == 1, key
            assert len({g[key].id for g in framed}) == 1, key
            assert obs["total"][key].id != part["position"][key].id
        assert np.array_equal(obs["total/step"][()], [*range(0, 30, 4), 30])
        assert np.array_equal(part["position/step"][()], [0, 10, 20, 30])
        for n in thermo:
            assert obs[n]["value"].shape[0] == 9, n
        for g in framed:
            assert g["value"].shape[0] == 4
        assert obs["total/time"].attrs["unit"] == "s"
    run = open_run(tmp_path / "o")
    t, v = run.series("fragments")
    assert np.array_equal(t, run.times) and len(v) == 4


@pytest.mark.parametrize("seconds", [0.0, 1e9])
def test_thermo_rows_go_with_a_frame_once_the_last_batch_is_old(tmp_path, monkeypatch, seconds):
    # a frame writes the kept rows only when the last batch written is OBS_SECONDS old
    # (0: with every frame, as before; the rows still all reach the file at the end)
    from pmpar.io import writer

    monkeypatch.setattr(writer, "OBS_SECONDS", seconds)
    sim = _punch_sim(30, ["run.thermo_every=1", "output.every=10"])
    w = writer.H5MDWriter(sim, tmp_path / "o")
    seen = []
    frame = w.frame

    def spy(s):
        frame(s)
        seen.append((s.step_index, w.n_observations, w.n_frames))

    w.frame = spy
    sim.run(w)
    w.close()
    if seconds == 0.0:  # the rows before each frame (its own row is observed after it)
        assert seen == [(0, 0, 1), (10, 10, 2), (20, 20, 3), (30, 30, 4)]
    else:  # none until the end
        assert seen == [(0, 0, 1), (10, 0, 2), (20, 0, 3), (30, 0, 4)]
    with h5py.File(tmp_path / "o" / "particles.h5", "r") as f:
        assert np.array_equal(f["observables/total/step"][()], np.arange(31))
        total = f["observables/total/value"][()]
    assert np.array_equal(total, [r["total"] for r in sim.thermo_rows])


def test_thermo_rows_written_in_batches_are_all_in_the_file(tmp_path):
    # rows are kept and written in batches (OBS_BATCH), with frames and at the end:
    # the file holds every row the run printed, in order, with its values
    from mpi4py import MPI

    from pmpar.io.writer import OBS_BATCH, H5MDWriter
    from pmpar.sim import Simulation

    text = (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", "steps = 150")
    d = deckmod.loads(text, sets=["lattice.spacing=0.01", "run.thermo_every=1", "output.every=70"])
    sim = Simulation(d, MPI.COMM_SELF, log=None)
    w = H5MDWriter(sim, tmp_path / "o")
    sim.run(w)
    w.close()
    assert len(sim.thermo_rows) == 151 > 2 * OBS_BATCH
    with h5py.File(tmp_path / "o" / "particles.h5", "r") as f:
        steps = f["observables/total/step"][()]
        total = f["observables/total/value"][()]
        times = f["observables/kinetic/time"][()]
    assert np.array_equal(steps, np.arange(151))
    assert np.array_equal(total, [r["total"] for r in sim.thermo_rows])
    assert np.array_equal(times, [r["time"] for r in sim.thermo_rows])
