"""Quasi-infinite-horizon terminal ingredients after Chen and Allgower (1998), computed and checked.

The report's section 3e argues the stability assumptions A1 to A6 in words and ends by
pointing at Chen and Allgower's scheme. This module computes it for any ``Model`` at a
steady state x_f; for the report's arm at its target (upright, q = (pi/2, 0): an inverted
double pendulum, an unstable equilibrium) by default. All shapes come from the model
(nx states, nu inputs), the bounds from ``design.bounds`` (the model's by default):

1. ``linearize``: A, B of dx/dt = f(x, u) (``model.ode``) at (x_f, u_s) from CasADi
   Jacobians, with u_s = ``model.equilibrium_input(x_f)`` the input that holds the model
   still (for the arm g(q_f), zero at the report's target to rounding), and a
   controllability test (``check_controllable``, the Hautus test).
2. ``design_terminal``: the stage cost F(x, u) = (x - x_f)'Q(x - x_f) + (u - u_s)'R(u - u_s),
   the LQR gain K of the linearisation (u = u_s + K (x - x_f)), kappa with
   0 <= kappa < -max Re eig(A + BK), and P from the Lyapunov equation

       (A_K + kappa I)' P + P (A_K + kappa I) = -(Q + K'RK),      A_K = A + BK.

   The terminal region is Omega_alpha = {x : (x - x_f)'P(x - x_f) <= alpha}. ``alpha_1`` is
   the largest level on which the linear feedback respects the input and state bounds (for
   the arm: the torque and velocity bounds; in closed form: max of c'e over e'Pe <= a is
   sqrt(a c'P^-1 c)); ``alpha`` <= alpha_1 is
   the largest level on which the nonlinear remainder phi(x) = f(x, u_s + K e) - A_K e
   satisfies e'P phi <= kappa e'P e (Chen and Allgower's condition). Then along the
   nonlinear closed loop under the linear feedback

       d/dt e'Pe = -e'(Q + K'RK)e - 2 (kappa e'Pe - e'P phi) <= -F(x, u_s + K e) < 0,

   so Omega_alpha is invariant and e'Pe is a local control Lyapunov function whose decrease
   bounds the stage cost: the terminal cost e'Pe and region Omega_alpha make the
   receding-horizon NMPC stable (``robotmpc.control.receding``). alpha is found by
   bisection on the level, the worst ratio e'P phi / e'Pe on each level by IPOPT from
   several seeded starts; ``sample_check`` cross-checks it by dense seeded sampling.

Why Q must be positive definite (assumption A2): the report's stage cost F = u'Ru does
not depend on x, so F(x, u_s) = 0 at any x != x_f and no class-K lower bound
F(x, u) >= a(|x - x_f|) exists; its argument that F can reach 2e7 with |u| = 1000 bounds F
from above, not from below. A small Q > 0 repairs that without changing the character of
the report's energy-optimal problem. The two-link arm's default ``DEFAULT_Q =
diag(1e3, 1e3, 1e2, 1e2)`` (other models must give Q) is scaled to R = diag(10, 10) and torques of up to 1000 N m: a 1 rad angle error costs per
second what a 10 N m torque (1 % of the bound) costs, a 1 rad/s velocity error what 3.2 N m
cost; the energy term, up to 2e7 per second, still dominates far from the target. Near the
target the LQR gain is dominated by stabilising the two unstable modes (eigenvalues
+2.04 and +1.28 1/s), so K hardly depends on Q at these levels.

The default ``kappa`` is 0.75 of its upper bound -max Re eig(A_K): a larger kappa leaves more
room for the nonlinearity (larger alpha) but gives a larger P (a thinner ellipsoid); the
region's volume, alpha^2 / sqrt(det P), is largest near that fraction for the benchmark arm.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from robotmpc._random import RngLike, as_generator
from robotmpc._validation import broadcast_vector
from robotmpc._validation import finite_vector as _vector
from robotmpc.errors import ConfigError
from robotmpc.limits import check_limit
from robotmpc.models.base import Model
from robotmpc.models.bounds import Bounds
from robotmpc.models.two_link import ArmParameters, TwoLinkArm, as_model
from robotmpc.ocp.problems import EllipsoidalTerminalSet, SoftTerminal
from robotmpc.ocp.solver import IpoptOptions

__all__ = [
    "CONTROLLABILITY_RTOL",
    "DEFAULT_KAPPA_FRACTION",
    "DEFAULT_Q",
    "Linearization",
    "SampleCheck",
    "TerminalDesign",
    "TerminalIngredients",
    "check_controllable",
    "design_terminal",
    "linearize",
    "sample_check",
]

logger = logging.getLogger(__name__)

DEFAULT_Q: tuple[float, ...] = (1e3, 1e3, 1e2, 1e2)
"""Diagonal of the two-link arm's default state weight (rad^-2 and (rad/s)^-2, in the units
of u'Ru); other models have no default Q."""
DEFAULT_KAPPA_FRACTION = 0.75
"""The default kappa as a fraction of its upper bound -max Re eig(A + BK)."""
DEFAULT_R = 10.0
"""The default input weight, every input (the report's R = diag(10, 10) for the arm)."""

_RADIUS_FLOOR = 1e-4  # the worst-ratio search covers levels in [1e-8 a, a] (ratio -> 0 below)


