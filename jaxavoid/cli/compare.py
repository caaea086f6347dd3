"""``jaxavoid compare``: the paper's comparison (:mod:`jaxavoid.experiments.compare`), printed, with its tables
and figures written to one folder."""

from __future__ import annotations

import argparse
import time

from jaxavoid.cli.options import add_random_road_options, integer_option, prepare_out, refuse
from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import compare
from jaxavoid.experiments.compare_report import report
from jaxavoid.model.params import Params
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
    parser.add_argument("--policy", metavar="FILE", default=None,
                        help="also compare a trained policy (jaxavoid train's policy.npz) as the method 'policy'")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=run_compare, command_parser=parser)


def run_compare(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jaxavoid compare``; ``parser`` is its subparser."""
    from jaxavoid.viz.comparison_figures import write_comparison_figures  # matplotlib only when figures are drawn

    folder = prepare_out(parser, args.out)
    start = time.perf_counter()
    try:
        params, methods = Params(), compare.COMPARED_METHODS
        if args.policy is not None:
            params, methods = Params(policy=load_policy(args.policy)), (*methods, "policy")
        comparison = compare.compare(args.scenarios, args.seed, params=params, horizon=args.horizon, methods=methods,
                                     latency_calls=args.latency_calls, latency_batch=args.latency_batch,
                                     progress=not args.no_progress)
    except ValidationError as error:
        return refuse(parser, error)
    written = compare.write_comparison(comparison, folder) | write_comparison_figures(comparison, folder)
    print(report(comparison))
    print()
    for path in written.values():
        print(f"wrote {path}")
    print(f"jaxavoid compare: {time.perf_counter() - start:.1f} s in all")
    return 0
