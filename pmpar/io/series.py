"""The standard thermo series of ``/observables`` (the writer and the reader share them).

``balance`` is the energy ledger, ``total + broken_energy + damping_work +
friction_work - external_work - E0`` (:class:`pmpar.sim.Ledger`);
``external_work`` is the sum of ``boundary_work`` and every load's
``NAME_work``; ``damping_work`` is the energy ``run.damping`` has taken out
(0 without damping), ``friction_work`` the energy ``contact.friction`` has
taken out (0 without friction).
"""

OBSERVABLES = (
    "kinetic",
    "potential",
    "contact_energy",
    "total",
    "broken_energy",
    "external_work",
    "boundary_work",
    "damping_work",
    "friction_work",
    "balance",
    "broken_bonds",
)
UNITS = {
    "kinetic": "J",
    "potential": "J",
    "contact_energy": "J",
    "total": "J",
    "broken_energy": "J",
    "external_work": "J",
    "boundary_work": "J",
    "damping_work": "J",
    "friction_work": "J",
    "balance": "J",
    "broken_bonds": "1",
}
