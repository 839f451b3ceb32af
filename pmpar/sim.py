"""The step loop that wires deck, materials, lattice, decomposition and kernels.

One step ``k`` (time ``t_k``; ``t_k = k dt`` while the step does not change):

1. rebuild if any particle moved more than ``skin/2`` since the last build:
   migration to the owning slab, new ghost lists, partner rows (or, when only
   a few rows far from the slab faces moved far, refresh those rows' contact
   pairs instead: :meth:`Simulation._refresh`); otherwise the halo exchange of
   ghost positions;
2. bond forces at ``x_k`` with breaking, and the contact of the pairs whose
   bond broke: the rows that need no ghost while the ghost positions travel
   (``pmpar.kernels.bond_forces_push``), then the rows next to the slab faces
   (``bond_forces_pull``);
3. contact between the other unbonded particles (the lists:
   :func:`pmpar.kernels.contact_forces`)
   and, with ``contact.friction``, its Coulomb friction (:mod:`pmpar.friction`:
   the predictors ``v*_k`` of the contact rows travel to the ghosts first);
4. with ``run.damping``, the centred damping force ``-m alpha v_k``
   (:mod:`pmpar.damping`); leapfrog (Eqs. 16-18) to ``v_{k+1/2}``,
   ``x_{k+1}``; boundary velocities held;
5. thermo (``Allreduce`` of energies and broken bonds) every ``thermo_every``.

A run on one rank is the one-slab case of the same code.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from mpi4py import MPI

from . import body, friction, kernels, materials
from .comm.halo import Halo, map_partners
from .comm.migrate import migrate
from .damping import add_damping
from .errors import DeckError, RunError, StabilityError
from .io.series import OBSERVABLES

#: sections of the step loop's time (Simulation.timers, the run's timing table):
#: "force" the bond kernels (with the broken bonds' bookkeeping), "contact"
#: contact, friction and damping, "integrate" leapfrog, "loads" loads, probes and
#: monitors (apply, measure, after_integrate), "halo" the ghost exchange's waits,
#: "rebuild" the neighbour/ghost rebuilds at a step's start, "dt" the body's
#: stability checks (with a rebuild one of them needs), "output" frames, thermo
#: sums and checkpoints; "other" (the table's last line) is the loop's time
#: outside all of them, the rebuild check's all-reduce among it
PHASES = ("force", "contact", "integrate", "loads", "halo", "rebuild", "dt", "output")


def stability(lat, laws, mass_of_mat) -> tuple[float, float, float]:
    """Stability limit of leapfrog on this lattice.

    Leapfrog is stable while ``omega_max dt < 2`` (Hockney & Eastwood; Eq. 19).
    The highest vibration mode of the lattice is faster than the one-spring
    ``Omega = sqrt(k/m)`` of Eq. 19: ``omega_max^2 = c k/m`` with ``c`` the
    largest eigenvalue of the bulk dynamical matrix for k = m = 1 (6 for the
    triangular lattice, 8 for FCC). Finite bodies, voids and broken bonds
    only remove springs, so they cannot exceed it. With several materials the
    stiffest law and the lightest particle are combined (an upper bound).

    Returns
    -------
    dt_limit : float
        ``2 / omega_max`` [s].
    omega_eq19 : float
        ``sqrt(|dF/dr|_max / m)`` of Eq. 19 [rad/s].
    factor : float
        ``c`` above.
    """
    k_max = max(law.max_stiffness() for law in laws)
    m_min = float(np.min(mass_of_mat))
    c = lat.max_omega2_factor()
    omega_max = math.sqrt(c * k_max / m_min)
    return 2.0 / omega_max, math.sqrt(k_max / m_min), c


class Ledger:
    """The energy ledger of a run.

    Every mechanism either keeps its energy in the system (kinetic, bond and
    contact potential), takes it out (``broken_energy``: the jump of the pair
    potential when a bond breaks, see :meth:`pmpar.materials.BondLaw.break_energy`)
    or brings it in (``external_work``: supports, blast, rigid bodies), or
    dissipates it (``damping_work``: what ``run.damping`` took out;
    ``friction_work``: what ``contact.friction`` took out). So

        balance = total + broken_energy + damping_work + friction_work - external_work - E0

    stays zero up to the leapfrog error, on any number of ranks (tested for
    every mechanism in tests/test_ledger.py). It is reported relative to the
    larger of ``|E0|`` and the largest ``|external_work|`` reached so far (and
    at least a millionth of the energy it takes to break every bond in
    tension, so that the round-off of a body at rest is not a percentage). When
    that stays beyond :attr:`WARN` for two thermo rows, rank 0 prints one
    warning naming the step and the term that changed most (besides the
    kinetic energy) since the previous thermo row: a hint at the mechanism,
    not a verdict.
    """

    WARN = 0.05
    #: share of ``Simulation.e_bonds`` below which the scale never falls: a body
    #: at rest holds round-off energies, which are no percentage of anything
    FLOOR = 1e-6

    def __init__(self, sim):
        self.sim = sim
        self.peak_work = 0.0  # largest |external_work| so far (kept by checkpoints)
        self.warned = False
        self._last = None

    def close(self, row: dict) -> None:
        """Add ``balance`` [J] and ``balance_rel`` to a thermo row."""
        e0 = self.sim.e0
        w = row["external_work"]
        self.peak_work = max(self.peak_work, abs(w))
        bal = (
            row["total"] + row["broken_energy"] + row["damping_work"] + row["friction_work"]
            - w - e0
        )  # fmt: skip
        scale = max(abs(e0), self.peak_work, self.FLOOR * self.sim.e_bonds)
        row["balance"] = bal
        row["balance_rel"] = bal / scale if scale > 0 else 0.0

    def check(self, row: dict) -> str | None:
        """The warning line when the balance first stays beyond :attr:`WARN`, else None.

        Two thermo rows in a row must be beyond it: when contact or loading
        just begins, the work done so far is tiny and the leapfrog error of
        its first step alone can be a large share of it for one row.
        """
        last, self._last = self._last, row
        if self.warned or last is None:
            return None
        if abs(row["balance_rel"]) <= self.WARN or abs(last["balance_rel"]) <= self.WARN:
            return None  # (NaN, from a run that blew up, is beyond it)
        self.warned = True
        works = ["boundary_work"] + [f"{ld.name}_work" for ld in self.sim.forcing]
        before = _ledger_terms(last, works)
        change = {k: v - before[k] for k, v in _ledger_terms(row, works).items()}
        name = max(change, key=lambda k: abs(change[k]))
        return (
            f"warning: energy balance {100 * row['balance_rel']:+.1f} % of the work done at "
            f"step {row['step']} (t = {row['time']:.4g} s): {row['balance']:+.4g} J, "
            f"{row['balance'] - last['balance']:+.3g} J since step {last['step']}; the largest "
            f"change there besides the kinetic energy: {name} {change[name]:+.3g} J "
            "(see docs/output.md, 'The energy ledger')"
        )


def _ledger_terms(row: dict, works) -> dict:
    """The ledger's terms besides the kinetic energy, by mechanism [J]."""
    terms = {
        "bond potential": row["potential"] - row["contact_energy"],
        "contact energy": row["contact_energy"],
        "broken_energy": row["broken_energy"],
        "damping_work": row["damping_work"],
        "friction_work": row["friction_work"],
    }
    for k in works:
        terms[k.replace("_", " ")] = row[k]
    return terms


