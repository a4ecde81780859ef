"""Parametric models (robotmpc.models.parametric) against the models they stand for."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.parametric import (
    ParametricModel,
    TipPayload,
    TwoLinkCoefficients,
    model_parameters,
    parameter_vector,
    parametric_ode,
)
from robotmpc.models.two_link import ArmParameters, arm_model


@pytest.fixture(scope="module")
def panda():
    return load("panda")


def _ad_jacobian(model, x, u, theta):
    xs, us = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    jac = ca.jacobian(model.ode_p(xs, us, ca.DM(theta)), ca.vertcat(xs, us))
    return np.asarray(ca.Function("J", [xs, us], [jac])(x, u), dtype=float)


def test_two_link_coefficients_and_offset_equal_the_arm_with_those_values():
    base = arm_model(ArmParameters.mismatched())
    model = ParametricModel(base, TwoLinkCoefficients(("b1", "g2")), input_offset=True)
    assert model.parameters.names == ("b1", "g2", "d:u1", "d:u2")
    assert model.parameters.nominal == (base.params.b1, base.params.g2, 0.0, 0.0)
    rng = np.random.default_rng(1)
    true = ArmParameters.benchmark()
    for _ in range(20):
        x, u, d = rng.standard_normal(4), rng.standard_normal(2), rng.standard_normal(2)
        theta = [true.b1, true.g2, *d]
        expected = arm_model(base.params.scaled(b1=true.b1 / base.params.b1, g2=true.g2 / base.params.g2))
        np.testing.assert_allclose(
            model.state_derivative_p(x, u, theta), expected.state_derivative(x, u + d), rtol=1e-12, atol=1e-12
        )
    # At the nominal theta the model is its base.
    x, u = rng.standard_normal(4), rng.standard_normal(2)
    np.testing.assert_allclose(model.state_derivative(x, u), base.state_derivative(x, u), rtol=1e-14)


def test_tip_payload_equals_the_arm_carrying_it_and_its_jacobian_is_right(panda):
    model = ParametricModel(panda, TipPayload())
    rng = np.random.default_rng(2)
    for _ in range(5):
        x, u = 0.4 * rng.standard_normal(14), 5 * rng.standard_normal(7)
        mass, com = rng.uniform(0.1, 2.0), 0.1 * rng.standard_normal(3)
        theta = [mass, *com]
        carried = panda.with_payload(mass, com)
        got = model.state_derivative_p(x, u, theta)
        np.testing.assert_allclose(got, carried.state_derivative(x, u), rtol=1e-9, atol=1e-9)
        xdot, jac = model.ode_jacobian_p(x, u, theta)
        np.testing.assert_allclose(np.asarray(xdot).ravel(), got, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(np.asarray(jac), _ad_jacobian(model, x, u, theta), rtol=1e-8, atol=1e-8)
    # Nominal 0 kg: the arm itself.
    x, u = 0.4 * rng.standard_normal(14), rng.standard_normal(7)
    np.testing.assert_allclose(
        model.state_derivative(x, u), panda.state_derivative(x, u), rtol=1e-12, atol=1e-12
    )


def test_input_offset_on_an_arm_uses_its_jacobian(panda):
    model = ParametricModel(panda, input_offset=True)
    rng = np.random.default_rng(3)
    x, u, d = 0.3 * rng.standard_normal(14), rng.standard_normal(7), rng.standard_normal(7)
    _, jac = model.ode_jacobian_p(x, u, d)
    np.testing.assert_allclose(np.asarray(jac), _ad_jacobian(model, x, u, d), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(
        model.state_derivative_p(x, u, d), panda.state_derivative(x, u + d), rtol=1e-12
    )


def test_plain_models_have_no_parameters():
    base = arm_model(ArmParameters.benchmark())
    assert model_parameters(base).size == 0
    f = parametric_ode(base)
    x, u = np.ones(4), np.ones(2)
    np.testing.assert_allclose(np.asarray(f(x, u, ca.DM.zeros(0, 1))).ravel(), base.state_derivative(x, u))
    with pytest.raises(ConfigError, match="no parameters"):
        parameter_vector(base, [1.0])


def test_bad_parameters_are_refused_by_name(panda):
    base = arm_model(ArmParameters.benchmark())
    with pytest.raises(ConfigError, match="distinct names of b1"):
        TwoLinkCoefficients(("b9",))
    with pytest.raises(ConfigError, match="needs the two-link arm"):
        ParametricModel(panda, TwoLinkCoefficients())
    with pytest.raises(ConfigError, match="needs a URDF or MJCF arm"):
        ParametricModel(base, TipPayload())
    with pytest.raises(ConfigError, match="needs `adapted` parameters or `input_offset`"):
        ParametricModel(base)
    model = ParametricModel(panda, TipPayload())
    with pytest.raises(ConfigError, match=r"`theta` entry `payload mass` must be finite in \[0, inf\]"):
        model.parameters.vector([-1.0, 0, 0, 0])
    with pytest.raises(ConfigError, match="must have 4 entries"):
        model.parameters.vector([1.0])
    assert model.with_nominal([1.0, 0, 0, 0.1]).parameters.nominal == (1.0, 0.0, 0.0, 0.1)
