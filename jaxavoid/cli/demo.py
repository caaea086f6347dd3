"""``jaxavoid demo``: the paper's road and a random batch under the default parameters; metrics with 95 %
intervals, throughput, ``metrics.csv`` and ``trajectories.png``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import jax
import numpy as np

from jaxavoid.cli.options import add_random_road_options, prepare_out, refuse
from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments.stats import format_interval, format_number, host_metrics, mean_interval, timed_calls
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.model.metrics import METRIC_NAMES, METRIC_UNITS, OUTCOMES
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.scenarios import OBSTACLE_KINDS, concatenate_scenarios, paper_road, random_road
from jaxavoid.sim.loop import evaluate

PAPER_DISTANCES = (30.0, 20.0, 10.0)  # m, the paper's response tests
PLOTTED_RANDOM = 3  # random scenarios drawn in the figure


def add_demo_command(commands) -> None:
    """Register ``jaxavoid demo [--out DIR] [--scenarios N] [--horizon H] [--seed S]``."""
    demo = commands.add_parser(
        "demo", help="roll out the paper's road and a random batch; print metrics, write a CSV and a figure",
        description="Roll out the paper's road (static, vehicle and pedestrian obstacles at 30/20/10 m) and N "
                    "random roads under the default parameters; print the metrics and the throughput, and write "
                    "DIR/metrics.csv (one row per random scenario) and DIR/trajectories.png.")
    demo.add_argument("--out", metavar="DIR", default="demo-out",
                      help="folder for metrics.csv and trajectories.png, created if missing (default: demo-out)")
    add_random_road_options(demo, 1024)
    demo.set_defaults(handler=run_demo, command_parser=demo)


# ---------------------------------------------------------------------------------------------------- formatting


def _decimals(*values: float) -> int:
    scale = max((abs(v) for v in values if math.isfinite(v)), default=0.0)
    if scale == 0.0:
        return 2
    return int(min(4, max(0, 3 - math.floor(math.log10(scale)))))


def _seconds(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:.2f} s"


def paper_table(kinds, metrics: dict[str, np.ndarray]) -> list[str]:
    """One line per paper-road scenario (kind × distance): outcome, time to goal, clearance, reaction time."""
    lines = [f"  {'obstacle':<11}{'ahead':>6}  {'outcome':<10}{'time to goal':>13}{'min clearance':>15}"
             f"{'reaction time':>15}"]
    for row, (kind, distance) in enumerate((k, d) for k in kinds for d in PAPER_DISTANCES):
        outcome = next(name for name in OUTCOMES if metrics[name][row])
        reaction = float(metrics["reaction_time"][row])
        if math.isfinite(reaction):
            reaction_text = f"{reaction:.2f} s"
        else:
            threat = math.isfinite(float(metrics["first_threat_time"][row]))
            reaction_text = "no reaction" if threat else "no threat"
        clearance = float(metrics["min_clearance"][row])
        lines.append(f"  {kind:<11}{distance:>4.0f} m  {outcome:<10}{_seconds(float(metrics['time_to_goal'][row])):>13}"
                     f"{('-' if not math.isfinite(clearance) else f'{clearance:.2f} m'):>15}{reaction_text:>15}")
    lines.append("  reaction time: from the first step the obstacle is on a collision course with a vehicle driving "
                 "straight at the sub-target")
    lines.append("  to the first avoiding command, in simulated seconds (0.00: the same 0.05 s step); 'no threat': "
                 "never on such a course")
    return lines


def random_table(metrics: dict[str, np.ndarray]) -> list[str]:
    """Outcome counts and rates, then every other metric's mean with its 95 % interval and unit."""
    count = int(np.size(metrics["success"]))
    lines = [f"  {'outcome':<11}{'count':>6}{'rate':>9}  95% CI"]
    for name in OUTCOMES:
        n, mean, low, high = mean_interval(metrics[name].astype(float))
        lines.append(f"  {name:<11}{int(metrics[name].sum()):>6}{mean * 100:>8.1f}%  "
                     f"{format_interval(low, high, 1, 100.0, '%')}")
    lines.append("")
    lines.append(f"  {'metric':<26}{'n':>5} {'mean':>12}  {'95% CI':<24}unit")
    for name in METRIC_NAMES:
        if name in OUTCOMES:
            continue
        n, mean, low, high = mean_interval(metrics[name])
        decimals = _decimals(mean, high - mean if math.isfinite(high) else math.nan)
        marker = "*" if n < count else " "
        lines.append(f"  {name:<26}{n:>5}{marker}{format_number(mean, decimals):>12}  "
                     f"{format_interval(low, high, decimals):<24}{METRIC_UNITS.get(name, '')}".rstrip())
    lines.append("  * averaged over the n episodes where the metric is defined (NaN: the event did not happen; "
                 "inf: no obstacle)")
    return lines


