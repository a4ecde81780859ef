"""Obstacles in the receding-horizon NMPC: time as a parameter of the NLP (a problem posed on
[0, T] and solved at t_k sees a moving obstacle where it is at t_k + j h), the loop past a
falling sphere on the two-DoF arm, the command line, and the refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.control.plant import Plant
from robotmpc.control.receding import (
    CONSTRAINT_TOL,
    RecedingHorizonMpc,
    RecedingHorizonSettings,
    constraints_hold,
    run_receding_horizon,
)
from robotmpc.control.terminal import TerminalDesign, design_terminal
from robotmpc.errors import ConfigError
from robotmpc.models.arms.loading import load_arm
from robotmpc.models.geometry import Motion, Obstacles, Sphere
from robotmpc.ocp.obstacles import clearance, obstacle_constraint
from robotmpc.ocp.problems import FixedTimeProblem, SoftTerminal, StateConstraint
from robotmpc.ocp.solver import OcpSolver
from robotmpc.ocp.transcription import MultipleShooting, transcribe

ARM_Q = (1e3, 1e3, 1e2, 1e2)
MARGIN = 0.005  # m
LINK_RADIUS = 0.01  # m
# Unconstrained, the two-DoF arm's tip (in the plane z = 0.18 m) passes (0.247, 0.04) at
# about t = 0.45 s on its way from q = 0 to q_f = (0.8, -0.6); this ball (radius 1.5 cm)
# falls at 0.5 m/s through that point at that time.
CROSSING = 0.45  # s
FALL = 0.5  # m/s


def _ball() -> Sphere:
    centre = (0.247, 0.04, 0.18 + FALL * CROSSING)
    return Sphere(0.015, centre=centre, motion=Motion(velocity=(0.0, 0.0, -FALL)), name="ball")


@pytest.fixture(scope="module")
def arm():
    return load_arm("twodofs")


@pytest.fixture(scope="module")
def ball_constraint(arm) -> StateConstraint:
    return obstacle_constraint(arm, Obstacles((_ball(),)), margin=MARGIN, radius=LINK_RADIUS)


@pytest.fixture(scope="module")
def ingredients(arm):
    return design_terminal(TerminalDesign(model=arm, Q=ARM_Q, directions=2000, starts=2))


def _settings(ingredients, constraints=()) -> RecedingHorizonSettings:
    return RecedingHorizonSettings(ingredients, horizon=1.0, h=0.05, delta=0.05, constraints=constraints)


@pytest.fixture(scope="module")
def runs(arm, ingredients, ball_constraint):
    """The loop from rest at q = 0 for 1.5 s, without and with the ball's constraint."""
    free = run_receding_horizon(RecedingHorizonMpc(_settings(ingredients)), Plant(arm), duration=1.5)
    guarded = run_receding_horizon(
        RecedingHorizonMpc(_settings(ingredients, (ball_constraint,))), Plant(arm), duration=1.5
    )
    return free, guarded


# -- time as a parameter ------------------------------------------------------------------------


def _transfer(arm, constraint, t0: float, tf: float) -> FixedTimeProblem:
    return FixedTimeProblem(
        model=arm,
        x0=arm.default_start,
        x_target=arm.default_target,
        tf=tf,
        N=20,
        R=0.1,
        terminal=SoftTerminal(weight=1e3),
        t0=t0,
        constraints=(constraint,),
    )


def test_a_problem_solved_at_t_start_equals_the_one_posed_from_there(arm, ball_constraint):
    """The problem on [0, 1] solved with t_start = 0.3 s is the one posed on [0.3, 1.3] (to the
    solver's tolerance), and differs from the solve at t_start = 0 (the ball has moved)."""
    t_k = 0.3
    shifted = OcpSolver(_transfer(arm, ball_constraint, 0.0, 1.0))
    posed = OcpSolver(_transfer(arm, ball_constraint, t_k, t_k + 1.0))
    at_tk = shifted.solve(t_start=t_k)
    there = posed.solve()
    at_zero = shifted.solve()
    assert at_tk.success and there.success and at_zero.success
    np.testing.assert_allclose(at_tk.t, there.t, atol=1e-12)
    assert at_tk.t[0] == t_k and at_zero.t[0] == 0.0
    np.testing.assert_allclose(at_tk.x, there.x, atol=1e-6)
    np.testing.assert_allclose(at_tk.u, there.u, atol=1e-5)
    assert at_tk.cost == pytest.approx(there.cost, rel=1e-7)
    assert np.max(np.abs(at_tk.x - at_zero.x)) > 1e-3
    # Each plan keeps the margin at its own nodes' absolute times.
    for result in (at_tk, at_zero):
        assert clearance(ball_constraint, result.t[1:], result.x[1:]).distance >= MARGIN - CONSTRAINT_TOL


