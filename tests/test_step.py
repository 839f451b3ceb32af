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
    assert sim.n_rebuilds + sim.n_refreshes > 35  # (60 rows: most requests refresh them all)
    warn = [ln for ln in lines if ln.startswith("warning: rebuilds")]
    assert len(warn) == 1 and "decomposition.skin" in warn[0]
    # slow: no warning
    sim, lines = _run(10.0)
    assert sim.n_rebuilds + sim.n_refreshes < 5
    assert not [ln for ln in lines if ln.startswith("warning")]


DRIFT = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.3, 0.15]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.02
[initial]
random_velocity = 30.0
seed = 4
[[initial.region]]
shape = "box"
min = [0.0, 0.0]
max = [0.05, 0.15]
velocity = [-60.0, 0.0]
[run]
steps = 300
dt = 2.0e-6
thermo_every = 50
[decomposition]
skin = 0.5
"""


def _drift_run(bound: bool):
    import numpy as np

    sim = Simulation(deckmod.loads(DRIFT), MPI.COMM_SELF, log=None)
    sim.drift_bound = bound
    rebuilt_at = []
    exact_steps = 0
    for _ in range(300):
        n = sim.n_rebuilds + sim.n_refreshes  # list updates
        sim.step(want_energy=sim.step_index % 50 == 0)
        exact_steps += sim._exact
        if sim.n_rebuilds + sim.n_refreshes > n:
            rebuilt_at.append(sim.step_index)
    st = sim.store
    order = np.argsort(st.gid[: st.n_owned])
    return sim, rebuilt_at, exact_steps, st.x[order], st.v[order], st.state[order]


def test_drift_bound_rebuilds_exactly_when_the_displacement_check_does():
    """Bound mode (velocities, no x_ref) gives the same rebuild steps and bitwise the
    same trajectory as checking the displacement every step; it does use the bound."""
    import numpy as np

    exact, bound = _drift_run(False), _drift_run(True)
    assert len(exact[1]) > 5  # rebuilds on the way (a fast end flies off, bonds break)
    assert exact[0].broken_local > 0
    assert bound[1] == exact[1]
    assert bound[2] < 0.9 * exact[2]  # steps in exact mode: fewer with the bound
    for a, b in zip(exact[3:], bound[3:], strict=True):
        assert np.array_equal(a, b)


QUIET = (
    DRIFT.replace("random_velocity = 30.0", "random_velocity = 0.01")
    .replace("velocity = [-60.0, 0.0]", "velocity = [0.0, 0.0]")
    .replace("r_t = 1.02", "r_t = 1.5")
)


def test_drift_bound_quiet_body_never_reads_the_reference():
    """A body at rest but for slow vibration: the bound stays under skin/2 and x_ref
    is never read (a reference made far off would force a rebuild if it were)."""
    runs = []
    for bound in (True, False):
        sim = Simulation(deckmod.loads(QUIET), MPI.COMM_SELF, log=None)
        sim.drift_bound = bound
        sim.step()  # the first build: x_ref is set here, exact mode as chosen
        sim.x_ref[:] = 1.0e3
        for _ in range(200):
            sim.step()
        runs.append(sim)
    quiet, control = runs
    assert quiet.n_rebuilds == 1 and not quiet._exact
    assert 0.0 < quiet._drift < 0.5 * quiet.skin
    assert control.n_rebuilds > 1  # the exact check reads x_ref and rebuilds


def test_drift_bound_diagonal_translation_at_the_limit():
    """A body translating diagonally at a speed that brings the exact check just past
    skin/2 (float32 rounding of x_ref included): the same rebuild steps."""
    deck = DRIFT.replace("random_velocity = 30.0\nseed = 4", "velocity = [0.0503, 0.0503]")
    deck = deck.replace("velocity = [-60.0, 0.0]", "velocity = [0.0503, 0.0503]")
    deck = deck.replace("skin = 0.5", "skin = 0.002")
    at = {}
    for bound in (False, True):
        sim = Simulation(deckmod.loads(deck), MPI.COMM_SELF, log=None)
        sim.drift_bound = bound
        at[bound] = []
        for _ in range(400):
            n = sim.n_rebuilds + sim.n_refreshes  # list updates
            sim.step()
            if sim.n_rebuilds + sim.n_refreshes > n:
                at[bound].append(sim.step_index)
    assert len(at[False]) > 3
    assert at[True] == at[False]


def test_drift_bound_sees_one_fast_particle_inside_a_vectorised_run():
    """A body at rest but for one interior particle (a row of a vectorised run): the
    bound must take its velocity from the vectorised fused update, or the exact
    check's rebuilds would be missed."""
    import numpy as np

    from pmpar import kernels

    deck = QUIET.replace("random_velocity = 0.01", "random_velocity = 0.0")
    region = "min = [0.14, 0.07]\nmax = [0.16, 0.08]"  # a particle or two
    deck = deck.replace("min = [0.0, 0.0]\nmax = [0.05, 0.15]", region)
    deck = deck.replace("velocity = [0.0, 0.0]", "velocity = [3.0, 2.0]")
    deck = deck.replace("skin = 0.5", "skin = 0.002")
    at = {}
    for bound in (False, True):
        sim = Simulation(deckmod.loads(deck), MPI.COMM_SELF, log=None)
        sim.drift_bound = bound
        at[bound] = []
        fast = 0
        for _ in range(300):
            n = sim.n_rebuilds + sim.n_refreshes  # list updates
            kernels._SCRATCH[2][1][:] = np.nan  # written only by the vectorised update
            sim.step()
            fast += np.isfinite(kernels._SCRATCH[2][1]).any()
            if sim.n_rebuilds + sim.n_refreshes > n:
                at[bound].append(sim.step_index)
        moving = np.flatnonzero(np.abs(sim.store.v[: sim.store.n_owned]).max(axis=1) > 0)
        assert fast > 200 and 0 < len(moving)
    assert len(at[False]) > 3
    assert at[True] == at[False]


