"""Checkpoint/restart: bitwise continuation on another rank count, kills, bad restarts."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from conftest import ROOT, mpi_env, run_mpi

SETS = [
    "--set", "lattice.spacing=0.005",
    "--set", "output.every=100",
    "--set", "output.checkpoint_every=150",
    "--quiet",
]  # fmt: skip


#: the demo, with work done on it: a blast on its left face and the top edge
#: pulled up (so that boundary_work, blast_work and external_work are not zero)
EXTRA = """
[[load]]
kind = "blast"
name = "blast"
face = "xmin"
P0 = 2.0e6
td = 1.0e-4
"""


def _deck(tmp_path):
    p = tmp_path / "deck.toml"
    text = (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", "steps = 400")
    top = 'kind = "fixed"\nshape = "box"\nmin = [0.0, 0.297]'
    assert top in text
    text = text.replace(top, top.replace('"fixed"', '"velocity"\nvelocity = [0.0, 2.0]'))
    p.write_text(text + EXTRA)
    return p


def _run(n, deck, *args):
    r = run_mpi(n, ["-m", "pmpar", "run", str(deck), *SETS, *args])
    return r


def _arrays(path):
    with h5py.File(path, "r") as f:
        out = {
            k: f[f"particles/all/{k}/value"][()]
            for k in ("position", "velocity", "fracture_density")
        }
        out["steps"] = f["particles/all/position/step"][()]
        bb = f["connectivity/broken_bonds"][()]
        out["broken"] = bb[np.lexsort((bb[:, 1], bb[:, 0], bb[:, 2]))]
        for name, g in f["observables"].items():  # every series, with its steps and times
            for part in ("step", "time", "value"):
                out[f"obs/{name}/{part}"] = g[part][()]
    return out


#: series summed over ranks in floating point: the same up to rounding on another
#: rank count (every rank adds its particles' share)
SUMMED = ("kinetic", "potential", "contact_energy", "total", "broken_energy", "external_work",
          "boundary_work", "balance", "blast_force", "blast_work")  # fmt: skip


def _same(got: dict, want: dict, label) -> None:
    """Every array of ``want`` in ``got``: bitwise, or to rounding for the SUMMED values."""
    assert set(got) == set(want), (label, set(got) ^ set(want))
    differ = []
    for k, w in want.items():
        name = k.split("/")[1] if k.startswith("obs/") else None
        if got[k].shape != w.shape:
            differ.append(k)
        elif name in SUMMED and k.endswith("/value"):
            if np.max(np.abs(got[k] - w), initial=0.0) > 1e-9 * np.max(np.abs(w), initial=0.0):
                differ.append(k)
        elif not np.array_equal(got[k], w):
            differ.append(k)
    assert not differ, (label, differ)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ref")
    deck = _deck(tmp)
    r = _run(2, deck, "-o", str(tmp / "full"))
    assert r.returncode == 0, r.stderr[-2000:]
    ref = _arrays(tmp / "full" / "particles.h5")
    # every term of the ledger moves in this run, so that losing one in a restart shows
    for name in ("broken_energy", "external_work", "boundary_work", "blast_work",
                 "contact_energy", "broken_bonds"):  # fmt: skip
        v = ref[f"obs/{name}/value"]
        assert np.all(v[-1] != v[len(v) // 2]), name
    assert set(SUMMED) < {k.split("/")[1] for k in ref if k.startswith("obs/")}
    return deck, ref


@pytest.mark.mpi
@pytest.mark.parametrize("n_restart", [3, 1])
def test_restart_on_another_rank_count_is_bitwise(reference, tmp_path, n_restart):
    deck, ref = reference
    out = tmp_path / "part"
    r = _run(2, deck, "-o", str(out), "--set", "run.steps=250")  # checkpoints at 150, 250
    assert r.returncode == 0, r.stderr[-2000:]
    # continue from the step-150 checkpoint: keep a copy of it, the 250 one replaces it
    r = _run(2, deck, "-o", str(tmp_path / "p150"), "--set", "run.steps=150")
    assert r.returncode == 0, r.stderr[-2000:]
    for src in (out, tmp_path / "p150"):
        r = _run(n_restart, deck, "--restart", str(src / "checkpoint.h5"))
        assert r.returncode == 0, r.stderr[-2000:]
        _same(_arrays(src / "particles.h5"), ref, src.name)
        with h5py.File(src / "checkpoint.h5", "r") as f:
            assert int(f.attrs["step"]) == 400  # a checkpoint at the end, to extend the run


@pytest.mark.mpi
def test_sigkill_mid_run_keeps_the_last_checkpoint_and_the_output(reference, tmp_path):
    deck, _ = reference
    out = tmp_path / "killed"
    cmd = [
        "mpirun",
        "-n",
        "2",
        sys.executable,
        "-m",
        "pmpar",
        "run",
        str(deck),
        "-o",
        str(out),
        *SETS,
        "--set",
        "output.checkpoint_every=50",
        "--set",
        "run.steps=100000",
    ]
    p = subprocess.Popen(
        cmd,
        env=mpi_env(),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 120
        ck = out / "checkpoint.h5"
        while time.time() < deadline:
            if ck.exists():
                with h5py.File(ck, "r") as f:
                    if int(f.attrs["step"]) >= 200:
                        break
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoint past step 200 within 120 s")
    finally:
        # SIGKILL every process of the job: the ranks, not only mpirun (which would
        # leave them running); they are the processes whose command line names `out`
        _kill_all(str(out))
        p.wait(timeout=60)
    assert not _pids(str(out)), "a rank survived SIGKILL"
    with h5py.File(out / "checkpoint.h5", "r") as f:
        step = int(f.attrs["step"])
    with h5py.File(out / "particles.h5", "r") as f:  # the output still opens
        # every frame before the checkpoint's step is there (0, 100, ...; output.every=100)
        assert f["particles/all/position/value"].shape[0] >= step // 100
    assert step >= 200 and step % 50 == 0
    end = f"run.steps={step + 100}"
    r = _run(2, deck, "--restart", str(out / "checkpoint.h5"), "--set", end)
    assert r.returncode == 0, r.stderr[-2000:]
    r = _run(2, deck, "-o", str(tmp_path / "straight"), "--set", end)
    assert r.returncode == 0, r.stderr[-2000:]
    _same(_arrays(out / "particles.h5"), _arrays(tmp_path / "straight" / "particles.h5"), "kill")


def _pids(tag: str) -> list[int]:
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            cmd = open(f"/proc/{d}/cmdline", "rb").read().replace(b"\0", b" ").decode()
            state = open(f"/proc/{d}/stat").read().split(")")[-1].split()[0]
        except OSError:
            continue
        if tag in cmd and state != "Z":
            pids.append(int(d))
    return pids


def _kill_all(tag: str) -> None:
    for _ in range(50):
        pids = _pids(tag)
        if not pids:
            return
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.1)


def _one_error(r, *needles):
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("pmpar:")]
    assert r.returncode == 2, r.stderr[-2000:]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    for s in needles:
        assert s in lines[0], lines[0]


@pytest.mark.mpi
def test_bad_restarts_are_one_line_errors_and_destroy_nothing(reference, tmp_path):
    deck, _ = reference
    out = tmp_path / "run"
    r = _run(2, deck, "-o", str(out), "--set", "run.steps=150")
    assert r.returncode == 0, r.stderr[-2000:]
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _one_error(_run(2, deck, "--restart", str(out / "nope.h5"), "-o", str(out)), "not found")
    _one_error(_run(2, deck, "--restart", str(out / "particles.h5")), "not a pmpar checkpoint")
    (tmp_path / "junk.h5").write_text("not hdf5")
    _one_error(
        _run(2, deck, "--restart", str(tmp_path / "junk.h5"), "-o", str(out)), "not an HDF5 file"
    )
    _one_error(
        _run(2, deck, "--restart", str(out / "checkpoint.h5"), "--set", "material.0.E=3.1e10"),
        "[material]",
    )
    _one_error(
        _run(2, deck, "--restart", str(out / "checkpoint.h5"), "-o", str(tmp_path / "x")),
        "does not exist",
    )
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert after == before


@pytest.fixture
def tiny_disk(tmp_path):
    """A 1 MiB tmpfs: a disk that fills up (needs root, as on the CI machine)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.mpi
