"""robotmpc: optimal control and nonlinear MPC of robot arms."""

from robotmpc.errors import ConfigError, InfeasibleProblemError, RobotMpcError, SolveFailedError
from robotmpc.integrators import RK4, Collocation, ExplicitEuler, Heun, Integrator
from robotmpc.model import ArmModel, ArmParameters, arm_model, forward_dynamics
from robotmpc.problems import (
    Bounds,
    EllipsoidalTerminalSet,
    ExactTerminal,
    FixedTimeProblem,
    GuidingConstraints,
    JointOrder,
    MinimumTimeProblem,
    SoftTerminal,
)
from robotmpc.results import OcpResult, SolveStatus
from robotmpc.solver import InitialGuess, IpoptOptions, OcpSolver
from robotmpc.transcription import MultipleShooting

__version__ = "0.1.0"

__all__ = [
    "RK4",
    "ArmModel",
    "ArmParameters",
    "Bounds",
    "Collocation",
    "ConfigError",
    "EllipsoidalTerminalSet",
    "ExactTerminal",
    "ExplicitEuler",
    "FixedTimeProblem",
    "GuidingConstraints",
    "Heun",
    "InfeasibleProblemError",
    "InitialGuess",
    "Integrator",
    "IpoptOptions",
    "JointOrder",
    "MinimumTimeProblem",
    "MultipleShooting",
    "OcpResult",
    "OcpSolver",
    "RobotMpcError",
    "SoftTerminal",
    "SolveFailedError",
    "SolveStatus",
    "arm_model",
    "forward_dynamics",
]