class Simulation:
    """A PM run on the ranks of ``comm``.

    Parameters
    ----------
    deck : pmpar.deck.Deck
        Validated input deck.
    comm : mpi4py.MPI.Comm
        Communicator (all its ranks take part).
    unsafe_dt : bool
        Accept an explicit ``run.dt`` above the stability limit.
    log : callable or None
        Where rank 0 writes progress lines (``None``: silent).
    """

    def __init__(self, deck, comm=None, unsafe_dt: bool = False, log=print):
        self.deck = deck
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank, self.size = self.comm.Get_rank(), self.comm.Get_size()
        self.log = log if self.rank == 0 else None
        #: where rank 0 writes warnings: the log, or stderr under --quiet
        self.warn = (log or _stderr) if self.rank == 0 else (lambda text: None)
        self.timers = dict.fromkeys(PHASES, 0.0)
        t0 = time.perf_counter()

        self.lattice = lat = body.make_lattice(deck)
        r0 = lat.r0
        self.laws, self.law_table, self.pair_law = materials.build(deck.materials, r0, deck.contact)
        self.mass_of_mat = np.array([m.density * lat.site_volume for m in deck.materials])
        self.skin = deck.decomposition.skin * r0
        self.contact = deck.contact
        self.contact_distance = deck.contact.distance * r0
        #: (d_c, factor) of the contact the bond kernels sum over broken bonds (None: off)
        self._slot_contact = (
            (self.contact_distance, float(deck.contact.stiffness)) if deck.contact.enabled else None
        )
        reach = max(max(law.r_t for law in self.laws), self.contact_distance)
        self.halo_width = reach + self.skin
        #: the period along each axis [m] (0.0: not periodic), for nearest images
        self.period = np.ascontiguousarray(lat.period_length, dtype=np.float64)
        for a in lat.periodic:
            if self.period[a] < 2.0 * self.halo_width:
                raise DeckError(
                    f"lattice.size[{a}]",
                    f"the period along {'xyz'[a]} ({self.period[a]:.4g} m) is shorter than "
                    f"twice the halo width ({2 * self.halo_width:.4g} m: bond or contact reach "
                    "plus decomposition.skin), so a particle could meet two images of another; "
                    "make the periodic size larger",
                )
        self.axis = body.choose_axis(deck)
        # ids are built along self.axis: which slots point to a larger id, and
        # the order in which bond forces are summed (pmpar.kernels.bonds)
        self.backward, self.forward_slots, self.sum_order = lat.slot_order(self.axis)
        self.forward = np.zeros(lat.z, dtype=np.bool_)
        self.forward[self.forward_slots] = True
        self.opposite = np.asarray(lat.opposite, dtype=np.int64)

        self.decomp, self.store, self.n_total = body.build(
            deck, lat, self.comm, self.axis, self.halo_width
        )
        # only materials that are really in the body constrain the time step
        nl = len(self.laws)
        local = np.zeros(2 * nl)  # particles and bond ends per material
        for a in range(0, len(self.store.mat), 1 << 20):  # chunks: no 8 B/particle copy
            mats = self.store.mat[a : a + (1 << 20)]
            local[:nl] += np.bincount(mats, minlength=nl)
            local[nl:] += np.bincount(mats, self.store.n_bonds0[a : a + (1 << 20)], minlength=nl)
        census = np.empty_like(local)
        self.comm.Allreduce(local, census, op=MPI.SUM)
        present = census[:nl]
        used = [i for i in range(nl) if present[i] > 0]
        #: energy it takes to break every bond of the body in tension [J] (about:
        #: each end with its own material's law): the ledger's scale of last resort
        self.e_bonds = 0.5 * sum(
            census[nl + i] * float(self.laws[i].phi(self.laws[i].r_t)) for i in range(nl)
        )
        self.dt_limit, self.omega_eq19, self.omega_factor = stability(
            lat, [self.laws[i] for i in used], self.mass_of_mat[used]
        )
        #: the step the friction's viscous branch allows [s] (inf: no friction;
        #: pmpar.friction.dt_limit); the stability limit is the smaller of the two
        self.dt_limit_friction = friction.dt_limit(
            lat, self.laws, self.pair_law, self.mass_of_mat, used, deck.contact
        )
        self.dt_limit_lattice = self.dt_limit
        self.dt_limit = min(self.dt_limit, self.dt_limit_friction)
        run = deck.run
        if run.dt == "auto":
            self.dt = run.dt_safety * self.dt_limit
        else:
            self.dt = float(run.dt)
            if run.dt_from == "lattice" and self.dt > self.dt_limit and not unsafe_dt:
                what = (
                    "of this lattice (2/omega_max)"
                    if self.dt_limit == self.dt_limit_lattice
                    else "of the friction's viscous branch (contact.friction_rate)"
                )
                raise StabilityError(
                    f"run.dt: {self.dt:.4g} s is above the stability limit "
                    f"{self.dt_limit:.4g} s {what}; "
                    f'use dt = "auto" or pass --unsafe-dt'
                )
        if run.steps is not None:
            self.n_steps = int(run.steps)
        else:
            n = run.t_end / self.dt
            if n > 1e12:
                raise StabilityError(
                    f"run.t_end: {run.t_end:g} s at dt = {self.dt:.3g} s is {n:.3g} steps"
                )
        #: the run's first time step [s] (a restart must start from the same)
        self.dt0 = self.dt
        #: the step before t_k [s] (``dt`` is the step after it; they differ only in the
        #: step at which :meth:`set_dt` changed it)
        self.dt_prev = self.dt
        # t_k = t_base + (k - k_base) dt: exactly k dt while dt has never changed
        self._t_base, self._k_base = 0.0, 0
        if run.steps is None:
            self.n_steps = self.steps_to_end()

        _, self.bc_vel = body.boundary_index(deck, np.zeros((0, lat.dim)))
        from . import loads

        self.loads = loads.build(self)
        #: (name, shape, unit) of the time series loads, probes and monitors add
        self.extra_observables = [o for ld in self.loads for o in ld.observables()]
        taken = set(OBSERVABLES)
        keys = [f"load[{i}].name" for i in range(len(deck.loads))]
        keys += [f"probe[{i}].name" for i in range(len(deck.probes))]
        keys += [f"monitor[{i}].name" for i in range(len(deck.monitors))]
        for key, ld in zip(keys, self.loads, strict=True):
            for name, _, _ in ld.observables():
                if name in taken:
                    raise DeckError(key, f"its series {name!r} has the name of another series")
                taken.add(name)
        self.halo = Halo(self.comm, self.decomp, self.halo_width)
        self.step_index = 0
        self.time = 0.0
        self.broken_local = 0  # bonds broken, counted at their smaller-id endpoint
        self.e_broken_local = 0.0
        self.w_bc_local = 0.0  # work done by supports (held boundary particles)
        #: mass-proportional damping rate alpha [1/s] (pmpar.damping; 0: none)
        self.damping = float(deck.run.damping)
        self.w_damp_local = 0.0  # energy damping took out over the steps done [J]
        self._d_power = 0.0  # damping power at the current whole step [W]
        self._d_before = 0.0  # energy damping took out up to the whole step k [J]
        #: Coulomb friction coefficient between unbonded particles (pmpar.friction; 0: none)
        self.friction = float(deck.contact.friction) if deck.contact.enabled else 0.0
        self.w_fric_local = 0.0  # energy friction took out over the steps done [J]
        self._fr_power = 0.0  # friction power at the current whole step [W]
        self._fr_before = 0.0  # energy friction took out up to the whole step k [J]
        self._fr = None  # (rows, forces) of this step's friction (friction_forces)
        #: predictors v*_k of the contact rows, ghosts included (pmpar.friction.predict)
        self._vs = np.zeros((0, lat.dim))
        self._w = np.zeros(0)  # 1/m per row, 0 where held, ghosts included (rebuild)
        #: the loads that do work on the body (blast, rigid bodies; not probes)
        self.forcing = [ld for ld in self.loads if hasattr(ld, "work_local")]
        #: work done on the body up to the whole step k, per mechanism: supports,
        #: then each of self.forcing (taken when the loads have acted at x_k)
        self._w_before = np.zeros(1 + len(self.forcing))
        self.pe_contact_local = 0.0  # contact energy at the last force call with energies
        #: total energy at step 0 (set by the first thermo row, or by a checkpoint)
        self.e0: float | None = None
        self._ledger = Ledger(self)
        self.n_rebuilds = 0
        #: list updates that refreshed the few fast rows only (Simulation._refresh)
        self.n_refreshes = 0
        self.n_refreshed_rows = 0
        self.n_refreshed_ghosts = 0  # neighbours' refreshed rows this rank searched as ghosts
        #: False: every rebuild request rebuilds all lists (the same results, slower)
        self.refresh_lists = True
        #: the contact lists' pairs the contact kernel computes (kernels.force_lists: the
        #: others are broken bonds, whose contact the bond kernels sum in their slots),
        #: and of the pairs added since the build (c_ex_row, c_ex_j) those. Without
        #: friction, the same arrays as c_rows, c_start, c_cand, c_ex_row, c_ex_j (which
        #: then hold no broken bond's pair either; c_ex_row and c_ex_j are properties);
        #: with it, the c_ lists hold every pair (friction walks them all)
        self.cf_rows = self.cf_start = self.cf_cand = None
        self.cf_ex_row = self.cf_ex_j = None
        self._want_ke = True  # does the next integrate() sum the kinetic energy?
        self.n_dt_changes = 0
        #: body-dt checks (one local bound each) and full estimates (Lanczos) after t = 0
        self.n_dt_checks = 0
        self.n_dt_estimates = 0
        self.dt_estimate_seconds = 0.0  # of the timers' "dt", the estimates'
        self.n_dt_products = 0  # products K u of those estimates
        self.n_rebalances = 0
        self.n_migrated = 0
        #: rebuilds that kept the bond plan and runs (no particle migrated, the same slot
        #: classes: Simulation.rebuild), and the slot classes of the last plan
        self.n_plans_kept = 0
        self._slot_cls = None
        #: False: every rebuild makes a new bond plan and new runs (the same results)
        self.keep_plans = True
        self._need_rebuild = True
        #: the pending rebuild was asked for by the rebuild check (a refresh may meet it)
        self._refresh_ok = False
        self._f_buf = np.zeros((0, lat.dim))
        self.f = self._f_buf
        self._f_zero = True  # every row of f is zero (the leapfrog zeroes what it uses)
        # rebuild check: until the bound on the drift since the build reaches
        # skin/2, the leapfrog reports velocities instead of reading x_ref
        self._drift = 0.0
        self._exact = False
        self._ref_err = 0.0
        self._max_buf = np.zeros(1)  # the check's all-reduce
        # False: the exact displacement every step (the same on every rank;
        # takes effect at the next rebuild)
        self.drift_bound = True
        self.x_ref = np.zeros((0, lat.dim), dtype=np.float32)
        self.x_org = np.asarray(lat.origin, dtype=np.float64)
        self.hold = np.zeros(0, dtype=np.uint8)
        self.wrap_rows = None  # rows with a WRAP bond (set by rebuild; None: not periodic)
        self._fused = None
        self._broke_now = False
        self._rebuild_run = 0  # consecutive steps that ended with a rebuild request
        self.thermo_rows: list[dict] = []
        self.on_break = None  # optional callback(sim, (rows, slots)) for event logs
        self.on_thermo = None  # optional callback(row) for time series
        #: dt = "auto" with dt_from = "body": the step follows the body's own limit
        self.adaptive_dt = run.dt == "auto" and run.dt_from == "body"
        #: the body's stability limit at its last estimate [s] (None: not estimated)
        self.dt_limit_body = None
        self._lam_ref = None  # the cheap bound at the last estimate (see _adapt_dt)
        if run.dt_from == "body":
            self._body_dt_at_start(unsafe_dt)
        self.startup_seconds = time.perf_counter() - t0

    # ------------------------------------------------------------------
    def rebuild(self) -> None:
        """Migrate, rebuild ghosts and partner rows (collective).

        The bond plan and the runs are made anew, or kept (their spans found
        again from the states) where no particle migrated and no slot changed
        class (``keep_plans``, :func:`pmpar.kernels.slot_classes`).
        """
        st = self.store
        self._maybe_rebalance()
        sent, moved = migrate(self.comm, self.decomp, st)
        self.n_migrated += sent
        self.halo.build(st)
        missing = map_partners(st)
        _release_freed_memory(st.x.shape[0])  # its sort temporaries, before the contact search
        n = st.n_owned
        on = self.contact.enabled  # (without contact a broken bond needs nothing)
        # The bond plan, the runs' cuts and the order checks read of the slots only the
        # partners' owned rows and ids and the classes (kernels.slot_classes): with no
        # particle migrated (the same owned rows: only migrate and a checkpoint read,
        # which forgets the classes, change them) and the same classes, the last
        # build's plan and checks still hold, and its runs need only their spans found
        # again from the states
        # (the classes are set with the plan: none before the first, or after a read)
        cls = kernels.slot_classes(st.nbr, st.state, n, on) if self.keep_plans else None
        keep = (
            cls is not None
            and moved == 0
            and self._slot_cls is not None
            and all(np.array_equal(a, b) for a, b in zip(cls, self._slot_cls, strict=True))
        )
        bad = unsorted = 0
        if not keep:
            bad = kernels.check_slot_order(st.gid, st.nbr, self.forward, st.state)
            # the push kernel and the fused step need the owned rows in increasing id
            unsorted = kernels.unsorted_rows(st.gid, n)
        counts = np.array([missing, bad, unsorted], dtype=np.int64)
        self.comm.Allreduce(MPI.IN_PLACE, counts, op=MPI.SUM)
        missing, bad, unsorted = (int(c) for c in counts)
        if unsorted:
            raise RunError(f"internal: {unsorted} owned rows out of id order after a rebuild")
        if bad:
            raise RunError(
                f"decomposition.axis: {bad} bonds do not follow the id order of axis "
                f"{'xyz'[self.axis]}; the particle ids were built along another axis "
                "(restart with the decomposition.axis of the original run)"
            )
        if missing:
            raise RunError(
                f"halo: {missing} intact bonds lost their partner; a bond stretched past "
                f"the halo width {self.halo_width:.3g} m (increase decomposition.skin)"
            )
        # f is a view of the first n rows of a buffer with room for the ghost rows
        # too. From the end of integrate() until the next force call zeroes it, f
        # holds nothing; rebuild() runs in that window (only compute_forces calls
        # it), so the contact search uses the buffer for its copy of positions
        rows = st.x.shape[0]
        if self._f_buf.shape[0] < rows:
            self.f = self._f_buf = None  # free the old one first (peak memory)
            self._f_buf = np.zeros((rows + rows // 128 + 16, self.lattice.dim))
        self.f = self._f_buf[:n]
        self._f_zero = False  # rows moved or the search below used them
        if self.contact.enabled:
            self.c_rows = self.c_start = self.c_cand = None  # free the old lists first
            self.cf_rows = self.cf_start = self.cf_cand = None
            # without friction the lists hold only the pairs the contact kernel computes
            # (a broken bond's contact is the bond kernels', in its slot); friction walks
            # every pair, and the contact kernel then takes its share (force_lists)
            self.c_rows, self.c_start, self.c_cand = kernels.contact_candidates(
                st.x, st.gid, n, self.contact_distance + self.skin, st.nbr, st.state,
                self._f_buf, self.period, not self.friction,
            )  # fmt: skip
            # each pair of two rows without a ghost partner computed once (pushed): the
            # lists are symmetric (both ends of a bond agree on its state) and so must
            # be the pairs' laws
            if not np.array_equal(self.pair_law, self.pair_law.T):
                raise RunError("internal: the pair-law table is not symmetric")
            if self.friction:
                self.cf_rows, self.cf_start, self.cf_cand = kernels.force_lists(
                    st.x, st.nbr, st.state, self.period, self.c_rows, self.c_start, self.c_cand
                )
            else:
                self.cf_rows, self.cf_start, self.cf_cand = self.c_rows, self.c_start, self.c_cand
            self.c_fwd, self.c_pull = kernels.contact_push_plan(
                st.gid, n, self.cf_rows, self.cf_start, self.cf_cand
            )
            # pairs whose bond breaks before the next build join the contact lists
            self.c_ex_row = np.zeros(0, dtype=np.int64)
            self.c_ex_j = np.zeros(0, dtype=np.int64)
            self.cf_ex_row = np.zeros(0, dtype=np.int64)
            self.cf_ex_j = np.zeros(0, dtype=np.int64)
            if self.friction:
                if self._vs.shape[0] != rows:
                    self._vs = self._w = None  # free the old ones first
                    self._vs = np.zeros((rows, self.lattice.dim))
                    self._w = np.zeros(rows)
                # who is held, for the implicit pair term (ghosts: from their owners)
                friction.mobility(st.mat, self.mass_of_mat, st.bc, n, self._w)
                self.halo.exchange(self._w)
        self._set_reference(st.x[:n])
        if keep:
            starts, _, _, vec, span, _ = self.runs
            kernels.refresh_spans(st.state, self.forward_slots, starts, vec, span, on)
            self.n_plans_kept += 1
        else:
            self.plan = kernels.bond_plan(st.nbr, st.state, n, self.backward, on)
            self.runs = None  # free the old runs first
            self.runs = kernels.bond_runs(
                st.nbr, st.state, self.forward_slots, self.plan[0], self.plan[1], st.mat,
                self.pair_law, self.law_table, n_own=n, contact=on,
            )  # fmt: skip
        self._slot_cls = cls
        if self.hold.shape[0] != n:
            self.hold = np.zeros(n, dtype=np.uint8)
        # rows whose contact is added after the push (friction reads every pair's x_k)
        c_rows = np.zeros(0, dtype=np.int32)
        if self.contact.enabled:
            c_rows = self.c_rows if self.friction else self.cf_rows
        kernels.hold_rows(st.nbr, st.state, self.plan[0], self.plan[1], c_rows, self.hold, on)
        #: rows with a bond across a periodic boundary (their force: wrap_bond_forces)
        self.wrap_rows = kernels.wrap_rows(st.state, n) if self.lattice.periodic else None
        self.n_rebuilds += 1
        self._need_rebuild = self._refresh_ok = False
        self._drift = 0.0
        self._exact = not self.drift_bound
        _release_freed_memory(st.x.shape[0])

    #: a refresh takes the rows displaced more than this many skins since their reference
    REFRESH_SKINS = 0.25
    #: at most this many rows per rank (each is measured against every row: about 60 us
    #: per query row at 45 000 rows, against 45 ms for a rebuild of the dart plate's lists)
    REFRESH_MAX_ROWS = 64

    def _refresh(self) -> bool:
        """Refresh the few rows that moved far instead of rebuilding every list (collective).

        A rebuild request means some particle has moved ``skin/2`` since its
        reference. When only a few rows have moved more than ``s = skin/4``
        (fast debris), those rows alone get new contact pairs (every unbonded
        row within the lists' reach at the current positions, ghosts
        included: :func:`pmpar.kernels.refresh_pairs`, added to the pairs
        broken since the build) and a new reference position; the other rows
        keep theirs and have moved at most ``s``. A refreshed row that a
        neighbouring slab holds as a ghost is named to it
        (:meth:`pmpar.comm.halo.Halo.ghosts_named`), which adds the pairs of
        its own rows with that ghost.

        Why no contact is missed (``s`` is ``REFRESH_SKINS`` skins): a pair
        that no list holds was farther than ``distance + skin`` when the
        later of its two ends was last searched
        (the build, or that end's refresh), when the other end was at most
        ``s`` from its own reference. With every row within ``D`` of its
        reference, the pair has since closed by at most ``2 D + s``; so the
        limit of the rebuild check becomes ``D = (skin - s)/2`` after a
        refresh (``skin/2`` before any: ``s = 0``), less the float32 rounding
        of the references as at a build.

        Why the ghosts stay right: after a refresh no row is more than ``3
        skin/8`` across a face of its slab (a row that is not refreshed has
        moved at most that since the build; a refreshed one was inside its
        slab, or far from the face, and has moved at most that since). For
        each face to a neighbouring slab, a refreshed row must lie at least
        the halo width ``W = reach + skin`` from it, or be in the send list
        of that face and inside this slab. Far from the face, it stays more
        than ``reach + skin/4`` from every row of the neighbour: no neighbour
        needs it, and it needs none of theirs (a pair with a ghost that its
        search lists is never closer than that). In the send list, the
        neighbour holds it already, and no rank beyond the neighbour (a slab
        is at least ``W`` thick) can come within reach. A neighbour's row
        that is not a ghost here was farther than ``W`` from the face at the
        build and has moved at most ``3 skin/8``, so it is out of reach of
        any refreshed row too. Migration waits for the
        next rebuild (a row owned across the face is in the send list, as
        between any two rebuilds). A row moves at most ``(skin + s)/2`` from
        where it was at an update of the lists (the rigid bodies' candidate
        lists, :mod:`pmpar.loads.rigid`, allow a skin).

        At most ``REFRESH_MAX_ROWS`` rows per rank, else a rebuild. The
        contact forces do not depend on when the lists were made (each row's
        pairs are summed in global-id order and pairs out of reach add
        nothing), so a run gives bitwise the same results with and without
        refreshes (``refresh_lists``; tests/test_refresh.py). On return the
        ghosts hold the current positions. Returns False (on every rank
        alike) when a rebuild is needed.
        """
        if not (self.refresh_lists and self._refresh_ok and self._exact and self.n_rebuilds):
            return False  # (a rebuild asked for by anything but the check: rows may have moved)
        st = self.store
        n = st.n_owned
        d = self.lattice.dim
        s_sel = self.REFRESH_SKINS * self.skin
        fast = kernels.displaced_rows(
            st.x, self.x_org, self.x_ref, st.state, self.contact.enabled, n, s_sel * s_sel
        )
        ok = len(fast) <= self.REFRESH_MAX_ROWS
        h = self.halo
        if ok and len(fast):  # far from each face to a neighbour, or its ghost there
            u = st.x[fast, self.axis]
            far = self.halo_width
            inside = (u >= h.lo) & (u < h.hi)
            in_l, in_r = h.sent(fast)
            if h.left >= 0:
                ok = bool(np.all((u >= h.lo + far) | (in_l & inside)))
            if ok and h.right >= 0:
                ok = bool(np.all((u < h.hi - far) | (in_r & inside)))
        err = kernels.reset_reference(st.x, self.x_org, self.x_ref, fast) if ok else 0.0
        # (a rebuild below sets every reference again)
        flags = np.array([0.0 if ok else 1.0, max(err, self._ref_err)])
        self.comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
        if flags[0] > 0.0:
            return False
        m = math.sqrt(d) * 2.0 * flags[1]  # the references' rounding, as at a build
        slack = 0.5 * (self.skin - s_sel - m) - m
        if not slack > s_sel:  # (else a row between the two would ask every step, in vain)
            return False
        h.update(st.x)  # the ghosts at x_k: the search below reads them
        if self.contact.enabled:
            g_fast = h.ghosts_named(fast)
            self.n_refreshed_ghosts += len(g_fast)
            if len(fast) or len(g_fast):
                rows, js = kernels.refresh_pairs(
                    st.x, st.gid, n, self.contact_distance + self.skin, st.nbr, st.state,
                    self.period, fast, g_fast, self.c_rows, self.c_start, self.c_cand,
                    self.c_ex_row, self.c_ex_j,
                )  # fmt: skip
                if len(rows):
                    self._add_contact_pairs(rows, js)
        self._ref_err = float(flags[1])
        self._limit2 = slack * slack
        self.n_refreshes += 1
        self.n_refreshed_rows += len(fast)
        self._need_rebuild = self._refresh_ok = False
        return True

    def update_lists(self) -> None:
        """Meet a pending rebuild: refresh the fast rows if that suffices, else rebuild.

        Either way the ghosts hold the current positions on return (collective).
        """
        if not self._refresh():
            self.rebuild()

    def _set_reference(self, x: np.ndarray) -> None:
        """Remember the positions of this build for the rebuild check (float32, 12 B/particle).

        ``x_ref = float32(x - x_org)``. Its rounding (at most ``ref_err`` per
        component, the largest over all ranks) is taken off the ``skin/2``
        limit, so the check never misses a displacement.
        """
        if self.x_ref.shape != x.shape:
            self.x_ref = None  # free the old one first (peak memory)
            self.x_ref = np.empty(x.shape, dtype=np.float32)
        st = self.store
        err = kernels.set_reference(x, self.x_org, self.x_ref, st.state, self.contact.enabled)
        err = self.comm.allreduce(err, op=MPI.MAX)
        self._ref_err = err
        slack = 0.5 * self.skin - math.sqrt(x.shape[1]) * 2.0 * err
        if not slack > 0.0:
            raise RunError(
                f"decomposition.skin: the rebuild check cannot resolve {0.5 * self.skin:.3g} m "
                f"for particles this far from the lattice origin (float32 rounding "
                f"{err:.3g} m); increase the skin"
            )
        self._limit2 = slack * slack

    def _maybe_rebalance(self) -> None:
        """Re-place the slab cuts when max/mean owned particles exceeds the threshold."""
        limit = self.deck.decomposition.rebalance
        if not limit or self.size == 1:
            return
        st = self.store
        counts = np.array(self.comm.allgather(st.n_owned))
        if counts.max() <= limit * counts.mean():
            return
        from .comm.decomp import recut

        coord = st.x[: st.n_owned, self.axis]
        if recut(self.decomp, self.comm, coord, self.halo_width):
            self.n_rebalances += 1
            if self.log:
                self.log(
                    f"rebalance at step {self.step_index}: particles per rank were "
                    f"{counts.min()}..{counts.max()}; slab cuts re-placed"
                )

    def step(self, want_energy: bool = False, advance: bool = True) -> tuple[float, float]:
        """One time step; returns this rank's (kinetic, potential) energy at step k.

        With ``advance=False`` only forces and the whole-step velocity are
        evaluated (used for the energies of the last step). Without
        ``want_energy`` the step may be fused: no energies are computed then
        (the kinetic energy returned is NaN, the potential 0).
        """
        fuse = advance and not want_energy and self.step_index > 0
        pe = self.compute_forces(want_energy, fuse=fuse)
        ke = self.integrate(advance)
        return ke, pe

    def compute_forces(self, want_energy: bool = False, fuse: bool = False) -> float:
        """Ghost update (or rebuild) and forces at ``x_k``, breaking bonds; returns PE [J].

        Forces are summed as: loads, then bonds and the contact of broken
        bonds' pairs (in the id order of pmpar.kernels), then the contact lists'
        pairs; the same on every row and rank. With
        ``fuse`` the rows that no other row needs later in this step are also
        advanced to ``x_{k+1}`` inside the bond kernel (bitwise what
        :meth:`integrate` would do; :meth:`integrate` then advances the rest),
        so no whole-step quantities are available afterwards: only for steps
        after the first without thermo, frames or measurements.
        """
        st = self.store
        tm = self.timers
        t = time.perf_counter()
        pending = None
        self._want_ke = want_energy  # (the kinetic energy integrate() returns: else NaN)
        # damping is added once every other force of a row is summed: no fused leapfrog
        fuse = fuse and not self.damping
        if self._need_rebuild:
            self.update_lists()  # (the ghosts' positions sent too)
            t2 = time.perf_counter()
            tm["rebuild"] += t2 - t
        else:
            pending = self.halo.start(st.x)
            t2 = time.perf_counter()
            tm["halo"] += t2 - t
        if self.dt_prev != self.dt:  # the step changes after t_k: no fused update (integrate)
            fuse = False
        if not self._f_zero:  # integrate() leaves it zero: no pass over the array
            self.f.fill(0.0)
        self._f_zero = False
        t_ld = time.perf_counter()
        for ld in self.loads:  # loads act on owned rows at x_k: no ghost needed
            ld.apply(self)
        t_ld = time.perf_counter() - t_ld
        tm["loads"] += t_ld
        t2 += t_ld
        # work done up to this whole step (a load's includes its half-step at x_k;
        # the supports' half-step is added by integrate(), which knows their impulse)
        self._w_before[0] = self.w_bc_local
        for i, ld in enumerate(self.forcing):
            self._w_before[1 + i] = ld.work_local + ld.work_pending
        # rows that need no ghost: each bond once, while ghost positions travel
        lo, hi, pull_rows = self.plan
        common = (st.nbr, st.state, self.pair_law, self.law_table, self.f, want_energy)
        fused = None
        if fuse:
            fused = (st.v, self.mass_of_mat, self.dt, st.bc, self.bc_vel, self.x_ref,
                     self.x_org, self.hold, self.contact.enabled, self._exact)  # fmt: skip
        out = kernels.bond_forces_push(
            st.x, st.mat, lo, hi, *common, pull_rows, self.backward, self.forward_slots,
            self.opposite, runs=self.runs, fused=fused, contact=self._slot_contact,
        )  # fmt: skip
        pe, nb, eb, nslots, pe_slots = out[:5]
        self._fused = out[5:] if fuse else None
        self._broke_now = nslots > 0
        if pending is not None:
            t3 = time.perf_counter()
            self.halo.finish(pending)
            t4 = time.perf_counter()
            tm["halo"] += t4 - t3
            t2 += t4 - t3
        # the rows next to the slab faces, every bond at this end
        for a, b in ((0, lo), (hi, st.n_owned)):
            if b > a:
                p2, nb2, eb2, ns2, pc2 = kernels.bond_forces_pull(
                    st.x, st.mat, a, b, *common, self.sum_order, self.forward,
                    contact=self._slot_contact,
                )  # fmt: skip
                pe += p2
                pe_slots += pc2
                nb += nb2
                eb += eb2
                nslots += ns2
        if self.wrap_rows is not None and len(self.wrap_rows):
            # bonds across the period, last in every row's sum (those rows are held)
            p2, nb2, eb2, ns2 = kernels.wrap_bond_forces(
                st.x, st.gid, st.mat, self.wrap_rows, st.nbr, st.state, self.pair_law,
                self.law_table, self.f, want_energy, self.sum_order, self.period,
            )  # fmt: skip
            pe += p2
            nb += nb2
            eb += eb2
            nslots += ns2
        if nslots:
            self.broken_local += nb
            self.e_broken_local += eb
            rows, slots = kernels.take_broken_now(st.state, nslots)  # (nslots marks)
            if self.on_break is not None:
                self.on_break(self, (rows, slots))
            if self.contact.enabled:  # in this very step: the bond hands over to contact
                self._add_contact_pairs(rows, st.nbr[rows, slots])
        t_ct = time.perf_counter()
        tm["force"] += t_ct - t2
        # (the broken bonds' contact was summed in their slots, above)
        self.pe_contact_local = pe_slots
        pe += pe_slots
        if self.contact.enabled and (len(self.cf_cand) or len(self.cf_ex_row)):
            pe_c = kernels.contact_forces(
                st.x, st.gid, st.mat, self.cf_rows, self.cf_start, self.cf_cand,
                self.cf_ex_row, self.cf_ex_j, self.pair_law, self.law_table,
                self.contact_distance, self.contact.stiffness, self.f, want_energy,
                self.period, self.c_fwd, self.c_pull,
            )  # fmt: skip
            self.pe_contact_local += pe_c
            pe += pe_c
        if self.friction:
            t_ct += self._add_friction()  # (its halo exchange is timed as "halo")
        if self.damping:
            first = self.step_index == 0
            self._d_power = add_damping(
                st.v, self.f, st.mat, self.mass_of_mat, st.n_owned, st.bc, self.damping,
                self.dt_prev, first,  # (v_k: the half-step before t_k)
            )  # fmt: skip
            # up to the whole step k: half of this step's dissipation (the trapezoid rule,
            # as the supports' work; step 0's starter acts over [t_0, t_1/2] only)
            half = 0.0 if first else 0.5 * self.dt_prev
            self._d_before = self.w_damp_local + half * self._d_power
        if self.friction:
            # over the true centred v_k, once every force of the rows is summed
            first = self.step_index == 0
            h = 0.0 if first else 0.5 * self.dt_prev
            self._fr_power = 0.0
            if self._fr is not None:
                self._fr_power = friction.friction_power(
                    st.v, self.f, st.mat, self.mass_of_mat, st.bc, self.bc_vel, *self._fr, h,
                    first,
                )  # fmt: skip
                self._fr = None
            self._fr_before = self.w_fric_local + h * self._fr_power  # (trapezoid, as damping)
        tm["contact"] += time.perf_counter() - t_ct
        return pe

    def _add_friction(self) -> float:
        """Coulomb friction of the contact pairs at ``x_k``, added to ``f`` (pmpar.friction).

        Called once loads, bonds and contact are summed (collective: the halo
        exchange of the predictors ``v*_k`` runs on every rank, contacts or not).
        Returns the seconds spent in that exchange.
        """
        st = self.store
        first = self.step_index == 0
        h = 0.0 if first else 0.5 * self.dt_prev
        ex = self.c_ex_row
        friction.predict(
            st.v, self.f, st.mat, self.mass_of_mat, st.bc, self.bc_vel, self.c_rows, ex, h,
            first, self._vs,
        )  # fmt: skip
        t = time.perf_counter()
        self.halo.update(self._vs)
        t_halo = time.perf_counter() - t
        self.timers["halo"] += t_halo
        self._fr = None
        if len(self.c_cand) or len(ex):
            ct = self.contact
            self._fr = friction.friction_forces(
                st.x, self._vs, self._w, st.gid, st.mat, self.c_rows, self.c_start, self.c_cand, ex,
                self.c_ex_j, self.pair_law, self.law_table, self.mass_of_mat,
                self.contact_distance, ct.stiffness, ct.friction, ct.friction_rate, h, self.f,
                self.period,
            )  # fmt: skip
        return t_halo

    def _add_contact_pairs(self, rows: np.ndarray, partners: np.ndarray) -> None:
        """Add pairs (owned row, partner row) whose bond just broke to the contact lists.

        Called after the bond kernels and before the contact kernel of the step
        in which the bond broke (or a refresh found the pair). The bond kernels
        sum a broken bond's contact in its slot from the step it breaks in (a
        step with neither force would let a crushed pair close without
        resistance and create energy; see docs/deck.md): those pairs join the
        whole lists (friction, the stability bound) only. The others (a bond
        across a periodic boundary, a refresh's pairs) also join the contact
        kernel's, and their rows are held from fused updates from now on, since
        that kernel adds its forces after the push (with friction, every row
        with a pair is). The rows are not advanced by this step's fused push (a
        row whose bond breaks is held for the break log, and rows bonded across
        the push range are always held).
        """
        st = self.store
        gid = st.gid
        r = np.asarray(rows, dtype=np.int64)
        j = np.asarray(partners, dtype=np.int64)
        o = np.lexsort((gid[j], r))  # this step's pairs, then merged into the sorted lists
        r, j = r[o], j[o]
        if self.friction:  # the whole lists: every pair (its rows held, friction reads them)
            self.hold[r] = 1
            self.c_ex_row, self.c_ex_j = kernels.merge_pairs(gid, self.c_ex_row, self.c_ex_j, r, j)
        # those the contact kernel computes (not a broken bond the bond kernels sum)
        mine = ~kernels.pairs_in_slots(st.x, st.nbr, st.state, self.period, r, j)
        r, j = r[mine], j[mine]
        if len(r):
            self.hold[r] = 1
            self.c_pull[r[j >= st.n_owned]] = 1  # a ghost partner: the row pulls
            self.cf_ex_row, self.cf_ex_j = kernels.merge_pairs(
                gid, self.cf_ex_row, self.cf_ex_j, r, j
            )

    # The pairs added to the whole lists since the build: their own arrays with
    # friction, else the contact kernel's (the whole lists are its lists then)
    @property
    def c_ex_row(self) -> np.ndarray:
        return self._c_ex_row if self.friction else self.cf_ex_row

    @c_ex_row.setter
    def c_ex_row(self, value: np.ndarray) -> None:
        self._c_ex_row = value

    @property
    def c_ex_j(self) -> np.ndarray:
        return self._c_ex_j if self.friction else self.cf_ex_j

    @c_ex_j.setter
    def c_ex_j(self, value: np.ndarray) -> None:
        self._c_ex_j = value

    def integrate(self, advance: bool = True) -> float:
        """Leapfrog from step k to k+1 (Eqs. 16-18); returns KE at step k [J].

        NaN unless the force call before asked for energies (or a fused step
        advanced rows already); without ``advance``, always the energy.
        """
        st = self.store
        t3 = time.perf_counter()
        if advance:
            lo, hi = (self.plan[0], self.plan[1]) if self._fused is not None else (0, 0)
            if self.step_index > 0 and self.dt_prev != self.dt:
                self._kick_for_step_change()
            ke, md2, w = kernels.leapfrog(
                st.x, st.v, self.f, st.mat, self.mass_of_mat, st.n_owned, self.dt,
                self.step_index == 0, st.bc, self.bc_vel, self.x_ref, self.x_org, st.state,
                self.contact.enabled, lo, hi, self.hold, self._exact, self._want_ke,
            )  # fmt: skip
            if not self._want_ke:
                ke = math.nan  # (summed in part only)
            self._f_zero = True  # each row zeroed by whichever leapfrog advanced it
            if self._fused is not None:
                md2 = max(md2, self._fused[0])
                w += self._fused[1]
                ke = math.nan  # part of the rows only
                self._fused = None
                if self._broke_now:
                    self.hold[self.hold == 2] = 0  # rows kept at x_k for the break log
            # the supports' work up to the whole step k includes half of this step's
            # impulse (the trapezoid rule leapfrog conserves energy with, see
            # pmpar.loads.blast.work_half)
            # (at step 0 the starter's impulse acts over [t_0, t_1/2]: none of it is before t_0)
            # (with a step change the impulse spans (dt_prev + dt)/2, dt_prev/2 of it before t_k)
            before = 0.0 if self.step_index == 0 else self.dt_prev / (self.dt_prev + self.dt)
            self._w_before[0] = self.w_bc_local + before * w
            self.w_bc_local += w
            if self.damping:
                # over the kick: dt/2 at the starter, (dt_prev + dt)/2 after (set_dt)
                kick = 0.5 * self.dt if self.step_index == 0 else 0.5 * (self.dt_prev + self.dt)
                self.w_damp_local += kick * self._d_power
            if self.friction:
                kick = 0.5 * self.dt if self.step_index == 0 else 0.5 * (self.dt_prev + self.dt)
                self.w_fric_local += kick * self._fr_power
            t_ld = time.perf_counter()
            for ld in self.loads:
                ld.after_integrate(self)
            t_ld = time.perf_counter() - t_ld
            self.timers["loads"] += t_ld
            t3 += t_ld
        else:
            if self._fused is not None:
                raise RuntimeError("a fused compute_forces must be followed by integrate(True)")
            vk = self.whole_step_velocity()
            held = st.bc[: st.n_owned] >= 0
            if self.step_index > 0 and np.any(held):  # half of the impulse a step would take
                w = -self.dt_prev * np.sum(self.f[held] * self.bc_vel[st.bc[: st.n_owned][held]])
                self._w_before[0] = self.w_bc_local + 0.5 * float(w)
            m = self.mass_of_mat[st.mat[: st.n_owned]]
            ke = float(0.5 * np.sum(m[:, None] * vk * vk))
            md2 = 0.0
        self.timers["integrate"] += time.perf_counter() - t3
        if advance:
            self._need_rebuild = self._refresh_ok = self._rebuild_check(md2)
            self._rebuild_run = self._rebuild_run + 1 if self._need_rebuild else 0
            if self._rebuild_run == 20:
                self.warn(
                    f"warning: rebuilds at each of the last 20 steps (step {self.step_index}): "
                    f"particles move more than skin/2 = {0.5 * self.skin:.3g} m per step; "
                    "bonds stay correct, but contacts between bodies closing faster than "
                    "skin/dt can be missed: increase decomposition.skin or lower run.dt"
                )
            self.step_index += 1
            self.dt_prev = self.dt
            self.time = self._t_base + (self.step_index - self._k_base) * self.dt
            if self.adaptive_dt and self.step_index % self.DT_CHECK_EVERY == 0:
                t = time.perf_counter()
                self._adapt_dt()
                self.timers["dt"] += time.perf_counter() - t
        return ke

    def _rebuild_check(self, m2: float) -> bool:
        """Does the next step need a rebuild? One collective per step.

        ``m2`` is this rank's largest squared displacement since the build
        (exact mode) or largest squared velocity component (bound mode), over
        the particles the check watches. In bound mode the drift of every
        watched particle since the build is at most the sum over steps of
        ``dt sqrt(d) max|v_c|``; while that stays under ``skin/2`` no rebuild
        can be due and ``x_ref`` is not read. When it passes, the displacement
        is measured once and the check is exact until the next build, so
        rebuilds happen at exactly the steps the exact check gives.
        """
        g = self._max_over_ranks(m2)
        if self._exact:
            return g > self._limit2
        self._drift += self.dt * math.sqrt(self.lattice.dim * g)
        # The exact measure is the displacement plus the float32 rounding of
        # x_ref (up to sqrt(d) err per particle) and its own rounding; the drift
        # sum and the position updates round too (ulp-sized per step). Switch
        # with that margin and 1 % to spare, so that the exact check could not
        # have fired yet.
        d = self.lattice.dim
        if self._drift <= 0.99 * (math.sqrt(self._limit2) - 2.0 * math.sqrt(d) * self._ref_err):
            return False
        st = self.store
        e = kernels.max_displacement2(
            st.x, self.x_org, self.x_ref, st.state, self.contact.enabled, st.n_owned
        )
        self._exact = True
        return self._max_over_ranks(e) > self._limit2

    def _max_over_ranks(self, value: float) -> float:
        """The largest ``value`` of all ranks (collective; through a buffer: no pickling)."""
        red = self._max_buf
        red[0] = value
        self.comm.Allreduce(MPI.IN_PLACE, red, op=MPI.MAX)
        return float(red[0])

    def set_dt(self, dt: float) -> None:
        """Take the time step ``dt`` [s] from the next step on (the same value on every rank).

        Called between steps, before step ``k``, the step changes between ``t_k``
        and ``t_{k+1}``:
        leapfrog then kicks ``v_{k+1/2} = v_{k-1/2} + (dt_prev + dt)/2 a_k`` and
        drifts ``x_{k+1} = x_k + dt v_{k+1/2}`` (Eqs. 17-18 with the half-kicks
        of the two steps; the whole-step velocity is ``v_k = v_{k-1/2} +
        dt_prev/2 a_k``), which keeps the method second order and symplectic
        across the change. ``run.t_end`` is then reached by the new step.
        """
        if not dt > 0.0 or not math.isfinite(dt):
            raise ValueError(f"set_dt: a time step must be positive, got {dt!r}")
        self._change_dt(float(dt))

    #: steps between the checks of the body's stiffness (dt = "auto", dt_from = "body")
    DT_CHECK_EVERY = 20
    #: the cheap bound may rise this much (relative to its value at the last estimate)
    #: before dt is estimated anew
    DT_RISE = 1.1
    #: the step grows only by this factor or more (see _adapt_dt)
    DT_GROW = 1.1

    def _body_dt_at_start(self, unsafe_dt: bool) -> None:
        """``run.dt_from = "body"``: the step from the body's limit at t = 0 (collective)."""
        from . import stability

        spec = stability.estimate(self)  # (builds partners, ghosts and contacts first)
        # (the friction's viscous branch may allow less: pmpar.friction.dt_limit)
        self.dt_limit_body = min(spec.dt_limit, self.dt_limit_friction)
        self._lam_ref = spec.local
        run = self.deck.run
        if self.adaptive_dt:
            self._change_dt(run.dt_safety * self.dt_limit_body)
            self.dt0 = self.dt
            self.n_dt_changes = 0
        elif self.dt > self.dt_limit_body and not unsafe_dt:
            what = (
                '(2/omega_max, run.dt_from = "body")'
                if self.dt_limit_body == spec.dt_limit
                else "(the friction's viscous branch, contact.friction_rate)"
            )
            raise StabilityError(
                f"run.dt: {self.dt:.4g} s is above the stability limit "
                f'{self.dt_limit_body:.4g} s of this body {what}; use dt = "auto" or '
                "pass --unsafe-dt"
            )

    def _adapt_dt(self) -> None:
        """Follow the body's limit (between steps, every DT_CHECK_EVERY steps; collective).

        The rigorous per-particle bound ``lambda_loc`` (:func:`pmpar.stability.local_bound`,
        one pass) decides whether the limit is estimated anew (Lanczos):

        * when it has risen above DT_RISE times its value at the last estimate
          (bonds stiffened in compression, contacts formed): the step may have
          to fall;
        * when it proves that the step can grow by DT_GROW: ``lambda_max <=
          lambda_loc``, so the step from the bound alone, ``dt_safety * 2 /
          sqrt(lambda_loc)``, is one the estimate can only raise. (A bound that
          merely fell, while the estimate stays where it was, is no reason:
          on the cracked 3D retrofit wall it runs 20-60 % above lambda_max and
          fell by 20 % twice in 2 000 steps with the step unchanged.)

        The step then becomes ``dt_safety`` of the limit if that is shorter, or
        DT_GROW or more longer (growing at most twofold at a time). At fixed
        steps, not at rebuilds, so that a restart continues bitwise.
        """
        from . import stability

        self.n_dt_checks += 1
        lam = stability.local_bound(self)
        if lam == 0.0:  # nothing free (or no stiffness): no limit to follow
            return
        safety = self.deck.run.dt_safety
        rise = lam > self.DT_RISE * self._lam_ref
        # (not finite: neither comparison holds, and the estimate says why)
        grow = safety * min(2.0 / math.sqrt(lam), self.dt_limit_friction) > self.DT_GROW * self.dt
        if not (rise or grow) and math.isfinite(lam):
            return
        spec = stability.estimate(self, local=lam)  # (the positions of the bound above)
        self.n_dt_estimates += 1
        self.dt_estimate_seconds += spec.seconds
        self.n_dt_products += spec.products
        self.dt_limit_body = min(spec.dt_limit, self.dt_limit_friction)
        self._lam_ref = spec.local
        target = safety * self.dt_limit_body
        if target < self.dt or target > self.DT_GROW * self.dt:
            self._change_dt(min(target, 2.0 * self.dt))

    def _change_dt(self, dt: float) -> None:
        """Make ``dt`` the step from the current ``t_k`` on (see :meth:`set_dt`).

        Called at the end of a step (``t_k`` the new current time) or before the first.
        """
        if dt == self.dt:
            return
        self._t_base, self._k_base = self.time, self.step_index
        if self.step_index == 0:
            self.dt_prev = dt  # the starter (Eq. 16) has no step before t_0
        self.dt = dt
        if self.deck.run.steps is None:  # t_end: the steps left at the new dt
            self.n_steps = self.steps_to_end()
        self.n_dt_changes += 1

    def steps_to_end(self) -> int:
        """The last step of a ``run.t_end`` run at the current step: the first ``k`` with
        ``t_k >= t_end`` (``t_k = t_base + (k - k_base) dt``)."""
        left = (self.deck.run.t_end - self._t_base) / self.dt
        return self._k_base + max(0, int(math.ceil(left - 1e-9)))

    def _kick_for_step_change(self) -> None:
        """At a step change, ``v += (dt_prev - dt)/2 a_k`` (free rows) before leapfrog.

        The leapfrog kernels kick with ``dt``; this makes their kick
        ``(dt_prev + dt)/2`` and their whole-step velocity ``v_{k-1/2} +
        dt_prev/2 a_k``. Held rows get their velocity back from the support,
        whose impulse then is the one of the longer kick.
        """
        st = self.store
        n = st.n_owned
        m = self.mass_of_mat[st.mat[:n]]
        st.v[:n] += (0.5 * (self.dt_prev - self.dt)) * self.f / m[:, None]

    def whole_step_velocity(self) -> np.ndarray:
        """``v_k = v_{k-1/2} + dt/2 a_k`` of the owned particles (after the forces at k) [m/s]."""
        st = self.store
        n = st.n_owned
        if self.step_index == 0:
            vk = st.v.copy()
        else:
            m = self.mass_of_mat[st.mat[:n]]
            vk = st.v + (0.5 * self.dt_prev) * self.f / m[:, None]
        held = st.bc >= 0
        if np.any(held):
            vk[held] = self.bc_vel[st.bc[held]]
        return vk

    # ------------------------------------------------------------------
    def totals(self, ke: float, pe: float) -> dict:
        """Global energies, work and broken bonds at step k (one ``Allreduce``).

        The row holds the energy ledger (see :class:`Ledger`): ``balance`` =
        ``total + broken_energy + damping_work + friction_work - external_work - E0`` [J] and
        ``balance_rel``, that over the larger of ``|E0|`` and the largest
        ``|external_work|`` so far.
        """
        head = [ke, pe, self.pe_contact_local, self.e_broken_local, float(self.broken_local)]
        loc = np.concatenate([head, [self._d_before, self._fr_before], self._w_before])
        glob = np.empty_like(loc)
        self.comm.Allreduce(loc, glob, op=MPI.SUM)
        work = glob[7:]
        row = {
            "step": self.step_index,
            "time": self.time,
            "kinetic": glob[0],
            "potential": glob[1],
            "contact_energy": glob[2],
            "total": glob[0] + glob[1],
            "broken_energy": glob[3],
            "broken_bonds": int(round(glob[4])),
            "external_work": float(np.sum(work)),
            "boundary_work": work[0],
            "damping_work": glob[5],
            "friction_work": glob[6],
        }
        for i, ld in enumerate(self.forcing):
            row[f"{ld.name}_work"] = work[1 + i]
        if self.e0 is None:
            self.e0 = row["total"]
        self._ledger.close(row)
        return row

    def header(self) -> None:
        if not self.log:
            return
        lat = self.lattice
        self.log(
            f"pmpar: {self.n_total} particles ({lat.kind}, r0 = {lat.r0:g} m) on {self.size} "
            f"rank(s), slabs along {'xyz'[self.axis]}, per-rank counts "
            f"{self.decomp.counts.min()}..{self.decomp.counts.max()}"
        )
        from .deck import LAWS

        for law in self.laws:
            ebar = lat.elastic_constants(law.S0)["E_bar"]
            peak = f"r_p = {law.r_p / lat.r0:.6g} r0, " if LAWS[law.kind] == "softening" else ""
            self.log(
                f"  material {law.name!r}: {LAWS[law.kind]}, "
                f"S0 = {law.S0:.4g} N/m, E (Eq. 2) = {law.E:.4g} Pa, lattice bar modulus = "
                f"{ebar:.4g} Pa, {peak}r_t = {law.r_t / lat.r0:.6g} r0, "
                f"r_c = {law.r_c / lat.r0:.4g} r0"
            )
        if self.dt_limit_body is None:
            self.log(
                f"  dt = {self.dt:.4g} s ({self.dt / self.dt_limit:.3g} of the stability limit "
                f"{self.dt_limit:.4g} s; Eq. 19 Omega*dt = {self.omega_eq19 * self.dt:.3g}), "
                f"{self.n_steps} steps to t = {self.n_steps * self.dt:.4g} s"
            )
        else:
            follow = (
                f"re-estimated every {self.DT_CHECK_EVERY} steps"
                if self.adaptive_dt
                else "at t = 0 (a fixed run.dt)"
            )
            self.log(
                f"  dt = {self.dt:.4g} s ({self.dt / self.dt_limit_body:.3g} of the body's "
                f"stability limit {self.dt_limit_body:.4g} s, {follow}; the lattice bound is "
                f"{self.dt_limit:.4g} s), {self.n_steps} steps to t = "
                f"{self.time + (self.n_steps - self.step_index) * self.dt:.4g} s"
            )
        if self.damping:
            self.log(
                f"  damping: f = -m alpha v, alpha = {self.damping:.4g} 1/s "
                f"(alpha dt = {self.damping * self.dt:.3g}; its work is in the balance)"
            )
        if self.friction:
            ct = self.contact
            self.log(
                f"  friction: mu = {ct.friction:.4g}, gamma_t = {ct.friction_rate:.4g} "
                f"sqrt(k/m_eff); its viscous branch allows dt <= {self.dt_limit_friction:.4g} s "
                "(pmpar.friction); its work is in the balance"
            )
        self.log(
            f"{'step':>9} {'time[s]':>11} {'kinetic[J]':>12} {'potential[J]':>12} "
            f"{'total[J]':>12} {'E_broken[J]':>12} {'W_ext[J]':>12} {'balance':>8} {'broken':>8} "
            f"{'p-steps/s':>10} {'ETA':>8}"
        )

    def thermo(self, row: dict, rate: float, eta: float) -> None:
        """Record a thermo row; rank 0 prints it (``balance`` in % of the work done)."""
        self.thermo_rows.append(row)
        if self.on_thermo is not None:
            self.on_thermo(row)
        warning = self._ledger.check(row)
        if self.log:
            self.log(
                f"{row['step']:>9d} {row['time']:>11.4e} {row['kinetic']:>12.5e} "
                f"{row['potential']:>12.5e} {row['total']:>12.5e} {row['broken_energy']:>12.5e} "
                f"{row['external_work']:>12.5e} {100 * row['balance_rel']:>7.2f}% "
                f"{row['broken_bonds']:>8d} {rate:>10.3g} {_hms(eta):>8}"
            )
        if warning:
            self.warn(warning)

    def run(self, writer=None, checkpoint_path=None) -> dict:
        """Run from the current step to the last; returns the last thermo row.

        Parameters
        ----------
        writer : pmpar.io.writer.H5MDWriter or None
            Receives frames every ``output.every`` steps (and the first and last).
        checkpoint_path : path or None
            Where ``output.checkpoint_every`` / ``checkpoint_minutes`` checkpoints
            go (one is also written at the last step, so that a run can be extended).
        """
        from .io import checkpoint

        self.header()
        every = self.deck.run.thermo_every
        out = self.deck.output
        ck_every, ck_minutes = out.checkpoint_every, out.checkpoint_minutes
        checkpointing = checkpoint_path is not None and (ck_every or ck_minutes)
        start = self.step_index
        if start > self.n_steps:
            raise RunError(
                f"run.steps: the run is already at step {start}, past its last step "
                f"{self.n_steps}; give a larger run.steps or run.t_end to go on"
            )
        t_start = time.perf_counter()
        t_last_ck = t_start
        row = None
        k = start - 1
        while k < self.n_steps:  # (n_steps changes with the time step: see set_dt)
            k += 1
            last = k == self.n_steps
            want = last or k % every == 0
            if checkpointing and k > start:
                due = last or (ck_every and k % ck_every == 0)
                if ck_minutes:
                    late = time.perf_counter() - t_last_ck >= 60.0 * ck_minutes
                    due = due or self.comm.bcast(late if self.rank == 0 else None, root=0)
                if due:
                    t = time.perf_counter()
                    point = writer.resume_point() if writer is not None else {}
                    point = {"frames": 0, "observations": 0, "broken_rows": 0} | point
                    checkpoint.write(self, checkpoint_path, point)
                    t_last_ck = time.perf_counter()
                    if self.log:
                        self.log(f"checkpoint: step {k} -> {checkpoint_path}")
                    self.timers["output"] += t_last_ck - t
            frame = writer is not None and (k == 0 or last or (out.every and k % out.every == 0))
            # plain steps (no thermo, frame or measurement) advance most rows inside the
            # bond kernel
            pe = self.compute_forces(want_energy=want, fuse=not (want or frame or k == 0))
            t_k = self.time
            measured = {}
            if want:
                t = time.perf_counter()
                for ld in self.loads:
                    measured.update(ld.measure(self))
                self.timers["loads"] += time.perf_counter() - t
            if frame:
                # x_k, v_k and the bonds broken by x_k
                t = time.perf_counter()
                writer.frame(self)
                self.timers["output"] += time.perf_counter() - t
            ke = self.integrate(advance=not last)
            if want:
                done = k + 1 - start
                el = time.perf_counter() - t_start
                rate = self.n_total * done / el if el > 0 else 0.0
                eta = (self.n_steps - k) * el / done
                t = time.perf_counter()
                row = self.totals(ke, pe)
                row["step"] = k
                row["time"] = t_k
                row.update(measured)
                self.thermo(row, rate, eta)
                self.timers["output"] += time.perf_counter() - t
        self.wall_seconds = time.perf_counter() - t_start
        self.timing_table()
        return row

    def timing_table(self) -> None:
        vals = np.array([self.timers[p] for p in PHASES])
        mn = np.empty_like(vals)
        mx = np.empty_like(vals)
        sm = np.empty_like(vals)
        self.comm.Allreduce(vals, mn, op=MPI.MIN)
        self.comm.Allreduce(vals, mx, op=MPI.MAX)
        self.comm.Allreduce(vals, sm, op=MPI.SUM)
        if not self.log:
            return
        wall = max(self.wall_seconds, 1e-12)
        self.log(
            f"loop time {wall:.3f} s for {self.n_steps} steps of {self.n_total} particles "
            f"({self.n_total * self.n_steps / wall:.3g} particle-steps/s), "
            f"{self.n_rebuilds} rebuilds, start-up {self.startup_seconds:.2f} s"
        )
        if self.n_refreshes:
            self.log(
                f"lists: {self.n_refreshes} rebuild requests met by refreshing the fast rows "
                f"alone (rank 0: {self.n_refreshed_rows} rows), {self.n_rebuilds} rebuilds"
            )
        self.log(f"{'section':<10} {'min[s]':>9} {'avg[s]':>9} {'max[s]':>9} {'%':>6}")
        for i, p in enumerate(PHASES):
            self.log(
                f"{p:<10} {mn[i]:>9.3f} {sm[i] / self.size:>9.3f} {mx[i]:>9.3f} "
                f"{100 * sm[i] / self.size / wall:>6.1f}"
            )
        rest = wall - sm.sum() / self.size  # the loop's time outside every section
        kern = sum(sm[PHASES.index(p)] for p in ("force", "contact", "integrate")) / self.size
        self.log(
            f"{'other':<10} {'':>9} {rest:>9.3f} {'':>9} {100 * rest / wall:>6.1f}"
            f"   (outside force, contact, integrate: {100 * (1 - kern / wall):.1f} %)"
        )
        if self.n_dt_checks:
            self.log(
                f"dt from the body: {self.n_dt_checks} checks of the bound, "
                f"{self.n_dt_estimates} estimates ({self.n_dt_products} products K u, "
                f"{self.dt_estimate_seconds:.3f} s of rank 0's dt time), "
                f"{self.n_dt_changes} step changes"
            )

    # ------------------------------------------------------------------
    def gather(self) -> dict:
        """Owned state of all ranks on rank 0, sorted by global id (tests, small runs only).

        ``nbr_gid`` (partner id per slot, -1 where the lattice has no site) and
        ``x0`` (reference positions) are derived from the lattice keys.
        """
        st = self.store
        n = st.n_owned
        parts = self.comm.gather(
            (st.gid[:n].copy(), st.x[:n].copy(), st.v.copy(), st.state.copy(), st.key[:n].copy()),
            root=0,
        )
        if self.rank != 0:
            return {}
        gid = np.concatenate([p[0] for p in parts])
        o = np.argsort(gid)
        key = np.concatenate([p[4] for p in parts])[o]
        q = self.lattice.partner_keys(key)
        by_key = np.argsort(key)
        pos = np.minimum(np.searchsorted(key[by_key], q), len(key) - 1)
        hit = key[by_key][pos] == q
        return {
            "gid": gid[o],
            "x": np.concatenate([p[1] for p in parts])[o],
            "v": np.concatenate([p[2] for p in parts])[o],
            "state": np.concatenate([p[3] for p in parts])[o],
            "key": key,
            "nbr_gid": np.where(hit, gid[o][by_key[pos]], -1),
            "x0": self.lattice.positions(self.lattice.coords(key)),
        }


def _libc_trim():
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


_MALLOC_TRIM = _libc_trim()


#: rows of a rank from which a rebuild gives its freed temporaries back to the OS
#: (each malloc_trim walks the heap, 0.7 ms at 40 000 rows, and the next rebuild
#: faults the pages in again; below this a rank's temporaries are a few MB)
TRIM_ROWS = 250_000


def _release_freed_memory(rows: int) -> None:
    """Give the rebuild's freed temporaries back to the OS (glibc keeps them otherwise),
    on ranks with at least ``TRIM_ROWS`` rows (owned and ghost)."""
    if _MALLOC_TRIM is not None and rows >= TRIM_ROWS:
        _MALLOC_TRIM(0)


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _hms(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600:d}:{(s % 3600) // 60:02d}:{s % 60:02d}"


def excepthook_abort(comm) -> None:
    """Make an uncaught exception on any rank abort the whole job (no deadlock)."""
    prev = sys.excepthook

    def hook(t, v, tb):
        prev(t, v, tb)
        sys.stderr.flush()
        comm.Abort(1)

    sys.excepthook = hook
