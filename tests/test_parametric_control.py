"""Model parameters theta as parameters of the NLP: a controller on a ``ParametricModel``
plans, at any theta, what a controller built on the model with those values plans, and
changing theta rebuilds nothing."""

from __future__ import annotations

import numpy as np
import pytest

from robotmpc.control.arm_options import with_arm_sqp
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.models import load
from robotmpc.models.integrators import Collocation
from robotmpc.models.parametric import ParametricModel, TipPayload, TwoLinkCoefficients
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.problems import FixedTimeProblem, SoftTerminal
from robotmpc.ocp.solver import OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

MISMATCHED = arm_model(ArmParameters.mismatched())
TRUE = ArmParameters.benchmark()


def _controller(model, **options):
    settings = ShrinkingHorizonSettings(model=model, terminal=SoftTerminal(1e7), **options)
    return ShrinkingHorizonMpc(with_arm_sqp(settings))


@pytest.fixture(scope="module")
def two_link_controllers():
    adapted = ParametricModel(MISMATCHED, TwoLinkCoefficients(("b1", "b2")), input_offset=True)
    with_true_b = arm_model(MISMATCHED.params.scaled(b1=TRUE.b1 / 180.0, b2=TRUE.b2 / 45.0))
    return _controller(adapted), _controller(MISMATCHED), _controller(with_true_b)


def test_at_the_nominal_theta_the_plan_is_the_plain_models(two_link_controllers):
    adapted, plain, _ = two_link_controllers
    x0 = np.array(MISMATCHED.default_start)
    ours, _, _ = adapted.plan(0, x0, None)
    theirs, _, _ = plain.plan(0, x0, None)
    assert ours.success and theirs.success
    np.testing.assert_allclose(ours.u, theirs.u, atol=1e-8)


def test_at_another_theta_the_plan_is_that_models_and_nothing_is_rebuilt(two_link_controllers):
    adapted, _, true_b = two_link_controllers
    x0 = np.array(MISMATCHED.default_start)
    adapted.plan(0, x0, None)
    engine = adapted._engine(False)
    built = engine.build_time_s
    theta = np.array([TRUE.b1, TRUE.b2, 0.0, 0.0])
    ours, _, _ = adapted.plan(0, x0, None, theta)
    theirs, _, _ = true_b.plan(0, x0, None)
    np.testing.assert_allclose(ours.u, theirs.u, atol=1e-7)
    assert adapted._engine(False) is engine and engine.build_time_s == built
    # With an input offset: the plan of the model with that offset built in.
    offset = np.array([TRUE.b1, TRUE.b2, 3.0, -2.0])
    ours, _, _ = adapted.plan(0, x0, None, offset)
    built_in, _, _ = _controller(adapted.settings.model.with_nominal(offset)).plan(0, x0, None)
    assert ours.success and built_in.success
    np.testing.assert_allclose(ours.u, built_in.u, atol=1e-7)
    assert np.abs(ours.u - theirs.u).max() > 0.1  # and the offset does change the plan


def test_ipopt_on_collocation_takes_theta_too():
    problem = FixedTimeProblem(
        model=ParametricModel(MISMATCHED, TwoLinkCoefficients(("b1",))),
        tf=3.0,
        N=30,
        terminal=SoftTerminal(1e7),
    )
    reference = FixedTimeProblem(
        model=arm_model(MISMATCHED.params.scaled(b1=TRUE.b1 / 180.0)),
        tf=3.0,
        N=30,
        terminal=SoftTerminal(1e7),
    )
    transcription = MultipleShooting(Collocation())
    ours = OcpSolver(problem, transcription).solve(theta=[TRUE.b1])
    theirs = OcpSolver(reference, transcription).solve()
    assert ours.success and theirs.success
    np.testing.assert_allclose(ours.u, theirs.u, atol=1e-6)
    # Two NLPs, each solved by IPOPT to tol = 1e-8: their optima agree to that, not to rounding.
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-6)


def test_a_urdf_arm_with_a_payload_parameter_plans_as_the_arm_carrying_it():
    arm = load("double_pendulum")
    target = (0.6, -0.4, 0.0, 0.0)
    options = dict(tf=1.0, h=0.05, delta=0.05, R=1.0, x_target=target)
    adapted = _controller(ParametricModel(arm, TipPayload()), **options)
    carrying = _controller(arm.with_payload(0.3, (0.0, 0.0, 0.05)), **options)
    x0 = np.array(arm.default_start)
    ours, _, _ = adapted.plan(0, x0, None, np.array([0.3, 0.0, 0.0, 0.05]))
    theirs, _, _ = carrying.plan(0, x0, None)
    assert ours.success and theirs.success
    # Two models' plans, each solved to the SQP's tolerances: they agree to those (seen: 8e-7
    # apart with the libraries at -O0, under 1e-7 at -O2), not to rounding.
    np.testing.assert_allclose(ours.u, theirs.u, atol=1e-5)


def test_a_wrong_theta_is_refused_by_name(two_link_controllers):
    adapted, plain, _ = two_link_controllers
    x0 = np.array(MISMATCHED.default_start)
    from robotmpc.errors import ConfigError

    with pytest.raises(ConfigError, match="must have 4 entries"):
        adapted.plan(0, x0, None, np.array([1.0]))
    with pytest.raises(ConfigError, match="entry `b1` must be finite in"):
        adapted.plan(0, x0, None, np.array([-1.0, 45.0, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="has no parameters"):
        plain.plan(0, x0, None, np.array([1.0]))
