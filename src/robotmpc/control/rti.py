"""The real-time iteration (RTI): one SQP step per sample, preparation and feedback apart.

At every sampling time the controller takes one exact-Hessian SQP step of the pinned
problem (``robotmpc.ocp.sqp``) instead of solving it to convergence (Diehl's real-time
iteration). The step is split so that the latency between the measurement and the input
is small:

- preparation (after the input has gone out, while the plant moves): linearise at the
  current iterate for the next step's horizon, solve the QP at the *predicted* next state,
  and compute the derivative of the QP's solution with respect to the start state with the
  QP's active set held fixed (``d dw / d x0``, from the Riccati recursion when no bound is
  active, else from the QP's KKT system);
- feedback (when the estimate x_hat arrives): dw = dw_pred + (d dw / d x0)(x_hat - x_pred),
  which is the QP's exact solution as long as the active set does not change; that is
  checked (primal bounds, signs of the active bounds' multipliers), and when it fails the QP
  is solved with x_hat in the feedback itself.

With path constraints (``StateConstraint``, e.g. obstacles) the engine is a
``ConstrainedSqpEngine`` and the QP has the rows linearised at the iterate, with their
curvature (under the iterate's row multipliers) in its Hessian (``_RowIteration``): the
prepared QP is solved by the engine's active-set method for bounds and rows, the affine law
holds its active bounds and rows as equalities (its columns are solves with the one Riccati
factorisation), and the check adds the other rows' linearised slack (>= 0) and the held
rows' multipliers (<= 0); else the feedback solves the row QP at x_hat on the same
factorisation. Its dual vector is the engine's [lambda; nu].

Only the feedback is the step's ``solve_time_s``; the preparation time is in the plan's
``stats["preparation_time_s"]``. The first step of a run has no iterate yet: it is solved to
convergence (IPOPT, cold), as RTI schemes are initialised; so is a step whose row QP the
active-set method cannot solve (from the last plan, warm).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from robotmpc.control.backends import PinnedEngine, PinnedIpopt, PinnedSqp
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import pinned_engine
from robotmpc.errors import ConfigError
from robotmpc.ocp.problems import SoftTerminal
from robotmpc.ocp.results import OcpResult, SolveStatus
from robotmpc.ocp.sqp import SqpEngine, SqpOptions
from robotmpc.ocp.sqp.active_set import FEASIBILITY_TOL
from robotmpc.ocp.sqp.constrained import ConstrainedSqpEngine, RowQpStep
from robotmpc.ocp.tail_solvers import RawSolution, tail_result

__all__ = ["RealTimeIterationMpc", "RtiOptions"]

logger = logging.getLogger(__name__)

Vector = NDArray[np.float64]


@dataclass(frozen=True)
class RtiOptions:
    """Options of the real-time iteration: the SQP engine's (its QP solver, compilation)
    and IPOPT's for the converged first step."""

    sqp: SqpOptions = field(default_factory=SqpOptions)
    ipopt: PinnedIpopt = field(default_factory=PinnedIpopt)


class _Feedback(NamedTuple):
    """A feedback step: dw (size,), the engine's dual vector (lambda, or [lambda; nu] with
    path constraints), the bound multipliers lam_w (size,), how ("affine" or "qp") and the
    number of path-constraint rows its QP holds."""

    dw: Vector
    dual: Vector
    lam_w: Vector
    kind: str
    active_rows: int = 0


