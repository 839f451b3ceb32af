"""``pmpar lab``: quasi-static tension, compression and notched tests of a material on its lattice.

A specimen of one material of a deck is built on the deck's lattice (kind,
spacing, 2D thickness), a box ``L x W (x H)`` with ``L`` along the test axis.
The planes within ``GRIP`` r0 of both ends are **grips**: held particles
(``[[boundary]]`` velocity, all components, so the grips also clamp the
lateral motion) that move apart (tension) or together (compression), each
at ``V/2``, with a smooth start: ``V(t) = V_max (1 - cos(pi t / T_r)) / 2``
for ``t < T_r``, then ``V_max``.

* **Stress** from the grip reactions: ``sigma = ((F_lo - D_lo) - (F_hi -
  D_hi)) / (2 A)``, ``F`` the axial sum of the bond (and contact) forces on
  the held particles of each grip (the force the body exerts on it; the
  support's reaction is its opposite: the grips barely accelerate), ``D``
  the axial damping force ``-m alpha v`` on the free particles between that
  grip and the mid-plane: by the equilibrium of each half, the force
  through the mid-plane. (Without ``D`` the grips would report the drag of
  the specimen's own stretching motion, ``rho alpha eps_dot L^2 / 8``, and,
  once a specimen has broken, that of each half moving with its grip.)
  ``A = N V_site / L_eff`` is the cross-section the particles stand for:
  ``N`` particles of site volume ``V_site`` (docs/deck.md, ``[lattice]``)
  over ``L_eff`` = the extent of the sites along the axis plus one plane
  spacing (each plane of sites stands for one spacing of length). Sums in
  global-id order.
* **Strain** from gauge particles away from the grips: the two lattice
  planes nearest ``L/3`` and ``2L/3`` are gauge marks, ``eps = (u_hi -
  u_lo) / (X_hi - X_lo)`` with ``u`` the mean axial displacement of a mark
  and ``X`` its mean reference coordinate. The lateral strain along each
  other axis ``b`` is the same measure between the particles of the planes
  normal to ``b`` nearest 1/4 and 3/4 of the width that lie between the
  marks (inside: a free surface relaxes on its own); Poisson's ratio
  ``nu_ab = -d eps_b / d eps``.
* **Quasi-static**: mass-proportional damping (``run.damping``,
  :mod:`pmpar.damping`) with ``alpha = pi c / L`` (half the critical damping
  of the first axial mode; ``c = r0 sqrt(S0/m)``, the bar wave speed of both
  lattices), a ramp ``T_r = 4 L / c`` and a nominal strain rate of ``eps_t
  / (50 L / c)`` times ``--rate`` (``eps_t = r_t - 1``: the bond strain at
  which the law breaks in tension; the same rate in compression).
* **Reported**: Young's modulus and Poisson's ratio(s), the initial slopes:
  the linear terms of least-squares quadratics through the samples at
  constant grip speed with ``eps`` up to a quarter of the strain at the peak
  (half the largest strain when there is no peak), the peak stress and the
  gauge strain there, the whole curve; in a table on stdout,
  ``OUTDIR/lab.json`` and ``OUTDIR/stress_strain.png``. In compression,
  stress and strain are reported positive.
* **Notched** (``--test notched``): tension with an edge notch at mid-length
  (one lattice plane emptied over a third of the width, through the
  thickness); the test runs until the two halves are apart, and reports the
  energy dissipated per unit of ligament area (:func:`_fracture`).

Every sum is taken in global-id order from an ``allgather``, so the results
are bitwise the same on any number of ranks.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from .errors import OutputError, PmparError
from .materials.base import LAW_SOFTENING

#: thickness of each grip along the axis [r0]
GRIP = 2.0
#: smallest specimen extent [r0] and smallest length / width ratio
MIN_SIZE = 6.0
MIN_ASPECT = 2.5
#: default specimen [r0]: (L, W) in 2D, (L, W, H) in 3D
DEFAULT_SIZE = {2: (72.0, 24.0), 3: (36.0, 10.0, 10.0)}
#: loading time to eps_ref in wave transit times L/c at --rate 1, and the ramp
TRANSITS = 50.0
RAMP = 4.0
#: thermo samples over a test (about)
SAMPLES = 1000
TESTS = ("tension", "compression", "notched")
#: notch depth of the notched test, share of the width
NOTCH = 1.0 / 3.0
#: samples in a row below 2 % of the peak stress that end a notched test (separated)
QUIET = 20
#: softening law: the largest grip opening, in softening ranges (r_t - r_p) of one bond
SOFT_OPENINGS = 4.0


class LabError(PmparError):
    """A lab test that cannot be built (bad option, specimen too small, ...)."""


@dataclasses.dataclass
class Spec:
    """What to test: a material of a deck, the test, the axis, the specimen and the rate."""

    deck: object  # pmpar.deck.Deck
    material: str
    test: str = "tension"
    axis: str = "x"
    size: tuple | None = None  # [r0], L first
    rate: float = 1.0
    strain: float | None = None  # largest nominal (grip) strain; None: from the law
    table: dict | None = None  # the [[material]] table to test instead of the deck's


def _material_table(m) -> dict:
    """The ``[[material]]`` table of a :class:`pmpar.deck.MaterialDeck`."""
    keys = ("name", "density", "law", "E", "S0", "p", "q", "G", "H", "r_t", "r_c", "r_p")
    return {k: getattr(m, k) for k in keys if getattr(m, k) is not None}


def _law_name(spec: Spec, mat) -> str:
    """The law under test: the ``table``'s (a fit's trial constants) or the deck's."""
    return (spec.table or {}).get("law", mat.law)


