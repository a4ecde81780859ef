"""``robotmpc mpc``: one closed loop of NMPC.

``--mode shrinking`` (default) is the report's shrinking-horizon loop to the fixed end time
(section 3); ``--mode receding --horizon T`` the receding-horizon NMPC with Chen and
Allgower's terminal cost and region (section 3e, ``robotmpc.control.receding``), which
regulates at the target for ``--duration`` s and checks that the optimal value decreases.
Both modes take the same sensor, estimator and plant options (``--noise-std``,
``--estimator``, ``--ekf-process-std``, ``--seed``, ``--disturbance-std``, ``--payload``,
``--plant-integrator``, ``--plant``, ``--plant-effects``) and the obstacles (``--obstacles``,
moving ones included: the receding horizon's solve at t_k sees them at t_k + j h); the smallest
distance along the plant's true motion is in the summary and the JSON's ``obstacles``. With
obstacles the shrinking horizon's first step is prepared past them, as ``robotmpc run`` does
(``ShrinkingHorizonMpc.prepare_past_obstacles``: when the first step's problem fails from the
straight line through them, it is solved again from the optimum without them; warm from a
failed first solve every later one failed too); the JSON's ``preparation_time_s`` is that
preparation's time. The receding horizon retries its first solve from the rest-to-rest optimum
without them by itself.

The plant (``--plant``): ``ode`` (default) integrates the plant's model (``Plant``);
``mujoco`` simulates it with MuJoCo (``MujocoPlant``) with the report's Table 1 effects of
``--plant-effects FILE.toml`` (docs/plant.md). With ``mujoco``, ``--payload`` becomes the
plant's payload effect (refused beside the file's ``[effects.payload]``), and the sensor noise
is ``--noise-std`` or the file's ``[effects.sensor] noise_std`` (giving both is refused); the
file's encoder quantisation applies on top of either.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from typing import Any

import numpy as np

from robotmpc._format import number
from robotmpc._validation import std_vector
from robotmpc.cli._poses import Task, print_json, task_from, triple
from robotmpc.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    UsageError,
    add_model_option,
    add_plant_options,
    add_table_options,
    bounds_from,
    constraints_from,
    counted,
    model_from,
    mujoco_missing,
    nonnegative_float,
    nonnegative_int,
    numbers,
    plot_file,
    positive_float,
    print_note,
    print_replay,
    write_tables,
)
from robotmpc.cli.ocp import add_model_options, guide_from, integrator_from, is_benchmark, terminal_from
from robotmpc.cli.stability import add_terminal_options, design_from
from robotmpc.control.arm_options import with_arm_sqp
from robotmpc.control.effects import Payload, PlantEffects
from robotmpc.control.estimators import Estimator, ExtendedKalmanFilter, MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult
from robotmpc.control.mujoco_plant import MujocoPlant
from robotmpc.control.plant import Plant, TorqueDisturbance
from robotmpc.control.receding import (
    DECREASE_RTOL,
    RecedingHorizonMpc,
    RecedingHorizonResult,
    RecedingHorizonSettings,
    run_receding_horizon,
)
from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.control.terminal import design_terminal
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import (
    ESTIMATED_KINDS,
    PLANT_METHODS,
    ClosedLoopScenario,
    EstimatorKind,
    PlantIntegrator,
    estimated_model,
    run_scenario,
    with_payload,
)
from robotmpc.experiments.studies.config import MujocoScenario, mujoco_plant_of, sensor_steps
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model
from robotmpc.models.parametric import model_parameters
from robotmpc.models.two_link import REPORT_START
from robotmpc.ocp.obstacles import Clearance, clearance
from robotmpc.ocp.problems import ExactTerminal, SoftTerminal

ORDER = 20
logger = logging.getLogger("robotmpc")


def plant_spec(args: argparse.Namespace) -> str:
    """The plant's model: ``--plant-model``; else the benchmark arm when the controller came
    from the old ``--controller-params`` (as it always did), else the controller's own."""
    if args.plant_model is not None:
        return str(args.plant_model)
    return "benchmark" if args.legacy_controller else str(args.model)


def _payload_com(args: argparse.Namespace) -> tuple[float, ...]:
    if args.payload_com is not None and args.payload is None:
        raise UsageError("robotmpc mpc: --payload-com goes with --payload KG")
    return args.payload_com or (0.0, 0.0, 0.0)


def plant_model_from(args: argparse.Namespace) -> Model:
    """The plant's model (``plant_spec``) without the payload; ``--payload`` checked on it
    (with ``--plant mujoco`` the MuJoCo plant checks it: a rigid two-link arm may carry one)."""
    plant = model_from(plant_spec(args))
    _payload_com(args)
    if args.payload is not None and args.plant != "mujoco" and not isinstance(plant, RobotArm):
        raise UsageError(
            f"robotmpc mpc: --payload: the plant's model `{plant.name}` is no robot arm with a tip frame "
            "(give a URDF, MJCF or catalogue arm as --model or --plant-model)"
        )
    return plant