# -- 1. linearisation ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Linearization:
    """The linearisation d(x - x_f)/dt = A (x - x_f) + B (u - u_s) at a steady state.

    Attributes
    ----------
    x_target: the steady state x_f, shape (nx,) (for an arm: velocities zero).
    u_target: u_s, the model's equilibrium input at x_f, shape (nu,) (for the arm g(q_f), N m);
        f(x_f, u_s) = 0.
    A: df/dx at (x_f, u_s), shape (nx, nx) (for the arm 1/s and 1/s^2).
    B: df/du at (x_f, u_s), shape (nx, nu) (for the arm rad/(N m s^2)).
    """

    x_target: NDArray[np.float64]
    u_target: NDArray[np.float64]
    A: NDArray[np.float64]
    B: NDArray[np.float64]

    @property
    def eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of A, shape (nx,), 1/s (the upright arm has two in the right half-plane)."""
        return np.linalg.eigvals(self.A).astype(np.complex128)


def _target_of(model: Model, x_target: ArrayLike | None) -> tuple[float, ...]:
    if x_target is None:
        if model.default_target is None:
            raise ConfigError(f"`x_target` is required: model `{model.name}` has no default target")
        x_target = model.default_target
    return _vector(x_target, model.nx, "x_target")


def linearize(model: Model | ArmParameters, x_target: ArrayLike | None = None) -> Linearization:
    """A and B of the model at the steady state x_target (default: the model's target) with
    u_s = ``model.equilibrium_input(x_target)`` (g(q_target) for the arm).

    ``model`` may be ``ArmParameters`` (the two-link arm of that set). Raises ``ConfigError``
    if x_target is no steady state (for the arm: non-zero velocities).
    """
    resolved: Model = as_model(model, "model")
    xf: NDArray[np.float64] = np.asarray(_target_of(resolved, x_target), dtype=float)
    try:
        us = np.asarray(resolved.equilibrium_input(xf), dtype=float).ravel()
    except ConfigError as exc:
        raise ConfigError(f"`x_target` must be a steady state: {exc}") from None
    x = ca.SX.sym("x", resolved.nx)
    u = ca.SX.sym("u", resolved.nu)
    xdot = resolved.ode(x, u)
    jacobians = ca.Function("AB", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
    a, b = jacobians(xf, us)
    return Linearization(x_target=xf, u_target=us, A=np.asarray(a, dtype=float), B=np.asarray(b, dtype=float))


CONTROLLABILITY_RTOL = 1e-9
"""Relative tolerance of the Hautus test: a singular value of [A - lam I, B] (B's columns at
unit norm) counts when it exceeds this fraction of the matrix's largest one.

Why this value: an uncontrollable mode makes [A - lam I, B] exactly singular at the true lam;
at the computed lam (backward error about n eps ||A||) its smallest singular value is about
n eps cond(lam) ||A||, below 1e-13 relative for the arms' simple eigenvalues (condition
numbers up to 28, so100), so 1e-9 keeps four decades above rounding: a mode hidden by a
random rotation in any catalogue arm's linearisation is found. Every controllable pair met
here lies far above it: the smallest relative singular value over the eigenvalues of the
catalogue arms at their targets is 5e-5 (xarm7; so100 6.1e-5, double_pendulum 5.6e-5, panda
1.6e-4, ur5 2.6e-3, the two-link benchmark 6.4e-2), four to five decades above the
tolerance. A mode closer to uncontrollable than 1e-9 would need LQR gains beyond any torque
bound anyway.
"""


def _hautus_ranks(
    a: NDArray[np.float64], b: NDArray[np.float64], rtol: float
) -> list[tuple[complex, int, float]]:
    """(lam, rank [A - lam I, B], smallest / largest singular value) for every eigenvalue lam
    of A, shape (n, n), with B (n, m) (m may be 0)."""
    n = a.shape[0]
    found = []
    for lam in np.linalg.eigvals(a):
        pencil = np.hstack([a - lam * np.eye(n), b])
        s = np.linalg.svd(pencil, compute_uv=False)
        largest = max(float(s[0]), 1e-300)
        found.append((complex(lam), int(np.sum(s > rtol * largest)), float(s[n - 1]) / largest))
    return found


def check_controllable(A: ArrayLike, B: ArrayLike, *, rtol: float = CONTROLLABILITY_RTOL) -> int:
    """Decide controllability of (A, B) by the Hautus (PBH) test; returns n, or raises
    ``ConfigError`` naming the uncontrollable modes.

    (A, B) is controllable exactly when rank [A - lam I, B] = n at every eigenvalue lam of A.
    B's columns are scaled to unit norm first (that changes no rank, keeps the inputs
    comparable); a rank counts the singular values above ``rtol`` times the largest
    (``CONTROLLABILITY_RTOL`` says why 1e-9). The rank of the Krylov matrix [B, AB, ...,
    A^(n-1)B] decides the same question in exact arithmetic, but its columns grow like
    |lam|^k: for the real arms (eigenvalues up to 17 1/s, 10 to 14 states) its singular
    values span 9 to 17 decades and a conditioning threshold calls controllable arms
    uncontrollable (so100: Krylov 7e-10, Hautus 6e-5), so it is not used.

    Limits: at a defective eigenvalue (a Jordan block) the computed lam is perturbed by
    about eps^(1/k); an uncontrollable mode there can then pass, and the LQR design that
    follows fails on it instead (``design_terminal`` raises).
    """
    a = np.asarray(A, dtype=float)
    b = np.asarray(B, dtype=float)
    n = a.shape[0] if a.ndim == 2 else -1
    if a.shape != (n, n) or b.ndim != 2 or b.shape[0] != n:
        raise ConfigError(f"`A` must be square and `B` have as many rows, got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ConfigError("all entries of `A` and `B` must be finite")
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float)) or not 0 < rtol < 1:
        raise ConfigError(f"`rtol` must be a number in (0, 1), got {rtol!r}")
    norms = np.linalg.norm(b, axis=0)
    b = b[:, norms > 0] / norms[norms > 0]
    ranks = _hautus_ranks(a, b, float(rtol))
    lowest = min(rank for _, rank, _ in ranks)
    if lowest < n:
        modes = ", ".join(
            (f"{lam.real:.4g}{lam.imag:+.4g}j" if lam.imag != 0 else f"{lam.real:.4g}")
            + f" (smallest singular value {ratio:.1e} of the largest)"
            for lam, rank, ratio in ranks
            if rank < n
        )
        raise ConfigError(
            f"the linearisation is not controllable: rank [A - lam I, B] = {lowest} < {n} at the "
            f"uncontrollable eigenvalue(s) of A: {modes}; Hautus test, singular values below "
            f"{rtol:g} of the largest count as zero; an LQR terminal controller needs a "
            "controllable linearisation"
        )
    return n


# -- 2. terminal ingredients --------------------------------------------------------------------


def _weight_matrix(value: Any, n: int, name: str) -> NDArray[np.float64]:
    """An n x n matrix, or its diagonal as n numbers (one number is broadcast)."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"`{name}` must be {n} numbers (a diagonal) or a {n}x{n} matrix, got {value!r}"
        ) from None
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.shape == (n,):
        array = np.diag(array)
    if array.shape != (n, n) or not np.all(np.isfinite(array)):
        raise ConfigError(
            f"`{name}` must be {n} finite numbers (a diagonal) or a {n}x{n} matrix, got {value!r}"
        )
    if not np.allclose(array, array.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(f"`{name}` must be symmetric")
    return 0.5 * array + 0.5 * array.T  # (halved first: no overflow for entries near the float limit)


@dataclass(frozen=True)
class TerminalDesign:
    """What the terminal ingredients are computed from.

    Parameters
    ----------
    model: the model (any ``Model``; ``ArmParameters`` for the two-link arm of that set;
        default the benchmark arm).
    x_target: the steady state x_f, shape (nx,) (an arm's at rest); default the model's target.
    Q: state weight, an nx x nx symmetric positive definite matrix, its diagonal (nx numbers)
        or one number for all; default ``DEFAULT_Q`` for the two-link arm, required otherwise.
    R: diagonal of the input weight, nu values (or one for all), each > 0 (default 10: the
        report's (10, 10) for the arm). Stored as nu values.
    kappa: the Lyapunov shift, 0 <= kappa < -max Re eig(A + BK), 1/s; None for
        ``DEFAULT_KAPPA_FRACTION`` of the bound.
    bounds: the input and state bounds the linear feedback must respect in Omega_alpha
        (infinite ones are free; at least one must be finite); default the model's.
    starts: starts of the worst-ratio optimisation (IPOPT) on every level of the bisection:
        the best of ``directions`` seeded directions on the level, plus the previous worst point.
    directions: seeded unit directions sampled on every level to pick the starts.
    seed: seed of the directions (the result does not depend on anything else).
    rtol: relative width at which the bisection on alpha stops.
    """

    model: Model = field(default_factory=lambda: as_model(ArmParameters.benchmark()))
    x_target: tuple[float, ...] = None  # type: ignore[assignment]
    Q: Any = None
    R: float | tuple[float, ...] = DEFAULT_R
    kappa: float | None = None
    bounds: Bounds = None  # type: ignore[assignment]
    starts: int = 4
    directions: int = 20000
    seed: int = 0
    rtol: float = 1e-5

    def __post_init__(self) -> None:
        model = as_model(self.model, "model")
        object.__setattr__(self, "model", model)
        nx, nu = model.nx, model.nu
        object.__setattr__(self, "x_target", _target_of(model, self.x_target))
        if self.Q is None:
            if not isinstance(model, TwoLinkArm):
                raise ConfigError(
                    f"`Q` is required for model `{model.name}` (DEFAULT_Q is the two-link arm's): "
                    f"{nx} numbers (a diagonal), a matrix of {nx}x{nx}, or one number"
                )
            object.__setattr__(self, "Q", DEFAULT_Q)
        q = _weight_matrix(self.Q, nx, "Q")
        try:
            smallest = float(np.linalg.eigvalsh(q).min())
        except np.linalg.LinAlgError:
            raise ConfigError(
                "`Q` is too large to decide its definiteness: keep its entries at most 1e150"
            ) from None
        if smallest <= 0:
            raise ConfigError(
                f"`Q` must be positive definite (smallest eigenvalue {smallest:g}): with a singular Q "
                "the stage cost F(x, u_s) vanishes away from x_target and the lower bound A2 fails "
                "(the report's F = u'Ru is Q = 0); pick a small Q > 0, e.g. diag(1e3, 1e3, 1e2, 1e2)"
            )
        object.__setattr__(self, "Q", tuple(tuple(float(v) for v in row) for row in q))
        r = broadcast_vector(self.R, nu, "R")
        if min(r) <= 0:
            raise ConfigError(f"`R` must be > 0 (LQR needs a positive definite input weight), got {list(r)}")
        object.__setattr__(self, "R", r)
        if self.kappa is not None:
            if isinstance(self.kappa, bool) or not isinstance(self.kappa, (int, float)):
                raise ConfigError(f"`kappa` must be a number >= 0 or None, got {self.kappa!r}")
            if not (math.isfinite(self.kappa) and self.kappa >= 0):
                raise ConfigError(f"`kappa` must be a finite number >= 0, got {self.kappa}")
            object.__setattr__(self, "kappa", float(self.kappa))
        bounds = model.bounds if self.bounds is None else self.bounds
        if not isinstance(bounds, Bounds):
            raise ConfigError(f"`bounds` must be Bounds or None, got {type(bounds).__name__}")
        object.__setattr__(self, "bounds", bounds.check_dimensions(nx, nu))
        if isinstance(self.starts, bool) or not isinstance(self.starts, int) or self.starts < 1:
            raise ConfigError(f"`starts` must be an integer >= 1, got {self.starts!r}")
        if isinstance(self.directions, bool) or not isinstance(self.directions, int) or self.directions < 1:
            raise ConfigError(f"`directions` must be an integer >= 1, got {self.directions!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"`seed` must be an integer >= 0, got {self.seed!r}")
        if not (isinstance(self.rtol, float) and 0 < self.rtol < 0.1):
            raise ConfigError(f"`rtol` must be a float in (0, 0.1), got {self.rtol!r}")

    @property
    def Q_matrix(self) -> NDArray[np.float64]:
        """Q, shape (nx, nx)."""
        return np.asarray(self.Q, dtype=float)

    @property
    def R_matrix(self) -> NDArray[np.float64]:
        """diag(R), shape (nu, nu)."""
        return np.diag(self.R)


@dataclass(frozen=True, eq=False)
class TerminalIngredients:
    """Chen and Allgower's terminal cost e'Pe and region Omega_alpha, with their certificates.

    Attributes
    ----------
    design: what they were computed from.
    linearization: A, B, x_f, u_s.
    controllability_rank: nx, the rank of [A - lam I, B] at every eigenvalue lam of A (the
        Hautus test of ``check_controllable``; the design stops when it is lower).
    K: LQR gain, shape (nu, nx) (for the arm N m/rad and N m s/rad); the feedback is
        u = u_s + K (x - x_f).
    riccati: the LQR Riccati solution X (cost-to-go e'Xe of the linearisation), (nx, nx).
    kappa: the shift used, 1/s; kappa_max = -max Re eig(A + BK) its (exclusive) upper bound.
    closed_loop_eigenvalues: eig(A + BK), shape (nx,), 1/s.
    P: the Lyapunov solution, (nx, nx), symmetric positive definite.
    lyapunov_residual: ||(A_K + kappa I)'P + P(A_K + kappa I) + Q + K'RK|| / ||Q + K'RK||
        (Frobenius).
    alpha_1: the largest level on which u_s + K e and the states respect the bounds (for the
        arm: the torques and the velocities).
    alpha_1_limited_by: the name of the input or state whose bound fixes alpha_1 (for the
        arm ``u1``, ``u2``, ``dq1`` or ``dq2``).
    alpha: the largest level <= alpha_1 on which e'P phi <= kappa e'Pe (to ``design.rtol``).
    ratio_max: the worst e'P phi / e'Pe found on Omega_alpha (<= kappa).
    ratio_above: the worst ratio found on the first level above alpha that the bisection
        rejected (> kappa), None when alpha = alpha_1.
    bisection_steps: levels tried; solve_time_s: wall time of the whole design.
    """

    design: TerminalDesign
    linearization: Linearization
    controllability_rank: int
    K: NDArray[np.float64]
    riccati: NDArray[np.float64]
    kappa: float
    kappa_max: float
    closed_loop_eigenvalues: NDArray[np.complex128]
    P: NDArray[np.float64]
    lyapunov_residual: float
    alpha_1: float
    alpha_1_limited_by: str
    alpha: float
    ratio_max: float
    ratio_above: float | None
    bisection_steps: int
    solve_time_s: float

    @property
    def x_target(self) -> NDArray[np.float64]:
        return self.linearization.x_target

    @property
    def u_target(self) -> NDArray[np.float64]:
        return self.linearization.u_target

    @property
    def Q(self) -> NDArray[np.float64]:
        return self.design.Q_matrix

    @property
    def R(self) -> NDArray[np.float64]:
        return self.design.R_matrix

    @property
    def limited_by_nonlinearity(self) -> bool:
        """True when alpha < alpha_1 (the remainder, not the bounds, sizes the region)."""
        return self.alpha < self.alpha_1

    @property
    def terminal_cost(self) -> SoftTerminal:
        """The terminal penalty 1 * e'Pe for a ``FixedTimeProblem``."""
        return SoftTerminal(1.0, tuple(tuple(float(v) for v in row) for row in self.P))

    @property
    def terminal_set(self) -> EllipsoidalTerminalSet:
        """The terminal constraint e'Pe <= alpha for a ``FixedTimeProblem``, posed as the same
        set e'(P / alpha)e <= 1: the solver meets a constraint to an absolute tolerance (IPOPT
        about 1e-8), which then reads relative to alpha (for so100 alpha is 4e-4, and e'Pe <=
        alpha met to 1e-8 would leave the plan 2.5e-5 alpha outside Omega_alpha)."""
        scaled = self.P / self.alpha
        return EllipsoidalTerminalSet(tuple(tuple(float(v) for v in row) for row in scaled), 1.0)

    def level(self, x: ArrayLike) -> NDArray[np.float64] | float:
        """(x - x_f)'P(x - x_f) for x of shape (nx,) or (n, nx)."""
        e = np.asarray(x, dtype=float) - self.x_target
        values = np.einsum("...i,ij,...j->...", e, self.P, e)
        return float(values) if np.ndim(values) == 0 else values

    def feedback(self, x: ArrayLike) -> NDArray[np.float64]:
        """u_s + K (x - x_f), shape (nu,) or (n, nu)."""
        e = np.asarray(x, dtype=float) - self.x_target
        return self.u_target + e @ self.K.T

    def half_axes(self) -> NDArray[np.float64]:
        """Largest |e_i| over Omega_alpha per state, sqrt(alpha (P^-1)_ii), shape (nx,)."""
        return np.sqrt(self.alpha * np.diag(np.linalg.inv(self.P)))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record (u = u_target + K (x - x_target))."""
        lin = self.linearization
        return {
            "A": lin.A.tolist(),
            "B": lin.B.tolist(),
            "K": self.K.tolist(),
            "P": self.P.tolist(),
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "kappa": self.kappa,
            "kappa_max": self.kappa_max,
            "alpha_1": self.alpha_1,
            "alpha_1_limited_by": self.alpha_1_limited_by,
            "alpha": self.alpha,
            "alpha_limited_by": "nonlinearity" if self.limited_by_nonlinearity else "bounds",
            "ratio_max": self.ratio_max,
            "ratio_above": self.ratio_above,
            "margin": self.kappa - self.ratio_max,
            "x_target": lin.x_target.tolist(),
            "u_target": lin.u_target.tolist(),
            "eigenvalues_A": _complex_list(lin.eigenvalues),
            "eigenvalues_A_K": _complex_list(self.closed_loop_eigenvalues),
            "eigenvalues_P": np.linalg.eigvalsh(self.P).tolist(),
            "controllability_rank": self.controllability_rank,
            "lyapunov_residual": self.lyapunov_residual,
            "half_axes": self.half_axes().tolist(),
            "bisection_steps": self.bisection_steps,
            "solve_time_s": self.solve_time_s,
        }


def _complex_list(values: NDArray[np.complex128]) -> list[list[float]]:
    """[[re, im], ...] sorted by real part (JSON has no complex numbers)."""
    ordered = sorted(values, key=lambda v: (v.real, v.imag))
    return [[float(v.real), float(v.imag)] for v in ordered]


def _remainder_ratio(
    model: Model, lin: Linearization, K: NDArray[np.float64], P: NDArray[np.float64]
) -> tuple[ca.Function, ca.Function]:
    """(ratio(e) = e'P phi(e) / e'Pe, rate(e) = d/dt e'Pe under u_s + Ke), as CasADi functions."""
    f = model.ode
    e = ca.SX.sym("e", model.nx)
    k_dm, p_dm = ca.DM(K), ca.DM(P)
    xdot = f(ca.DM(lin.x_target) + e, ca.DM(lin.u_target) + ca.mtimes(k_dm, e))
    phi = xdot - ca.mtimes(ca.DM(lin.A + lin.B @ K), e)
    level = ca.bilin(p_dm, e, e)
    ratio = ca.Function("ratio", [e], [ca.bilin(p_dm, e, phi) / level], ["e"], ["ratio"])
    rate = ca.Function("rate", [e], [2 * ca.dot(ca.mtimes(p_dm, e), xdot)], ["e"], ["rate"])
    return ratio, rate


class _WorstRatio:
    """max of e'P phi / e'Pe over 1e-8 a <= e'Pe <= a by IPOPT from several starts.

    In whitened coordinates e = sqrt(a) L^-T z (P = L L'), e'Pe = a |z|^2 and the level is
    a parameter, so one NLP serves every level of the bisection.
    """

    def __init__(self, ratio: ca.Function, P: NDArray[np.float64]) -> None:
        self._whiten = np.linalg.inv(np.linalg.cholesky(P).T)  # L^-T
        z = ca.SX.sym("z", P.shape[0])
        scale = ca.SX.sym("sqrt_a")
        e = scale * ca.mtimes(ca.DM(self._whiten), z)
        value = ratio(e)
        self._value = ca.Function("value", [z, scale], [value])
        options = IpoptOptions(tol=1e-10, max_iter=200).to_casadi()
        self._solver = ca.nlpsol(
            "worst_ratio", "ipopt", {"x": z, "p": scale, "f": -value, "g": ca.dot(z, z)}, options
        )

    def __call__(
        self, level: float, directions: NDArray[np.float64], starts: int, extra: list[NDArray[np.float64]]
    ) -> tuple[float, NDArray[np.float64]]:
        """(worst ratio, its z) on the level.

        ``directions`` (m, nx) are seeded unit vectors: the ratio is evaluated at all of them on
        the level, and IPOPT polishes the ``starts`` best of them that point in distinct
        directions (and ``extra``, worst points of earlier levels).
        """
        scale = math.sqrt(level)
        values = np.asarray(self._value.map(directions.shape[0])(directions.T, scale), dtype=float).ravel()
        order = np.argsort(-values)
        # The best directions, one per basin: skip those within ~18 degrees of one already taken.
        candidates: list[NDArray[np.float64]] = [] if extra is None else list(extra)
        taken: list[NDArray[np.float64]] = []
        for i in order:
            if len(taken) == starts:
                break
            if all(abs(float(directions[i] @ t)) < 0.95 for t in taken):
                taken.append(directions[i])
        candidates += taken
        best, best_z = float(values[order[0]]), directions[order[0]]
        for start in candidates:
            solution = self._solver(x0=start, p=scale, lbg=_RADIUS_FLOOR**2, ubg=1.0)
            z = np.asarray(solution["x"], dtype=float).ravel()
            if not np.all(np.isfinite(z)):
                continue  # the start's value is already among the sampled ones
            # IPOPT meets |z| <= 1 to its constraint tolerance: project onto the level set, so
            # that every value compared is the ratio at a point of Omega_a.
            z = z / max(1.0, float(np.linalg.norm(z)))
            value = float(self._value(z, scale))
            if value > best:
                best, best_z = value, z
        return best, best_z

    def point(self, level: float, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return math.sqrt(level) * self._whiten @ z


def _bounded_rows(
    lin: Linearization, K: NDArray[np.float64], bounds: Bounds, model: Model
) -> list[tuple[str, NDArray[np.float64], float, float, float]]:
    """(name, row c, centre, lower, upper) of every input and state with a finite bound, inputs
    first: u_i = u_s,i + K_i e and x_j = x_f,j + e_j."""
    rows = []
    identity = np.eye(model.nx)
    for names, matrix, centres, lower, upper in (
        (model.u_names, K, lin.u_target, bounds.u_min, bounds.u_max),
        (model.x_names, identity, lin.x_target, bounds.x_min, bounds.x_max),
    ):
        for i, name in enumerate(names):
            if math.isfinite(lower[i]) or math.isfinite(upper[i]):
                rows.append((name, matrix[i], float(centres[i]), float(lower[i]), float(upper[i])))
    return rows


def _alpha_1(
    lin: Linearization, K: NDArray[np.float64], P: NDArray[np.float64], bounds: Bounds, model: Model
) -> tuple[float, str]:
    """Largest a with u_min <= u_s + K e <= u_max and x_min <= x_f + e <= x_max on e'Pe <= a."""
    p_inv = np.linalg.inv(P)
    levels, names = [], []
    for name, row, centre, lower, upper in _bounded_rows(lin, K, bounds, model):
        room = min(upper - centre, centre - lower)  # = limit - |centre| for symmetric bounds
        if room <= 0:
            where = (
                f"|{name}| = {abs(centre):g} >= {upper:g}"
                if lower == -upper
                else f"{name} = {centre:g} outside ({lower:g}, {upper:g})"
            )
            raise ConfigError(
                f"the steady state is not inside the bounds: {where} "
                "(assumption A1 needs (x_f, u_s) in the interior)"
            )
        levels.append(room**2 / float(row @ p_inv @ row))
        names.append(name)
    if not levels:
        raise ConfigError(
            "`bounds` bound no input and no state: the linear feedback then meets no bound and "
            "alpha_1 is unbounded; give the design finite bounds"
        )
    index = int(np.argmin(levels))
    return float(levels[index]), names[index]


def design_terminal(design: TerminalDesign | None = None) -> TerminalIngredients:
    """Compute K, P, kappa, alpha_1 and alpha (see the module docstring).

    Raises ``ConfigError`` for an uncontrollable linearisation, a kappa outside
    [0, -max Re eig(A + BK)), or a steady state on the bounds.
    """
    design = design or TerminalDesign()
    started = time.perf_counter()
    model = design.model
    nx = model.nx
    lin = linearize(model, design.x_target)
    rank = check_controllable(lin.A, lin.B)
    q, r = design.Q_matrix, design.R_matrix
    try:
        riccati = scipy.linalg.solve_continuous_are(lin.A, lin.B, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(f"the LQR design fails for these `Q` and `R` (rescale them): {exc}") from None
    if not np.all(np.isfinite(riccati)):
        raise ConfigError(
            "the LQR design fails for these `Q` and `R` (rescale them): the Riccati solution is not finite"
        )
    riccati = 0.5 * (riccati + riccati.T)
    K = -np.linalg.solve(r, lin.B.T @ riccati)
    a_k = lin.A + lin.B @ K
    closed = np.linalg.eigvals(a_k).astype(np.complex128)
    kappa_max = float(-np.max(closed.real))
    kappa = DEFAULT_KAPPA_FRACTION * kappa_max if design.kappa is None else design.kappa
    if not 0 <= kappa < kappa_max:
        raise ConfigError(
            f"`kappa` must satisfy 0 <= kappa < -max Re eig(A + BK) = {kappa_max:.6g} 1/s, got {kappa:g}"
        )
    q_star = q + K.T @ r @ K
    shifted = a_k + kappa * np.eye(nx)
    try:
        P = scipy.linalg.solve_continuous_lyapunov(shifted.T, -q_star)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(
            f"the Lyapunov equation for P has no solution here (rescale `Q`, `R`, `kappa`): {exc}"
        ) from None
    P = 0.5 * (P + P.T)
    residual = float(np.linalg.norm(shifted.T @ P + P @ shifted + q_star) / np.linalg.norm(q_star))
    if np.linalg.eigvalsh(P).min() <= 0:  # cannot happen for a Hurwitz A_K + kappa I; kept as a guard
        raise ConfigError("the Lyapunov solution P is not positive definite; lower `kappa`")
    alpha_1, limited_by = _alpha_1(lin, K, P, design.bounds, model)

    ratio, _ = _remainder_ratio(model, lin, K, P)
    worst = _WorstRatio(ratio, P)
    rng = np.random.default_rng(design.seed)
    directions = rng.standard_normal((design.directions, nx))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)

    found: list[NDArray[np.float64]] = []  # the worst point of every level so far

    def search(level: float, starts: int, extra: int = 4) -> float:
        value, z = worst(level, directions, starts, found[-extra:] if extra else [])
        if not any(np.allclose(z, other, atol=1e-6) for other in found):
            found.append(z)
        return value

    steps = 1
    value = search(alpha_1, design.starts)
    alpha, ratio_max, ratio_above = alpha_1, value, None
    hi, ratio_hi = alpha_1, value
    while ratio_max > kappa:
        # Bracket by decades below the rejected level, then bisect geometrically:
        # lo satisfies the condition, hi does not.
        lo = hi / 10.0
        while (ratio_lo := search(lo, design.starts)) > kappa:
            hi, ratio_hi, lo = lo, ratio_lo, lo / 10.0
            steps += 1
            if lo < alpha_1 * 1e-12:
                raise ConfigError("no level satisfies Chen and Allgower's condition; lower `kappa`")
        while hi / lo - 1.0 > design.rtol:
            mid = math.sqrt(lo * hi)
            value = search(mid, design.starts)
            steps += 1
            if value <= kappa:
                lo, ratio_lo = mid, value
            else:
                hi, ratio_hi = mid, value
        # Verify the accepted level with four times the starts and every worst point found;
        # if that finds a violation, bisect again below it.
        alpha, ratio_max, ratio_above = lo, search(lo, 4 * design.starts, len(found)), ratio_hi
        steps += 1
        if ratio_max > kappa:
            logger.info("level %.6g rejected on verification (ratio %.6g); bisecting below", lo, ratio_max)
            hi, ratio_hi = lo, ratio_max
    elapsed = time.perf_counter() - started
    logger.info("terminal ingredients: alpha_1 = %.6g, alpha = %.6g (%d levels)", alpha_1, alpha, steps)
    return TerminalIngredients(
        design=design,
        linearization=lin,
        controllability_rank=rank,
        K=K,
        riccati=riccati,
        kappa=float(kappa),
        kappa_max=kappa_max,
        closed_loop_eigenvalues=closed,
        P=P,
        lyapunov_residual=residual,
        alpha_1=alpha_1,
        alpha_1_limited_by=limited_by,
        alpha=float(alpha),
        ratio_max=float(ratio_max),
        ratio_above=ratio_above,
        bisection_steps=steps,
        solve_time_s=elapsed,
    )


# -- the sampling cross-check ---------------------------------------------------------------------


@dataclass(frozen=True)
class SampleCheck:
    """Dense seeded sampling of Omega_alpha: half uniform inside, half on the boundary.

    Attributes
    ----------
    n_samples: points checked inside Omega_alpha (boundary included).
    ratio_max: the largest e'P phi / e'Pe sampled (must be <= kappa and, if the
        optimisation found the worst case, <= ingredients.ratio_max up to rounding).
    level_rate_max: the largest (d/dt e'Pe) / e'Pe under u_s + K e, 1/s (< 0: the level
        decreases everywhere sampled).
    decrease_margin_min: the smallest [-(d/dt e'Pe) - F(x, u_s + K e)] / F(x, u_s + K e)
        (>= 0: the level falls at least as fast as the stage cost accrues, the property the
        NMPC's stability proof uses).
    input_max: the largest fraction of an input bound used, |u_i| / u_max_i for symmetric
        bounds (<= 1: bounds kept; see ``_bound_fractions``).
    velocity_max: the largest fraction of a state bound used (<= 1); for the arm, whose
        angles are free, |dq_i| / dq_max_i. ``state_max`` is the same number.
    violations: sampled points breaking any of the above.
    ratio_max_outside: the largest ratio sampled on the level ``outside_factor`` alpha
        (> kappa shows that alpha is tight; None when alpha = alpha_1).
    """

    n_samples: int
    seed: int | None
    ratio_max: float
    level_rate_max: float
    decrease_margin_min: float
    input_max: float
    velocity_max: float
    violations: int
    outside_factor: float
    ratio_max_outside: float | None

    @property
    def ok(self) -> bool:
        return self.violations == 0

    @property
    def state_max(self) -> float:
        """The largest fraction of a state bound used (``velocity_max``, named for any model)."""
        return self.velocity_max

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_samples": self.n_samples,
            "seed": self.seed,
            "ratio_max": self.ratio_max,
            "level_rate_max": self.level_rate_max,
            "decrease_margin_min": self.decrease_margin_min,
            "input_max_fraction": self.input_max,
            "velocity_max_fraction": self.velocity_max,
            "violations": self.violations,
            "outside_factor": self.outside_factor,
            "ratio_max_outside": self.ratio_max_outside,
            "ok": self.ok,
        }


def _sample_ellipsoid(
    ingredients: TerminalIngredients, level: float, n: int, rng: np.random.Generator, *, boundary: bool
) -> NDArray[np.float64]:
    """n error vectors e with e'Pe = level (boundary) or uniform in e'Pe <= level, shape (n, nx)."""
    nx = ingredients.P.shape[0]
    z = rng.standard_normal((n, nx))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    if not boundary:
        z *= rng.uniform(0.0, 1.0, (n, 1)) ** (1.0 / nx)  # uniform in the nx-ball
    whiten = np.linalg.inv(np.linalg.cholesky(ingredients.P).T)
    return math.sqrt(level) * z @ whiten.T


def _bound_fractions(
    values: NDArray[np.float64],
    lower: tuple[float, ...],
    upper: tuple[float, ...],
    centre: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Per row of ``values`` (n, k), the largest fraction of a bound used, shape (n,) (zeros
    when no component is bounded).

    A component is measured from a reference r inside its box: the box's middle when both
    sides are finite (0 for symmetric bounds, so the fraction is |v| / v_max), else the
    steady state's value; the fraction is (v - r) / (upper - r) above r and (r - v) / (r - lower)
    below. It is <= 1 exactly where the bound is kept.
    """
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    fractions = np.zeros(values.shape[0])
    for i in range(values.shape[1]):
        finite_lo, finite_hi = math.isfinite(lo[i]), math.isfinite(hi[i])
        if not (finite_lo or finite_hi):
            continue
        ref = 0.5 * (lo[i] + hi[i]) if finite_lo and finite_hi else float(centre[i])
        v = values[:, i]
        above = (v - ref) / (hi[i] - ref) if finite_hi else np.zeros_like(v)
        below = (ref - v) / (ref - lo[i]) if finite_lo else np.zeros_like(v)
        fractions = np.maximum(fractions, np.where(v >= ref, above, below))
    return fractions


def sample_check(
    ingredients: TerminalIngredients,
    n_samples: int = 20000,
    *,
    rng: RngLike = 0,
    outside_factor: float = 1.05,
) -> SampleCheck:
    """Cross-check the terminal ingredients at ``n_samples`` seeded points of Omega_alpha.

    Half the points are uniform in Omega_alpha, half on its boundary e'Pe = alpha (where the
    condition binds). When alpha < alpha_1, as many again are drawn on the level
    ``outside_factor * alpha`` to show that the condition fails just outside.
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 2:
        raise ConfigError(f"`n_samples` must be an integer >= 2, got {n_samples!r}")
    check_limit(n_samples, "samples", "n_samples")
    if not (math.isfinite(outside_factor) and outside_factor > 1):
        raise ConfigError(f"`outside_factor` must be a number > 1, got {outside_factor!r}")
    seed = rng if isinstance(rng, int) and not isinstance(rng, bool) else None
    generator = as_generator(rng)
    design, lin = ingredients.design, ingredients.linearization
    half = n_samples // 2
    e = np.vstack(
        [
            _sample_ellipsoid(ingredients, ingredients.alpha, n_samples - half, generator, boundary=False),
            _sample_ellipsoid(ingredients, ingredients.alpha, half, generator, boundary=True),
        ]
    )
    ratio, rate = _remainder_ratio(design.model, lin, ingredients.K, ingredients.P)
    ratios = np.asarray(ratio.map(e.shape[0])(e.T), dtype=float).ravel()
    rates = np.asarray(rate.map(e.shape[0])(e.T), dtype=float).ravel()
    levels = np.einsum("ni,ij,nj->n", e, ingredients.P, e)
    du = e @ ingredients.K.T
    stage = np.einsum("ni,ij,nj->n", e, design.Q_matrix, e) + np.einsum(
        "ni,ij,nj->n", du, design.R_matrix, du
    )
    u = lin.u_target + du
    x = lin.x_target + e
    bounds = design.bounds
    input_fraction = _bound_fractions(u, bounds.u_min, bounds.u_max, lin.u_target)
    velocity_fraction = _bound_fractions(x, bounds.x_min, bounds.x_max, lin.x_target)
    margins = (-rates - stage) / stage
    # A relative tolerance for rounding in the ratio (it is ~kappa on the boundary by construction).
    tolerance = 1e-9 * max(1.0, ingredients.kappa)
    bad = (
        (ratios > ingredients.kappa + tolerance)
        | (margins < -1e-9)
        | (input_fraction > 1.0 + 1e-12)
        | (velocity_fraction > 1.0 + 1e-12)
    )
    outside: float | None = None
    if ingredients.limited_by_nonlinearity:
        level = min(outside_factor * ingredients.alpha, ingredients.alpha_1)
        e_out = _sample_ellipsoid(ingredients, level, n_samples, generator, boundary=True)
        outside = float(np.max(np.asarray(ratio.map(n_samples)(e_out.T), dtype=float)))
    return SampleCheck(
        n_samples=int(e.shape[0]),
        seed=seed,
        ratio_max=float(np.max(ratios)),
        level_rate_max=float(np.max(rates / levels)),
        decrease_margin_min=float(np.min(margins)),
        input_max=float(np.max(input_fraction)),
        velocity_max=float(np.max(velocity_fraction)),
        violations=int(np.sum(bad)),
        outside_factor=float(outside_factor),
        ratio_max_outside=outside,
    )