@pytest.mark.parametrize("n", [1, 2])
def test_full_disk_is_one_line_per_rank_and_exit_2_without_a_hang(reference, tiny_disk, n):
    deck, _ = reference
    r = run_mpi(
        n,
        [
            "-m",
            "pmpar",
            "run",
            str(deck),
            "-o",
            str(tiny_disk / "out"),
            "--quiet",
            "--set",
            "lattice.spacing=0.005",
            "--set",
            "output.every=10",
        ],
        timeout=120,
    )
    # an I/O error is met by whichever ranks write: each of them says one line (with
    # its rank), then the job is aborted with status 2
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("pmpar:")]
    assert 1 <= len(lines) <= n, r.stderr[-2000:]
    assert all("output: writing" in ln and "failed" in ln for ln in lines), lines


@pytest.mark.mpi
def test_wall_clock_checkpoints(reference, tmp_path):
    deck, _ = reference
    r = run_mpi(
        2,
        [
            "-m",
            "pmpar",
            "run",
            str(deck),
            "-o",
            str(tmp_path / "o"),
            "--set",
            "lattice.spacing=0.005",
            "--set",
            "output.checkpoint_minutes=1e-5",
        ],
    )
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("checkpoint: step")]
    assert len(lines) > 3  # every step is 'late' after 0.6 ms of wall clock
    assert lines[-1].startswith("checkpoint: step 400 ")
    with h5py.File(tmp_path / "o" / "checkpoint.h5", "r") as f:
        assert int(f.attrs["step"]) == 400


