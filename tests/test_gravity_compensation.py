"""A gravity-compensated arm (RobotArm.gravity_compensated): the robot adds g(q) of its own
chain to every command; a payload it is not told of stays uncompensated. Checked against the
raw-torque arm, by differentiation, and in MuJoCo (gravcomp) against the ODE plant."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from robotmpc.control.effects import Payload, PlantEffects
from robotmpc.control.plant import Plant
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.parametric import ParametricModel, TipPayload

LOAD_COM = (0.0, 0.0, 0.05)


@pytest.fixture(scope="module")
def arms():
    raw = load("panda")
    return raw, raw.gravity_compensated()


def _jacobian(model, x, u):
    xs, us = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    return np.asarray(ca.Function("J", [xs, us], [ca.jacobian(model.ode(xs, us), ca.vertcat(xs, us))])(x, u))


def test_the_input_is_the_torque_on_top_of_the_robots_own_gravity(arms):
    raw, compensated = arms
    rng = np.random.default_rng(4)
    for _ in range(10):
        x, u = 0.5 * rng.standard_normal(14), rng.standard_normal(7)
        g = np.asarray(raw.gravity(x[:7])).ravel()
        np.testing.assert_allclose(
            compensated.state_derivative(x, u), raw.state_derivative(x, u + g), atol=1e-10
        )
        ddq = compensated.state_derivative(x, u)[7:]
        np.testing.assert_allclose(np.asarray(compensated.inverse(x, ddq)).ravel(), u, atol=1e-10)
    q = np.array(raw.home)
    assert np.abs(compensated.equilibrium_input(np.r_[q, np.zeros(7)])).max() == 0.0
    assert compensated.gravity_compensated() is compensated


def test_an_untold_payload_stays_uncompensated(arms):
    raw, compensated = arms
    carried, carried_raw = compensated.with_payload(1.0, LOAD_COM), raw.with_payload(1.0, LOAD_COM)
    assert carried.compensation == raw.chain
    rng = np.random.default_rng(5)
    x, u = 0.5 * rng.standard_normal(14), rng.standard_normal(7)
    g_nominal = np.asarray(raw.gravity(x[:7])).ravel()
    np.testing.assert_allclose(
        carried.state_derivative(x, u), carried_raw.state_derivative(x, u + g_nominal), atol=1e-10
    )
    # At rest the payload's own weight must be held.
    rest = np.r_[x[:7], np.zeros(7)]
    expected = np.asarray(carried_raw.gravity(x[:7])).ravel() - g_nominal
    np.testing.assert_allclose(carried.equilibrium_input(rest), expected, atol=1e-10)
    _, jac = carried.ode_jacobian(x, u)
    np.testing.assert_allclose(np.asarray(jac), _jacobian(carried, x, u), atol=1e-8)
    adapted = ParametricModel(compensated, TipPayload())
    np.testing.assert_allclose(
        adapted.state_derivative_p(x, u, [1.0, *LOAD_COM]), carried.state_derivative(x, u), atol=1e-10
    )


def test_mujoco_compensates_the_arm_and_not_the_payload(arms):
    pytest.importorskip("mujoco")
    from robotmpc.control.mujoco_plant import MujocoPlant

    _, compensated = arms
    rng = np.random.default_rng(6)
    u = 0.2 * rng.standard_normal((10, 7))
    x0 = np.r_[np.array(compensated.home), np.zeros(7)]
    for effects, ode in (
        (PlantEffects(), compensated),
        (PlantEffects(payload=Payload(1.0, com=LOAD_COM)), compensated.with_payload(1.0, LOAD_COM)),
    ):
        ours = MujocoPlant(compensated, effects=effects).simulate(x0, u, 0.05).x
        reference = Plant(ode).simulate(x0, u, 0.05).x
        assert np.abs(reference[-1] - x0).max() > 0.1  # it moves
        np.testing.assert_allclose(ours, reference, atol=2e-6)
    with pytest.raises(ConfigError, match=r"carries a payload as `effects\.payload`"):
        MujocoPlant(compensated.with_payload(1.0))
