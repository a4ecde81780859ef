"""Direct multiple shooting: from an optimal-control problem to a parametric NLP.

The decision vector is in stage order, ``w = [x_0, u_0, z_0, x_1, u_1, z_1, ..., x_N (, T)]``,
with ``z_k`` an integrator's extra variables on interval k (collocation states) and ``T`` the
end time of a minimum-time problem. ``DecisionLayout`` owns that order: nothing else slices
``w`` by hand. The NLP's parameters are ``p = [x0 (nx), x_target (nx), terminal weight,
t_start, theta]``, so one built NLP serves any start, target, weight and start time:
``t_start`` (s) is the absolute time of node 0, node k's is ``t_start + k h``; only the path
constraints (``StateConstraint``, a moving obstacle) read it, so a receding horizon posed on
[0, T] and solved at t_k passes t_start = t_k (``ParametricNlp.parameter_values``; the
solver's default is the problem's t0). ``theta`` are the model's parameters (none for a plain
model).

One builder has one variant, ``MultipleShooting(pinned=True)``: the fixed-size NLP of a
shrinking horizon (``PinnedNlp``). Its ``p = [x0, x_target, weight, a, theta]`` holds an
activity mask ``a`` (N values, 1 or 0) in place of t_start (its nodes keep their absolute
index from t = 0, node k at k h); an elapsed interval (a_i = 0) has the dynamics
x_{i+1} = x_i, so the states of all elapsed nodes equal the start state and its input only
carries its cost u'Ru and settles at u = 0. The solution on the active intervals is then the tail problem's solution, and the
same built solver serves every step of a run and every run of a study: the previous step's
primal and dual solution is the next step's warm start without any shifting (stages keep
their absolute index). Its rows are in stage order (x_0 - x0, then per node its guiding
constraint and the gap x_{i+1} - F(x_i, u_i)) so that fatrop's structure detection accepts
it; it needs an explicit integrator and supports neither a state weight nor a terminal set.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.base import offers_guide
from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.parametric import model_parameters, parameter_vector, parametric_ode
from robotmpc.ocp.problems import (
    ExactTerminal,
    FixedTimeProblem,
    MinimumTimeProblem,
    OcpProblem,
    SoftTerminal,
)
from robotmpc.ocp.results import InitialGuess

_RK4 = RK4()

__all__ = [
    "DecisionLayout",
    "MultipleShooting",
    "ParametricNlp",
    "PinnedNlp",
    "held_parameters",
    "transcribe",
]


@dataclass(frozen=True)
class MultipleShooting:
    """Direct multiple shooting with piecewise-constant input and the given integrator.

    ``pinned``: build the fixed-size shrinking-horizon variant (``PinnedNlp``).
    """

    integrator: Integrator = field(default_factory=RK4)
    pinned: bool = False


@dataclass(frozen=True)
class DecisionLayout:
    """Where each piece of the decision vector lives (nx states, nu inputs per stage)."""

    N: int
    n_extra: int
    free_time: bool
    nx: int
    nu: int

    @property
    def stage_size(self) -> int:
        return self.nx + self.nu + self.n_extra

    @property
    def size(self) -> int:
        return self.N * self.stage_size + self.nx + (1 if self.free_time else 0)

    def x_index(self, k: int) -> slice:
        start = k * self.stage_size
        return slice(start, start + self.nx)

    def u_index(self, k: int) -> slice:
        start = k * self.stage_size + self.nx
        return slice(start, start + self.nu)

    def z_index(self, k: int) -> slice:
        start = k * self.stage_size + self.nx + self.nu
        return slice(start, start + self.n_extra)

    @property
    def tf_index(self) -> int:
        if not self.free_time:
            raise ValueError("a fixed-time layout has no end-time variable")
        return self.size - 1

    def unpack(self, w: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray, float | None]:
        """(x (N+1, nx), u (N, nu), z (N, n_extra), tf or None) from a numeric w."""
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

    ``gap_rows`` are the rows of g holding x_{k+1} - F(x_k, u_k) (nx per interval, in
    interval order) and ``guide_rows`` those of the guiding constraints (the model's guide
    expression at the nodes 0..N); ``constraint_rows`` those of the path constraints
    (``StateConstraint``), each at ``constraint_positions`` (in intervals from the start: k at
    node k, k + j / (m + 1) inside interval k); ``equality`` marks the equality rows. The first nx rows
    are x_0 - x0. ``step`` is the one-interval map F(x, u, theta) of a pinned NLP (None
    otherwise). p ends with the model's parameters theta (none for a plain model);
    ``t_start_index`` is the entry of p holding t_start (None for a pinned NLP).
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
    gap_rows: NDArray[np.intp]
    guide_rows: NDArray[np.intp]
    equality: tuple[bool, ...]
    step: ca.Function | None = None
    constraint_rows: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    constraint_positions: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    t_start_index: int | None = None

    def parameter_values(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        *,
        t_start: float | None = None,
        theta: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """p = [x0 (nx), x_target (nx), weight, t_start, theta] of an NLP that is not pinned;
        ``t_start`` the absolute time of node 0 in s (None: the problem's t0), theta
        (n_theta,) the model's parameters (None: nominal)."""
        if self.t_start_index is None:
            raise ConfigError("a pinned NLP takes PinnedNlp.parameters (x0, x_target, weight, first, theta)")
        start = self.problem.t0 if t_start is None else float(t_start)
        return np.concatenate([x0, x_target, [weight], [start], parameter_vector(self.problem.model, theta)])


@dataclass(frozen=True)
class PinnedNlp(ParametricNlp):
    """The fixed-size NLP with pinned elapsed stages (``MultipleShooting(pinned=True)``), and
    its numeric bound templates per tail. ``problem`` is the full problem (N intervals from
    t = 0); a tail starts at interval ``first``."""

    problem: FixedTimeProblem

    @property
    def N(self) -> int:
        return self.problem.N

    @property
    def nx(self) -> int:
        return self.layout.nx

    @property
    def nu(self) -> int:
        return self.layout.nu

    @property
    def n_theta(self) -> int:
        """The model's parameter count (0 for a model without parameters)."""
        return model_parameters(self.problem.model).size

    def parameters(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        first: int,
        theta: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """p = [x0, x_target, weight, active mask, theta] for a tail that starts at interval
        ``first`` (0 <= first < N); theta (n_theta,) the model's parameters (None: nominal)."""
        active = (np.arange(self.N) >= first).astype(float)
        return np.concatenate([x0, x_target, [weight], active, parameter_vector(self.problem.model, theta)])

    def bounds(self, first: int) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(lbw, ubw, lbg, ubg) for a tail from interval ``first``.

        The nodes 0..first hold the measured state: unbounded, as the start state of an
        ordinary transcription is, and their guiding constraints are dropped except at
        node ``first`` itself; their path constraints (node ``first`` included) and those
        inside the elapsed intervals are dropped.
        """
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        for k in range(first + 1):
            index = self.layout.x_index(k)
            lbw[index] = -np.inf
            ubw[index] = np.inf
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        lbg[self.guide_rows[:first]] = -np.inf
        ubg[self.guide_rows[:first]] = np.inf
        elapsed = self.constraint_rows[self.constraint_positions <= first]
        lbg[elapsed] = -np.inf  # the path constraints of the elapsed stages and of the start
        return lbw, ubw, lbg, ubg

    def full_guess(self, x0: NDArray[np.float64], first: int, guess: InitialGuess) -> NDArray[np.float64]:
        """The full decision vector from a guess of the tail (elapsed nodes at x0, inputs 0)."""
        tail = self.N - first
        x = np.asarray(guess.x, dtype=float)
        u = np.asarray(guess.u, dtype=float)
        nx, nu = self.nx, self.nu
        if x.shape != (tail + 1, nx):
            raise ConfigError(f"initial guess `x` must have shape ({tail + 1}, {nx}), got {x.shape}")
        if u.shape != (tail, nu):
            raise ConfigError(f"initial guess `u` must have shape ({tail}, {nu}), got {u.shape}")
        xs = np.vstack([np.tile(x0, (first, 1)), x])
        us = np.vstack([np.zeros((first, nu)), u])
        return self.layout.pack(xs, us)

    def default_guess(
        self, x0: NDArray[np.float64], x_target: NDArray[np.float64], first: int
    ) -> NDArray[np.float64]:
        """States interpolated linearly from x0 to the target over the tail, zero input."""
        return self.full_guess(x0, first, InitialGuess.linear(x0, x_target, self.N - first, self.nu))


class _Rows:
    """The constraint rows g with their bounds, equality flags and named row groups."""

    def __init__(self) -> None:
        self.parts: list[Any] = []
        self.lower: list[float] = []
        self.upper: list[float] = []
        self.equality: list[bool] = []
        self.gaps: list[int] = []
        self.guides: list[int] = []
        self.constraints: list[int] = []
        self.positions: list[float] = []

    def add(
        self, expression: Any, lower: float, upper: float, size: int, group: list[int] | None = None
    ) -> None:
        if group is not None:
            group += list(range(len(self.lower), len(self.lower) + size))
        self.parts.append(expression)
        self.lower += [lower] * size
        self.upper += [upper] * size
        self.equality += [lower == upper] * size

    def at_least(self, expression: Any, lower: tuple[float, ...], position: float) -> None:
        """Rows expression >= lower (a path constraint at ``position``, in intervals from 0)."""
        size = len(lower)
        self.constraints += list(range(len(self.lower), len(self.lower) + size))
        self.positions += [position] * size
        self.parts.append(expression)
        self.lower += list(lower)
        self.upper += [np.inf] * size
        self.equality += [False] * size

    def guide(self, expression: Any, sign: int) -> None:
        """A guiding-constraint row: >= 0 for sign > 0, <= 0 for sign < 0, free for 0."""
        self.add(expression, 0.0 if sign > 0 else -np.inf, 0.0 if sign < 0 else np.inf, 1, self.guides)


def _path_constraints(
    rows: _Rows, problem: OcpProblem, ode: ca.Function, x: Any, u: Any, h: Any, k: int, t_start: Any
) -> None:
    """The path constraints of interval k: at node k (unless k = 0, the measured start) and
    at the intermediate points, each state by one RK4 step from node k under u (= [u; theta]);
    node k at the absolute time t_start + k h (t_start a number or p's symbol)."""
    for c in problem.constraints:
        if k > 0:
            rows.at_least(c.function(x, t_start + k * h), c.margins, float(k))
        for j in range(1, c.intermediate + 1):
            fraction = j / (c.intermediate + 1)
            inside = _RK4.interval(ode, x, u, fraction * h, f"c{k}_{j}").x_end
            rows.at_least(c.function(inside, t_start + (k + fraction) * h), c.margins, k + fraction)


def _check_pinnable(problem: OcpProblem, integrator: Integrator) -> FixedTimeProblem:
    if not isinstance(problem, FixedTimeProblem):
        raise ConfigError("the pinned transcription needs a FixedTimeProblem")
    if problem.t0 != 0.0:
        raise ConfigError(f"the pinned transcription starts at t0 = 0, got t0 = {problem.t0}")
    if problem.Q is not None or problem.terminal_set is not None:
        raise ConfigError("the pinned transcription supports neither a state weight `Q` nor a terminal set")
    if not integrator.is_explicit:
        raise ConfigError(
            f"the pinned transcription needs an explicit integrator, got `{integrator.name}` "
            "(use the per-horizon IPOPT backend for collocation)"
        )
    return problem


def _node_fraction(problem: OcpProblem, k: int) -> float:
    """Node k's place in the horizon as a fraction of the end time counted from 0."""
    if isinstance(problem, MinimumTimeProblem):
        return k / problem.N
    return (problem.t0 + k * problem.h) / problem.tf


def held_parameters(ode_p: ca.Function, symbol: type[ca.SX] | type[ca.MX] = ca.SX) -> ca.Function:
    """(x, [u; theta]) -> xdot of an ODE (x, u, theta) -> xdot: integrators hold theta over
    an interval as they hold u. ``symbol`` ``ca.SX`` inlines the ODE; ``ca.MX`` keeps it a
    function call."""
    nu = ode_p.size1_in(1)
    x: Any = symbol.sym("x", ode_p.size1_in(0))
    u_theta: Any = symbol.sym("u", nu + ode_p.size1_in(2))
    return ca.Function("f", [x, u_theta], [ode_p(x, u_theta[:nu], u_theta[nu:])], ["x", "u"], ["xdot"])


def _parametric_step(step: ca.Function, nx: int, nu: int) -> ca.Function:
    """(x, u, theta) -> x_next of a step (x, [u; theta]) -> x_next."""
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    theta = ca.SX.sym("theta", step.size1_in(1) - nu)
    return ca.Function("F", [x, u, theta], [step(x, ca.vertcat(u, theta))], ["x", "u", "theta"], ["x_next"])


def transcribe(problem: OcpProblem, transcription: MultipleShooting | None = None) -> ParametricNlp:
    """Build the parametric NLP of a problem by direct multiple shooting (a ``PinnedNlp``
    for ``MultipleShooting(pinned=True)``)."""
    transcription = transcription or MultipleShooting()
    integrator = transcription.integrator
    pinned = transcription.pinned
    if pinned:
        problem = _check_pinnable(problem, integrator)
    model = problem.model
    nx, nu = model.nx, model.nu
    N = problem.N
    free_time = isinstance(problem, MinimumTimeProblem)
    inf = np.inf

    p_x0 = ca.SX.sym("x0", nx)
    p_target = ca.SX.sym("x_target", nx)
    p_weight = ca.SX.sym("terminal_weight")
    p_active = ca.SX.sym("active", N if pinned else 0)
    p_start = ca.SX.sym("t_start", 0 if pinned else 1)
    p_theta = ca.SX.sym("theta", model_parameters(model).size)
    p = ca.vertcat(p_x0, p_target, p_weight, p_active, p_start, p_theta)
    # Node k's absolute time is t_start + k h: a pinned NLP's nodes keep their index from t = 0.
    t_start: Any = problem.t0 if pinned else p_start[0]
    ode = held_parameters(parametric_ode(model))  # (x, [u; theta]): integrators hold theta as u

    end_time = ca.SX.sym("tf") if free_time else None
    if end_time is not None:
        h: Any = end_time / N
        stage_scale: Any = 1.0 / N  # the stage cost integrates over tau in [0, 1]
    else:
        assert isinstance(problem, FixedTimeProblem)
        h = problem.h
        stage_scale = h
    step = _parametric_step(integrator.step_function(ode, h), nx, nu) if pinned else None
    # The guide rows: interleaved in stage order and only when guided in the pinned variant
    # (fatrop's structure detection trips over free state-only rows); after the terminal
    # rows, at every node, wherever the model offers a guide expression otherwise (unguided
    # nodes free), so that guided and unguided problems share one structure.
    guided_rows = problem.guide is not None if pinned else offers_guide(model)

    xs = [ca.SX.sym(f"x_{k}", nx) for k in range(N + 1)]
    us = [ca.SX.sym(f"u_{k}", nu) for k in range(N)]
    r_weight = ca.diag(ca.DM(problem.R))
    u_min, u_max = problem.bounds.u_arrays()
    x_min, x_max = problem.bounds.x_arrays()

    def guide_sign(k: int) -> int:
        return 0 if problem.guide is None else problem.guide.sign_at(_node_fraction(problem, k))

    rows = _Rows()
    rows.add(xs[0] - p_x0, 0.0, 0.0, nx)
    w_parts: list[Any] = []
    lbw: list[float] = []
    ubw: list[float] = []
    stage_cost: Any = 0
    n_extra = 0
    extra_guess = None
    for k in range(N):
        if step is not None:
            x_end: Any = p_active[k] * step(xs[k], us[k], p_theta) + (1 - p_active[k]) * xs[k]
            variables: Any = ca.SX(0, 1)
        else:
            piece = integrator.interval(ode, xs[k], ca.vertcat(us[k], p_theta), h, tag=str(k))
            x_end, variables = piece.x_end, piece.variables
            n_extra = int(piece.variables.numel())
            extra_guess = piece.variable_guess
        w_parts += [xs[k], us[k], variables]
        # x_0 is pinned by its equality; it is left unbounded so that a measured state
        # slightly outside the state bounds does not make the problem infeasible.
        lbw += ([-inf] * nx if k == 0 else list(x_min)) + list(u_min) + [-inf] * n_extra
        ubw += ([inf] * nx if k == 0 else list(x_max)) + list(u_max) + [inf] * n_extra
        if pinned and guided_rows:
            rows.guide(model.guide_expression(xs[k]), guide_sign(k))
        if n_extra:
            rows.add(piece.equalities, 0.0, 0.0, n_extra)
        _path_constraints(rows, problem, ode, xs[k], ca.vertcat(us[k], p_theta), h, k, t_start)
        rows.add(xs[k + 1] - x_end, 0.0, 0.0, nx, rows.gaps)
        stage_cost += stage_scale * ca.bilin(r_weight, us[k], us[k])

    w_parts.append(xs[N])
    lbw += list(x_min)
    ubw += list(x_max)
    if pinned and guided_rows:
        rows.guide(model.guide_expression(xs[N]), guide_sign(N))
    for c in problem.constraints:
        rows.at_least(c.function(xs[N], t_start + N * h), c.margins, float(N))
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
        rows.add(error, 0.0, 0.0, nx)
        terminal_cost: Any = ca.SX(0)
    else:
        assert isinstance(problem.terminal, SoftTerminal)
        terminal_cost = p_weight * ca.bilin(ca.DM(problem.terminal.matrix(nx)), error, error)

    if isinstance(problem, FixedTimeProblem) and problem.terminal_set is not None:
        rows.add(
            ca.bilin(ca.DM(problem.terminal_set.P_matrix), error, error), -inf, problem.terminal_set.alpha, 1
        )

    if not pinned and guided_rows:
        for k in range(N + 1):
            rows.guide(model.guide_expression(xs[k]), guide_sign(k))

    time_cost = end_time if end_time is not None else ca.SX(0)
    w = ca.vertcat(*w_parts)
    cost_parts = ca.Function(
        "cost_parts", [w, p], [stage_cost, terminal_cost], ["w", "p"], ["stage", "terminal"]
    )
    nlp_type = PinnedNlp if pinned else ParametricNlp
    return nlp_type(
        problem=problem,  # type: ignore[arg-type]
        layout=DecisionLayout(N=N, n_extra=n_extra, free_time=free_time, nx=nx, nu=nu),
        w=w,
        p=p,
        objective=stage_cost + terminal_cost + time_cost,
        g=ca.vertcat(*rows.parts),
        lbw=np.asarray(lbw, dtype=float),
        ubw=np.asarray(ubw, dtype=float),
        lbg=np.asarray(rows.lower, dtype=float),
        ubg=np.asarray(rows.upper, dtype=float),
        cost_parts=cost_parts,
        extra_guess=extra_guess if n_extra else None,
        gap_rows=np.asarray(rows.gaps, dtype=np.intp),
        guide_rows=np.asarray(rows.guides, dtype=np.intp),
        equality=tuple(rows.equality),
        step=step,
        constraint_rows=np.asarray(rows.constraints, dtype=np.intp),
        constraint_positions=np.asarray(rows.positions, dtype=float),
        t_start_index=None if pinned else 2 * nx + 1,
    )


def transcribe_pinned(problem: FixedTimeProblem, integrator: Integrator) -> PinnedNlp:
    """The pinned variant of ``transcribe``: the fixed-size NLP of the full problem."""
    nlp = transcribe(problem, MultipleShooting(integrator, pinned=True))
    assert isinstance(nlp, PinnedNlp)
    return nlp