def plant_effects_from(args: argparse.Namespace) -> PlantEffects | None:
    """The MuJoCo plant's effects (None for ``--plant ode``): ``--plant-effects`` read, with
    ``--payload`` as its payload; the combinations that contradict each other refused."""
    if args.plant != "mujoco":
        if args.plant_effects is not None:
            raise UsageError(
                "robotmpc mpc: --plant-effects needs --plant mujoco (the ODE plant has none of these effects; "
                "its payload is --payload, its sensor noise --noise-std)"
            )
        return None
    if args.plant_integrator is not None:
        raise UsageError(
            "robotmpc mpc: --plant-integrator integrates the ODE plant (--plant ode); the MuJoCo plant "
            "steps RK4 at 1 ms"
        )
    effects = PlantEffects()
    if args.plant_effects is not None:
        try:
            effects = PlantEffects.from_toml(args.plant_effects)
        except ConfigError as exc:
            raise ConfigError(f"--plant-effects {args.plant_effects}: {exc}") from None
    source = f"--plant-effects {args.plant_effects}"
    if args.payload:
        if effects.payload is not None:
            raise UsageError(
                f"robotmpc mpc: --payload and effects.payload of {source} both give the plant's payload; "
                "give one of the two"
            )
        com = _payload_com(args)
        effects = dataclasses.replace(effects, payload=Payload(args.payload, (com[0], com[1], com[2])))
    sensor = effects.sensor
    if sensor is not None and np.max(sensor.noise_std) > 0 and np.max(args.noise_std) > 0:
        raise UsageError(
            f"robotmpc mpc: --noise-std and effects.sensor.noise_std of {source} both set the sensor noise; "
            "give one of the two (the file's quantisation applies on top of --noise-std)"
        )
    return effects


def mujoco_plant_from(args: argparse.Namespace, model: Model, effects: PlantEffects) -> MujocoPlant:
    """The MuJoCo plant of ``model`` with ``effects`` and ``--disturbance-std``."""
    disturbance_std = std_vector(args.disturbance_std, model.nu, "disturbance_std")
    disturbance = TorqueDisturbance(disturbance_std) if max(disturbance_std) > 0 else None
    try:
        mujoco_plant_of(model)
    except ConfigError as exc:
        raise ConfigError(f"--plant mujoco: {exc}") from None
    try:
        return mujoco_plant_of(model, effects, disturbance=disturbance)
    except ConfigError as exc:
        where = f"--plant-effects {args.plant_effects}" if args.plant_effects is not None else "--payload"
        raise ConfigError(f"{where}: {exc}") from None


def plant_record(plant: Plant | MujocoPlant, args: argparse.Namespace) -> dict[str, Any]:
    """The JSON output's ``plant``: its kind and model; MuJoCo's step, integrator and effects
    (the file's, the payload of ``--payload`` included), or the ODE plant's integrator."""
    if isinstance(plant, MujocoPlant):
        return {
            "kind": "mujoco",
            "model": plant.model.name,
            "timestep_s": plant.timestep,
            "integrator": plant.integrator.value,
            "effects": plant.effects.to_mapping(),
        }
    return {"kind": "ode", "model": plant.model.name, "integrator": args.plant_integrator or "rk45"}


def _plant_text(plant: Plant | MujocoPlant) -> str | None:
    """The summary's line on a MuJoCo plant (None for the ODE plant)."""
    if not isinstance(plant, MujocoPlant):
        return None
    effects = ", ".join(plant.effects.active) or "none"
    return f"mujoco ({plant.integrator.value}, {plant.timestep * 1e3:g} ms steps), effects: {effects}"


