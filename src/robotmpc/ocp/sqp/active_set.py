"""The QP of an SQP iteration with its bounds, on the last linearisation.

A primal-dual active-set method on the Riccati factorisation solves it first
(``ActiveSetQp``); CasADi's conic QP solver (``ConicQp``) when that method cannot. Both read
the QP data from the KKT function's buffer (``robotmpc.ocp.sqp.functions``). ``TailBounds``
holds the NLP's variable bounds per tail start; ``FactorSolves`` the further solves with the
factorisation (responses to gradient and start-state changes).

Multipliers follow CasADi's sign convention: lam_x <= 0 at a lower bound, >= 0 at an upper
one. The start state x_0 (the first nx entries of w) is pinned, never a working-set bound.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc.ocp.sqp.buffers import FunctionBuffer
from robotmpc.ocp.sqp.functions import FAST_ACTIVE
from robotmpc.ocp.tail_solvers import PinnedNlp

__all__ = ["FEASIBILITY_TOL", "MAX_ACTIVE", "ActiveSetQp", "ConicQp", "FactorSolves", "QpStep", "TailBounds"]

FEASIBILITY_TOL = 1e-9  # a step's end point may exceed a bound by this much
MAX_ACTIVE = 64  # the most bounds the active-set method may hold (its Schur system's size)

Vector = NDArray[np.float64]
QpStep = tuple[Vector, Vector, Vector, dict[int, bool]]
"""(dw, lambda, lam_w, working set) of a QP; the working set maps a variable index to its
side (True: upper bound)."""


class TailBounds:
    """The NLP's variable bounds for a tail from ``first``, cached per ``first``, read-only."""

    def __init__(self, nlp: PinnedNlp) -> None:
        self.nlp = nlp
        self.nx = nlp.nx
        self._qp: dict[int, tuple[Vector, Vector]] = {}
        self._free: dict[int, tuple[Vector, Vector]] = {}

    def qp(self, first: int) -> tuple[Vector, Vector]:
        """(lbw, ubw) of the QP (x_0 is pinned separately)."""
        cached = self._qp.get(first)
        if cached is None:
            lbw, ubw, _, _ = self.nlp.bounds(first)
            lbw.flags.writeable = False
            ubw.flags.writeable = False
            cached = self._qp[first] = (lbw, ubw)
        return cached

    def free(self, first: int) -> tuple[Vector, Vector]:
        """The bounds that apply to a step's end point, widened by the feasibility tolerance
        (x_0 excluded: it is pinned)."""
        cached = self._free.get(first)
        if cached is None:
            lbw, ubw = self.qp(first)
            lower, upper = lbw - FEASIBILITY_TOL, ubw + FEASIBILITY_TOL
            lower[: self.nx] = -np.inf
            upper[: self.nx] = np.inf
            lower.flags.writeable = False
            upper.flags.writeable = False
            cached = self._free[first] = (lower, upper)
        return cached

    def within(self, w_new: Vector, lbw: Vector, ubw: Vector) -> bool:
        """True when w_new meets the bounds (x_0 excepted: it is pinned)."""
        nx, tol = self.nx, FEASIBILITY_TOL
        return bool(np.all(w_new[nx:] >= lbw[nx:] - tol) and np.all(w_new[nx:] <= ubw[nx:] + tol))


class FactorSolves:
    """Solves with the last linearisation's Riccati factorisation for other right-hand sides."""

    def __init__(self, kkt: FunctionBuffer, solve: ca.Function, nx: int, N: int) -> None:
        self.nx, self.N = nx, N
        self.size = kkt.inp["w"].size
        self._linear = FunctionBuffer(solve)
        self._linear.bind_input("factor", kkt.out["factor"])  # the factorisation, shared

    def start_sensitivity(self) -> Vector:
        """d dw / d x0 of the bound-free step, (size, nx)."""
        return self.start_responses()[0]

    def start_responses(self) -> tuple[Vector, Vector, Vector]:
        """d (dw, lambda, lam_x0) / d x0 of the bound-free step: (size, nx), (nx N, nx), (nx, nx)."""
        linear = self._linear
        linear.inp["G"][:] = 0.0
        D0, out = linear.inp["D0"], linear.out
        responses = (
            np.empty((self.size, self.nx)),
            np.empty((self.nx * self.N, self.nx)),
            np.empty((self.nx, self.nx)),
        )
        for i in range(self.nx):
            D0[:] = 0.0
            D0[i] = 1.0
            linear()
            for response, name in zip(responses, ("dw", "lam_gap", "lam_x0"), strict=True):
                response[:, i] = out[name]
        return responses

    def gradient_responses(self, indices: NDArray[np.intp]) -> tuple[Vector, Vector, Vector]:
        """How the bound-free step answers a unit increase of the cost gradient at each of
        ``indices``: rows of (dw, lambda, lam_x0)."""
        m = indices.size
        linear = self._linear
        gradient = linear.inp["G"]
        linear.inp["D0"][:] = 0.0
        d_dw = np.empty((m, self.size))
        d_lam = np.empty((m, self.nx * self.N))
        d_lam_x0 = np.empty((m, self.nx))
        out = linear.out
        for j, index in enumerate(indices):
            gradient[:] = 0.0
            gradient[index] = 1.0
            linear()
            d_dw[j], d_lam[j], d_lam_x0[j] = out["dw"], out["lam_gap"], out["lam_x0"]
        return d_dw, d_lam, d_lam_x0


