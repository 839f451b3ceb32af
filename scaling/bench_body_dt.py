"""The body's stability limit (pmpar.stability) against the lattice bound, on real decks.

usage: mpirun -n P python scaling/bench_body_dt.py DECK [--set key=value ...]
       [--compress 1.0 0.98 0.95] [--axis x] [--reference 400] [--json FILE]
       [--history STEPS EVERY]

For the deck's body at t = 0, and for copies whose positions are scaled by
each ``--compress`` factor along ``--axis`` about the body's centre (bonds
shortened, Lennard-Jones bonds stiffer), prints the lattice limit
``sim.dt_limit`` (:func:`pmpar.sim.stability`), the body's limit
``2 / sqrt(lambda)`` (:func:`pmpar.stability.estimate`), their ratio, the
Ritz value, residual and per-particle bound, the products ``K u`` it took,
its wall time and that time in force evaluations (the mean of 5 calls of
``Simulation.compute_forces`` on the same body). With ``--reference K`` a
second Lanczos run of up to ``K`` products to a relative residual of 1e-6
gives a Ritz value that is a lower bound of the true largest eigenvalue
(Ritz values lie inside the spectrum): the estimate must not be below it.
With ``--history STEPS EVERY`` the deck is also run for ``STEPS`` steps at its
own ``dt`` and the body's limit estimated every ``EVERY`` steps (the limit
as the loaded body deforms, cracks and makes contacts).
"""

from __future__ import annotations

import argparse
import math
import time

from _common import record
from mpi4py import MPI

from pmpar import deck as deckmod
from pmpar import stability
from pmpar.sim import Simulation


def _force_seconds(sim, calls: int = 5) -> float:
    """Mean wall time of one force evaluation [s] (collective; restores nothing: call last)."""
    sim.compute_forces()
    sim.comm.Barrier()
    t = time.perf_counter()
    for _ in range(calls):
        sim.compute_forces()
    sim.comm.Barrier()
    return (time.perf_counter() - t) / calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("deck")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--compress", type=float, nargs="+", default=[1.0])
    ap.add_argument("--axis", default="x")
    ap.add_argument("--reference", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--history", type=int, nargs=2, default=None, metavar=("STEPS", "EVERY"))
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    root = comm.Get_rank() == 0
    axis = "xyz".index(a.axis)
    d = deckmod.load(a.deck, a.sets)
    for factor in a.compress:
        sim = Simulation(d, comm, log=None)
        if factor != 1.0:
            st = sim.store  # before the first build: owned rows only
            x = st.x[: st.n_owned]
            lo = comm.allreduce(float(x[:, axis].min()), op=MPI.MIN)
            hi = comm.allreduce(float(x[:, axis].max()), op=MPI.MAX)
            c = 0.5 * (lo + hi)
            x[:, axis] = c + factor * (x[:, axis] - c)
        sim.rebuild()  # (the first build: not part of the estimate's cost)
        if factor == a.compress[0]:
            stability.estimate(sim, max_steps=2, min_steps=1)  # compile (numba cache)
        est = stability.estimate(sim)
        t_force = _force_seconds(sim)
        rec = {
            "bench": "body_dt",
            "deck": a.deck,
            "sets": a.sets,
            "ranks": comm.Get_size(),
            "particles": sim.n_total,
            "compress": factor,
            "axis": a.axis,
            "dt_lattice": sim.dt_limit,
            "dt_body": est.dt_limit,
            "ratio": est.dt_limit / sim.dt_limit,
            "dt_ritz": 2.0 / math.sqrt(est.ritz),
            "dt_local": 2.0 / math.sqrt(est.local),
            "ritz": est.ritz,
            "residual": est.residual,
            "local": est.local,
            "capped": est.lam == est.local,
            "converged": est.converged,
            "products": est.products,
            "seconds": est.seconds,
            "force_seconds": t_force,
            "force_equivalents": est.seconds / t_force,
        }
        if a.reference:
            ref = stability.estimate(sim, max_steps=a.reference, tol=1e-6)
            rec |= {
                "reference_ritz": ref.ritz,
                "reference_residual": ref.residual,
                "reference_products": ref.products,
                "estimate_over_reference": est.lam / ref.ritz,
            }
        if root:
            record(rec, a.json)
    if a.history:
        _history(d, comm, *a.history, a.json)


def _history(d, comm, steps: int, every: int, path) -> None:
    """Run the deck and estimate the body's limit every ``every`` steps (collective)."""
    sim = Simulation(d, comm, log=None)
    for k in range(steps + 1):
        if k % every == 0:
            est = stability.estimate(sim)
            broken = comm.allreduce(sim.broken_local)
            rec = {
                "bench": "body_dt_history",
                "step": k,
                "time": sim.time,
                "dt": sim.dt,
                "dt_lattice": sim.dt_limit,
                "dt_body": est.dt_limit,
                "ratio": est.dt_limit / sim.dt_limit,
                "dt_local": 2.0 / math.sqrt(est.local),
                "products": est.products,
                "seconds": est.seconds,
                "broken": broken,
            }
            if comm.Get_rank() == 0:
                record(rec, path)
        if k < steps:
            sim.step()


if __name__ == "__main__":
    main()
