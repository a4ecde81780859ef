"""How the SQP engine linearises one shooting stage: strategy records of ``SqpOptions``.

A stage maps (x_k, u_k) to F(x_k, u_k), the state after one interval. The engine needs F,
its Jacobian J = dF/dz (z = [x, u]), the Hessian of lambda' F (for the exact Hessian of the
Lagrangian) and J' lambda. How these are computed decides the cost of an SQP iteration on
a many-joint arm (the Panda, RK4, h = 0.05 s, one stage in SX instructions):

- ``ExactHessian()`` (the default): F flattened into one SX expression, its Jacobian and the
  Hessian of lambda' F by CasADi's symbolic differentiation (14,496 + 339,787 + about
  1.1 million for the Hessian). Exact Newton steps: the two-link arm's choice.
- ``GaussNewton(FlatJacobian())``: the same Jacobian, no Hessian of the dynamics: the QP's
  Hessian is the cost's (convex for R > 0, quadratic cost: exact up to the dynamics' curvature).
- ``GaussNewton(ChainedJacobian(integrator, InverseDynamicsDerivatives()))``: J by the chain
  rule over the integrator's stages, as the integrator applied to the variational equation
  dS/dt = df/dx S + [0, df/du] (exact for an explicit Runge-Kutta method: the derivative of
  the discrete map), with the ODE and its Jacobian one SX function called from an MX graph;
  that Jacobian from the model's inverse dynamics (``ode_jacobian`` of an arm: 16,821 for the
  Panda) or, with ``AutomaticOdeJacobian()``, by differentiating ``ode`` (45,877).

A Gauss-Newton step has the gradient of the exact Lagrangian, so the SQP converges to the
same KKT point (linearly instead of quadratically).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from robotmpc.errors import ConfigError
from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.parametric import ParametricModel, model_parameters, parametric_ode
from robotmpc.ocp.tail_solvers import PinnedNlp
from robotmpc.ocp.transcription import held_parameters

__all__ = [
    "STAGE_INPUTS",
    "AutomaticOdeJacobian",
    "ChainedJacobian",
    "ExactHessian",
    "FlatJacobian",
    "GaussNewton",
    "InverseDynamicsDerivatives",
    "Linearization",
    "StageFunctions",
    "stage_functions",
]

STAGE_INPUTS = ["x", "u", "lam", "a", "theta"]
_LIVE_OUT = ["F", "J", "H", "JtL"]
_CHECK_OUT = ["F", "JtL"]
_CONSISTENCY_TOL = 1e-9


@dataclass(frozen=True)
class AutomaticOdeJacobian:
    """The ODE's Jacobian by CasADi's symbolic differentiation of the model's ODE."""

    def function(self, model: Any) -> ca.Function:
        """(x, u, theta) -> (xdot, d xdot / d(x, u)) as one SX function."""
        ode = parametric_ode(model)
        x = ca.SX.sym("x", ode.size1_in(0))
        u = ca.SX.sym("u", ode.size1_in(1))
        theta = ca.SX.sym("theta", ode.size1_in(2))
        xdot = ode(x, u, theta)
        jac = ca.densify(ca.jacobian(xdot, ca.vertcat(x, u)))
        return ca.Function("f_jac", [x, u, theta], [xdot, jac], ["x", "u", "theta"], ["xdot", "jac"])


@dataclass(frozen=True)
class InverseDynamicsDerivatives:
    """The ODE's Jacobian that the model offers (``model.ode_jacobian``: an arm's, from its
    inverse dynamics, a third of the cost of differentiating the forward dynamics; a
    parametric model's ``ode_jacobian_p``)."""

    def function(self, model: Any) -> ca.Function:
        """(x, u, theta) -> (xdot, d xdot / d(x, u))."""
        if isinstance(model, ParametricModel):
            return model.ode_jacobian_p
        jac = getattr(model, "ode_jacobian", None)
        if not isinstance(jac, ca.Function):
            raise ConfigError(
                f"InverseDynamicsDerivatives needs a model with `ode_jacobian` (a robot arm); "
                f"model `{getattr(model, 'name', model)}` has none (use AutomaticOdeJacobian())"
            )
        x, u, theta = ca.SX.sym("x", jac.size1_in(0)), ca.SX.sym("u", jac.size1_in(1)), ca.SX.sym("theta", 0)
        xdot, jac_xu = jac(x, u)
        names = ["x", "u", "theta"]
        return ca.Function("f_jac", [x, u, theta], [xdot, jac_xu], names, ["xdot", "jac"], {"cse": True})