def test_t_start_sits_after_the_weight_and_the_pinned_nlp_has_none(arm, ball_constraint):
    """p = [x0, x_target, weight, t_start, theta] when not pinned; the pinned NLP keeps
    [x0, x_target, weight, active mask, theta] (its nodes at k h from t = 0)."""
    problem = _transfer(arm, ball_constraint, 0.0, 1.0)
    nlp = transcribe(problem)
    nx = arm.nx
    assert nlp.t_start_index == 2 * nx + 1 and nlp.p.numel() == 2 * nx + 2
    p = nlp.parameter_values(np.zeros(nx), np.ones(nx), 3.0, t_start=0.7)
    assert p[nlp.t_start_index] == 0.7 and p[2 * nx] == 3.0
    assert nlp.parameter_values(np.zeros(nx), np.ones(nx), 3.0)[nlp.t_start_index] == 0.0
    pinned = transcribe(problem, MultipleShooting(pinned=True))
    assert pinned.t_start_index is None and pinned.p.numel() == 2 * nx + 1 + problem.N
    with pytest.raises(ConfigError, match=r"PinnedNlp\.parameters"):
        pinned.parameter_values(np.zeros(nx), np.ones(nx), 3.0)


# -- the loop past a falling ball -------------------------------------------------------------


def test_without_the_constraint_the_loop_runs_into_the_ball(runs, ball_constraint):
    free, _ = runs
    assert free.failures == 0
    near = clearance(ball_constraint, free.t_dense, free.x_dense)
    assert near.distance < -0.01  # m: measured -24.8 mm (the plant's motion, 10 points per h)
    assert abs(near.t - CROSSING) < 0.1


def test_with_the_constraint_the_plans_keep_the_margin_and_the_plant_never_touches(runs, ball_constraint):
    _, guarded = runs
    assert guarded.outcome == "ok" and guarded.failures == 0 and len(guarded.steps) == 30
    for plan, step in zip(guarded.plans, guarded.steps, strict=True):
        assert plan.t[0] == pytest.approx(step.t, abs=1e-12)  # node j at t_k + j h
        assert constraints_hold((ball_constraint,), plan.t, plan.x)
        assert clearance(ball_constraint, plan.t[1:], plan.x[1:]).distance >= MARGIN - CONSTRAINT_TOL
    near = clearance(ball_constraint, guarded.t_dense, guarded.x_dense)
    # Between the nodes (and with RK45 against RK4) the margin may shrink a little, never to contact:
    # measured 4.70 mm.
    assert near.distance > 0.0
    assert near.distance > 0.5 * MARGIN
    # The dense motion passes through the grid's states (10 samples per interval).
    np.testing.assert_allclose(guarded.t_dense[::10], guarded.t, atol=1e-9)
    np.testing.assert_allclose(guarded.x_dense[::10], guarded.x, atol=1e-12)


def test_the_receding_figure_shows_the_clearance_along_the_plants_motion(runs, ball_constraint):
    from robotmpc.reports.figures import plot_receding_horizon

    free, guarded = runs
    plain, figure = plot_receding_horizon(free), plot_receding_horizon(guarded)
    assert len(figure.axes) == len(plain.axes) + 1  # the loop without obstacles has no panel
    lines = {line.get_label(): line for line in figure.axes[-1].get_lines()}
    motion = [
        1e3 * clearance(ball_constraint, [t], [x]).distance
        for t, x in zip(guarded.t_dense, guarded.x_dense, strict=True)
    ]
    np.testing.assert_allclose(lines["plant's motion"].get_ydata(), motion, rtol=0, atol=1e-12)
    at_nodes = np.asarray(lines["plans' nodes"].get_ydata())
    assert at_nodes.size == len(guarded.plans) and at_nodes.min() >= 1e3 * (MARGIN - CONSTRAINT_TOL)


def test_the_loop_still_heads_for_the_target(runs, arm):
    free, guarded = runs
    target = np.asarray(arm.default_target)
    start_error = np.max(np.abs(np.asarray(arm.default_start) - target))
    for run in (free, guarded):
        assert np.max(np.abs(run.x_final[:2] - target[:2])) < 0.05 * start_error


