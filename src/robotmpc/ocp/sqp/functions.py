"""Symbolic construction of the SQP engine's CasADi functions, for any nx and nu.

Stage k of the pinned problem has the state x_k (nx) and the input u_k (nu), z_k = [x_k, u_k]
(nz = nx + nu). The functions built here are:

- ``robotmpc_sqp_kkt``: the QP data at (w, lambda) -- H, the cost gradient, A, the gap --
  with the bound-free Riccati step, its factorisation and the loop's scalar checks;
- ``robotmpc_sqp_solve``: another right-hand side on that factorisation (a gradient change
  G, a start-state change D0);
- ``robotmpc_sqp_active2``: the step with up to ``FAST_ACTIVE`` bounds held active;
- ``robotmpc_sqp_check``: the convergence test at a new point (gap, stationarity);
- ``robotmpc_sqp_frozen`` (optional): the convergence test at a point and the step from it
  on the last factorisation (a simplified Gauss-Newton step, ``SqpOptions.frozen_steps``).

Their inputs and outputs are named: the engine addresses them by those names.

The Riccati factorisation of a stage is packed in one column: A (nx, nx), B (nx, nu),
P_{k+1} (nx, nx), (R + B' P B)^-1 (nu, nu) and S + B' P A (nu, nx); that inverse comes
from an unrolled block LDL' factorisation whose pivots are checked positive (``ldl_inverse``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from robotmpc.ocp.problems import SoftTerminal
from robotmpc.ocp.sqp.stages import STAGE_INPUTS, ExactHessian, Linearization, stage_functions
from robotmpc.ocp.tail_solvers import PinnedNlp

__all__ = [
    "FAST_ACTIVE",
    "EngineFunctions",
    "build_functions",
    "factor_size",
    "ldl_inverse",
    "pin_stages",
    "split_factor",
]

FAST_ACTIVE = 2
"""Working sets up to this size are solved in one compiled call (a 2x2 Schur system)."""

_STAGE_IN = STAGE_INPUTS


# -- the Riccati recursion, stage by stage -------------------------------------------------------


def factor_size(nx: int, nu: int) -> int:
    """Length of one stage's packed factorisation."""
    return 2 * nx * nx + 2 * nx * nu + nu * nu


def split_factor(packed: Any, nx: int, nu: int) -> tuple[Any, Any, Any, Any, Any]:
    """A, B, P_{k+1}, (R + B' P B)^-1 and S + B' P A of one stage from its packed column."""
    shapes = ((nx, nx), (nx, nu), (nx, nx), (nu, nu), (nu, nx))
    pieces = []
    offset = 0
    for rows, cols in shapes:
        pieces.append(ca.reshape(packed[offset : offset + rows * cols], rows, cols))
        offset += rows * cols
    A, B, P_next, R_inv, S = pieces
    return A, B, P_next, R_inv, S


def pin_stages(packed: np.ndarray, nx: int, nu: int, N: int, stages: range) -> None:
    """Make ``stages`` of a packed factorisation (the KKT function's ``factor``, a float
    array) those of elapsed stages, in place: A = I, B = 0, S = 0, and H_0's blocks 0 when
    stage 0 is among them. A factorisation of a tail from ``first`` then serves a later
    tail from ``stages.stop`` in steps on a stored factorisation: an elapsed stage's
    P_{k+1} and (R + B' P B)^-1 do not enter its step (its gap, state step and input
    gradient are zero)."""
    per_stage = factor_size(nx, nu)
    for k in stages:
        column = packed[k * per_stage : (k + 1) * per_stage]
        column[: nx * nx] = np.eye(nx).ravel()
        column[nx * nx : nx * nx + nx * nu] = 0.0
        column[per_stage - nu * nx :] = 0.0
    if 0 in stages:
        packed[N * per_stage :] = 0.0


def _pivot_inverse(block: Any) -> tuple[Any, Any]:
    """(inverse, leading principal minors) of a 1x1 or 2x2 pivot block, in closed form."""
    if block.size1() == 1:
        return 1 / block, block
    det = block[0, 0] * block[1, 1] - block[0, 1] * block[1, 0]
    adjugate = ca.vertcat(ca.horzcat(block[1, 1], -block[0, 1]), ca.horzcat(-block[1, 0], block[0, 0]))
    return adjugate / det, ca.vertcat(block[0, 0], det)