def scenario_from(args: argparse.Namespace, task: Task | None = None) -> ClosedLoopScenario:
    """The closed-loop scenario the options describe (``task``: the start and target, default
    as the options give them)."""
    delta = args.tf if args.open_loop else args.delta
    plain = model_from(args.model)
    task = task or task_from(args, plain, "mpc")
    plant = plant_model_from(args)
    effects = plant_effects_from(args)
    kind = estimator_kind(args, effects)
    if args.adapt is not None and kind is not EstimatorKind.ADAPTIVE:
        raise ConfigError(f"`adapt` needs the `adaptive` estimator, got `{kind.value}`")
    model = estimated_model(plain, kind, args.adapt)
    if effects is not None:
        mujoco_plant_from(args, plant, effects)  # the model and effects refused before any work
    terminal = terminal_from(args)
    settings = ShrinkingHorizonSettings(
        model=model,
        x_target=task.x_target,
        tf=args.tf,
        h=args.h,
        delta=delta,
        R=args.R,
        terminal=terminal,
        schedule=TerminalWeightSchedule(args.terminal_weight),
        fallback_weight=args.fallback_weight if isinstance(terminal, ExactTerminal) else None,
        bounds=bounds_from(args, model),
        guide=guide_from(args),
        integrator=integrator_from(args, model),
        constraints=constraints_from(args, model),
    )
    common: dict[str, Any] = dict(
        settings=with_arm_sqp(settings),
        plant_model=plant,
        x0=task.x0,
        estimator=kind,
        noise_std=args.noise_std,
        ekf_process_std=args.ekf_process_std,
        parameter_std=args.parameter_std,
        initial_parameter_std=args.initial_parameter_std,
        disturbance_std=args.disturbance_std,
        seed=args.seed,
    )
    if effects is not None:
        return MujocoScenario(**common, effects=effects)
    return ClosedLoopScenario(
        **common,
        plant_integrator=PlantIntegrator(args.plant_integrator or "rk45"),
        payload=args.payload or 0.0,
        payload_com=_payload_com(args),
    )


def _sensor_noisy(args: argparse.Namespace, effects: PlantEffects | None) -> bool:
    """True when the sensor adds noise (``--noise-std``, ``effects.sensor``) or quantises."""
    if np.max(args.noise_std) > 0:
        return True
    sensor = None if effects is None else effects.sensor
    return sensor is not None and (float(np.max(sensor.noise_std)) > 0 or any(sensor_steps(effects)))


def estimator_kind(args: argparse.Namespace, effects: PlantEffects | None = None) -> EstimatorKind:
    """``--estimator``; by default exact without sensor noise and noisy with it (either mode;
    the sensor effects of ``--plant-effects`` count as noise)."""
    return EstimatorKind(args.estimator or ("noisy" if _sensor_noisy(args, effects) else "exact"))


def estimation_text(result: Any, kind: EstimatorKind) -> str | None:
    """The summary's line on the estimate the solves started from: the RMS error of the
    estimate and of the measurement against the plant's state at the samples, per state
    (in the states' units); None with the exact state."""
    if kind is EstimatorKind.EXACT or result.x_hat is None or result.y is None:
        return None
    rows = np.rint(np.asarray(result.t_samples) / result.settings.h).astype(int)
    rows = rows[rows < result.x.shape[0]]
    truth = result.x[rows]
    count = rows.size

    def rms(values: np.ndarray) -> str:
        error = np.sqrt(np.mean((np.asarray(values)[:count] - truth) ** 2, axis=0))
        return ", ".join(f"{v:.2e}" for v in error)

    return (
        f"{kind.value}: RMS error of the estimate [{rms(result.x_hat)}], of the measurement [{rms(result.y)}]"
    )


def parameters_text(result: ClosedLoopResult) -> str | None:
    """The final estimates of an offset-free or adaptive loop with their standard deviations
    and units (None for a loop that estimated no parameters)."""
    if result.theta_hat.size == 0:
        return None
    parameters = model_parameters(result.settings.model)
    parts = [
        f"{name} = {value:.6g} +- {std:.2g} {unit}".rstrip()
        for name, value, std, unit in zip(
            parameters.names, result.theta_hat[-1], result.theta_std[-1], parameters.units, strict=True
        )
    ]
    return "final estimates " + ", ".join(parts)


def _print_summary(result: ClosedLoopResult, scenario: ClosedLoopScenario) -> None:
    times = result.solve_times
    error = ", ".join(f"{v:+.4f}" for v in result.terminal_error)
    units = ", ".join(result.settings.model.x_units)
    print(f"steps           {len(result.steps)} ({result.failures} failed)")
    print(f"terminal error  [{error}]  (x(tf) - x_target; {units})")
    print(f"energy          {result.energy:.6e}  (integral of u'Ru dt)")
    print(f"solve time      median {np.median(times) * 1e3:.1f} ms, max {np.max(times) * 1e3:.1f} ms")
    u_units = ", ".join(dict.fromkeys(result.settings.model.u_units))  # each unit once
    print(
        f"plan deviation  {result.max_plan_deviation():.3g} (consecutive plans, common interval; {u_units})"
    )
    variation = ", ".join(f"{v:.1f}" for v in result.input_variation())
    print(f"input variation [{variation}] over the last second ({u_units})")
    estimation = estimation_text(result, scenario.estimator)
    if estimation is not None:
        print(f"estimator       {estimation}")
    estimates = parameters_text(result)
    if estimates is not None:
        print(f"parameters      {estimates}")
    if scenario.payload > 0:
        print(
            f"plant model     {scenario.true_plant_model.name} (the controller's: {result.settings.model.name})"
        )
    if isinstance(scenario, MujocoScenario):
        print(f"plant           {_plant_text(scenario.plant())}")
    print(
        f"loop check      prediction error max {result.max_prediction_error:.3g} (tolerance "
        f"{result.prediction_tol:g}), state bound excess max {result.max_bound_excess:.3g} of a bound on the "
        f"grid (tolerance {result.bound_tol:g}), {result.max_path_bound_excess:.3g} along the path; "
        f"outcome {result.outcome}"
    )
    if not result.plant_ok:
        print(f"plant           FAILED: {result.plant_message}")


