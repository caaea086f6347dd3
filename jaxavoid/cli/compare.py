"""``jaxavoid compare``: the paper's comparison (:mod:`jaxavoid.experiments.compare`), printed, with its tables
and figures written to one folder; with ``--commonroad PATH...`` every method on recorded CommonRoad scenarios
instead (:mod:`jaxavoid.experiments.recorded_compare`), and ``--solutions DIR`` their CommonRoad solution files; with
``--suite NAME [--levels 1,3,5]`` every method on a named suite against its difficulty level, and with ``--suites
[--level L]`` the leaderboard of every method over every suite (:mod:`jaxavoid.experiments.suite_compare`)."""

from __future__ import annotations

import argparse
import time
import warnings

from jaxavoid.cli.options import add_random_road_options, integer_option, positive_float, prepare_out, refuse
from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import compare
from jaxavoid.experiments.compare_report import report
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.planners import PLANNERS
from jaxavoid.rl.policy_file import load_policy


def add_compare_command(commands) -> None:
    """Register ``jaxavoid compare [--out DIR] [--scenarios N] [--seed S] [--horizon H] [--latency-calls C] ...``."""
    others = [PLANNERS[name].description for name in compare.COMPARED_METHODS if name != "paper"]
    parser = commands.add_parser(
        "compare", help=f"the paper's method against {', '.join(others)}: response and path tests, statistics "
                        "with CIs",
        description=f"Compare the paper's method with the reference planners ({', '.join(others)}) on the response "
                    "tests (obstacles at 30/20/10 m), three path tests and N random roads; print the tables and "
                    "write DIR/summary.csv, per_scenario.parquet, differences.csv, response.csv, path_tests.csv, "
                    "response.png and paths.png.")
    parser.add_argument("--out", metavar="DIR", default="compare-out",
                        help="folder for the tables and figures, created if missing (default: compare-out)")
    add_random_road_options(parser, 4096)
    parser.add_argument("--latency-calls", metavar="C", type=integer_option(1), default=200,
                        help="timed single-vehicle decisions per response scenario, >= 1 (default: 200)")
    parser.add_argument("--latency-batch", metavar="B", type=integer_option(1), default=4096,
                        help="vehicles of the amortised-latency batch, >= 1 (default: 4096)")
    parser.add_argument("--road", action="store_true",
                        help="random roads with their carriageway's edges (leaving the road is an outcome)")
    parser.add_argument("--policy", metavar="FILE", default=None,
                        help="also compare a trained policy (jaxavoid train's policy.npz) as the method 'policy'")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    recorded = parser.add_argument_group("recorded traffic (needs pip install 'jaxavoid[commonroad]')")
    recorded.add_argument("--commonroad", metavar="PATH", nargs="+",
                          help="CommonRoad XML files or folders of them: run every method on each (one batch) "
                               "instead of the synthetic comparison; writes DIR/per_scenario.parquet and "
                               "DIR/recorded_<id>.png")
    recorded.add_argument("--solutions", metavar="SOLUTIONS_DIR",
                          help="with --commonroad: write each method's ego trajectory as a CommonRoad solution "
                               "file (KS model, BMW 320i) into SOLUTIONS_DIR/METHOD/")
    recorded.add_argument("--dt", metavar="DT", type=positive_float, default=SimConfig().dt,
                          help=f"with --commonroad: the simulation step the recordings are resampled to, s "
                               f"(default: {SimConfig().dt:g})")
    suites = parser.add_argument_group("named suites (jaxavoid.suite)")
    suites.add_argument("--suite", metavar="NAME", default=None,
                        help="every method on the suite NAME (narrow-v2, ...) at each of --levels; writes "
                             "DIR/suite_summary.csv, suite_episodes.csv and suite_levels.png")
    suites.add_argument("--levels", metavar="L,L,...", default="1,2,3,4,5",
                        help="with --suite: comma-separated difficulty levels in [1, 5] (default: all)")
    suites.add_argument("--suites", action="store_true",
                        help="the leaderboard: every method over every suite at --level; writes "
                             "DIR/leaderboard_summary.csv, leaderboard.csv and leaderboard.png")
    suites.add_argument("--level", metavar="L", type=integer_option(1, 5), default=3,
                        help="with --suites: the difficulty level, in [1, 5] (default: 3)")
    suites.add_argument("--suite-roads", metavar="N", type=integer_option(1, 1024), default=None,
                        help="scenes per suite and level, the first N of its 1,024 keys (default: 1024 with "
                             "--suite, 128 with --suites)")
    parser.set_defaults(handler=run_compare, command_parser=parser)


def run_compare(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jaxavoid compare``; ``parser`` is its subparser."""
    from jaxavoid.viz.comparison_figures import write_comparison_figures  # matplotlib only when figures are drawn

    if args.commonroad is None and args.solutions is not None:
        parser.error("argument --solutions: needs --commonroad")
    folder = prepare_out(parser, args.out)
    start = time.perf_counter()
    if args.commonroad is not None:
        return run_recorded(args, parser, folder, start)
    if args.suite is not None or args.suites:
        from jaxavoid.cli.suite_compare import run_suites

        return run_suites(args, parser, folder, start)
    try:
        params, methods = Params(), compare.COMPARED_METHODS
        if args.policy is not None:
            params, methods = Params(policy=load_policy(args.policy)), (*methods, "policy")
        comparison = compare.compare(args.scenarios, args.seed, params=params, horizon=args.horizon, methods=methods,
                                     latency_calls=args.latency_calls, latency_batch=args.latency_batch,
                                     progress=not args.no_progress, road=args.road)
    except ValidationError as error:
        return refuse(parser, error)
    written = compare.write_comparison(comparison, folder) | write_comparison_figures(comparison, folder)
    print(report(comparison))
    print()
    for path in written.values():
        print(f"wrote {path}")
    print(f"jaxavoid compare: {time.perf_counter() - start:.1f} s in all")
    return 0


def run_recorded(args: argparse.Namespace, parser: argparse.ArgumentParser, folder, start: float) -> int:
    """``jaxavoid compare --commonroad PATH... [--solutions DIR]``."""
    from jaxavoid.experiments import recorded_compare
    from jaxavoid.viz.recorded_figures import write_recorded_figures

    try:
        with warnings.catch_warnings(record=True) as caught:  # the loader's notes, one line each
            warnings.simplefilter("always", UserWarning)
            comparison = recorded_compare.compare_recorded(args.commonroad, dt=args.dt, horizon=args.horizon)
    except (ValidationError, ImportError) as error:
        return refuse(parser, error)
    for note in dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, UserWarning)):
        print(f"note: {note}")
    written = recorded_compare.write_recorded(comparison, folder) | write_recorded_figures(comparison, folder)
    print(recorded_compare.recorded_report(comparison))
    print()
    for path in written.values():
        print(f"wrote {path}")
    if args.solutions is not None:
        solutions = recorded_compare.write_solutions(comparison, prepare_out(parser, args.solutions))
        print(f"wrote {len(solutions)} solution files into {args.solutions}")
    print(f"jaxavoid compare --commonroad: {time.perf_counter() - start:.1f} s in all")
    return 0
