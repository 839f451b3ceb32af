"""Bad input on the command line: one line "pmpar: error: KEY: ...", exit status 2.

Every case starts from the small valid deck ``BASE`` below and breaks one thing.
``pmpar.cli.main`` runs in-process; the error must name the offending key, be one
line on stderr, and never be a traceback. A few cases run ``python -m pmpar`` as a
subprocess and under ``mpirun -n 2`` (only rank 0 prints, every rank exits with 2,
nothing hangs).

Some cases were bugs found while writing this file (misspelt keys in arrays of
tables, non-UTF-8 decks, 64-bit seeds, unit typos in the spacing, material
names that are not HDF5 names, --set not recorded); they are fixed and stay here.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from pmpar.cli import main

ROOT = Path(__file__).resolve().parents[1]

# --------------------------------------------------------------------------
# the valid deck the cases mutate (126 particles, 2 steps, last frame only)
# --------------------------------------------------------------------------
LATTICE = """\
[lattice]
kind = "triangular"
spacing = 0.005
size = [0.05, 0.05]
"""
MATERIAL = """\
[[material]]
name = "concrete"
density = 2400.0
law = "linear"
E = 30.0e9
r_t = 1.0015
r_c = 0.9
"""
REGION = """\
[[region]]
material = "concrete"
shape = "all"
"""
BOUNDARY = """\
[[boundary]]
kind = "fixed"
shape = "box"
min = [0.0, 0.0]
max = [0.05, 0.003]
"""
RUN = """\
[run]
steps = 2
"""
OUTPUT = """\
[output]
every = 0
"""
SECTIONS = ("lattice", "material", "region", "boundary", "run", "output")
BLOCKS = dict(zip(SECTIONS, (LATTICE, MATERIAL, REGION, BOUNDARY, RUN, OUTPUT), strict=True))

FCC = """\
[lattice]
kind = "fcc"
spacing = 0.005
size = [0.02, 0.02, 0.02]
"""

LINEAR_LAW = 'law = "linear"\nE = 30.0e9\nr_t = 1.0015\nr_c = 0.9\n'


def deck(**blocks: str | None) -> str:
    """BASE with whole sections replaced (``name=text``) or dropped (``name=None``)."""
    unknown = set(blocks) - set(SECTIONS)
    assert not unknown, unknown
    parts = [blocks.get(s, BLOCKS[s]) for s in SECTIONS]
    return "\n".join(p for p in parts if p is not None)


BASE = deck()


def sub(old: str, new: str, text: str = BASE) -> str:
    """``text`` with the one occurrence of ``old`` replaced by ``new``."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


def law(lines: str) -> str:
    """BASE with the linear law lines of material[0] replaced by ``lines``."""
    return sub(LINEAR_LAW, lines)


def run_key(line: str) -> str:
    """BASE with ``line`` added to [run]."""
    return sub("steps = 2\n", f"steps = 2\n{line}\n")


LJ = 'law = "lj"\n'


