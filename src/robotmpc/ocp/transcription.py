"""Direct multiple shooting: from an optimal-control problem to a parametric NLP.

The decision vector is in stage order, ``w = [x_0, u_0, z_0, x_1, u_1, z_1, ..., x_N (, T)]``,
with ``z_k`` an integrator's extra variables on interval k (collocation states) and ``T`` the
end time of a minimum-time problem. ``DecisionLayout`` owns that order: nothing else slices
``w`` by hand. The NLP's parameters are ``p = [x0 (4), x_target (4), terminal weight]``,
so one built NLP serves any start, target and weight.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.two_link import N_INPUTS, N_STATES, arm_model
from robotmpc.ocp.problems import (
    ExactTerminal,
    FixedTimeProblem,
    MinimumTimeProblem,
    OcpProblem,
    SoftTerminal,
)

__all__ = ["DecisionLayout", "MultipleShooting", "ParametricNlp", "transcribe"]

N_PARAMETERS = 2 * N_STATES + 1


@dataclass(frozen=True)
class MultipleShooting:
    """Direct multiple shooting with piecewise-constant input and the given integrator."""

    integrator: Integrator = field(default_factory=RK4)


@dataclass(frozen=True)
class DecisionLayout:
    """Where each piece of the decision vector lives."""

    N: int
    n_extra: int
    free_time: bool

    @property
    def stage_size(self) -> int:
        return N_STATES + N_INPUTS + self.n_extra

    @property
    def size(self) -> int:
        return self.N * self.stage_size + N_STATES + (1 if self.free_time else 0)

    def x_index(self, k: int) -> slice:
        start = k * self.stage_size
        return slice(start, start + N_STATES)

    def u_index(self, k: int) -> slice:
        start = k * self.stage_size + N_STATES
        return slice(start, start + N_INPUTS)

    def z_index(self, k: int) -> slice:
        start = k * self.stage_size + N_STATES + N_INPUTS
        return slice(start, start + self.n_extra)

    @property
    def tf_index(self) -> int:
        if not self.free_time:
            raise ValueError("a fixed-time layout has no end-time variable")
        return self.size - 1

    def unpack(self, w: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray, float | None]:
        """(x (N+1, 4), u (N, 2), z (N, n_extra), tf or None) from a numeric w."""
        w = np.asarray(w, dtype=float).ravel()
        x = np.array([w[self.x_index(k)] for k in range(self.N + 1)])
        u = np.array([w[self.u_index(k)] for k in range(self.N)])
        z = np.array([w[self.z_index(k)] for k in range(self.N)]).reshape(self.N, self.n_extra)
        tf = float(w[self.tf_index]) if self.free_time else None
        return x, u, z, tf

    def pack(
        self, x: NDArray, u: NDArray, z: NDArray | None = None, tf: float | None = None
    ) -> NDArray[np.float64]:
        """The numeric w from its pieces (shapes as ``unpack`` returns them)."""
        w = np.zeros(self.size)
        for k in range(self.N + 1):
            w[self.x_index(k)] = x[k]
        for k in range(self.N):
            w[self.u_index(k)] = u[k]
            if z is not None and self.n_extra:
                w[self.z_index(k)] = z[k]
        if self.free_time:
            if tf is None:
                raise ValueError("a free-time layout needs tf")
            w[self.tf_index] = tf
        return w


@dataclass(frozen=True)
class ParametricNlp:
    """A transcribed problem: symbolic NLP plus numeric bounds and helper functions.

    ``guide_rows`` are the indices in g of the constraints dq1 - dq2 at the nodes, in node
    order; their bounds encode the guiding constraints.
    """

    problem: OcpProblem
    layout: DecisionLayout
    w: Any
    p: Any
    objective: Any
    g: Any
    lbw: NDArray[np.float64]
    ubw: NDArray[np.float64]
    lbg: NDArray[np.float64]
    ubg: NDArray[np.float64]
    cost_parts: ca.Function
    extra_guess: ca.Function | None


def transcribe(problem: OcpProblem, transcription: MultipleShooting | None = None) -> ParametricNlp:
    """Build the parametric NLP of a problem by direct multiple shooting."""
    transcription = transcription or MultipleShooting()
    integrator = transcription.integrator
    model = arm_model(problem.params)
    N = problem.N
    free_time = isinstance(problem, MinimumTimeProblem)

    p_x0 = ca.SX.sym("x0", N_STATES)
    p_target = ca.SX.sym("x_target", N_STATES)
    p_weight = ca.SX.sym("terminal_weight")
    p = ca.vertcat(p_x0, p_target, p_weight)

    end_time = ca.SX.sym("tf") if free_time else None
    if end_time is not None:
        h: Any = end_time / N
        stage_scale: Any = 1.0 / N  # the stage cost integrates over tau in [0, 1]
    else:
        assert isinstance(problem, FixedTimeProblem)
        h = problem.h
        stage_scale = h

    xs = [ca.SX.sym(f"x_{k}", N_STATES) for k in range(N + 1)]
    us = [ca.SX.sym(f"u_{k}", N_INPUTS) for k in range(N)]
    r_weight = ca.diag(ca.DM(problem.R))

    w_parts: list[Any] = []
    g_parts: list[Any] = [xs[0] - p_x0]
    lbg: list[float] = [0.0] * N_STATES
    ubg: list[float] = [0.0] * N_STATES
    lbw: list[float] = []
    ubw: list[float] = []
    u_max = np.asarray(problem.bounds.u_max)
    dq_max = np.asarray(problem.bounds.dq_max)
    stage_cost: Any = 0
    n_extra = 0
    extra_guess = None
    inf = np.inf

    for k in range(N):
        piece = integrator.interval(model.f, xs[k], us[k], h, tag=str(k))
        n_extra = int(piece.variables.numel())
        extra_guess = piece.variable_guess
        w_parts += [xs[k], us[k], piece.variables]
        # x_0 is pinned by its equality; it is left unbounded so that a measured state
        # slightly outside the velocity bounds does not make the problem infeasible.
        x_bound = [inf, inf, inf, inf] if k == 0 else [inf, inf, *dq_max]
        lbw += [-b for b in x_bound] + list(-u_max) + [-inf] * n_extra
        ubw += x_bound + list(u_max) + [inf] * n_extra
        if n_extra:
            g_parts.append(piece.equalities)
            lbg += [0.0] * n_extra
            ubg += [0.0] * n_extra
        g_parts.append(xs[k + 1] - piece.x_end)
        lbg += [0.0] * N_STATES
        ubg += [0.0] * N_STATES
        stage_cost += stage_scale * ca.bilin(r_weight, us[k], us[k])

    w_parts.append(xs[N])
    lbw += [-inf, -inf, *(-dq_max)]
    ubw += [inf, inf, *dq_max]
    if end_time is not None:
        assert isinstance(problem, MinimumTimeProblem)
        w_parts.append(end_time)
        lbw.append(problem.tf_min)
        ubw.append(problem.tf_max)

    state_weight = problem.Q_matrix if isinstance(problem, FixedTimeProblem) else None
    if state_weight is not None:
        # Trapezoidal rule for integral (x - x_target)' Q (x - x_target) dt on the grid.
        q_dm = ca.DM(state_weight)
        node_costs = [ca.bilin(q_dm, xs[k] - p_target, xs[k] - p_target) for k in range(N + 1)]
        stage_cost += h * (sum(node_costs[1:-1]) + 0.5 * (node_costs[0] + node_costs[-1]))

    error = xs[N] - p_target
    if isinstance(problem.terminal, ExactTerminal):
        g_parts.append(error)
        lbg += [0.0] * N_STATES
        ubg += [0.0] * N_STATES
        terminal_cost: Any = ca.SX(0)
    else:
        assert isinstance(problem.terminal, SoftTerminal)
        terminal_cost = p_weight * ca.bilin(ca.DM(problem.terminal.P_matrix), error, error)

    if isinstance(problem, FixedTimeProblem) and problem.terminal_set is not None:
        g_parts.append(ca.bilin(ca.DM(problem.terminal_set.P_matrix), error, error))
        lbg.append(-inf)
        ubg.append(problem.terminal_set.alpha)

    # Guiding constraints dq1 - dq2 at every node; unguided nodes get infinite bounds.
    # Node k lies at the fraction (t0 + k h) / tf of the end time (k / N for free time).
    for k in range(N + 1):
        g_parts.append(xs[k][2] - xs[k][3])
        sign = 0
        if problem.guide is not None:
            if free_time:
                fraction = k / N
            else:
                assert isinstance(problem, FixedTimeProblem)
                fraction = (problem.t0 + k * problem.h) / problem.tf
            sign = problem.guide.sign_at(fraction)
        lbg.append(0.0 if sign > 0 else -inf)
        ubg.append(0.0 if sign < 0 else inf)

    time_cost = end_time if end_time is not None else ca.SX(0)
    w = ca.vertcat(*w_parts)
    objective = stage_cost + terminal_cost + time_cost
    layout = DecisionLayout(N=N, n_extra=n_extra, free_time=free_time)
    cost_parts = ca.Function(
        "cost_parts", [w, p], [stage_cost, terminal_cost], ["w", "p"], ["stage", "terminal"]
    )
    return ParametricNlp(
        problem=problem,
        layout=layout,
        w=w,
        p=p,
        objective=objective,
        g=ca.vertcat(*g_parts),
        lbw=np.asarray(lbw, dtype=float),
        ubw=np.asarray(ubw, dtype=float),
        lbg=np.asarray(lbg, dtype=float),
        ubg=np.asarray(ubg, dtype=float),
        cost_parts=cost_parts,
        extra_guess=extra_guess if n_extra else None,
    )
