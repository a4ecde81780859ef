"""Models: the protocol every layer above uses, and its implementations.

- ``base``: the ``Model`` protocol (nx, nu, ode, names, units, bounds, equilibrium input);
- ``bounds``: box bounds on states and inputs;
- ``two_link``: the report's eight-parameter two-link arm (``TwoLinkArm``, ``ArmParameters``);
- ``ode``: ``OdeModel``, any user ODE given as a CasADi function or expression;
- ``integrators``: one-interval integration schemes (strategies);
- ``arms``: real arms from URDF or MJCF files (``RobotArm``, the example-robot-data catalogue);
- ``loading``: ``load(spec)``, a model from a name, a parameter file, an arm or ``module:callable``.
"""

from robotmpc.models.base import Model, Variables
from robotmpc.models.bounds import Bounds
from robotmpc.models.loading import load
from robotmpc.models.ode import OdeModel
from robotmpc.models.two_link import ArmParameters, TwoLinkArm, arm_model, as_model

__all__ = [
    "ArmParameters",
    "Bounds",
    "Model",
    "OdeModel",
    "TwoLinkArm",
    "Variables",
    "arm_model",
    "as_model",
    "load",
]