class ActiveSetQp:
    """A primal-dual active-set method for the last linearisation's QP on its factorisation.

    For a working set, the QP with those bounds as equalities is the bound-free step plus
    the responses to gradient changes at those indices, with multipliers nu from a small
    Schur system (KKT: H dw + grad + A' lambda + E' nu = 0). The set is updated by adding
    every violated bound and dropping every bound whose multiplier has the wrong sign until
    neither happens; then the step is the QP's solution (primal and dual feasible,
    complementary). Needs positive Riccati pivots: the QP is then strictly convex on the
    dynamics, and its solution unique.
    """

    def __init__(
        self,
        kkt: FunctionBuffer,
        solves: FactorSolves,
        active2: ca.Function,
        bounds: TailBounds,
        *,
        max_active: int,
        max_iter: int,
    ) -> None:
        self._kkt = kkt
        self._solves = solves
        self._bounds = bounds
        self.nx = bounds.nx
        self.size = solves.size
        self.max_active = max_active
        self.max_iter = max_iter
        self._active2 = FunctionBuffer(active2)
        for name, output in (
            ("factor", "factor"),
            ("dw0", "dw"),
            ("lam_gap0", "lam_gap"),
            ("lam_x00", "lam_x0"),
        ):
            self._active2.bind_input(name, kkt.out[output])

    def step(self, w: Vector, first: int, guess: dict[int, bool] | None = None) -> QpStep | None:
        """The QP's solution from the working set ``guess`` (e.g. the previous iteration's),
        or None when the method cannot (a non-positive pivot, too many active bounds, no
        convergence of the working set). dw and lambda may be views of the KKT buffer."""
        out = self._kkt.out
        dw0 = out["dw"]
        if not (out["pivot"][0] > 0 and math.isfinite(float(np.abs(dw0).max()))):
            return None
        working = dict(guess or {})
        if 0 < len(working) <= FAST_ACTIVE:
            step = self._two_bound_step(w, first, working)
            if step is not None:
                return step
        lower, upper = self._bounds.free(first)
        w_next0 = w + dw0
        for _ in range(self.max_iter):
            if not working:
                working = _violated(w_next0, lower, upper)
                if not working:
                    return dw0, out["lam_gap"], self._bound_multipliers(out["lam_x0"]), working
                continue
            if len(working) > self.max_active:
                return None
            held = self._held_step(w_next0, lower, upper, working)
            if held is None:
                return None
            indices, nu, dw, d_lam, d_lam_x0 = held
            if _update_working_set(working, w + dw, lower, upper, indices, nu):
                continue
            lam_w = self._bound_multipliers(out["lam_x0"] + nu @ d_lam_x0, indices, nu)
            return dw, out["lam_gap"] + nu @ d_lam, lam_w, working
        return None

    def _held_step(
        self, w_next0: Vector, lower: Vector, upper: Vector, working: dict[int, bool]
    ) -> tuple[NDArray[np.intp], Vector, Vector, Vector, Vector] | None:
        """The step with the working set held as equalities: (indices, nu, dw, d lambda / d nu,
        d lam_x0 / d nu), or None when it does not exist (a missing bound, a singular system)."""
        indices = np.fromiter(working, dtype=np.intp, count=len(working))
        sides = np.fromiter(working.values(), dtype=bool, count=len(working))
        d_dw, d_lam, d_lam_x0 = self._solves.gradient_responses(indices)
        schur = d_dw[:, indices].T  # d dw[indices] / d nu
        bound = np.where(sides, upper[indices] - FEASIBILITY_TOL, lower[indices] + FEASIBILITY_TOL)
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
        dw = self._kkt.out["dw"] + nu @ d_dw
        if not math.isfinite(float(np.abs(dw).max())):
            return None
        return indices, nu, dw, d_lam, d_lam_x0

    def _bound_multipliers(
        self, lam_x0: Vector, indices: NDArray[np.intp] | None = None, nu: Vector | None = None
    ) -> Vector:
        """lam_w: lam_x0 at the pinned start, nu at the working set's indices, else 0."""
        lam_w = np.zeros(self.size)
        lam_w[: self.nx] = lam_x0
        if indices is not None:
            lam_w[indices] = nu
        return lam_w

    def _two_bound_step(self, w: Vector, first: int, working: dict[int, bool]) -> QpStep | None:
        """The step with ``working`` (at most two bounds) held active, in one compiled call, if
        it is the QP's solution (the other bounds met, the multipliers' signs right)."""
        lbw, ubw = self._bounds.qp(first)
        lower, upper = self._bounds.free(first)
        call = self._active2
        inp, out = call.inp, call.out
        E = inp["E"].reshape(FAST_ACTIVE, self.size)
        E[:] = 0.0
        bound, used, checked = inp["bound"], inp["used"], inp["checked"]
        checked[:] = 1.0
        bound[:] = 0.0
        used[:] = 0.0
        indices = list(working)
        for j, index in enumerate(indices):
            E[j, index] = 1.0
            bound[j] = ubw[index] if working[index] else lbw[index]
            used[j] = 1.0
            checked[index] = 0.0
        if not np.all(np.isfinite(bound[: len(indices)])):
            return None
        inp["w"][:] = w
        inp["lower"][:] = lower
        inp["upper"][:] = upper
        call()
        nu = out["nu"]
        scale = 1e-12 * max(1.0, float(np.abs(nu).max()))
        for j, index in enumerate(indices):
            if (nu[j] < -scale) if working[index] else (nu[j] > scale):
                return None
        max_step, excess = out["checks"]  # max |dw|, how far the other bounds are exceeded
        if not (math.isfinite(float(max_step)) and excess <= 0):
            return None
        lam_w = self._bound_multipliers(out["lam_x0"], np.asarray(indices, dtype=np.intp), nu[: len(indices)])
        return out["dw"], out["lam_gap"], lam_w, working


