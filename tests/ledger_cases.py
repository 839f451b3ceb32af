"""The energy-ledger cases: one small body per mechanism (tests/test_ledger.py).

Each case is a deck and, where a deck cannot say it, a set-up of the initial
velocities as a pure function of the reference positions (so the same on any
number of ranks). :func:`run` runs one case on a communicator at a given
``run.dt_safety`` and returns what the tests check: the ledger of every
thermo row, the momentum at the first and last step, and counters that prove
the mechanism really acted (bonds broken, contact energy, work of a load,
migrations, rebalances).

Used in-process (one rank) by tests/test_ledger.py and under ``mpirun`` by
tests/mpi_scripts/ledger.py.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar.sim import Simulation

#: the three time steps, as fractions of the stability limit
SAFETIES = (0.4, 0.2, 0.1)

_HEAD = """
[lattice]
kind = "{kind}"
spacing = 0.01
size = {size}
[run]
t_end = {t_end}
dt_safety = {{safety}}
thermo_every = {{every}}
"""

_LINEAR = """
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 1.0e9
r_t = {r_t}
r_c = {r_c}
"""


#: a period of 12 FCC layers (four ABC stacks) at r0 = 0.01 m [m]
PERIOD_Z = 12 * 0.01 * (2.0 / 3.0) ** 0.5


def _box(lo, hi, **kv) -> str:
    extra = "".join(f"{k} = {v}\n" for k, v in kv.items())
    return f'shape = "box"\nmin = {list(lo)}\nmax = {list(hi)}\n{extra}'


def _stretch(rate: float):
    """Homogeneous stretching along x about the body's centre: v_x += rate (x0 - xc)."""

    def setup(sim, xc):
        st = sim.store
        n = st.n_owned
        st.v[:n, 0] += rate * (st.x0[:n, 0] - xc[0])

    return setup


def _wave(V: float, axis: int, L: float):
    """A sine wave along a periodic axis: v_axis -= V sin(2 pi x0_axis / L)."""

    def setup(sim, xc):
        st = sim.store
        n = st.n_owned
        st.v[:n, axis] -= V * np.sin(2.0 * np.pi * st.x0[:n, axis] / L)

    return setup


