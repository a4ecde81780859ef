"""A compiled SQP engine on the pinned fixed-size problem: exact-Hessian QPs, one C call each.

The engine linearises the pinned problem (``robotmpc.pinned``) at a primal-dual point and
solves the QP

    min  1/2 dw' H dw + grad' dw
    s.t. A dw = -gap,  lbw - w <= dw <= ubw - w

with H the exact Hessian of the Lagrangian (block diagonal, 6x6 per stage), A the gap
Jacobians [dF/dx, dF/du, -I] in stage order, and the start state pinned by equal bounds on
x_0. The stage function (F, its Jacobian and the Hessian of lambda' F), the assembly of
H, A and the gradient, and a Riccati recursion that solves the QP without its inequality
bounds are code-generated into one C function, so that a linearisation and its Newton step
are one call through a ``FunctionBuffer`` on preallocated numpy arrays. When the Riccati
step meets the bounds it *is* the QP's solution (no inequality is active); otherwise the QP
is solved with the bounds by CasADi's ``qrqp`` (or ``hpipm``). The Riccati step is affine in
the start state, and its derivative ``d dw / d x0`` comes with it: the real-time
iteration's feedback is that affine law (``robotmpc.rti``).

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

from robotmpc.codegen import compile_function
from robotmpc.errors import ConfigError
from robotmpc.model import N_INPUTS, N_STATES
from robotmpc.pinned import PinnedNlp
from robotmpc.problems import SoftTerminal

__all__ = ["QpSolver", "SqpEngine", "SqpOptions", "SqpOutcome"]

_NZ = N_STATES + N_INPUTS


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
        bound (or meets a non-positive pivot).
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
    """The end of an SQP solve: iterate, multipliers, and whether it converged."""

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
        qp_data = self._qp_data_function(nlp)
        compiled = compile_function(qp_data, enabled=options.compile)
        self.compiled = compiled.compiled
        self.compile_time_s = compiled.compile_time_s
        self._data = _Buffered(compiled.function)
        self._h_sparsity = qp_data.sparsity_out(0)
        self._a_sparsity = qp_data.sparsity_out(2)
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
    def _qp_data_function(nlp: PinnedNlp) -> ca.Function:
        problem = nlp.problem
        N, h = problem.N, problem.h
        x = ca.SX.sym("x", N_STATES)
        u = ca.SX.sym("u", N_INPUTS)
        lam = ca.SX.sym("lam", N_STATES)
        active = ca.SX.sym("a")
        z = ca.vertcat(x, u)
        x_next = active * nlp.step(x, u) + (1 - active) * x
        jac = ca.jacobian(x_next, z)
        hess = ca.hessian(ca.dot(lam, x_next), z)[0]
        stage = ca.Function("stage", [x, u, lam, active], [x_next, jac, hess])
        stages = stage.map(N)

        w = ca.MX.sym("w", nlp.layout.size)
        lam_gap = ca.MX.sym("lam", N_STATES * N)
        p = ca.MX.sym("p", N_STATES + 1 + N)  # x_target, weight, active mask
        target, weight, mask = p[0:N_STATES], p[N_STATES], p[N_STATES + 1 :]
        Z = ca.reshape(w[: _NZ * N], _NZ, N)
        X, U = Z[:N_STATES, :], Z[N_STATES:, :]
        x_last = w[_NZ * N :]
        X_next = ca.horzcat(X[:, 1:], x_last)
        F, J, Hs = stages(X, U, ca.reshape(lam_gap, N_STATES, N), mask.T)
        gap = ca.vec(F - X_next)
        r2 = 2 * h * np.diag(problem.R)
        P = problem.terminal.P_matrix if isinstance(problem.terminal, SoftTerminal) else np.eye(N_STATES)
        cost_block = ca.DM(ca.diagcat(ca.DM.zeros(N_STATES, N_STATES), ca.DM(r2)))
        H = ca.diagcat(
            *[Hs[:, k * _NZ : (k + 1) * _NZ] + cost_block for k in range(N)], 2 * weight * ca.DM(P)
        )
        selection = np.zeros((N_STATES * N, nlp.layout.size))
        for k in range(N):
            for i in range(N_STATES):
                selection[N_STATES * k + i, _NZ * (k + 1) + i] = -1.0
        A = ca.horzcat(
            ca.diagcat(*[J[:, k * _NZ : (k + 1) * _NZ] for k in range(N)]), ca.MX(N_STATES * N, N_STATES)
        )
        A = A + ca.DM(ca.sparsify(ca.DM(selection)))
        grad = ca.vertcat(
            *[ca.vertcat(ca.DM.zeros(N_STATES, 1), ca.mtimes(ca.DM(r2), U[:, k])) for k in range(N)],
            2 * weight * ca.mtimes(ca.DM(P), x_last - target),
        )
        # The QP without its inequality bounds, by a Riccati recursion (backward sweep, then
        # forward from the pinned start). Its solution is the QP's solution whenever it meets
        # the bounds, which the caller checks; it is affine in the start state x0.
        x0 = ca.MX.sym("x0", N_STATES)
        blocks = [Hs[:, k * _NZ : (k + 1) * _NZ] + cost_block for k in range(N)]
        gaps = [gap[k * N_STATES : (k + 1) * N_STATES] for k in range(N)]
        cost_to_go = 2 * weight * ca.DM(P)
        linear = 2 * weight * ca.mtimes(ca.DM(P), x_last - target)
        Ps: list[Any] = [None] * (N + 1)
        ps: list[Any] = [None] * (N + 1)
        Ps[N], ps[N] = cost_to_go, linear
        gains: list[Any] = [None] * N
        offsets: list[Any] = [None] * N
        pivots = []
        for k in reversed(range(N)):
            Hk = blocks[k]
            Ak, Bk = J[:, k * _NZ : k * _NZ + N_STATES], J[:, k * _NZ + N_STATES : (k + 1) * _NZ]
            Pn, pn = Ps[k + 1], ps[k + 1]
            carried = ca.mtimes(Pn, gaps[k]) + pn
            PA = ca.mtimes(Pn, Ak)
            Qb = Hk[:N_STATES, :N_STATES] + ca.mtimes(Ak.T, PA)
            Sb = Hk[N_STATES:, :N_STATES] + ca.mtimes(Bk.T, PA)
            Rb = Hk[N_STATES:, N_STATES:] + ca.mtimes([Bk.T, Pn, Bk])
            qb = ca.mtimes(Ak.T, carried)
            rb = ca.mtimes(ca.DM(r2), U[:, k]) + ca.mtimes(Bk.T, carried)
            det = Rb[0, 0] * Rb[1, 1] - Rb[0, 1] * Rb[1, 0]
            pivots += [det, Rb[0, 0]]
            Rinv = ca.vertcat(ca.horzcat(Rb[1, 1], -Rb[0, 1]), ca.horzcat(-Rb[1, 0], Rb[0, 0])) / det
            gains[k] = -ca.mtimes(Rinv, Sb)
            offsets[k] = -ca.mtimes(Rinv, rb)
            Pk = Qb + ca.mtimes(Sb.T, gains[k])
            Ps[k] = 0.5 * (Pk + Pk.T)
            ps[k] = qb + ca.mtimes(Sb.T, offsets[k])
        dx = x0 - X[:, 0]
        steps = []
        multipliers = []
        du0: Any = None
        for k in range(N):
            du = ca.mtimes(gains[k], dx) + offsets[k]
            du0 = du if k == 0 else du0
            Ak, Bk = J[:, k * _NZ : k * _NZ + N_STATES], J[:, k * _NZ + N_STATES : (k + 1) * _NZ]
            steps += [dx, du]
            dx = ca.mtimes(Ak, dx) + ca.mtimes(Bk, du) + gaps[k]
            multipliers.append(ca.mtimes(Ps[k + 1], dx) + ps[k + 1])
        steps.append(dx)
        dw = ca.vertcat(*steps)
        lam_new = ca.vertcat(*multipliers)
        A0 = J[:, 0:N_STATES]
        lam_x0 = -(
            ca.mtimes(blocks[0][:N_STATES, :N_STATES], steps[0])
            + ca.mtimes(blocks[0][N_STATES:, :N_STATES].T, du0)
            + ca.mtimes(A0.T, multipliers[0])
        )
        sensitivity = ca.jacobian(dw, x0)
        return ca.Function(
            "robotmpc_sqp_step",
            [w, lam_gap, p, x0],
            [H, grad, A, gap, dw, lam_new, lam_x0, ca.mmin(ca.vertcat(*pivots)), ca.densify(sensitivity)],
            ["w", "lam", "p", "x0"],
            ["H", "grad", "A", "gap", "dw", "lam_gap", "lam_x0", "pivot", "sensitivity"],
        )

    # -- numbers ---------------------------------------------------------------------------

    def parameters(self, x_target: NDArray[np.float64], weight: float, first: int) -> NDArray[np.float64]:
        """The engine's parameter vector [x_target, weight, active mask]."""
        active = (np.arange(self.N) >= first).astype(float)
        return np.concatenate([x_target, [weight], active])

    def qp_bounds(self, first: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The NLP's variable bounds for a tail from ``first`` (x_0 is pinned separately)."""
        lbw, ubw, _, _ = self.nlp.bounds(first)
        return lbw, ubw

    def linearize(
        self,
        w: NDArray[np.float64],
        lam_gap: NDArray[np.float64],
        p: NDArray[np.float64],
        x0: NDArray[np.float64],
    ) -> None:
        """Evaluate the QP data and its Riccati solution at (w, lambda) for the start x0."""
        data = self._data
        data.inputs[0][:] = w
        data.inputs[1][:] = lam_gap
        data.inputs[2][:] = p
        data.inputs[3][:] = x0
        data()

    @property
    def riccati(self) -> tuple[NDArray, NDArray, NDArray, float, NDArray]:
        """(dw, lambda, multiplier of the pinned x_0, smallest pivot, d dw / d x0) of the last
        linearisation, without the inequality bounds (views of the engine's buffers)."""
        out = self._data.outputs
        return out[4], out[5], out[6], float(out[7][0]), out[8].reshape(N_STATES, -1).T

    def gap_and_gradient(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Gap and cost gradient of the last linearisation."""
        return self._data.outputs[3], self._data.outputs[1]

    def within_bounds(
        self, w_new: NDArray[np.float64], lbw: NDArray[np.float64], ubw: NDArray[np.float64]
    ) -> bool:
        """True when w_new meets the bounds (x_0 excepted: it is pinned)."""
        tol = 1e-9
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

    def newton_step(
        self,
        w: NDArray[np.float64],
        lbw: NDArray[np.float64],
        ubw: NDArray[np.float64],
        x0: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], bool]:
        """The QP step of the last linearisation: (dw, lambda, lam_w, used the QP solver).

        The Riccati solution when its pivots are positive and it meets the bounds (then it
        is the QP's solution), else the QP solver's.
        """
        dw, lam, lam_x0, pivot, _ = self.riccati
        if pivot > 0 and np.all(np.isfinite(dw)) and self.within_bounds(w + dw, lbw, ubw):
            lam_w = np.zeros(self.size)
            lam_w[:N_STATES] = lam_x0
            return dw.copy(), lam.copy(), lam_w, False
        dw, lam, lam_w = self.solve_qp(w, lbw, ubw, x0)
        return dw.copy(), lam.copy(), lam_w.copy(), True

    def stationarity(self, lam_gap: NDArray[np.float64], lam_w: NDArray[np.float64]) -> float:
        """max |grad f + A' lambda + lam_w| at the last linearisation, relative to max(1, |grad f|)."""
        _, grad = self.gap_and_gradient()
        a_values = self._data.outputs[2]
        residual = grad + lam_w
        np.add.at(residual, self._a_cols, a_values * lam_gap[self._a_rows])
        return float(np.max(np.abs(residual)) / max(1.0, float(np.max(np.abs(grad)))))

    # -- a converged solve -------------------------------------------------------------------

    def solve(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        first: int,
        w: NDArray[np.float64],
        lam_gap: NDArray[np.float64],
    ) -> SqpOutcome:
        """Full-step SQP from (w, lambda) until converged or ``max_iter`` (no globalisation:
        meant for warm starts near the solution; the caller falls back otherwise)."""
        options = self.options
        started = time.perf_counter()
        p = self.parameters(x_target, weight, first)
        lbw, ubw = self.qp_bounds(first)
        w = np.array(w, dtype=float)
        lam = np.array(lam_gap, dtype=float)
        lam_w = np.zeros(self.size)
        converged = False
        step_norm = gap_norm = stationarity = math.inf
        iterations = qp_calls = 0
        while True:
            self.linearize(w, lam, p, x0)
            gap, _ = self.gap_and_gradient()
            gap_norm = float(np.max(np.abs(gap)))
            if iterations and step_norm <= options.step_tol and gap_norm <= options.gap_tol:
                # The last step was negligible and the dynamics hold: check the Lagrangian
                # gradient at the new point with the last step's multipliers.
                stationarity = self.stationarity(lam, lam_w)
                if stationarity <= options.stationarity_tol:
                    converged = True
                    break
            if iterations == options.max_iter:
                break
            dw, lam_new, lam_x, used_qp = self.newton_step(w, lbw, ubw, x0)
            iterations += 1
            qp_calls += used_qp
            if not (np.all(np.isfinite(dw)) and np.all(np.isfinite(lam_new))):
                break
            step_norm = float(np.max(np.abs(dw)))
            if step_norm > options.trust_radius:
                break
            w += dw
            lam[:] = lam_new
            lam_w[:] = lam_x
        return SqpOutcome(
            w=w,
            lam_gap=lam,
            lam_w=lam_w,
            converged=converged,
            iterations=iterations,
            qp_calls=qp_calls,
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
