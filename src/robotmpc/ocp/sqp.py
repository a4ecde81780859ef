"""A compiled SQP engine on the pinned fixed-size problem: exact-Hessian QPs, one C call each.

The engine linearises the pinned problem (``robotmpc.ocp.pinned``) at a primal-dual point and
solves the QP

    min  1/2 dw' H dw + grad' dw
    s.t. A dw = -gap,  lbw - w <= dw <= ubw - w

with H the exact Hessian of the Lagrangian (block diagonal, 6x6 per stage), A the gap
Jacobians [dF/dx, dF/du, -I] in stage order, and the start state pinned by equal bounds on
x_0. The stage function (F, its Jacobian and the Hessian of lambda' F; an elapsed stage is
switched to trivial code), the assembly of H, A and the gradient, and a Riccati recursion
that solves the QP without its inequality bounds (stage functions chained by ``mapaccum``)
are code-generated into one C function, so that a linearisation and its Newton step are one
call through a ``FunctionBuffer`` on preallocated numpy arrays.

When the Riccati step meets the bounds it *is* the QP's solution (no inequality is active).
Otherwise a primal-dual active-set method solves the QP on the same factorisation: the
bounds of a working set are held as equalities through a small Schur system whose columns
are further solves with the factorisation (one compiled call for up to two bounds, the
common case), and the working set is corrected until the step is primal and dual feasible;
it starts from the previous iteration's set, or the warm start's. CasADi's ``qrqp`` (or
``hpipm``) solves the QP only when that method cannot (a non-positive pivot, too many active
bounds, no convergence of the working set). The Riccati step is affine in the start state,
and its derivative ``d dw / d x0`` comes from the factorisation too: the real-time
iteration's feedback is that affine law (``robotmpc.control.rti``). Convergence is tested at the
new point by a cheaper function (gap and Lagrangian gradient, no Hessian).

Here the gap is written g_i = F(x_i, u_i) - x_{i+1} with multiplier lambda_i
(L = f + lambda' g); the pinned NLP of IPOPT writes x_{i+1} - F with multiplier -lambda_i.

An engine object holds its buffers: one per controller, not shared between threads.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.two_link import N_INPUTS, N_STATES
from robotmpc.ocp.codegen import compile_function
from robotmpc.ocp.pinned import PinnedNlp
from robotmpc.ocp.problems import SoftTerminal

__all__ = ["QpSolver", "SqpEngine", "SqpOptions", "SqpOutcome"]

_NZ = N_STATES + N_INPUTS
_FAST_ACTIVE = 2  # working sets up to this size are tried in one compiled call
_FEASIBILITY_TOL = 1e-9  # a step's end point may exceed a bound by this much
_MAX_ACTIVE = 64  # the most bounds the active-set method may hold (its Schur system's size)


class _StepKind(enum.Enum):
    RICCATI = "riccati"  # no bound active: the bound-free Riccati step
    ACTIVE_SET = "active-set"  # bounds active, solved on the Riccati factorisation
    QP_SOLVER = "qp-solver"  # bounds active, solved by the conic QP solver


class QpSolver(enum.Enum):
    """The QP solver of an SQP iteration (CasADi conic plugins)."""

    QRQP = "qrqp"
    """CasADi's active-set solver on the sparse KKT system (fastest here)."""
    HPIPM = "hpipm"
    """HPIPM's Riccati-based interior-point method (OCP structure detected by CasADi)."""


