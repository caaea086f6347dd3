"""The gradient-quality report of every estimator against hard central differences (road edges on).

    python sweeps/gradient_diagnose.py [--out DIR] [jaxavoid tune options]

The same as ``jaxavoid tune --diagnose``: the paper's eight default tuned parameters, pathwise, smoothed and
blended gradients on ``--minibatches`` (20) disjoint minibatches of ``--batch`` (256) roads of
``random_road(key(S), M·B, road=True)``, against central differences of the hard safety objective at ±10 % on
``random_road(key(S + 3), --fd-roads)`` (1,024), roads used for nothing else. Prints the sign-agreement table and
writes DIR/gradient_report.csv and gradient_report.png (default DIR: sweeps-gradient-out).
"""

from __future__ import annotations

import argparse
import sys

from jaxavoid.cli.tune import configure_parser, run_command


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="sweeps/gradient_diagnose.py", description=__doc__.split("\n\n")[0])
    configure_parser(parser)
    parser.set_defaults(out="sweeps-gradient-out", diagnose=True)
    return run_command(parser.parse_args(argv), parser)


if __name__ == "__main__":
    sys.exit(main())