def report_weight_note(scenario: ClosedLoopScenario) -> str | None:
    """The note for a loop with the report's stated controller (None for any other): the
    benchmark arm from the report's start with the report's settings (soft terminal weight
    w = 1e7, fixed, h = 0.1 s, tf = 3 s, R = 10; any delta). With a fixed soft weight the
    nominal loop follows the open-loop soft solution, whose terminal error (about 0.22 rad
    in q1) is the weight's effect, not a fault of the loop."""
    from robotmpc.experiments.reproduction.closed_loop import report_settings

    settings = scenario.settings
    if not is_benchmark(settings.model) or not np.allclose(scenario.x0, REPORT_START):
        return None
    report = report_settings(model=settings.model, delta=settings.delta)
    if settings != report or not isinstance(report.terminal, SoftTerminal):
        return None
    return (
        f"this terminal error is the expected effect of the report's fixed soft terminal weight "
        f"w = {number(report.terminal.weight)}: with a fixed weight the loop follows the open-loop soft "
        "solution, which stops short of the target to save input energy; --terminal hard (the exact "
        "terminal state, robotmpc's setting for Table 3) reaches it"
    )


def _resolve_legacy_controller(args: argparse.Namespace) -> None:
    """``--controller-params X`` is ``--model X`` with the benchmark arm as the default plant."""
    if args.legacy_controller is None:
        return
    if args.model != "benchmark":
        raise UsageError("robotmpc mpc: give --model or --controller-params, not both")
    args.model = args.legacy_controller


def _cmd_mpc(args: argparse.Namespace) -> int:
    _resolve_legacy_controller(args)
    if args.mode == "receding":
        return _cmd_receding(args)
    task = task_from(args, model_from(args.model), "mpc")
    scenario = scenario_from(args, task)
    if args.plot_parameters is not None and scenario.estimator not in ESTIMATED_KINDS:
        raise ConfigError("--plot-parameters needs --estimator offset-free or adaptive")
    task.report(args.json)
    controller = ShrinkingHorizonMpc(scenario.settings)
    controller.prebuild()
    if scenario.settings.constraints:  # the first solve from a plan past the obstacles
        controller.prepare_past_obstacles(scenario.x0, on_retry=_say_plan_retry)
    result = run_scenario(scenario, controller)
    if args.json:
        record = result.to_dict(include_plans=args.plans)
        record["build_time_s"] = controller.build_time_s
        if scenario.settings.constraints:
            record["preparation_time_s"] = controller.preparation_time_s
        record["plant_model"] = scenario.true_plant_model.name
        record["plant"] = plant_record(scenario.plant(), args)
        record["estimator"] = scenario.estimator.value
        for near in _plant_clearance(result):
            record["obstacles"] = near.to_dict()
        replay = _loop_replay(args, scenario.settings.model, result.t_dense, result.x_dense)
        if replay is not None:
            record["mujoco"] = replay
        print_json(record, task)
    else:
        _print_summary(result, scenario)
        for near in _plant_clearance(result):
            print(_clearance_text(near))
        print_replay(
            _loop_replay(args, scenario.settings.model, result.t_dense, result.x_dense), "the plant's motion"
        )
    print_note(report_weight_note(scenario), args.json)
    write_tables(args, result)
    if args.plot is not None:
        from robotmpc.reports.figures import plot_closed_loop, save_figure

        mode = "open loop" if args.open_loop else f"closed loop, delta = {scenario.settings.delta:g} s"
        figure = plot_closed_loop(result, x_target=scenario.settings.x_target, title=mode)
        logger.info("wrote %s", save_figure(figure, args.plot))
    if args.plot_parameters is not None:
        _plot_parameters(result, scenario, args.plot_parameters)
    return _loop_exit_code(result)