class RealTimeIterationMpc:
    """Shrinking-horizon NMPC by the real-time iteration, with the ``plan`` contract of
    ``ShrinkingHorizonMpc`` (so ``simulate_closed_loop`` runs it).

    Needs a soft terminal and no guiding constraints; takes path constraints. The controller
    holds the iterate of the run in progress (step 0 starts a new one): one controller per
    concurrent run.
    """

    def __init__(self, settings: ShrinkingHorizonSettings, options: RtiOptions | None = None) -> None:
        if not isinstance(settings.terminal, SoftTerminal):
            raise ConfigError("the real-time iteration needs a soft terminal")
        if settings.guide is not None:
            raise ConfigError("the real-time iteration does not support guiding constraints")
        self.settings = settings
        self.options = options or RtiOptions()
        self.build_time_s = 0.0
        self.preparation_time_s = 0.0
        self.prepared_start: tuple[float, ...] | None = None
        self._engine: PinnedEngine | None = None
        self._iteration: _BoundIteration | _RowIteration | None = None
        self._prepared: _Prepared | _RowPrepared | None = None
        self._theta: NDArray[np.float64] | None = None  # the latest model-parameter estimate

    # -- construction ------------------------------------------------------------------------

    def prebuild(self) -> None:
        """Build (and compile) the solvers before the loop."""
        self.engine  # noqa: B018

    def prepare(self, x0: ArrayLike | None = None) -> float:
        """Solve the first step's problem once before any loop, from a nominal start x0 (nx,)
        (default: the settings' problem start), as ``ShrinkingHorizonMpc.prepare`` does: a
        run's first step then converges by SQP from it. Returns the seconds spent (also in
        ``preparation_time_s``)."""
        s = self.settings
        engine = self.engine
        start = s.nominal_start(x0)
        started = time.perf_counter()
        weight = s.terminal_weight_at(0.0)
        assert weight is not None
        engine.prepare(start, np.asarray(s.x_target), weight)
        self.prepared_start = tuple(float(v) for v in start)
        self.preparation_time_s = time.perf_counter() - started
        return self.preparation_time_s

    @property
    def engine(self) -> PinnedEngine:
        if self._engine is None:
            backend = PinnedSqp(sqp=self.options.sqp, ipopt=self.options.ipopt)
            self._engine = pinned_engine(self.settings, backend)
            self.build_time_s += self._engine.build_time_s
        return self._engine

    @property
    def iteration(self) -> _BoundIteration | _RowIteration:
        """The QP strategy of the engine: bounds only, or bounds and path-constraint rows."""
        if self._iteration is None:
            sqp = self.engine.sqp
            assert sqp is not None
            self._iteration = (
                _RowIteration(sqp) if isinstance(sqp, ConstrainedSqpEngine) else _BoundIteration(sqp)
            )
        return self._iteration

    # -- the loop's contract -----------------------------------------------------------------

    def plan(
        self,
        step: int,
        x_hat: NDArray[np.float64],
        previous: OcpResult | None,
        theta: NDArray[np.float64] | None = None,
    ) -> tuple[OcpResult, bool, float | None]:
        """Feedback at sampling step ``step`` from the estimate, then the next preparation
        (with the model parameters' estimate theta, (n_theta,), when given: the feedback is
        on the linearisation prepared with the previous estimate)."""
        self._theta = theta
        s = self.settings
        first = step * s.intervals_per_step
        weight = s.terminal_weight_at(step * s.delta)
        assert weight is not None
        x_hat = np.asarray(x_hat, dtype=float)
        prepared = self._prepared
        if step == 0 or prepared is None or prepared.first != first:
            return self._converged(step, x_hat, previous if step else None, weight), False, weight
        started = time.perf_counter()
        feedback = prepared.feedback(x_hat)
        feedback_time = time.perf_counter() - started
        if feedback is None:
            logger.info("step %d: the RTI's QP at the estimate failed: a converged solve", step)
            result = self._converged(step, x_hat, previous, weight)
            return replace(result, solve_time_s=result.solve_time_s + feedback_time), False, weight
        result = self._feedback_result(prepared, feedback, feedback_time, weight)
        self._prepare_next(step, prepared.w + feedback.dw, feedback.dual, feedback.lam_w)
        return result, False, weight

    def _feedback_result(
        self, prepared: _Prepared | _RowPrepared, feedback: _Feedback, seconds: float, weight: float
    ) -> OcpResult:
        """The plan of a feedback step (its time ``seconds``; the preparation's in the stats)."""
        bounds, lam_g = self.iteration.sqp.nlp_multipliers(feedback.dual, feedback.lam_w)
        stats: dict[str, float | str] = {"preparation_time_s": prepared.time_s, "feedback": feedback.kind}
        if isinstance(prepared, _RowPrepared):
            stats["active_rows"] = feedback.active_rows
        raw = RawSolution(
            w=prepared.w + feedback.dw,
            lam_w=bounds,
            lam_g=lam_g,
            status=SolveStatus.SOLVED,
            solver_status=f"RTI feedback ({feedback.kind})",
            iterations=1,
            solve_time_s=seconds,
            stats=stats,
        )
        target = np.asarray(self.settings.x_target)
        message = "one real-time iteration (not converged)"
        return tail_result(self.engine.nlp, raw, prepared.first, target, weight, message=message)

    def _converged(
        self, step: int, x_hat: NDArray[np.float64], start: OcpResult | None, weight: float
    ) -> OcpResult:
        """The step's problem solved to convergence by the engine (from ``start``, else cold or
        prepared), and the next step prepared from its solution."""
        s = self.settings
        first = step * s.intervals_per_step
        result = self.engine.solve(x_hat, np.asarray(s.x_target), weight, first, start, self._theta)
        warm = result.warm_start
        if result.success and warm is not None:
            dual = self.iteration.sqp.multipliers_from_nlp(warm.lam_g)
            self._prepare_next(step, warm.w, dual, warm.lam_w)
        else:
            self._prepared = None
        return result

    def _prepare_next(self, step: int, w: Vector, dual: Vector, lam_w: Vector) -> None:
        """The preparation of step + 1 at the iterate (w, dual, lam_w), timed; none after the
        last step."""
        started = time.perf_counter()
        s = self.settings
        first = (step + 1) * s.intervals_per_step
        weight = s.terminal_weight_at((step + 1) * s.delta)
        self._prepared = None
        if first >= s.intervals_total or weight is None:
            return
        target = np.asarray(s.x_target)
        prepared = self.iteration.prepare(w, dual, lam_w, first, target, weight, self._theta)
        if prepared is not None:
            prepared.time_s = time.perf_counter() - started
        self._prepared = prepared


