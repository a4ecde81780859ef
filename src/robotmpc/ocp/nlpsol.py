"""The one wrapper of CasADi's ``nlpsol``: solver options, construction and the status table.

``IpoptOptions.to_casadi`` and ``FatropOptions.to_casadi`` are the only places that spell
those solvers' option names; ``classify`` is the only table from a solver's return status
to robotmpc's ``SolveStatus`` and message; ``build_nlpsol`` turns a rejected option into a
``ConfigError``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from robotmpc._validation import positive_number
from robotmpc.errors import ConfigError
from robotmpc.ocp.results import SolveStatus

__all__ = [
    "FatropOptions",
    "IpoptOptions",
    "NlpOptions",
    "StageStructure",
    "build_nlpsol",
    "classify",
    "plain_stats",
]

# IPOPT's return statuses, classified.
IPOPT_STATUS = {
    "Solve_Succeeded": SolveStatus.SOLVED,
    "Solved_To_Acceptable_Level": SolveStatus.ACCEPTABLE,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": SolveStatus.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": SolveStatus.MAX_ITERATIONS,
}
STATUS_MESSAGES = {
    SolveStatus.SOLVED: "solved to tolerance",
    SolveStatus.ACCEPTABLE: "solved to the acceptable tolerance",
    SolveStatus.INFEASIBLE: "infeasible: no input sequence meets the constraints "
    "(for an exact terminal state: is tf above the minimum time?)",
    SolveStatus.MAX_ITERATIONS: "stopped at the iteration or time limit before converging",
}


RESTORATION_MESSAGE = "the solver failed in its restoration phase: the problem is probably infeasible"


def classify(stats: Mapping[str, Any], plugin: str = "ipopt") -> tuple[SolveStatus, str, str]:
    """(status, the solver's own status, message) from an nlpsol's ``stats()``.

    IPOPT's return statuses map by the table, and a failure in IPOPT's restoration phase
    counts as infeasible; fatrop is classified by ``success`` (its unified status named).
    """
    if plugin == "fatrop":
        solver_status = str(stats.get("unified_return_status", stats.get("return_status", "unknown")))
        status = SolveStatus.SOLVED if stats.get("success") else SolveStatus.FAILED
    else:
        solver_status = str(stats.get("return_status", "unknown"))
        status = IPOPT_STATUS.get(solver_status) or (
            SolveStatus.SOLVED if stats.get("success") else SolveStatus.FAILED
        )
    message = STATUS_MESSAGES.get(status, f"the solver failed ({solver_status})")
    if status is SolveStatus.FAILED and "Restoration" in solver_status:
        status, message = SolveStatus.INFEASIBLE, RESTORATION_MESSAGE
    return status, solver_status, message


def plain_stats(stats: Mapping[str, Any]) -> dict[str, Any]:
    """The statistics that are plain numbers, strings or booleans (JSON-ready)."""
    return {key: value for key, value in stats.items() if isinstance(value, (bool, int, float, str))}


def _check_integer(value: Any, name: str, lowest: int, highest: int | None) -> None:
    """An int (numpy integers too, not bool) in [lowest, highest]; ConfigError naming ``name``."""
    allowed = f">= {lowest}" if highest is None else f"in {lowest}..{highest}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"`{name}` must be an integer {allowed}, got {value!r}")
    if value < lowest or (highest is not None and value > highest):
        raise ConfigError(f"`{name}` must be an integer {allowed}, got {value}")


def _extra_key(extra: Mapping[str, Any]) -> tuple[tuple[str, str], ...]:
    """A hashable key of further solver options (values by their repr: lists are allowed)."""
    return tuple(sorted((str(key), repr(value)) for key, value in extra.items()))


@dataclass(frozen=True)
class IpoptOptions:
    """Options of IPOPT as robotmpc uses it.

    ``extra`` passes further IPOPT options by their IPOPT name (e.g. ``{"mu_init": 1e-2}``);
    CasADi rejects unknown names, and robotmpc reports that as a ``ConfigError``.
    """

    tol: float = 1e-8
    acceptable_tol: float = 1e-6
    max_iter: int = 3000
    max_wall_time_s: float | None = None
    print_level: int = 0
    linear_solver: str = "mumps"
    warm_start: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __hash__(self) -> int:
        # ``extra`` is a mapping; hash its items so that settings holding options can key caches.
        fields = (self.tol, self.acceptable_tol, self.max_iter, self.max_wall_time_s, self.print_level)
        return hash((*fields, self.linear_solver, self.warm_start, _extra_key(self.extra)))

    def __post_init__(self) -> None:
        for name in ("tol", "acceptable_tol"):
            object.__setattr__(self, name, positive_number(getattr(self, name), name))
        if self.max_wall_time_s is not None:
            object.__setattr__(
                self, "max_wall_time_s", positive_number(self.max_wall_time_s, "max_wall_time_s", unit="s")
            )
        _check_integer(self.max_iter, "max_iter", 0, None)
        _check_integer(self.print_level, "print_level", 0, 12)
        if not isinstance(self.linear_solver, str) or not self.linear_solver:
            raise ConfigError(f"IPOPT `linear_solver` must be a name, got {self.linear_solver!r}")
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"IPOPT `warm_start` must be a bool, got {self.warm_start!r}")
        if not isinstance(self.extra, Mapping):
            raise ConfigError(
                f"IPOPT `extra` must be a mapping of option names to values, got {self.extra!r}"
            )

    def to_casadi(self) -> dict[str, Any]:
        """The nlpsol option dictionary (the one place that spells IPOPT option names)."""
        ipopt: dict[str, Any] = {
            "tol": self.tol,
            "acceptable_tol": self.acceptable_tol,
            "max_iter": self.max_iter,
            "print_level": self.print_level,
            "linear_solver": self.linear_solver,
            "sb": "yes",
        }
        if self.max_wall_time_s is not None:
            ipopt["max_wall_time"] = float(self.max_wall_time_s)
        if self.warm_start:
            ipopt.update(
                warm_start_init_point="yes",
                warm_start_bound_push=1e-9,
                warm_start_mult_bound_push=1e-9,
                mu_init=1e-6,
            )
        ipopt.update(self.extra)
        return {"ipopt": ipopt, "print_time": self.print_level > 0, "error_on_fail": False}


@dataclass(frozen=True)
class FatropOptions:
    """Options of fatrop (CasADi's structure-exploiting interior-point solver).

    ``extra`` passes further fatrop options by name; CasADi rejects unknown names.
    """

    tol: float = 1e-8
    max_iter: int = 500
    print_level: int = 0
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __hash__(self) -> int:
        return hash((self.tol, self.max_iter, self.print_level, _extra_key(self.extra)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "tol", positive_number(self.tol, "tol"))
        _check_integer(self.max_iter, "max_iter", 1, None)
        _check_integer(self.print_level, "print_level", 0, None)
        if not isinstance(self.extra, Mapping):
            raise ConfigError(
                f"fatrop `extra` must be a mapping of option names to values, got {self.extra!r}"
            )

    def to_casadi(
        self, equality: list[bool] | None = None, stages: StageStructure | None = None
    ) -> dict[str, Any]:
        """The nlpsol option dictionary (the one place that spells fatrop option names);
        ``stages``: the NLP's stage structure given (fatrop's manual detection), else detected."""
        fatrop: dict[str, Any] = {"tol": self.tol, "max_iter": self.max_iter, "print_level": self.print_level}
        fatrop.update(self.extra)
        structure: dict[str, Any] = {"structure_detection": "auto"}
        if stages is not None:
            structure = {
                "structure_detection": "manual",
                "N": len(stages.nx) - 1,
                "nx": list(stages.nx),
                "nu": list(stages.nu),
                "ng": list(stages.ng),
            }
        return {
            **structure,
            "equality": equality or [],
            "fatrop": fatrop,
            "print_time": False,
            "error_on_fail": False,
        }


@dataclass(frozen=True)
class StageStructure:
    """An optimal-control NLP's stages for fatrop's manual structure: stage k = 0..N has
    ``nx[k]`` states, ``nu[k]`` inputs and ``ng[k]`` constraints besides its dynamics; w is
    [x_0, u_0, ..., x_N] and g, per stage, [x_{k+1} - F_k(x_k, u_k); the stage's other rows]."""

    nx: tuple[int, ...]
    nu: tuple[int, ...]
    ng: tuple[int, ...]


NlpOptions = IpoptOptions | FatropOptions


def build_nlpsol(
    name: str,
    nlp: Mapping[str, Any],
    options: NlpOptions,
    equality: list[bool] | None = None,
    stages: StageStructure | None = None,
) -> tuple[ca.Function, str]:
    """``nlpsol`` of ``nlp`` (keys x, p, f, g) with IPOPT or fatrop; returns (solver, plugin name).

    ``equality`` marks the rows of g that are equalities (fatrop's structure detection);
    ``stages`` gives fatrop the structure instead (g in its stage order). A rejected option is a ``ConfigError`` in the solver's own words.
    """
    if isinstance(options, FatropOptions):
        plugin, casadi_options = "fatrop", options.to_casadi(equality, stages)
    elif isinstance(options, IpoptOptions):
        plugin, casadi_options = "ipopt", options.to_casadi()
    else:
        raise ConfigError(
            f"solver options must be IpoptOptions or FatropOptions, got {type(options).__name__}"
        )
    try:
        return ca.nlpsol(name, plugin, dict(nlp), casadi_options), plugin
    except RuntimeError as exc:
        raise ConfigError(f"{plugin} rejected the solver options: {_first_line(exc)}") from None


def _first_line(exc: BaseException) -> str:
    """The solver's own words, without CasADi's source-file prefix."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = lines[-1] if lines else type(exc).__name__
    return re.sub(r"^.*?\.(?:cpp|hpp):\d+:\s*", "", text)
