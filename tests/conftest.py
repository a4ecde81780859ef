"""Fixtures shared by the test modules: small solved records of each result type.

Used by ``test_results_export.py`` and ``test_results_repr.py``. Each fixture is module-scoped,
so every module that asks for one solves its own copy once (a module's own fixture of the same
name takes precedence).
"""

from __future__ import annotations

import os

import casadi as ca
import pytest

from robotmpc import FixedTimeProblem, OcpSolver, SoftTerminal
from robotmpc.control.backends import PerHorizonIpopt
from robotmpc.control.estimators import Sensor
from robotmpc.control.loop import simulate_closed_loop
from robotmpc.control.plant import Plant
from robotmpc.control.receding import RecedingHorizonMpc, RecedingHorizonSettings, run_receding_horizon
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.control.terminal import TerminalDesign, design_terminal
from robotmpc.models import OdeModel
from robotmpc.models.bounds import Bounds
from robotmpc.models.two_link import ArmParameters

# Every library the tests compile is built at -O0 (the tests' processes and the commands they
# start inherit it): gcc's -O2 time is most of a run on a machine whose cache is empty. Rounding
# may differ from the arms' -O2 -march=native (fused multiply-adds), within every tolerance.
os.environ.setdefault("ROBOTMPC_COMPILE_LEVEL", "O0")


def cart_model() -> OdeModel:
    """A damped cart: position p (m), speed v (m/s), force F (N) per unit mass."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return OdeModel.from_expression(
        x,
        u,
        ca.vertcat(x[1], u[0] - 0.1 * x[1]),
        name="cart",
        x_names=("p", "v"),
        x_units=("m", "m/s"),
        u_names=("F",),
        u_units=("N",),
        bounds=Bounds((-5.0,), (5.0,), (-10.0, -3.0), (10.0, 3.0)),
        default_start=(0.0, 0.0),
        default_target=(1.0, 0.0),
    )


@pytest.fixture(scope="module")
def cart() -> OdeModel:
    return cart_model()


@pytest.fixture(scope="module")
def benchmark_ocp():
    """The two-link benchmark's fixed-time OCP with N = 10."""
    return OcpSolver(FixedTimeProblem(N=10)).solve()


@pytest.fixture(scope="module")
def cart_ocp(cart):
    """The cart moved in tf = 2 s over N = 10 intervals with a soft terminal cost."""
    return OcpSolver(FixedTimeProblem(model=cart, tf=2.0, N=10, R=1.0, terminal=SoftTerminal(10.0))).solve()


@pytest.fixture(scope="module")
def closed_loop():
    """The benchmark arm, h = 0.3 s, delta = 0.6 s (two intervals per sample), noisy sensor."""
    settings = ShrinkingHorizonSettings(h=0.3, delta=0.6, backend=PerHorizonIpopt())
    return simulate_closed_loop(
        ShrinkingHorizonMpc(settings), Plant(ArmParameters.benchmark()), sensor=Sensor(0.01), rng=7
    )


@pytest.fixture(scope="module")
def receding(cart):
    """The cart under receding-horizon NMPC for 1 s (horizon 1 s, h = delta = 0.2 s)."""
    ingredients = design_terminal(TerminalDesign(model=cart, Q=(1.0, 1.0), R=1.0, directions=500, starts=2))
    controller = RecedingHorizonMpc(RecedingHorizonSettings(ingredients, horizon=1.0, h=0.2, delta=0.2))
    return run_receding_horizon(controller, Plant(cart), (0.0, 0.0), duration=1.0)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--reference-exact",
        action="store_true",
        default=False,
        help="compare the stored reference numbers at 1e-9 relative (bit-for-bit on the machine "
        "that stored them) instead of each one's tolerance in tests/data/reference/tolerances.toml",
    )


@pytest.fixture(scope="session")
def tolerances(request: pytest.FixtureRequest):
    """The stored reference numbers' tolerances (``tests/data/reference/tolerances.toml``), or
    1e-9 relative everywhere with ``--reference-exact``."""
    from reference_tolerances import Tolerances

    return Tolerances.load(exact=bool(request.config.getoption("--reference-exact")))
