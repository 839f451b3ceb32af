"""3D pictures (a section through a plane, a face) and colours in pmpar plot; pmpar animate
writes GIF and MP4 with one picture per frame; bad input is one line, exit 2, no file.

Runs as in tests/test_export.py: the demo deck at a coarse spacing (2D, 5
frames) and jobs/punch3d.toml (FCC, 6 frames).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest
from conftest import ROOT, mpi_env
from test_export import RUNS, _one_error_line, make_run, pmpar

from pmpar.io import animate, plot
from pmpar.io.reader import open_run


@pytest.fixture(scope="module")
def run2d(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("v2d") / "out", *RUNS["2d"])


@pytest.fixture(scope="module")
def run3d(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("v3d") / "out", *RUNS["3d"])


def _check_png(path):
    import matplotlib.image

    assert path.is_file() and path.stat().st_size > 10_000, path
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and np.ptp(img[..., :3]) > 0.5, f"{path} looks uniform"


# ----------------------------------------------------------------------
def test_section_is_one_lattice_layer(run3d):
    with open_run(run3d) as run:
        z0 = run.position(0)[:, 2]
        v = plot.body_view(run, section="z=25mm")
        layer = run.spacing * math.sqrt(2.0 / 3.0)
        plane = z0[v.sel[0]]
        assert abs(plane - 0.025) <= 0.5 * layer
        np.testing.assert_allclose(z0[v.sel], plane, atol=1e-12)  # one layer, all of it
        assert len(v.sel) == np.count_nonzero(np.abs(z0 - plane) < 1e-9) > 100
        assert v.axes == (0, 1) and "section z = " in v.caption
        auto = plot.body_view(run)  # the automatic choice: the layer nearest mid z
        mid = 0.5 * (z0.min() + z0.max())
        assert abs(z0[auto.sel[0]] - mid) <= 0.5 * layer
        x = plot.body_view(run, section="x=0.05")
        assert x.axes == (1, 2) and 0 < len(x.sel) < run.n_particles


def test_face_view_draws_the_near_side_last(run3d):
    with open_run(run3d) as run:
        x = run.position(-1)
        for face, a, near in (("z+", 2, np.max), ("z-", 2, np.min), ("-x", 0, np.min)):
            v = plot.body_view(run, face=face)
            assert len(v.sel) == run.n_particles and a not in v.axes
            order = v.order(x)
            assert x[v.sel[order[-1]], a] == near(x[:, a])
            assert np.all(np.diff(v.depth[1] * x[v.sel[order], a]) >= 0)


def test_plot_section_face_and_colours(run3d, tmp_path, capsys):
    out = tmp_path / "png"
    cases = [
        (["--section", "z=0.025"], "_z25mm"),
        (["--face", "z+", "--color", "fragment"], "_facez+_fragment"),
        (["--section", "x=0.05", "--color", "speed"], "_x50mm_speed"),
    ]
    with open_run(run3d) as run:
        last = int(run.steps[-1])
    for args, tag in cases:
        assert plot.main([str(run3d), "--frames", "-1", "-o", str(out), *args]) == 0
        printed = capsys.readouterr().out.split()
        png = out / f"body_{last}{tag}.png"
        assert str(png) in printed
        _check_png(png)


def test_plot_view_errors(run2d, run3d, capsys):
    for args, words in (
        ([run2d, "--section", "z=0"], "is a 2D run"),
        ([run3d, "--section", "z=1"], "the body spans z"),
        ([run3d, "--section", "q=1"], "not a plane"),
        ([run3d, "--face", "z"], "not a face"),
        ([run3d, "--section", "z=0.02", "--face", "z+"], "give one of them"),
        ([run3d, "--color", "stress"], "no field 'stress'"),
    ):
        assert plot.main([str(a) for a in args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("pmpar: error: ") and words in err[0], err


# ----------------------------------------------------------------------
def test_animate_gif_has_a_picture_per_frame(run2d, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "film.gif"
    assert animate.main([str(run2d), "-o", str(out), "--dpi", "60"]) == 0
    cap = capsys.readouterr()
    assert cap.out.strip() == str(out)
    with open_run(run2d) as run, Image.open(out) as im:
        assert im.n_frames == run.frames >= 3
        w, h = im.size
        assert 300 < w < 700 and 300 < h < 800 and w % 2 == 0 and h % 2 == 0
        frames = run.frames
    assert f"{frames}/{frames} frames" in cap.err  # the progress line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["film.gif"]


def test_animate_mp4_of_a_3d_section(run3d, tmp_path, capsys):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "film.mp4"
    args = [str(run3d), "-o", str(out), "--section", "z=0.025", "--color", "speed"]
    assert animate.main([*args, "--dpi", "60"]) == 0
    capsys.readouterr()
    gen = imageio_ffmpeg.read_frames(str(out))
    meta = next(gen)
    n = sum(1 for _ in gen)
    with open_run(run3d) as run:
        assert n == run.frames >= 4
    w, h = meta["size"]
    assert 300 < w < 800 and 300 < h < 800


def test_animate_bad_input_leaves_no_file(tmp_path, run2d):
    empty = tmp_path / "empty"
    empty.mkdir()
    line = _one_error_line(pmpar("animate", empty, "-o", tmp_path / "a.gif"))
    assert "particles.h5 does not exist" in line
    pos = make_run(tmp_path / "pos", RUNS["2d"][0], (*RUNS["2d"][1], 'output.fields=["position"]'))
    line = _one_error_line(pmpar("animate", pos, "--color", "speed", "-o", tmp_path / "a.gif"))
    assert "no field 'velocity'" in line
    line = _one_error_line(pmpar("animate", run2d, "-o", tmp_path / "a.avi"))
    assert ".gif or .mp4" in line
    with h5py.File(pos / "particles.h5", "r+"):
        line = _one_error_line(pmpar("animate", pos, "-o", tmp_path / "a.gif"))
    assert "still being written" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "pos"]
    assert not (pos / "plots").exists() or not any((pos / "plots").iterdir())


def test_make_demo_ends_with_the_paths_of_its_pictures(run2d):
    """The demo recipe after its run (make -n), on a small run: OVITO file, film, PNGs last."""
    if shutil.which("make") is None:
        pytest.skip("no make")
    venv = os.path.dirname(os.path.dirname(sys.executable))
    # under `make test` this is a sub-make: no "make[1]: Entering directory" lines
    env = {k: v for k, v in os.environ.items() if k not in ("MAKELEVEL", "MAKEFLAGS", "MFLAGS")}
    r = subprocess.run(
        ["make", "--no-print-directory", "-n", "-o", "env", "demo", f"VENV={venv}",
         f"DEMO={run2d}"],
        cwd=ROOT, capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    run_line = next(i for i, ln in enumerate(lines) if " -m pmpar run jobs/punch.toml" in ln)
    after = "\n".join(lines[run_line + 1 :]).replace(f"{venv}/bin/python", sys.executable)
    s = subprocess.run(
        ["sh", "-ec", after], cwd=ROOT, env=mpi_env(), capture_output=True, text=True, timeout=300
    )
    assert s.returncode == 0, s.stderr
    out = s.stdout.strip().splitlines()
    assert any(ln.startswith("for OVITO:") and ln.endswith("particles.gsd") for ln in out)
    assert any(ln.startswith("animation:") and ln.endswith("animation.gif") for ln in out)
    k = out.index("pictures:")
    pngs = out[k + 1 :]
    assert pngs and all(p.endswith(".png") and os.path.isfile(p) for p in pngs), out
    assert any("body_" in p for p in pngs) and any(p.endswith("energy.png") for p in pngs)
