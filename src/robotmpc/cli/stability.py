"""``robotmpc stability``: Chen and Allgower's terminal ingredients, checked (report section 3e)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

import numpy as np

from robotmpc.cli._poses import add_pose_options, task_from
from robotmpc.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_bound_options,
    add_model_option,
    bounds_from,
    counted,
    diagonal,
    model_from,
    nonnegative_float,
    nonnegative_int,
    numbers,
    plot_file,
    positive_float,
    positive_int,
)
from robotmpc.control.terminal import (
    DEFAULT_KAPPA_FRACTION,
    DEFAULT_Q,
    DEFAULT_R,
    SampleCheck,
    TerminalDesign,
    TerminalIngredients,
    design_terminal,
    sample_check,
)
from robotmpc.limits import check_limit
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model
from robotmpc.models.two_link import REPORT_START, TwoLinkArm

ORDER = 30
logger = logging.getLogger("robotmpc")

_Q_TEXT = ",".join(f"{v:g}" for v in DEFAULT_Q)


def add_terminal_options(parser: argparse.ArgumentParser) -> None:
    """``--Q`` and ``--kappa`` (shared with ``robotmpc mpc --mode receding``)."""
    parser.add_argument(
        "--Q",
        type=numbers(),
        default=None,
        metavar="Q1,Q2,...",
        help=f"diagonal of the state weight, one value or one per state, positive definite (default {_Q_TEXT} "
        "for the two-link arm, and the same 1e3 per joint position and 1e2 per joint velocity for a "
        "URDF or MJCF arm; required for other models)",
    )
    parser.add_argument(
        "--kappa",
        type=nonnegative_float,
        default=None,
        help=f"Lyapunov shift in 1/s, 0 <= kappa < -max Re eig(A+BK) (default {DEFAULT_KAPPA_FRACTION:g} of the bound)",
    )


def default_state_weight(model: Model) -> tuple[float, ...] | None:
    """The default diagonal of Q: for a ``RobotArm`` the two-link arm's ``DEFAULT_Q`` (1e3 per
    joint angle, 1e2 per joint velocity) carried over to its nq joints; None for other models
    (``TerminalDesign`` then takes the two-link arm's own or requires one)."""
    if not isinstance(model, RobotArm):
        return None
    return (DEFAULT_Q[0],) * model.nq + (DEFAULT_Q[-1],) * model.nq


def design_from(args: argparse.Namespace, x_target: Any = None) -> TerminalDesign:
    """The terminal design the options describe (``--model``, ``--Q``, ``--R``, bounds; the
    target ``x_target``, default the model's)."""
    model = model_from(args.model, "--model/--params")
    R = DEFAULT_R if args.R is None else args.R
    Q = args.Q if args.Q is not None else default_state_weight(model)
    return TerminalDesign(
        model=model, x_target=x_target, Q=Q, R=R, kappa=args.kappa, bounds=bounds_from(args, model)
    )


def _matrix(name: str, value: np.ndarray, fmt: str = "{:12.5g}") -> None:
    print(f"{name}")
    for row in np.atleast_2d(value):
        print("    " + " ".join(fmt.format(v) for v in row))


def _eigen_text(values: np.ndarray) -> str:
    ordered = sorted(np.asarray(values, dtype=complex), key=lambda v: (v.real, v.imag))
    return ", ".join(f"{v.real:.5g}{v.imag:+.3g}j" if abs(v.imag) > 0 else f"{v.real:.5g}" for v in ordered)


EIGEN_AXIS_RTOL = 1e-9
"""An eigenvalue lambda counts as on the imaginary axis when |Re lambda| <= EIGEN_AXIS_RTOL
max(1, |lambda|) (rounding leaves ~1e-15 on an undamped arm's oscillating modes)."""


def half_plane_counts(values: Any) -> tuple[int, int]:
    """How many of the eigenvalues ``values`` (1/s) lie in the open right half-plane and how
    many on the imaginary axis, both up to ``EIGEN_AXIS_RTOL``."""
    values = np.asarray(values, dtype=complex)
    tol = EIGEN_AXIS_RTOL * np.maximum(1.0, np.abs(values))
    return int(np.sum(values.real > tol)), int(np.sum(np.abs(values.real) <= tol))


def half_plane_text(values: Any) -> str:
    """``2 in the right half-plane, 6 on the imaginary axis; ...`` (the axis part only when > 0)."""
    unstable, on_axis = half_plane_counts(values)
    text = f"{unstable} in the right half-plane"
    if on_axis:
        text += f", {on_axis} on the imaginary axis; |Re| <= {EIGEN_AXIS_RTOL:g} max(1, |lambda|) counts as 0"
    return text


def _print_report(ingredients: TerminalIngredients, check: SampleCheck) -> None:
    lin = ingredients.linearization
    model = ingredients.design.model
    x_units, u_units = ", ".join(model.x_units), ", ".join(model.u_units)
    print(f"target x_f       {np.array2string(lin.x_target, precision=6)}  ({x_units})")
    print(f"steady input u_s {np.array2string(lin.u_target, precision=3)}  ({u_units}; f(x_f, u_s) = 0)")
    _matrix("A = df/dx at (x_f, u_s)", lin.A)
    _matrix("B = df/du at (x_f, u_s)", lin.B)
    print(f"eig(A)           {_eigen_text(lin.eigenvalues)}  1/s ({half_plane_text(lin.eigenvalues)})")
    print(f"controllability  rank {ingredients.controllability_rank} of {model.nx}")
    _matrix("Q (stage cost (x - x_f)'Q(x - x_f) + (u - u_s)'R(u - u_s))", ingredients.Q)
    print(f"R                diag({', '.join(f'{v:g}' for v in np.diag(ingredients.R))})")
    _matrix("K (LQR, u = u_s + K (x - x_f))", ingredients.K)
    print(f"eig(A + BK)      {_eigen_text(ingredients.closed_loop_eigenvalues)}  1/s")
    print(f"kappa            {ingredients.kappa:.6g} 1/s  (allowed 0 <= kappa < {ingredients.kappa_max:.6g})")
    _matrix("P ((A_K + kappa I)'P + P(A_K + kappa I) = -(Q + K'RK))", ingredients.P)
    print(f"eig(P)           {_eigen_text(np.linalg.eigvalsh(ingredients.P))}  (positive definite)")
    print(f"Lyapunov resid.  {ingredients.lyapunov_residual:.2e}  (relative, Frobenius)")
    print(
        f"alpha_1          {ingredients.alpha_1:.6g}  (linear feedback within bounds; limited by {ingredients.alpha_1_limited_by})"
    )
    limited = "the nonlinear remainder" if ingredients.limited_by_nonlinearity else "the bounds"
    print(f"alpha            {ingredients.alpha:.6g}  (Chen-Allgower condition; limited by {limited})")
    above = "" if ingredients.ratio_above is None else f"; {ingredients.ratio_above:.6g} just above alpha"
    print(
        f"worst e'P phi / e'Pe on Omega_alpha  {ingredients.ratio_max:.6g} <= kappa, margin "
        f"{ingredients.kappa - ingredients.ratio_max:.3g}{above} ({counted(ingredients.bisection_steps, 'level')})"
    )
    half = ", ".join(f"{v:.4g}" for v in ingredients.half_axes())
    print(f"Omega_alpha      |e_i| <= [{half}]  ({x_units})")
    outside = (
        ""
        if check.ratio_max_outside is None
        else f"; on the level {check.outside_factor:g} alpha: {check.ratio_max_outside:.6g} (> kappa: alpha is tight)"
    )
    print(
        f"sampling check   {counted(check.n_samples, 'point')} (seed {check.seed}), "
        f"{counted(check.violations, 'violation')}: "
        f"max ratio {check.ratio_max:.6g}{outside}"
    )
    print(
        f"                 level rate <= {check.level_rate_max:.4g} 1/s (decreasing), "
        f"decrease beyond the stage cost >= {check.decrease_margin_min:.3g} F, "
        f"|u| <= {check.input_max:.3g} u_max, |dq| <= {check.velocity_max:.3g} dq_max"
    )
    print(
        "note             the report's stage cost u'Ru (Q = 0) fails assumption A2: F(x, 0) = 0 for x != x_f; "
        "a positive definite Q is used"
    )


def start_label(model: Model, start: Any) -> str:
    """The region map's legend for the start: ``report's start`` for the report's (a two-link
    arm starting at the report's x0), ``start`` for any other."""
    if isinstance(model, TwoLinkArm) and start is not None and np.allclose(start, REPORT_START):
        return "report's start"
    return "start"


def _limited(model: Model) -> bool:
    """True for an arm whose first two joints both have finite position limits."""
    if not isinstance(model, RobotArm) or model.nq < 2:
        return False
    b = model.bounds
    return all(np.isfinite(v) for v in (*b.x_min[:2], *b.x_max[:2]))


def _map_grid(model: Model, x_target: np.ndarray, args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    """The map's grids of joints 1 and 2: q_f +- --span (default 12 rad), or an arm's position
    limits when it has them and --span is not given."""
    if args.span is None and _limited(model):
        b = model.bounds
        return (
            np.linspace(b.x_min[0], b.x_max[0], args.grid),
            np.linspace(b.x_min[1], b.x_max[1], args.grid),
        )
    span = 12.0 if args.span is None else args.span
    offsets = np.linspace(-span, span, args.grid)
    return x_target[0] + offsets, x_target[1] + offsets


def _span_text(model: Model, args: argparse.Namespace) -> str:
    if args.span is None and _limited(model):
        return "joints 1 and 2 over their position limits"
    return f"+-{12.0 if args.span is None else args.span:g} rad"


def _cmd_stability(args: argparse.Namespace) -> int:
    if args.samples < 2:
        raise UsageError(
            f"robotmpc stability: argument --samples: must be an integer >= 2, got {args.samples}"
        )
    check_limit(args.samples, "samples", "--samples")
    if args.plot is not None:
        check_limit(args.grid * args.grid, "grid", "--grid x --grid")
    task = task_from(args, model_from(args.model, "--model/--params"), "stability")
    task.report(args.json)
    ingredients = design_terminal(design_from(args, x_target=task.x_target))
    check = sample_check(ingredients, args.samples, rng=args.seed)
    record: dict[str, Any] = ingredients.to_dict()
    record["sample_check"] = check.to_dict()
    record.update(task.to_dict())
    if not args.json:
        _print_report(ingredients, check)
    if args.plot is not None:
        from robotmpc.control.receding import RecedingHorizonSettings, region_of_attraction
        from robotmpc.reports.figures import plot_region_of_attraction, save_figure

        settings = RecedingHorizonSettings(ingredients, horizon=args.horizon, h=args.h, delta=args.h)
        q1, q2 = _map_grid(ingredients.design.model, ingredients.x_target, args)
        region = region_of_attraction(settings, q1, q2, workers=args.workers)
        record["region_of_attraction"] = region.to_dict()
        model = ingredients.design.model
        start = model.default_start
        figure = plot_region_of_attraction(
            region, x_target=tuple(ingredients.x_target), start=start, start_label=start_label(model, start)
        )
        save_figure(figure, args.plot)
        if not args.json:
            print(
                f"region of attr. {region.count} of {counted(region.size, 'rest state')} feasible with "
                f"T = {args.horizon:g} s ({args.grid}x{args.grid} grid, {_span_text(model, args)}; "
                f"{region.wall_time_s:.1f} s on {counted(region.workers, 'worker')}); map in {args.plot}"
            )
    if args.json:
        print(json.dumps(record))
    if not check.ok:
        print(f"robotmpc: the sampling check found {counted(check.violations, 'violation')}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def register(commands: Any) -> None:
    parser = commands.add_parser(
        "stability", help="Chen-Allgower terminal cost and region, checked (report section 3e)"
    )
    add_model_option(parser, "--model", "--params")
    add_terminal_options(parser)
    parser.add_argument(
        "--R",
        type=diagonal,
        default=None,
        metavar="R1,R2,...",
        help=f"diagonal of the input weight, one value or one per input (default {DEFAULT_R:g})",
    )
    add_bound_options(parser)
    parser.add_argument(
        "--target",
        type=numbers(signed=True),
        default=None,
        metavar="X1,X2,...",
        help="the steady state x_f (default the model's target)",
    )
    add_pose_options(parser, start=False)
    parser.add_argument(
        "--samples", type=positive_int, default=20000, help="points of the sampling check (default 20000)"
    )
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of the sampling check (default 0)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument(
        "--plot", type=plot_file, metavar="FILE.png", help="compute and draw the region-of-attraction map"
    )
    parser.add_argument(
        "--horizon", type=positive_float, default=3.0, help="the map's NMPC horizon T in s (default 3)"
    )
    parser.add_argument(
        "--h", type=positive_float, default=0.1, help="the map's OCP interval in s (default 0.1)"
    )
    parser.add_argument("--grid", type=positive_int, default=15, help="grid points per angle (default 15)")
    parser.add_argument(
        "--span",
        type=positive_float,
        default=None,
        help="the map covers q_f +- span rad (default 12; for an arm with position limits on joints "
        "1 and 2: those limits)",
    )
    parser.add_argument(
        "--workers", type=positive_int, default=None, help="processes for the map (default: all cores)"
    )
    parser.set_defaults(handler=_cmd_stability)