def _loop_exit_code(result: ClosedLoopResult) -> int:
    """The shrinking loop's exit code (see ``EXIT_CODES``), with one line on stderr for each
    reason it failed (``ClosedLoopResult.failure_reasons``: the plant integration, failed
    solves, the plant off the state bounds, the plant off the plans' predictions)."""
    for reason in result.failure_reasons:
        print(f"robotmpc: {reason}", file=sys.stderr)
    return EXIT_FAILED if result.failure_reasons else EXIT_OK


def _say_plan_retry(failed: Any) -> None:
    print(
        f"robotmpc: the first step's problem from the straight line ended {failed.status.value}; "
        "preparing it again from the optimum without the obstacles",
        file=sys.stderr,
    )


def _plant_clearance(result: ClosedLoopResult) -> list[Clearance]:
    """The smallest distance to the obstacles along the plant's true (dense) motion."""
    return [clearance(c, result.t_dense, result.x_dense) for c in result.settings.constraints]


def _receding_motion(result: RecedingHorizonResult) -> tuple[Any, Any]:
    """A receding-horizon run's true (dense) motion (t, x): its grid points when the dense
    motion is not kept."""
    t = result.t if result.t_dense is None else result.t_dense
    x = result.x if result.x_dense is None else result.x_dense
    return t, x


def _receding_clearance(result: RecedingHorizonResult) -> list[Clearance]:
    """The smallest distance to the obstacles along the plant's true motion of a receding run."""
    t, x = _receding_motion(result)
    return [clearance(c, t, x) for c in result.settings.constraints]


def _loop_replay(args: argparse.Namespace, model: Model, t: Any, x: Any) -> dict[str, Any] | None:
    """With ``--obstacles``: the plant's dense motion measured by MuJoCo, its obstacles as geoms
    (``MujocoScene.replay``: ``mj_geomDistance`` for every link-obstacle pair); a record with
    ``skipped`` without the mujoco package; None without ``--obstacles``."""
    if args.obstacles is None:
        return None
    missing = mujoco_missing()
    if missing is not None:
        return missing
    from robotmpc.control.mujoco_replay import MujocoScene
    from robotmpc.models.geometry import read_obstacles
    from robotmpc.ocp.obstacles import collision_model

    scene = MujocoScene(collision_model(model, radius=args.link_radius), read_obstacles(args.obstacles))
    return dict(scene.replay(t, x).to_dict())


def _receding_replay(args: argparse.Namespace, result: RecedingHorizonResult) -> dict[str, Any] | None:
    return _loop_replay(args, result.settings.model, *_receding_motion(result))


def _clearance_text(near: Clearance) -> str:
    return (
        f"obstacles       closest {near.distance * 1e3:.2f} mm ({near.pair} at t = {near.t:.3f} s; "
        f"margin {near.margin * 1e3:g} mm, along the plant's motion)"
    )


def _plot_parameters(result: ClosedLoopResult, scenario: ClosedLoopScenario, path: str) -> None:
    """The parameter estimates of an offset-free or adaptive loop, the truth dashed."""
    from robotmpc.reports.estimate_figures import plot_parameter_estimates

    plot_parameter_estimates(
        result.t_samples,
        result.theta_hat,
        result.theta_std,
        model_parameters(result.settings.model),
        truth=scenario.true_parameters(),
        title=f"{scenario.estimator.value} estimates, {result.settings.model.name}",
        path=path,
    )
    logger.info("wrote %s", path)


def _exit_code(plant_ok: bool, plant_message: str, failures: int, steps: int) -> int:
    """The exit code of a loop that ran (see ``EXIT_CODES``), with one line on stderr for each
    kind of failure: the plant's first, then the count of failed solves."""
    if not plant_ok:
        print(f"robotmpc: plant integration failed: {plant_message}", file=sys.stderr)
    if failures:
        print(
            f"robotmpc: {failures} of {steps} {'solve' if steps == 1 else 'solves'} failed", file=sys.stderr
        )
    return EXIT_OK if plant_ok and not failures else EXIT_FAILED


EXIT_CODES = f"""exit codes (every mode):
  {EXIT_OK}  the loop ran and every solve succeeded
  {EXIT_FAILED}  the loop ran, but a solve or the plant integration failed (the summary and
     the JSON say how many solves failed: "failures"; and whether the plant did: "plant_ok"),
     or (shrinking mode) the plant's path left the state bounds or the plans' predictions by
     more than the loop's tolerances (the JSON's "outcome" and "failure_reasons")
  {EXIT_USAGE}  bad input (one line on stderr; nothing ran)"""


# -- --mode receding (issue 4) ------------------------------------------------------------------

_SHRINKING_ONLY = (
    ("open_loop", False, "--open-loop"),
    ("terminal", "soft", "--terminal"),
    ("terminal_weight", "fixed", "--terminal-weight"),
    ("guide", "none", "--guide"),
)


