"""The knob check of every current suite: the paper's method at each difficulty level on all 1,024 scenes of the level.

    python sweeps/suite_difficulty.py [--out DIR] [--levels 1,2,3,4,5] [--roads 1024] [--methods paper] [--suites A,B]

For each suite and level, the success, collision, off-road and timeout rates with 95 % Wald intervals, and per suite
the knob check: success at the lowest level minus success at the highest, with its one-sided 95 % lower bound
(d − 1.645·SE, the levels' scenes independent); the knob works when the bound is above 0
(:func:`jaxavoid.experiments.suite_compare.knob_check`).

Writes to DIR (default ``sweeps-out/suite_difficulty``): ``difficulty_summary.csv``, ``difficulty_episodes.csv``,
``knob_check.csv`` and ``difficulty_levels.png`` (rates against level, one row per suite).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import suite_compare
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.suites import CURRENT, KEYS_PER_LEVEL, SUITES
from jaxavoid.viz import suite_plots


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="sweeps-out/suite_difficulty", help="output folder")
    parser.add_argument("--levels", default="1,2,3,4,5", help="comma-separated levels (default: all five)")
    parser.add_argument("--roads", type=int, default=KEYS_PER_LEVEL, help="scenes per level (default: 1024)")
    parser.add_argument("--methods", default="paper", help="comma-separated methods (default: paper)")
    parser.add_argument("--suites", default=",".join(CURRENT),
                        help=f"comma-separated suites (default: the current ones; all: {', '.join(SUITES)})")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    timings: dict[str, float] = {}
    try:
        levels = suite_compare.parse_levels(args.levels)
        names = args.suites.split(",")
        episodes = suite_compare.evaluate_suites(names, levels, tuple(args.methods.split(",")),
                                                 count=args.roads, timings=timings)
    except ValidationError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    summary = suite_compare.summarise(episodes)
    out = Path(args.out)
    suite_compare.write_suite_results(episodes, summary, out, "difficulty")
    print("\n".join(suite_compare.summary_lines(summary)))
    if len(levels) > 1:
        check = suite_compare.knob_check(summary)
        atomic_csv(check, out / "knob_check.csv")
        print()
        for row in check.itertuples():
            print(f"{row.suite:<12} success {row.rate_low:.3f} (level {row.level_low}, n = {row.n_low}) -> "
                  f"{row.rate_high:.3f} (level {row.level_high}, n = {row.n_high}): difference {row.difference:.3f}, "
                  f"one-sided 95 % lower bound {row.lower_bound_95:.3f} -> {'holds' if row.holds else 'FAILS'}")
    suite_plots.save(suite_plots.rates_by_level(summary), out / "difficulty_levels.png")
    print(f"\n{len(episodes)} episodes in {time.perf_counter() - start:.1f} s "
          f"({', '.join(f'{m}: {s:.1f} s' for m, s in timings.items())}); wrote {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