CASES: dict[str, dict] = {
    # a bar stretched homogeneously until it fragments; contact on (default)
    "tension": dict(
        deck=_HEAD.format(kind="triangular", size="[0.4, 0.1]", t_end=2e-3)
        + _LINEAR.format(r_t=1.01, r_c=0.99)
        + "[initial]\nrandom_velocity = 1.0\n",
        setup=_stretch(200.0),
        free=True,
        shows=("broken",),
    ),
    # the same bar with the softening law: bonds pass their peak and soften to zero
    # before they break (the energy booked is the area under the curve)
    "softening": dict(
        deck=_HEAD.format(kind="triangular", size="[0.4, 0.1]", t_end=2e-3)
        + _LINEAR.format(r_t=1.02, r_c=0.99).replace('law = "linear"', 'law = "softening"')
        + "r_p = 1.005\n"
        + "[initial]\nrandom_velocity = 1.0\n",
        setup=_stretch(200.0),
        free=True,
        shows=("broken",),
    ),
    "tension_fcc": dict(
        deck=_HEAD.format(kind="fcc", size="[0.2, 0.06, 0.06]", t_end=1e-3)
        + _LINEAR.format(r_t=1.01, r_c=0.99)
        + "[initial]\nrandom_velocity = 1.0\n",
        setup=_stretch(200.0),
        free=True,
        shows=("broken",),
    ),
    # two halves of one bar driven into each other: bonds crush (0.1 %) and
    # contact takes the pairs over in the step they break
    "crush": dict(
        deck=_HEAD.format(kind="triangular", size="[0.4, 0.1]", t_end=8e-4)
        + _LINEAR.format(r_t=1.01, r_c=0.999)
        + "[[initial.region]]\nvelocity = [50.0, 0.0]\n"
        + _box((0.0, 0.0), (0.2, 0.1))
        + "[[initial.region]]\nvelocity = [-50.0, 0.0]\n"
        + _box((0.2001, 0.0), (0.4, 0.1)),
        free=True,
        shows=("broken", "crushed", "contact"),
    ),
    # two blocks that were never bonded hit each other at 100 m/s (3D);
    # bonds break at 0.1 % crush and 0.05 % stretch
    "collision_fcc": dict(
        deck=_HEAD.format(kind="fcc", size="[0.16, 0.05, 0.05]", t_end=6e-4)
        + _LINEAR.format(r_t=1.0005, r_c=0.999)
        + '[[region]]\nmaterial = "m"\n'
        + _box((0.0, 0.0, 0.0), (0.07, 0.05, 0.05))
        + '[[region]]\nmaterial = "m"\n'
        + _box((0.09, 0.0, 0.0), (0.16, 0.05, 0.05))
        + "[[initial.region]]\nvelocity = [50.0, 0.0, 0.0]\n"
        + _box((0.0, 0.0, 0.0), (0.07, 0.05, 0.05))
        + "[[initial.region]]\nvelocity = [-50.0, 0.0, 0.0]\n"
        + _box((0.09, 0.0, 0.0), (0.16, 0.05, 0.05)),
        free=True,
        shows=("broken", "crushed", "contact"),
    ),
    # a beam on rigid supports struck by a rigid indenter, crushed onto the middle one
    "indenter": dict(
        deck=_HEAD.format(kind="triangular", size="[0.3, 0.04]", t_end=1.5e-3)
        + _LINEAR.format(r_t=1.003, r_c=0.99)
        + """
[[load]]
kind = "indenter"
name = "tup"
radius = 0.03
position = [0.15, 0.0649]
velocity = [0.0, -10.0]
mass = 0.5
[[load]]
kind = "support"
name = "left"
radius = 0.01
position = [0.03, -0.01001]
[[load]]
kind = "support"
name = "right"
radius = 0.01
position = [0.27, -0.01001]
[[load]]
kind = "support"
name = "anvil"
radius = 0.02
position = [0.15, -0.02001]
""",
        free=False,
        shows=("broken", "tup_work", "anvil_work"),
    ),
    # Eq. 21 on the left face of a block fixed at its right end; the face cracks
    "blast": dict(
        deck=_HEAD.format(kind="triangular", size="[0.2, 0.1]", t_end=1e-3)
        + _LINEAR.format(r_t=1.002, r_c=0.995)
        + '[[boundary]]\nkind = "fixed"\n'
        + _box((0.195, 0.0), (0.2, 0.1))
        + """
[[load]]
kind = "blast"
name = "blast"
face = "xmin"
P0 = 4.0e6
td = 5.0e-4
""",
        free=False,
        shows=("broken", "blast_work"),
    ),
    # a bar whose ends are pulled apart at a prescribed velocity until it breaks
    "velocity_boundary": dict(
        deck=_HEAD.format(kind="triangular", size="[0.4, 0.06]", t_end=2e-3)
        + _LINEAR.format(r_t=1.004, r_c=0.99)
        + '[[boundary]]\nkind = "velocity"\nvelocity = [-2.0, 0.0]\n'
        + _box((0.0, 0.0), (0.015, 0.06))
        + '[[boundary]]\nkind = "velocity"\nvelocity = [2.0, 0.5]\n'
        + _box((0.385, 0.0), (0.4, 0.06)),
        free=False,
        shows=("broken", "boundary_work"),
    ),
    # the tension case with mass-proportional damping (run.damping): about 3/4 of the
    # energy is damped out while the bar fragments
    "damped_tension": dict(
        deck=_HEAD.format(kind="triangular", size="[0.4, 0.1]", t_end=2e-3)
        + "damping = 1000.0\n"
        + _LINEAR.format(r_t=1.01, r_c=0.99)
        + "[initial]\nrandom_velocity = 1.0\n",
        setup=_stretch(200.0),
        free=False,  # damping takes momentum out
        shows=("broken", "damping_work"),
    ),
    # the velocity-boundary case with damping: the held particles are not damped, the
    # supports' work goes on into the body and damping takes part of it out (3D)
    "damped_boundary_fcc": dict(
        deck=_HEAD.format(kind="fcc", size="[0.2, 0.04, 0.04]", t_end=2e-3)
        + "damping = 2000.0\n"
        + _LINEAR.format(r_t=1.004, r_c=0.99)
        + '[[boundary]]\nkind = "velocity"\nvelocity = [-2.0, 0.0, 0.0]\n'
        + _box((0.0, 0.0, 0.0), (0.015, 0.04, 0.04))
        + '[[boundary]]\nkind = "velocity"\nvelocity = [2.0, 0.5, 0.0]\n'
        + _box((0.185, 0.0, 0.0), (0.2, 0.04, 0.04)),
        free=False,
        shows=("broken", "boundary_work", "damping_work"),
    ),
    # two blocks that were never bonded hit each other obliquely (30 m/s across, 20 m/s
    # closing, each) with Coulomb friction (contact.friction): they crush along the
    # interface and slide on it, and friction takes out about a third of the energy
    "friction_oblique": dict(
        deck=_HEAD.format(kind="triangular", size="[0.2, 0.14]", t_end=1e-3)
        + _LINEAR.format(r_t=1.003, r_c=0.995)
        + '[[region]]\nmaterial = "m"\n'
        + _box((0.0, 0.0), (0.2, 0.06))
        + '[[region]]\nmaterial = "m"\n'
        + _box((0.0, 0.075), (0.2, 0.14))
        + "[[initial.region]]\nvelocity = [30.0, 20.0]\n"
        + _box((0.0, 0.0), (0.2, 0.06))
        + "[[initial.region]]\nvelocity = [-30.0, -20.0]\n"
        + _box((0.0, 0.075), (0.2, 0.14))
        + "[contact]\nfriction = 0.5\n",
        free=True,
        shows=("broken", "crushed", "contact", "friction_work"),
    ),
    # Eq. 1 (p, q) = (6, 12) bodies driven into each other far into the
    # repulsive branch (bonds shorter than 0.95 r0), no breaking in compression
    "lj_compression": dict(
        deck=_HEAD.format(kind="triangular", size="[0.3, 0.1]", t_end=6e-4)
        + """
[[material]]
name = "m"
density = 2000.0
law = "lj"
p = 6
q = 12
E = 1.0e9
"""
        + "[[initial.region]]\nvelocity = [120.0, 0.0]\n"
        + _box((0.0, 0.0), (0.15, 0.1))
        + "[[initial.region]]\nvelocity = [-120.0, 0.0]\n"
        + _box((0.1501, 0.0), (0.3, 0.1)),
        free=True,
        shows=("deep",),
    ),
    # a projectile crossing slab cuts into a target: particles migrate and the
    # cuts are re-placed while bonds break and contact acts
    "migration": dict(
        deck=_HEAD.format(kind="triangular", size="[0.4, 0.1]", t_end=1.2e-3)
        + _LINEAR.format(r_t=1.003, r_c=0.998)
        + '[[region]]\nmaterial = "m"\n'
        + _box((0.0, 0.03), (0.08, 0.07))
        + '[[region]]\nmaterial = "m"\n'
        + _box((0.2, 0.0), (0.4, 0.1))
        + "[[initial.region]]\nvelocity = [150.0, 0.0]\n"
        + _box((0.0, 0.03), (0.08, 0.07))
        + '[decomposition]\naxis = "x"\nrebalance = 1.05\nskin = 0.5\n',
        free=True,
        shows=("broken", "contact"),
    ),
    # periodic strips (2D along x, FCC along z) set moving by a sine wave along
    # the periodic axis, v = -V sin(2 pi x / L): the flow converges across the
    # period, where bonds crush (WRAP bonds among them) and contact takes over,
    # and diverges in the middle, where they break in tension
    "periodic": dict(
        deck=_HEAD.format(kind="triangular", size="[0.2, 0.08]", t_end=8e-4).replace(
            "\n[run]", '\nperiodic = ["x"]\n[run]'
        )
        + _LINEAR.format(r_t=1.005, r_c=0.998)
        + "[initial]\nrandom_velocity = 0.5\n",
        setup=_wave(20.0, 0, 0.2),
        free=True,
        shows=("broken", "crushed", "contact", "across_period"),
    ),
    "periodic_fcc": dict(
        deck=_HEAD.format(kind="fcc", size=f"[0.05, 0.08, {PERIOD_Z!r}]", t_end=6e-4).replace(
            "\n[run]", '\nperiodic = ["z"]\n[run]'
        )
        + _LINEAR.format(r_t=1.01, r_c=0.995)
        + "[initial]\nrandom_velocity = 0.5\n",
        setup=_wave(8.0, 2, PERIOD_Z),
        free=True,
        shows=("broken", "crushed", "contact", "across_period"),
    ),
}