def ldl_inverse(matrix: Any) -> tuple[ca.SX, ca.SX]:
    """(inverse, pivots) of a symmetric SX matrix (n x n, any n) by an unrolled block LDL'
    factorisation M = L D L' with 2x2 pivot blocks (the last one 1x1 when n is odd).

    Each pivot block of D is inverted in closed form (its adjugate over its determinant), and
    M^-1 = L^-T D^-1 L^-1. The pivots are the leading principal minors of D's blocks (d_00
    and det of a 2x2 block, d of a 1x1), ratios of M's leading principal minors: all > 0
    exactly when M is positive definite (Sylvester's criterion; else the inverse is
    meaningless). For n <= 2 there is one block: M^-1 = adj(M) / det(M).
    """
    n = matrix.size1()
    blocks = [slice(start, min(start + 2, n)) for start in range(0, n, 2)]
    m = len(blocks)
    L: dict[tuple[int, int], Any] = {}
    D: list[Any] = []
    D_inv: list[Any] = []
    pivots: list[Any] = []
    for j in range(m):
        S = matrix[blocks[j], blocks[j]]
        for k in range(j):
            S = S - ca.mtimes([L[j, k], D[k], L[j, k].T])
        inverse_j, minors = _pivot_inverse(S)
        D.append(S)
        D_inv.append(inverse_j)
        pivots.append(minors)
        for i in range(j + 1, m):
            W = matrix[blocks[i], blocks[j]]
            for k in range(j):
                W = W - ca.mtimes([L[i, k], D[k], L[j, k].T])
            L[i, j] = ca.mtimes(W, inverse_j)
    return _from_factors(n, blocks, L, D_inv), ca.vertcat(*pivots)


def _from_factors(n: int, blocks: list[slice], L: dict[tuple[int, int], Any], D_inv: list[Any]) -> ca.SX:
    """L^-T D^-1 L^-1 for a block unit lower triangular L (its identity blocks implicit)."""
    m = len(blocks)
    Y: dict[tuple[int, int], Any] = {}  # L^-1 below the diagonal
    for j in range(m):
        for i in range(j + 1, m):
            total = L[i, j]
            for k in range(j + 1, i):
                total = total + ca.mtimes(L[i, k], Y[k, j])
            Y[i, j] = -total
    inverse = ca.SX(n, n)
    for j in range(m):
        for i in range(j, m):
            # Block (i, j) = sum_{k >= i} Y_ki' D_k^-1 Y_kj, with Y_kk = I.
            value = D_inv[i] if i == j else ca.mtimes(D_inv[i], Y[i, j])
            for k in range(i + 1, m):
                left = Y[k, i].T
                value = value + ca.mtimes([left, D_inv[k], Y[k, j]])
            inverse[blocks[i], blocks[j]] = value
            if i != j:
                inverse[blocks[j], blocks[i]] = value.T
    return ca.densify(inverse)


def _factor_stage(nx: int, nu: int) -> ca.Function:
    """One step of the backward Riccati sweep: (a_k, P_{k+1}, H_k, J_k, a_k) -> (P_k, factor, pivots).

    An elapsed stage (a_k = 0: A = I, B = 0) is switched to its own, much smaller, code.
    """
    nz = nx + nu
    P_next = ca.SX.sym("P_next", nx, nx)
    Hk = ca.SX.sym("H", nz, nz)
    Jk = ca.SX.sym("J", nx, nz)
    a = ca.SX.sym("a")

    def body(A: Any, B: Any) -> list[Any]:
        PA = ca.mtimes(P_next, A)
        Qb = Hk[:nx, :nx] + ca.mtimes(A.T, PA)
        Sb = Hk[nx:, :nx] + ca.mtimes(B.T, PA)
        Rb = Hk[nx:, nx:] + ca.mtimes([B.T, P_next, B])
        R_inv, pivots = ldl_inverse(Rb)
        Pk = Qb - ca.mtimes([Sb.T, R_inv, Sb])
        packed = ca.vertcat(*[ca.vec(m) for m in (A, B, P_next, R_inv, Sb)])
        return [ca.densify(e) for e in (0.5 * (Pk + Pk.T), packed, pivots)]

    inputs = [P_next, Hk, Jk, a]
    names = (["P_next", "H", "J", "a"], ["P", "factor", "pivots"])
    live = ca.Function("factor_live", inputs, body(Jk[:, :nx], Jk[:, nx:]), *names)
    pinned = ca.Function("factor_pinned", inputs, body(ca.SX.eye(nx), ca.SX(nx, nu)), *names)
    # Called with the switch index first: (a_k, P_{k+1}, H_k, J_k, a_k).
    return ca.Function.conditional("factor_stage", [pinned], live)


