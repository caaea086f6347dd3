"""``jaxavoid compare --suite NAME [--levels 1,3,5]`` and ``jaxavoid compare --suites [--level L]``: every method
on the named suites (:mod:`jaxavoid.experiments.suite_compare`), printed, with the tables and a figure written."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from jaxavoid.cli.options import refuse
from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import suite_compare
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.model.params import Params
from jaxavoid.planners import METHODS
from jaxavoid.rl.policy_file import load_policy
from jaxavoid.suites import CURRENT, KEYS_PER_LEVEL, get_suite


def run_suites(args: argparse.Namespace, parser: argparse.ArgumentParser, folder: Path, start: float) -> int:
    """The suite comparison (``--suite``) or the leaderboard (``--suites``) into ``folder``."""
    from jaxavoid.viz import suite_plots  # matplotlib only when figures are drawn

    if args.suite is not None and args.suites:
        parser.error("argument --suites: not allowed with --suite")
    try:
        params, methods = Params(), METHODS
        if args.policy is not None:
            params, methods = Params(policy=load_policy(args.policy)), (*METHODS, "policy")
        if args.suites:
            names, levels, prefix = list(CURRENT), (args.level,), "leaderboard"
            count = args.suite_roads or suite_compare.LEADERBOARD_ROADS
        else:
            names, levels, prefix = [args.suite], suite_compare.parse_levels(args.levels), "suite"
            successor = get_suite(args.suite).superseded_by
            if successor:
                print(f"note: {args.suite} is superseded by {successor} (jaxavoid.suites.registry)", file=sys.stderr)
            count = args.suite_roads or KEYS_PER_LEVEL
        timings: dict[str, float] = {}
        episodes = suite_compare.evaluate_suites(names, levels, methods, count=count, params=params,
                                                 timings=timings)
    except ValidationError as error:
        return refuse(parser, error)
    summary = suite_compare.summarise(episodes)
    written = suite_compare.write_suite_results(episodes, summary, folder, prefix)
    print("\n".join(suite_compare.summary_lines(summary)))
    if args.suites:
        board = suite_compare.leaderboard(summary)
        written["leaderboard"] = atomic_csv(board.reset_index(), folder / "leaderboard.csv")
        print(f"\nsuccess rate, level {args.level}, {count} scenes per suite:\n{board.round(3).to_string()}")
        figure = suite_plots.leaderboard_figure(summary)
    else:
        if len(levels) > 1:
            check = suite_compare.knob_check(summary)
            print("\n" + "\n".join(
                f"knob check ({row.suite}, paper): success {row.rate_low:.3f} at level {row.level_low}, "
                f"{row.rate_high:.3f} at level {row.level_high}; difference {row.difference:.3f}, one-sided 95 % "
                f"lower bound {row.lower_bound_95:.3f}: {'holds' if row.holds else 'does not hold'}"
                for row in check.itertuples()))
        figure = suite_plots.rates_by_level(summary)
    written["figure"] = suite_plots.save(figure, folder / f"{prefix}_levels.png" if not args.suites
                                         else folder / "leaderboard.png")
    print()
    for method, seconds in timings.items():
        print(f"{method}: {seconds:.1f} s")
    for path in written.values():
        print(f"wrote {path}")
    print(f"jaxavoid compare --{'suites' if args.suites else 'suite'}: {time.perf_counter() - start:.1f} s in all")
    return 0
