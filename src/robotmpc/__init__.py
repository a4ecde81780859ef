"""robotmpc: optimal control and nonlinear MPC of robot arms (and of any model).

The package is layered; a module imports only from its own layer or a lower one, never in a
circle (``tests/test_layers.py`` walks the imports)::

    cli/          the command line: parses, calls the library, prints        (top)
    reports/      figures, animations, the HTML report and the main job
    experiments/  scenarios, studies, bench, the report's reproductions
    control/      settings, backends, shrinking and receding horizon, RTI,
                  terminal ingredients, plant (and the MuJoCo plant with the report's
                  Table 1 effects), estimators (and the EKF of offset-free and adaptive
                  NMPC: adaptation), the one loop driver
    ocp/          problems (path constraints; obstacles), one transcription, results,
                  solvers (nlpsol, SQP with and without path constraints, codegen)
    models/       the Model protocol, TwoLinkArm, OdeModel, models with parameters
                  (parametric), bounds, integrators; arms/: any URDF or MJCF arm (RNEA,
                  CRBA, ABA in CasADi), RobotArm; geometry/: obstacles, link shapes,
                  signed distances
    errors, _validation, _random, _cache, _files, _format, _export          (base)

This module re-exports the public names of every layer.
"""

from importlib import metadata as _metadata

from robotmpc.control.adaptation import AugmentedKalmanFilter
from robotmpc.control.estimators import ExtendedKalmanFilter, MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult, simulate_closed_loop
from robotmpc.control.plant import InputHold, Plant, TorqueDisturbance
from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.control.terminal import TerminalDesign, design_terminal, linearize
from robotmpc.errors import ConfigError, InfeasibleProblemError, RobotMpcError, SolveFailedError
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.models import Bounds, Model, OdeModel, TwoLinkArm, Variables, load
from robotmpc.models.integrators import RK4, Collocation, ExplicitEuler, Heun, Integrator
from robotmpc.models.parametric import InputOffset, ParametricModel, TipPayload, TwoLinkCoefficients
from robotmpc.models.two_link import ArmModel, ArmParameters, arm_model, forward_dynamics, joint_order
from robotmpc.ocp.problems import (
    EllipsoidalTerminalSet,
    ExactTerminal,
    FixedTimeProblem,
    GuidingConstraints,
    JointOrder,
    MinimumTimeProblem,
    SoftTerminal,
    StateConstraint,
)
from robotmpc.ocp.results import OcpResult, SolveStatus
from robotmpc.ocp.solver import InitialGuess, IpoptOptions, OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

try:
    __version__ = _metadata.version("robotmpc")  # pyproject.toml is the one place that says it
except _metadata.PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "unknown"

__all__ = [
    "RK4",
    "ArmModel",
    "ArmParameters",
    "AugmentedKalmanFilter",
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
    "InputOffset",
    "Integrator",
    "IpoptOptions",
    "JointOrder",
    "MeasuredState",
    "MinimumTimeProblem",
    "Model",
    "MultipleShooting",
    "OcpResult",
    "OcpSolver",
    "OdeModel",
    "ParametricModel",
    "Plant",
    "RobotMpcError",
    "Sensor",
    "ShrinkingHorizonMpc",
    "ShrinkingHorizonSettings",
    "SoftTerminal",
    "SolveFailedError",
    "SolveStatus",
    "StateConstraint",
    "TerminalDesign",
    "TerminalWeightSchedule",
    "TipPayload",
    "TorqueDisturbance",
    "TwoLinkArm",
    "TwoLinkCoefficients",
    "Variables",
    "arm_model",
    "design_terminal",
    "forward_dynamics",
    "joint_order",
    "linearize",
    "load",
    "run_scenario",
    "simulate_closed_loop",
]
