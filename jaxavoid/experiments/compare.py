"""The paper's comparison (§2), measured: its method against reference planners, with confidence intervals.

The paper compares its method ("Verification-0") with two unnamed reference methods on a 150 m road with
v_max = 15 m/s, from three hand-picked cases. :func:`compare` runs the same tests for every registered planner
(:data:`jaxavoid.planners.METHODS`: ``paper``, ``apf``, ``dwa`` and ``direct``, the lower baseline that drives at
the sub-target and ignores the obstacles), all in the same closed loop, vehicle model, obstacles and metrics:

1. **Response** (the paper's §2.2, Figure 3). The paper's road (:func:`jaxavoid.model.scenarios.paper_road`), the
   vehicle starting at 10 m/s, one obstacle that appears at t = 0 at 30, 20 and 10 m ahead: a pedestrian who
   starts crossing then, timed to meet the vehicle (:func:`response_scenarios`), and a slower car in the lane
   (5 m/s). Two readings of the paper's "response time":

   - *reaction time*, simulated seconds from the first step at which an obstacle is on a collision course with a
     vehicle driving straight at the sub-target (the method-independent threat of
     :func:`jaxavoid.model.obstacles.on_collision_course`) to the first *avoiding* command, one that brakes for want of
     a free direction or whose direction differs by more than ``SimConfig.avoid_tolerance`` from the method's
     own choice with no obstacle in view (:func:`jaxavoid.sim.loop.plan`). Its resolution is the step, Δt = 0.05 s;
   - *decision latency*, the wall-clock time of one decision (:func:`jaxavoid.sim.loop.decide`: the sub-target view
     and the planner, eq 3–7 and 18–20 for the paper's method) for one vehicle under ``jit``, the median of
     ``latency_calls`` calls at the scenario's initial state, and amortised per vehicle over one ``vmap``-ed call
     for ``latency_batch`` vehicles (sharded over the devices like :func:`jaxavoid.evaluate`).

2. **Paths** (§2.3, Figures 4–6). Three random obstacle sets on the straight 150 m road, from the fixed seeds
   :data:`PATH_TEST_SEEDS`, every method recorded on each.

3. **Statistics.** ``scenarios`` random roads (:func:`jaxavoid.random_road` from ``jax.random.key(seed)``),
   every method on the same roads. For each method and metric, the mean and a 95 % normal-approximation interval
   mean ± 1.96·s/√n over the episodes where the metric is defined (:func:`jaxavoid.stats.mean_interval`; for
   rates, the Wald interval). Paired differences paper − reference, scenario by scenario over the roads where
   both are defined, carry their own interval: a difference is *significant* when its interval excludes 0.

Conventions of the summary (``summary.csv``: ``method, metric, mean, ci_low, ci_high, n``):

- ``success_rate``, ``collision_rate``, ``off_road_rate``, ``timeout_rate``: the share of episodes (n = all).
- ``success_rate_eq13``: the success rate of a second evaluation of the same roads with
  ``reward.finish_half_width = 0``, eq 13's goal test alone (no finish line).
- ``min_edge_clearance``: per episode, m, over the episodes with road edges (finite; negative: over an edge).
- ``time_to_goal`` and ``path_length``: over successful episodes only (a collision cuts a path short).
- ``min_clearance``, ``min_ttc``: per episode, over the episodes with an obstacle on a closing course (finite).
- ``reaction_time``: over the episodes with a threat and a reaction.
- ``decision_latency_ms``: the mean of every single-vehicle timing of the response tests (n calls; the figure
  and the response table show medians); ``decision_latency_amortised_ms``: per vehicle in a batch of
  ``latency_batch``, the mean over ``latency_repeats`` batched calls.
- ``mean_return``: the episode return Σ r_t (eq 12); the rest are the :class:`jaxavoid.sim.loop.Metrics` fields.
"""


from __future__ import annotations

import dataclasses
import math
import os
import platform
import time
from pathlib import Path as FilePath

