"""Gradient-based tuning of the paper's planner, with a held-out before/after table.

    python sweeps/tune.py [--out DIR] [jaxavoid tune options]

Trains on ``random_road(key(S), 1024)`` through the relaxed rollout, keeps the best parameters by the hard planner on
``random_road(key(S + 1), 1024)`` (validation), and reports hard metrics before and after on
``random_road(key(S + 2), 1024)`` (held out: used for nothing else), with 95 % intervals and the paired difference
of the objective. Writes DIR/tuned_params.json (``jaxavoid.Params.from_json``), learning_curves.png,
before_after.csv and history.csv; the options are those of ``jaxavoid tune`` (defaults: ``sweeps-tune-out``, the
paper's planner, the safety objective).

    python sweeps/tune.py --gradient-cost [--batch N] [--horizon H]

    python sweeps/tune.py --baseline [options]

the acceptance comparison: first the margin-only baseline (``planner.safety_margin`` with the pathwise gradient, the
earlier default), then the run of the given options (default: the eight names with the default estimator), back to
back on the same roads (edges on unless --no-road); prints both before/after tables and the paired held-out
difference of the hard objective, new − baseline, with its 95 % interval; writes DIR/baseline/ and DIR/.

``--gradient-cost`` instead times one ``value_and_grad`` of the relaxed objective against its forward pass and
against the hard ``evaluate`` (random_road(key(0), N), 8 obstacle rows, both CPU devices), per vehicle-step (the
target is ≤ 5×).
"""

from __future__ import annotations

import argparse
import sys

import jax

import jaxavoid as ja
from jaxavoid.cli.tune import configure_parser, resolve_batch, run_command
from jaxavoid.experiments.tuning import gradient_cost
from jaxavoid.experiments.tuning_report import before_after


def print_gradient_cost(batch: int, horizon: int) -> None:
    """Print the µs per vehicle-step of the hard forward pass, the relaxed forward pass and value_and_grad."""
    scenarios = ja.random_road(jax.random.key(0), batch)
    cost = gradient_cost(scenarios, ja.Params(), ja.SimConfig(horizon=horizon))
    for name in ("hard_forward", "relaxed_forward", "relaxed_value_and_grad"):
        print(f"{name:24s} {cost[name] * cost['vehicle_steps']:8.2f} s  {cost[name] * 1e6:8.3f} µs per vehicle-step")
    devices = jax.devices()
    print(f"value_and_grad / relaxed forward = {cost['relaxed_value_and_grad'] / cost['relaxed_forward']:.1f}x; "
          f"/ hard forward = {cost['relaxed_value_and_grad'] / cost['hard_forward']:.1f}x "
          f"({batch} scenarios x {horizon} steps, {len(devices)} device(s) {devices[0].platform})")


def baseline_comparison(args, parser) -> int:
    """The margin-only pathwise baseline, then the requested run, on the same roads; the paired held-out
    difference of the two tuned parameter sets."""
    import copy
    import pathlib

    out = pathlib.Path(args.out)
    baseline = copy.copy(args)
    baseline.params, baseline.estimator, baseline.out = ("planner.safety_margin",), "pathwise", str(out / "baseline")
    print("=== baseline: planner.safety_margin, pathwise ===")
    run_command(baseline, parser)
    print("\n=== new run ===")
    run_command(args, parser)
    old = ja.Params.from_json(out / "baseline" / "tuned_params.json")
    new = ja.Params.from_json(out / "tuned_params.json")
    heldout = ja.random_road(jax.random.key(args.seed + 2), args.heldout, road=args.road)
    row = before_after(heldout, old, new, ja.SimConfig(horizon=args.horizon, method=args.method), args.objective)[0]
    print(f"\nheld-out hard objective, new − baseline (paired, 95 %, {args.heldout} roads): "
          f"{row['difference_mean']:+.4f} [{row['difference_low']:+.4f}, {row['difference_high']:+.4f}]; baseline "
          f"{row['before_mean']:.4f}, new {row['after_mean']:.4f}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="sweeps/tune.py", description=__doc__.split("\n\n")[0])
    configure_parser(parser)
    parser.add_argument("--gradient-cost", action="store_true",
                        help="only time value_and_grad against the forward pass (--batch scenarios, --horizon)")
    parser.add_argument("--baseline", action="store_true",
                        help="first the margin-only pathwise baseline, then this run; the paired held-out difference")
    parser.set_defaults(out="sweeps-tune-out")
    args = parser.parse_args(argv)
    if args.baseline:
        return baseline_comparison(args, parser)
    if args.gradient_cost:
        print_gradient_cost(resolve_batch(args), args.horizon)
        return 0
    return run_command(args, parser)


if __name__ == "__main__":
    sys.exit(main())