def deck_text(name: str, safety: float) -> str:
    """The deck of case ``name`` at ``run.dt_safety = safety`` (thermo rows at the same times)."""
    every = max(1, round(5 * SAFETIES[0] / safety))
    return CASES[name]["deck"].format(safety=safety, every=every)


def momentum(sim) -> np.ndarray:
    """Total momentum of the body at the current whole step [kg m/s] (collective)."""
    st = sim.store
    n = st.n_owned
    m = sim.mass_of_mat[st.mat[:n]]
    p = (m[:, None] * sim.whole_step_velocity()).sum(axis=0)
    out = np.empty_like(p)
    sim.comm.Allreduce(p, out, op=MPI.SUM)
    return out


def run(name: str, safety: float, comm=None, checkpoint=None, dt_changes=()) -> dict:
    """Run case ``name``; returns its ledger, momenta and mechanism counters (on every rank).

    ``dt_changes``: ``(fraction of t_end, factor)`` pairs: at the first thermo row
    at or after that time the step becomes ``factor`` times the first one
    (:meth:`pmpar.sim.Simulation.set_dt`).
    """
    comm = comm if comm is not None else MPI.COMM_SELF
    case = CASES[name]
    sim = Simulation(deckmod.loads(deck_text(name, safety)), comm, log=None)
    if case.get("setup"):
        lo = np.min(sim.store.x0[: sim.store.n_owned], axis=0, initial=np.inf)
        hi = np.max(sim.store.x0[: sim.store.n_owned], axis=0, initial=-np.inf)
        lo_g, hi_g = np.empty_like(lo), np.empty_like(hi)
        comm.Allreduce(lo, lo_g, op=MPI.MIN)
        comm.Allreduce(hi, hi_g, op=MPI.MAX)
        case["setup"](sim, 0.5 * (lo_g + hi_g))
    crushed = np.zeros(2)  # bonds broken in compression; bonds broken across a period
    shortest = [np.inf]

    def on_break(s, broken):
        rows, slots = broken
        st = s.store
        raw = st.x[rows] - st.x[st.nbr[rows, slots]]
        d = s.lattice.min_image(raw)
        crushed[0] += np.count_nonzero(np.sqrt(np.einsum("ij,ij->i", d, d)) < s.lattice.r0)
        crushed[1] += np.count_nonzero(np.any(raw != d, axis=1))

    pending = sorted(dt_changes)

    def on_thermo(row):
        if pending and row["time"] >= pending[0][0] * s_.deck.run.t_end:
            s_.set_dt(pending.pop(0)[1] * s_.dt0)  # between steps: from the next one on
        st = s_.store
        n = st.n_owned
        ok = (st.state[:n] == 1) | (st.state[:n] == 4)  # INTACT, WRAP
        if ok.any():
            rows, slots = np.nonzero(ok)
            d = s_.lattice.min_image(st.x[rows] - st.x[st.nbr[rows, slots]])
            shortest[0] = min(shortest[0], float(np.sqrt(np.einsum("ij,ij->i", d, d).min())))

    s_ = sim
    sim.on_break = on_break
    sim.on_thermo = on_thermo
    p0 = momentum(sim)
    sim.run(checkpoint_path=checkpoint)
    p1 = momentum(sim)
    rows = sim.thermo_rows
    st = sim.store
    n = st.n_owned
    scale = np.sum(sim.mass_of_mat[st.mat[:n]] * np.abs(sim.whole_step_velocity()).max(axis=1))
    counts = np.array([crushed[0], scale, float(sim.n_migrated), crushed[1]])
    comm.Allreduce(MPI.IN_PLACE, counts, op=MPI.SUM)
    short = comm.allreduce(shortest[0], op=MPI.MIN)
    return {
        "dt": sim.dt,
        "rows": rows,
        # the whole run's ledger over the larger of |E0| and the largest work done in it
        "balance_rel": np.array([r["balance"] for r in rows])
        / max(abs(rows[0]["total"]), max(abs(r["external_work"]) for r in rows)),
        "p0": p0,
        "p1": p1,
        "momentum_scale": counts[1],
        "broken": rows[-1]["broken_bonds"],
        "crushed": int(counts[0]),
        "across_period": int(counts[3]),
        "contact": max(r["contact_energy"] for r in rows),
        "shortest": short / sim.lattice.r0,
        "migrated": int(counts[2]),
        "rebalances": sim.n_rebalances,
        "dt_changes": sim.n_dt_changes,
        "work": {k: max(abs(r[k]) for r in rows) for k in rows[0] if k.endswith("_work")},
    }