import jax
import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from jaxavoid.core.validation import ValidationError, check_int
from jaxavoid.core.version import __version__
from jaxavoid.experiments.stats import host_metrics, mean_interval, timed_calls
from jaxavoid.experiments.storage import atomic_csv, atomic_parquet
from jaxavoid.model.params import Params, SimConfig, validate_params
from jaxavoid.model.scenarios import Scenario, concatenate_scenarios, paper_road, random_road
from jaxavoid.planners import METHODS, PLANNERS
from jaxavoid.sim.loop import Episode, decide, evaluate, shard_scenarios

COMPARED_METHODS = METHODS  # ("paper", "apf", "dwa", "direct")
RESPONSE_KINDS = ("pedestrian", "vehicle")
RESPONSE_DISTANCES = (30.0, 20.0, 10.0)  # m, the paper's §2.2
RESPONSE_START_SPEED = 10.0  # m/s
RESPONSE_PEDESTRIAN_SPEED = 1.5  # m/s
PATH_TEST_SEEDS = (1, 2, 3)  # the three obstacle sets of the path tests
PATH_TEST_OBSTACLES = 6
DEFAULT_SCENARIOS = 4096
DEFAULT_LATENCY_CALLS = 200
DEFAULT_LATENCY_BATCH = 4096
DEFAULT_LATENCY_REPEATS = 10

# summary metric -> (Metrics field, +1 if higher is better / -1 if lower is better, restricted to successes)
SUMMARY_METRICS: dict[str, tuple[str, int, bool]] = {
    "success_rate": ("success", +1, False),
    "collision_rate": ("collision", -1, False),
    "timeout_rate": ("timeout", -1, False),
    "off_road_rate": ("off_road", -1, False),
    "min_edge_clearance": ("min_edge_clearance", +1, False),
    "success_rate_eq13": ("success_eq13", +1, False),
    "time_to_goal": ("time_to_goal", -1, True),
    "path_length": ("path_length", -1, True),
    "min_clearance": ("min_clearance", +1, False),
    "min_ttc": ("min_ttc", +1, False),
    "steering_reversals": ("steering_reversals", -1, False),
    "maneuvers_without_threat": ("maneuvers_without_threat", -1, False),
    "reaction_time": ("reaction_time", -1, False),
    "rms_jerk": ("rms_jerk", -1, False),
    "max_lateral_deviation": ("max_lateral_deviation", -1, False),
    "mean_return": ("episode_return", +1, False),
    "share_eq1": ("share_eq1", +1, False),
    "share_eq2": ("share_eq2", +1, False),
}
SUMMARY_COLUMNS = ("method", "metric", "mean", "ci_low", "ci_high", "n")


def _command(scenario: Scenario, params: Params, config: SimConfig):
    """What a running controller takes from a decision: the command and its memory, without the diagnostics
    (returning those costs an output buffer each per call, more than the paper's decision itself)."""
    return dataclasses.replace(decide(scenario, params, config), diagnostics=None)


def _decide_each(scenarios: Scenario, params: Params, config: SimConfig):
    return jax.vmap(_command, in_axes=(0, None, None))(scenarios, params, config)


_decide_batch = jax.jit(_decide_each, static_argnames="config")


@dataclasses.dataclass
class Comparison:
    """What :func:`compare` measured.

    Attributes:
        summary: one row per method × metric: ``method, metric, mean, ci_low, ci_high, n``.
        differences: paired differences paper − reference on the random roads: ``reference, metric, difference,
            ci_low, ci_high, n, verdict`` (verdict: which method is better where the interval excludes 0).
        per_scenario: one row per method × random road: ``method, scenario`` (the index in
            ``random_road(jax.random.key(seed), scenarios)``), ``seed``, then every Metrics field.
        response: one row per method × kind × distance: outcome, reaction and threat times, clearance and the
            median decision latencies (ms).
        path_tests: one row per seed × method: outcome and the path metrics.
        path_scenarios: the three path-test roads (batched Scenario), and path_episodes their recorded Episode per
            method (trajectories of shape (3, H, ...)).
        latency_samples: per method, the single-vehicle timings (s) of every response scenario, (K, calls).
        machine: what ran it; timings: wall seconds of each stage.
    """

    summary: pd.DataFrame
    differences: pd.DataFrame
    per_scenario: pd.DataFrame
    response: pd.DataFrame
    path_tests: pd.DataFrame
    path_scenarios: Scenario
    path_episodes: dict[str, Episode]
    latency_samples: dict[str, np.ndarray]
    machine: dict[str, object]
    timings: dict[str, float]
    settings: dict[str, object]


