"""Compiled kernels: bond forces with breaking, contact, the leapfrog update, fragments.

No MPI and no Python objects in here: plain arrays in, plain arrays out.
Particles ``0..n_owned-1`` are owned, the rest are ghosts (positions only).
Every name below is importable from ``pmpar.kernels`` itself; the modules
hold them by concept:

==================================  ====================================================
module                              what it holds
==================================  ====================================================
:mod:`~pmpar.kernels.state`         bond slot states (``NO_BOND``, ``INTACT``,
                                    ``BROKEN``, ``BROKEN_NOW``, ``WRAP``), ``_bonded``,
                                    :func:`take_broken_now` and :func:`break_events`
                                    (the break log)
:mod:`~pmpar.kernels.laws`          the law table's columns and one bond's force,
                                    potential and breaking energy (Eqs. 1, 15, the
                                    softening law): ``_ipow``, ``_pow_neg``,
                                    ``_force``, ``_phi``, ``_fail_energy``
:mod:`~pmpar.kernels.separation`    ``x_i - x_j`` with the nearest image along
                                    periodic axes (``_sep``, ``_sep_into``,
                                    ``_wrap``, ``_half``)
:mod:`~pmpar.kernels.bonds`         the bond-force kernels: :func:`bond_forces_push`,
                                    :func:`bond_forces_pull` (the factory
                                    ``_make_bond_kernels``), :func:`wrap_bond_forces`,
                                    :func:`wrap_rows`; the order of the sum
:mod:`~pmpar.kernels.runs`          the vectorised push: :func:`bond_runs` (runs of
                                    rows cut at a rebuild), the run loops
                                    (``_make_run_kernels``), their buffers
:mod:`~pmpar.kernels.plan`          the rebuild's set-up of the bond kernels
                                    (:func:`bond_plan`, :func:`rows_pulling_below`,
                                    :func:`hold_rows`) and the order checks
                                    (:func:`check_slot_order`, :func:`unsorted_rows`)
:mod:`~pmpar.kernels.leapfrog`      :func:`leapfrog` (Eqs. 16-18), ``_advance``,
                                    the rebuild check (:func:`set_reference`,
                                    :func:`max_displacement2`; a refresh's
                                    :func:`displaced_rows`, :func:`reset_reference`),
                                    :func:`gather_rows`
:mod:`~pmpar.kernels.contact`       Verlet lists (:func:`contact_candidates`),
                                    :func:`contact_forces` (each pair once where
                                    :func:`contact_push_plan` allows), the pairs it
                                    leaves to the bond kernels (:func:`force_lists`,
                                    :func:`pairs_in_slots`),
                                    :func:`merged_contact_lists`, a refresh's
                                    :func:`refresh_pairs`
:mod:`~pmpar.kernels.graph`         fragments: :func:`local_components` (union-find),
                                    :func:`min_label_per_root`
:mod:`~pmpar.kernels.rng`           counter-based random numbers (:func:`uniform`)
==================================  ====================================================

Determinism: the force on a particle is a sum over its bonds in a fixed
order (backward bonds by increasing partner id, then forward bonds in slot
order; see the comment above ``_make_bond_kernels`` in
:mod:`pmpar.kernels.bonds`), of terms computed from the two endpoint
positions only, and ``x_i - x_j`` is exactly ``-(x_j - x_i)`` in IEEE
arithmetic, so both endpoints of a bond compute the bitwise-same length and
take the same breaking decision — on whichever rank each of them lives.
Reductions (energies, counts) count a bond once, at its endpoint with the
smaller global id.

A broken bond's pair is in contact in the bond kernels, in its slot's place
in that order (``F = k (d_c - r)`` where closer than the contact distance).
The other contacts follow the bonds: each row's partners in increasing
global id, a pair computed once at its smaller-id end where neither end has
a ghost partner, and at each end otherwise (:func:`contact_forces`).

Helpers called inside a loop take scalars or tuples, never arrays: numba
increfs and decrefs every array a (inlined or not) helper is passed,
atomically, at every call, and that cost more than the arithmetic
(binning the candidate search 20 of 54 ms; the blast's line index 40 % of
its step; the fused leapfrog of the scalar rows).

numba resolves a compiled function's globals in the module that defines it,
so each module imports what its kernels call (inlined helpers included).
The on-disk cache is keyed by all of the package's sources
(:mod:`pmpar._jitcache`): an edit in one module recompiles the kernels of
the others that inline it.
"""

