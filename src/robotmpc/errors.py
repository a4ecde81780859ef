"""The exception tree of robotmpc.

Every error the library raises on purpose derives from one of Python's builtin
exceptions, so callers can catch either the specific class or the builtin one.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "InfeasibleProblemError",
    "OutputError",
    "RobotMpcError",
    "SolveFailedError",
]


class RobotMpcError(Exception):
    """Base class of every error raised on purpose by robotmpc."""


class ConfigError(RobotMpcError, ValueError):
    """A parameter, option or file is invalid; the message names the field."""


class OutputError(RobotMpcError, OSError):
    """Writing a result failed after the work ran (a full disk, a folder removed meanwhile);
    the command line exits 1, not 2: the input was good."""


class SolveFailedError(RobotMpcError, RuntimeError):
    """A solver ended without a usable solution.

    Attributes
    ----------
    status:
        robotmpc's classification of the outcome (a ``SolveStatus`` name).
    solver_status:
        The solver's own return status, for example IPOPT's ``"Maximum_Iterations_Exceeded"``.
    """

    def __init__(self, message: str, *, status: str, solver_status: str) -> None:
        super().__init__(message)
        self.status = status
        self.solver_status = solver_status


class InfeasibleProblemError(SolveFailedError):
    """The solver found the problem infeasible (e.g. an exact terminal state out of reach)."""