def _check_receding_options(args: argparse.Namespace) -> None:
    for name, default, option in _SHRINKING_ONLY:
        if getattr(args, name) != default:
            raise UsageError(f"robotmpc mpc: {option} applies to --mode shrinking only")


def receding_estimation(
    args: argparse.Namespace, model: Model, effects: PlantEffects | None = None
) -> tuple[Estimator | None, Sensor | None]:
    """The estimator and sensor of ``--mode receding`` (as the shrinking mode's scenario
    builds them): ``(None, None)`` for the exact state (the nominal loop of the stability
    argument); the noisy measurement itself; or the EKF on the controller's ``model`` with
    ``--ekf-process-std`` and the sensor's ``--noise-std`` (nx values or one, states' units).
    With the MuJoCo plant's ``effects``: their sensor noise (in place of ``--noise-std``) and
    quantisation, which the EKF's measurement noise includes (sqrt(noise^2 + step^2 / 12))."""
    kind = estimator_kind(args, effects)
    if kind in ESTIMATED_KINDS or args.adapt is not None:
        raise ConfigError(
            "the offset-free and adaptive estimators (--estimator offset-free|adaptive, --adapt) run with "
            "--mode shrinking; the receding horizon does not take estimated parameters yet"
        )
    sensor_effect = None if effects is None else effects.sensor
    noise = std_vector(args.noise_std, model.nx, "noise_std")
    if sensor_effect is not None and max(noise) == 0:
        noise = std_vector(sensor_effect.noise_std, model.nx, "effects.sensor.noise_std")
    if kind is EstimatorKind.EXACT and (max(noise) > 0 or any(sensor_steps(effects))):
        raise ConfigError(
            "`noise_std` > 0 or a quantising sensor (effects.sensor) needs the `noisy` or `ekf` estimator, "
            "not `exact`"
        )
    if kind is EstimatorKind.EKF and min(noise) <= 0:
        raise ConfigError("the `ekf` estimator needs `noise_std` > 0 on every state")
    if kind is EstimatorKind.EXACT:
        return None, None
    sensor = Sensor(noise)
    if sensor_effect is not None:
        nq = model.nq if model.nq is not None else model.nx // 2
        sensor = dataclasses.replace(sensor_effect, noise_std=noise).sensor(nq)
    estimator: Estimator = MeasuredState()
    if kind is EstimatorKind.EKF:
        std = tuple(float(v) for v in np.sqrt(np.diag(sensor.covariance_for(model.nx))))
        estimator = ExtendedKalmanFilter(
            model, process_noise_std=args.ekf_process_std, measurement_noise_std=std
        )
    return estimator, sensor


def receding_plant(args: argparse.Namespace, effects: PlantEffects | None = None) -> Plant | MujocoPlant:
    """The plant of ``--mode receding``: the plant's model with the payload, the input
    disturbance ``--disturbance-std`` and the integrator ``--plant-integrator``; or with
    ``effects`` (``--plant mujoco``) the MuJoCo plant with them."""
    if effects is not None:
        return mujoco_plant_from(args, plant_model_from(args), effects)
    model = with_payload(plant_model_from(args), args.payload or 0.0, _payload_com(args))
    disturbance_std = std_vector(args.disturbance_std, model.nu, "disturbance_std")
    disturbance = TorqueDisturbance(disturbance_std) if max(disturbance_std) > 0 else None
    method = PLANT_METHODS[PlantIntegrator(args.plant_integrator or "rk45")]()
    return Plant(model, disturbance=disturbance, method=method)


def _decrease_text(result: RecedingHorizonResult, kind: EstimatorKind) -> str:
    """The worst V_k - V_k+1 - l_k and whether it keeps ``DECREASE_RTOL``; with sensor noise
    a shortfall is no fault (the inequality is the nominal loop's)."""
    k = int(np.argmin(result.relative_margins))
    verdict = "holds" if result.value_decreasing else "FAILS"
    if kind is not EstimatorKind.EXACT and not result.value_decreasing:
        verdict = "does not hold (it is the nominal loop's; the solves start from the estimate)"
    return (
        f"V_k - V_k+1 - l_k >= {result.worst_margin:.4g} (worst relative "
        f"{result.worst_relative_margin:.3e} of V_k at t = {result.t_samples[k]:.2f} s); "
        f"tolerance {DECREASE_RTOL:g} V_k: {verdict}"
    )