def _backward_stage(nx: int, nu: int) -> ca.Function:
    """The linear part of the backward sweep: (p_{k+1}, factor, q_k, r_k, c_k) -> (p_k, k_k)."""
    p_next = ca.SX.sym("p_next", nx)
    packed = ca.SX.sym("factor", factor_size(nx, nu))
    q = ca.SX.sym("q", nx)
    r = ca.SX.sym("r", nu)
    c = ca.SX.sym("c", nx)
    A, B, P_next, R_inv, S = split_factor(packed, nx, nu)
    carried = ca.mtimes(P_next, c) + p_next
    offset = -ca.mtimes(R_inv, r + ca.mtimes(B.T, carried))
    p = q + ca.mtimes(A.T, carried) + ca.mtimes(S.T, offset)
    names = (["p_next", "factor", "q", "r", "c"], ["p", "k"])
    return ca.Function("backward_stage", [p_next, packed, q, r, c], [p, offset], *names)


def _forward_stage(nx: int, nu: int) -> ca.Function:
    """The forward sweep: (dx_k, factor, k_k, c_k, p_{k+1}) -> (dx_{k+1}, du_k, lambda_k)."""
    dx = ca.SX.sym("dx", nx)
    packed = ca.SX.sym("factor", factor_size(nx, nu))
    offset = ca.SX.sym("k", nu)
    c = ca.SX.sym("c", nx)
    p_next = ca.SX.sym("p_next", nx)
    A, B, P_next, R_inv, S = split_factor(packed, nx, nu)
    du = offset - ca.mtimes(R_inv, ca.mtimes(S, dx))
    dx_next = ca.mtimes(A, dx) + ca.mtimes(B, du) + c
    lam = ca.mtimes(P_next, dx_next) + p_next
    names = (["dx", "factor", "k", "c", "p_next"], ["dx_next", "du", "lam"])
    return ca.Function("forward_stage", [dx, packed, offset, c, p_next], [dx_next, du, lam], *names)


def _reversed_columns(matrix: Any, width: int, count: int) -> Any:
    """The ``count`` blocks of ``width`` columns of ``matrix`` in reverse order."""
    order = [width * (count - 1 - j) + i for j in range(count) for i in range(width)]
    return matrix[:, order]


def _linear_solve(
    factor: Any, H0: tuple[Any, Any], q: Any, r: Any, c: Any, p_terminal: Any, dx0: Any
) -> tuple[Any, Any, Any]:
    """The equality-constrained QP's solution on a factorisation (``factor``: one packed column
    per stage, in stage order) for stage gradients q (nx, N), r (nu, N), gaps c (nx, N), the
    terminal gradient and the pinned start dx0: (dw, lambda, lam_x0)."""
    N = factor.size2()
    nx, nu = q.size1(), r.size1()
    backward = _backward_stage(nx, nu).mapaccum("backward_sweep", N, 1)
    forward = _forward_stage(nx, nu).mapaccum("forward_sweep", N, 1)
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
    A0 = ca.reshape(factor[: nx * nx, 0], nx, nx)
    H0_xx, H0_ux = H0
    lam_x0 = -(ca.mtimes(H0_xx, dx0) + ca.mtimes(H0_ux.T, du[:, 0]) + q[:, 0] + ca.mtimes(A0.T, lam[:, 0]))
    return dw, ca.vec(lam), lam_x0


# -- the stages of the pinned problem ------------------------------------------------------------