@dataclass(frozen=True)
class SqpOptions:
    """Options of the SQP engine.

    Parameters
    ----------
    qp_solver: the QP solver, for the iterations whose bound-free Riccati step violates a
        bound (or meets a non-positive pivot) and the active-set method cannot solve.
    active_set: solve QPs with active bounds by a primal-dual active-set method on the
        Riccati factorisation first (exact; the QP solver only when it cannot).
    max_active: the most bounds that method holds active at once (at most 64); each costs
        one more linear solve on the factorisation per working set.
    The converged point must also be dual feasible: a bound multiplier is zero off its
    bound and has the sign of its side on it (QP solvers' steps are not trusted on that).
    max_active_set_iter: its working-set updates before it gives up.
    max_iter: SQP iterations before the solve counts as not converged (the controller then
        falls back to IPOPT).
    step_tol: converged when max |dw| <= step_tol (rad, rad/s, N m) ...
    gap_tol: ... and max |gap| <= gap_tol (rad, rad/s) ...
    stationarity_tol: ... and the Lagrangian gradient's max norm is at most this times
        max(1, max |gradient of the cost|).
    trust_radius: a full step longer than this (max |dw|, mixed units: N m, rad, rad/s)
        means the warm start was not near a solution: the solve stops unconverged (and the
        controller falls back to IPOPT) rather than jump to another local optimum.
    compile: code-generate and compile the QP data function (cached on disk).
    """

    qp_solver: QpSolver = QpSolver.QRQP
    active_set: bool = True
    max_active: int = _MAX_ACTIVE
    max_active_set_iter: int = 10
    max_iter: int = 10
    step_tol: float = 1e-4
    gap_tol: float = 1e-7
    stationarity_tol: float = 1e-6
    trust_radius: float = 250.0
    compile: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.qp_solver, QpSolver):
            raise ConfigError(f"`qp_solver` must be a QpSolver, got {self.qp_solver!r}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ConfigError(f"SQP `max_iter` must be an integer >= 1, got {self.max_iter!r}")
        if not isinstance(self.active_set, bool):
            raise ConfigError(f"SQP `active_set` must be a bool, got {self.active_set!r}")
        for name, top in (("max_active", _MAX_ACTIVE), ("max_active_set_iter", 1000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
                raise ConfigError(f"SQP `{name}` must be an integer in 1..{top}, got {value!r}")
        for name in ("step_tol", "gap_tol", "stationarity_tol", "trust_radius"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"SQP `{name}` must be a finite number > 0, got {value!r}")

    def conic_options(self) -> dict[str, Any]:
        """The conic option dictionary (the one place that spells QP solver options)."""
        if self.qp_solver is QpSolver.HPIPM:
            return {"hpipm": {"mode": "speed", "iter_max": 100}, "error_on_fail": False}
        return {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}


@dataclass(frozen=True)
class SqpOutcome:
    """The end of an SQP solve: iterate, multipliers, and whether it converged.

    ``qp_calls`` counts the iterations whose QP had active bounds (solved by the active-set
    method or the QP solver), ``qp_solver_calls`` those of them the QP solver solved.
    """

    w: NDArray[np.float64]
    lam_gap: NDArray[np.float64]
    lam_w: NDArray[np.float64]
    converged: bool
    iterations: int
    qp_calls: int
    solve_time_s: float
    step_norm: float
    gap_norm: float
    stationarity: float
    qp_solver_calls: int = 0


_FACTOR = 2 * N_STATES * N_STATES + 2 * N_STATES * N_INPUTS + N_INPUTS * N_INPUTS  # per stage


def _split_factor(packed: Any) -> tuple[Any, Any, Any, Any, Any]:
    """A, B, P_{k+1}, (R + B' P B)^-1 and S + B' P A of one stage from its packed column."""
    shapes = (
        (N_STATES, N_STATES),
        (N_STATES, N_INPUTS),
        (N_STATES, N_STATES),
        (N_INPUTS, N_INPUTS),
        (N_INPUTS, N_STATES),
    )
    pieces = []
    offset = 0
    for rows, cols in shapes:
        pieces.append(ca.reshape(packed[offset : offset + rows * cols], rows, cols))
        offset += rows * cols
    A, B, P_next, R_inv, S = pieces
    return A, B, P_next, R_inv, S


def _factor_stage() -> ca.Function:
    """One step of the backward Riccati sweep: (a_k, P_{k+1}, H_k, J_k, a_k) -> (P_k, factor, pivots).

    An elapsed stage (a_k = 0: A = I, B = 0) is switched to its own, much smaller, code.
    """
    P_next = ca.SX.sym("P_next", N_STATES, N_STATES)
    Hk = ca.SX.sym("H", _NZ, _NZ)
    Jk = ca.SX.sym("J", N_STATES, _NZ)
    a = ca.SX.sym("a")

    def body(A: Any, B: Any) -> list[Any]:
        PA = ca.mtimes(P_next, A)
        Qb = Hk[:N_STATES, :N_STATES] + ca.mtimes(A.T, PA)
        Sb = Hk[N_STATES:, :N_STATES] + ca.mtimes(B.T, PA)
        Rb = Hk[N_STATES:, N_STATES:] + ca.mtimes([B.T, P_next, B])
        det = Rb[0, 0] * Rb[1, 1] - Rb[0, 1] * Rb[1, 0]
        R_inv = ca.vertcat(ca.horzcat(Rb[1, 1], -Rb[0, 1]), ca.horzcat(-Rb[1, 0], Rb[0, 0])) / det
        Pk = Qb - ca.mtimes([Sb.T, R_inv, Sb])
        packed = ca.vertcat(*[ca.vec(m) for m in (A, B, P_next, R_inv, Sb)])
        return [ca.densify(e) for e in (0.5 * (Pk + Pk.T), packed, ca.vertcat(det, Rb[0, 0]))]

    inputs = [P_next, Hk, Jk, a]
    live = ca.Function("factor_live", inputs, body(Jk[:, :N_STATES], Jk[:, N_STATES:]))
    pinned = ca.Function("factor_pinned", inputs, body(ca.SX.eye(N_STATES), ca.SX(N_STATES, N_INPUTS)))
    # Called with the switch index first: (a_k, P_{k+1}, H_k, J_k, a_k).
    return ca.Function.conditional("factor_stage", [pinned], live)


def _backward_stage() -> ca.Function:
    """The linear part of the backward sweep: (p_{k+1}, factor, q_k, r_k, c_k) -> (p_k, k_k)."""
    p_next = ca.SX.sym("p_next", N_STATES)
    packed = ca.SX.sym("factor", _FACTOR)
    q = ca.SX.sym("q", N_STATES)
    r = ca.SX.sym("r", N_INPUTS)
    c = ca.SX.sym("c", N_STATES)
    A, B, P_next, R_inv, S = _split_factor(packed)
    carried = ca.mtimes(P_next, c) + p_next
    offset = -ca.mtimes(R_inv, r + ca.mtimes(B.T, carried))
    p = q + ca.mtimes(A.T, carried) + ca.mtimes(S.T, offset)
    return ca.Function("backward_stage", [p_next, packed, q, r, c], [p, offset])


def _forward_stage() -> ca.Function:
    """The forward sweep: (dx_k, factor, k_k, c_k, p_{k+1}) -> (dx_{k+1}, du_k, lambda_k)."""
    dx = ca.SX.sym("dx", N_STATES)
    packed = ca.SX.sym("factor", _FACTOR)
    offset = ca.SX.sym("k", N_INPUTS)
    c = ca.SX.sym("c", N_STATES)
    p_next = ca.SX.sym("p_next", N_STATES)
    A, B, P_next, R_inv, S = _split_factor(packed)
    du = offset - ca.mtimes(R_inv, ca.mtimes(S, dx))
    dx_next = ca.mtimes(A, dx) + ca.mtimes(B, du) + c
    lam = ca.mtimes(P_next, dx_next) + p_next
    return ca.Function("forward_stage", [dx, packed, offset, c, p_next], [dx_next, du, lam])


def _reversed_columns(matrix: Any, width: int, count: int) -> Any:
    """The ``count`` blocks of ``width`` columns of ``matrix`` in reverse order."""
    order = [width * (count - 1 - j) + i for j in range(count) for i in range(width)]
    return matrix[:, order]


def _linear_solve(
    factor: Any, H0: tuple[Any, Any], q: Any, r: Any, c: Any, p_terminal: Any, dx0: Any
) -> tuple[Any, Any, Any]:
    """The equality-constrained QP's solution on a factorisation (``factor``: one packed column
    per stage, in stage order) for stage gradients q (4, N), r (2, N), gaps c (4, N), the
    terminal gradient and the pinned start dx0: (dw, lambda, lam_x0)."""
    N = factor.size2()
    backward = _backward_stage().mapaccum("backward_sweep", N, 1)
    forward = _forward_stage().mapaccum("forward_sweep", N, 1)
    p_rev, k_rev = backward(
        p_terminal,
        _reversed_columns(factor, 1, N),
        _reversed_columns(q, 1, N),
        _reversed_columns(r, 1, N),
        _reversed_columns(c, 1, N),
    )
    # p_rev holds p_{N-1}, ..., p_0; stage k needs p_{k+1}.
    p_next = ca.horzcat(p_rev[:, list(range(N - 2, -1, -1))], p_terminal)
    dx_next, du, lam = forward(dx0, factor, _reversed_columns(k_rev, 1, N), c, p_next)
    nodes = ca.horzcat(dx0, dx_next[:, : N - 1])
    dw = ca.vertcat(ca.vec(ca.vertcat(nodes, du)), dx_next[:, N - 1])
    A0 = ca.reshape(factor[: N_STATES * N_STATES, 0], N_STATES, N_STATES)
    H0_xx, H0_ux = H0
    lam_x0 = -(ca.mtimes(H0_xx, dx0) + ca.mtimes(H0_ux.T, du[:, 0]) + q[:, 0] + ca.mtimes(A0.T, lam[:, 0]))
    return dw, ca.vec(lam), lam_x0


class _Buffered:
    """A CasADi function evaluated through a FunctionBuffer on fixed numpy arrays."""

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer: Any
        self._buffer, self._evaluate = function.buffer()
        for i, array in enumerate(self.inputs):
            self._buffer.set_arg(i, array.data)
        for i, array in enumerate(self.outputs):
            self._buffer.set_res(i, array.data)

    def bind_input(self, i: int, array: NDArray[np.float64]) -> None:
        """Read input ``i`` from ``array`` (e.g. another function's output buffer)."""
        self.inputs[i] = array
        self._buffer.set_arg(i, array.data)

    def __call__(self) -> None:
        self._evaluate()


class SqpEngine:
    """Exact-Hessian SQP on a pinned NLP with a soft terminal and no guiding constraints."""

    def __init__(self, nlp: PinnedNlp, options: SqpOptions | None = None) -> None:
        options = options or SqpOptions()
        problem = nlp.problem
        if not isinstance(problem.terminal, SoftTerminal):
            raise ConfigError("the SQP engine needs a soft terminal (use IPOPT for an exact terminal)")
        if problem.guide is not None:
            raise ConfigError("the SQP engine does not support guiding constraints (use IPOPT)")
        started = time.perf_counter()
        self.nlp = nlp
        self.options = options
        N, h = problem.N, problem.h
        self.N = N
        self.size = nlp.layout.size
        kkt, linear, constrained, check, self._h_sparsity, self._a_sparsity = self._functions(nlp)
        functions = (kkt, linear, constrained, check)
        compiled = [compile_function(f, enabled=options.compile) for f in functions]
        self.compiled = all(c.compiled for c in compiled)
        self.compile_time_s = sum(c.compile_time_s for c in compiled)
        self._data = _Buffered(compiled[0].function)
        self._linear = _Buffered(compiled[1].function)
        self._linear.bind_input(0, self._data.outputs[8])  # the factorisation, shared
        self._active2 = _Buffered(compiled[2].function)
        for i in range(4):  # factorisation, bound-free dw, lambda, lam_x0
            self._active2.bind_input(i, self._data.outputs[(8, 4, 5, 6)[i]])
        self._check = _Buffered(compiled[3].function)
        for i in (0, 1, 2, 3):  # w, lambda, p, lam_w: the same arrays as the KKT function's
            self._check.bind_input(i, self._data.inputs[(0, 1, 2, 4)[i]])
        self._bounds: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self._free: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self._qp = ca.conic(
            "sqp_qp",
            options.qp_solver.value,
            {"h": self._h_sparsity, "a": self._a_sparsity},
            options.conic_options(),
        )
        self._qp_call = _Buffered(self._qp)
        self._qp_index = {name: i for i, name in enumerate(self._qp.name_in())}
        self._qp_out = {name: i for i, name in enumerate(self._qp.name_out())}
        # A' lambda for the stationarity check, from A's values in CasADi's column-major CCS.
        rows, cols = self._a_sparsity.get_triplet()
        self._a_rows = np.asarray(rows, dtype=np.intp)
        self._a_cols = np.asarray(cols, dtype=np.intp)
        self.h = h
        self.build_time_s = time.perf_counter() - started

    # -- construction ------------------------------------------------------------------------

    @staticmethod
    def _functions(
        nlp: PinnedNlp,
    ) -> tuple[ca.Function, ca.Function, ca.Function, ca.Function, ca.Sparsity, ca.Sparsity]:
        """(KKT data with the bound-free Riccati step and its factorisation, a linear solve on
        that factorisation, the step with two bounds held active, the convergence test, the
        sparsity of H, the sparsity of A).

        H and A are returned as their nonzeros in CasADi's column-major order.
        """
        problem = nlp.problem
        N, h = problem.N, problem.h
        x = ca.SX.sym("x", N_STATES)
        u = ca.SX.sym("u", N_INPUTS)
        lam = ca.SX.sym("lam", N_STATES)
        active = ca.SX.sym("a")
        z = ca.vertcat(x, u)
        x_next = active * nlp.step(x, u) + (1 - active) * x
        jac = ca.densify(ca.jacobian(x_next, z))
        hess = ca.densify(ca.hessian(ca.dot(lam, x_next), z)[0])
        inputs = [x, u, lam, active]
        live = ca.Function("live_stage", inputs, [x_next, jac, hess, ca.mtimes(jac.T, lam)])
        pinned_jac = ca.densify(ca.horzcat(ca.SX.eye(N_STATES), ca.SX(N_STATES, N_INPUTS)))
        pinned = ca.Function(
            "pinned_stage",
            inputs,
            [x, pinned_jac, ca.densify(ca.SX(_NZ, _NZ)), ca.densify(ca.vertcat(lam, ca.SX(N_INPUTS, 1)))],
        )
        # An elapsed stage (a = 0) is x_{i+1} = x_i: the switch skips its integrator and
        # derivatives, which are most of the cost.
        # (Mapped as it is: wrapped in another SX function both branches would be inlined.)
        stages = ca.Function.conditional("stage_switch", [pinned], live).map(N)

        size = nlp.layout.size
        w = ca.MX.sym("w", size)
        lam_gap = ca.MX.sym("lam", N_STATES * N)
        p = ca.MX.sym("p", N_STATES + 1 + N)  # x_target, weight, active mask
        x0 = ca.MX.sym("x0", N_STATES)
        lam_w_in = ca.MX.sym("lam_w", size)
        lower = ca.MX.sym("lower", size)
        upper = ca.MX.sym("upper", size)
        target, weight, mask = p[0:N_STATES], p[N_STATES], p[N_STATES + 1 :]
        Z = ca.reshape(w[: _NZ * N], _NZ, N)
        X, U = Z[:N_STATES, :], Z[N_STATES:, :]
        x_last = w[_NZ * N :]
        Lam = ca.reshape(lam_gap, N_STATES, N)
        F, J, Hs, JtL = stages(mask.T, X, U, Lam, mask.T)
        gap = ca.vec(F - ca.horzcat(X[:, 1:], x_last))
        r2 = ca.DM(2 * h * np.diag(problem.R))
        P = problem.terminal.P_matrix if isinstance(problem.terminal, SoftTerminal) else np.eye(N_STATES)
        terminal_H = 2 * weight * ca.DM(P)
        cost_block = ca.DM(ca.diagcat(ca.DM.zeros(N_STATES, N_STATES), r2))
        blocks = Hs + ca.repmat(cost_block, 1, N)  # (6, 6N), dense
        h_sparsity = ca.diagcat(*([ca.Sparsity.dense(_NZ, _NZ)] * N), ca.Sparsity.dense(N_STATES, N_STATES))
        H = ca.vertcat(ca.vec(blocks), ca.vec(terminal_H))
        # A = [blockdiag(J_k) | 0] - shifted identity, its nonzeros gathered from vec(J) and -1s.
        rows, cols, labels = [], [], []
        for k in range(N):
            for j in range(_NZ):
                for i in range(N_STATES):
                    rows.append(N_STATES * k + i)
                    cols.append(_NZ * k + j)
                    labels.append(1.0 + _NZ * N_STATES * k + N_STATES * j + i)
            for i in range(N_STATES):
                rows.append(N_STATES * k + i)
                cols.append(_NZ * (k + 1) + i)
                labels.append(1.0 + _NZ * N_STATES * N + N_STATES * k + i)
        template = ca.DM.triplet(rows, cols, ca.DM(labels), N_STATES * N, size)
        a_sparsity = template.sparsity()
        order = [int(v) - 1 for v in np.asarray(template.nonzeros())]
        A = ca.vertcat(ca.vec(J), -ca.DM.ones(N_STATES * N, 1))[order]
        r_grad = ca.mtimes(r2, U)
        terminal_grad = 2 * weight * ca.mtimes(ca.DM(P), x_last - target)
        grad = ca.vertcat(ca.vec(ca.vertcat(ca.MX(N_STATES, N), r_grad)), terminal_grad)
        # The QP without its inequality bounds, by a Riccati recursion (backward sweep, then
        # forward from the pinned start). Its solution is the QP's solution whenever it meets
        # the bounds, which the caller checks; it is affine in the start state x0.
        sweep = _factor_stage().mapaccum("factor_sweep", N, [1], [0])
        mask_rev = mask[::-1].T
        _, factor_rev, pivots = sweep(
            mask_rev, terminal_H, _reversed_columns(blocks, _NZ, N), _reversed_columns(J, _NZ, N), mask_rev
        )
        factor = _reversed_columns(factor_rev, 1, N)
        H0 = (blocks[:N_STATES, :N_STATES], blocks[N_STATES:, :N_STATES])
        dw, lam_new, lam_x0 = _linear_solve(
            factor, H0, ca.MX(N_STATES, N), r_grad, ca.reshape(gap, N_STATES, N), terminal_grad, x0 - X[:, 0]
        )
        packed = ca.vertcat(ca.vec(factor), ca.vec(H0[0]), ca.vec(H0[1]))
        # grad + A' lambda at the input multipliers (the Lagrangian gradient but for lam_w).
        shifted = ca.vertcat(ca.horzcat(ca.MX(N_STATES, 1), Lam[:, : N - 1]), ca.MX(N_INPUTS, N))
        stage_residual = JtL - shifted + ca.vertcat(ca.MX(N_STATES, N), r_grad)
        residual = ca.vertcat(ca.vec(stage_residual), terminal_grad - Lam[:, N - 1])
        # Scalars for the loop's tests, so that a bound-free iteration needs no array work in
        # Python: max |gap|, max |dw|, how far w + dw exceeds the (widened) bounds, and the
        # relative stationarity with the bound multipliers lam_w of the previous step.
        w_next = w + dw
        checks = ca.vertcat(
            ca.mmax(ca.fabs(gap)),
            ca.mmax(ca.fabs(dw)),
            ca.fmax(ca.mmax(lower - w_next), ca.mmax(w_next - upper)),
            ca.mmax(ca.fabs(residual + lam_w_in)) / ca.fmax(1, ca.mmax(ca.fabs(grad))),
        )
        kkt = ca.Function(
            "robotmpc_sqp_kkt",
            [w, lam_gap, p, x0, lam_w_in, lower, upper],
            [
                ca.densify(e)
                for e in (H, grad, A, gap, dw, lam_new, lam_x0, ca.mmin(pivots), packed, residual, checks)
            ],
            ["w", "lam", "p", "x0", "lam_w", "lower", "upper"],
            ["H", "grad", "A", "gap", "dw", "lam_gap", "lam_x0", "pivot", "factor", "residual", "checks"],
        )
        # The same factorisation for another right-hand side: a gradient perturbation G and a
        # start-state perturbation D0, no gaps.
        factor_in = ca.MX.sym("factor", packed.numel())
        G = ca.MX.sym("G", size)
        D0 = ca.MX.sym("D0", N_STATES)
        stored = ca.reshape(factor_in[: _FACTOR * N], _FACTOR, N)
        tail = factor_in[_FACTOR * N :]
        H0_in = (
            ca.reshape(tail[: N_STATES * N_STATES], N_STATES, N_STATES),
            ca.reshape(tail[N_STATES * N_STATES :], N_INPUTS, N_STATES),
        )
        G_stages = ca.reshape(G[: _NZ * N], _NZ, N)
        d_dw, d_lam, d_lam_x0 = _linear_solve(
            stored,
            H0_in,
            G_stages[:N_STATES, :],
            G_stages[N_STATES:, :],
            ca.MX(N_STATES, N),
            G[_NZ * N :],
            D0,
        )
        solve = ca.Function(
            "robotmpc_sqp_solve",
            [factor_in, G, D0],
            [ca.densify(e) for e in (d_dw, d_lam, d_lam_x0)],
            ["factor", "G", "D0"],
            ["dw", "lam_gap", "lam_x0"],
        )
        # The convergence test at a new point: max |gap| and the relative stationarity only,
        # without the Hessian and the factorisation (a quarter of the cost of the above).
        check_live = ca.Function("check_live", inputs, [x_next, ca.mtimes(jac.T, lam)])
        check_pinned = ca.Function(
            "check_pinned", inputs, [x, ca.densify(ca.vertcat(lam, ca.SX(N_INPUTS, 1)))]
        )
        F_c, JtL_c = ca.Function.conditional("check_switch", [check_pinned], check_live).map(N)(
            mask.T, X, U, Lam, mask.T
        )
        gap_c = ca.vec(F_c - ca.horzcat(X[:, 1:], x_last))
        stage_residual_c = JtL_c - shifted + ca.vertcat(ca.MX(N_STATES, N), r_grad)
        residual_c = ca.vertcat(ca.vec(stage_residual_c), terminal_grad - Lam[:, N - 1])
        check = ca.Function(
            "robotmpc_sqp_check",
            [w, lam_gap, p, lam_w_in],
            [
                ca.vertcat(
                    ca.mmax(ca.fabs(gap_c)),
                    ca.mmax(ca.fabs(residual_c + lam_w_in)) / ca.fmax(1, ca.mmax(ca.fabs(grad))),
                )
            ],
            ["w", "lam", "p", "lam_w"],
            ["checks"],
        )
        # The QP step with (at most) two bounds held active, w[i_j] + dw[i_j] = bound_j, on the
        # same factorisation: the bound-free step plus the responses to gradient changes at
        # those indices, their multipliers nu from the 2x2 Schur system; and the checks of the
        # result (the other bounds, max |dw|). Unused columns of E are zero (used_j = 0).
        dw_in = ca.MX.sym("dw", size)
        lam_in = ca.MX.sym("lam_gap", N_STATES * N)
        lam_x0_in = ca.MX.sym("lam_x0", N_STATES)
        E = ca.MX.sym("E", size, _FAST_ACTIVE)
        bound = ca.MX.sym("bound", _FAST_ACTIVE)
        used = ca.MX.sym("used", _FAST_ACTIVE)
        checked = ca.MX.sym("checked", size)
        w_c = ca.MX.sym("w", size)
        lower_c = ca.MX.sym("lower", size)
        upper_c = ca.MX.sym("upper", size)
        responses = []
        for j in range(_FAST_ACTIVE):
            E_stages = ca.reshape(E[: _NZ * N, j], _NZ, N)
            responses.append(
                _linear_solve(
                    stored,
                    H0_in,
                    E_stages[:N_STATES, :],
                    E_stages[N_STATES:, :],
                    ca.MX(N_STATES, N),
                    E[_NZ * N :, j],
                    ca.MX(N_STATES, 1),
                )
            )
        D = ca.horzcat(*[r[0] for r in responses])
        schur = ca.mtimes(E.T, D) + ca.diag(1 - used)
        rhs = used * (bound - ca.mtimes(E.T, w_c + dw_in))
        det = schur[0, 0] * schur[1, 1] - schur[0, 1] * schur[1, 0]
        nu = (
            ca.vertcat(
                schur[1, 1] * rhs[0] - schur[0, 1] * rhs[1], schur[0, 0] * rhs[1] - schur[1, 0] * rhs[0]
            )
            / det
        )
        dw_c = dw_in + ca.mtimes(D, nu)
        lam_c = lam_in + ca.mtimes(ca.horzcat(*[r[1] for r in responses]), nu)
        lam_x0_c = lam_x0_in + ca.mtimes(ca.horzcat(*[r[2] for r in responses]), nu)
        end = w_c + dw_c
        excess = ca.fmax(lower_c - end, end - upper_c) - (1 - checked) * 1e300
        constrained = ca.Function(
            "robotmpc_sqp_active2",
            [factor_in, dw_in, lam_in, lam_x0_in, E, bound, used, checked, w_c, lower_c, upper_c],
            [
                ca.densify(e)
                for e in (dw_c, lam_c, lam_x0_c, nu, ca.vertcat(ca.mmax(ca.fabs(dw_c)), ca.mmax(excess)))
            ],
            ["factor", "dw0", "lam_gap0", "lam_x00", "E", "bound", "used", "checked", "w", "lower", "upper"],
            ["dw", "lam_gap", "lam_x0", "nu", "checks"],
        )
        return kkt, solve, constrained, check, h_sparsity, a_sparsity

    # -- numbers ---------------------------------------------------------------------------

    def parameters(self, x_target: NDArray[np.float64], weight: float, first: int) -> NDArray[np.float64]:
        """The engine's parameter vector [x_target, weight, active mask]."""
        active = (np.arange(self.N) >= first).astype(float)
        return np.concatenate([x_target, [weight], active])

    def qp_bounds(self, first: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The NLP's variable bounds for a tail from ``first`` (x_0 is pinned separately);
        cached per ``first``, read-only."""
        cached = self._bounds.get(first)
        if cached is None:
            lbw, ubw, _, _ = self.nlp.bounds(first)
            lbw.flags.writeable = False
            ubw.flags.writeable = False
            cached = self._bounds[first] = (lbw, ubw)
        return cached

    def _free_bounds(self, first: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The bounds that apply to a step's end point, widened by the feasibility tolerance
        (x_0 excluded: it is pinned), cached per ``first``."""
        cached = self._free.get(first)
        if cached is None:
            lbw, ubw = self.qp_bounds(first)
            lower, upper = lbw - _FEASIBILITY_TOL, ubw + _FEASIBILITY_TOL
            lower[:N_STATES] = -np.inf
            upper[:N_STATES] = np.inf
            lower.flags.writeable = False
            upper.flags.writeable = False
            cached = self._free[first] = (lower, upper)
        return cached

    def set_problem(
        self, x0: NDArray[np.float64], x_target: NDArray[np.float64], weight: float, first: int
    ) -> None:
        """Set the start state, target, weight and tail of the next linearisations."""
        inputs = self._data.inputs
        inputs[2][:] = self.parameters(x_target, weight, first)
        inputs[3][:] = x0
        lower, upper = self._free_bounds(first)
        inputs[5][:] = lower
        inputs[6][:] = upper

    def linearize(
        self,
        w: NDArray[np.float64],
        lam_gap: NDArray[np.float64],
        p: NDArray[np.float64],
        x0: NDArray[np.float64],
    ) -> None:
        """Evaluate the QP data and its Riccati solution at (w, lambda) for the start x0
        (p: the engine's parameter vector, see ``parameters``)."""
        data = self._data
        data.inputs[0][:] = w
        data.inputs[1][:] = lam_gap
        data.inputs[2][:] = p
        data.inputs[3][:] = x0
        data()

    @property
    def riccati(self) -> tuple[NDArray, NDArray, NDArray, float, NDArray]:
        """(dw, lambda, multiplier of the pinned x_0, smallest pivot, d dw / d x0) of the last
        linearisation, without the inequality bounds (views of the engine's buffers, the
        sensitivity excepted)."""
        out = self._data.outputs
        linear = self._linear
        linear.inputs[1][:] = 0.0
        sensitivity = np.empty((self.size, N_STATES))
        for i in range(N_STATES):
            linear.inputs[2][:] = 0.0
            linear.inputs[2][i] = 1.0
            linear()
            sensitivity[:, i] = linear.outputs[0]
        return out[4], out[5], out[6], float(out[7][0]), sensitivity

    def gradient_responses(
        self, indices: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """How the last linearisation's bound-free step answers a unit increase of the cost
        gradient at each of ``indices``: rows of (dw, lambda, lam_x0)."""
        m = indices.size
        linear = self._linear
        gradient = linear.inputs[1]
        linear.inputs[2][:] = 0.0
        d_dw = np.empty((m, self.size))
        d_lam = np.empty((m, N_STATES * self.N))
        d_lam_x0 = np.empty((m, N_STATES))
        out = linear.outputs
        for j, index in enumerate(indices):
            gradient[:] = 0.0
            gradient[index] = 1.0
            linear()
            d_dw[j], d_lam[j], d_lam_x0[j] = out[0], out[1], out[2]
        return d_dw, d_lam, d_lam_x0

    def gap_and_gradient(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Gap and cost gradient of the last linearisation."""
        return self._data.outputs[3], self._data.outputs[1]

    def within_bounds(
        self, w_new: NDArray[np.float64], lbw: NDArray[np.float64], ubw: NDArray[np.float64]
    ) -> bool:
        """True when w_new meets the bounds (x_0 excepted: it is pinned)."""
        tol = _FEASIBILITY_TOL
        return bool(
            np.all(w_new[N_STATES:] >= lbw[N_STATES:] - tol)
            and np.all(w_new[N_STATES:] <= ubw[N_STATES:] + tol)
        )

    def solve_qp(
        self,
        w: NDArray[np.float64],
        lbw: NDArray[np.float64],
        ubw: NDArray[np.float64],
        x0: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The last linearisation's QP with its bounds, by the QP solver: (dw, lambda, lam_w)."""
        H, grad, A, gap = self._data.outputs[:4]
        qp = self._qp_call.inputs
        index = self._qp_index
        qp[index["h"]][:] = H
        qp[index["g"]][:] = grad
        qp[index["a"]][:] = A
        qp[index["lba"]][:] = -gap
        qp[index["uba"]][:] = -gap
        lower, upper = qp[index["lbx"]], qp[index["ubx"]]
        np.subtract(lbw, w, out=lower)
        np.subtract(ubw, w, out=upper)
        lower[:N_STATES] = x0 - w[:N_STATES]
        upper[:N_STATES] = lower[:N_STATES]
        self._qp_call()
        out = self._qp_call.outputs
        return out[self._qp_out["x"]], out[self._qp_out["lam_a"]], out[self._qp_out["lam_x"]]

    def active_set_step(
        self,
        w: NDArray[np.float64],
        first: int,
        guess: dict[int, bool] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], dict[int, bool]] | None:
        """The last linearisation's QP with its bounds by a primal-dual active-set method on
        the Riccati factorisation, or None when it cannot (then the QP solver takes over).

        Returns (dw, lambda, lam_w, working set); dw and lambda may be views of the engine's
        buffers (valid until the next linearisation). The working set maps a variable index
        to its side (True: upper bound). For a working set, the QP with those bounds as
        equalities is the bound-free step plus the responses to gradient changes at those
        indices, with multipliers nu from a small Schur system (KKT: H dw + grad + A' lambda
        + E' nu = 0). The set is updated by adding every violated bound and dropping every
        bound whose multiplier has the wrong sign until neither happens; then the step is
        the QP's solution (primal and dual feasible, complementary). It starts from
        ``guess`` (the previous iteration's set). Needs positive Riccati pivots: the QP is
        then strictly convex on the dynamics, and its solution unique.
        """
        out = self._data.outputs
        dw0, lam0, lam_x00 = out[4], out[5], out[6]
        if not (out[7][0] > 0 and math.isfinite(float(np.abs(dw0).max()))):
            return None
        lower, upper = self._free_bounds(first)
        working = dict(guess or {})
        if 0 < len(working) <= _FAST_ACTIVE:
            step = self._two_bound_step(w, first, working)
            if step is not None:
                return step
        w_next0 = w + dw0
        options = self.options
        for _ in range(options.max_active_set_iter):
            if not working:
                below = w_next0 < lower
                above = w_next0 > upper
                if not (below.any() or above.any()):
                    lam_w = np.zeros(self.size)
                    lam_w[:N_STATES] = lam_x00
                    return dw0, lam0, lam_w, working
                working = {int(i): False for i in np.flatnonzero(below)}
                working.update({int(i): True for i in np.flatnonzero(above)})
                continue
            if len(working) > options.max_active:
                return None
            indices = np.fromiter(working, dtype=np.intp, count=len(working))
            sides = np.fromiter(working.values(), dtype=bool, count=len(working))
            d_dw, d_lam, d_lam_x0 = self.gradient_responses(indices)
            schur = d_dw[:, indices].T  # d dw[indices] / d nu
            bound = np.where(sides, upper[indices] - _FEASIBILITY_TOL, lower[indices] + _FEASIBILITY_TOL)
            goal = bound - w_next0[indices]
            if not np.all(np.isfinite(goal)):
                return None  # a bound that is not there (e.g. an elapsed node's)
            if indices.size == 1:
                nu = goal / schur[0]
            else:
                try:
                    nu = np.linalg.solve(schur, goal)
                except np.linalg.LinAlgError:
                    return None
            dw = dw0 + nu @ d_dw
            if not math.isfinite(float(np.abs(dw).max())):
                return None
            w_next = w + dw
            below = w_next < lower
            above = w_next > upper
            below[indices] = False
            above[indices] = False
            # CasADi's sign convention: lam_x <= 0 at a lower bound, >= 0 at an upper one.
            tol = 1e-12 * max(1.0, float(np.abs(nu).max()))
            wrong = np.where(sides, nu < -tol, nu > tol)
            if not (below.any() or above.any() or wrong.any()):
                lam_w = np.zeros(self.size)
                lam_w[:N_STATES] = lam_x00 + nu @ d_lam_x0
                lam_w[indices] = nu
                return dw, lam0 + nu @ d_lam, lam_w, working
            for i in indices[wrong]:
                del working[int(i)]
            working.update({int(i): False for i in np.flatnonzero(below)})
            working.update({int(i): True for i in np.flatnonzero(above)})
        return None

    def _two_bound_step(
        self, w: NDArray[np.float64], first: int, working: dict[int, bool]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], dict[int, bool]] | None:
        """The step with ``working`` (at most two bounds) held active, in one compiled call, if
        it is the QP's solution (the other bounds met, the multipliers' signs right)."""
        lbw, ubw = self.qp_bounds(first)
        lower, upper = self._free_bounds(first)
        call = self._active2
        inputs, out = call.inputs, call.outputs
        E = inputs[4].reshape(_FAST_ACTIVE, self.size)
        E[:] = 0.0
        checked = inputs[7]
        checked[:] = 1.0
        inputs[6][:] = 0.0
        indices = list(working)
        for j, index in enumerate(indices):
            E[j, index] = 1.0
            inputs[5][j] = ubw[index] if working[index] else lbw[index]
            inputs[6][j] = 1.0
            checked[index] = 0.0
        if not np.all(np.isfinite(inputs[5][: len(indices)])):
            return None
        inputs[8][:] = w
        inputs[9][:] = lower
        inputs[10][:] = upper
        call()
        nu = out[3]
        scale = 1e-12 * max(1.0, float(np.abs(nu).max()))
        for j, index in enumerate(indices):
            if (nu[j] < -scale) if working[index] else (nu[j] > scale):
                return None
        if not (math.isfinite(float(out[4][0])) and out[4][1] <= 0):
            return None
        lam_w = np.zeros(self.size)
        lam_w[:N_STATES] = out[2]
        for j, index in enumerate(indices):
            lam_w[index] = nu[j]
        return out[0], out[1], lam_w, working

    def dual_feasible(self, w: NDArray[np.float64], lam_w: NDArray[np.float64], first: int) -> bool:
        """True when the bound multipliers lam_w fit the point w: zero off the bounds, <= 0 on
        a lower bound and >= 0 on an upper one (to 1e-9 relative; x_0 excepted)."""
        mu = lam_w[N_STATES:]
        if not mu.any():
            return True
        lbw, ubw = self.qp_bounds(first)
        end = w[N_STATES:]
        at_lower = end <= lbw[N_STATES:] + 1e-7
        at_upper = end >= ubw[N_STATES:] - 1e-7
        tol = 1e-9 * max(1.0, float(np.abs(lam_w).max()))
        wrong = np.where(at_lower, mu > tol, False) | np.where(at_upper, mu < -tol, False)
        wrong |= ~(at_lower | at_upper) & (np.abs(mu) > tol)
        return not bool(wrong.any())

    def working_set_guess(self, lam_w: NDArray[np.float64] | None, first: int) -> dict[int, bool]:
        """The bounds with a significant multiplier in ``lam_w`` (x_0 and bounds that do not
        apply to the tail excepted): index -> True at an upper bound."""
        if lam_w is None or lam_w.shape != (self.size,):
            return {}
        values = np.asarray(lam_w, dtype=float)
        threshold = 1e-6 * max(1.0, float(np.abs(values).max()))
        lbw, ubw = self.qp_bounds(first)
        guess: dict[int, bool] = {}
        for i in np.flatnonzero(np.abs(values) > threshold):
            upper = bool(values[i] > 0)
            if i >= N_STATES and math.isfinite(ubw[i] if upper else lbw[i]):
                guess[int(i)] = upper
        return guess if len(guess) <= self.options.max_active else {}

    def newton_step(
        self,
        w: NDArray[np.float64],
        lbw: NDArray[np.float64],
        ubw: NDArray[np.float64],
        x0: NDArray[np.float64],
        first: int,
        guess: dict[int, bool] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], _StepKind, dict[int, bool]]:
        """The QP step of the last linearisation: (dw, lambda, lam_w, how, working set).

        The bound-free Riccati step when it meets the bounds (then it is the QP's solution),
        else the active-set method's (``active_set``), else the QP solver's. The arrays may
        be views of the engine's buffers (valid until the next linearisation).
        """
        if self.options.active_set:
            step = self.active_set_step(w, first, guess)
            if step is not None:
                dw, lam, lam_w, working = step
                return dw, lam, lam_w, _StepKind.ACTIVE_SET if working else _StepKind.RICCATI, working
        else:
            out = self._data.outputs
            dw, lam = out[4], out[5]
            if out[7][0] > 0 and np.all(np.isfinite(dw)) and self.within_bounds(w + dw, lbw, ubw):
                lam_w = np.zeros(self.size)
                lam_w[:N_STATES] = out[6]
                return dw, lam, lam_w, _StepKind.RICCATI, {}
        dw, lam, lam_w = self.solve_qp(w, lbw, ubw, x0)
        return dw, lam, lam_w, _StepKind.QP_SOLVER, {}

    def stationarity(self, lam_w: NDArray[np.float64]) -> float:
        """max |grad f + A' lambda + lam_w| at the last linearisation (lambda: its input
        multipliers), relative to max(1, max |grad f|)."""
        out = self._data.outputs
        return float(np.abs(out[9] + lam_w).max() / max(1.0, float(np.abs(out[1]).max())))

    # -- a converged solve -------------------------------------------------------------------

    def solve(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        first: int,
        w: NDArray[np.float64],
        lam_gap: NDArray[np.float64],
        lam_w0: NDArray[np.float64] | None = None,
    ) -> SqpOutcome:
        """Full-step SQP from (w, lambda) until converged or ``max_iter`` (no globalisation:
        meant for warm starts near the solution; the caller falls back otherwise).

        ``lam_w0``, the bound multipliers of the warm start, gives the active-set method its
        first working set (it only changes how fast the QPs are solved, not their solutions).
        """
        options = self.options
        started = time.perf_counter()
        data = self._data
        inputs, out = data.inputs, data.outputs
        self.set_problem(x0, x_target, weight, first)
        lbw, ubw = self.qp_bounds(first)
        w = np.array(w, dtype=float)
        lam = np.array(lam_gap, dtype=float)
        working = self.working_set_guess(lam_w0, first)
        lam_w = inputs[4]
        lam_w[:] = 0.0
        checks = out[10]
        converged = False
        step_norm = gap_norm = stationarity = math.inf
        iterations = qp_calls = qp_solver_calls = 0
        test = self._check.outputs[0]
        while True:
            inputs[0][:] = w
            inputs[1][:] = lam
            if iterations and step_norm <= options.step_tol:
                # The last step was negligible: test the gap and the Lagrangian gradient at
                # the new point with the last step's multipliers (without a linearisation).
                self._check()
                gap_norm, stationarity = float(test[0]), float(test[1])
                if (
                    gap_norm <= options.gap_tol
                    and stationarity <= options.stationarity_tol
                    and self.dual_feasible(w, lam_w, first)
                ):
                    converged = True
                    break
            if iterations == options.max_iter:
                break
            data()
            gap_norm = float(checks[0])
            iterations += 1
            if (
                not working
                and checks[2] <= 0
                and out[7][0] > 0
                and checks[1] <= options.trust_radius
                and math.isfinite(float(out[4].sum()))  # (the C max ignores NaN)
            ):
                # The bound-free Riccati step meets the bounds: it is the QP's solution.
                step_norm = float(checks[1])
                w += out[4]
                lam[:] = out[5]
                lam_w[:] = 0.0
                lam_w[:N_STATES] = out[6]
                continue
            dw, lam_new, lam_x, kind, working = self.newton_step(w, lbw, ubw, x0, first, working)
            qp_calls += kind is not _StepKind.RICCATI
            qp_solver_calls += kind is _StepKind.QP_SOLVER
            step_norm = float(np.abs(dw).max())
            if not (math.isfinite(step_norm) and math.isfinite(float(np.abs(lam_new).max()))):
                break
            if step_norm > options.trust_radius:
                break
            w += dw
            lam[:] = lam_new
            lam_w[:] = lam_x
        return SqpOutcome(
            w=w,
            lam_gap=lam,
            lam_w=lam_w.copy(),
            converged=converged,
            iterations=iterations,
            qp_calls=qp_calls,
            qp_solver_calls=qp_solver_calls,
            solve_time_s=time.perf_counter() - started,
            step_norm=step_norm,
            gap_norm=gap_norm,
            stationarity=stationarity,
        )

    # -- conversions to and from the pinned NLP's multipliers ---------------------------------

    def multipliers_from_nlp(self, lam_g: NDArray[np.float64]) -> NDArray[np.float64]:
        """lambda of the engine's gaps from the pinned NLP's lam_g (x_{i+1} - F, opposite sign)."""
        return -np.asarray(lam_g, dtype=float)[self.nlp.gap_rows]

    def nlp_multipliers(
        self, lam_gap: NDArray[np.float64], lam_w: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lam_w, lam_g) of the pinned NLP from the engine's multipliers."""
        lam_g = np.zeros(self.nlp.lbg.shape[0])
        lam_g[:N_STATES] = lam_w[:N_STATES]  # x_0 pinned by bounds here, by x_0 - x0 = 0 there
        lam_g[self.nlp.gap_rows] = -lam_gap
        bounds = np.array(lam_w, dtype=float)
        bounds[:N_STATES] = 0.0
        return bounds, lam_g
