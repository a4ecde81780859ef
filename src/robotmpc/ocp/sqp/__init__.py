"""A compiled SQP engine on the pinned fixed-size problem: exact-Hessian QPs, one C call each.

The engine linearises the pinned problem (``MultipleShooting(pinned=True)`` in
``robotmpc.ocp.transcription``) at a primal-dual point and solves the QP

    min  1/2 dw' H dw + grad' dw
    s.t. A dw = -gap,  lbw - w <= dw <= ubw - w

with H the exact Hessian of the Lagrangian (block diagonal, (nx + nu) x (nx + nu) per
stage), A the gap Jacobians [dF/dx, dF/du, -I] in stage order, and the start state pinned by
equal bounds on x_0. The stage function (F, its Jacobian and the Hessian of lambda' F; an
elapsed stage is switched to trivial code), the assembly of H, A and the gradient, and a
Riccati recursion that solves the QP without its inequality bounds (stage functions chained
by ``mapaccum``; each stage's (R + B' P B)^-1 by an unrolled LDL' factorisation whose pivots
are checked positive) are code-generated into one C function, so that a linearisation and
its Newton step are one call through a ``FunctionBuffer`` on preallocated numpy arrays.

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

Modules, by job:

- ``functions``: the symbolic construction of the CasADi functions (stages, KKT data,
  Riccati factor, backward and forward sweeps, linear solves, convergence check);
- ``buffers``: ``FunctionBuffer``, their evaluation on fixed arrays addressed by port name;
- ``active_set``: the QP with its bounds (active-set method, conic QP fallback);
- ``stages``: how a stage is linearised (``ExactHessian``, ``GaussNewton`` with a flattened
  or chained Jacobian): the strategy records of ``SqpOptions.linearization``;
- ``engine``: ``SqpEngine``, the SQP loop, with ``SqpOptions``, ``SqpOutcome``, ``QpSolver``;
- ``constrained``: ``ConstrainedSqpEngine``, the same on a problem with path constraints
  (their rows in the active-set method), and ``sqp_engine``, which picks one of the two.
"""

from robotmpc.ocp.sqp.constrained import ConstrainedSqpEngine, sqp_engine
from robotmpc.ocp.sqp.engine import QpData, QpSolver, SqpEngine, SqpOptions, SqpOutcome
from robotmpc.ocp.sqp.stages import (
    AutomaticOdeJacobian,
    ChainedJacobian,
    ExactHessian,
    FlatJacobian,
    GaussNewton,
    InverseDynamicsDerivatives,
)

__all__ = [
    "AutomaticOdeJacobian",
    "ChainedJacobian",
    "ConstrainedSqpEngine",
    "ExactHessian",
    "FlatJacobian",
    "GaussNewton",
    "InverseDynamicsDerivatives",
    "QpData",
    "QpSolver",
    "SqpEngine",
    "SqpOptions",
    "SqpOutcome",
    "sqp_engine",
]