def _stage_switches(nlp: PinnedNlp, linearization: Linearization) -> tuple[ca.Function, ca.Function]:
    """The stage functions mapped over the N stages, each switched on a_k (a_k = 0: elapsed,
    x_{k+1} = x_k, which skips the integrator and its derivatives, most of the cost):

    - linearisation: (a, x, u, lam, a) -> (F, dF/dz, Hessian of lam' F, dF/dz' lam);
    - check: (a, x, u, lam, a) -> (F, dF/dz' lam).

    The live stage's functions come from ``linearization`` (``robotmpc.ocp.sqp.stages``).
    """
    nx, nu, N = nlp.nx, nlp.nu, nlp.N
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    lam = ca.SX.sym("lam", nx)
    active = ca.SX.sym("a")
    theta = ca.SX.sym("theta", nlp.n_theta)
    live_functions = stage_functions(nlp, linearization)
    live, check_live = live_functions.live, live_functions.check
    inputs = [x, u, lam, active, theta]
    out = ["F", "J", "H", "JtL"]
    pinned_jac = ca.densify(ca.horzcat(ca.SX.eye(nx), ca.SX(nx, nu)))
    pinned_jtl = ca.densify(ca.vertcat(lam, ca.SX(nu, 1)))
    pinned_hess = ca.densify(ca.SX(nx + nu, nx + nu))
    pinned = ca.Function("pinned_stage", inputs, [x, pinned_jac, pinned_hess, pinned_jtl], _STAGE_IN, out)
    # (Mapped as it is: wrapped in another SX function both branches would be inlined.)
    stages = ca.Function.conditional("stage_switch", [pinned], live).map(N)
    check_pinned = ca.Function(
        "check_pinned", inputs, [x, ca.densify(ca.vertcat(lam, ca.SX(nu, 1)))], _STAGE_IN, ["F", "JtL"]
    )
    checks = ca.Function.conditional("check_switch", [check_pinned], check_live).map(N)
    return stages, checks


@dataclass(frozen=True)
class _Point:
    """The symbolic primal-dual point and problem data shared by the engine's functions, and
    the pieces of the cost (its gradient, the Hessian's cost blocks) that do not need F."""

    nx: int
    nu: int
    N: int
    w: Any
    lam_gap: Any
    p: Any
    lam_w: Any
    X: Any
    U: Any
    x_last: Any
    Lam: Any
    mask: Any
    theta: Any
    weight: Any
    r2: Any
    P: Any
    r_grad: Any
    terminal_grad: Any
    grad: Any
    shifted: Any


def _point(nlp: PinnedNlp) -> _Point:
    """The symbols of a point (w, lambda, p, lam_w) and the cost's pieces."""
    problem = nlp.problem
    nx, nu, N, h = nlp.nx, nlp.nu, nlp.N, problem.h
    nz = nx + nu
    size = nlp.layout.size
    w = ca.MX.sym("w", size)
    lam_gap = ca.MX.sym("lam", nx * N)
    p = ca.MX.sym("p", nx + 1 + N + nlp.n_theta)  # x_target, weight, active mask, theta
    target, weight, mask, theta = p[0:nx], p[nx], p[nx + 1 : nx + 1 + N], p[nx + 1 + N :]
    Z = ca.reshape(w[: nz * N], nz, N)
    X, U = Z[:nx, :], Z[nx:, :]
    x_last = w[nz * N :]
    Lam = ca.reshape(lam_gap, nx, N)
    r2 = ca.DM(2 * h * np.diag(problem.R))
    terminal = problem.terminal
    assert isinstance(terminal, SoftTerminal)  # the engine checks it
    P = ca.DM(terminal.matrix(nx))
    r_grad = ca.mtimes(r2, U)
    terminal_grad = 2 * weight * ca.mtimes(P, x_last - target)
    grad = ca.vertcat(ca.vec(ca.vertcat(ca.MX(nx, N), r_grad)), terminal_grad)
    # lambda_{k-1} at the state of stage k, for the Lagrangian gradient.
    shifted = ca.vertcat(ca.horzcat(ca.MX(nx, 1), Lam[:, : N - 1]), ca.MX(nu, N))
    return _Point(
        nx=nx,
        nu=nu,
        N=N,
        w=w,
        lam_gap=lam_gap,
        p=p,
        lam_w=ca.MX.sym("lam_w", size),
        X=X,
        U=U,
        x_last=x_last,
        Lam=Lam,
        mask=mask,
        theta=theta,
        weight=weight,
        r2=r2,
        P=P,
        r_grad=r_grad,
        terminal_grad=terminal_grad,
        grad=grad,
        shifted=shifted,
    )


def _residual(pt: _Point, JtL: Any) -> Any:
    """grad f + A' lambda at the point's multipliers (the Lagrangian gradient but for lam_w)."""
    stage_residual = JtL - pt.shifted + ca.vertcat(ca.MX(pt.nx, pt.N), pt.r_grad)
    return ca.vertcat(ca.vec(stage_residual), pt.terminal_grad - pt.Lam[:, pt.N - 1])


