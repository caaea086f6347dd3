"""Throughput of a mixed batch: the recorded scenes grouped by size plus random roads, evaluated in one call
(:func:`jaxavoid.sim.groups.evaluate_groups`) against the same groups evaluated one by one.

    python sweeps/recorded_throughput.py ../shared/scenarios/commonroad [--roads 1024] [--method paper]

Figures are total vehicle-steps (scenarios × horizon) over total wall time, every shape compiled beforehand, one
run each; the ratio of the two is the figure to read (target: >= 70 %). Also printed: the recorded scenes padded
into one batch, the padding that grouping avoids.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import jax

import jaxavoid
from jaxavoid.recorded.commonroad import expand_paths, read_many
from jaxavoid.sim.groups import evaluate_groups


def _timed(function) -> float:
    start = time.perf_counter()
    jax.block_until_ready(function())
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+")
    parser.add_argument("--roads", type=int, default=1024)
    parser.add_argument("--method", default="paper")
    parser.add_argument("--horizon", type=int, default=400)
    parser.add_argument("--dt", type=float, default=0.05)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    files = expand_paths(args.paths)
    groups = read_many(files, dt=args.dt, group=True)
    roads = jaxavoid.random_road(jax.random.key(0), args.roads)
    count = len(files)
    pairs = [(roads, tuple(range(count, count + args.roads)))] + list(zip(groups.batches, groups.positions,
                                                                         strict=True))
    config = jaxavoid.SimConfig(dt=args.dt, horizon=args.horizon, method=args.method)

    def one(batch):
        return jaxavoid.evaluate(batch, config=config.replace(obstacle_capacity=batch.obstacles.capacity)).metrics

    padded, _ = read_many(files, dt=args.dt)
    for batch, _ in pairs:  # compile every shape first
        one(batch)
    one(padded)
    evaluate_groups(pairs, config=config)
    steps = (count + args.roads) * args.horizon
    separate = sum(_timed(lambda batch=batch: one(batch)) for batch, _ in pairs)
    together = _timed(lambda: evaluate_groups(pairs, config=config))
    grouped_recorded = sum(_timed(lambda batch=batch: one(batch)) for batch, _ in pairs[1:])
    padded_time = _timed(lambda: one(padded))
    print(f"{args.method}, {count} recorded scenes in {len(groups)} groups (disc rows "
          f"{[b.obstacles.capacity for b in groups.batches]}) + {args.roads} random roads, {args.horizon} steps, "
          f"{jax.device_count()} {jax.devices()[0].platform} device(s)")
    print(f"  groups one by one:        {steps / separate:.3e} vehicle-steps/s ({separate:.2f} s)")
    print(f"  one evaluate_groups call: {steps / together:.3e} vehicle-steps/s ({together:.2f} s)")
    print(f"  ratio: {separate / together:.1%} (target >= 70 %)")
    recorded_steps = count * args.horizon
    print(f"  recorded scenes alone: grouped {recorded_steps / grouped_recorded:.3e}, padded into one batch of "
          f"{padded.obstacles.capacity} rows {recorded_steps / padded_time:.3e} vehicle-steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
