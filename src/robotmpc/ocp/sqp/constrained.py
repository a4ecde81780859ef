"""The compiled SQP on a pinned problem with path constraints (``StateConstraint``).

The QP of an iteration is the bound-constrained QP of ``SqpEngine`` plus the path
constraints linearised at the iterate, one row per constraint and point:

    c_r(w) + J_r dw >= lower_r    (J_r = dc_r / dw: the states x_k of a node row, (x_k, u_k)
                                   of a row inside interval k)

It is solved by the active-set method of ``robotmpc.ocp.sqp.active_set`` extended to these
rows: a working set of bounds *and* rows is held as equalities through a Schur system whose
columns are further solves with the iteration's one Riccati factorisation (a held row is a
gradient change along J_r', as a held bound is one along a unit vector); rows and bounds
are added while violated and dropped while their multiplier has the wrong sign. The working
set starts from the previous iteration's, or from the warm start's multipliers, so that a
closed loop whose active obstacles change slowly needs one Schur system per iteration. The
factorisation, the QP data and the convergence test are ``SqpEngine``'s own compiled
functions; this module adds (``PathConstraintRows``) one compiled function for the rows and
their Jacobian, and the Hessian of nu' c (nu the rows' multipliers; ``RowCurvature``, one
small compiled function per kind of point, called only where nu is nonzero), which enters
the QP's Hessian through the KKT function's inputs ``H_stages`` and ``H_end``
(``SqpEngine.row_curvature``) whatever the linearisation of the dynamics: without it a QP
misses the curvature of an active obstacle's surface and the iterations along it converge
linearly. Measured on the Panda bench task with the hand outside three spheres
(``benchmarks/sqp_constraints.py``): from a start 1e-3 off the prepared solution, 10
iterations without converging without the curvature, 5 (one linearisation and 4 frozen
steps) with it; on the two-link arm with a speed limit 8 against 4 iterations.

Convergence is tested as ``SqpEngine`` tests it, with the row multipliers: a negligible
step, the gap, the Lagrangian gradient with the rows' terms J' nu, dual feasibility of the
bound and row multipliers (nu_r <= 0, zero off its row), and the rows' violation at the
point.

The engine's dual vector is [lambda (the gap multipliers, nx N); nu (one per path
constraint row, in the NLP's row order)]: ``multipliers_from_nlp`` and ``nlp_multipliers``
convert it from and to the pinned NLP's lam_g, so that ``PinnedEngine`` warm-starts it as it
does the plain engine.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.integrators import RK4
from robotmpc.models.parametric import parametric_ode
from robotmpc.ocp.codegen import compile_function
from robotmpc.ocp.sqp.active_set import FEASIBILITY_TOL
from robotmpc.ocp.sqp.buffers import FunctionBuffer
from robotmpc.ocp.sqp.engine import _FROZEN_CONTRACTION, SqpEngine, SqpOptions, SqpOutcome
from robotmpc.ocp.sqp.stages import ChainedJacobian, _variational_ode
from robotmpc.ocp.tail_solvers import PinnedNlp
from robotmpc.ocp.transcription import held_parameters

__all__ = [
    "ConstrainedSqpEngine",
    "ConstrainedSqpOutcome",
    "PathConstraintRows",
    "RowCurvature",
    "RowQpStep",
    "sqp_engine",
]

Vector = NDArray[np.float64]
_RK4 = RK4()
_SINGLE_CHANGES = 40
"""Working-set changes one at a time after the block updates, before the method gives up."""
_AT_ROW = 1e-6
"""A row is on its constraint (its multiplier may be nonzero) within this of its margin."""


@dataclass(frozen=True)
class ConstrainedSqpOutcome(SqpOutcome):
    """``SqpOutcome`` with the path constraints: ``lam_gap`` is the engine's dual vector
    [lambda; nu]; ``violation`` the rows' largest violation at the end point (in c's units);
    ``active_rows`` how many rows the last QP held."""

    violation: float = 0.0
    active_rows: int = 0


class PathConstraintRows:
    """The path-constraint rows of a pinned NLP and their Jacobian, one compiled call.

    ``evaluate(w)`` sets ``values`` (m,) and ``jacobian`` (a CSR matrix (m, size) whose data
    is the function's output buffer, updated in place; ``jacobian_t`` its transpose, a CSC
    matrix on the same buffer) at w for the parameters of ``set_parameters`` (the pinned
    NLP's p: the model parameters enter the rows inside an interval through its RK4 step).
    ``evaluate_curvature(w, nu)`` sets the Hessian blocks of nu' c (``RowCurvature``).
    """

    def __init__(self, nlp: PinnedNlp, options: SqpOptions) -> None:
        self.count = int(nlp.constraint_rows.size)
        self.nlp_rows = np.asarray(nlp.constraint_rows, dtype=np.intp)
        jacobian = getattr(options.linearization, "jacobian", None)
        chained = isinstance(jacobian, ChainedJacobian) and any(
            c.intermediate for c in nlp.problem.constraints
        )
        built = (
            _chained_rows(nlp, jacobian)
            if isinstance(jacobian, ChainedJacobian) and chained
            else _flat_rows(nlp)
        )
        values = compile_function(built.values, enabled=options.compile, optimize=options.optimize)
        self.curvature = RowCurvature(nlp, options, jacobian if chained else None)
        self.compiled = values.compiled and self.curvature.compiled
        self.compile_time_s = values.compile_time_s + self.curvature.compile_time_s
        self._call = FunctionBuffer(values.function)
        self.values = self._call.out["c"]
        self.jacobian = sp.csr_matrix(
            (self._call.out["J"], built.columns, built.indptr),
            shape=(self.count, nlp.layout.size),
            copy=False,
        )
        # (sorted columns: no scipy operation reorders the data under the buffer)
        assert np.shares_memory(self.jacobian.data, self._call.out["J"]) or not self.count
        self.jacobian_t = sp.csc_matrix(  # J' on the same buffer (``jacobian.T`` builds a new one)
            (self._call.out["J"], built.columns, built.indptr),
            shape=(nlp.layout.size, self.count),
            copy=False,
        )
        self._nlp = nlp
        self._lower: dict[int, Vector] = {}
        if chained:
            _check_rows(nlp, self)

    def set_parameters(self, p: Vector) -> None:
        """The pinned NLP's parameter vector for the next evaluations."""
        self._call.inp["p"][:] = p
        self.curvature.set_parameters(p)

    def evaluate(self, w: Vector) -> None:
        """The rows and their Jacobian at w."""
        self._call.inp["w"][:] = w
        self._call()

    def evaluate_curvature(self, w: Vector, nu: Vector) -> None:
        """The Hessian blocks of nu' c at w (``curvature.H_stages``, ``curvature.H_end``)."""
        self.curvature.evaluate(w, nu)

    def lower(self, first: int) -> Vector:
        """The rows' margins for a tail from ``first`` (-inf for rows of elapsed stages and the
        start); cached, read-only."""
        cached = self._lower.get(first)
        if cached is None:
            _, _, lbg, _ = self._nlp.bounds(first)
            cached = self._lower[first] = lbg[self.nlp_rows]
            cached.flags.writeable = False
        return cached

    def row(self, r: int) -> tuple[NDArray[np.intp], Vector]:
        """(columns, values) of row r of the Jacobian."""
        jac = self.jacobian
        start, end = jac.indptr[r], jac.indptr[r + 1]
        return jac.indices[start:end], jac.data[start:end]


@dataclass(frozen=True)
class _RowFunctions:
    """The rows' function ``values`` (w, p) -> (c (m), J: the Jacobian's nonzeros in CSR
    order, with ``columns`` and ``indptr``)."""

    values: ca.Function
    columns: NDArray[np.intp]
    indptr: NDArray[np.intp]


def _flat_rows(nlp: PinnedNlp) -> _RowFunctions:
    """The rows as the NLP's own SX expressions and their Jacobian by CasADi's symbolic
    differentiation (cheap for node rows; a row inside an interval flattens the model's RK4
    step: the choice for small models)."""
    rows = [int(r) for r in nlp.constraint_rows]
    g = nlp.g[rows] if rows else ca.SX(0, 1)
    jac_t = ca.jacobian(g, nlp.w).T  # CSC of J' = CSR of J
    values = ca.Function("robotmpc_sqp_constraints", [nlp.w, nlp.p], [g, jac_t], ["w", "p"], ["c", "J"])
    sparsity = jac_t.sparsity()
    return _RowFunctions(
        values,
        np.asarray(sparsity.row(), dtype=np.intp),
        np.asarray(sparsity.colind(), dtype=np.intp),
    )


@dataclass(frozen=True)
class _RowPoint:
    """Where a group of rows (one constraint at one point) sits: interval k (N: the end
    node), the fraction of the interval (0: the node itself), its first row and its size."""

    constraint: int
    k: int
    fraction: float
    row: int
    size: int


def _row_points(nlp: PinnedNlp) -> list[_RowPoint]:
    """The row groups in the NLP's row order (``transcription._path_constraints``: per
    interval, per constraint, the node (k > 0), then its intermediate points; the end node
    last)."""
    points: list[_RowPoint] = []
    row = 0
    constraints = nlp.problem.constraints
    for k in range(nlp.N + 1):
        for index, c in enumerate(constraints):
            places = [0.0] if k > 0 else []
            if k < nlp.N:
                places += [j / (c.intermediate + 1) for j in range(1, c.intermediate + 1)]
            for fraction in places:
                points.append(_RowPoint(index, k, fraction, row, c.size))
                row += c.size
    return points


def _inside_state(nlp: PinnedNlp, chained: ChainedJacobian | None, fraction: float) -> ca.Function:
    """(z = [x; u] (nz), theta) -> (x_mid, S = dx_mid/dz (nx, nz)): the state a fraction of
    an interval after its node by one RK4 step. ``chained``: on the variational equation (MX,
    the ODE a function call); None: the ODE inlined (SX), as the transcription writes it."""
    nx, nu_ = nlp.nx, nlp.nu
    h = fraction * nlp.problem.h
    model = nlp.problem.model
    symbol: Any = ca.SX if chained is None else ca.MX
    z, theta = symbol.sym("z", nx + nu_), symbol.sym("theta", nlp.n_theta)
    if chained is None:
        ode = held_parameters(parametric_ode(model))
        x_mid = _RK4.interval(ode, z[:nx], ca.vertcat(z[nx:], theta), h, "row").x_end
        return ca.Function("inside", [z, theta], [x_mid, ca.jacobian(x_mid, z)])
    variational = _variational_ode(chained.ode.function(model), nx, nu_)
    start = ca.vertcat(z[:nx], ca.vec(ca.DM.eye(nx)), ca.DM.zeros(nx * nu_, 1))
    end = _RK4.interval(variational, start, ca.vertcat(z[nx:], theta), h, "row").x_end
    return ca.Function("inside", [z, theta], [end[:nx], ca.reshape(end[nx:], nx, nx + nu_)])


def _chained_rows(nlp: PinnedNlp, chained: ChainedJacobian) -> _RowFunctions:
    """The rows with the state inside an interval by RK4 on the variational equation (the ODE
    and its Jacobian one function, as ``ChainedJacobian`` does for the stage): c and
    J = dc/dx (x_mid) dx_mid/dz exactly."""
    problem = nlp.problem
    nx, nu_, h = nlp.nx, nlp.nu, problem.h
    nz = nx + nu_
    w, p = ca.MX.sym("w", nlp.layout.size), ca.MX.sym("p", nlp.p.numel())
    theta = p[p.numel() - nlp.n_theta :]
    pieces = [_row_derivatives(c.function) for c in problem.constraints]
    inside: dict[float, ca.Function] = {}
    values, jac_rows = [], []
    columns: list[int] = []
    indptr = [0]
    for point in _row_points(nlp):
        c_fun, jac_fun, _ = pieces[point.constraint]
        t = problem.t0 + (point.k + point.fraction) * h
        if point.fraction == 0.0:
            x = w[point.k * nz : point.k * nz + nx]
            values.append(c_fun(x, t))
            jac = jac_fun(x, t)  # (m, nx)
            width = nx
        else:
            if point.fraction not in inside:
                inside[point.fraction] = _inside_state(nlp, chained, point.fraction)
            x_mid, S = inside[point.fraction](w[point.k * nz : (point.k + 1) * nz], theta)
            values.append(c_fun(x_mid, t))
            jac = ca.mtimes(jac_fun(x_mid, t), S)  # (m, nz)
            width = nz
        jac_rows.append(ca.vec(jac.T))  # row by row: CSR order
        for _ in range(point.size):
            columns += list(range(point.k * nz, point.k * nz + width))
            indptr.append(indptr[-1] + width)
    c_all = ca.vertcat(*values) if values else ca.MX(0, 1)
    j_all = ca.vertcat(*jac_rows) if jac_rows else ca.MX(0, 1)
    value_function = ca.Function("robotmpc_sqp_constraints", [w, p], [c_all, j_all], ["w", "p"], ["c", "J"])
    return _RowFunctions(
        value_function, np.asarray(columns, dtype=np.intp), np.asarray(indptr, dtype=np.intp)
    )


def _point_curvature(
    nlp: PinnedNlp, constraint: int, fraction: float, chained: ChainedJacobian | None
) -> ca.Function:
    """The Hessian of nu' c for one constraint at one kind of point: at a node
    (x, t, nu) -> (nx, nx); inside an interval (z, theta, t, nu) -> (nz, nz), exact through
    the RK4 step (``chained`` None) or S' (nu' d2c/dx2) S with S = dx_mid/dz (the dynamics'
    curvature dropped, as Gauss-Newton drops it for the stage)."""
    c = nlp.problem.constraints[constraint]
    _, _, hess_fun = _row_derivatives(c.function)
    name = f"robotmpc_sqp_row_curvature_{constraint}_{round(fraction * 1e6)}"
    if fraction == 0.0:
        x, t, nu = ca.SX.sym("x", nlp.nx), ca.SX.sym("t"), ca.SX.sym("nu", c.size)
        return ca.Function(name, [x, t, nu], [hess_fun(x, t, nu)], ["x", "t", "nu"], ["H"])
    symbol: Any = ca.SX if chained is None else ca.MX
    z, theta = symbol.sym("z", nlp.nx + nlp.nu), symbol.sym("theta", nlp.n_theta)
    t, nu = symbol.sym("t"), symbol.sym("nu", c.size)
    x_mid, S = _inside_state(nlp, chained, fraction)(z, theta)
    if chained is None:
        hessian = ca.hessian(ca.dot(nu, c.function(x_mid, t)), z)[0]
    else:
        hessian = ca.mtimes([S.T, hess_fun(x_mid, t, nu), S])
    return ca.Function(name, [z, theta, t, nu], [ca.densify(hessian)], ["z", "theta", "t", "nu"], ["H"])


class RowCurvature:
    """The Hessian of nu' c in the QP's blocks, evaluated only at the points whose rows have
    a nonzero multiplier (the others add nothing): ``evaluate(w, nu)`` sets ``H_stages``
    (nz x nz N, column-major, the KKT function's input) and ``H_end`` (nx x nx). One compiled
    function per constraint and kind of point (a node, each fraction inside an interval),
    called per active point: on the Panda with 33 link rows per node the whole Hessian took
    1.5 ms a linearisation, one point 0.02 ms."""

    def __init__(self, nlp: PinnedNlp, options: SqpOptions, chained: ChainedJacobian | None) -> None:
        nx, nz, N = nlp.nx, nlp.nx + nlp.nu, nlp.N
        self._nx, self._nz, self._n_theta = nx, nz, nlp.n_theta
        self._t0, self._h = nlp.problem.t0, nlp.problem.h
        self._points = _row_points(nlp)
        sizes = [point.size for point in self._points]
        self._point_of_row = np.repeat(np.arange(len(self._points)), sizes).astype(np.intp)
        self._kinds: dict[tuple[int, float], FunctionBuffer] = {}
        self.compile_time_s = 0.0
        self.compiled = True
        for point in self._points:
            key = (point.constraint, point.fraction)
            if key not in self._kinds:
                built = compile_function(
                    _point_curvature(nlp, *key, chained), enabled=options.compile, optimize=options.optimize
                )
                self._kinds[key] = FunctionBuffer(built.function)
                self.compile_time_s += built.compile_time_s
                self.compiled = self.compiled and built.compiled
        self.H_stages = np.zeros(nz * nz * N)
        self.H_end = np.zeros(nx * nx)
        self._stage_blocks = self.H_stages.reshape(N, nz, nz)  # views, each block column-major
        self._end_block = self.H_end.reshape(nx, nx)
        self._theta = np.zeros(nlp.n_theta)

    def set_parameters(self, p: Vector) -> None:
        """The pinned NLP's parameter vector (theta is its tail)."""
        self._theta[:] = p[len(p) - self._n_theta :]

    def evaluate(self, w: Vector, nu: Vector) -> None:
        """The blocks at w for the rows' multipliers nu (m,)."""
        self.H_stages[:] = 0.0
        self.H_end[:] = 0.0
        nx, nz = self._nx, self._nz
        for index in np.unique(self._point_of_row[np.flatnonzero(nu)]):
            point = self._points[index]
            call = self._kinds[(point.constraint, point.fraction)]
            inp = call.inp
            inp["t"][0] = self._t0 + (point.k + point.fraction) * self._h
            inp["nu"][:] = nu[point.row : point.row + point.size]
            start = point.k * nz
            if point.fraction == 0.0:
                inp["x"][:] = w[start : start + nx]
                call()
                block = call.out["H"].reshape(nx, nx)
                if point.k == len(self._stage_blocks):
                    self._end_block += block
                else:
                    self._stage_blocks[point.k][:nx, :nx] += block
            else:
                inp["z"][:] = w[start : start + nz]
                inp["theta"][:] = self._theta
                call()
                self._stage_blocks[point.k] += call.out["H"].reshape(nz, nz)


def _row_derivatives(function: ca.Function) -> tuple[ca.Function, ca.Function, ca.Function]:
    """(c(x, t), dc/dx (x, t), nu' d2c/dx2 (x, t, nu)) of a constraint function, each SX."""
    x = ca.SX.sym("x", function.size1_in(0))
    t = ca.SX.sym("t")
    c = function(x, t)
    nu = ca.SX.sym("nu", c.numel())
    return (
        ca.Function("row_c", [x, t], [c]),
        ca.Function("row_jac", [x, t], [ca.densify(ca.jacobian(c, x))]),
        ca.Function("row_hess", [x, t, nu], [ca.densify(ca.hessian(ca.dot(nu, c), x)[0])]),
    )


def _check_rows(nlp: PinnedNlp, rows: PathConstraintRows) -> None:
    """ConfigError when the chained rows are not the NLP's (at a random point)."""
    rng = np.random.default_rng(0)
    w = 0.1 * rng.standard_normal(nlp.layout.size)
    x0 = np.asarray(nlp.problem.x0, dtype=float)
    p = nlp.parameters(x0, x0, 1.0, 0)
    expected = np.asarray(
        ca.Function("rows", [nlp.w, nlp.p], [nlp.g[[int(r) for r in nlp.constraint_rows]]])(w, p)
    ).ravel()
    rows.set_parameters(p)
    rows.evaluate(w)
    if np.abs(rows.values - expected).max() > 1e-9 * max(1.0, float(np.abs(expected).max())):
        raise ConfigError("the chained path-constraint rows differ from the NLP's (an unexpected row order)")


@dataclass
class _Step:
    """A QP solution: the step, the gap multipliers, the bound multipliers (lam_x0 at the
    start), the row multipliers and the working set (key: a variable index for a bound,
    size + r for row r; value: True at an upper bound)."""

    dw: Vector
    lam: Vector
    lam_w: Vector
    nu: Vector
    working: dict[int, bool]


RowQpStep = _Step
"""The solution of a QP with rows (``ConstrainedSqpEngine.row_qp_step``)."""


class _RowActiveSet:
    """The active-set method for bounds and path-constraint rows on the last factorisation."""

    def __init__(
        self, engine: SqpEngine, rows: PathConstraintRows, *, max_active: int, max_iter: int
    ) -> None:
        self._engine = engine
        self._kkt = engine._kkt
        self._bounds = engine._bounds
        self._rows = rows
        self.size = engine.size
        self.nx = engine.nx
        self.max_active = max_active
        self.max_iter = max_iter
        self._solve = FunctionBuffer(engine._solves._linear.function)
        self._solve.bind_input("factor", self._kkt.out["factor"])  # the factorisation, shared
        self._cache: dict[int, tuple[Vector, Vector, Vector]] = {}

    def new_factorisation(self) -> None:
        """Forget the responses of the previous factorisation."""
        self._cache.clear()

    def _response(self, key: int) -> tuple[Vector, Vector, Vector]:
        """(dw, lambda, lam_x0) answering a unit gradient change along a working-set entry's
        direction (a unit vector for a bound, J_r' for row r)."""
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        solve = self._solve
        gradient = solve.inp["G"]
        gradient[:] = 0.0
        solve.inp["D0"][:] = 0.0
        if key < self.size:
            gradient[key] = 1.0
        else:
            columns, values = self._rows.row(key - self.size)
            gradient[columns] = values
        solve()
        out = solve.out
        cached = self._cache[key] = (out["dw"].copy(), out["lam_gap"].copy(), out["lam_x0"].copy())
        return cached

    def forget_rows(self) -> None:
        """Forget the rows' responses (their Jacobian changed; the factorisation did not)."""
        size = self.size
        for key in [k for k in self._cache if k >= size]:
            del self._cache[key]

    def step(
        self, w: Vector, first: int, guess: dict[int, bool], base: tuple[Vector, Vector, Vector] | None = None
    ) -> _Step | None:
        """The QP's solution from the working set ``guess``, or None when the method cannot
        (a non-positive pivot, a singular Schur system, too many active entries, no
        convergence of the working set). ``base``: the step, gap multipliers and lam_x0
        without any entry held (default the last linearisation's Riccati step; a frozen
        step's on the same factorisation)."""
        out = self._kkt.out
        dw0, lam0, lam_x00 = base or (out["dw"], out["lam_gap"], out["lam_x0"])
        if not (out["pivot"][0] > 0 and math.isfinite(float(np.abs(dw0).max()))):
            return None
        size = self.size
        rows = self._rows
        lower, upper = self._bounds.free(first)
        lbw, ubw = self._bounds.qp(first)
        row_lower = rows.lower(first)
        w_next0 = w + dw0
        with np.errstate(invalid="ignore"):
            slack0 = rows.values + rows.jacobian @ dw0 - row_lower  # inf for dropped rows
        working = {
            k: side
            for k, side in guess.items()
            if (k >= size and math.isfinite(row_lower[k - size]))
            or (k < size and k >= self.nx and math.isfinite(ubw[k] if side else lbw[k]))
        }
        added: dict[int, tuple[bool, float]] = {}
        for iteration in range(self.max_iter + _SINGLE_CHANGES):
            if not working:
                added = _violated(w_next0, lower, upper, slack0, size)
                if not added:
                    return _Step(dw0.copy(), lam0.copy(), self._lam_w({}, lam_x00), np.zeros(rows.count), {})
                working = {key: side for key, (side, _) in added.items()}
                continue
            if len(working) > self.max_active:
                return None
            keys = list(working)
            responses = [self._response(k) for k in keys]
            D = np.array([r[0] for r in responses])  # (K, size)
            schur = np.empty((len(keys), len(keys)))
            goal = np.empty(len(keys))
            for i, key in enumerate(keys):
                if key < size:
                    schur[i] = D[:, key]
                    goal[i] = (ubw[key] if working[key] else lbw[key]) - w_next0[key]
                else:
                    columns, values = rows.row(key - size)
                    schur[i] = D[:, columns] @ values
                    goal[i] = -slack0[key - size]
            nu = _schur_solve(schur, goal)
            if nu is None:
                # Dependent directions (e.g. a row and a bound on the same variable, both
                # violated): keep only the most violated of the entries just added.
                if len(added) <= 1:
                    return None
                worst = max(added, key=lambda key: added[key][1])
                for key in added:
                    if key != worst:
                        del working[key]
                added = {worst: added[worst]}
                continue
            change = nu @ D
            dw = dw0 + change
            if not math.isfinite(float(np.abs(dw).max())):
                return None
            with np.errstate(invalid="ignore"):
                slack = slack0 + rows.jacobian @ change
            # After max_iter block updates, one change at a time (block updates can cycle
            # among closely coupled rows: a node and the points inside its interval).
            single = iteration >= self.max_iter
            changed = _update(working, keys, nu, w + dw, lower, upper, slack, size, single=single)
            if changed is not None:
                added = changed
                continue
            lam = lam0 + nu @ np.array([r[1] for r in responses])
            lam_x0 = lam_x00 + nu @ np.array([r[2] for r in responses])
            row_nu = np.zeros(rows.count)
            bound_keys, bound_nu = [], []
            for key, value in zip(keys, nu, strict=True):
                if key < size:
                    bound_keys.append(key)
                    bound_nu.append(value)
                else:
                    row_nu[key - size] = value
            lam_w = self._lam_w(dict(zip(bound_keys, bound_nu, strict=True)), lam_x0)
            return _Step(dw, lam, lam_w, row_nu, working)
        return None

    def _lam_w(self, bound_nu: dict[int, float], lam_x0: Vector) -> Vector:
        """lam_w: lam_x0 at the pinned start, nu at the held bounds, else 0."""
        lam_w = np.zeros(self.size)
        lam_w[: self.nx] = lam_x0
        for key, value in bound_nu.items():
            lam_w[key] = value
        return lam_w


def _violated(
    w_next: Vector, lower: Vector, upper: Vector, slack: Vector, size: int
) -> dict[int, tuple[bool, float]]:
    """The bounds w_next violates and the rows whose slack is negative (keys as ``_Step``'s):
    key -> (side, by how much)."""
    violated = {int(i): (False, float(lower[i] - w_next[i])) for i in np.flatnonzero(w_next < lower)}
    violated.update({int(i): (True, float(w_next[i] - upper[i])) for i in np.flatnonzero(w_next > upper)})
    violated.update(
        {size + int(r): (False, float(-slack[r])) for r in np.flatnonzero(slack < -FEASIBILITY_TOL)}
    )
    return violated


def _schur_solve(schur: Vector, goal: Vector) -> Vector | None:
    """schur^-1 goal, or None when the Schur system is singular (condition above 1e12 once
    scaled to a unit diagonal: bounds and rows of different units)."""
    if schur.shape[0] == 1:
        value = schur[0, 0]
        return np.asarray(goal / value, dtype=np.float64) if abs(value) > 0 else None
    scale = np.sqrt(np.abs(np.diag(schur)))
    if not np.all(scale > 0) or np.linalg.cond(schur / np.outer(scale, scale)) > 1e12:
        return None
    return np.asarray(np.linalg.solve(schur, goal), dtype=np.float64)


def _update(
    working: dict[int, bool],
    keys: list[int],
    nu: Vector,
    w_next: Vector,
    lower: Vector,
    upper: Vector,
    slack: Vector,
    size: int,
    *,
    single: bool = False,
) -> dict[int, tuple[bool, float]] | None:
    """Drop the held entries whose multiplier has the wrong sign and add the violated ones,
    in place; returns the added ones, or None when there is nothing to change (the step is
    the QP's solution). ``single``: only the worst of them (the most wrong multiplier, else
    the most violated entry)."""
    added = _violated(w_next, lower, upper, slack, size)
    for key in keys:
        added.pop(key, None)
    tol = 1e-12 * max(1.0, float(np.abs(nu).max()))
    signed = {key: (-value if working[key] else value) for key, value in zip(keys, nu, strict=True)}
    wrong = [key for key, value in signed.items() if value > tol]
    if not (added or wrong):
        return None
    if single:
        if wrong:
            wrong, added = [max(wrong, key=lambda key: signed[key])], {}
        else:
            worst = max(added, key=lambda key: added[key][1])
            added = {worst: added[worst]}
    for key in wrong:
        del working[key]
    working.update({key: side for key, (side, _) in added.items()})
    return added


@dataclass
class _Iterate:
    w: Vector
    lam: Vector
    lam_w: Vector
    nu: Vector
    working: dict[int, bool]
    max_iter: int
    iterations: int = 0
    qp_calls: int = 0
    step_norm: float = math.inf
    gap_norm: float = math.inf
    stationarity: float = math.inf
    violation: float = math.inf
    bound_violation: float = math.nan
    frozen_taken: bool = False
    frozen_steps: int = 0


class ConstrainedSqpEngine(SqpEngine):
    """``SqpEngine`` on a pinned NLP with path constraints (see the module docstring).

    Built on the NLP's problem without its constraints (the compiled stage, KKT and
    Riccati functions are the plain engine's) plus ``PathConstraintRows``; ``nlp`` is the
    constrained NLP. Frozen steps (``SqpOptions.frozen_steps``) hold the Hessian and the
    dynamics' Jacobian of the last linearisation and linearise the rows at the iterate.
    """

    row_curvature = True

    def __init__(self, nlp: PinnedNlp, options: SqpOptions | None = None) -> None:
        started = time.perf_counter()
        options = options or SqpOptions()
        plain = dataclasses.replace(nlp, problem=dataclasses.replace(nlp.problem, constraints=()))
        super().__init__(plain, options)
        self.options = options
        self.nlp = nlp
        self.rows = PathConstraintRows(nlp, options)
        self.compiled = self.compiled and self.rows.compiled
        self.compile_time_s += self.rows.compile_time_s
        self._row_qp = _RowActiveSet(
            self, self.rows, max_active=options.max_active, max_iter=options.max_active_set_iter
        )
        curvature = self.rows.curvature  # the rows' curvature enters H in place
        self._kkt.bind_input("H_stages", curvature.H_stages)
        self._kkt.bind_input("H_end", curvature.H_end)
        self.build_time_s = time.perf_counter() - started

    @property
    def dual_size(self) -> int:
        """Length of the engine's dual vector [lambda; nu]."""
        return self.nx * self.N + self.rows.count

    def multipliers_from_nlp(self, lam_g: Vector) -> Vector:
        """[lambda; nu] from the pinned NLP's lam_g (gaps x_{i+1} - F: opposite sign)."""
        lam_g = np.asarray(lam_g, dtype=float)
        return np.concatenate([-lam_g[self.nlp.gap_rows], lam_g[self.rows.nlp_rows]])

    def nlp_multipliers(self, lam_gap: Vector, lam_w: Vector) -> tuple[Vector, Vector]:
        """(lam_w, lam_g) of the pinned NLP from the engine's [lambda; nu] and bound multipliers."""
        n_gap = self.nx * self.N
        bounds, lam_g = super().nlp_multipliers(lam_gap[:n_gap], lam_w)
        lam_g[self.rows.nlp_rows] = lam_gap[n_gap:]
        return bounds, lam_g

    def _row_guess(self, nu: Vector, first: int) -> dict[int, bool]:
        """The rows with a significant multiplier that apply to the tail."""
        if not nu.size:
            return {}
        threshold = 1e-6 * max(1.0, float(np.abs(nu).max()))
        lower = self.rows.lower(first)
        return {
            self.size + int(r): False
            for r in np.flatnonzero(np.abs(nu) > threshold)
            if math.isfinite(lower[r])
        }

    # -- one linearisation and its QP, for the real-time iteration (robotmpc.control.rti) --

    def linearize_rows(
        self,
        w: Vector,
        dual: Vector,
        x0: Vector,
        x_target: Vector,
        weight: float,
        first: int,
        theta: ArrayLike | None = None,
    ) -> None:
        """The QP of the iterate (w (size,), [lambda; nu] (dual_size,)) for the tail from
        ``first`` and the start x0 (nx,): the rows and their Jacobian at w, their curvature
        with nu, and the KKT factorisation (Gauss-Newton where the exact Hessian is not
        convex on the dynamics)."""
        self.set_problem(x0, x_target, weight, first, theta)
        self.rows.set_parameters(self.nlp.parameters(x0, x_target, weight, first, theta))
        n_gap = self.nx * self.N
        self.rows.evaluate(w)
        self.rows.evaluate_curvature(w, dual[n_gap:])
        self._kkt.inp["w"][:] = w
        self._kkt.inp["lam"][:] = dual[:n_gap]
        self._linearize_convex()
        self._row_qp.new_factorisation()

    def row_qp_step(
        self, w: Vector, first: int, guess: dict[int, bool], base: tuple[Vector, Vector, Vector] | None = None
    ) -> RowQpStep | None:
        """The last linearisation's QP with its bounds and rows by the active-set method from
        the working set ``guess``, or None when it cannot. ``base``: the bound-free step
        (dw, lambda, lam_x0) it starts from (default the linearisation's; for another start
        state, the linearisation's plus ``start_responses`` times the start's change)."""
        return self._row_qp.step(w, first, guess, base)

    def entry_responses(self, keys: list[int]) -> tuple[Vector, Vector, Vector]:
        """How the bound-free step answers a unit gradient change along each working-set
        entry (a unit vector for a bound, J_r' for row r; keys as ``RowQpStep.working``'s):
        rows of (dw, lambda, lam_x0), cached per linearisation."""
        responses = [self._row_qp._response(key) for key in keys]
        widths = (self.size, self.nx * self.N, self.nx)
        dw, lam, lam_x0 = (
            np.array([r[i] for r in responses]).reshape(len(keys), widths[i]) for i in range(3)
        )
        return dw, lam, lam_x0

    def working_set_from(self, lam_w: Vector | None, dual: Vector, first: int) -> dict[int, bool]:
        """The bounds and rows with a significant multiplier in lam_w and [lambda; nu], as the
        warm start's working set of ``solve``."""
        guess = self.working_set_guess(lam_w, first)
        guess.update(self._row_guess(np.asarray(dual)[self.nx * self.N :], first))
        return guess

    def solve(
        self,
        x0: Vector,
        x_target: Vector,
        weight: float,
        first: int,
        w: Vector,
        lam_gap: Vector,
        lam_w0: Vector | None = None,
        theta: ArrayLike | None = None,
        *,
        max_iter: int | None = None,
    ) -> ConstrainedSqpOutcome:
        """Full-step SQP from (w, [lambda; nu]) until converged or ``max_iter`` (as
        ``SqpEngine.solve``; ``lam_gap`` may also be lambda alone: nu then starts at 0)."""
        started = time.perf_counter()
        self.set_problem(x0, x_target, weight, first, theta)
        self.rows.set_parameters(self.nlp.parameters(x0, x_target, weight, first, theta))
        dual = np.asarray(lam_gap, dtype=float)
        n_gap = self.nx * self.N
        nu = dual[n_gap:].copy() if dual.size == self.dual_size else np.zeros(self.rows.count)
        guess = self.working_set_from(lam_w0, dual, first)
        it = _Iterate(
            w=np.array(w, dtype=float),
            lam=dual[:n_gap].copy(),
            lam_w=np.zeros(self.size),
            nu=nu,
            working=guess,
            max_iter=max_iter or self.options.max_iter,
        )
        converged = self._iterate_rows(it, first)
        # The verdict: the KKT residuals of this problem at the end point, afresh.
        converged = self._verified_rows(it, first) and converged
        if not converged:
            self._factor_of = None  # an unconverged solve's factorisation starts no later solve
        return ConstrainedSqpOutcome(
            w=it.w,
            lam_gap=np.concatenate([it.lam, it.nu]),
            lam_w=it.lam_w.copy(),
            converged=converged,
            iterations=it.iterations,
            qp_calls=it.qp_calls,
            frozen_steps=it.frozen_steps,
            solve_time_s=time.perf_counter() - started,
            step_norm=it.step_norm,
            gap_norm=it.gap_norm,
            stationarity=it.stationarity,
            bound_violation=it.bound_violation,
            violation=it.violation,
            active_rows=sum(1 for k in it.working if k >= self.size),
        )

    def _iterate_rows(self, it: _Iterate, first: int) -> bool:
        """Full steps (and, with ``frozen_steps``, steps on the stored factorisation) from
        ``it`` until converged (True) or given up (False)."""
        options = self.options
        inp = self._kkt.inp
        self.rows.evaluate(it.w)
        frozen_left = 0
        while True:
            inp["w"][:] = it.w
            inp["lam"][:] = it.lam
            if frozen_left:
                verdict = self._frozen_rows_step(it, first)
                if verdict is not None:
                    return verdict
                frozen_left = frozen_left - 1 if it.frozen_taken else 0
                if it.frozen_taken:
                    continue
            elif it.iterations and it.step_norm <= options.step_tol and self._converged_rows(it, first):
                return True
            if it.iterations == it.max_iter:
                return False
            self.rows.evaluate_curvature(it.w, it.nu)
            self._linearize_convex()
            self._row_qp.new_factorisation()
            it.gap_norm = float(self._kkt.out["checks"][0])
            it.iterations += 1
            if not self._finite_linearisation():
                return False
            if not self._take(it, self._row_qp.step(it.w, first, it.working)):
                return False
            frozen_left = options.frozen_steps if self._frozen is not None else 0

    def _take(self, it: _Iterate, step: _Step | None) -> bool:
        """Move the iterate by a QP's step; False when there is none, or it is not finite or
        longer than the trust radius."""
        if step is None:
            return False
        it.qp_calls += bool(step.working)
        it.step_norm = float(np.abs(step.dw).max())
        if not (math.isfinite(it.step_norm) and it.step_norm <= self.options.trust_radius):
            return False
        it.w += step.dw
        it.lam[:] = step.lam
        it.lam_w[:] = step.lam_w
        it.nu[:] = step.nu
        it.working = step.working
        self.rows.evaluate(it.w)
        return True

    def _frozen_rows_step(self, it: _Iterate, first: int) -> bool | None:
        """At the iterate: True when the last step converged, False when out of iterations,
        else None, having taken the step on the stored factorisation (with the rows
        linearised at the iterate) when it is at most ``_FROZEN_CONTRACTION`` times the step
        before (``it.frozen_taken``)."""
        frozen = self._frozen
        assert frozen is not None
        self._kkt.inp["lam_w"][:] = it.lam_w + self.rows.jacobian_t @ it.nu
        frozen()
        gap, stationarity = (float(v) for v in frozen.out["checks"][:2])
        it.frozen_taken = False
        if it.step_norm <= self.options.step_tol and self._kkt_point(it, first, gap, stationarity):
            return True
        if it.iterations == it.max_iter:
            return False
        self._row_qp.forget_rows()
        out = frozen.out
        step = self._row_qp.step(it.w, first, it.working, (out["dw"], out["lam_gap"], out["lam_x0"]))
        if step is None:
            return None
        length = float(np.abs(step.dw).max())
        if not (
            math.isfinite(length) and length <= max(_FROZEN_CONTRACTION * it.step_norm, self.options.step_tol)
        ):
            return None
        it.iterations += 1
        it.frozen_steps += 1
        it.frozen_taken = self._take(it, step)
        return None

    def _verified_rows(self, it: _Iterate, first: int) -> bool:
        """The KKT test of the end point afresh: the rows, the gap and the Lagrangian gradient
        evaluated there (``_converged_rows``), its bounds and start state, all finite; the
        residuals are recorded in ``it``."""
        inp = self._kkt.inp
        inp["w"][:] = it.w
        inp["lam"][:] = it.lam
        finite = bool(np.isfinite(it.nu).all())
        if finite:
            self.rows.evaluate(it.w)
        passed = finite and self._converged_rows(it, first)
        residuals = self._residuals(it.w, it.lam, it.lam_w, first, it.gap_norm, it.stationarity)
        it.bound_violation = residuals.bound_violation
        return passed and residuals.within(self.options) and math.isfinite(it.violation)

    def _converged_rows(self, it: _Iterate, first: int) -> bool:
        """The convergence test at the iterate (rows evaluated there), by the check function."""
        self._kkt.inp["lam_w"][:] = it.lam_w + self.rows.jacobian_t @ it.nu
        self._check()
        gap, stationarity = (float(v) for v in self._check.out["checks"])
        return self._kkt_point(it, first, gap, stationarity)

    def _kkt_point(self, it: _Iterate, first: int, gap: float, stationarity: float) -> bool:
        """Records the gap and stationarity (with the bound and row multipliers) at the
        iterate; True when they, the rows' violation and the multipliers' dual feasibility
        pass the tolerances."""
        rows = self.rows
        lower = rows.lower(first)
        applies = np.isfinite(lower)
        values = rows.values
        it.violation = float(np.max(lower[applies] - values[applies], initial=0.0))
        it.gap_norm, it.stationarity = gap, stationarity
        options = self.options
        return (
            math.isfinite(gap)
            and math.isfinite(stationarity)
            and gap <= options.gap_tol
            and stationarity <= options.stationarity_tol
            and it.violation <= options.gap_tol
            and self.dual_feasible(it.w, it.lam_w, first)
            and _rows_dual_feasible(it.nu, values, lower)
        )


def _rows_dual_feasible(nu: Vector, values: Vector, lower: Vector) -> bool:
    """nu <= 0 on every row, zero off its constraint and on rows that do not apply."""
    if not nu.any():
        return True
    tol = 1e-9 * max(1.0, float(np.abs(nu).max()))
    with np.errstate(invalid="ignore"):
        on_row = values - lower <= _AT_ROW
    return not bool(np.any(nu > tol) or np.any(~on_row & (np.abs(nu) > tol)))


def sqp_engine(nlp: PinnedNlp, options: SqpOptions | None = None) -> SqpEngine:
    """The compiled SQP of a pinned NLP: ``ConstrainedSqpEngine`` when its problem has path
    constraints, ``SqpEngine`` otherwise."""
    if nlp.problem.constraints:
        return ConstrainedSqpEngine(nlp, options)
    return SqpEngine(nlp, options)
