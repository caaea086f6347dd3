"""The three planners on the same random roads and on the paper's road, default parameters, one run.

    python sweeps/methods_table.py [--scenarios 1024] [--seed 0]

Prints, per method: outcome rates, mean time to goal, mean path length of the successes, median minimum clearance,
mean steering reversals and manoeuvres without threat, the paper road's 9 cases (parked car, slower car, crossing
pedestrian at 30/20/10 m), and vehicle-steps per second of the batch (after compilation). The confidence intervals
and response tests of the full comparison belong to ``jaxavoid compare`` (not written yet).
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import jaxavoid


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=1024)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.scenarios < 1:
        parser.error("--scenarios must be >= 1")
    roads = jaxavoid.random_road(jax.random.key(args.seed), args.scenarios)
    kinds = jaxavoid.scenarios.OBSTACLE_KINDS
    paper = jaxavoid.concatenate_scenarios([jaxavoid.paper_road(kind=kind) for kind in kinds])
    print(f"{args.scenarios} random roads (seed {args.seed}), default Params(), 400 steps; JAX devices: "
          f"{len(jax.devices())}")
    for method in jaxavoid.params.METHODS:
        config = jaxavoid.SimConfig(method=method)
        jax.block_until_ready(jaxavoid.evaluate(roads, jaxavoid.Params(), config))
        start = time.perf_counter()
        metrics = jax.block_until_ready(jaxavoid.evaluate(roads, jaxavoid.Params(), config).metrics)
        elapsed = time.perf_counter() - start
        on_paper = jaxavoid.evaluate(paper, jaxavoid.Params(), config).metrics
        m = {name: np.asarray(value, float) for name, value in vars(metrics).items()}
        success = m["success"] > 0
        print(f"{method:>6}: success {m['success'].mean():.1%}  collision {m['collision'].mean():.1%}  "
              f"timeout {m['timeout'].mean():.1%}  time to goal {np.nanmean(m['time_to_goal']):.2f} s  "
              f"path {m['path_length'][success].mean():.1f} m  median min clearance "
              f"{np.median(m['min_clearance']):.2f} m  reversals {m['steering_reversals'].mean():.2f}  "
              f"no-threat manoeuvres {m['maneuvers_without_threat'].mean():.2f}  | paper road: "
              f"{int(np.sum(on_paper.success))}/9 succeed, {int(np.sum(on_paper.collision))} collide  | "
              f"{args.scenarios * config.horizon / elapsed:.3g} vehicle-steps/s")


if __name__ == "__main__":
    main()