from __future__ import annotations

from .bonds import (
    _BOND_KERNELS,
    bond_forces_pull,
    bond_forces_push,
    wrap_bond_forces,
    wrap_rows,
)
from .contact import (
    contact_candidates,
    contact_forces,
    contact_push_plan,
    force_lists,
    merge_pairs,
    merged_contact_lists,
    pairs_in_slots,
    refresh_pairs,
)
from .graph import local_components, min_label_per_root
from .laws import (
    _EBC,
    _EBT,
    _G,
    _H,
    _KIND,
    _P,
    _PHI0,
    _Q,
    _R0,
    _RC,
    _RP,
    _RT,
    _S0,
    IPOW_MAX,
    _fail_energy,
    _force,
    _ipow,
    _phi,
    _pow_neg,
)
from .leapfrog import (
    displaced_rows,
    gather_rows,
    leapfrog,
    max_displacement2,
    reset_reference,
    set_reference,
)
from .plan import (
    bond_plan,
    check_slot_order,
    hold_rows,
    rows_pulling_below,
    slot_classes,
    unsorted_rows,
)
from .rng import uniform
from .runs import _SCRATCH, _TERMS, RUN_MAX, RUN_MIN_2D, RUN_MIN_3D, bond_runs, refresh_spans
from .separation import _half, _sep, _sep_into, _wrap
from .state import BROKEN, BROKEN_NOW, INTACT, NO_BOND, WRAP, break_events, take_broken_now

__all__ = [
    # bond states (state)
    "NO_BOND",
    "INTACT",
    "BROKEN",
    "BROKEN_NOW",
    "WRAP",
    "take_broken_now",
    "break_events",
    # bond forces (bonds, runs, plan)
    "bond_forces_pull",
    "bond_forces_push",
    "wrap_bond_forces",
    "wrap_rows",
    "bond_runs",
    "RUN_MAX",
    "RUN_MIN_2D",
    "RUN_MIN_3D",
    "bond_plan",
    "rows_pulling_below",
    "hold_rows",
    "check_slot_order",
    "unsorted_rows",
    "slot_classes",
    "refresh_spans",
    # leapfrog and the rebuild check
    "leapfrog",
    "set_reference",
    "max_displacement2",
    "displaced_rows",
    "reset_reference",
    "gather_rows",
    # contact
    "contact_candidates",
    "contact_forces",
    "contact_push_plan",
    "force_lists",
    "pairs_in_slots",
    "merge_pairs",
    "merged_contact_lists",
    "refresh_pairs",
    # fragments
    "local_components",
    "min_label_per_root",
    # random numbers
    "uniform",
    # the law table (laws): its columns, Eq. 1's exponent bound, one bond's terms
    "IPOW_MAX",
    "_KIND",
    "_R0",
    "_S0",
    "_G",
    "_H",
    "_P",
    "_Q",
    "_RT",
    "_RC",
    "_PHI0",
    "_EBT",
    "_EBC",
    "_RP",
    "_ipow",
    "_pow_neg",
    "_force",
    "_phi",
    "_fail_energy",
    # used by pmpar.stability, pmpar.friction, tests and scaling/profile_step.py
    "_sep",
    "_sep_into",
    "_wrap",
    "_half",
    "_BOND_KERNELS",
    "_TERMS",
    "_SCRATCH",
]