def _violated(w_next: Vector, lower: Vector, upper: Vector) -> dict[int, bool]:
    """The bounds that w_next violates: index -> True at an upper bound."""
    working = {int(i): False for i in np.flatnonzero(w_next < lower)}
    working.update({int(i): True for i in np.flatnonzero(w_next > upper)})
    return working


def _update_working_set(
    working: dict[int, bool],
    w_next: Vector,
    lower: Vector,
    upper: Vector,
    indices: NDArray[np.intp],
    nu: Vector,
) -> bool:
    """Drop the held bounds whose multiplier has the wrong sign and add the violated ones, in
    place; False when there is neither (the step is the QP's solution)."""
    below = w_next < lower
    above = w_next > upper
    below[indices] = False
    above[indices] = False
    sides = np.fromiter(working.values(), dtype=bool, count=len(working))
    tol = 1e-12 * max(1.0, float(np.abs(nu).max()))
    wrong = np.where(sides, nu < -tol, nu > tol)
    if not (below.any() or above.any() or wrong.any()):
        return False
    for i in indices[wrong]:
        del working[int(i)]
    working.update({int(i): False for i in np.flatnonzero(below)})
    working.update({int(i): True for i in np.flatnonzero(above)})
    return True


class ConicQp:
    """The last linearisation's QP with its bounds by a CasADi conic solver (qrqp, hpipm)."""

    def __init__(
        self,
        kkt: FunctionBuffer,
        h_sparsity: ca.Sparsity,
        a_sparsity: ca.Sparsity,
        plugin: str,
        options: dict[str, Any],
    ) -> None:
        self._kkt = kkt
        self.nx = kkt.inp["x0"].size
        self.function = ca.conic("sqp_qp", plugin, {"h": h_sparsity, "a": a_sparsity}, options)
        self._call = FunctionBuffer(self.function)

    def solve(self, w: Vector, lbw: Vector, ubw: Vector, x0: Vector) -> tuple[Vector, Vector, Vector]:
        """(dw, lambda, lam_w), views of the solver's buffers (valid until its next call)."""
        data, qp = self._kkt.out, self._call.inp
        qp["h"][:] = data["H"]
        qp["g"][:] = data["grad"]
        qp["a"][:] = data["A"]
        qp["lba"][:] = -data["gap"]
        qp["uba"][:] = -data["gap"]
        lower, upper = qp["lbx"], qp["ubx"]
        np.subtract(lbw, w, out=lower)
        np.subtract(ubw, w, out=upper)
        nx = self.nx
        lower[:nx] = x0 - w[:nx]
        upper[:nx] = lower[:nx]
        self._call()
        out = self._call.out
        return out["x"], out["lam_a"], out["lam_x"]