# --------------------------------------------------------------------------
# the table: (deck text or bytes, extra command-line arguments, substrings the
# error line must contain: the offending key first)
# --------------------------------------------------------------------------
CASES = [
    # --- TOML itself
    pytest.param(
        sub("spacing = 0.005", "spacing = = 0.005"),
        [],
        ["TOML syntax error", "line 3"],
        id="toml-syntax-error",
    ),
    pytest.param(
        sub('kind = "triangular"', "kind = triangular"),
        [],
        ["TOML syntax error"],
        id="toml-bare-string",
    ),
    pytest.param("", [], ["lattice: missing section"], id="empty-file"),
    # --- unknown / misspelt keys
    pytest.param(
        BASE + "\n[outptu]\nevery = 1\n",
        [],
        ["outptu", "did you mean 'output'"],
        id="unknown-top-level",
    ),
    pytest.param(
        sub("spacing =", "spacng ="),
        [],
        ["lattice.spacng", "did you mean 'spacing'"],
        id="misspelt-lattice-key",
    ),
    pytest.param(
        sub("density =", "densty ="),
        [],
        ["material[0].densty", "did you mean 'density'"],
        id="misspelt-material-key",
    ),
    pytest.param(
        run_key("t_edn = 1.0"), [], ["run.t_edn", "did you mean 't_end'"], id="misspelt-run-key"
    ),
    pytest.param(
        sub("every = 0", "evry = 0"),
        [],
        ["output.evry", "did you mean 'every'"],
        id="misspelt-output-key",
    ),
    pytest.param(
        BASE + "\n[initial]\nvelocty = [0.0, 0.0]\n",
        [],
        ["initial.velocty", "did you mean 'velocity'"],
        id="misspelt-initial-key",
    ),
    pytest.param(
        BASE + "\n[decomposition]\nskn = 0.3\n",
        [],
        ["decomposition.skn", "did you mean 'skin'"],
        id="misspelt-decomposition-key",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "all"\nradius = 0.01'),
        [],
        ["region[0].radius", "not used by shape 'all'"],
        id="key-not-used-by-shape",
    ),
    pytest.param(
        sub('material = "concrete"\nshape', 'matrial = "concrete"\nshape'),
        [],
        ["region[0].matrial", "did you mean 'material'"],
        id="misspelt-region-key",
    ),
    pytest.param(
        sub('kind = "fixed"', 'knd = "fixed"'),
        [],
        ["boundary[0].knd", "did you mean 'kind'"],
        id="misspelt-boundary-key",
    ),
    pytest.param(
        sub('kind = "fixed"', 'kind = "velocity"\nvelocty = [0.0, -1.0]'),
        [],
        ["boundary[0].velocty", "did you mean 'velocity'"],
        id="misspelt-boundary-velocity",
    ),
    # --- missing sections
    pytest.param(deck(lattice=None), [], ["lattice: missing section"], id="missing-lattice"),
    pytest.param(deck(run=None), [], ["run: missing section"], id="missing-run"),
    pytest.param(deck(material=None), [], ["material: missing section"], id="missing-material"),
    pytest.param(
        deck(region=None) + "\n" + MATERIAL.replace("concrete", "steel"),
        [],
        ["region: missing section", "several materials"],
        id="two-materials-no-region",
    ),
    pytest.param(
        sub("[lattice]", "[[lattice]]"),
        [],
        ["lattice: must be a table"],
        id="lattice-array-of-tables",
    ),
    pytest.param(
        'material = "concrete"\n' + deck(material=None),
        [],
        ["material: must be an array of tables"],
        id="material-not-a-table",
    ),
    # --- wrong types and shapes
    pytest.param(
        sub("spacing = 0.005", 'spacing = "0.005"'),
        [],
        ["lattice.spacing", "must be a number"],
        id="spacing-string",
    ),
    pytest.param(
        sub("spacing = 0.005", "spacing = true"),
        [],
        ["lattice.spacing", "must be a number"],
        id="spacing-bool",
    ),
    pytest.param(
        sub("spacing = 0.005", "spacing = nan"), [], ["lattice.spacing", "finite"], id="spacing-nan"
    ),
    pytest.param(
        sub("size = [0.05, 0.05]", "size = [0.05, 0.05, 0.05]"),
        [],
        ["lattice.size", "2 components"],
        id="size-3-components-in-2d",
    ),
    pytest.param(
        sub("size = [0.05, 0.05]", "size = [0.05]"),
        [],
        ["lattice.size", "2 components"],
        id="size-1-component",
    ),
    pytest.param(
        sub("size = [0.05, 0.05]", 'size = ["0.05", 0.05]'),
        [],
        ["lattice.size", "list of 2 numbers"],
        id="size-string-component",
    ),
    pytest.param(
        sub("size = [0.02, 0.02, 0.02]", "size = [0.02, 0.02]", FCC + BASE[len(LATTICE) :]),
        [],
        ["lattice.size", "3 components"],
        id="size-2-components-in-3d",
    ),
    pytest.param(
        sub("steps = 2", "steps = 2.0"), [], ["run.steps", "must be an integer"], id="steps-float"
    ),
    pytest.param(
        sub('kind = "triangular"', 'kind = "triangle"'),
        [],
        ["lattice.kind", "did you mean 'triangular'"],
        id="lattice-kind-misspelt",
    ),
    pytest.param(
        sub("size = [0.05, 0.05]", "size = [0.05, 0.05]\nthickness = 0.0"),
        [],
        ["lattice.thickness", "> 0"],
        id="thickness-zero",
    ),
    pytest.param(
        FCC + "thickness = 0.01\n" + deck(lattice=None, boundary=None),
        [],
        ["lattice.thickness", "only for 2D"],
        id="thickness-in-3d",
    ),
    # --- non-positive / out-of-range numbers
    pytest.param(
        sub("density = 2400.0", "density = 0.0"),
        [],
        ["material[0].density", "must be > 0"],
        id="density-zero",
    ),
    pytest.param(
        sub("density = 2400.0", "density = -2400.0"),
        [],
        ["material[0].density", "must be > 0"],
        id="density-negative",
    ),
    pytest.param(
        sub("spacing = 0.005", "spacing = -0.005"),
        [],
        ["lattice.spacing", "must be > 0"],
        id="spacing-negative",
    ),
    pytest.param(
        sub("spacing = 0.005", "spacing = 0"),
        [],
        ["lattice.spacing", "must be > 0"],
        id="spacing-zero",
    ),
    pytest.param(
        sub("size = [0.05, 0.05]", "size = [0.05, 0.0]"),
        [],
        ["lattice.size", "every component must be > 0"],
        id="size-component-zero",
    ),
    pytest.param(
        sub("size = [0.05, 0.05]", "size = [-0.05, 0.05]"),
        [],
        ["lattice.size", "every component must be > 0"],
        id="size-component-negative",
    ),
    pytest.param(
        sub("r_t = 1.0015", "r_t = 1.0"), [], ["material[0].r_t", "must be > 1"], id="r_t-equal-1"
    ),
    pytest.param(
        sub("r_t = 1.0015", "r_t = 0.99"), [], ["material[0].r_t", "must be > 1"], id="r_t-below-1"
    ),
    pytest.param(
        sub("r_c = 0.9", "r_c = 1.0"), [], ["material[0].r_c", "[0, 1)"], id="r_c-equal-1"
    ),
    pytest.param(
        sub("r_c = 0.9", "r_c = 1.2"), [], ["material[0].r_c", "[0, 1)"], id="r_c-above-1"
    ),
    pytest.param(
        sub("r_c = 0.9", "r_c = -0.1"), [], ["material[0].r_c", "[0, 1)"], id="r_c-negative"
    ),
    pytest.param(
        sub("E = 30.0e9", "E = -30.0e9"), [], ["material[0].E", "must be > 0"], id="E-negative"
    ),
    # --- the linear law (Eq. 15)
    pytest.param(
        law('law = "linear"\nE = 30.0e9\n'),
        [],
        ["material[0].r_t", "missing key"],
        id="linear-without-r_t",
    ),
    pytest.param(
        law('law = "linear"\nE = 30.0e9\nS0 = 1.5e8\nr_t = 1.0015\n'),
        [],
        ["material[0].E", "exactly one of E or S0"],
        id="linear-E-and-S0",
    ),
    pytest.param(
        law('law = "linear"\nr_t = 1.0015\n'),
        [],
        ["material[0].E", "exactly one of E or S0"],
        id="linear-neither-E-nor-S0",
    ),
    pytest.param(
        law('law = "linear"\nE = 30.0e9\nr_t = 1.0015\np = 3\n'),
        [],
        ["material[0].p", "not used by law 'linear'"],
        id="linear-with-p",
    ),
    pytest.param(
        law('law = "linar"\nE = 30.0e9\nr_t = 1.0015\n'),
        [],
        ["material[0].law", "did you mean 'linear'"],
        id="law-misspelt",
    ),
    # --- the LJ law (Eq. 1)
    pytest.param(
        law('law = "softening"\nE = 3e10\nr_t = 1.001\n'),
        [],
        ["material[0].r_p", "missing key", "1 < r_p < r_t"],
        id="softening-without-r_p",
    ),
    pytest.param(
        law('law = "softening"\nE = 3e10\nr_t = 1.001\nr_p = 1.002\n'),
        [],
        ["material[0].r_p", "must be > 1 and < r_t = 1.001"],
        id="softening-r_p-past-r_t",
    ),
    pytest.param(
        law('law = "softening"\nE = 3e10\nr_t = 1.001\nr_p = 1.0005\np = 3\n'),
        [],
        ["material[0].p", "not used by law 'softening'"],
        id="softening-with-p",
    ),
    pytest.param(
        sub("r_c = 0.9\n", "r_c = 0.9\nr_p = 1.001\n"),
        [],
        ["material[0].r_p", "only for law 'softening', not 'linear'"],
        id="r_p-with-linear",
    ),
    pytest.param(
        law(LJ + "q = 5\nE = 3e10\n"), [], ["material[0].p", "needs p and q"], id="lj-without-p"
    ),
    pytest.param(
        law(LJ + "p = 3\nE = 3e10\n"), [], ["material[0].q", "needs p and q"], id="lj-without-q"
    ),
    pytest.param(
        law(LJ + "E = 3e10\n"), [], ["material[0].p", "needs p and q"], id="lj-without-p-and-q"
    ),
    pytest.param(
        law(LJ + "p = 5\nq = 5\nE = 3e10\n"),
        [],
        ["material[0].q", "must be > p"],
        id="lj-q-equal-p",
    ),
    pytest.param(
        law(LJ + "p = 5\nq = 3\nE = 3e10\n"),
        [],
        ["material[0].q", "must be > p"],
        id="lj-q-below-p",
    ),
    pytest.param(
        law(LJ + "p = 0.5\nq = 3\nE = 3e10\n"),
        [],
        ["material[0].p", "must be >= 1"],
        id="lj-p-below-1",
    ),
    pytest.param(
        law(LJ + "p = 3\nq = 5\nG = 1.0\n"),
        [],
        ["material[0].H", "G and H go together"],
        id="lj-G-without-H",
    ),
    pytest.param(
        law(LJ + "p = 3\nq = 5\nH = 1.0\n"),
        [],
        ["material[0].G", "G and H go together"],
        id="lj-H-without-G",
    ),
    pytest.param(
        law(LJ + "p = 3\nq = 5\nE = 3e10\nG = 1.0\nH = 1.0\n"),
        [],
        ["material[0].E", "exactly one of E, or G and H"],
        id="lj-E-and-G-H",
    ),
    pytest.param(
        law(LJ + "p = 3\nq = 5\n"),
        [],
        ["material[0].E", "exactly one of E, or G and H"],
        id="lj-no-E-no-G-H",
    ),
    pytest.param(
        law(LJ + "p = 3\nq = 5\nS0 = 1.5e8\n"),
        [],
        ["material[0].S0", "not used by law 'lj'"],
        id="lj-with-S0",
    ),
    pytest.param(
        law(LJ + "p = 3\nq = 5\nG = 1.0\nH = 1.0\n"),
        [],
        ["material[0].G", "lattice.spacing"],
        id="lj-G-H-equilibrium-not-r0",
    ),
    # --- material names
    pytest.param(
        sub('name = "concrete"', 'name = "void"'),
        [],
        ["material[0].name", "'void' is reserved"],
        id="material-named-void",
    ),
    pytest.param(
        BASE + "\n" + MATERIAL, [], ["material[1].name", "duplicate"], id="duplicate-material-name"
    ),
    # --- regions and shapes
    pytest.param(
        sub('material = "concrete"', 'material = "concret"'),
        [],
        ["region[0].material", "unknown material 'concret'", "did you mean 'concrete'"],
        id="region-unknown-material",
    ),
    pytest.param(
        FCC
        + deck(
            lattice=None,
            boundary=None,
            region=REGION.replace(
                'shape = "all"', 'shape = "circle"\ncenter = [0.01, 0.01, 0.01]\nradius = 0.005'
            ),
        ),
        [],
        ["region[0].shape", "'circle' is for 2D"],
        id="circle-in-3d",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "sphere"\ncenter = [0.01, 0.01]\nradius = 0.01'),
        [],
        ["region[0].shape", "'sphere' is for 3D"],
        id="sphere-in-2d",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "circel"\ncenter = [0.01, 0.01]\nradius = 0.01'),
        [],
        ["region[0].shape", "did you mean 'circle'"],
        id="shape-misspelt",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "box"\nmin = [0.03, 0.0]\nmax = [0.01, 0.05]'),
        [],
        ["region[0].max", "must be >= min"],
        id="region-box-max-below-min",
    ),
    pytest.param(
        sub("max = [0.05, 0.003]", "max = [0.05, -0.003]"),
        [],
        ["boundary[0].max", "must be >= min"],
        id="boundary-box-max-below-min",
    ),
    pytest.param(
        sub("max = [0.05, 0.003]\n", ""),
        [],
        ["boundary[0].max", "missing key"],
        id="box-without-max",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "circle"\ncenter = [0.01, 0.01]\nradius = 0.0'),
        [],
        ["region[0].radius", "must be > 0"],
        id="circle-radius-zero",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "circle"\ncenter = [0.01, 0.01, 0.0]\nradius = 1'),
        [],
        ["region[0].center", "2 components"],
        id="circle-center-3-components",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "cylinder"\ncenter = [0.01, 0.01]\nradius = 0.01'),
        [],
        ["region[0].shape", "'cylinder' is for 3D"],
        id="cylinder-in-2d",
    ),
    pytest.param(
        FCC
        + deck(
            lattice=None,
            boundary=None,
            region=REGION.replace(
                'shape = "all"',
                'shape = "cylinder"\ncenter = [0.01, 0.01, 0.01]\nradius = 0.005\naxis = "w"',
            ),
        ),
        [],
        ["region[0].axis", "'w'"],
        id="cylinder-axis-unknown",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "circle"\ncenter = [0.01, 0.01]\nradius = 0.01\naxis = "z"'),
        [],
        ["region[0].axis", "not used by shape 'circle'"],
        id="axis-with-circle",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "circle"\ncenter = [0.01, 0.01]\nradius = 0.01\noutside = 1'),
        [],
        ["region[0].outside", "true or false"],
        id="outside-not-bool",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "all"\noutside = true'),
        [],
        ["region[0].outside", "not used by shape 'all'"],
        id="outside-with-all",
    ),
    # --- boundaries
    pytest.param(
        sub('kind = "fixed"', 'kind = "fxed"'),
        [],
        ["boundary[0].kind", "did you mean 'fixed'"],
        id="boundary-kind-misspelt",
    ),
    pytest.param(
        sub('kind = "fixed"', 'kind = "velocity"'),
        [],
        ["boundary[0].velocity", "missing key"],
        id="velocity-boundary-without-velocity",
    ),
    pytest.param(
        sub('kind = "fixed"', 'kind = "fixed"\nvelocity = [0.0, 1.0]'),
        [],
        ["boundary[0].velocity", "not used by kind 'fixed'"],
        id="fixed-boundary-with-velocity",
    ),
    # --- [initial]
    pytest.param(
        BASE + "\n[initial]\nvelocity = [0.0, 0.0, 0.0]\n",
        [],
        ["initial.velocity", "2 components"],
        id="initial-velocity-3-components",
    ),
    pytest.param(
        BASE + "\n[initial]\nrandom_velocity = -1.0\n",
        [],
        ["initial.random_velocity", "must be >= 0"],
        id="random-velocity-negative",
    ),
    pytest.param(
        BASE + "\n[initial]\nseed = 1.5\n",
        [],
        ["initial.seed", "must be an integer"],
        id="seed-float",
    ),
    pytest.param(
        BASE + "\n[initial]\nseed = -1\n", [], ["initial.seed", "must be >= 0"], id="seed-negative"
    ),
    pytest.param(
        BASE + '\n[[initial.region]]\nshape = "all"\n',
        [],
        ["initial.region[0].velocity", "missing key"],
        id="initial-region-no-velocity",
    ),
    pytest.param(
        BASE + "\n[initial]\nrandom_velocity = 1.0\nseed = 18446744073709551616\n",
        [],
        ["initial.seed"],
        id="seed-beyond-64-bit",
    ),
    # --- [run]
    pytest.param(
        run_key("t_end = 1e-5"),
        [],
        ["run.t_end", "exactly one of run.t_end or run.steps"],
        id="run-t_end-and-steps",
    ),
    pytest.param(
        sub("steps = 2\n", "thermo_every = 1\n"),
        [],
        ["run.t_end", "exactly one of run.t_end or run.steps"],
        id="run-neither-t_end-nor-steps",
    ),
    pytest.param(
        sub("steps = 2", "steps = -1"), [], ["run.steps", "must be >= 0"], id="steps-negative"
    ),
    pytest.param(
        run_key('dt = "fast"'), [], ["run.dt", 'must be "auto" or a time step'], id="dt-fast"
    ),
    pytest.param(run_key("dt = 0.0"), [], ["run.dt", "must be > 0"], id="dt-zero"),
    pytest.param(run_key("dt = -1e-7"), [], ["run.dt", "must be > 0"], id="dt-negative"),
    pytest.param(
        run_key("dt_safety = 1.5"), [], ["run.dt_safety", "(0, 1]"], id="dt_safety-above-1"
    ),
    pytest.param(
        run_key("dt_safety = 0"), [], ["run.dt_safety", "must be > 0"], id="dt_safety-zero"
    ),
    pytest.param(
        run_key("damping = -1.0"), [], ["run.damping", "must be >= 0"], id="damping-negative"
    ),
    pytest.param(
        run_key('damping = "lots"'), [], ["run.damping", "must be a number"], id="damping-string"
    ),
    # --- [contact]
    pytest.param(
        BASE + "\n[contact]\nfriction = -0.1\n",
        [],
        ["contact.friction", "must be >= 0"],
        id="friction-negative",
    ),
    pytest.param(
        BASE + '\n[contact]\nfriction = "high"\n',
        [],
        ["contact.friction", "must be a number"],
        id="friction-string",
    ),
    pytest.param(
        BASE + "\n[contact]\nfriction = true\n",
        [],
        ["contact.friction", "must be a number"],
        id="friction-bool",
    ),
    pytest.param(
        BASE + "\n[contact]\nfriction = nan\n",
        [],
        ["contact.friction", "must be finite"],
        id="friction-nan",
    ),
    pytest.param(
        BASE + "\n[contact]\nfriction = 0.5\nfriction_rate = 0.0\n",
        [],
        ["contact.friction_rate", "must be > 0"],
        id="friction_rate-zero",
    ),
    pytest.param(
        BASE + '\n[contact]\nfriction_rate = "fast"\n',
        [],
        ["contact.friction_rate", "must be a number"],
        id="friction_rate-string",
    ),
    pytest.param(
        BASE + "\n[contact]\nfrictoin = 0.5\n",
        [],
        ["contact.frictoin", "unknown key", "did you mean 'friction'"],
        id="friction-misspelt",
    ),
    pytest.param(
        BASE + "\n[contact]\nfriction = -1\n",
        ["--set", "contact.friction=0.5", "--set", "contact.friction_rate=-2"],
        ["contact.friction_rate", "must be > 0"],
        id="friction_rate-negative-by-set",
    ),
    pytest.param(
        # the lattice allows 1.07e-6 s, a dashpot at 40 times the default rate 9.3e-8 s
        run_key("dt = 2e-7") + "\n[contact]\nfriction = 0.5\nfriction_rate = 10.0\n",
        [],
        ["run.dt", "above the stability limit", "friction_rate", "--unsafe-dt"],
        id="dt-above-the-friction-limit",
    ),
    pytest.param(
        run_key("thermo_every = 0"),
        [],
        ["run.thermo_every", "must be >= 1"],
        id="thermo_every-zero",
    ),
    pytest.param(
        run_key("dt = 1e-4"),
        [],
        ["run.dt", "above the stability limit", "--unsafe-dt"],
        id="dt-far-above-stability-limit",
    ),
    # --- [output] and [decomposition]
    pytest.param(
        sub("every = 0", "every = -1"),
        [],
        ["output.every", "must be >= 0"],
        id="output-every-negative",
    ),
    pytest.param(
        BASE + '\n[decomposition]\naxis = "z"\n',
        [],
        ["decomposition.axis", "'auto', 'x', 'y'"],
        id="axis-z-in-2d",
    ),
    pytest.param(
        BASE + "\n[decomposition]\nskin = 0.0\n",
        [],
        ["decomposition.skin", "must be > 0"],
        id="skin-zero",
    ),
    # --- a body without particles (found collectively, after the plane histogram)
    pytest.param(
        BASE + '\n[[region]]\nmaterial = "void"\nshape = "all"\n',
        [],
        ["region: the body holds no particles"],
        id="void-covers-everything",
    ),
    pytest.param(
        sub('shape = "all"', 'shape = "box"\nmin = [1.0, 1.0]\nmax = [2.0, 2.0]'),
        [],
        ["region: the body holds no particles"],
        id="region-outside-the-lattice",
    ),
    pytest.param(
        sub("spacing = 0.005", "spacing = 5e-9"), [], ["lattice"], id="spacing-typo-1e15-sites"
    ),
    # --- --set
    pytest.param(
        BASE,
        ["--set", "material.5.E=1"],
        ["material.5", "no such array entry"],
        id="set-index-out-of-range",
    ),
    pytest.param(
        BASE, ["--set", "material.E=1"], ["material", "give an index"], id="set-array-without-index"
    ),
    pytest.param(
        BASE,
        ["--set", "initial.region.0.velocity=[1.0, 0.0]"],
        ["initial.region", "no such array in the deck"],
        id="set-missing-array",
    ),
    pytest.param(
        BASE,
        ["--set", "run.steps"],
        ["run.steps", "--set needs section.key=value"],
        id="set-without-equals",
    ),
    pytest.param(
        BASE,
        ["--set", "steps=3"],
        ["steps", "--set needs section.key=value"],
        id="set-without-section",
    ),
    pytest.param(
        BASE,
        ["--set", "run.steps.x=3"],
        ["run.steps.x", "is not a table entry"],
        id="set-through-a-value",
    ),
    pytest.param(
        BASE, ["--set", "run.stesp=3"], ["run.stesp", "did you mean 'steps'"], id="set-misspelt-key"
    ),
    pytest.param(
        BASE, ["--set", "run.steps=two"], ["run.steps", "must be an integer"], id="set-wrong-type"
    ),
    pytest.param(
        BASE,
        ["--set", "material.0.density=-1"],
        ["material[0].density", "> 0"],
        id="set-bad-value-in-array",
    ),
    # --- the deck file itself
    pytest.param(
        sub('name = "concrete"', 'name = "concrete"  # at 20 \u00b0C').encode("latin-1"),
        [],
        ["d.toml"],
        id="deck-not-utf8",
    ),
]