def _gap(pt: _Point, F: Any) -> Any:
    return ca.vec(F - ca.horzcat(pt.X[:, 1:], pt.x_last))


# -- the KKT data function -------------------------------------------------------------------


def _a_template(nx: int, nu: int, N: int, size: int) -> tuple[ca.Sparsity, list[int]]:
    """A's sparsity, [blockdiag(J_k) | 0] - shifted identity, and the order that gathers its
    nonzeros (CasADi's column-major order) from [vec(J); -1s]."""
    nz = nx + nu
    rows, cols, labels = [], [], []
    for k in range(N):
        for j in range(nz):
            for i in range(nx):
                rows.append(nx * k + i)
                cols.append(nz * k + j)
                labels.append(1.0 + nz * nx * k + nx * j + i)
        for i in range(nx):
            rows.append(nx * k + i)
            cols.append(nz * (k + 1) + i)
            labels.append(1.0 + nz * nx * N + nx * k + i)
    template = ca.DM.triplet(rows, cols, ca.DM(labels), nx * N, size)
    return template.sparsity(), [int(v) - 1 for v in np.asarray(template.nonzeros())]


def _riccati_step(
    pt: _Point, blocks: Any, J: Any, terminal_H: Any, gap: Any, x0: Any
) -> tuple[Any, Any, Any, Any, Any]:
    """The QP without its inequality bounds, by a Riccati recursion (backward sweep, then
    forward from the pinned start): (dw, lambda, lam_x0, smallest pivot, packed factor).

    Its solution is the QP's whenever it meets the bounds, which the caller checks; it is
    affine in the start state x0. ``packed`` is the factorisation and H_0's x and ux blocks.
    """
    nx, nu, N = pt.nx, pt.nu, pt.N
    nz = nx + nu
    sweep = _factor_stage(nx, nu).mapaccum("factor_sweep", N, [1], [0])
    mask_rev = pt.mask[::-1].T
    _, factor_rev, pivots = sweep(
        mask_rev, terminal_H, _reversed_columns(blocks, nz, N), _reversed_columns(J, nz, N), mask_rev
    )
    factor = _reversed_columns(factor_rev, 1, N)
    H0 = (blocks[:nx, :nx], blocks[nx:, :nx])
    dw, lam_new, lam_x0 = _linear_solve(
        factor, H0, ca.MX(nx, N), pt.r_grad, ca.reshape(gap, nx, N), pt.terminal_grad, x0 - pt.X[:, 0]
    )
    packed = ca.vertcat(ca.vec(factor), ca.vec(H0[0]), ca.vec(H0[1]))
    return dw, lam_new, lam_x0, ca.mmin(pivots), packed


