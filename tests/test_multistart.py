"""Multi-start search of the open-loop problem: diverse guesses, distinct optima, the best one."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.execution import LocalExecutor
from robotmpc.experiments.studies.multistart import GuessKind, diverse_guesses, group_optima, multistart
from robotmpc.models import Bounds, OdeModel
from robotmpc.models.two_link import joint_order
from robotmpc.ocp.problems import FixedTimeProblem, MinimumTimeProblem
from robotmpc.ocp.solver import OcpSolver

SMALL = FixedTimeProblem(N=10)


def test_guesses_are_diverse_seeded_and_well_formed():
    guesses = diverse_guesses(SMALL, 7, seed=3)
    kinds = [g.kind for g in guesses]
    assert kinds == [
        GuessKind.LINEAR,
        GuessKind.RANDOM_INPUTS,
        GuessKind.WAYPOINT,
        GuessKind.PERTURBED,
        GuessKind.RANDOM_INPUTS,
        GuessKind.WAYPOINT,
        GuessKind.PERTURBED,
    ]
    for g in guesses:
        assert g.guess.x.shape == (11, 4) and g.guess.u.shape == (10, 2)
        assert np.all(np.isfinite(g.guess.x)) and np.all(np.abs(g.guess.u) <= 1000.0)
        np.testing.assert_allclose(g.guess.x[0], SMALL.x0, atol=1e-12)
    for g in guesses[2:4]:  # paths end at rest on the target
        np.testing.assert_allclose(g.guess.x[-1], SMALL.x_target, atol=1e-9)
    again = diverse_guesses(SMALL, 7, seed=3)
    assert all(np.array_equal(a.guess.x, b.guess.x) for a, b in zip(guesses, again, strict=True))
    other = diverse_guesses(SMALL, 7, seed=4)
    assert not np.array_equal(guesses[2].guess.x, other[2].guess.x)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"starts": 0}, r"`starts` must be an integer >= 1, got 0"),
        ({"starts": 3, "seed": -1}, r"`seed` must be an integer >= 0, got -1"),
    ],
)
def test_guess_validation(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        diverse_guesses(SMALL, **kwargs)


def test_multistart_needs_a_fixed_time_problem():
    with pytest.raises(ConfigError, match=r"multi-start needs a FixedTimeProblem, got MinimumTimeProblem"):
        multistart(MinimumTimeProblem(), 2)
    with pytest.raises(ConfigError, match=r"`rtol` must be a number in \[0, 1\)"):
        multistart(SMALL, 2, rtol=2.0)


@pytest.fixture(scope="module")
def search():
    return multistart(SMALL, 8, seed=0, executor=LocalExecutor(1))


def test_multistart_groups_optima_and_returns_the_best(search):
    default = OcpSolver(SMALL).solve()
    assert len(search.outcomes) == 8 and [o.index for o in search.outcomes] == list(range(8))
    assert search.outcomes[0].cost == default.cost  # start 0 is the solver's default guess
    assert search.optima, "some start converged"
    assert sum(o.count for o in search.optima) == 8 - search.failures
    costs = [o.cost for o in search.optima]
    assert costs == sorted(costs)
    assert search.best is search.optima[0].result
    assert search.best.cost <= default.cost
    assert max(abs(search.best.terminal_error)) < 1e-6
    for optimum in search.optima:
        assert optimum.joint_order in ("joint2-later", "joint2-earlier")
        assert joint_order(optimum.result) == optimum.joint_order
    distinct = {(o.joint_order, round(o.cost, -2)) for o in search.optima}
    assert len(distinct) == len(search.optima)


def test_grouping_uses_cost_tolerance_and_joint_order(search):
    converged = [o for o in search.outcomes if o.success]
    assert len(group_optima(converged, rtol=1.0 - 1e-12)) == len({o.joint_order for o in converged})
    assert len(group_optima(converged, rtol=0.0)) >= len(search.optima)


def test_multistart_does_not_depend_on_the_executor(search):
    with LocalExecutor(2) as executor:
        parallel = multistart(SMALL, 8, seed=0, executor=executor)
    assert [o.cost for o in parallel.outcomes] == [o.cost for o in search.outcomes]
    assert [(o.cost, o.count) for o in parallel.optima] == [(o.cost, o.count) for o in search.optima]


def test_ocp_multistart_cli_json(capsys):
    code = main(["ocp", "--N", "10", "--multistart", "5", "--workers", "1", "--json"])
    record = json.loads(capsys.readouterr().out)
    assert code == 0
    assert record["status"] == "solved" and len(record["u"]) == 10
    assert record["multistart"]["starts"] == 5
    optima = record["multistart"]["optima"]
    assert record["cost"] == optima[0]["cost"] == min(o["cost"] for o in optima)
    assert {"cost", "joint_order", "count", "starts", "kinds", "peak_times"} <= set(optima[0])


def test_ocp_multistart_cli_text(capsys):
    assert main(["ocp", "--N", "10", "--multistart", "4", "--workers", "1", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "multi-start     4 starts" in out and "distinct optima" in out
    assert "best optimum:" in out and "cost" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ocp", "--workers", "2"], r"--workers, --dask-local and --scheduler go with --multistart K"),
        (["ocp", "--multistart", "0"], r"--multistart: must be an integer >= 1"),
        (["ocp", "--multistart", "2", "--seed", "-1"], r"--seed: must be an integer >= 0"),
    ],
)
def test_ocp_multistart_cli_errors(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and err.strip().count("\n") == 0


def test_the_full_problem_has_more_than_one_optimum_and_a_lower_best_than_the_default_guess():
    default = OcpSolver(FixedTimeProblem()).solve()
    result = multistart(FixedTimeProblem(), 8, seed=0, executor=LocalExecutor(1))
    assert len(result.optima) >= 2
    assert {o.joint_order for o in result.optima} == {"joint2-later", "joint2-earlier"}
    assert result.best is not None and result.best.cost < default.cost * (1 - 1e-3)


# -- any model ----------------------------------------------------------------------------------


def _double_integrator():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return OdeModel.from_expression(
        x,
        u,
        ca.vertcat(x[1], u[0]),
        name="double-integrator",
        x_names=("p", "v"),
        u_names=("F",),
        bounds=Bounds.symmetric(u_max=(5.0,), x_max=(math.inf, 3.0)),
        default_start=(1.0, 0.0),
        default_target=(0.0, 0.0),
    )


@dataclass(frozen=True)
class _InvertiblePendulum(OdeModel):
    """A one-joint arm that offers its inverse dynamics, as ``TwoLinkArm`` does."""

    inverse: ca.Function | None = None


def _pendulum(inverse_offset: float = 0.0):
    """A damped pendulum; its inverse dynamics plus ``inverse_offset`` (to tell them apart)."""
    x, u, ddq = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("ddq", 1)
    ode = ca.Function("f", [x, u], [ca.vertcat(x[1], -9.81 * ca.sin(x[0]) - 0.5 * x[1] + u[0])])
    torque = ddq + 9.81 * ca.sin(x[0]) + 0.5 * x[1] + inverse_offset
    return _InvertiblePendulum(
        ode,
        name="pendulum",
        bounds=Bounds.arm(u_max=(20.0,), dq_max=(10.0,)),
        nq=1,
        default_start=(1.0, 0.0),
        default_target=(0.0, 0.0),
        inverse=ca.Function("inverse", [x, ddq], [torque]),
    )


def test_guesses_and_search_of_a_model_without_joints():
    problem = FixedTimeProblem(model=_double_integrator(), tf=2.0, N=10)
    guesses = diverse_guesses(problem, 7, seed=1)
    for g in guesses:
        assert g.guess.x.shape == (11, 2) and g.guess.u.shape == (10, 1)
        assert np.all(np.abs(g.guess.u) <= 5.0) and np.all(np.abs(g.guess.x[:, 1]) <= 3.0)
        np.testing.assert_allclose(g.guess.x[0], problem.x0, atol=1e-12)
    for g in guesses[2:4]:  # paths in the whole state end on the target, with the holding input 0
        np.testing.assert_allclose(g.guess.x[-1], problem.x_target, atol=1e-9)
        assert np.all(g.guess.u == 0.0)
    result = multistart(problem, 4, seed=0)
    assert result.optima and result.failures == 0
    assert {o.joint_order for o in result.optima} == {"none"}
    assert result.optima[0].peak_times == () and result.to_dict()["optima"][0]["peak_times"] == []
    assert len(result.optima) == 1  # a convex problem: one optimum from every start


def test_path_guesses_use_the_models_inverse_dynamics():
    plain = FixedTimeProblem(model=_pendulum(), tf=2.0, N=10)
    shifted = FixedTimeProblem(model=_pendulum(inverse_offset=1.0), tf=2.0, N=10)
    for index in (2, 3):  # waypoint, perturbed: the same path, the inputs of the inverse
        a, b = diverse_guesses(plain, 4, seed=2)[index], diverse_guesses(shifted, 4, seed=2)[index]
        np.testing.assert_array_equal(a.guess.x, b.guess.x)
        assert a.guess.x.shape == (11, 2)  # a joint-angle path: velocities are its derivative
        inner = np.abs(a.guess.u) < 19.0  # away from the clipping at |u| = 20
        np.testing.assert_allclose(b.guess.u[inner] - a.guess.u[inner], 1.0, atol=1e-12)
    result = multistart(plain, 4, seed=0)
    assert result.best is not None and result.optima[0].joint_order == "none"
    assert len(result.optima[0].peak_times) == 1  # one joint
