"""robotmpc: optimal control and nonlinear MPC of robot arms."""

from robotmpc.control.estimators import ExtendedKalmanFilter, MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult, simulate_closed_loop
from robotmpc.control.plant import InputHold, Plant, TorqueDisturbance
from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.control.terminal import TerminalDesign, design_terminal, linearize
from robotmpc.errors import ConfigError, InfeasibleProblemError, RobotMpcError, SolveFailedError
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.models.integrators import RK4, Collocation, ExplicitEuler, Heun, Integrator
from robotmpc.models.two_link import ArmModel, ArmParameters, arm_model, forward_dynamics
from robotmpc.ocp.problems import (
    Bounds,
    EllipsoidalTerminalSet,
    ExactTerminal,
    FixedTimeProblem,
    GuidingConstraints,
    JointOrder,
    MinimumTimeProblem,
    SoftTerminal,
)
from robotmpc.ocp.results import OcpResult, SolveStatus
from robotmpc.ocp.solver import InitialGuess, IpoptOptions, OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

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