def _kkt_function(
    nlp: PinnedNlp, pt: _Point, stages: ca.Function, row_curvature: bool = False
) -> tuple[ca.Function, ca.Sparsity, ca.Sparsity]:
    """The KKT data function with the bound-free Riccati step and its factorisation, the
    sparsity of H and of A (both returned as their nonzeros in column-major order).

    ``row_curvature``: two more inputs, ``H_stages`` (nz, nz N) and ``H_end`` (nx, nx), added
    to the stage blocks and the terminal block of H (times ``curvature``): the Hessian of
    the path constraints' multiplier terms (``robotmpc.ocp.sqp.constrained``)."""
    nx, nu, N, size = pt.nx, pt.nu, pt.N, nlp.layout.size
    nz = nx + nu
    x0 = ca.MX.sym("x0", nx)
    lower = ca.MX.sym("lower", size)
    upper = ca.MX.sym("upper", size)
    # 1: the exact Hessian of the Lagrangian; 0: the cost's alone (Gauss-Newton), positive
    # semidefinite, for iterations where the exact one is not positive on the dynamics.
    curvature = ca.MX.sym("curvature")
    F, J, Hs, JtL = stages(pt.mask.T, pt.X, pt.U, pt.Lam, pt.mask.T, pt.theta)
    gap = _gap(pt, F)
    terminal_H = 2 * pt.weight * pt.P
    cost_block = ca.DM(ca.diagcat(ca.DM.zeros(nx, nx), pt.r2))
    blocks = curvature * Hs + ca.repmat(cost_block, 1, N)  # (nz, nz N), dense
    extra_in: list[Any] = []
    if row_curvature:
        extra_in = [ca.MX.sym("H_stages", nz, nz * N), ca.MX.sym("H_end", nx, nx)]
        blocks = blocks + curvature * extra_in[0]
        terminal_H = terminal_H + curvature * extra_in[1]
    h_sparsity = ca.diagcat(*([ca.Sparsity.dense(nz, nz)] * N), ca.Sparsity.dense(nx, nx))
    H = ca.vertcat(ca.vec(blocks), ca.vec(terminal_H))
    a_sparsity, order = _a_template(nx, nu, N, size)
    A = ca.vertcat(ca.vec(J), -ca.DM.ones(nx * N, 1))[order]
    dw, lam_new, lam_x0, pivot, packed = _riccati_step(pt, blocks, J, terminal_H, gap, x0)
    residual = _residual(pt, JtL)
    # Scalars for the loop's tests, so that a bound-free iteration needs no array work in
    # Python: max |gap|, max |dw|, how far w + dw exceeds the (widened) bounds, and the
    # relative stationarity with the bound multipliers lam_w of the previous step.
    w_next = pt.w + dw
    checks = ca.vertcat(
        ca.mmax(ca.fabs(gap)),
        ca.mmax(ca.fabs(dw)),
        ca.fmax(ca.mmax(lower - w_next), ca.mmax(w_next - upper)),
        ca.mmax(ca.fabs(residual + pt.lam_w)) / ca.fmax(1, ca.mmax(ca.fabs(pt.grad))),
    )
    kkt = ca.Function(
        "robotmpc_sqp_kkt",
        [pt.w, pt.lam_gap, pt.p, x0, pt.lam_w, lower, upper, curvature, *extra_in],
        [ca.densify(e) for e in (H, pt.grad, A, gap, dw, lam_new, lam_x0, pivot, packed, residual, checks)],
        ["w", "lam", "p", "x0", "lam_w", "lower", "upper", "curvature"]
        + (["H_stages", "H_end"] if row_curvature else []),
        ["H", "grad", "A", "gap", "dw", "lam_gap", "lam_x0", "pivot", "factor", "residual", "checks"],
    )
    return kkt, h_sparsity, a_sparsity


def _check_function(pt: _Point, checks: ca.Function) -> ca.Function:
    """The convergence test at a new point: max |gap| and the relative stationarity only,
    without the Hessian and the factorisation (a quarter of the cost of the KKT data)."""
    F_c, JtL_c = checks(pt.mask.T, pt.X, pt.U, pt.Lam, pt.mask.T, pt.theta)
    gap_c = _gap(pt, F_c)
    residual_c = _residual(pt, JtL_c)
    return ca.Function(
        "robotmpc_sqp_check",
        [pt.w, pt.lam_gap, pt.p, pt.lam_w],
        [
            ca.vertcat(
                ca.mmax(ca.fabs(gap_c)),
                ca.mmax(ca.fabs(residual_c + pt.lam_w)) / ca.fmax(1, ca.mmax(ca.fabs(pt.grad))),
            )
        ],
        ["w", "lam", "p", "lam_w"],
        ["checks"],
    )


# -- further solves on the factorisation -----------------------------------------------------


@dataclass(frozen=True)
class _StoredFactor:
    """The packed factorisation as an input: the stage factors and H_0's blocks."""

    nx: int
    nu: int
    N: int
    symbol: Any
    stages: Any
    H0: tuple[Any, Any]

    @classmethod
    def symbolic(cls, nx: int, nu: int, N: int) -> _StoredFactor:
        per_stage = factor_size(nx, nu)
        symbol = ca.MX.sym("factor", per_stage * N + nx * nx + nu * nx)
        tail = symbol[per_stage * N :]
        H0 = (ca.reshape(tail[: nx * nx], nx, nx), ca.reshape(tail[nx * nx :], nu, nx))
        return cls(nx, nu, N, symbol, ca.reshape(symbol[: per_stage * N], per_stage, N), H0)

    def gradient_response(self, G: Any, D0: Any) -> tuple[Any, Any, Any]:
        """(dw, lambda, lam_x0) of the QP with the gradient G (size), the start D0, no gaps."""
        nx, nz, N = self.nx, self.nx + self.nu, self.N
        G_stages = ca.reshape(G[: nz * N], nz, N)
        return _linear_solve(
            self.stages, self.H0, G_stages[:nx, :], G_stages[nx:, :], ca.MX(nx, N), G[nz * N :], D0
        )