def _print_receding_summary(result: RecedingHorizonResult, kind: EstimatorKind) -> None:
    s = result.settings
    times = np.array([step.solve_time_s for step in result.steps])
    error = ", ".join(f"{v:+.2e}" for v in result.x_final - s.terminal.x_target)
    entered = "never" if result.entered_time is None else f"at t = {result.entered_time:.2f} s"
    stays = "stays inside" if result.stays_inside else "does not stay inside"
    print(
        f"horizon         T = {s.horizon:g} s, h = {s.h:g} s, delta = {s.delta:g} s ({counted(s.N, 'interval')})"
    )
    print(f"terminal set    e'Pe <= alpha = {s.terminal.alpha:.6g}, kappa = {s.terminal.kappa:.6g} 1/s")
    print(f"steps           {len(result.steps)} ({result.failures} failed)")
    print(f"Omega_alpha     entered {entered}, {stays}; final level {result.levels[-1]:.4g}")
    print(f"final error     [{error}]  (x - x_target)")
    print(f"value           V_0 = {result.values[0]:.6e}, V_end = {result.values[-1]:.6e}")
    if result.decrease_margins.size:
        print(f"decrease        {_decrease_text(result, kind)}")
    if times.size:
        print(f"solve time      median {np.median(times) * 1e3:.1f} ms, max {np.max(times) * 1e3:.1f} ms")
    estimation = estimation_text(result, kind)
    if estimation is not None:
        print(f"estimator       {estimation}")
    if not result.plant_ok:
        print(f"plant           FAILED: {result.plant_message}")


def _cmd_receding(args: argparse.Namespace) -> int:
    _check_receding_options(args)
    task = task_from(args, model_from(args.model), "mpc")
    design = design_from(args, x_target=task.x_target)
    effects = plant_effects_from(args)
    plant = receding_plant(args, effects)
    estimator, sensor = receding_estimation(args, design.model, effects)
    kind = estimator_kind(args, effects)
    constraints = constraints_from(args, design.model)
    task.report(args.json)
    ingredients = design_terminal(design)
    settings = RecedingHorizonSettings(
        ingredients,
        horizon=args.horizon,
        h=args.h,
        delta=args.delta,
        integrator=integrator_from(args, design.model),
        constraints=constraints,
    )
    controller = RecedingHorizonMpc(settings)
    result = run_receding_horizon(
        controller,
        plant,
        task.x0,
        duration=args.duration,
        estimator=estimator,
        sensor=sensor,
        rng=args.seed,
    )
    if args.json:
        record = result.to_dict()
        record["terminal"] = {
            key: value
            for key, value in ingredients.to_dict().items()
            if key in ("K", "P", "Q", "R", "kappa", "alpha_1", "alpha", "x_target", "u_target")
        }
        record["build_time_s"] = controller.build_time_s
        record["plant_model"] = plant.model.name
        record["plant"] = plant_record(plant, args)
        record["estimator"] = kind.value
        for near in _receding_clearance(result):
            record["obstacles"] = near.to_dict()
        replay = _receding_replay(args, result)
        if replay is not None:
            record["mujoco"] = replay
        print_json(record, task)
    else:
        _print_receding_summary(result, kind)
        plant_text = _plant_text(plant)
        if plant_text is not None:
            print(f"plant           {plant_text}")
        for near in _receding_clearance(result):
            print(_clearance_text(near))
        print_replay(_receding_replay(args, result), "the plant's motion")
    write_tables(args, result)
    if args.plot is not None:
        from robotmpc.reports.figures import plot_receding_horizon, save_figure

        logger.info("wrote %s", save_figure(plot_receding_horizon(result), args.plot))
    return _exit_code(result.plant_ok, result.plant_message, result.failures, len(result.steps))