def machine_description() -> dict[str, object]:
    """The CPU model, core count, platform, JAX version and devices, for reports."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    devices = jax.devices()
    return {"cpu": model, "cores": os.cpu_count(), "system": f"{platform.system()} {platform.release()}",
            "python": platform.python_version(), "jax": jax.__version__, "jaxavoid": __version__,
            "platform": devices[0].platform, "devices": len(devices)}


def decision_latency(scenario: Scenario, params: Params, config: SimConfig, calls: int) -> np.ndarray:
    """Wall seconds of ``calls`` single decisions (:func:`jaxavoid.sim.loop.decide` under jit) at an unbatched
    scenario's initial state; the warm-up call (compilation) is not counted.

    Timed the way a running controller calls its planner: the vehicle state, the obstacles and the sub-target's
    arc length are the arguments, while the path and the parameters are fixed inside the compiled function. Passing
    every parameter and the path as traced arguments too (63 pytree leaves) adds about 50 µs of argument handling
    per call on the CPU, more than the decision itself.
    """
    path = scenario.path

    def controller(vehicle, obstacles, subtarget_s):
        return _command(Scenario(path, obstacles, vehicle, subtarget_s), params, config)

    return timed_calls(jax.jit(controller), (scenario.vehicle, scenario.obstacles, scenario.subtarget_s), calls).runs


def amortised_latency(scenarios: Scenario, params: Params, config: SimConfig, repeats: int) -> np.ndarray:
    """Wall seconds per vehicle of ``repeats`` batched decisions for the S scenarios (vmap, sharded over the
    devices): the time of one call divided by S."""
    count = scenarios.count
    sharded, replicated, _ = shard_scenarios(scenarios, params, count)
    return timed_calls(_decide_batch, (sharded, replicated, config), repeats).runs / count


def _outcome(metrics: dict[str, np.ndarray], row: int) -> str:
    if metrics["success"][row] or metrics["collision"][row]:
        return "goal" if metrics["success"][row] else "collision"
    return "off road" if metrics["off_road"][row] else "timeout"


def _summary_values(metrics: dict[str, np.ndarray], metric: str) -> np.ndarray:
    field, _, successes_only = SUMMARY_METRICS[metric]
    values = metrics[field].astype(float)
    if successes_only:
        values = np.where(metrics["success"], values, np.nan)
    return values


def _verdict(difference: float, low: float, high: float, better: int, reference: str) -> str:
    if not (math.isfinite(low) and math.isfinite(high)) or low <= 0.0 <= high:
        return "no significant difference"
    return "paper better" if difference * better > 0 else f"{reference} better"


def paired_differences(random_metrics: dict[str, dict[str, np.ndarray]], reference: str,
                       baseline: str = "paper") -> list[dict[str, object]]:
    """Rows of baseline − reference per summary metric, paired by scenario over the roads where both are defined,
    with the 95 % interval of the mean difference and a verdict. Metrics whose field a method's table lacks (such
    as ``success_eq13`` in tables built from :data:`~jaxavoid.model.metrics.METRIC_NAMES` alone) are left out."""
    rows = []
    for metric, (field, better, _) in SUMMARY_METRICS.items():
        if field not in random_metrics[baseline] or field not in random_metrics[reference]:
            continue
        ours = _summary_values(random_metrics[baseline], metric)
        theirs = _summary_values(random_metrics[reference], metric)
        both = np.isfinite(ours) & np.isfinite(theirs)
        n, mean, low, high = mean_interval(ours[both] - theirs[both])
        rows.append({"reference": reference, "metric": metric, "difference": mean, "ci_low": low, "ci_high": high,
                     "n": n, "verdict": _verdict(mean, low, high, better, reference)})
    return rows


def response_scenarios(capacity: int) -> tuple[Scenario, list[tuple[str, float]]]:
    """The response tests: one paper_road scenario per kind × distance d, and their (kind, distance) labels.

    The pedestrian starts crossing when the vehicle is d behind it, from y_0 = −v_p·d/v_0 (v_p = 1.5 m/s, v_0 the
    vehicle's 10 m/s start speed), so that at constant speeds both would reach the crossing point together: a
    collision course from t = 0 at every distance. The slower car (5 m/s) is in the lane, d ahead.
    """
    start_speed, pedestrian_speed = RESPONSE_START_SPEED, RESPONSE_PEDESTRIAN_SPEED
    parts = []
    for kind in RESPONSE_KINDS:
        if kind == "pedestrian":
            # paper_road puts a pedestrian at lateral_offset − 4 m: shift it so that it starts at −v_p·d/v_0.
            parts += [paper_road((distance,), kind=kind, capacity=capacity, start_speed=start_speed,
                                 obstacle_speed=pedestrian_speed,
                                 lateral_offset=4.0 - pedestrian_speed * distance / start_speed)
                      for distance in RESPONSE_DISTANCES]
        else:
            parts.append(paper_road(RESPONSE_DISTANCES, kind=kind, capacity=capacity, start_speed=start_speed))
    labels = [(kind, distance) for kind in RESPONSE_KINDS for distance in RESPONSE_DISTANCES]
    return concatenate_scenarios(parts), labels


def path_test_scenarios(capacity: int) -> Scenario:
    """The three path tests: random obstacle sets on the straight 150 m road, one per seed of PATH_TEST_SEEDS."""
    return concatenate_scenarios([
        random_road(jax.random.key(seed), 1, num_obstacles=PATH_TEST_OBSTACLES, capacity=capacity,
                    curvature_amplitude=0.0)
        for seed in PATH_TEST_SEEDS])


def _validate(scenarios, seed, horizon, latency_calls, latency_batch, latency_repeats, methods) -> None:
    check_int("scenarios", scenarios, 1)
    check_int("seed", seed, 0)
    check_int("horizon", horizon, 1)
    check_int("latency_calls", latency_calls, 1)
    check_int("latency_batch", latency_batch, 1)
    check_int("latency_repeats", latency_repeats, 1)
    unknown = [m for m in methods if m not in PLANNERS]
    if unknown or not methods:
        raise ValidationError(f"methods must be a non-empty subset of {list(PLANNERS)}, got {list(methods)}")
    if "paper" not in methods:
        raise ValidationError("methods must include 'paper': the differences are paper − reference")


def compare(scenarios: int = DEFAULT_SCENARIOS, seed: int = 0, *, params: Params | None = None,
            horizon: int | None = None, methods=COMPARED_METHODS, latency_calls: int = DEFAULT_LATENCY_CALLS,
            latency_batch: int = DEFAULT_LATENCY_BATCH, latency_repeats: int = DEFAULT_LATENCY_REPEATS,
            progress: bool = True, road: bool = False) -> Comparison:
    """Run the comparison (see the module docstring) and return a :class:`Comparison`.

    Args:
        scenarios: number of random roads S for the statistics. seed: their PRNG seed.
        params: the parameter set of every method (each reads its own groups); default ``Params()``.
        horizon: steps per episode (default ``SimConfig().horizon``, 400 × 0.05 s).
        methods: which of :data:`COMPARED_METHODS` (``paper`` included), and ``"policy"`` (a trained policy, whose
            weights ``params.policy`` holds: ``jaxavoid compare --policy FILE``).
        latency_calls: single-vehicle decisions timed per response scenario (median reported; ≥ 100 advised).
        latency_batch, latency_repeats: the batch of the amortised latency (the first ``latency_batch`` random
            roads, repeated cyclically when S is smaller) and the number of batched calls timed.
        progress: show a progress bar (tqdm, on stderr).
        road: give the random roads their carriageway's edges (``random_road(..., road=True)``).
    """
    params = Params() if params is None else params
    horizon = SimConfig().horizon if horizon is None else horizon
    methods = tuple(methods)
    _validate(scenarios, seed, horizon, latency_calls, latency_batch, latency_repeats, methods)
    if not isinstance(road, bool):
        raise ValidationError(f"road must be True or False, got {road!r}")
    validate_params(params)
    if any(PLANNERS[method].learned for method in methods) and params.policy is None:
        raise ValidationError("the 'policy' method needs trained weights: Params(policy=jaxavoid.load_policy(FILE))")
    base = SimConfig(horizon=horizon)
    capacity = base.obstacle_capacity

    timings: dict[str, float] = {}
    start = time.perf_counter()
    roads = jax.block_until_ready(random_road(jax.random.key(seed), scenarios, capacity=capacity, road=road))
    response, labels = response_scenarios(capacity)
    paths = path_test_scenarios(capacity)
    latency_roads = roads[np.arange(latency_batch) % scenarios]
    timings["scenarios"] = time.perf_counter() - start
    measured = _measure(methods, base, params, roads, response, paths, latency_roads, latency_calls,
                        latency_repeats, progress, timings)
    differences = [row for method in methods if method != "paper"
                   for row in paired_differences(measured.random, method)]
    per_scenario = pd.concat([
        pd.DataFrame({"method": method, "scenario": np.arange(scenarios), "seed": seed, **measured.random[method]})
        for method in methods], ignore_index=True)
    return Comparison(
        summary=pd.DataFrame(_summary_rows(methods, measured), columns=list(SUMMARY_COLUMNS)),
        differences=pd.DataFrame(differences),
        per_scenario=per_scenario,
        response=pd.DataFrame(_response_rows(methods, labels, measured)),
        path_tests=pd.DataFrame(_path_rows(methods, measured)),
        path_scenarios=paths,
        path_episodes=measured.path_episodes,
        latency_samples=measured.latency,
        machine=machine_description(),
        timings=timings,
        settings={"scenarios": scenarios, "seed": seed, "horizon": horizon, "dt": base.dt, "methods": methods,
                  "latency_calls": latency_calls, "latency_batch": latency_batch,
                  "latency_repeats": latency_repeats, "road": road},
    )


@dataclasses.dataclass
class _Measured:
    """Per method: host metrics of the random roads, the response tests and the path tests, the recorded path
    episodes, the single-vehicle latencies (K, calls) and the amortised ones (repeats,), in seconds."""

    random: dict[str, dict[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    response: dict[str, dict[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    paths: dict[str, dict[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    path_episodes: dict[str, Episode] = dataclasses.field(default_factory=dict)
    latency: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    amortised: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)


def _measure(methods, base: SimConfig, params: Params, roads: Scenario, response: Scenario, paths: Scenario,
             latency_roads: Scenario, latency_calls: int, latency_repeats: int, progress: bool,
             timings: dict[str, float]) -> _Measured:
    """Every stage (random roads, response tests, path tests, latency) of every method, behind a progress bar,
    each stage's wall seconds stored in ``timings``."""
    measured = _Measured()

    eq13 = params.replace(**{"reward.finish_half_width": 0.0})

    def random_roads(method, config):
        metrics = host_metrics(jax.block_until_ready(evaluate(roads, params, config)).metrics)
        metrics["success_eq13"] = np.asarray(host_metrics(evaluate(roads, eq13, config).metrics)["success"])
        measured.random[method] = metrics

    def response_tests(method, config):
        measured.response[method] = host_metrics(evaluate(response, params, config).metrics)

    def path_tests(method, config):
        episode = evaluate(paths, params, config.replace(record=True))
        measured.path_episodes[method] = jax.device_get(episode)
        measured.paths[method] = host_metrics(episode.metrics)

    def latencies(method, config):
        measured.latency[method] = np.stack([decision_latency(response[i], params, config, latency_calls)
                                             for i in range(response.count)])
        measured.amortised[method] = amortised_latency(latency_roads, params, config, latency_repeats)

    runs = {"random roads": random_roads, "response": response_tests, "paths": path_tests, "latency": latencies}
    stages = [(method, stage) for method in methods for stage in runs]
    with tqdm(total=len(stages), desc="jaxavoid compare", unit="stage", disable=not progress,
              dynamic_ncols=True) as bar:
        for method, stage in stages:
            bar.set_postfix_str(f"{method}: {stage}")
            config = base.replace(method=method)
            start = time.perf_counter()
            runs[stage](method, config)
            timings[f"{method}: {stage}"] = time.perf_counter() - start
            bar.update(1)
    return measured


def _summary_rows(methods, measured: _Measured) -> list[dict[str, object]]:
    """One row per method × summary metric, then the two latencies in ms."""
    rows = []
    for method in methods:
        samples = [(metric, _summary_values(measured.random[method], metric)) for metric in SUMMARY_METRICS]
        samples += [("decision_latency_ms", 1e3 * measured.latency[method]),
                    ("decision_latency_amortised_ms", 1e3 * measured.amortised[method])]
        for metric, values in samples:
            n, mean, low, high = mean_interval(values)
            rows.append({"method": method, "metric": metric, "mean": mean, "ci_low": low, "ci_high": high, "n": n})
    return rows


def _response_rows(methods, labels, measured: _Measured) -> list[dict[str, object]]:
    """One row per method × response scenario (kind, distance)."""
    rows = []
    for method in methods:
        metrics = measured.response[method]
        for row, (kind, distance) in enumerate(labels):
            rows.append({
                "method": method, "kind": kind, "distance": distance, "outcome": _outcome(metrics, row),
                "first_threat_time": float(metrics["first_threat_time"][row]),
                "reaction_time": float(metrics["reaction_time"][row]),
                "min_clearance": float(metrics["min_clearance"][row]),
                "time_to_goal": float(metrics["time_to_goal"][row]),
                "decision_latency_ms": 1e3 * float(np.median(measured.latency[method][row])),
                "decision_latency_amortised_ms": 1e3 * float(np.median(measured.amortised[method])),
            })
    return rows


def _path_rows(methods, measured: _Measured) -> list[dict[str, object]]:
    """One row per path-test seed × method."""
    rows = []
    for index, path_seed in enumerate(PATH_TEST_SEEDS):
        for method in methods:
            metrics = measured.paths[method]
            rows.append({
                "seed": path_seed, "method": method, "outcome": _outcome(metrics, index),
                "path_length": float(metrics["path_length"][index]),
                "time_to_goal": float(metrics["time_to_goal"][index]),
                "min_clearance": float(metrics["min_clearance"][index]),
                "steering_reversals": int(metrics["steering_reversals"][index]),
                "maneuvers_without_threat": int(metrics["maneuvers_without_threat"][index]),
                "max_lateral_deviation": float(metrics["max_lateral_deviation"][index]),
            })
    return rows


TABLE_FILES = ("summary.csv", "per_scenario.parquet", "differences.csv", "response.csv", "path_tests.csv")


def write_comparison(comparison: Comparison, out: str | os.PathLike) -> dict[str, FilePath]:
    """Write the tables ``summary.csv``, ``per_scenario.parquet``, ``differences.csv``, ``response.csv`` and
    ``path_tests.csv`` into ``out`` (created if missing), atomically; returns the paths by name. The figures
    ``response.png`` and ``paths.png`` are :func:`jaxavoid.viz.comparison_figures.write_comparison_figures`."""
    folder = FilePath(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {name: folder / name for name in TABLE_FILES}
    atomic_csv(comparison.summary, paths["summary.csv"])
    atomic_parquet(comparison.per_scenario, paths["per_scenario.parquet"])
    atomic_csv(comparison.differences, paths["differences.csv"])
    atomic_csv(comparison.response, paths["response.csv"])
    atomic_csv(comparison.path_tests, paths["path_tests.csv"])
    return paths