def _solve_function(factor: _StoredFactor, size: int) -> ca.Function:
    """The same factorisation for another right-hand side: a gradient perturbation G and a
    start-state perturbation D0, no gaps."""
    G = ca.MX.sym("G", size)
    D0 = ca.MX.sym("D0", factor.nx)
    d_dw, d_lam, d_lam_x0 = factor.gradient_response(G, D0)
    return ca.Function(
        "robotmpc_sqp_solve",
        [factor.symbol, G, D0],
        [ca.densify(e) for e in (d_dw, d_lam, d_lam_x0)],
        ["factor", "G", "D0"],
        ["dw", "lam_gap", "lam_x0"],
    )


def _active2_function(factor: _StoredFactor, size: int) -> ca.Function:
    """The QP step with (at most) two bounds held active, w[i_j] + dw[i_j] = bound_j, on the
    same factorisation: the bound-free step plus the responses to gradient changes at those
    indices, their multipliers nu from the 2x2 Schur system; and the checks of the result
    (the other bounds, max |dw|). Unused columns of E are zero (used_j = 0)."""
    nx, N = factor.nx, factor.N
    dw_in = ca.MX.sym("dw", size)
    lam_in = ca.MX.sym("lam_gap", nx * N)
    lam_x0_in = ca.MX.sym("lam_x0", nx)
    E = ca.MX.sym("E", size, FAST_ACTIVE)
    bound = ca.MX.sym("bound", FAST_ACTIVE)
    used = ca.MX.sym("used", FAST_ACTIVE)
    checked = ca.MX.sym("checked", size)
    w_c = ca.MX.sym("w", size)
    lower_c = ca.MX.sym("lower", size)
    upper_c = ca.MX.sym("upper", size)
    responses = [factor.gradient_response(E[:, j], ca.MX(nx, 1)) for j in range(FAST_ACTIVE)]
    D = ca.horzcat(*[r[0] for r in responses])
    schur = ca.mtimes(E.T, D) + ca.diag(1 - used)
    nu = _cramer2(schur, used * (bound - ca.mtimes(E.T, w_c + dw_in)))
    dw_c = dw_in + ca.mtimes(D, nu)
    lam_c = lam_in + ca.mtimes(ca.horzcat(*[r[1] for r in responses]), nu)
    lam_x0_c = lam_x0_in + ca.mtimes(ca.horzcat(*[r[2] for r in responses]), nu)
    end = w_c + dw_c
    excess = ca.fmax(lower_c - end, end - upper_c) - (1 - checked) * 1e300
    return ca.Function(
        "robotmpc_sqp_active2",
        [factor.symbol, dw_in, lam_in, lam_x0_in, E, bound, used, checked, w_c, lower_c, upper_c],
        [
            ca.densify(e)
            for e in (dw_c, lam_c, lam_x0_c, nu, ca.vertcat(ca.mmax(ca.fabs(dw_c)), ca.mmax(excess)))
        ],
        ["factor", "dw0", "lam_gap0", "lam_x00", "E", "bound", "used", "checked", "w", "lower", "upper"],
        ["dw", "lam_gap", "lam_x0", "nu", "checks"],
    )


def _cramer2(matrix: Any, rhs: Any) -> Any:
    """matrix^-1 rhs for the 2x2 Schur system of ``FAST_ACTIVE`` = 2 bounds (Cramer's rule)."""
    assert FAST_ACTIVE == 2, "the one-call active-set step solves a 2x2 system"
    det = matrix[0, 0] * matrix[1, 1] - matrix[0, 1] * matrix[1, 0]
    return (
        ca.vertcat(
            matrix[1, 1] * rhs[0] - matrix[0, 1] * rhs[1], matrix[0, 0] * rhs[1] - matrix[1, 0] * rhs[0]
        )
        / det
    )


def _stored_jtl(nx: int, nu: int) -> ca.Function:
    """(packed factorisation of a stage, lambda_k) -> [A' lambda_k; B' lambda_k], one SX
    function (mapped over the stages: a ninth of a step's cost as MX slices, 9 us for the
    Panda's 30 stages)."""
    packed = ca.SX.sym("factor", factor_size(nx, nu))
    lam = ca.SX.sym("lam", nx)
    A, B, _, _, _ = split_factor(packed, nx, nu)
    jtl = ca.vertcat(ca.mtimes(A.T, lam), ca.mtimes(B.T, lam))
    return ca.Function("stored_jtl", [packed, lam], [jtl], ["factor", "lam"], ["JtL"])