def add_closed_loop_options(parser: argparse.ArgumentParser) -> None:
    """Options of a closed-loop scenario (shared with other closed-loop commands)."""
    parser.add_argument("--tf", type=positive_float, default=3.0, help="fixed end time in s (default 3)")
    parser.add_argument(
        "--delta", type=positive_float, default=0.2, help="control interval in s (default 0.2)"
    )
    parser.add_argument("--h", type=positive_float, default=0.1, help="OCP interval in s (default 0.1)")
    parser.add_argument(
        "--open-loop", action="store_true", help="one solve, the whole plan applied (delta = tf)"
    )
    add_model_option(parser, "--model", role="the controller's model")
    parser.add_argument(
        "--controller-params",
        dest="legacy_controller",
        default=None,
        metavar="SPEC",
        help="the former name of --model, kept with its meaning: the plant then defaults to the benchmark arm",
    )
    parser.add_argument(
        "--plant-model",
        "--plant-params",
        dest="plant_model",
        default=None,
        metavar="SPEC",
        help="the true model of the plant, as --model (default: the controller's)",
    )
    add_model_options(parser)
    parser.set_defaults(terminal="soft")
    parser.add_argument(
        "--terminal-weight",
        choices=[s.value for s in TerminalWeightSchedule],
        default="fixed",
        help="fixed w, or shrinking w (tf - tk)/tf (default fixed)",
    )
    parser.add_argument(
        "--fallback-weight",
        type=nonnegative_float,
        default=1e10,
        help="with --terminal hard: soft weight of the retry when the exact state is out of reach (default 1e10)",
    )
    parser.add_argument(
        "--noise-std",
        type=numbers(),
        default=0.0,
        metavar="S or S1,S2,...",
        help="sensor noise standard deviation, one value or one per state, in the states' units (default 0); "
        "with --plant mujoco, the --plant-effects file's [effects.sensor] noise_std takes its place (giving "
        "both is refused) and the file's encoder quantisation applies on top of either",
    )
    parser.add_argument(
        "--estimator",
        choices=[k.value for k in EstimatorKind],
        default=None,
        help="default: exact without noise, noisy with it",
    )
    parser.add_argument(
        "--ekf-process-std", type=nonnegative_float, default=0.05, help="EKF model-error intensity"
    )
    parser.add_argument(
        "--adapt",
        default=None,
        metavar="b1,b2 | payload | payload-mass [,offset]",
        help="with --estimator adaptive: the parameters the filter estimates and the solver takes: "
        "two-link coefficients by name (b1..b5, c1, g1, g2), or a URDF arm's tip payload (mass and "
        "centre of mass, or its mass alone); `offset` adds an input offset per joint",
    )
    parser.add_argument(
        "--parameter-std",
        type=numbers(),
        default=None,
        metavar="S or S1,...",
        help="with --estimator offset-free or adaptive: the parameters' random-walk intensity, their "
        "units per sqrt(s), one value or one per parameter (default per sqrt(s): 1 %% of each adapted parameter's scale, 1 %% of the input's bound for an offset)",
    )
    parser.add_argument(
        "--initial-parameter-std",
        type=numbers(),
        default=None,
        metavar="S or S1,...",
        help="with --estimator offset-free or adaptive: how far the truth may lie from the nominal "
        "parameters, their units (default 50 %% of each parameter's scale)",
    )
    parser.add_argument(
        "--disturbance-std",
        type=numbers(),
        default=0.0,
        metavar="S or S1,S2,...",
        help="input disturbance standard deviation on the plant, one value or one per input (default 0)",
    )
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--payload",
        type=nonnegative_float,
        default=None,
        metavar="KG",
        help="a point mass the plant's arm carries at its tip, kg (the controller's model does not know it; "
        "URDF, MJCF and catalogue arms; with --plant mujoco also a rigid two-link arm, and it is the plant's "
        "payload effect: refused beside an [effects.payload] of --plant-effects)",
    )
    parser.add_argument(
        "--payload-com",
        type=triple,
        default=None,
        metavar="X,Y,Z",
        help="with --payload: where the mass sits in the tip frame, m (default 0,0,0)",
    )
    parser.add_argument(
        "--plant-integrator",
        choices=[k.value for k in PlantIntegrator],
        default=None,
        help="the ODE plant's integrator: SciPy RK45 at 1e-10 (default) or compiled RK4 with 1 ms steps "
        "(not with --plant mujoco, which steps RK4 at 1 ms)",
    )
    add_plant_options(parser)


def register(commands: Any) -> None:
    mpc = commands.add_parser(
        "mpc",
        help="run one closed loop of shrinking- or receding-horizon NMPC (report section 3)",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_closed_loop_options(mpc)
    mpc.add_argument(
        "--mode",
        choices=("shrinking", "receding"),
        default="shrinking",
        help="shrinking horizon to tf (default), or receding horizon T with the terminal set (section 3e)",
    )
    mpc.add_argument(
        "--horizon", type=positive_float, default=3.0, help="with --mode receding: horizon T in s (default 3)"
    )
    mpc.add_argument(
        "--duration",
        type=positive_float,
        default=6.0,
        help="with --mode receding: how long to regulate, s (default 6)",
    )
    add_terminal_options(mpc)
    mpc.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    mpc.add_argument("--plans", action="store_true", help="with --json: include every step's plan")
    add_table_options(mpc, "the closed loop's trajectory (either mode)")
    mpc.add_argument(
        "--plot", type=plot_file, metavar="FILE.png", help="states, inputs and the plans (figure 10)"
    )
    mpc.add_argument(
        "--plot-parameters",
        type=plot_file,
        metavar="FILE.png",
        help="with --estimator offset-free or adaptive: the parameter estimates over time with +-2 std "
        "and the true values where the plant says them",
    )
    mpc.add_argument("--verbose", action="store_true", help="log every step")
    mpc.set_defaults(handler=_cmd_mpc)
