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

Only the feedback is the step's ``solve_time_s``; the preparation time is in the plan's
``stats["preparation_time_s"]``. The first step of a run has no iterate yet: it is solved to
convergence (IPOPT, cold), as RTI schemes are initialised.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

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
from robotmpc.ocp.tail_solvers import RawSolution, tail_result

__all__ = ["RealTimeIterationMpc", "RtiOptions"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RtiOptions:
    """Options of the real-time iteration: the SQP engine's (its QP solver, compilation)
    and IPOPT's for the converged first step."""

    sqp: SqpOptions = field(default_factory=SqpOptions)
    ipopt: PinnedIpopt = field(default_factory=PinnedIpopt)


@dataclass
class _Prepared:
    first: int
    w: NDArray[np.float64]
    x_pred: NDArray[np.float64]
    dw: NDArray[np.float64]
    lam: NDArray[np.float64]
    lam_w: NDArray[np.float64]
    sensitivity: NDArray[np.float64]  # d dw / d x0, (size, nx)
    lam_sensitivity: NDArray[np.float64]  # d lam_gap / d x0, (nx N, nx)
    active: NDArray[np.intp]  # bound indices held active (x_0 excluded)
    active_mu: NDArray[np.float64]
    active_mu_sensitivity: NDArray[np.float64]
    lbw: NDArray[np.float64]
    ubw: NDArray[np.float64]
    time_s: float


class RealTimeIterationMpc:
    """Shrinking-horizon NMPC by the real-time iteration, with the ``plan`` contract of
    ``ShrinkingHorizonMpc`` (so ``simulate_closed_loop`` runs it).

    Needs a soft terminal and no guiding constraints. The controller holds the iterate of
    the run in progress (step 0 starts a new one): one controller per concurrent run.
    """

    def __init__(self, settings: ShrinkingHorizonSettings, options: RtiOptions | None = None) -> None:
        if not isinstance(settings.terminal, SoftTerminal):
            raise ConfigError("the real-time iteration needs a soft terminal")
        if settings.guide is not None:
            raise ConfigError("the real-time iteration does not support guiding constraints")
        if settings.constraints:
            raise ConfigError(
                "the real-time iteration does not take path constraints yet (use ShrinkingHorizonMpc)"
            )
        self.settings = settings
        self.options = options or RtiOptions()
        self.build_time_s = 0.0
        self.preparation_time_s = 0.0
        self.prepared_start: tuple[float, ...] | None = None
        self._engine: PinnedEngine | None = None
        self._prepared: _Prepared | None = None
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
    def _sqp(self) -> SqpEngine:
        sqp = self.engine.sqp
        assert sqp is not None
        return sqp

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
        target = np.asarray(s.x_target)
        x_hat = np.asarray(x_hat, dtype=float)
        prepared = self._prepared
        if step == 0 or prepared is None or prepared.first != first:
            result = self.engine.solve(x_hat, target, weight, first, None, theta)
            if result.success and result.warm_start is not None:
                sqp = self._sqp
                lam = sqp.multipliers_from_nlp(result.warm_start.lam_g)
                self._prepare(result.warm_start.w, lam, first + s.intervals_per_step, weight)
            else:
                self._prepared = None
            return result, False, weight

        started = time.perf_counter()
        dw, lam, lam_w, kind = self._feedback(prepared, x_hat)
        feedback_time = time.perf_counter() - started
        w = prepared.w + dw
        sqp = self._sqp
        bounds, lam_g = sqp.nlp_multipliers(lam, lam_w)
        raw = RawSolution(
            w=w,
            lam_w=bounds,
            lam_g=lam_g,
            status=SolveStatus.SOLVED,
            solver_status=f"RTI feedback ({kind})",
            iterations=1,
            solve_time_s=feedback_time,
            stats={"preparation_time_s": prepared.time_s, "feedback": kind},
        )
        result = tail_result(
            self.engine.nlp, raw, first, target, weight, message="one real-time iteration (not converged)"
        )
        if first + s.intervals_per_step < s.intervals_total:
            self._prepare(w, lam, first + s.intervals_per_step, s.terminal_weight_at((step + 1) * s.delta))
        else:
            self._prepared = None
        return result, False, weight

    # -- the two phases ----------------------------------------------------------------------

    def _prepare(
        self, w: NDArray[np.float64], lam: NDArray[np.float64], first: int, weight: float | None
    ) -> None:
        started = time.perf_counter()
        s = self.settings
        sqp = self._sqp
        if first >= s.intervals_total or weight is None:
            self._prepared = None
            return
        p = sqp.parameters(np.asarray(s.x_target), weight, first, self._theta)
        lbw, ubw = sqp.qp_bounds(first)
        x_pred = np.array(w[sqp.nlp.layout.x_index(first)])
        sqp.linearize(w, lam, p, x_pred)
        dw, lam_new, lam_x0, pivot, sensitivity = sqp.riccati
        prepared = _Prepared(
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
            time_s=0.0,
        )
        if pivot > 0 and np.all(np.isfinite(dw)) and sqp.within_bounds(w + dw, lbw, ubw):
            # No bound active: the Riccati step and its affine law in x0. The multipliers
            # only shape the next Hessian: the predicted ones are kept.
            prepared.lam_w[: sqp.nx] = lam_x0
        else:
            self._with_active_bounds(prepared)
        prepared.time_s = time.perf_counter() - started
        self._prepared = prepared

    def _with_active_bounds(self, prepared: _Prepared) -> None:
        """The prepared QP with its bounds (by the QP solver at x_pred), and the derivatives of
        its solution with the active set held fixed."""
        sqp = self._sqp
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

    def _kkt_sensitivity(self, active: NDArray[np.intp]) -> tuple[NDArray, NDArray, NDArray]:
        """d(dw, lambda, mu_active)/d x0 of the last linearisation's QP, active set fixed."""
        sqp = self._sqp
        qp = sqp.qp_data()
        nx, n, m = sqp.nx, sqp.size, qp.A.shape[0]
        pinned = np.concatenate([np.arange(nx), active])
        E = sp.csc_matrix((np.ones(pinned.size), (np.arange(pinned.size), pinned)), shape=(pinned.size, n))
        kkt = sp.bmat([[qp.H, qp.A.T, E.T], [qp.A, None, None], [E, None, None]], format="csc")
        rhs = np.zeros((n + m + pinned.size, nx))
        rhs[n + m : n + m + nx, :] = np.eye(nx)
        solution = spla.splu(kkt).solve(rhs)
        return solution[:n], solution[n : n + m], solution[n + m + nx :]

    def _feedback(
        self, prepared: _Prepared, x_hat: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], str]:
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
            lam_w = prepared.lam_w.copy()
            return dw, lam, lam_w, "affine"
        # The active set changed: solve the prepared QP at x_hat (the data do not depend on it).
        dw_qp, lam_qp, lam_w_qp = self._sqp.solve_qp(prepared.w, prepared.lbw, prepared.ubw, x_hat)
        return dw_qp.copy(), lam_qp.copy(), lam_w_qp.copy(), "qp"