def _check(spec: Spec):
    """Validate ``spec``; returns ``(material, dim, axis index, size in r0)``."""
    d = spec.deck
    names = [m.name for m in d.materials]
    if spec.material not in names:
        close = difflib.get_close_matches(spec.material, names, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise LabError(
            f"--material: no material {spec.material!r} in the deck{hint}; "
            f"it has {', '.join(repr(n) for n in names)}"
        )
    if spec.test not in TESTS:
        raise LabError(f"--test: unknown test {spec.test!r}; built: {', '.join(TESTS)}")
    dim = d.dim
    axes = "xyz"[:dim]
    if spec.axis not in axes:
        raise LabError(
            f"--axis: the {d.lattice.kind} lattice is {dim}D, it has no axis {spec.axis!r} "
            f"(use {' or '.join(axes)})"
        )
    size = tuple(float(s) for s in (spec.size or DEFAULT_SIZE[dim]))
    if len(size) != dim:
        raise LabError(
            f"--size: give {dim} numbers (L along the axis first) in r0, got {len(size)}"
        )
    if not all(math.isfinite(s) and s >= MIN_SIZE for s in size):
        raise LabError(f"--size: every extent must be at least {MIN_SIZE:g} r0, got {list(size)}")
    if size[0] < MIN_ASPECT * max(size[1:]):
        raise LabError(
            f"--size: the length {size[0]:g} r0 must be at least {MIN_ASPECT:g} times the width "
            f"{max(size[1:]):g} r0 (gauge marks away from the grips)"
        )
    if not (math.isfinite(spec.rate) and spec.rate > 0):
        raise LabError(
            f"--rate: must be > 0 (a factor on the default strain rate), got {spec.rate}"
        )
    if spec.strain is not None and not (0 < spec.strain < 0.5):
        raise LabError(f"--strain: must be in (0, 0.5) (nominal grip strain), got {spec.strain}")
    return d.materials[names.index(spec.material)], dim, axes.index(spec.axis), size


def specimen_deck(spec: Spec):
    """The deck of the specimen (a :class:`pmpar.deck.Deck`) and its box ``size`` [m]."""
    from . import deck as deckmod

    mat, dim, ax, size = _check(spec)
    lat = spec.deck.lattice
    r0 = lat.spacing
    box = [0.0] * dim
    others = [b for b in range(dim) if b != ax]
    box[ax] = size[0] * r0
    for b, s in zip(others, size[1:], strict=True):
        box[b] = s * r0
    lo_max = [v + r0 for v in box]
    lo_max[ax] = GRIP * r0 * (1 + 1e-9)
    hi_min = [-r0] * dim
    hi_min[ax] = box[ax] - GRIP * r0 * (1 + 1e-9)
    zero = [0.0] * dim
    regions = [{"material": mat.name}]
    if spec.test == "notched":
        # an edge notch at mid-length: one lattice plane normal to the axis emptied from the
        # low face of the first lateral axis to NOTCH of the width, through the thickness
        unit = body_unit(lat, dim)
        mid = unit[ax] * round(0.5 * box[ax] / unit[ax])
        nmin, nmax = [-r0] * dim, [v + r0 for v in box]
        nmin[ax], nmax[ax] = mid - 0.25 * unit[ax], mid + 0.25 * unit[ax]
        nmax[others[0]] = NOTCH * box[others[0]] + 0.25 * unit[others[0]]
        regions.append({"material": "void", "shape": "box", "min": nmin, "max": nmax})
    raw = {
        "lattice": {"kind": lat.kind, "spacing": r0, "size": box},
        "material": [dict(spec.table) if spec.table else _material_table(mat)],
        "region": regions,
        "boundary": [
            {
                "kind": "velocity",
                "velocity": zero,
                "shape": "box",
                "min": [-r0] * dim,
                "max": lo_max,
            },
            {
                "kind": "velocity",
                "velocity": zero,
                "shape": "box",
                "min": hi_min,
                "max": [v + r0 for v in box],
            },
        ],  # fmt: skip
        # steps and damping are set once the lattice and the law are known (run())
        "run": {"steps": 1, "dt_safety": spec.deck.run.dt_safety, "thermo_every": 1},
        "output": {"every": 0},
        "decomposition": {"axis": spec.axis},
    }
    if dim == 2:
        raw["lattice"]["thickness"] = lat.thickness
    return deckmod.parse(raw, source="pmpar lab"), box


def body_unit(lat, dim: int) -> np.ndarray:
    """Plane spacing per axis [m] of the deck's lattice (:attr:`pmpar.lattice.Lattice.unit`)."""
    from .lattice import Lattice

    t = lat.thickness if dim == 2 else 0.0
    return Lattice(lat.kind, lat.spacing, (1.0,) * dim, (0.0,) * dim, t).unit


def crack_bonds_per_area(lattice, axis: int) -> float:
    """Bonds crossing a plane normal to ``axis`` per unit area [1/m^2].

    Each bond direction ``b`` with ``b_axis > 0`` crosses the plane ``b_axis /
    V_site`` times per unit area (one bond per site and direction).
    """
    b = lattice.offsets * lattice.unit
    return float(np.sum(np.clip(b[:, axis], 0.0, None)) / lattice.site_volume)


def lattice_theory(lattice, k: float, axis: int) -> dict:
    """E along ``axis`` and nu to the other axes of the lattice's elastic constants.

    From :meth:`pmpar.lattice.Lattice.elastic_constants` (Cauchy-Born sum over
    the nearest-neighbour bonds, stiffness ``k`` [N/m]); printed beside the
    lab's values for orientation (the tests derive theirs independently).
    """
    C = lattice.elastic_constants(k)["C"]
    d = lattice.dim
    pairs = [(0, 0), (1, 1), (0, 1)] if d == 2 else [
        (0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]  # fmt: skip
    V = np.array([[C[a, b, c, e] for c, e in pairs] for a, b in pairs])
    S = np.linalg.inv(V)
    out = {"E": 1.0 / S[axis, axis]}
    for b in range(d):
        if b != axis:
            out[f"nu_{'xyz'[axis]}{'xyz'[b]}"] = -S[axis, b] / S[axis, axis]
    # engineering shear strain per axial strain in the planes that contain the axis:
    # the clamped grips prevent it (FCC along y: 0.47), so the specimen is stiffer
    shear = [abs(S[axis, p] / S[axis, axis]) for p, (a, b) in enumerate(pairs)
             if a != b and axis in (a, b)]  # fmt: skip
    out["shear_coupling"] = max(shear)
    return out


class _Gauge:
    """Grip forces and gauge displacements, summed in global-id order on every rank."""

    def __init__(self, sim, ax: int, box):
        self.sim = sim
        self.ax = ax
        lat = sim.lattice
        unit = lat.unit
        self.dim = d = lat.dim
        self.others = [b for b in range(d) if b != ax]
        comm = sim.comm
        st = sim.store
        x0 = st.x0[: st.n_owned]
        lo = np.min(x0, axis=0, initial=np.inf)
        hi = np.max(x0, axis=0, initial=-np.inf)
        comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
        self.lo, self.hi = lo, hi
        length = hi[ax] - lo[ax]
        # the lattice planes nearest L/3 and 2L/3 are the gauge marks
        self.marks = [lo[ax] + unit[ax] * round(f * length / unit[ax]) for f in (1 / 3, 2 / 3)]
        self.tol = 0.25 * unit
        # lateral marks: the planes nearest 1/4 and 3/4 of the width, inside the body (the
        # outer planes relax on their own: a free surface of a discrete lattice is softer
        # or stiffer than its bulk, which would bias nu by a few % at widths of 10-20 r0)
        self.lateral = [
            tuple(lo[b] + unit[b] * round(f * (hi[b] - lo[b]) / unit[b]) for f in (0.25, 0.75))
            for b in self.others
        ]
        #: cross-section the particles stand for [m^2]
        self.area = sim.n_total * lat.site_volume / (length + unit[ax])
        self.length = length
        self.mid = lo[ax] + 0.5 * length

    def _bits(self, x0: np.ndarray, bc: np.ndarray) -> np.ndarray:
        ax, tol = self.ax, self.tol
        bits = np.zeros(len(x0), dtype=np.int64)
        bits |= np.where(bc == 0, 1, 0)
        bits |= np.where(bc == 1, 2, 0)
        bits |= np.where(np.abs(x0[:, ax] - self.marks[0]) < tol[ax], 4, 0)
        bits |= np.where(np.abs(x0[:, ax] - self.marks[1]) < tol[ax], 8, 0)
        inside = (x0[:, ax] > self.marks[0] - tol[ax]) & (x0[:, ax] < self.marks[1] + tol[ax])
        for j, b in enumerate(self.others):
            lo_b, hi_b = self.lateral[j]
            bits |= np.where(inside & (np.abs(x0[:, b] - lo_b) < tol[b]), 16 << (2 * j), 0)
            bits |= np.where(inside & (np.abs(x0[:, b] - hi_b) < tol[b]), 32 << (2 * j), 0)
        return bits

    def measure(self) -> dict:
        """Stress [Pa], gauge strain and lateral strains at the current step (collective).

        Call after :meth:`pmpar.sim.Simulation.compute_forces` (``f`` holds the
        forces at ``x_k``) and before the update.
        """
        sim = self.sim
        st = sim.store
        n = st.n_owned
        x0 = st.x0[:n]
        bits = self._bits(x0, st.bc[:n])
        sel = np.nonzero(bits)[0]
        u = st.x[sel] - x0[sel]
        mine = (st.gid[sel].astype(np.int64), bits[sel], sim.f[sel, self.ax], u, x0[sel])
        # the damping force on the free particles of each half, -m alpha v_k (pmpar.damping)
        free = np.nonzero(st.bc[:n] < 0)[0]
        vk = sim.whole_step_velocity()[free, self.ax]
        drag = -sim.damping * sim.mass_of_mat[st.mat[free]] * vk
        xa = x0[free, self.ax]
        w_hi = np.where(xa > self.mid + self.tol[self.ax], 1.0, 0.0)
        w_hi[np.abs(xa - self.mid) <= self.tol[self.ax]] = 0.5  # on the mid plane: half each
        drags = (st.gid[free].astype(np.int64), drag * w_hi, drag * (1.0 - w_hi))
        got = sim.comm.allgather(drags)
        g_d, d_hi, d_lo = (np.concatenate([p[c] for p in got]) for c in range(3))
        od = np.argsort(g_d, kind="stable")
        d_hi, d_lo = float(np.sum(d_hi[od])), float(np.sum(d_lo[od]))
        parts = sim.comm.allgather(mine)
        gid = np.concatenate([p[0] for p in parts])
        o = np.argsort(gid, kind="stable")
        bits = np.concatenate([p[1] for p in parts])[o]
        fa = np.concatenate([p[2] for p in parts])[o]
        u = np.concatenate([p[3] for p in parts])[o]
        x0 = np.concatenate([p[4] for p in parts])[o]
        ax = self.ax

        def mean(bit, c, arr):
            s = (bits & bit) != 0
            return float(np.mean(arr[s, c])), int(np.count_nonzero(s))

        f_lo = float(np.sum(fa[(bits & 1) != 0]))
        f_hi = float(np.sum(fa[(bits & 2) != 0]))
        # the force through the mid-plane, from the equilibrium of each half: its grip's
        # force less the drag of the damping on it (the drag of the specimen's own motion,
        # which a grip would otherwise report as stress)
        row = {"stress": 0.5 * ((f_lo - d_lo) - (f_hi - d_hi)) / self.area}
        row["drag_stress"] = 0.5 * (d_hi - d_lo) / self.area
        u_lo, _ = mean(4, ax, u)
        u_hi, _ = mean(8, ax, u)
        x_lo, _ = mean(4, ax, x0)
        x_hi, _ = mean(8, ax, x0)
        row["strain"] = (u_hi - u_lo) / (x_hi - x_lo)
        g_lo, _ = mean(1, ax, u)
        g_hi, _ = mean(2, ax, u)
        row["grip_strain"] = (g_hi - g_lo) / self.length
        for j, b in enumerate(self.others):
            ul, _ = mean(16 << (2 * j), b, u)
            uh, _ = mean(32 << (2 * j), b, u)
            xl, _ = mean(16 << (2 * j), b, x0)
            xh, _ = mean(32 << (2 * j), b, x0)
            row[f"strain_{'xyz'[b]}"] = (uh - ul) / (xh - xl)
        return row


def run(spec: Spec, comm=None, log=print) -> dict:
    """Run the lab test ``spec`` on ``comm`` (collective); returns the results on every rank.

    Returns
    -------
    dict
        ``E`` [Pa], ``nu`` (per lateral axis, e.g. ``{"y": 0.333}``), ``peak_stress``
        [Pa], ``strain_at_peak``, the curve (``curve``: lists ``time`` [s],
        ``strain``, ``stress`` [Pa], ``strain_<b>``, ``grip_strain``), the
        lattice theory of the linear elastic constants (``theory``), the set-up
        (``specimen``) and the energy balance at the end.
    """
    from .sim import Simulation

    comm = comm if comm is not None else MPI.COMM_WORLD
    mat, dim, ax, size = _check(spec)
    d0, box = specimen_deck(spec)
    probe = Simulation(d0, comm, log=None)
    law = probe.laws[0]
    r0 = probe.lattice.r0
    m = float(probe.mass_of_mat[0])
    c = r0 * math.sqrt(law.S0 / m)  # bar wave speed of both lattices [m/s]
    length = box[ax]
    t_c = length / c
    alpha = math.pi * c / length
    sign = -1.0 if spec.test == "compression" else 1.0
    # the bond strain at the peak tension (the softening law peaks at r_p, before r_t)
    eps_peak = min(law.r_d, law.r_t) / r0 - 1.0
    if spec.test != "compression":
        eps_ref = eps_peak
        if law.kind == LAW_SOFTENING:
            # past the peak the crack localises: the grips open by about the softening
            # range of the bonds across it, a few of them in a rough crack
            eps_far = 2.5 * eps_peak + SOFT_OPENINGS * (law.r_t - law.r_p) / box[ax]
        else:
            eps_far = 1.25 * (law.r_t / r0 - 1.0)
    else:
        # (a law that never breaks in compression: as far as tension would go)
        eps_ref = 1.0 - law.r_c / r0 if law.r_c > 0 else eps_peak
        eps_far = 0.0
    eps_max = spec.strain if spec.strain is not None else max(2.5 * eps_ref, eps_far)
    # nominal strain rate [1/s]: the tensile peak strain in TRANSITS transit times,
    # in compression too (the rate that makes the small-strain response quasi-static)
    rate = spec.rate * eps_peak / (TRANSITS * t_c)
    v_max = rate * length  # grips apart at this speed [m/s]
    t_ramp = RAMP * t_c
    t_total = eps_max / rate + 0.5 * t_ramp  # (the ramp loses half its time)
    dt = probe.dt
    steps = int(math.ceil(t_total / dt))
    every = max(1, steps // SAMPLES)
    raw = dict(d0.raw)
    raw["run"] = dict(raw["run"], steps=steps, damping=alpha, thermo_every=every)
    from . import deck as deckmod

    dk = deckmod.parse(raw, source="pmpar lab")
    sim = Simulation(dk, comm, log=None)
    gauge = _Gauge(sim, ax, box)
    lat = sim.lattice
    theory = lattice_theory(lat, law.S0, ax)
    if log and comm.Get_rank() == 0:
        log(
            f"pmpar lab: {spec.test} along {spec.axis} of {mat.name!r} ({_law_name(spec, mat)}, "
            f"{lat.kind}, r0 = {r0:g} m), {sim.n_total} particles, specimen "
            f"{' x '.join(f'{s:g}' for s in size)} r0, {steps} steps of {dt:.3g} s, strain "
            f"rate {rate:.3g} 1/s, damping {alpha:.3g} 1/s, on {comm.Get_size()} rank(s)"
        )
    names = ["time", "strain", "stress", "drag_stress", "grip_strain", "broken_energy",
             "damping_work", "external_work"]  # fmt: skip
    curve: dict[str, list] = {k: [] for k in names}
    for b in gauge.others:
        curve[f"strain_{'xyz'[b]}"] = []
    peak = -math.inf
    last = None
    quiet = 0  # samples in a row after the peak with |stress| below 2 % of it (notched)
    for k in range(steps + 1):
        t_half = (k + 0.5) * dt
        s = 0.5 * (1.0 - math.cos(math.pi * t_half / t_ramp)) if t_half < t_ramp else 1.0
        sim.bc_vel[0, ax] = -0.5 * sign * v_max * s
        sim.bc_vel[1, ax] = 0.5 * sign * v_max * s
        want = k % every == 0 or k == steps
        pe = sim.compute_forces(want_energy=want, fuse=False)
        row = gauge.measure() if want else None
        ke = sim.integrate(advance=k < steps)
        if not want:
            continue
        last = sim.totals(ke, pe)
        curve["time"].append(k * dt)
        for key, v in row.items():
            curve[key].append(sign * v)
        for key in ("broken_energy", "damping_work", "external_work"):
            curve[key].append(float(last[key]))
        peak = max(peak, sign * row["stress"])
        i_pk = int(np.argmax(curve["stress"]))
        past = len(curve["stress"]) > i_pk + 5 and peak > 0 and sign * row["strain"] > 0
        if spec.test == "notched":
            # the work of fracture needs the two halves apart: the grips feel nothing
            quiet = quiet + 1 if past and abs(row["stress"]) < 0.02 * peak else 0
            if quiet >= QUIET:
                break
        elif past and sign * row["stress"] < 0.1 * peak:  # fractured: down to a tenth
            break
    res = _results(spec, mat, sim, gauge, curve, theory, t_ramp, setup={
        "steps_run": k, "steps": steps, "dt": dt, "damping": alpha, "strain_rate": rate,
        "grip_speed": v_max, "ramp_time": t_ramp, "wave_speed": c, "eps_ref": eps_ref,
        "eps_max": eps_max,
        "balance_rel": float(last["balance_rel"]), "damping_work": float(last["damping_work"]),
        "boundary_work": float(last["boundary_work"]), "size_r0": list(size), "box": box,
        "area": gauge.area, "gauge_marks": gauge.marks, "particles": sim.n_total,
    })  # fmt: skip
    if spec.test == "notched":
        res["fracture"] = _fracture(sim, gauge, law, ax, curve, quiet >= QUIET, last)
    return res


def _fracture(sim, gauge, law, ax: int, curve: dict, separated: bool, last: dict) -> dict:
    """Energy dissipated per unit of crack (ligament) area of the notched test [J/m^2].

    ``work_of_fracture``: what the grips put in and the body no longer holds,
    ``(W_ext - (E - E0)) / A_lig`` (RILEM TC-50's work-of-fracture definition),
    which by the energy ledger is ``(broken_energy + damping_work) / A_lig``;
    the damping work before the peak (the drag of quasi-static loading) and
    after the separation (the drag of the halves moving with their grips) is
    left out. ``bond_energy``: ``broken_energy / A_lig``, what the bonds themselves
    took out. ``straight_crack``: a crack along the ligament plane that breaks
    each bond crossing it once, in tension: ``n phi(r_t)``, ``n`` the bonds
    crossing a plane normal to the axis per unit area.
    """
    lat = sim.lattice
    others = [b for b in range(lat.dim) if b != ax]
    depth = lat.thickness if lat.dim == 2 else gauge.hi[others[1]] - gauge.lo[others[1]]
    # the ligament: the width left beside the notch, each plane standing for its spacing
    unit = lat.unit
    width = gauge.hi[others[0]] - gauge.lo[others[0]] + unit[others[0]]
    if lat.dim == 3:
        depth += unit[others[1]]
    area = (1.0 - NOTCH) * width * depth
    i_pk = int(np.argmax(curve["stress"]))
    # up to the separation (the first of the quiet samples that ended the test): after it
    # the damping only drags the two halves along with their grips
    i_sep = len(curve["stress"]) - (QUIET if separated else 1)
    d_end, d_pk = curve["damping_work"][i_sep], curve["damping_work"][i_pk]
    e_b = curve["broken_energy"][-1]
    n_bonds = crack_bonds_per_area(lat, ax)
    return {
        "separated": bool(separated),
        "ligament_area": area,
        "work_of_fracture": (e_b + d_end - d_pk) / area,
        "bond_energy": e_b / area,
        "straight_crack": n_bonds * float(law.phi(law.r_t)),
        "damping_before_peak": d_pk,
        "broken_bonds": int(last["broken_bonds"]),
        "crack_bonds": n_bonds * area,
    }


def _fit(x: np.ndarray, y: np.ndarray) -> float:
    """Initial slope of ``y(x)``: the linear term of a least-squares quadratic.

    The constant term takes the damping's drag offset; the quadratic one the
    curvature of a nonlinear law (LJ softens by ~20 % per 1 % of strain), so
    that the slope is the one at zero strain.
    """
    a = np.vstack([x, x * x, np.ones_like(x)]).T
    return float(np.linalg.lstsq(a, y, rcond=None)[0][0])


def _results(spec, mat, sim, gauge, curve, theory, t_ramp, setup) -> dict:
    t = np.array(curve["time"])
    eps = np.array(curve["strain"])
    sig = np.array(curve["stress"])
    i_pk = int(np.argmax(sig))
    broke = sig[i_pk] > 0 and i_pk < len(sig) - 1 and sig[-1] < 0.5 * sig[i_pk]
    top = 0.25 * eps[i_pk] if broke else 0.5 * np.max(eps)
    window = (t >= 1.5 * t_ramp) & (eps <= top) & (np.arange(len(t)) <= i_pk)
    if np.count_nonzero(window) < 5:
        raise LabError(
            "--strain: too few samples at constant grip speed below the fit's strain limit "
            f"({np.count_nonzero(window)}); give a larger --strain"
        )
    E = _fit(eps[window], sig[window])
    nu = {}
    for b in gauge.others:
        name = "xyz"[b]
        nu[name] = -_fit(eps[window], np.array(curve[f"strain_{name}"])[window])
    ax = "xyz"[gauge.ax]
    return {
        "material": mat.name,
        "law": _law_name(spec, mat),
        "lattice": sim.lattice.kind,
        "r0": sim.lattice.r0,
        "thickness": sim.lattice.thickness if sim.lattice.dim == 2 else None,
        "test": spec.test,
        "axis": ax,
        "rate": spec.rate,
        "ranks": sim.size,
        "E": E,
        "nu": nu,
        "peak_stress": float(sig[i_pk]),
        "strain_at_peak": float(eps[i_pk]),
        "fractured": bool(broke),
        "fit_window": [float(np.min(eps[window])), float(np.max(eps[window]))],
        "theory": {
            "E": theory["E"],
            "nu": {k[-1]: v for k, v in theory.items() if k.startswith("nu_")},
            "shear_coupling": theory["shear_coupling"],
        },
        "specimen": setup,
        "curve": {k: [float(v) for v in vals] for k, vals in curve.items()},
    }


def table(res: dict) -> str:
    """The results as a text table."""
    th = res["theory"]
    law = "linear" if res["law"] == "linear" else res["law"]
    lines = [
        f"{'quantity':<18} {'lab':>12} {'lattice theory':>15}  unit",
        f"{'E':<18} {res['E']:>12.5g} {th['E']:>15.5g}  Pa",
    ]
    for b, v in res["nu"].items():
        lines.append(f"{'nu_' + res['axis'] + b:<18} {v:>12.4f} {th['nu'][b]:>15.4f}  -")
    pk = "peak stress" if res["fractured"] else "largest stress"
    at = "strain at peak" if res["fractured"] else "strain there"
    lines += [
        f"{pk:<18} {res['peak_stress']:>12.5g} {'':>15}  Pa",
        f"{at:<18} {res['strain_at_peak']:>12.5g} {'':>15}  -",
    ]
    fr = res.get("fracture")
    if fr:
        lines += [
            f"{'work of fracture':<18} {fr['work_of_fracture']:>12.5g} {'':>15}  J/m^2",
            f"{'bond energy':<18} {fr['bond_energy']:>12.5g} {fr['straight_crack']:>15.5g}  "
            "J/m^2 (theory: a straight crack)",
            f"(per ligament area {fr['ligament_area']:.4g} m^2; {fr['broken_bonds']} bonds broke, "
            f"{fr['crack_bonds']:.1f} cross the ligament; "
            f"{'separated' if fr['separated'] else 'NOT separated: give a larger --strain'}; "
            "E and nu are apparent values here: the gauge spans the notch)",
        ]
    lines += [
        f"(lattice theory: the {law} law's small-strain bond stiffness S0 on the "
        f"nearest-neighbour lattice; {'fractured' if res['fractured'] else 'no fracture'}, "
        f"energy balance {100 * res['specimen']['balance_rel']:+.2f} %)",
    ]
    if th["shear_coupling"] > 1e-6:
        lines.append(
            f"warning: on this lattice a uniaxial stress along {res['axis']} also shears the "
            f"planes that contain {res['axis']} ({th['shear_coupling']:.2f} per unit strain); "
            "the clamped grips prevent that, so E and nu here are those of a constrained "
            "specimen, not of uniaxial stress (docs/lab.md)"
        )
    return "\n".join(lines)


def plot(res: dict, path: Path) -> None:
    """Stress-strain curve with the fitted slope and the peak (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cv = res["curve"]
    eps = np.array(cv["strain"])
    sig = np.array(cv["stress"])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    a1.plot(100 * eps, sig / 1e6, "-", color="C0", label="gauge strain, grip stress")
    lo, hi = res["fit_window"]
    e = np.linspace(0, res["strain_at_peak"] if res["fractured"] else eps.max(), 20)
    i0 = np.argmin(np.abs(eps - lo))
    a1.plot(100 * e, (sig[i0] + res["E"] * (e - eps[i0])) / 1e6, "--", color="0.4",
            label=f"E = {res['E']:.4g} Pa (fit)")  # fmt: skip
    a1.plot(100 * res["strain_at_peak"], res["peak_stress"] / 1e6, "o", color="C3",
            label=f"peak {res['peak_stress']:.4g} Pa")  # fmt: skip
    a1.set_xlabel("strain [%]")
    a1.set_ylabel("stress [MPa]")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    for b in res["nu"]:
        a2.plot(100 * eps, 100 * np.array(cv[f"strain_{b}"]), label=f"lateral {b}")
    a2.set_xlabel("axial strain [%]")
    a2.set_ylabel("lateral strain [%]")
    a2.grid(alpha=0.3)
    a2.legend(fontsize=8)
    fig.suptitle(
        f"pmpar lab: {res['test']} along {res['axis']} of {res['material']} "
        f"({res['law']}, {res['lattice']})",
        fontsize=10,
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise LabError(f"pmpar lab: {message} (see 'pmpar lab --help')")


def main(argv=None) -> int:
    from . import deck as deckmod
    from .comm.launch import check_world
    from .runner import warm_kernels
    from .sim import excepthook_abort

    ap = _Parser(prog="pmpar lab", description=__doc__.split("\n\n")[0])
    ap.add_argument("deck", help="deck whose lattice and material are tested")
    ap.add_argument("--material", required=True, help="name of a [[material]] of the deck")
    ap.add_argument("--test", default="tension", help="tension (default), compression, notched")
    ap.add_argument("--axis", default="x", help="load axis: x (default), y, z (3D)")
    ap.add_argument(
        "--size",
        type=float,
        nargs="+",
        default=None,
        metavar="R0",
        help="specimen L W (H) in r0, L along the axis (default 72 24 / 36 10 10)",
    )
    ap.add_argument(
        "--rate",
        type=float,
        default=1.0,
        help="factor on the default strain rate (0.5: twice as slow)",
    )
    ap.add_argument(
        "--strain",
        type=float,
        default=None,
        help="largest nominal grip strain (default 2.5 x the law's failure strain)",
    )
    ap.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a key of the deck (repeatable)",
    )
    ap.add_argument(
        "-o",
        "--outdir",
        default=None,
        help="where lab.json and stress_strain.png go (default lab_MATERIAL_TEST_AXIS)",
    )
    ap.add_argument(
        "--fit",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="fit the law to targets E, f_t, f_c [Pa], G_f [J/m^2] by lab runs (repeatable; "
        "pmpar.labfit)",
    )
    ap.add_argument("--quiet", action="store_true", help="only the results table")  # fmt: skip
    a = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    excepthook_abort(comm)
    check_world(comm)
    d = deckmod.load(a.deck, a.sets)
    spec = Spec(d, a.material, a.test, a.axis, tuple(a.size) if a.size else None, a.rate, a.strain)
    _check(spec)
    root = comm.Get_rank() == 0
    if a.fit:
        return _main_fit(a, spec, comm, root)
    outdir = Path(a.outdir or f"lab_{a.material}_{a.test}_{a.axis}")
    warm_kernels(comm)
    res = run(spec, comm, log=None if a.quiet else print)
    if root:
        try:
            outdir.mkdir(parents=True, exist_ok=True)
            (outdir / "lab.json").write_text(json.dumps(res, indent=1))
            plot(res, outdir / "stress_strain.png")
        except OSError as e:
            raise OutputError(f"-o: cannot write into {outdir}: {e.strerror or e}") from None
        print(table(res))
        print(f"results: {outdir / 'lab.json'}, {outdir / 'stress_strain.png'}", flush=True)
    return 0


def _main_fit(a, spec: Spec, comm, root: bool) -> int:
    """``pmpar lab --fit``: print the fitted ``[[material]]`` block, write ``fit.json``."""
    from . import labfit
    from .runner import warm_kernels

    if a.test != "tension" or a.strain is not None:
        raise LabError(
            "--fit: runs its own tension and compression tests; drop --test and --strain"
        )
    targets = labfit.parse_targets(a.fit)
    outdir = Path(a.outdir or f"lab_{a.material}_fit")
    warm_kernels(comm)
    log = None if a.quiet or not root else print
    if log:
        log(f"pmpar lab --fit: {spec.material!r} to {targets} along {spec.axis}")
    res = labfit.fit(spec, targets, comm, log=log)
    if root:
        try:
            outdir.mkdir(parents=True, exist_ok=True)
            (outdir / "fit.json").write_text(json.dumps(res, indent=1))
        except OSError as e:
            raise OutputError(f"-o: cannot write into {outdir}: {e.strerror or e}") from None
        print(labfit.block(res))
        print(f"results: {outdir / 'fit.json'}", flush=True)
    return 0
