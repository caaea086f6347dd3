"""Gradient-based tuning of the paper's planner, with a held-out before/after table.

    python sweeps/tune.py [--out DIR] [jaxavoid tune options]

Trains on ``random_road(key(S), 1024)`` through the relaxed rollout, keeps the best parameters by the hard planner on
``random_road(key(S + 1), 1024)`` (validation), and reports hard metrics before and after on
``random_road(key(S + 2), 1024)`` (held out: used for nothing else), with 95 % intervals and the paired difference
of the objective. Writes DIR/tuned_params.json (``jaxavoid.Params.from_json``), learning_curves.png,
before_after.csv and history.csv; the options are those of ``jaxavoid tune`` (defaults: ``sweeps-tune-out``, the
paper's planner, the safety objective).

    python sweeps/tune.py --gradient-cost [--batch N] [--horizon H]

instead times one ``value_and_grad`` of the relaxed objective against its forward pass and against the hard
``evaluate`` (random_road(key(0), N), 8 obstacle rows, both CPU devices), per vehicle-step (the target is ≤ 5×).
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

import jaxavoid as ja
from jaxavoid.objectives import Objective, relaxed_objective
from jaxavoid.tuning import configure_parser, run_command


def gradient_cost(batch: int, horizon: int, repeats: int = 2) -> None:
    """Print the seconds per vehicle-step of the hard forward pass, the relaxed forward pass and value_and_grad."""
    devices = jax.devices()
    scenarios = ja.random_road(jax.random.key(0), batch)
    if len(devices) > 1 and batch % len(devices) == 0:
        mesh = jax.sharding.Mesh(np.asarray(devices), ("scenarios",))
        scenarios = jax.device_put(scenarios, NamedSharding(mesh, PartitionSpec("scenarios")))
    config = ja.SimConfig(horizon=horizon)
    relaxed = config.replace(planner_mode="relaxed")
    objective = Objective("safety")
    params = ja.Params()
    functions = {
        "hard forward (evaluate)": lambda: ja.evaluate(scenarios, params, config).metrics.episode_return,
        "relaxed forward": jax.jit(lambda p: relaxed_objective(scenarios, p, relaxed, objective)),
        "relaxed value_and_grad": jax.jit(jax.value_and_grad(lambda p: relaxed_objective(scenarios, p, relaxed,
                                                                                          objective))),
    }
    steps = batch * horizon
    seconds = {}
    for name, function in functions.items():
        call = function if name.startswith("hard") else (lambda f=function: f(params))
        jax.block_until_ready(call())  # compile
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(call())
            times.append(time.perf_counter() - start)
        seconds[name] = min(times)
        print(f"{name:24s} {seconds[name]:8.2f} s  {seconds[name] / steps * 1e6:8.3f} µs per vehicle-step")
    ratio = seconds["relaxed value_and_grad"] / seconds["relaxed forward"]
    print(f"value_and_grad / relaxed forward = {ratio:.1f}x; / hard forward = "
          f"{seconds['relaxed value_and_grad'] / seconds['hard forward (evaluate)']:.1f}x "
          f"({batch} scenarios x {horizon} steps, {len(devices)} device(s) {devices[0].platform})")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="sweeps/tune.py", description=__doc__.split("\n\n")[0])
    configure_parser(parser)
    parser.add_argument("--gradient-cost", action="store_true",
                        help="only time value_and_grad against the forward pass (--batch scenarios, --horizon)")
    parser.set_defaults(out="sweeps-tune-out")
    args = parser.parse_args(argv)
    if args.gradient_cost:
        gradient_cost(args.batch, args.horizon)
        return 0
    return run_command(args, parser)


if __name__ == "__main__":
    sys.exit(main())