BLASTED = FAST.replace("r_t = 1.05", "r_t = 1.002").replace("every = 1000", "every = 10")
BLASTED += """
[[load]]
kind = "blast"
name = "blast"
face = "xmin"
P0 = 5.0e7
td = 1.0
"""


def test_timing_table_accounts_for_the_loop():
    # every section of the loop is timed apart, and the table's "other" line is
    # the loop's time outside all of them
    lines = []
    sim = Simulation(deckmod.loads(BLASTED.format(v=0.0)), MPI.COMM_SELF, log=lines.append)
    sim.run()
    assert sim.thermo_rows[-1]["broken_bonds"] > 0  # the blast breaks bonds: contact acts
    tm = sim.timers
    assert all(tm[p] >= 0.0 for p in tm)
    for p in ("force", "contact", "integrate", "loads", "output"):
        assert tm[p] > 0.0, p
    assert sum(tm.values()) <= sim.wall_seconds
    table = "\n".join(lines).split("section")[1].splitlines()
    names = [ln.split()[0] for ln in table[1:]]
    assert names == [*tm, "other"], names
    other = float(table[-1].split()[1])
    assert abs(other - (sim.wall_seconds - sum(tm.values()))) < 2e-3
    assert "outside force, contact, integrate" in table[-1]


def test_friction_halo_wait_is_halo_not_force():
    # friction's exchange of predicted velocities is timed as "halo" only
    import time as _time

    text = BLASTED.format(v=0.0) + "[contact]\nfriction = 0.5\n"
    # a first run compiles the kernels (a cold numba cache would time compiling as contact)
    Simulation(deckmod.loads(text), MPI.COMM_SELF, log=None).run()
    sim = Simulation(deckmod.loads(text), MPI.COMM_SELF, log=None)
    assert sim.friction
    update = sim.halo.update

    def slow(a):
        _time.sleep(0.002)
        update(a)

    sim.halo.update = slow
    sim.run()
    slept = 0.002 * sim.n_steps
    assert sim.timers["halo"] >= slept
    assert sim.timers["force"] < 0.5 * slept and sim.timers["contact"] < 0.5 * slept
    assert sum(sim.timers.values()) <= sim.wall_seconds


THREE_LAWS = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.12, 0.05]
[[material]]
name = "lin"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.05
[[material]]
name = "ljm"
density = 1000.0
law = "lj"
p = 3
q = 5
E = 1.0e9
[[material]]
name = "soft"
density = 1000.0
law = "softening"
E = 1.0e9
r_p = 1.001
r_t = 1.01
[[region]]
material = "ljm"
shape = "box"
min = [0.04, -1.0]
max = [0.08, 1.0]
[[region]]
material = "soft"
shape = "box"
min = [0.08, -1.0]
max = [1.0, 1.0]
[run]
steps = 1
"""


def test_the_run_header_names_each_material_s_law():
    # (it called the softening law "lj")
    lines = []
    sim = Simulation(deckmod.loads(THREE_LAWS), MPI.COMM_SELF, log=lines.append)
    sim.header()
    text = "\n".join(lines)
    assert "material 'lin': linear," in text
    assert "material 'ljm': lj," in text
    assert "material 'soft': softening," in text and "r_p = 1.001 r0" in text