def test_a_plan_that_breaks_a_constraint_is_not_feasible(ingredients, ball_constraint, arm):
    """``feasible_plan`` checks the constraints at the plan's nodes: the unconstrained plan from
    rest at t = 0.3 s passes through the ball, so the constrained controller refuses it."""
    free = RecedingHorizonMpc(_settings(ingredients))
    guarded = RecedingHorizonMpc(_settings(ingredients, (ball_constraint,)))
    plan = free.plan(arm.default_start, t=0.3)
    assert plan.success and free.feasible_plan(plan)
    assert not constraints_hold((ball_constraint,), plan.t, plan.x)
    assert not guarded.feasible_plan(plan)
    own = guarded.plan(arm.default_start, t=0.3)
    assert guarded.feasible_plan(own)


# -- the command line ---------------------------------------------------------------------------

BALL_TOML = f"""
[[obstacles]]
name = "ball"
type = "sphere"
size = 0.015
position = [0.247, 0.04, {0.18 + FALL * CROSSING}]
velocity = [0.0, 0.0, {-FALL}]
"""

RECEDING = ["mpc", "--model", "twodofs", "--mode", "receding", "--horizon", "1", "--h", "0.05"]
RECEDING += ["--delta", "0.05", "--duration", "0.8"]


def test_the_command_line_runs_the_receding_horizon_past_the_ball(tmp_path: Path, capsys):
    path = tmp_path / "ball.toml"
    path.write_text(BALL_TOML)
    options = ["--obstacles", str(path), "--obstacle-margin", str(MARGIN), "--link-radius", str(LINK_RADIUS)]
    code = main([*RECEDING, *options, "--json"])
    record = json.loads(capsys.readouterr().out)
    assert code == 0 and record["failures"] == 0
    near = record["obstacles"]
    assert near["margin"] == MARGIN and near["pair"].endswith("|ball")
    assert 0.0 < near["min_distance"] < 0.05
    assert main([*RECEDING, *options]) == 0
    out = capsys.readouterr().out
    assert "obstacles       closest" in out and "along the plant's motion" in out


# -- refusals -----------------------------------------------------------------------------------


def test_constraints_of_another_state_size_are_refused(ingredients):
    import casadi as ca

    x, t = ca.SX.sym("x", 3), ca.SX.sym("t")
    wrong = StateConstraint(ca.Function("c", [x, t], [x[0]]))
    with pytest.raises(
        ConfigError, match=r"`RecedingHorizonSettings constraints`.*3 states, the model has 4"
    ):
        _settings(ingredients, (wrong,))
    with pytest.raises(ConfigError, match="`RecedingHorizonSettings constraints` must be a tuple of"):
        _settings(ingredients, ("ball",))


def test_a_bad_start_time_is_refused(arm, ball_constraint):
    solver = OcpSolver(_transfer(arm, ball_constraint, 0.0, 1.0))
    for value in (float("nan"), float("inf"), "soon"):
        with pytest.raises(ConfigError, match="`t_start` must be a finite time"):
            solver.solve(t_start=value)  # type: ignore[arg-type]


def test_obstacle_options_without_a_file_are_refused_in_the_receding_mode(capsys):
    assert main([*RECEDING, "--obstacle-margin", "0.02"]) == 2
    assert "--obstacle-margin goes with --obstacles" in capsys.readouterr().err


def test_a_static_obstacle_at_the_target_is_refused_a_moving_one_is_not(arm, ingredients):
    """The loop regulates at x_f: a static obstacle there makes every plan infeasible (refused
    before any solve); one that only passes through it at t = 0 is the solver's business."""
    tip = tuple(float(v) for v in arm.frame_position(np.asarray(arm.default_target)[: arm.nq]))
    static = obstacle_constraint(arm, Obstacles((Sphere(0.01, tip, name="post"),)), radius=LINK_RADIUS)
    with pytest.raises(ConfigError, match=r"the target keeps -?[0-9.e-]+ from `Link2:capsule\|post`"):
        _settings(ingredients, (static,))
    passing = Sphere(0.01, tip, motion=Motion(velocity=(0.0, 0.0, 1.0)), name="passing")
    moving = obstacle_constraint(arm, Obstacles((passing,)), radius=LINK_RADIUS)
    assert _settings(ingredients, (moving,)).constraints == (moving,)