OdeDerivatives = AutomaticOdeJacobian | InverseDynamicsDerivatives


@dataclass(frozen=True)
class FlatJacobian:
    """dF/dz of the flattened step expression (CasADi's symbolic differentiation)."""


@dataclass(frozen=True)
class ChainedJacobian:
    """dF/dz by the integrator applied to the variational equation, with the ODE and its
    Jacobian (``ode``) one function called per integrator stage. ``integrator`` must be the
    controller's (checked against the NLP's step at build)."""

    integrator: Integrator = field(default_factory=RK4)
    ode: OdeDerivatives = field(default_factory=InverseDynamicsDerivatives)

    def __post_init__(self) -> None:
        if not isinstance(self.integrator, Integrator) or not self.integrator.is_explicit:
            raise ConfigError(f"ChainedJacobian needs an explicit integrator, got {self.integrator!r}")
        if not isinstance(self.ode, (AutomaticOdeJacobian, InverseDynamicsDerivatives)):
            raise ConfigError(
                "ChainedJacobian `ode` must be AutomaticOdeJacobian() or InverseDynamicsDerivatives()"
            )


@dataclass(frozen=True)
class ExactHessian:
    """Exact Newton steps: the Hessian of lambda' F by symbolic differentiation of the
    flattened step (the two-link arm's default)."""


@dataclass(frozen=True)
class GaussNewton:
    """The QP's Hessian is the cost's alone (the dynamics' second derivatives dropped)."""

    jacobian: FlatJacobian | ChainedJacobian = field(default_factory=FlatJacobian)

    def __post_init__(self) -> None:
        if not isinstance(self.jacobian, (FlatJacobian, ChainedJacobian)):
            raise ConfigError("GaussNewton `jacobian` must be FlatJacobian() or ChainedJacobian(...)")


Linearization = ExactHessian | GaussNewton


@dataclass(frozen=True)
class StageFunctions:
    """One live stage's functions, before they are switched on the activity a_k and mapped:
    ``live`` (x, u, lam, a, theta) -> (F, J, H, J' lam) and ``check`` (x, u, lam, a, theta) ->
    (F, J' lam), theta the model's parameters (not differentiated)."""

    live: ca.Function
    check: ca.Function


def stage_functions(nlp: PinnedNlp, linearization: Linearization) -> StageFunctions:
    """The live stage functions of ``nlp`` under ``linearization``."""
    if isinstance(linearization, ExactHessian):
        return _flat(nlp, hessian=True)
    if not isinstance(linearization, GaussNewton):
        raise ConfigError(
            f"SQP `linearization` must be ExactHessian() or GaussNewton(...), got {linearization!r}"
        )
    if isinstance(linearization.jacobian, FlatJacobian):
        return _flat(nlp, hessian=False)
    return _chained(nlp, linearization.jacobian)


def _flat(nlp: PinnedNlp, *, hessian: bool) -> StageFunctions:
    """The stage as one flattened SX expression with its symbolic derivatives."""
    nx, nu = nlp.nx, nlp.nu
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    lam = ca.SX.sym("lam", nx)
    active = ca.SX.sym("a")
    theta = ca.SX.sym("theta", nlp.n_theta)
    z = ca.vertcat(x, u)
    step: Any = nlp.step
    x_next = active * step(x, u, theta) + (1 - active) * x
    jac = ca.densify(ca.jacobian(x_next, z))
    if hessian:
        hess = ca.densify(ca.hessian(ca.dot(lam, x_next), z)[0])
    else:
        hess = ca.densify(ca.SX(nx + nu, nx + nu))
    inputs = [x, u, lam, active, theta]
    jtl = ca.mtimes(jac.T, lam)
    live = ca.Function("live_stage", inputs, [x_next, jac, hess, jtl], STAGE_INPUTS, _LIVE_OUT)
    check = ca.Function("check_live", inputs, [x_next, jtl], STAGE_INPUTS, _CHECK_OUT)
    return StageFunctions(live, check)


