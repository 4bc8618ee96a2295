"""Exceptions raised by colmap-linf.

Every error a user can cause (bad input, bad options, a solver that gives up)
is a :class:`ColmapLinfError`; the CLI turns it into one line on stderr and a
non-zero exit. Anything else is a bug.
"""


class ColmapLinfError(Exception):
    """Base class of all expected errors."""


class InputError(ColmapLinfError):
    """The input model (or an option) is unusable."""


class SolverError(ColmapLinfError):
    """A solver failed, was infeasible, or ran out of time."""

    def __init__(self, message: str, status=None):
        super().__init__(message)
        self.status = status
