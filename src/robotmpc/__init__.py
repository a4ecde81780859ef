"""robotmpc: optimal control and nonlinear MPC of robot arms."""

from robotmpc.closed_loop import (
    ClosedLoopResult,
    ClosedLoopScenario,
    EstimatorKind,
    ShrinkingHorizonMpc,
    ShrinkingHorizonSettings,
    TerminalWeightSchedule,
    run_scenario,
    simulate_closed_loop,
)
from robotmpc.errors import ConfigError, InfeasibleProblemError, RobotMpcError, SolveFailedError
from robotmpc.estimators import ExtendedKalmanFilter, MeasuredState, Sensor
from robotmpc.integrators import RK4, Collocation, ExplicitEuler, Heun, Integrator
from robotmpc.model import ArmModel, ArmParameters, arm_model, forward_dynamics
from robotmpc.plant import InputHold, Plant, TorqueDisturbance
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
from robotmpc.stability import TerminalDesign, design_terminal, linearize
from robotmpc.transcription import MultipleShooting

__version__ = "0.1.0"

__all__ = [
    "RK4",
    "ArmModel",
    "ArmParameters",
    "Bounds",
    "ClosedLoopResult",
    "ClosedLoopScenario",
    "Collocation",
    "ConfigError",
    "EllipsoidalTerminalSet",
    "EstimatorKind",
    "ExactTerminal",
    "ExplicitEuler",
    "ExtendedKalmanFilter",
    "FixedTimeProblem",
    "GuidingConstraints",
    "Heun",
    "InfeasibleProblemError",
    "InitialGuess",
    "InputHold",
    "Integrator",
    "IpoptOptions",
    "JointOrder",
    "MeasuredState",
    "MinimumTimeProblem",
    "MultipleShooting",
    "OcpResult",
    "OcpSolver",
    "Plant",
    "RobotMpcError",
    "Sensor",
    "ShrinkingHorizonMpc",
    "ShrinkingHorizonSettings",
    "SoftTerminal",
    "SolveFailedError",
    "SolveStatus",
    "TerminalDesign",
    "TerminalWeightSchedule",
    "TorqueDisturbance",
    "arm_model",
    "design_terminal",
    "forward_dynamics",
    "linearize",
    "run_scenario",
    "simulate_closed_loop",
]