@pytest.mark.mpi
def test_restart_of_a_file_without_a_newer_series_adds_it(tmp_path):
    # a file written before NAME_contacts (or friction_work) existed, and before the
    # series shared their step and time: the restart adds the two series, NaN for the
    # rows before the checkpoint and from it on the values of the run without a restart,
    # and continues every other series in its own step and time
    from test_loads import WIDE_PRESS

    deck = tmp_path / "press.toml"
    deck.write_text(WIDE_PRESS.replace("steps = 300", "steps = 80"))

    def run(out, *args):
        sets = ["--quiet", "--set", "output.checkpoint_every=40", "-o", str(out)]
        r = run_mpi(2, ["-m", "pmpar", "run", str(deck), *sets, *args])
        assert r.returncode == 0, r.stderr[-2000:]

    run(tmp_path / "ref")
    out = tmp_path / "run"
    run(out, "--set", "run.steps=40")
    with h5py.File(out / "particles.h5", "r+") as f:  # as an older version wrote it:
        del f["observables/tup_contacts"]
        del f["observables/friction_work"]
        groups = [g for g in f["observables"].values()] + [g for g in f["particles/all"].values()]
        for g in groups:  # and a step and a time of its own in every series
            if isinstance(g, h5py.Group) and "step" in g:
                for k in ("step", "time"):
                    a, attrs = g[k][()], dict(g[k].attrs)
                    del g[k]
                    g.create_dataset(k, data=a, maxshape=(None,), chunks=(256,))
                    g[k].attrs.update(attrs)
        assert f["observables/total/step"].id != f["observables/kinetic/step"].id
    run(out, "--restart", str(out / "checkpoint.h5"))
    with h5py.File(out / "particles.h5", "r") as f, h5py.File(tmp_path / "ref/particles.h5") as r:
        for name in r["observables"]:  # every series continued in its own step and time
            for k in ("step", "time", "value"):
                if name not in ("tup_contacts", "friction_work") or k != "value":
                    a, b = f[f"observables/{name}/{k}"][()], r[f"observables/{name}/{k}"][()]
                    assert np.array_equal(a, b), (name, k)
        for name, g in r["particles/all"].items():
            if isinstance(g, h5py.Group) and "step" in g:
                for k in ("step", "time"):
                    a, b = f[f"particles/all/{name}/{k}"][()], r[f"particles/all/{name}/{k}"][()]
                    assert np.array_equal(a, b), (name, k)
        for name in ("tup_contacts", "friction_work"):
            g, want = f[f"observables/{name}"], r[f"observables/{name}"]
            assert np.array_equal(g["step"][()], want["step"][()]), name
            assert np.array_equal(g["time"][()], want["time"][()]), name
            v, w, after = g["value"][()], want["value"][()], want["step"][()] >= 40
            assert np.all(np.isnan(v[~after])) and np.array_equal(v[after], w[after]), name
        assert g["value"].attrs["unit"] == want["value"].attrs["unit"]
        assert np.min(f["observables/tup_contacts/value"][()][after]) > 64


