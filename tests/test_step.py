"""The step loop's own diagnostics."""

from __future__ import annotations

from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.sim import Simulation

FAST = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.1, 0.05]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.05
[initial]
velocity = [{v}, 0.0]
[run]
steps = 40
dt = 2.0e-6
thermo_every = 1000
[decomposition]
skin = 0.1
"""


def _run(v):
    lines = []
    sim = Simulation(deckmod.loads(FAST.format(v=v)), MPI.COMM_SELF, log=lines.append)
    sim.run()
    return sim, lines


def test_warns_when_every_step_rebuilds():
    # 2 us * 400 m/s = 0.8 mm per step > skin/2 = 0.5 mm
    sim, lines = _run(400.0)
    assert sim.n_rebuilds > 35
    warn = [ln for ln in lines if ln.startswith("warning: rebuilds")]
    assert len(warn) == 1 and "decomposition.skin" in warn[0]
    # slow: no warning
    sim, lines = _run(10.0)
    assert sim.n_rebuilds < 5
    assert not [ln for ln in lines if ln.startswith("warning")]