# -- bounds only (SqpEngine) -----------------------------------------------------------------


@dataclass
class _Prepared:
    iteration: _BoundIteration
    first: int
    w: Vector
    x_pred: Vector
    dw: Vector
    lam: Vector
    lam_w: Vector
    sensitivity: Vector  # d dw / d x0, (size, nx)
    lam_sensitivity: Vector  # d lam_gap / d x0, (nx N, nx)
    active: NDArray[np.intp]  # bound indices held active (x_0 excluded)
    active_mu: Vector
    active_mu_sensitivity: Vector
    lbw: Vector
    ubw: Vector
    time_s: float = 0.0

    def feedback(self, x_hat: Vector) -> _Feedback:
        return self.iteration.feedback(self, x_hat)


class _BoundIteration:
    """The RTI's QP with the variable bounds only (``SqpEngine``): the Riccati step and its
    affine law when no bound is active, else the QP solver's solution and the law from the
    QP's KKT system with the active bounds held."""

    def __init__(self, sqp: SqpEngine) -> None:
        self.sqp = sqp

    def prepare(
        self,
        w: Vector,
        dual: Vector,
        lam_w: Vector,
        first: int,
        x_target: Vector,
        weight: float,
        theta: Vector | None,
    ) -> _Prepared:
        """The QP of the iterate (w, lambda) at the predicted start w's node ``first``."""
        sqp = self.sqp
        p = sqp.parameters(x_target, weight, first, theta)
        lbw, ubw = sqp.qp_bounds(first)
        x_pred = np.array(w[sqp.nlp.layout.x_index(first)])
        sqp.linearize(w, dual, p, x_pred)
        dw, lam_new, lam_x0, pivot, sensitivity = sqp.riccati
        prepared = _Prepared(
            iteration=self,
            first=first,
            w=np.array(w),
            x_pred=x_pred,
            dw=dw.copy(),
            lam=lam_new.copy(),
            lam_w=np.zeros(sqp.size),
            sensitivity=sensitivity,
            lam_sensitivity=np.zeros((lam_new.size, sqp.nx)),
            active=np.zeros(0, dtype=np.intp),
            active_mu=np.zeros(0),
            active_mu_sensitivity=np.zeros((0, sqp.nx)),
            lbw=lbw,
            ubw=ubw,
        )
        if pivot > 0 and np.all(np.isfinite(dw)) and sqp.within_bounds(w + dw, lbw, ubw):
            # No bound active: the Riccati step and its affine law in x0. The multipliers
            # only shape the next Hessian: the predicted ones are kept.
            prepared.lam_w[: sqp.nx] = lam_x0
        else:
            self._with_active_bounds(prepared)
        return prepared

    def _with_active_bounds(self, prepared: _Prepared) -> None:
        """The prepared QP with its bounds (by the QP solver at x_pred), and the derivatives of
        its solution with the active set held fixed."""
        sqp = self.sqp
        w, lbw, ubw = prepared.w, prepared.lbw, prepared.ubw
        dw_qp, lam_qp, lam_w_qp = (a.copy() for a in sqp.solve_qp(w, lbw, ubw, prepared.x_pred))
        w_new = w + dw_qp
        scale = max(1.0, float(np.max(np.abs(lam_w_qp))))
        at_bound = (np.abs(w_new - lbw) <= 1e-8) | (np.abs(w_new - ubw) <= 1e-8)
        active = np.where((np.abs(lam_w_qp) > 1e-9 * scale) | at_bound)[0]
        active = active[active >= sqp.nx]
        dw_sens, lam_sens, mu_sens = self._kkt_sensitivity(active)
        prepared.dw, prepared.lam, prepared.lam_w = dw_qp, lam_qp, lam_w_qp
        prepared.sensitivity, prepared.lam_sensitivity = dw_sens, lam_sens
        prepared.active, prepared.active_mu = active, lam_w_qp[active]
        prepared.active_mu_sensitivity = mu_sens

    def _kkt_sensitivity(self, active: NDArray[np.intp]) -> tuple[Vector, Vector, Vector]:
        """d(dw, lambda, mu_active)/d x0 of the last linearisation's QP, active set fixed."""
        sqp = self.sqp
        qp = sqp.qp_data()
        nx, n, m = sqp.nx, sqp.size, qp.A.shape[0]
        pinned = np.concatenate([np.arange(nx), active])
        E = sp.csc_matrix((np.ones(pinned.size), (np.arange(pinned.size), pinned)), shape=(pinned.size, n))
        kkt = sp.bmat([[qp.H, qp.A.T, E.T], [qp.A, None, None], [E, None, None]], format="csc")
        rhs = np.zeros((n + m + pinned.size, nx))
        rhs[n + m : n + m + nx, :] = np.eye(nx)
        solution = spla.splu(kkt).solve(rhs)
        return solution[:n], solution[n : n + m], solution[n + m + nx :]

    def feedback(self, prepared: _Prepared, x_hat: Vector) -> _Feedback:
        """The prepared QP's solution at x_hat: the affine law when the active set holds,
        else the QP solver's."""
        nx = prepared.x_pred.size
        delta = x_hat - prepared.x_pred
        dw = prepared.dw + prepared.sensitivity @ delta
        w_new = prepared.w + dw
        inactive_ok = True
        tol = 1e-9
        if prepared.active.size:
            mu = prepared.active_mu + prepared.active_mu_sensitivity @ delta
            # Held-active bounds keep the sign of their multiplier (CasADi: lam_x < 0 at a
            # lower bound, > 0 at an upper bound); the others must be met.
            if np.any(np.sign(mu) != np.sign(prepared.active_mu)):
                inactive_ok = False
            free = np.ones(w_new.size, dtype=bool)
            free[prepared.active] = False
            free[:nx] = False
            if inactive_ok and (
                np.any(w_new[free] < prepared.lbw[free] - tol)
                or np.any(w_new[free] > prepared.ubw[free] + tol)
            ):
                inactive_ok = False
        elif np.any(w_new[nx:] < prepared.lbw[nx:] - tol) or np.any(w_new[nx:] > prepared.ubw[nx:] + tol):
            inactive_ok = False
        if inactive_ok:
            lam = prepared.lam + prepared.lam_sensitivity @ delta
            return _Feedback(dw, lam, prepared.lam_w.copy(), "affine")
        # The active set changed: solve the prepared QP at x_hat (the data do not depend on it).
        dw_qp, lam_qp, lam_w_qp = self.sqp.solve_qp(prepared.w, prepared.lbw, prepared.ubw, x_hat)
        return _Feedback(dw_qp.copy(), lam_qp.copy(), lam_w_qp.copy(), "qp")


