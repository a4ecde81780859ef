"""The SQP loop on the pinned problem: ``SqpEngine``, its options and its outcome.

The engine compiles the functions of ``robotmpc.ocp.sqp.functions``, evaluates them through
``FunctionBuffer``s, takes the bound-free Riccati step when it meets the bounds and the
active-set (or conic) QP's step otherwise (``robotmpc.ocp.sqp.active_set``), and tests
convergence at the new point. Dimensions (nx, nu) are the pinned NLP's.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import positive_number
from robotmpc.errors import ConfigError
from robotmpc.models.parametric import parameter_vector
from robotmpc.ocp.codegen import CompileLevel, compile_function
from robotmpc.ocp.problems import SoftTerminal
from robotmpc.ocp.sqp.active_set import MAX_ACTIVE, ActiveSetQp, ConicQp, FactorSolves, QpStep, TailBounds
from robotmpc.ocp.sqp.buffers import FunctionBuffer
from robotmpc.ocp.sqp.functions import build_functions, pin_stages
from robotmpc.ocp.sqp.stages import ExactHessian, GaussNewton, Linearization
from robotmpc.ocp.tail_solvers import PinnedNlp

__all__ = ["KktResiduals", "QpData", "QpSolver", "SqpEngine", "SqpOptions", "SqpOutcome"]

Vector = NDArray[np.float64]

# The entries of the KKT function's output "checks".
_MAX_GAP, _MAX_STEP, _BOUND_EXCESS = 0, 1, 2
_QP_FEASIBILITY_TOL = 1e-6
"""A QP solver's step that leaves its QP's constraints by more than this (units of x and w) is
no step: qrqp reports success on the Panda's QPs with about 90 active bounds at points 2 off."""
_FROZEN_CONTRACTION = 0.5
"""A step on a stored factorisation is taken when at most this times the step before."""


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
    step_tol: converged when max |dw| <= step_tol (in the units of w) ...
    gap_tol: ... and max |gap| <= gap_tol (in the units of x) ...
    stationarity_tol: ... and the Lagrangian gradient's max norm is at most this times
        max(1, max |gradient of the cost|).
    trust_radius: a full step longer than this (max |dw|, mixed units) means the warm start
        was not near a solution: the solve stops unconverged (and the controller falls back
        to IPOPT) rather than jump to another local optimum.
    gauss_newton_fallback: when the exact Hessian makes a Riccati pivot non-positive (the QP
        is not convex on the dynamics), take that iteration's step with the cost's Hessian
        alone (Gauss-Newton; convex for R > 0) instead of handing it to the QP solver. The
        fixed point is the same; near it the steps converge linearly instead of quadratically.
    compile: code-generate and compile the QP data function (cached on disk).
    optimize: the C compiler's optimisation: True -O2, False -O0, None -O2 up to
        ``robotmpc.ocp.codegen.LARGE_SOURCE_CHARS`` of generated C and -O0 above (builds in
        seconds instead of minutes for large models, runs about 3 times slower), or a
        ``robotmpc.ocp.codegen.CompileLevel`` (e.g. -O2 for this processor).
    frozen_steps: after a full linearisation whose bound-free Riccati step is taken, up to
        this many further steps on the same factorisation (simplified Gauss-Newton: the gap
        and the Lagrangian gradient at the new point exactly, the Jacobian and Hessian of
        the linearisation), each also the convergence test of the step before; a step that
        does not shrink to half the one before, or meets a bound, brings a new
        linearisation. The fixed point is the same. 0 (the default): none.
    frozen_start: with ``frozen_steps``, a solve starts with steps on the factorisation the
        engine's last linearisation left, when it is of the same terminal weight and of the
        same or an earlier tail (its stages elapsed since held still), and no bound is in
        the warm start's working set; a new linearisation when those steps do not contract
        (as above). In a shrinking-horizon loop a step then usually needs no linearisation
        at all. The fixed point is the same.
    cold_start: for the controller that owns the engine (``robotmpc.control.backends``):
        solve a problem without a previous solution (a run's first step, ``prepare``) by SQP
        from the interpolated guess with zero multipliers first, and by IPOPT only when that
        does not converge. False (the default): IPOPT solves cold problems.
    cold_max_iter: the iterations of such a cold solve (None: ``max_iter``): from an
        interpolated guess, with an active obstacle, Gauss-Newton steps converge linearly
        (29 iterations on the Panda bench task with its spheres, 56-77 ms, against IPOPT's 1.3 s).
    linearization: how a stage's derivatives are computed (``robotmpc.ocp.sqp.stages``):
        ``ExactHessian()`` (flattened SX, exact Newton steps; the default) or
        ``GaussNewton(...)`` (the cost's Hessian only; its Jacobian flattened or chained
        over the integrator's stages), the choice for many-joint arms.
    """

    qp_solver: QpSolver = QpSolver.QRQP
    active_set: bool = True
    max_active: int = MAX_ACTIVE
    max_active_set_iter: int = 10
    max_iter: int = 10
    step_tol: float = 1e-4
    gap_tol: float = 1e-7
    stationarity_tol: float = 1e-6
    trust_radius: float = 250.0
    gauss_newton_fallback: bool = True
    compile: bool = True
    optimize: bool | CompileLevel | None = None
    linearization: Linearization = field(default_factory=ExactHessian)
    frozen_steps: int = 0
    frozen_start: bool = True
    cold_start: bool = False
    cold_max_iter: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.linearization, (ExactHessian, GaussNewton)):
            raise ConfigError(
                f"SQP `linearization` must be ExactHessian() or GaussNewton(...), got {self.linearization!r}"
            )
        if not isinstance(self.qp_solver, QpSolver):
            raise ConfigError(f"`qp_solver` must be a QpSolver, got {self.qp_solver!r}")
        for name in ("max_iter", "cold_max_iter"):
            value = getattr(self, name)
            if value is None and name == "cold_max_iter":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"SQP `{name}` must be an integer >= 1, got {value!r}")
        if self.optimize is not None and not isinstance(self.optimize, (bool, CompileLevel)):
            raise ConfigError(f"SQP `optimize` must be a bool, a CompileLevel or None, got {self.optimize!r}")
        for flag in ("active_set", "gauss_newton_fallback", "compile", "frozen_start", "cold_start"):
            if not isinstance(getattr(self, flag), bool):
                raise ConfigError(f"SQP `{flag}` must be a bool, got {getattr(self, flag)!r}")
        frozen = self.frozen_steps
        if isinstance(frozen, bool) or not isinstance(frozen, int) or not 0 <= frozen <= 100:
            raise ConfigError(f"SQP `frozen_steps` must be an integer in 0..100, got {frozen!r}")
        for name, top in (("max_active", MAX_ACTIVE), ("max_active_set_iter", 1000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
                raise ConfigError(f"SQP `{name}` must be an integer in 1..{top}, got {value!r}")
        for name in ("step_tol", "gap_tol", "stationarity_tol", "trust_radius"):
            value = getattr(self, name)
            positive_number(value, f"SQP {name}")  # names the field; refuses ints beyond float range

    def conic_options(self) -> dict[str, Any]:
        """The conic option dictionary (the one place that spells QP solver options)."""
        if self.qp_solver is QpSolver.HPIPM:
            return {"hpipm": {"mode": "speed", "iter_max": 100}, "error_on_fail": False}
        return {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}


@dataclass(frozen=True)
class SqpOutcome:
    """The end of an SQP solve: iterate, multipliers, and whether it converged.

    ``qp_calls`` counts the iterations whose QP had active bounds (solved by the active-set
    method or the QP solver), ``qp_solver_calls`` those of them the QP solver solved;
    ``frozen_steps`` the iterations that were steps on a stored factorisation.
    """

    w: Vector
    lam_gap: Vector
    lam_w: Vector
    converged: bool
    iterations: int
    qp_calls: int
    solve_time_s: float
    step_norm: float
    gap_norm: float
    stationarity: float
    qp_solver_calls: int = 0
    frozen_steps: int = 0
    bound_violation: float = math.nan
    """How far the end point leaves the problem's bounds (x_0 excepted: its distance from
    the start state counts), in the units of w; NaN when not evaluated (see ``converged``)."""


@dataclass(frozen=True)
class KktResiduals:
    """The KKT residuals of a point of the problem last given to ``SqpEngine.set_problem``,
    evaluated afresh there (``SqpEngine.kkt_residuals``): max |gap| (units of x), the
    relative stationarity (``SqpOptions.stationarity_tol``'s measure), how far w leaves its
    bounds or x_0 the start state (units of w), the bound multipliers' dual feasibility, and
    whether every number of the point is finite."""

    gap: float
    stationarity: float
    bound_violation: float
    dual_feasible: bool
    finite: bool

    def within(self, options: SqpOptions) -> bool:
        """True when the point is a KKT point to the options' tolerances (primal feasibility
        to ``gap_tol``)."""
        return (
            self.finite
            and self.dual_feasible
            and self.gap <= options.gap_tol
            and self.stationarity <= options.stationarity_tol
            and self.bound_violation <= options.gap_tol
        )


@dataclass(frozen=True)
class QpData:
    """The QP of a linearisation (copies): min 1/2 dw' H dw + grad' dw s.t. A dw = -gap,
    dw[:nx] = x0 - w[:nx] and the bounds; H and A sparse (CSC)."""

    H: sp.csc_matrix
    grad: Vector
    A: sp.csc_matrix
    gap: Vector
    x0: Vector


@dataclass
class _Iterate:
    """The state of an SQP solve in progress (``lam_w`` is the KKT buffer's input array)."""

    w: Vector
    lam: Vector
    lam_w: Vector
    working: dict[int, bool]
    max_iter: int
    iterations: int = 0
    qp_calls: int = 0
    qp_solver_calls: int = 0
    step_norm: float = math.inf
    gap_norm: float = math.inf
    stationarity: float = math.inf
    frozen_taken: bool = False
    frozen_steps: int = 0


def _csc(sparsity: ca.Sparsity, values: Vector) -> sp.csc_matrix:
    """A CasADi sparsity with its nonzeros (column-major) as a scipy CSC matrix."""
    rows = np.asarray(sparsity.row(), dtype=np.intp)
    colind = np.asarray(sparsity.colind(), dtype=np.intp)
    return sp.csc_matrix((np.array(values), rows, colind), shape=(sparsity.size1(), sparsity.size2()))


class SqpEngine:
    """Exact-Hessian SQP on a pinned NLP with a soft terminal and no guiding constraints."""

    row_curvature = False
    """True (``ConstrainedSqpEngine``): the KKT function takes the path constraints' Hessian
    blocks as inputs ``H_stages`` and ``H_end`` (``build_functions``)."""

    def __init__(self, nlp: PinnedNlp, options: SqpOptions | None = None) -> None:
        options = options or SqpOptions()
        problem = nlp.problem
        if not isinstance(problem.terminal, SoftTerminal):
            raise ConfigError("the SQP engine needs a soft terminal (use IPOPT for an exact terminal)")
        if problem.guide is not None:
            raise ConfigError("the SQP engine does not support guiding constraints (use IPOPT)")
        if problem.constraints:
            raise ConfigError(
                "SqpEngine does not take path constraints: ConstrainedSqpEngine does "
                "(robotmpc.ocp.sqp.constrained.sqp_engine picks the engine by the problem)"
            )
        started = time.perf_counter()
        self.nlp = nlp
        self.options = options
        self.N, self.h = problem.N, problem.h
        self.size = nlp.layout.size
        functions = build_functions(
            nlp, options.linearization, frozen=options.frozen_steps > 0, row_curvature=self.row_curvature
        )
        self._h_sparsity, self._a_sparsity = functions.h_sparsity, functions.a_sparsity
        to_compile = list(functions.all()) + ([functions.frozen] if functions.frozen is not None else [])
        compiled = [
            compile_function(f, enabled=options.compile, optimize=options.optimize) for f in to_compile
        ]
        self.compiled = all(c.compiled for c in compiled)
        self.compile_time_s = sum(c.compile_time_s for c in compiled)
        kkt, solve, active2, check = (c.function for c in compiled[:4])
        self._kkt = FunctionBuffer(kkt)
        self._kkt.inp["curvature"][:] = 1.0  # the exact Hessian unless an iteration needs otherwise
        self._check = FunctionBuffer(check)
        for name in ("w", "lam", "p", "lam_w"):  # the same arrays as the KKT function's
            self._check.bind_input(name, self._kkt.inp[name])
        self._frozen: FunctionBuffer | None = None
        if len(compiled) > 4:
            self._frozen = FunctionBuffer(compiled[4].function)
            for name in ("w", "lam", "p", "lam_w", "x0", "lower", "upper"):
                self._frozen.bind_input(name, self._kkt.inp[name])
            self._frozen.bind_input("factor", self._kkt.out["factor"])
        self._problem: tuple[int, float] = (0, math.nan)  # (first, weight) of set_problem
        self._factor_of: tuple[int, float] | None = None  # (first, weight) of the kkt factor
        self._bounds = TailBounds(nlp)
        self._solves = FactorSolves(self._kkt, solve, nlp.nx, self.N)
        self._active_set = ActiveSetQp(
            self._kkt,
            self._solves,
            active2,
            self._bounds,
            max_active=options.max_active,
            max_iter=options.max_active_set_iter,
        )
        self._conic = ConicQp(
            self._kkt, self._h_sparsity, self._a_sparsity, options.qp_solver.value, options.conic_options()
        )
        self.build_time_s = time.perf_counter() - started

    # -- dimensions and structure ------------------------------------------------------------

    @property
    def nx(self) -> int:
        return self.nlp.nx

    @property
    def nu(self) -> int:
        return self.nlp.nu

    @property
    def h_sparsity(self) -> ca.Sparsity:
        """The sparsity of the QP's Hessian H (block diagonal: (nx + nu)^2 per stage, nx^2 last)."""
        return self._h_sparsity

    @property
    def a_sparsity(self) -> ca.Sparsity:
        """The sparsity of the gap Jacobian A ([dF/dx, dF/du, -I] per stage)."""
        return self._a_sparsity

    # -- numbers ---------------------------------------------------------------------------

    def parameters(
        self, x_target: Vector, weight: float, first: int, theta: ArrayLike | None = None
    ) -> Vector:
        """The engine's parameter vector [x_target, weight, active mask, theta] (theta: the
        model's parameters, (n_theta,); None: nominal)."""
        active = (np.arange(self.N) >= first).astype(float)
        return np.concatenate([x_target, [weight], active, parameter_vector(self.nlp.problem.model, theta)])

    def qp_bounds(self, first: int) -> tuple[Vector, Vector]:
        """The NLP's variable bounds for a tail from ``first`` (x_0 is pinned separately);
        cached per ``first``, read-only."""
        return self._bounds.qp(first)

    def set_problem(
        self, x0: Vector, x_target: Vector, weight: float, first: int, theta: ArrayLike | None = None
    ) -> None:
        """Set the start state, target, weight, tail and model parameters of the next
        linearisations."""
        inp = self._kkt.inp
        inp["p"][:] = self.parameters(x_target, weight, first, theta)
        inp["x0"][:] = x0
        self._problem = (first, float(weight))
        lower, upper = self._bounds.free(first)
        inp["lower"][:] = lower
        inp["upper"][:] = upper

    def linearize(self, w: Vector, lam_gap: Vector, p: Vector, x0: Vector) -> None:
        """Evaluate the QP data and its Riccati solution at (w, lambda) for the start x0
        (p: the engine's parameter vector, see ``parameters``)."""
        inp = self._kkt.inp
        inp["w"][:] = w
        inp["lam"][:] = lam_gap
        inp["p"][:] = p
        inp["x0"][:] = x0
        self._factor_of = None  # (a problem set apart from set_problem)
        self._kkt()

    @property
    def riccati(self) -> tuple[Vector, Vector, Vector, float, Vector]:
        """(dw, lambda, multiplier of the pinned x_0, smallest pivot, d dw / d x0) of the last
        linearisation, without the inequality bounds (views of the engine's buffers, the
        sensitivity excepted)."""
        out = self._kkt.out
        sensitivity = self._solves.start_sensitivity()
        return out["dw"], out["lam_gap"], out["lam_x0"], float(out["pivot"][0]), sensitivity

    @property
    def free_step(self) -> tuple[Vector, Vector, Vector]:
        """(dw, lambda, lam_x0) of the last linearisation without the inequality bounds (views
        of the engine's buffers)."""
        out = self._kkt.out
        return out["dw"], out["lam_gap"], out["lam_x0"]

    def start_responses(self) -> tuple[Vector, Vector, Vector]:
        """How the last linearisation's bound-free step answers a change of the start state:
        d (dw, lambda, lam_x0) / d x0, (size, nx), (nx N, nx), (nx, nx)."""
        return self._solves.start_responses()

    @property
    def factor(self) -> Vector:
        """The packed Riccati factorisation of the last linearisation (a view of the engine's
        buffer; layout in ``robotmpc.ocp.sqp.functions``: per stage A, B, P_{k+1},
        (R + B' P B)^-1, S + B' P A column-major, then H_0's xx and ux blocks)."""
        return self._kkt.out["factor"]

    def gradient_responses(self, indices: NDArray[np.intp]) -> tuple[Vector, Vector, Vector]:
        """How the last linearisation's bound-free step answers a unit increase of the cost
        gradient at each of ``indices``: rows of (dw, lambda, lam_x0)."""
        return self._solves.gradient_responses(indices)

    def gap_and_gradient(self) -> tuple[Vector, Vector]:
        """Gap and cost gradient of the last linearisation."""
        return self._kkt.out["gap"], self._kkt.out["grad"]

    def qp_data(self) -> QpData:
        """The last linearisation's QP (H and A as sparse matrices; copies)."""
        out = self._kkt.out
        return QpData(
            H=_csc(self._h_sparsity, out["H"]),
            grad=out["grad"].copy(),
            A=_csc(self._a_sparsity, out["A"]),
            gap=out["gap"].copy(),
            x0=self._kkt.inp["x0"].copy(),
        )

    def within_bounds(self, w_new: Vector, lbw: Vector, ubw: Vector) -> bool:
        """True when w_new meets the bounds (x_0 excepted: it is pinned)."""
        return self._bounds.within(w_new, lbw, ubw)

    def solve_qp(self, w: Vector, lbw: Vector, ubw: Vector, x0: Vector) -> tuple[Vector, Vector, Vector]:
        """The last linearisation's QP with its bounds, by the QP solver: (dw, lambda, lam_w)."""
        return self._conic.solve(w, lbw, ubw, x0)

    def active_set_step(self, w: Vector, first: int, guess: dict[int, bool] | None = None) -> QpStep | None:
        """The last linearisation's QP with its bounds by a primal-dual active-set method on
        the Riccati factorisation (``ActiveSetQp``), or None when it cannot (then the QP
        solver takes over). Returns (dw, lambda, lam_w, working set); dw and lambda may be
        views of the engine's buffers (valid until the next linearisation). It starts from
        ``guess`` (the previous iteration's set)."""
        return self._active_set.step(w, first, guess)

    def dual_feasible(self, w: Vector, lam_w: Vector, first: int) -> bool:
        """True when the bound multipliers lam_w fit the point w: zero off the bounds, <= 0 on
        a lower bound and >= 0 on an upper one (to 1e-9 relative; x_0 excepted)."""
        nx = self.nx
        mu = lam_w[nx:]
        if not mu.any():
            return True
        lbw, ubw = self.qp_bounds(first)
        end = w[nx:]
        at_lower = end <= lbw[nx:] + 1e-7
        at_upper = end >= ubw[nx:] - 1e-7
        tol = 1e-9 * max(1.0, float(np.abs(lam_w).max()))
        wrong = np.where(at_lower, mu > tol, False) | np.where(at_upper, mu < -tol, False)
        wrong |= ~(at_lower | at_upper) & (np.abs(mu) > tol)
        return not bool(wrong.any())

    def working_set_guess(self, lam_w: Vector | None, first: int) -> dict[int, bool]:
        """The bounds with a significant multiplier in ``lam_w`` (x_0 and bounds that do not
        apply to the tail excepted): index -> True at an upper bound."""
        if lam_w is None or lam_w.shape != (self.size,):
            return {}
        values = np.asarray(lam_w, dtype=float)
        if not values[self.nx :].any():
            return {}  # (the common case: no bound active)
        threshold = 1e-6 * max(1.0, float(np.abs(values).max()))
        lbw, ubw = self.qp_bounds(first)
        guess: dict[int, bool] = {}
        for i in np.flatnonzero(np.abs(values) > threshold):
            upper = bool(values[i] > 0)
            if i >= self.nx and math.isfinite(ubw[i] if upper else lbw[i]):
                guess[int(i)] = upper
        return guess if len(guess) <= self.options.max_active else {}

    def newton_step(
        self,
        w: Vector,
        lbw: Vector,
        ubw: Vector,
        x0: Vector,
        first: int,
        guess: dict[int, bool] | None = None,
    ) -> tuple[Vector, Vector, Vector, _StepKind, dict[int, bool]]:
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
            out = self._kkt.out
            dw, lam = out["dw"], out["lam_gap"]
            if out["pivot"][0] > 0 and np.all(np.isfinite(dw)) and self.within_bounds(w + dw, lbw, ubw):
                lam_w = np.zeros(self.size)
                lam_w[: self.nx] = out["lam_x0"]
                return dw, lam, lam_w, _StepKind.RICCATI, {}
        dw, lam, lam_w = self.solve_qp(w, lbw, ubw, x0)
        if self.qp_violation(w, dw, lbw, ubw, x0) > _QP_FEASIBILITY_TOL:
            dw = np.full_like(dw, np.nan)  # (a QP solver's "success" off its own constraints)
        return dw, lam, lam_w, _StepKind.QP_SOLVER, {}

    def qp_violation(self, w: Vector, dw: Vector, lbw: Vector, ubw: Vector, x0: Vector) -> float:
        """How far a step dw leaves the last linearisation's QP constraints: the linearised
        gaps A dw + gap = 0, the bounds of w + dw and the pinned start (units of x and w)."""
        out, nx = self._kkt.out, self.nx
        gaps = _csc(self._a_sparsity, out["A"]) @ dw + out["gap"]
        end = w + dw
        with np.errstate(invalid="ignore"):
            bounds = np.maximum(lbw[nx:] - end[nx:], end[nx:] - ubw[nx:])
        worst = max(
            float(np.abs(gaps).max(initial=0.0)),
            float(np.max(bounds, initial=0.0)),
            float(np.abs(end[:nx] - x0).max(initial=0.0)),
        )
        return worst if math.isfinite(worst) else math.inf

    def stationarity(self, lam_w: Vector) -> float:
        """max |grad f + A' lambda + lam_w| at the last linearisation (lambda: its input
        multipliers), relative to max(1, max |grad f|)."""
        out = self._kkt.out
        return float(np.abs(out["residual"] + lam_w).max() / max(1.0, float(np.abs(out["grad"]).max())))

    # -- a converged solve -------------------------------------------------------------------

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
    ) -> SqpOutcome:
        """Full-step SQP from (w, lambda) until converged or ``max_iter`` (default the
        options'; no globalisation: meant for warm starts near the solution; the caller falls
        back otherwise).

        ``lam_w0``, the bound multipliers of the warm start, gives the active-set method its
        first working set (it only changes how fast the QPs are solved, not their solutions).
        ``theta``: the model's parameters (n_theta,) for this solve (None: nominal).
        """
        started = time.perf_counter()
        self.set_problem(x0, x_target, weight, first, theta)
        lam_w = self._kkt.inp["lam_w"]
        lam_w[:] = 0.0
        it = _Iterate(
            w=np.array(w, dtype=float),
            lam=np.array(lam_gap, dtype=float),
            lam_w=lam_w,
            working=self.working_set_guess(lam_w0, first),
            max_iter=max_iter or self.options.max_iter,
        )
        converged = self._iterate(it, x0, first)
        # The verdict: the KKT residuals of this problem at the end point, afresh.
        residuals = self.kkt_residuals(it.w, it.lam, it.lam_w, first)
        converged = converged and residuals.within(self.options)
        if not converged:
            self._factor_of = None  # an unconverged solve's factorisation starts no later solve
        return SqpOutcome(
            w=it.w,
            lam_gap=it.lam,
            lam_w=it.lam_w.copy(),
            converged=converged,
            iterations=it.iterations,
            qp_calls=it.qp_calls,
            qp_solver_calls=it.qp_solver_calls,
            frozen_steps=it.frozen_steps,
            solve_time_s=time.perf_counter() - started,
            step_norm=it.step_norm,
            gap_norm=residuals.gap,
            stationarity=residuals.stationarity,
            bound_violation=residuals.bound_violation,
        )

    def kkt_residuals(self, w: Vector, lam: Vector, lam_w: Vector, first: int) -> KktResiduals:
        """The KKT residuals at (w, lambda, lam_w) of the problem of the last ``set_problem``
        (its start state, target, weight, tail from ``first`` and parameters), evaluated
        afresh by the check function (the gap and the Lagrangian gradient at the point; no
        stored factorisation or earlier iterate enters), with the bounds of the tail."""
        inp = self._kkt.inp
        inp["w"][:] = w
        inp["lam"][:] = lam
        if lam_w is not inp["lam_w"]:
            inp["lam_w"][:] = lam_w
        self._check()
        gap, stationarity = (float(v) for v in self._check.out["checks"])
        return self._residuals(w, lam, lam_w, first, gap, stationarity)

    def _residuals(
        self, w: Vector, lam: Vector, lam_w: Vector, first: int, gap: float, stationarity: float
    ) -> KktResiduals:
        """``KktResiduals`` from the gap and stationarity at the point and its bounds."""
        nx = self.nx
        finite = (
            bool(np.isfinite(w).all() and np.isfinite(lam).all() and np.isfinite(lam_w).all())
            and math.isfinite(gap)
            and math.isfinite(stationarity)
        )
        lbw, ubw = self.qp_bounds(first)
        with np.errstate(invalid="ignore"):
            excess = np.maximum(lbw[nx:] - w[nx:], w[nx:] - ubw[nx:])
        start = np.abs(w[:nx] - self._kkt.inp["x0"])
        violation = max(float(np.max(excess, initial=0.0)), float(np.max(start, initial=0.0)))
        return KktResiduals(
            gap=gap,
            stationarity=stationarity,
            bound_violation=violation if finite else math.inf,
            dual_feasible=finite and self.dual_feasible(w, lam_w, first),
            finite=finite,
        )

    def _iterate(self, it: _Iterate, x0: Vector, first: int) -> bool:
        """Full steps (and, with ``frozen_steps``, steps on a stored factorisation) from
        ``it`` until converged (True) or given up (False)."""
        options = self.options
        inp, out = self._kkt.inp, self._kkt.out
        w_in, lam_in = inp["w"], inp["lam"]
        checks, dw0, lam0, lam_x0 = out["checks"], out["dw"], out["lam_gap"], out["lam_x0"]
        lbw, ubw = self.qp_bounds(first)
        nx = self.nx
        frozen_left = options.frozen_steps if self._frozen_start(it, first) else 0
        while True:
            w_in[:] = it.w
            lam_in[:] = it.lam
            if frozen_left:
                # The convergence test at the new point and, unless converged, a step on
                # the stored factorisation from it: one call.
                verdict = self._frozen_step(it, first)
                if verdict is not None:
                    return verdict
                frozen_left -= 1
                if it.frozen_taken:
                    continue
                frozen_left = 0  # the step did not contract: a new linearisation
            # After a negligible step, test the gap and the Lagrangian gradient at the new
            # point with the last step's multipliers (without a linearisation).
            elif it.iterations and it.step_norm <= options.step_tol and self._converged(it, first):
                return True
            if it.iterations == it.max_iter:
                return False
            self._linearize_convex()
            it.gap_norm = float(checks[_MAX_GAP])
            it.iterations += 1
            if not it.working and self._riccati_step_accepted():
                # The bound-free Riccati step meets the bounds: it is the QP's solution.
                it.step_norm = float(checks[_MAX_STEP])
                it.w += dw0
                it.lam[:] = lam0
                it.lam_w[:] = 0.0
                it.lam_w[:nx] = lam_x0
                frozen_left = options.frozen_steps if self._frozen is not None else 0
                continue
            if not self._qp_step(it, lbw, ubw, x0, first):
                return False

    def _frozen_start(self, it: _Iterate, first: int) -> bool:
        """True when the solve may start on the stored factorisation (``frozen_start``);
        then the stages elapsed since it was computed are made elapsed in it."""
        stored = self._factor_of
        if not (
            self._frozen is not None
            and self.options.frozen_start
            and stored is not None
            and stored[0] <= first
            and stored[1] == self._problem[1]
            and not it.working
        ):
            return False
        pin_stages(self._kkt.out["factor"], self.nx, self.nu, self.N, range(stored[0], first))
        self._factor_of = self._problem
        return True

    def _frozen_step(self, it: _Iterate, first: int) -> bool | None:
        """At the iterate: True when the last step converged, False when out of iterations,
        else None, having taken the step on the stored factorisation (``it.frozen_taken``)
        if it is at most ``_FROZEN_CONTRACTION`` times the step before and meets the bounds."""
        options = self.options
        frozen = self._frozen
        assert frozen is not None
        frozen()
        gap, stationarity, step, excess = frozen.out["checks"].tolist()
        it.gap_norm, it.stationarity = gap, stationarity
        it.frozen_taken = False
        # (the compiled max ignores NaN: a non-finite point or step must not pass for small)
        if not (math.isfinite(gap) and math.isfinite(stationarity)):
            return False
        if (
            it.step_norm <= options.step_tol
            and gap <= options.gap_tol
            and stationarity <= options.stationarity_tol
            and self.dual_feasible(it.w, it.lam_w, first)
        ):
            return True
        if it.iterations == it.max_iter:
            return False
        contracts = step <= max(_FROZEN_CONTRACTION * it.step_norm, options.step_tol)
        finite = math.isfinite(step) and math.isfinite(float(frozen.out["dw"].sum()))
        if not (finite and excess <= 0 and contracts and step <= options.trust_radius):
            return None
        it.iterations += 1
        it.step_norm = step
        it.w += frozen.out["dw"]
        it.lam[:] = frozen.out["lam_gap"]
        it.lam_w[:] = 0.0
        it.lam_w[: self.nx] = frozen.out["lam_x0"]
        it.frozen_taken = True
        it.frozen_steps += 1
        return None

    def _linearize_convex(self) -> None:
        """The QP data at the current point; with a non-positive pivot of the exact Hessian and
        ``gauss_newton_fallback``, again with the cost's Hessian alone."""
        self._factor_of = self._problem
        self._kkt()
        if self._kkt.out["pivot"][0] > 0 or not self.options.gauss_newton_fallback:
            return
        curvature = self._kkt.inp["curvature"]
        curvature[:] = 0.0
        try:
            self._kkt()
        finally:
            curvature[:] = 1.0

    def _converged(self, it: _Iterate, first: int) -> bool:
        """The convergence test at the iterate (its gap and stationarity are recorded)."""
        self._check()
        test = self._check.out["checks"]
        it.gap_norm, it.stationarity = float(test[0]), float(test[1])
        options = self.options
        return (
            math.isfinite(it.gap_norm)
            and math.isfinite(it.stationarity)
            and it.gap_norm <= options.gap_tol
            and it.stationarity <= options.stationarity_tol
            and self.dual_feasible(it.w, it.lam_w, first)
        )

    def _finite_linearisation(self) -> bool:
        """True when the last linearisation's QP data (H, gradient, A, gap) are finite."""
        out = self._kkt.out
        return all(math.isfinite(float(out[name].sum())) for name in ("H", "grad", "A", "gap"))

    def _riccati_step_accepted(self) -> bool:
        """True when the last linearisation's bound-free step meets the (widened) bounds, has
        positive pivots, is finite and within the trust radius."""
        out = self._kkt.out
        checks = out["checks"]
        return bool(
            checks[_BOUND_EXCESS] <= 0
            and out["pivot"][0] > 0
            and checks[_MAX_STEP] <= self.options.trust_radius
            and math.isfinite(float(out["dw"].sum()))  # (the C max ignores NaN)
        )

    def _qp_step(self, it: _Iterate, lbw: Vector, ubw: Vector, x0: Vector, first: int) -> bool:
        """Take the QP's step with its bounds; False when it is not finite or too long (or the
        linearisation is not finite: no QP is posed on it)."""
        if not self._finite_linearisation():
            return False
        dw, lam_new, lam_x, kind, it.working = self.newton_step(it.w, lbw, ubw, x0, first, it.working)
        it.qp_calls += kind is not _StepKind.RICCATI
        it.qp_solver_calls += kind is _StepKind.QP_SOLVER
        it.step_norm = float(np.abs(dw).max())
        if not (math.isfinite(it.step_norm) and math.isfinite(float(np.abs(lam_new).max()))):
            return False
        if it.step_norm > self.options.trust_radius:
            return False
        it.w += dw
        it.lam[:] = lam_new
        it.lam_w[:] = lam_x
        return True

    # -- conversions to and from the pinned NLP's multipliers ---------------------------------

    def multipliers_from_nlp(self, lam_g: Vector) -> Vector:
        """lambda of the engine's gaps from the pinned NLP's lam_g (x_{i+1} - F, opposite sign)."""
        return -np.asarray(lam_g, dtype=float)[self.nlp.gap_rows]

    def nlp_multipliers(self, lam_gap: Vector, lam_w: Vector) -> tuple[Vector, Vector]:
        """(lam_w, lam_g) of the pinned NLP from the engine's multipliers."""
        nx = self.nx
        lam_g = np.zeros(self.nlp.lbg.shape[0])
        lam_g[:nx] = lam_w[:nx]  # x_0 pinned by bounds here, by x_0 - x0 = 0 there
        lam_g[self.nlp.gap_rows] = -lam_gap
        bounds = np.array(lam_w, dtype=float)
        bounds[:nx] = 0.0
        return bounds, lam_g