def plotted_indices(metrics: dict[str, np.ndarray], count: int) -> list[int]:
    """The first success, the first collision and the first timeout (where there are any), topped up in order."""
    chosen = [int(np.argmax(metrics[name])) for name in OUTCOMES if metrics[name].any()]
    chosen = list(dict.fromkeys(chosen))
    for index in range(count):
        if len(chosen) >= min(PLOTTED_RANDOM, count):
            break
        if index not in chosen:
            chosen.append(index)
    return chosen[:PLOTTED_RANDOM]


def _cell(value) -> str | int:
    """A CSV cell: booleans as 0/1, integers as such, floats at their dtype's shortest round-trip ("nan", "inf")."""
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, np.integer):
        return int(value)
    return str(value)  # NumPy's shortest repr for the value's own precision (float32: "14.95", not 14.9499998...)


def write_metrics_csv(path: Path, metrics: dict[str, np.ndarray]) -> int:
    """One row per scenario: "scenario" (its index in the batch), then one column per metric; returns the rows."""
    columns = [metrics[name] for name in METRIC_NAMES]
    count = int(np.size(columns[0]))
    atomic_csv([{"scenario": row, **{name: _cell(column[row]) for name, column in zip(METRIC_NAMES, columns,
                                                                                      strict=True)}}
                for row in range(count)], path)
    return count


# --------------------------------------------------------------------------------------------------- the command


def _throughput_lines(args, config: SimConfig, metrics, wall: float, compile_seconds: float) -> list[str]:
    vehicle_steps = args.scenarios * config.horizon
    active = int(metrics["steps"].sum())
    lines = [f"Random roads: {args.scenarios} scenarios (seed {args.seed})"]
    run_seconds = wall - compile_seconds
    if compile_seconds > 0.0 and run_seconds > 0.0:
        lines.append(f"  wall time {wall:.2f} s = {compile_seconds:.2f} s JIT compilation + {run_seconds:.2f} s run")
        rate = (f"{vehicle_steps / run_seconds:,.0f} vehicle-steps/s without compilation, "
                f"{vehicle_steps / wall:,.0f} with it")
    else:
        lines.append(f"  wall time {wall:.2f} s (including JIT compilation)")
        rate = f"{vehicle_steps / wall:,.0f} vehicle-steps/s"
    lines.append(f"  {vehicle_steps:,} vehicle-steps ({args.scenarios} scenarios x {config.horizon} steps, {active:,} "
                 f"of them before the episodes ended): {rate}")
    return lines


def run_demo(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jaxavoid demo``; ``parser`` is the demo subparser (its errors name ``jaxavoid demo``)."""
    from jaxavoid.viz import plotting  # matplotlib only when a figure is drawn

    folder = prepare_out(parser, args.out)
    params = Params()
    config = SimConfig(horizon=args.horizon)
    recording = config.replace(record=True)
    devices = jax.devices()
    print(f"jaxavoid demo: default Params(), dt {config.dt:g} s, horizon {config.horizon} steps "
          f"({config.horizon * config.dt:g} s); JAX {jax.__version__} on {devices[0].platform} "
          f"({len(devices)} device{'s' if len(devices) > 1 else ''})")
    try:
        kinds = OBSTACLE_KINDS
        paper = concatenate_scenarios([paper_road(PAPER_DISTANCES, kind=kind) for kind in kinds])
        paper_episode = evaluate(paper, params, recording)
        paper_metrics = host_metrics(paper_episode.metrics)

        scenarios = jax.block_until_ready(random_road(jax.random.key(args.seed), args.scenarios))
        timing = timed_calls(evaluate, (scenarios, params, config))
        metrics = host_metrics(timing.result.metrics)

        shown = plotted_indices(metrics, args.scenarios)
        shown_scenarios = scenarios[np.asarray(shown)]
        shown_episode = evaluate(shown_scenarios, params, recording)
    except ValidationError as error:
        return refuse(parser, error)

    print()
    print(f"Paper road: {paper.path.length[0]:g} m straight, start at {float(paper.vehicle.speed[0]):g} m/s, "
          f"one obstacle per scenario")
    print("\n".join(paper_table(kinds, paper_metrics)))
    print()
    print("\n".join(_throughput_lines(args, config, metrics, timing.first, timing.compile)))
    print()
    print("\n".join(random_table(metrics)))

    csv_path = folder / "metrics.csv"
    rows = write_metrics_csv(csv_path, metrics)
    png_path = folder / "trajectories.png"
    plotting.demo_figure(paper, paper_episode, shown_scenarios, shown_episode, png_path, random_indices=shown)
    print()
    print(f"wrote {csv_path} ({rows} row{'s' if rows != 1 else ''}: one per random scenario, "
          f"{len(METRIC_NAMES)} metrics)")
    print(f"wrote {png_path} ({paper.count} paper-road panels, random roads {', '.join(f'#{i}' for i in shown)})")
    return 0