# -- bounds and path-constraint rows (ConstrainedSqpEngine) ---------------------------------


@dataclass(frozen=True)
class _AffineLaw:
    """Values affine in the start state: at + slope (x0 - x_pred); at (n,), slope (n, nx)."""

    at: Vector
    slope: Vector

    def __call__(self, delta: Vector) -> Vector:
        return self.at + self.slope @ delta


@dataclass
class _RowPrepared:
    """The prepared QP with rows: its solution at x_pred (``step``), the bound-free step
    [dw; lambda; lam_x0] affine in x0 (``free``), and the QP's solution with the working set
    held, [dw; lambda; lam_x0; eta; slack] affine in x0 (``law``; eta: the held entries'
    multipliers in the order of ``keys``, slack: c + J dw - lower of the rows that apply)."""

    iteration: _RowIteration
    first: int
    w: Vector
    x_pred: Vector
    step: RowQpStep
    free: _AffineLaw
    law: _AffineLaw
    keys: NDArray[np.intp]  # the working set (a variable index, or size + a row)
    upper: NDArray[np.bool_]  # held at its upper bound
    lbw: Vector
    ubw: Vector
    time_s: float = 0.0

    def feedback(self, x_hat: Vector) -> _Feedback | None:
        return self.iteration.feedback(self, x_hat)


