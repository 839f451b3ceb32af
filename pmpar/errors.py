"""Errors a user can act on.

Every error raised for bad input is a :class:`PmparError` whose message is
one line that names the offending key (or file) and says what is wrong with
it. The command-line front end prints that line and exits with status 2; it
never shows a traceback for these.
"""

from __future__ import annotations


class PmparError(Exception):
    """Base class of user-facing errors (bad input, impossible request).

    ``collective`` errors are raised identically on every rank (deck checks,
    checks after an ``Allreduce``): rank 0 alone prints them. Others (a disk
    that fills up under one rank) are printed by the rank that met them.
    """

    exit_status = 2
    collective = True


class DeckError(PmparError):
    """The input deck is malformed or inconsistent.

    Parameters
    ----------
    key : str
        Dotted path of the offending key, e.g. ``"material[1].density"``.
    problem : str
        What is wrong, e.g. ``"must be > 0, got -3.0"``.
    """

    def __init__(self, key: str, problem: str):
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)


class CalibrationError(PmparError):
    """A calibration request that has no solution or bad arguments."""


class StabilityError(PmparError):
    """An explicit time step above the stability limit of the lattice."""


class RunError(PmparError):
    """A run that cannot start or go on (e.g. too many ranks for the body)."""


class OutputError(RunError):
    """Writing results failed on this rank (full disk, vanished directory, ...)."""

    collective = False


class RestartError(PmparError):
    """A restart file that is missing, foreign, or does not match the deck."""