def _variational_ode(f_jac: ca.Function, nx: int, nu: int) -> ca.Function:
    """(x_aug, [u; theta]) -> d x_aug / dt for x_aug = [x; vec S], dS/dt = df/dx S + [0, df/du]
    (theta held as u is: the integrators see one input)."""
    nz = nx + nu
    xa = ca.MX.sym("xa", nx + nx * nz)
    u_theta = ca.MX.sym("u", nu + f_jac.size1_in(2))
    u = u_theta[:nu]
    x = xa[:nx]
    S = ca.reshape(xa[nx:], nx, nz)
    xdot, jac = f_jac(x, u, u_theta[nu:])
    dS = ca.mtimes(jac[:, :nx], S) + ca.horzcat(ca.MX(nx, nx), jac[:, nx:])
    return ca.Function("variational_ode", [xa, u_theta], [ca.vertcat(xdot, ca.vec(dS))], ["x", "u"], ["xdot"])


def _chained(nlp: PinnedNlp, chained: ChainedJacobian) -> StageFunctions:
    """F and J by the integrator on the variational equation (MX, the ODE a function call)."""
    nx, nu = nlp.nx, nlp.nu
    nz = nx + nu
    model = nlp.problem.model
    f_jac = chained.ode.function(model)
    variational = _variational_ode(f_jac, nx, nu)
    x = ca.MX.sym("x", nx)
    u = ca.MX.sym("u", nu)
    lam = ca.MX.sym("lam", nx)
    active = ca.MX.sym("a")
    theta = ca.MX.sym("theta", nlp.n_theta)
    start = ca.vertcat(x, ca.vec(ca.DM.eye(nx)), ca.MX(nx * nu, 1))
    end = chained.integrator.interval(variational, start, ca.vertcat(u, theta), nlp.problem.h, "chain").x_end
    step_x, step_jac = end[:nx], ca.reshape(end[nx:], nx, nz)
    _check_consistent(nlp, ca.Function("chained_step", [x, u, theta], [step_x]))
    x_next = active * step_x + (1 - active) * x
    jac = active * step_jac + (1 - active) * ca.horzcat(ca.MX.eye(nx), ca.MX(nx, nu))
    jtl = ca.mtimes(jac.T, lam)
    inputs = [x, u, lam, active, theta]
    hess = ca.MX(ca.DM.zeros(nz, nz))
    live = ca.Function("live_stage", inputs, [x_next, jac, hess, jtl], STAGE_INPUTS, _LIVE_OUT)
    return StageFunctions(live, _reverse_check(nlp, chained.integrator, inputs))


def _reverse_check(nlp: PinnedNlp, integrator: Integrator, inputs: list[Any]) -> ca.Function:
    """The convergence test's stage: F by the integrator with the ODE a function call, and
    J' lambda by reverse mode through it (the ODE's adjoint, not its Jacobian: for the
    Panda's explicit Euler step 14,000 SX instructions against 21,000 with J)."""
    x, u, lam, active, theta = inputs
    ode = held_parameters(parametric_ode(nlp.problem.model), ca.MX)
    step = integrator.interval(ode, x, ca.vertcat(u, theta), nlp.problem.h, "check").x_end
    x_next = active * step + (1 - active) * x
    jtl = ca.jtimes(x_next, ca.vertcat(x, u), lam, True)
    return ca.Function("check_live", inputs, [x_next, jtl], STAGE_INPUTS, _CHECK_OUT)


def _check_consistent(nlp: PinnedNlp, chained_step: ca.Function) -> None:
    """ConfigError when the chained step is not the NLP's step (another integrator)."""
    rng = np.random.default_rng(0)
    bounds = nlp.problem.bounds
    u_max = np.minimum(np.abs(np.asarray(bounds.u_max, dtype=float)), 1.0)
    x = 0.1 * rng.standard_normal(nlp.nx)
    u = u_max * rng.uniform(-1.0, 1.0, nlp.nu)
    theta = np.array(model_parameters(nlp.problem.model).nominal, dtype=float)
    step: Any = nlp.step
    expected = np.asarray(step(x, u, theta), dtype=float).ravel()
    got = np.asarray(chained_step(x, u, theta), dtype=float).ravel()
    if np.abs(got - expected).max() > _CONSISTENCY_TOL * max(1.0, float(np.abs(expected).max())):
        raise ConfigError(
            "ChainedJacobian `integrator` must be the controller's integrator: its step differs "
            "from the NLP's"
        )