def _frozen_function(pt: _Point, checks: ca.Function, factor: _StoredFactor) -> ca.Function:
    """A step on a stored factorisation (a simplified Gauss-Newton step): at the point
    (w, lambda), the gap g and the Lagrangian gradient r = grad f + A' lambda exactly, then the
    QP of the stored factorisation (its Jacobian A_0, Hessian H_0) with the gradient
    r - A_0' lambda and the gap g. Its fixed points are the KKT points, whatever A_0.

    Outputs the step (dw, lambda, lam_x0) and the checks at the point itself (max |gap|,
    relative stationarity with the bound multipliers lam_w: the convergence test of the
    previous step) and of the step (max |dw|, bound excess of w + dw)."""
    nx, nu, N = pt.nx, pt.nu, pt.N
    F_c, JtL_c = checks(pt.mask.T, pt.X, pt.U, pt.Lam, pt.mask.T, pt.theta)
    gap = _gap(pt, F_c)
    residual = _residual(pt, JtL_c)
    frozen_jtl = _stored_jtl(nx, nu).map(N)(factor.stages, pt.Lam)
    G = pt.grad + ca.vertcat(ca.vec(JtL_c - frozen_jtl), ca.MX(nx, 1))
    x0 = ca.MX.sym("x0", nx)
    lower = ca.MX.sym("lower", pt.w.numel())
    upper = ca.MX.sym("upper", pt.w.numel())
    nz = nx + nu
    G_stages = ca.reshape(G[: nz * N], nz, N)
    dw, lam_new, lam_x0 = _linear_solve(
        factor.stages,
        factor.H0,
        G_stages[:nx, :],
        G_stages[nx:, :],
        ca.reshape(gap, nx, N),
        G[nz * N :],
        x0 - pt.X[:, 0],
    )
    w_next = pt.w + dw
    out = ca.vertcat(
        ca.mmax(ca.fabs(gap)),
        ca.mmax(ca.fabs(residual + pt.lam_w)) / ca.fmax(1, ca.mmax(ca.fabs(pt.grad))),
        ca.mmax(ca.fabs(dw)),
        ca.fmax(ca.mmax(lower - w_next), ca.mmax(w_next - upper)),
    )
    return ca.Function(
        "robotmpc_sqp_frozen",
        [pt.w, pt.lam_gap, pt.p, pt.lam_w, factor.symbol, x0, lower, upper],
        [ca.densify(e) for e in (dw, lam_new, lam_x0, out)],
        ["w", "lam", "p", "lam_w", "factor", "x0", "lower", "upper"],
        ["dw", "lam_gap", "lam_x0", "checks"],
    )


# -- all of them -----------------------------------------------------------------------------


@dataclass(frozen=True)
class EngineFunctions:
    """The engine's CasADi functions (see the module docstring) and the QP's sparsities."""

    kkt: ca.Function
    solve: ca.Function
    active2: ca.Function
    check: ca.Function
    h_sparsity: ca.Sparsity
    a_sparsity: ca.Sparsity
    frozen: ca.Function | None = None

    def all(self) -> tuple[ca.Function, ca.Function, ca.Function, ca.Function]:
        return self.kkt, self.solve, self.active2, self.check


def build_functions(
    nlp: PinnedNlp,
    linearization: Linearization | None = None,
    *,
    frozen: bool = False,
    row_curvature: bool = False,
) -> EngineFunctions:
    """The engine's functions for the pinned NLP (a soft terminal: its P enters H); the
    stages linearised as ``linearization`` says (default ``ExactHessian()``); with
    ``frozen`` also the step on a stored factorisation (``robotmpc_sqp_frozen``); with
    ``row_curvature`` the KKT function takes the path constraints' Hessian blocks."""
    stages, checks = _stage_switches(nlp, linearization or ExactHessian())
    pt = _point(nlp)
    kkt, h_sparsity, a_sparsity = _kkt_function(nlp, pt, stages, row_curvature)
    factor = _StoredFactor.symbolic(nlp.nx, nlp.nu, nlp.N)
    size = nlp.layout.size
    return EngineFunctions(
        kkt=kkt,
        solve=_solve_function(factor, size),
        active2=_active2_function(factor, size),
        check=_check_function(pt, checks),
        h_sparsity=h_sparsity,
        a_sparsity=a_sparsity,
        frozen=_frozen_function(pt, checks, factor) if frozen else None,
    )
