"""Loads, rigid bodies, probes and monitors: what acts on the body and what is measured.

Every item has the same hooks, called by :class:`pmpar.sim.Simulation`:

``apply(sim)``
    after the bond forces at step ``k``: add forces to ``sim.f``;
``after_integrate(sim)``
    after the leapfrog update to ``k+1`` (rigid bodies move, work is summed);
``measure(sim) -> dict``
    at thermo steps, before the update: values at step ``k`` (collective);
``observables() -> list``
    ``(name, shape, unit)`` of the time series it adds to ``/observables``;
``state()`` / ``set_state(a)``
    what a checkpoint must keep (rigid-body position and velocity).

Items that push on the body (blast, indenters, supports) also keep the
energy ledger's account of their work (:class:`pmpar.sim.Ledger`):
``work_local``, this rank's work up to the last completed step, and
``work_pending``, the half step before ``t_k`` (see
:func:`pmpar.loads.blast.work_half`); the series ``NAME_work``.

All reductions are rank-count independent: forces on a rigid body are summed
in global-id order after one ``Allgather`` of every rank's contacts; counts are integers.
"""

from __future__ import annotations

from .blast import Blast
from .monitors import Debris, Probe
from .rigid import Rigid


def build(sim) -> list:
    """The loads, probes and monitors of ``sim.deck``, set up on ``sim``'s body."""
    items = [Blast(sim, ld) if ld.kind == "blast" else Rigid(sim, ld) for ld in sim.deck.loads]
    items += [Probe(sim, p) for p in sim.deck.probes]
    items += [Debris(sim, m) for m in sim.deck.monitors]
    return items