@pytest.mark.parametrize("layout", ["shared", "per_series"])
def test_restart_cuts_what_the_run_wrote_after_its_checkpoint(tmp_path, layout):
    # rows a run wrote after its last checkpoint (here: junk appended to every series)
    # are cut at the restart, also of a field and a probe the restarted deck no longer
    # writes (their values share the frames' or the rows' step and time), in the shared
    # layout and in the older one with a step and time per series
    from test_loads import WIDE_PRESS

    deck = tmp_path / "press.toml"
    probe = '[[probe]]\nname = "mid"\npoint = [0.15, 0.004]\n'
    deck.write_text(WIDE_PRESS.replace("steps = 300", "steps = 80") + probe)
    dropped = tmp_path / "press_without_probe.toml"  # (the restart's deck)
    dropped.write_text(WIDE_PRESS.replace("steps = 300", "steps = 80"))

    def run(out, *args, path=deck):
        sets = ["--quiet", "--set", "output.checkpoint_every=40", "--set", "output.every=20"]
        r = run_mpi(2, ["-m", "pmpar", "run", str(path), *sets, "-o", str(out), *args])
        assert r.returncode == 0, r.stderr[-2000:]

    run(tmp_path / "ref")
    out = tmp_path / "run"
    run(out, "--set", "run.steps=40")
    with h5py.File(out / "particles.h5", "r+") as f:
        groups = [g for top in ("observables", "particles/all") for g in f[top].values()]
        groups = [g for g in groups if isinstance(g, h5py.Group) and "step" in g]
        if layout == "per_series":
            for g in groups:
                for k in ("step", "time"):
                    a = g[k][()]
                    del g[k]
                    g.create_dataset(k, data=a, maxshape=(None,), chunks=(256,))
        seen = set()
        for g in groups:  # three rows of junk after the checkpoint, every dataset once
            for k in ("step", "time", "value"):
                if g[k].id not in seen:
                    seen.add(g[k].id)
                    n = g[k].shape[0]
                    g[k].resize(n + 3, axis=0)
                    g[k][n:] = 7 if g[k].dtype.kind == "i" else -1.0
        shared = f["observables/total/step"].id == f["observables/kinetic/step"].id
        assert shared == (layout == "shared")
        velocity = f["particles/all/velocity/value"][:3]
        probed = f["observables/mid/value"][:3]
    fields = '["position", "fracture_density", "fragment"]'
    restart = ("--restart", str(out / "checkpoint.h5"), "--set", f"output.fields={fields}")
    run(out, *restart, path=dropped)  # (without the probe, and without velocity frames)
    with h5py.File(out / "particles.h5", "r") as f, h5py.File(tmp_path / "ref/particles.h5") as r:
        rows = int(np.count_nonzero(r["observables/total/step"][()] < 40))
        for name in r["observables"]:
            if name == "mid":  # the probe's series: the rows before the checkpoint
                a, b = f[f"observables/{name}/value"][()], r[f"observables/{name}/value"][:rows]
                assert rows == 2 and np.array_equal(a, b), name
                continue
            for k in ("step", "time", "value"):
                a, b = f[f"observables/{name}/{k}"][()], r[f"observables/{name}/{k}"][()]
                assert np.array_equal(a, b), (name, k)
        for name in ("position", "fracture_density", "fragment"):
            for k in ("step", "time", "value"):
                a, b = f[f"particles/all/{name}/{k}"][()], r[f"particles/all/{name}/{k}"][()]
                assert np.array_equal(a, b), (name, k)
        # no longer written: cut to the frames before the checkpoint (at step 40; the
        # restart writes the frame of step 40 again), not left with the junk (in either
        # layout: with a step and time of its own they are cut alike)
        before = int(np.count_nonzero(r["particles/all/velocity/step"][()] < 40))
        v = f["particles/all/velocity/value"][()]
        assert before == 2 and np.array_equal(v, velocity[:before])
        assert np.array_equal(f["observables/mid/value"][()], probed[:rows])
    from pmpar.io.reader import open_run

    assert open_run(out).frames == before  # (the reader keeps the frames every field has)
