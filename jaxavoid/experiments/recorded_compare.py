"""Every planner on recorded CommonRoad scenarios (``jaxavoid compare --commonroad``).

:func:`compare_recorded` loads the files into one batch (:func:`jaxavoid.commonroad.read_many`, padded to common
sizes) and evaluates it with every method, one batched :func:`~jaxavoid.sim.loop.evaluate` call per method over
all scenarios, with trajectories recorded for the figures and the solution files. ``outcome`` follows CommonRoad's
rule: "goal" is the goal region reached inside its time window with its speed and orientation intervals
(``GoalRegion.is_reached``; a time-only goal: the window survived), "timeout" also when the car passed the route's
end without it; collisions and leaving the road are judged on the exact footprints
(:mod:`jaxavoid.model.footprints`). ``outcome_synthetic`` reruns each method with the synthetic rule instead (the
goal is the path's end, within the goal radius or over its finish line), same footprints and speeds. A scene whose
ego starts in overlap is "start overlap" under both and left out of the rates (:func:`rates`).

Tables (``per_scenario.parquet``, also printed per scenario by :func:`recorded_report`): one row per scenario ×
method with ``file``, ``scenario_id``, ``method``, ``outcome``, ``time`` (s, the episode's end: the goal, the
collision, leaving the road or the horizon), ``min_clearance`` (m), ``off_road``, ``obstacle_hit`` (the CommonRoad
id of the obstacle of the collision, −1 for none), ``outcome_synthetic`` and every
:class:`~jaxavoid.model.metrics.Metrics` field.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path as FilePath

import jax
import numpy as np
import pandas as pd

from jaxavoid.core.validation import ValidationError, check_int
from jaxavoid.experiments.stats import host_metrics
from jaxavoid.experiments.storage import atomic_parquet
from jaxavoid.model.params import Params, SimConfig, validate_params
from jaxavoid.model.scenarios import Scenario
from jaxavoid.planners import METHODS
from jaxavoid.recorded.commonroad import RecordedInfo, expand_paths, read_many
from jaxavoid.recorded.solutions import file_step_states, write_solution
from jaxavoid.sim.loop import Episode, evaluate

DEFAULT_DT = SimConfig().dt  # s
LEADING_COLUMNS = ("file", "scenario_id", "method", "outcome", "time", "min_clearance", "off_road", "obstacle_hit",
                   "outcome_synthetic")


@dataclasses.dataclass
class RecordedComparison:
    """What :func:`compare_recorded` measured: ``scenarios`` (the batch), ``infos`` (one
    :class:`~jaxavoid.recorded.commonroad.RecordedInfo` per scenario), ``episodes`` (per method, recorded,
    on the host), ``per_scenario`` (module docstring) and ``config`` (the run's SimConfig, ``method`` aside)."""

    scenarios: Scenario
    infos: list[RecordedInfo]
    episodes: dict[str, Episode]
    per_scenario: pd.DataFrame
    config: SimConfig


def outcome(metrics: dict[str, np.ndarray], row: int) -> str:
    """"start overlap", "goal", "collision", "off road" or "timeout" of one episode."""
    if metrics["start_overlap"][row]:
        return "start overlap"
    if metrics["success"][row]:
        return "goal"
    if metrics["collision"][row]:
        return "collision"
    return "off road" if metrics["off_road"][row] else "timeout"


def compare_recorded(paths, *, dt: float = DEFAULT_DT, horizon: int | None = None, params: Params | None = None,
                     methods=METHODS) -> RecordedComparison:
    """Every method of ``methods`` on every CommonRoad file of ``paths`` (files or folders of ``*.xml``), with
    the default ``Params()`` unless ``params``; ``dt`` the simulation step the recordings are resampled to,
    ``horizon`` the steps per episode (default ``SimConfig().horizon``)."""
    files = expand_paths(paths)
    if not files:
        raise ValidationError(f"no CommonRoad files (*.xml) in {[str(p) for p in paths]}")
    methods = tuple(methods)
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValidationError(f"methods must be a non-empty subset of {list(METHODS)}, got {list(methods)}")
    horizon = SimConfig().horizon if horizon is None else horizon
    check_int("horizon", horizon, 1)
    params = Params() if params is None else params
    validate_params(params)
    scenarios, infos = read_many(files, dt=dt)
    config = SimConfig(dt=dt, horizon=horizon, obstacle_capacity=scenarios.obstacles.capacity, record=True)
    episodes = {method: jax.device_get(evaluate(scenarios, params, config.replace(method=method)))
                for method in methods}
    synthetic_rule = dataclasses.replace(scenarios, goal=None)
    synthetic = {method: host_metrics(evaluate(synthetic_rule, params, config.replace(method=method, record=False))
                                      .metrics) for method in methods}
    table = per_scenario_table(infos, episodes, config, synthetic)
    return RecordedComparison(scenarios, infos, episodes, table, config)


def per_scenario_table(infos: list[RecordedInfo], episodes: dict[str, Episode], config: SimConfig,
                       synthetic: dict | None = None) -> pd.DataFrame:
    """The rows of ``per_scenario.parquet`` (module docstring), scenario by scenario, methods in order;
    ``synthetic`` the host metrics of each method under the synthetic rule (``outcome_synthetic``)."""
    metrics = {method: host_metrics(episode.metrics) for method, episode in episodes.items()}
    rows = []
    for row, info in enumerate(infos):
        for method, values in metrics.items():
            hit = int(values["collision_obstacle"][row])
            rows.append({
                "file": info.file.name, "scenario_id": info.scenario_id, "method": method,
                "outcome": outcome(values, row), "time": float(values["steps"][row]) * config.dt,
                "min_clearance": float(values["min_clearance"][row]), "off_road": bool(values["off_road"][row]),
                "obstacle_hit": int(info.obstacle_ids[hit]) if hit >= 0 else -1,
                "outcome_synthetic": "" if synthetic is None else outcome(synthetic[method], row),
                **{name: value[row].item() for name, value in values.items()},
            })
    return pd.DataFrame(rows)


def rates(table: pd.DataFrame) -> pd.DataFrame:
    """Per method: scenes counted (those without a start in overlap), and the share reaching the goal by
    CommonRoad's rule and by the synthetic one."""
    counted = table[table["outcome"] != "start overlap"]
    grouped = counted.groupby("method", sort=False)
    return pd.DataFrame({"scenes": grouped.size(),
                         "goal": grouped["outcome"].apply(lambda o: float((o == "goal").mean())),
                         "goal_synthetic": grouped["outcome_synthetic"].apply(lambda o: float((o == "goal").mean())),
                         "left_out": table[table["outcome"] == "start overlap"].groupby("method").size()
                         .reindex(grouped.size().index, fill_value=0)})


def recorded_report(comparison: RecordedComparison) -> str:
    """One table per scenario: a line per method with its outcome (CommonRoad's rule), time, minimum clearance,
    whether it left the road, the obstacle id hit and the outcome by the synthetic rule; then the rates."""
    table = comparison.per_scenario
    blocks = []
    for info in comparison.infos:
        rows = table[table["scenario_id"] == info.scenario_id]
        lines = [f"{info.file.name} ({info.goal} goal, dt {info.file_dt:g} s, route {list(info.route)})",
                 f"  {'method':<8}{'outcome':<11}{'time (s)':>9}{'min clearance (m)':>19}{'off road':>10}"
                 f"{'obstacle hit':>14}  synthetic rule"]
        for _, row in rows.iterrows():
            hit = "-" if row["obstacle_hit"] < 0 else str(row["obstacle_hit"])
            lines.append(f"  {row['method']:<8}{row['outcome']:<11}{row['time']:>9.2f}"
                         f"{row['min_clearance']:>19.2f}{'yes' if row['off_road'] else 'no':>10}{hit:>14}"
                         f"  {row['outcome_synthetic']}")
        blocks.append("\n".join(lines))
    summary = ["goal rates (scenes whose ego starts in overlap left out): CommonRoad's rule / synthetic rule"]
    for method, row in rates(table).iterrows():
        summary.append(f"  {method:<8}{row['goal']:.0%} / {row['goal_synthetic']:.0%} of {int(row['scenes'])} "
                       f"scenes ({int(row['left_out'])} left out)")
    return "\n\n".join(blocks + ["\n".join(summary)])


def rollout_states(comparison: RecordedComparison, method: str, row: int) -> dict[str, np.ndarray]:
    """One episode's ego states at n·Δt, n = 0 … steps (the initial state, then one per active step): ``times``,
    ``x``, ``y``, ``heading``, ``speed``, ``steer`` (each (steps + 1,))."""
    episode = comparison.episodes[method]
    steps = int(np.asarray(episode.metrics.steps)[row])
    start = jax.device_get(comparison.scenarios.vehicle)
    vehicle = episode.trajectory.vehicle
    states = {"times": np.arange(steps + 1) * comparison.config.dt}
    for name in ("x", "y", "heading", "speed", "steer"):
        states[name] = np.concatenate([[np.asarray(getattr(start, name))[row]],
                                       np.asarray(getattr(vehicle, name))[row, :steps]])
    return states


def write_solutions(comparison: RecordedComparison, folder: str | os.PathLike) -> list[FilePath]:
    """Each method's ego trajectory on each scenario as a CommonRoad solution file (KS model, BMW 320i; see
    :mod:`jaxavoid.recorded.solutions`) in ``folder/METHOD/``, at the file's own time steps."""
    written = []
    for method in comparison.episodes:
        for row, info in enumerate(comparison.infos):
            states = rollout_states(comparison, method, row)
            at_file_steps = file_step_states(states["times"], states["x"], states["y"], states["heading"],
                                             states["speed"], states["steer"], info.file_dt)
            written.append(write_solution(FilePath(folder) / method, info.scenario_id, info.planning_problem_id,
                                          info.start_step, at_file_steps))
    return written


def write_recorded(comparison: RecordedComparison, out: str | os.PathLike) -> dict[str, FilePath]:
    """Write ``per_scenario.parquet`` into ``out`` (created if missing), atomically; the figures are
    :func:`jaxavoid.viz.recorded_figures.write_recorded_figures`."""
    folder = FilePath(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "per_scenario.parquet"
    atomic_parquet(comparison.per_scenario, path)
    return {"per_scenario.parquet": path}
