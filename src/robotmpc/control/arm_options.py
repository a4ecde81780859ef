"""The compiled SQP's options for a many-joint arm (``RobotArm``), shared by ``robotmpc mpc``
and ``robotmpc bench``.

``arm_sqp_options(integrator)`` are the SQP options measured on the Panda; ``with_arm_sqp``
gives a shrinking-horizon controller's settings those options when its model is a
``RobotArm`` and its default backend is the compiled SQP (any other settings unchanged).
"""

from __future__ import annotations

from dataclasses import replace

from robotmpc.control.backends import PinnedIpopt, PinnedSqp
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.integrators import Integrator
from robotmpc.models.parametric import ParametricModel
from robotmpc.ocp.codegen import CompileLevel
from robotmpc.ocp.sqp import ChainedJacobian, GaussNewton, InverseDynamicsDerivatives, SqpOptions

__all__ = ["arm_sqp_options", "with_arm_sqp"]


def arm_sqp_options(integrator: Integrator) -> SqpOptions:
    """The SQP options for a many-joint arm, measured on the Panda (``robotmpc bench --model
    panda``): Gauss-Newton steps (the exact Hessian of one RK4 step is 1.1 million SX
    instructions), the Jacobian chained over ``integrator``'s stages with the ODE's Jacobian
    from the inverse dynamics (16,821 instructions against 45,877 for differentiating the
    ABA), up to 8 steps on each factorisation (the linear convergence of Gauss-Newton costs
    3 to 5 iterations per step under the payload mismatch: a step on a stored factorisation
    costs a third of a linearisation), each solve starting on the last factorisation
    (``frozen_start``: in the bench's loop one linearisation per run, 0.68 against 0.94 ms a
    step in one profile), up to 20 iterations, cold problems by SQP first (``cold_start``:
    the bench's cold first step 6.5 ms, 10 iterations, against IPOPT's 0.6 s; up to 50
    iterations, as an active obstacle needs 30), compiled at
    -O2 for this processor whatever the source size (``CompileLevel.O2_NATIVE``)."""
    linearization = GaussNewton(ChainedJacobian(integrator, InverseDynamicsDerivatives()))
    return SqpOptions(
        linearization=linearization,
        optimize=CompileLevel.O2_NATIVE,
        frozen_steps=8,
        max_iter=20,
        cold_start=True,
        cold_max_iter=50,
    )


def with_arm_sqp(settings: ShrinkingHorizonSettings) -> ShrinkingHorizonSettings:
    """``settings`` with the compiled SQP on ``arm_sqp_options(settings.integrator)`` (IPOPT
    on the pinned NLP with ``settings.ipopt`` for cold starts and when it does not converge)
    when the model is a ``RobotArm`` (or a ``ParametricModel`` of one), no backend is set and the default backend is the
    compiled SQP (soft terminal, no guide, explicit integrator); else ``settings`` as given."""
    model = settings.model
    arm = model.base if isinstance(model, ParametricModel) else model
    if not isinstance(arm, RobotArm) or settings.backend is not None:
        return settings
    if not isinstance(settings.resolved_backend(), PinnedSqp):
        return settings
    backend = PinnedSqp(sqp=arm_sqp_options(settings.integrator), ipopt=PinnedIpopt(cold=settings.ipopt))
    return replace(settings, backend=backend)