@pytest.fixture(autouse=True)
def _keep_excepthook(monkeypatch):
    """``pmpar run`` installs an MPI_Abort excepthook; give pytest its own back afterwards."""
    monkeypatch.setattr(sys, "excepthook", sys.excepthook)


def write_deck(tmp_path: Path, text: str | bytes, name: str = "d.toml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def run_cli(capsys, deck_path, outdir, extra=()) -> tuple[int, str, str]:
    rc = main(["run", str(deck_path), "-o", str(outdir), "--quiet", *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_one_error_line(rc, out, err, needles=()) -> str:
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in out + err, err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    line = lines[0]
    assert line.startswith("pmpar: error: "), line
    for n in needles:
        assert n in line, f"{n!r} not in {line!r}"
    return line


def test_base_deck_is_valid(tmp_path, capsys):
    rc, out, err = run_cli(capsys, write_deck(tmp_path, BASE), tmp_path / "out")
    assert rc == 0, err
    assert err == ""
    assert (tmp_path / "out" / "particles.h5").is_file()


@pytest.mark.parametrize(("text", "extra", "needles"), CASES)
def test_bad_input_is_one_line_with_the_key(tmp_path, capsys, text, extra, needles):
    p = write_deck(tmp_path, text)
    rc, out, err = run_cli(capsys, p, tmp_path / "out", extra)
    assert_one_error_line(rc, out, err, needles)
    assert not (tmp_path / "out" / "particles.h5").exists()


def test_explicit_dt_above_the_limit_runs_with_unsafe_dt(tmp_path, capsys):
    p = write_deck(tmp_path, run_key("dt = 1e-4"))
    rc, out, err = run_cli(capsys, p, tmp_path / "refused")
    assert_one_error_line(rc, out, err, ["run.dt", "stability limit"])
    rc, out, err = run_cli(capsys, p, tmp_path / "out", ["--unsafe-dt"])
    assert rc == 0, err
    assert err == ""
    assert (tmp_path / "out" / "particles.h5").is_file()


def test_deck_file_that_does_not_exist(tmp_path, capsys):
    missing = tmp_path / "no-such-deck.toml"
    rc, out, err = run_cli(capsys, missing, tmp_path / "out")
    assert_one_error_line(rc, out, err, [str(missing), "deck file not found"])


def test_deck_path_that_is_a_directory(tmp_path, capsys):
    rc, out, err = run_cli(capsys, tmp_path, tmp_path / "out")
    assert_one_error_line(rc, out, err, [str(tmp_path), "cannot read deck"])


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    p = write_deck(tmp_path, BASE)
    out_dir = tmp_path / "out"
    h5 = out_dir / "particles.h5"
    rc, out, err = run_cli(capsys, p, out_dir)
    assert rc == 0, err
    before = h5.read_bytes()
    rc, out, err = run_cli(capsys, p, out_dir)
    assert_one_error_line(rc, out, err, ["output:", str(h5), "--overwrite"])
    assert h5.read_bytes() == before
    # and --overwrite replaces it
    rc, out, err = run_cli(capsys, p, out_dir, ["--set", "run.steps=1", "--overwrite"])
    assert rc == 0, err
    with h5py.File(h5, "r") as f:
        assert f["particles/all/position/step"][-1] == 1  # the last frame is step 1


def test_output_path_that_is_a_file(tmp_path, capsys):
    p = write_deck(tmp_path, BASE)
    blocker = tmp_path / "out"
    blocker.write_text("not a directory")
    rc, out, err = run_cli(capsys, p, blocker)
    assert_one_error_line(rc, out, err, ["output:", str(blocker)])
    assert blocker.read_text() == "not a directory"


def test_set_overrides_are_recorded_in_the_results(tmp_path, capsys):
    p = write_deck(tmp_path, BASE)
    rc, out, err = run_cli(capsys, p, tmp_path / "out", ["--set", "run.steps=1"])
    assert rc == 0, err
    with h5py.File(tmp_path / "out" / "particles.h5", "r") as f:
        text = "\n".join(str(v) for v in f["parameters"].attrs.values())
    assert re.search(r"steps\s*=\s*1\b", text), text


# --------------------------------------------------------------------------
# the real command line: python -m pmpar, and mpirun -n 2
# --------------------------------------------------------------------------
def _env(mpi: bool = False) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_"))}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    if mpi:
        env.update(
            OMPI_ALLOW_RUN_AS_ROOT="1",
            OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
            OMPI_MCA_rmaps_base_oversubscribe="1",
        )
    return env


BAD_DECK = sub("spacing =", "spacng =")


def test_python_m_pmpar_bad_deck_exits_2_with_one_line(tmp_path):
    p = write_deck(tmp_path, BAD_DECK)
    cmd = [sys.executable, "-m", "pmpar", "run", str(p), "-o", str(tmp_path / "out"), "--quiet"]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    assert r.stderr.splitlines() == [
        "pmpar: error: lattice.spacng: unknown key (did you mean 'spacing'?)"
    ], r.stderr


def test_material_name_that_is_not_an_hdf5_name(tmp_path):
    # subprocess: the failure leaves an MPI-IO file open, which would take pytest down
    p = write_deck(
        tmp_path,
        sub('name = "concrete"', 'name = "."', BASE).replace(
            'material = "concrete"', 'material = "."'
        ),
    )
    cmd = [sys.executable, "-m", "pmpar", "run", str(p), "-o", str(tmp_path / "out"), "--quiet"]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("pmpar: error: material[0].name"), r.stderr


@pytest.mark.mpi
@pytest.mark.parametrize(
    ("text", "needle"),
    [
        pytest.param(BAD_DECK, "pmpar: error: lattice.spacng: unknown key", id="parse"),
        pytest.param(run_key("dt = 1e-4"), "pmpar: error: run.dt: ", id="stability"),
        pytest.param(
            BASE + '\n[[region]]\nmaterial = "void"\nshape = "all"\n',
            "pmpar: error: region: the body holds no particles",
            id="no-particles",
        ),
    ],
)
def test_mpirun_two_ranks_bad_deck_one_line_exit_2(tmp_path, text, needle):
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        pytest.skip("mpirun not found")
    p = write_deck(tmp_path, text)
    cmd = [
        mpirun,
        "-n",
        "2",
        sys.executable,
        "-m",
        "pmpar",
        "run",
        str(p),
        "-o",
        str(tmp_path / "out"),
        "--quiet",
    ]
    try:
        r = subprocess.run(
            cmd, env=_env(mpi=True), capture_output=True, text=True, timeout=120, cwd=tmp_path
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"mpirun -n 2 hung on a bad deck: {' '.join(cmd)}")
    assert r.returncode == 2, r.stdout + r.stderr
    both = r.stdout + r.stderr
    assert "Traceback" not in both and "MPI_ABORT" not in both, both
    # mpirun adds its own banner about the non-zero exit; pmpar says one line, once
    lines = [ln for ln in both.splitlines() if ln.startswith("pmpar:")]
    assert len(lines) == 1 and lines[0].startswith(needle), both
    assert not (tmp_path / "out" / "particles.h5").exists()
