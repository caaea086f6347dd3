"""The ``jaxavoid`` command line (also ``python -m jaxavoid``).

Subcommands:

``jaxavoid demo [--out DIR] [--scenarios N] [--horizon H] [--seed S]``
    Rolls out the paper's road (a parked car, a slower car and a crossing pedestrian, each 30, 20 and 10 m ahead)
    and N random roads (``random_road(jax.random.key(S), N)``) under the default ``Params()`` with H steps of
    ``SimConfig``'s default Δt; prints the metrics (means with 95 % confidence intervals for the random batch, one
    line per paper-road scenario) and the batch's wall time and throughput; writes ``DIR/metrics.csv`` (one row per
    random scenario) and ``DIR/trajectories.png`` (the paper's road and three random roads, recorded again with
    ``SimConfig(record=True)``).

``jaxavoid compare [--out DIR] [--scenarios N] [--seed S] [--horizon H] [--latency-calls C]``
    The paper's comparison (:mod:`jaxavoid.experiments.compare`): its method against APF and DWA on the response
    tests (30, 20
    and 10 m), the three path tests and N random roads (default 4,096), with 95 % confidence intervals and paired
    differences; prints the tables and writes ``DIR/summary.csv``, ``per_scenario.parquet``, ``differences.csv``,
    ``response.csv``, ``path_tests.csv``, ``response.png`` and ``paths.png``. A progress bar shows the stages.

``jaxavoid sweep SPEC.toml [--out DIR] [--resume] [--quiet]``
    Runs the parameter sweep of a TOML spec (format: ``jaxavoid.sweep_spec``) in chunks into DIR (default:
    SPEC's name + ``-out``): ``manifest.json``, ``design.parquet``, ``parts/chunk-*.parquet``, then
    ``aggregate.parquet`` and ``aggregate.csv`` (per parameter set: rate or mean, std, 95 % interval of every
    metric); prints a summary, and for Sobol and Morris designs the indices (``*_indices.csv``, ``*_indices.png``);
    two-parameter grids get ``heatmaps.png``. ``--resume`` finishes a sweep that was interrupted. Errors in the
    spec or a DIR holding another sweep: one line naming the problem, exit 2.

``jaxavoid tune [--out DIR] [--train N] [--validation N] [--heldout N] [--steps N] [--batch N] [--objective NAME]
[--method M] [--params A,B,...] [--starts N] [--learning-rate LR] [--mode M] [--truncation K] [--seed S] ...``
    Gradient-based tuning (:mod:`jaxavoid.experiments.tuning`): optax through the relaxed rollout on N training roads
    (key S),
    the best parameters picked by the hard planner on validation roads (key S + 1), a before/after table of hard
    metrics with 95 % intervals and paired differences on held-out roads (key S + 2); writes
    ``DIR/tuned_params.json`` (``Params.from_json``), ``learning_curves.png``, ``before_after.csv`` and
    ``history.csv``. A progress bar shows the step, the loss and the best validation score.

Bad options or values are refused by argparse before anything runs: a one-line error naming the option, exit 2.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
import time
from pathlib import Path as FilePath

import jax
import numpy as np

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments.stats import format_interval, format_number, mean_interval
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.scenarios import OBSTACLE_KINDS, concatenate_scenarios, paper_road, random_road
from jaxavoid.sim.loop import Metrics, evaluate

PAPER_DISTANCES = (30.0, 20.0, 10.0)  # m, the paper's response tests
PLOTTED_RANDOM = 3  # random scenarios drawn in the figure
MAX_SEED = 2**32 - 1

METRIC_NAMES = tuple(field.name for field in dataclasses.fields(Metrics))
OUTCOMES = ("success", "collision", "timeout")
METRIC_UNITS = {
    "steps": "steps", "time_to_goal": "s", "path_length": "m", "min_clearance": "m", "min_ttc": "s",
    "steering_reversals": "count", "maneuvers_without_threat": "count", "first_threat_time": "s",
    "reaction_time": "s", "rms_jerk": "m/s^3", "max_lateral_deviation": "m", "share_eq1": "fraction",
    "share_eq2": "fraction",
}

# Seconds JAX spends tracing, lowering and compiling (its monitoring events), to separate compilation from the
# batch's run time. Counted only while _compile_clock["on"]; a JAX without these events just reports 0.
_COMPILE_EVENTS = frozenset({
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
})
_compile_clock = {"on": False, "seconds": 0.0, "registered": False}


def _on_duration_event(event: str, duration: float, **_) -> None:
    if _compile_clock["on"] and event in _COMPILE_EVENTS:
        _compile_clock["seconds"] += float(duration)


def timed(function, *args, **kwargs):
    """(result ready on the device, wall seconds, of which compile seconds)."""
    if not _compile_clock["registered"]:
        try:
            jax.monitoring.register_event_duration_secs_listener(_on_duration_event)
        except AttributeError:  # no monitoring hooks in this JAX: compile time is reported as unknown
            pass
        _compile_clock["registered"] = True
    _compile_clock.update(on=True, seconds=0.0)
    start = time.perf_counter()
    try:
        result = jax.block_until_ready(function(*args, **kwargs))
    finally:
        _compile_clock["on"] = False
    return result, time.perf_counter() - start, _compile_clock["seconds"]


# ------------------------------------------------------------------------------------------------------- parsing


def integer_option(low: int, high: int | None = None):
    """An argparse ``type`` accepting integers in [low, high]; the error names the allowed range."""
    allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return value

    return parse


def _add_random_road_options(parser: argparse.ArgumentParser, default_scenarios: int) -> None:
    """--scenarios, --horizon and --seed of a command that rolls out ``random_road(key(seed), scenarios)``."""
    default_horizon = SimConfig().horizon
    parser.add_argument("--scenarios", metavar="N", type=integer_option(1), default=default_scenarios,
                        help=f"number of random roads, >= 1 (default: {default_scenarios})")
    parser.add_argument("--horizon", metavar="H", type=integer_option(1), default=default_horizon,
                        help=f"steps per episode, >= 1, of {SimConfig().dt:g} s each (default: {default_horizon})")
    parser.add_argument("--seed", metavar="S", type=integer_option(0, MAX_SEED), default=0,
                        help=f"PRNG seed of the random roads, in [0, {MAX_SEED}] (default: 0)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxavoid", description="Dynamic obstacle avoidance with moving "
                                     "sub-targets, as a JAX-vectorised batch evaluator.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    demo = commands.add_parser(
        "demo", help="roll out the paper's road and a random batch; print metrics, write a CSV and a figure",
        description="Roll out the paper's road (static, vehicle and pedestrian obstacles at 30/20/10 m) and N "
                    "random roads under the default parameters; print the metrics and the throughput, and write "
                    "DIR/metrics.csv (one row per random scenario) and DIR/trajectories.png.")
    demo.add_argument("--out", metavar="DIR", default="demo-out",
                      help="folder for metrics.csv and trajectories.png, created if missing (default: demo-out)")
    _add_random_road_options(demo, 1024)
    demo.set_defaults(handler=_demo, command_parser=demo)

    compare = commands.add_parser(
        "compare", help="the paper's method against APF and DWA: response and path tests, statistics with CIs",
        description="Compare the paper's method with the APF and DWA reference planners on the response tests "
                    "(obstacles at 30/20/10 m), three path tests and N random roads; print the tables and write "
                    "DIR/summary.csv, per_scenario.parquet, differences.csv, response.csv, path_tests.csv, "
                    "response.png and paths.png.")
    compare.add_argument("--out", metavar="DIR", default="compare-out",
                         help="folder for the tables and figures, created if missing (default: compare-out)")
    _add_random_road_options(compare, 4096)
    compare.add_argument("--latency-calls", metavar="C", type=integer_option(1), default=200,
                         help="timed single-vehicle decisions per response scenario, >= 1 (default: 200)")
    compare.add_argument("--latency-batch", metavar="B", type=integer_option(1), default=4096,
                         help="vehicles of the amortised-latency batch, >= 1 (default: 4096)")
    compare.add_argument("--no-progress", action="store_true", help="no progress bar")
    compare.set_defaults(handler=_compare, command_parser=compare)

    from jaxavoid.cli.sweep import add_sweep_command

    add_sweep_command(commands)

    from jaxavoid.cli.tune import configure_parser, run_command

    tune = commands.add_parser(
        "tune", help="tune parameters by gradient descent through the relaxed planner; report before/after",
        description="Tune parameters with optax through the relaxed, differentiable rollout on random training "
                    "roads, keep the best by the hard planner on validation roads, and report hard metrics before "
                    "and after on held-out roads (jaxavoid.experiments.tuning).")
    configure_parser(tune)
    tune.set_defaults(handler=run_command, command_parser=tune)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``jaxavoid`` console script; returns the exit status (argparse exits 2 on bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.handler(args, args.command_parser)


# ---------------------------------------------------------------------------------------------------- formatting


def _decimals(*values: float) -> int:
    scale = max((abs(v) for v in values if math.isfinite(v)), default=0.0)
    if scale == 0.0:
        return 2
    return int(min(4, max(0, 3 - math.floor(math.log10(scale)))))


def _seconds(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:.2f} s"


# ----------------------------------------------------------------------------------------------------- the demo


def _host_metrics(metrics: Metrics) -> dict[str, np.ndarray]:
    return {name: np.asarray(getattr(metrics, name)) for name in METRIC_NAMES}


def _paper_table(kinds, metrics: dict[str, np.ndarray]) -> list[str]:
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


def _random_table(metrics: dict[str, np.ndarray]) -> list[str]:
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


def _plotted_indices(metrics: dict[str, np.ndarray], count: int) -> list[int]:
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


def _write_csv(path: FilePath, metrics: dict[str, np.ndarray]) -> int:
    """One row per scenario: "scenario" (its index in the batch), then one column per metric."""
    columns = [metrics[name] for name in METRIC_NAMES]
    count = int(np.size(columns[0]))
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(("scenario",) + METRIC_NAMES)
        for row in range(count):
            writer.writerow([row] + [_cell(column[row]) for column in columns])
    return count


def prepare_out(parser: argparse.ArgumentParser, out: str) -> FilePath:
    folder = FilePath(out)
    if folder.exists() and not folder.is_dir():
        parser.error(f"argument --out: {out!r} exists and is not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        parser.error(f"argument --out: cannot create directory {out!r}: {error.strerror or error}")
    return folder


def _demo(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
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
        paper_metrics = _host_metrics(paper_episode.metrics)

        scenarios = jax.block_until_ready(random_road(jax.random.key(args.seed), args.scenarios))
        episode, wall, compile_seconds = timed(evaluate, scenarios, params, config)
        metrics = _host_metrics(episode.metrics)

        shown = _plotted_indices(metrics, args.scenarios)
        shown_scenarios = scenarios[np.asarray(shown)]
        shown_episode = evaluate(shown_scenarios, params, recording)
    except ValidationError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2

    print()
    print(f"Paper road: {paper.path.length[0]:g} m straight, start at {float(paper.vehicle.speed[0]):g} m/s, "
          f"one obstacle per scenario")
    print("\n".join(_paper_table(kinds, paper_metrics)))
    print()
    vehicle_steps = args.scenarios * config.horizon
    active = int(metrics["steps"].sum())
    print(f"Random roads: {args.scenarios} scenarios (seed {args.seed})")
    run_seconds = wall - compile_seconds
    if compile_seconds > 0.0 and run_seconds > 0.0:
        print(f"  wall time {wall:.2f} s = {compile_seconds:.2f} s JIT compilation + {run_seconds:.2f} s run")
        rate = (f"{vehicle_steps / run_seconds:,.0f} vehicle-steps/s without compilation, "
                f"{vehicle_steps / wall:,.0f} with it")
    else:
        print(f"  wall time {wall:.2f} s (including JIT compilation)")
        rate = f"{vehicle_steps / wall:,.0f} vehicle-steps/s"
    print(f"  {vehicle_steps:,} vehicle-steps ({args.scenarios} scenarios x {config.horizon} steps, {active:,} of "
          f"them before the episodes ended): {rate}")
    print()
    print("\n".join(_random_table(metrics)))

    csv_path = folder / "metrics.csv"
    rows = _write_csv(csv_path, metrics)
    png_path = folder / "trajectories.png"
    plotting.demo_figure(paper, paper_episode, shown_scenarios, shown_episode, png_path, random_indices=shown)
    print()
    print(f"wrote {csv_path} ({rows} row{'s' if rows != 1 else ''}: one per random scenario, "
          f"{len(METRIC_NAMES)} metrics)")
    print(f"wrote {png_path} ({paper.count} paper-road panels, random roads {', '.join(f'#{i}' for i in shown)})")
    return 0


def _compare(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jaxavoid compare``; ``parser`` is its subparser."""
    from jaxavoid.experiments import compare

    folder = prepare_out(parser, args.out)
    start = time.perf_counter()
    try:
        comparison = compare.compare(args.scenarios, args.seed, horizon=args.horizon,
                                     latency_calls=args.latency_calls, latency_batch=args.latency_batch,
                                     progress=not args.no_progress)
    except ValidationError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    written = compare.write_comparison(comparison, folder)
    print(compare.report(comparison))
    print()
    for path in written.values():
        print(f"wrote {path}")
    print(f"jaxavoid compare: {time.perf_counter() - start:.1f} s in all")
    return 0