class _RowIteration:
    """The RTI's QP with the variable bounds and the path-constraint rows
    (``ConstrainedSqpEngine``), both by the engine's active-set method on the Riccati
    factorisation; the affine law holds the prepared working set as equalities."""

    def __init__(self, sqp: ConstrainedSqpEngine) -> None:
        self.sqp = sqp
        self._n_gap = sqp.nx * sqp.N

    def prepare(
        self,
        w: Vector,
        dual: Vector,
        lam_w: Vector,
        first: int,
        x_target: Vector,
        weight: float,
        theta: Vector | None,
    ) -> _RowPrepared | None:
        """The QP of the iterate (w, [lambda; nu]) at the predicted start (w's node ``first``),
        its working set guessed from the multipliers; None when the active-set method cannot
        solve it."""
        sqp = self.sqp
        x_pred = np.array(w[sqp.nlp.layout.x_index(first)])
        sqp.linearize_rows(w, dual, x_pred, x_target, weight, first, theta)
        step = sqp.row_qp_step(w, first, sqp.working_set_from(lam_w, dual, first))
        if step is None:
            return None
        free = _AffineLaw(np.concatenate(sqp.free_step), np.vstack(sqp.start_responses()))
        keys = np.fromiter(step.working, dtype=np.intp, count=len(step.working))
        upper = np.fromiter(step.working.values(), dtype=bool, count=keys.size)
        lbw, ubw = sqp.qp_bounds(first)
        law = self._held_law(step, keys, free.slope, first)
        return _RowPrepared(self, first, np.array(w), x_pred, step, free, law, keys, upper, lbw, ubw)

    def _held_law(
        self, step: RowQpStep, keys: NDArray[np.intp], free_slope: Vector, first: int
    ) -> _AffineLaw:
        """[dw; lambda; lam_x0; eta; slack] of the QP with the working set ``keys`` held, affine
        in x0 (its value at x_pred is ``step``'s)."""
        rows, size, nx = self.sqp.rows, self.sqp.size, self.sqp.nx
        eta = np.array([step.lam_w[k] if k < size else step.nu[k - size] for k in keys])
        slope, d_eta = self._held_slopes(keys, free_slope)
        lower = rows.lower(first)
        applies = np.flatnonzero(np.isfinite(lower))
        jacobian = rows.jacobian[applies]
        slack = rows.values[applies] + jacobian @ step.dw - lower[applies]
        at = np.concatenate([step.dw, step.lam, step.lam_w[:nx], eta, slack])
        return _AffineLaw(at, np.vstack([slope, d_eta, jacobian @ slope[:size]]))

    def _held_slopes(self, keys: NDArray[np.intp], free_slope: Vector) -> tuple[Vector, Vector]:
        """d [dw; lambda; lam_x0] / d x0 and d eta / d x0 with the entries ``keys`` held: their
        multipliers move by d eta = -M^-1 C (d dw_free / d x0), with C the held entries' rows
        (a unit vector, J_r) and M = C D' the Schur system of their responses D."""
        sqp, size = self.sqp, self.sqp.size
        if not keys.size:
            return free_slope, np.zeros((0, sqp.nx))
        D, L, X = sqp.entry_responses([int(k) for k in keys])
        schur = np.empty((keys.size, keys.size))
        c_slope = np.empty((keys.size, sqp.nx))
        for i, key in enumerate(keys):
            columns, values = (np.array([key]), np.ones(1)) if key < size else sqp.rows.row(key - size)
            schur[i] = D[:, columns] @ values
            c_slope[i] = values @ free_slope[columns]
        d_eta = np.asarray(-np.linalg.solve(schur, c_slope), dtype=np.float64)
        return free_slope + np.hstack([D, L, X]).T @ d_eta, d_eta

    def feedback(self, prepared: _RowPrepared, x_hat: Vector) -> _Feedback | None:
        """The prepared QP's solution at x_hat: the affine law when its working set holds,
        else the row QP at x_hat on the prepared factorisation (None when that fails)."""
        sqp, size, n_gap, nx = self.sqp, self.sqp.size, self._n_gap, self.sqp.nx
        delta = x_hat - prepared.x_pred
        values = prepared.law(delta)
        held = size + n_gap + nx
        eta, slack = values[held : held + prepared.keys.size], values[held + prepared.keys.size :]
        if self._holds(prepared, values[:size], eta, slack):
            return self._affine(prepared, values)
        free = prepared.free(delta)
        base = (free[:size], free[size : size + n_gap], free[size + n_gap :])
        step = sqp.row_qp_step(prepared.w, prepared.first, prepared.step.working, base)
        if step is None:
            return None
        active_rows = sum(1 for key in step.working if key >= size)
        return _Feedback(step.dw, np.concatenate([step.lam, step.nu]), step.lam_w, "qp", active_rows)

    def _holds(self, prepared: _RowPrepared, dw: Vector, eta: Vector, slack: Vector) -> bool:
        """True when the held working set is the QP's at this start: the other bounds met,
        the rows' linearised slack >= 0, the held multipliers of their side's sign (<= 0 at
        a lower bound and on a row, >= 0 at an upper bound)."""
        signed = np.where(prepared.upper, -eta, eta)
        tol = 1e-12 * max(1.0, float(np.abs(eta).max(initial=0.0)))
        return bool(
            not np.any(signed > tol)
            and np.all(slack >= -FEASIBILITY_TOL)
            and self.sqp.within_bounds(prepared.w + dw, prepared.lbw, prepared.ubw)
        )

    def _affine(self, prepared: _RowPrepared, values: Vector) -> _Feedback:
        """The feedback from the affine law's values: the dual vector [lambda; nu] and lam_w
        with the held entries' multipliers in place."""
        sqp, size, n_gap, nx = self.sqp, self.sqp.size, self._n_gap, self.sqp.nx
        keys = prepared.keys
        eta = values[size + n_gap + nx : size + n_gap + nx + keys.size]
        on_row = keys >= size
        nu = np.zeros(sqp.rows.count)
        nu[keys[on_row] - size] = eta[on_row]
        lam_w = np.zeros(size)
        lam_w[:nx] = values[size + n_gap : size + n_gap + nx]
        lam_w[keys[~on_row]] = eta[~on_row]
        dual = np.concatenate([values[size : size + n_gap], nu])
        return _Feedback(values[:size], dual, lam_w, "affine", int(on_row.sum()))
