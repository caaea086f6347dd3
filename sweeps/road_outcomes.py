"""Outcomes of every planner on random roads with their carriageway's edges, and how many roads parked cars close.

    python sweeps/road_outcomes.py [--scenarios 4096] [--methods paper,apf,dwa,direct] [--horizon 400]

Prints, per method, the success / collision / off-road / timeout rates on ``random_road(key(0), S, road=True)``
with default parameters (``--horizon``: the episode's steps of Δt, SimConfig's 400 = 20 s by default; a longer one
shows how many timeouts are slow cars rather than stuck ones, as ``road_time_budget.py`` does for several limits
from one run), then the number of roads on which obstacles at rest leave no gap of the vehicle's width
(:func:`jaxavoid.model.road.closed_by_parked`; moving obstacles are not counted), and each method's outcomes on
the other roads. The closed roads stay in the first table's rates.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxavoid
from jaxavoid.model.metrics import OUTCOMES
from jaxavoid.model.road import closed_by_parked


def closed_roads(scenarios, vehicle_radius: float) -> np.ndarray:
    """(S,) bool: the roads that parked (valid, zero-velocity) obstacles close to the vehicle's disc."""
    obstacles = scenarios.obstacles
    static = obstacles.valid & (jnp.hypot(obstacles.velocity[..., 0], obstacles.velocity[..., 1]) == 0.0)
    return np.asarray(jax.vmap(closed_by_parked, in_axes=(0, 0, 0, 0, None))(
        scenarios.edges, obstacles.position, obstacles.radius, static, vehicle_radius))


def road_parser(description: str, scenarios: int, methods: str, horizon: int | None = None):
    """The road scripts' shared options, with these defaults: ``--scenarios S``, ``--methods a,b`` and
    ``--horizon H`` (steps; default SimConfig's). A script adds its own, then calls :func:`road_options`."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--scenarios", type=int, default=scenarios, help=f"random roads (default {scenarios})")
    parser.add_argument("--methods", default=methods, help="comma-separated planners")
    horizon = jaxavoid.SimConfig().horizon if horizon is None else horizon
    parser.add_argument("--horizon", type=int, default=horizon, help=f"episode steps (default {horizon})")
    return parser


def chosen_methods(parser, text: str, allow_none: bool = False) -> list[str]:
    """The planners of a comma-separated ``--methods`` value; unknown ones (or none, unless ``allow_none``) end
    the script with one line and exit 2 (argparse)."""
    chosen = [m.strip() for m in text.split(",") if m.strip()]
    unknown = sorted(set(chosen) - set(jaxavoid.planners.METHODS))
    if unknown or not (chosen or allow_none):
        parser.error(f"--methods must list known planners {list(jaxavoid.planners.METHODS)}, got {text!r}")
    return chosen


def road_options(parser, argv):
    """(args, methods): ``argv`` parsed, S ≥ 1, H ≥ 1 and known planners checked; a bad value ends the script
    with one line and exit 2 (argparse)."""
    args = parser.parse_args(argv)
    if args.scenarios < 1:
        parser.error(f"--scenarios must be >= 1, got {args.scenarios}")
    if args.horizon < 1:
        parser.error(f"--horizon must be >= 1, got {args.horizon}")
    return args, chosen_methods(parser, args.methods)


def road_arguments(argv, description: str, scenarios: int, methods: str) -> tuple[int, list[str], int]:
    """(S, methods, H) from :func:`road_parser`'s options alone."""
    args, chosen = road_options(road_parser(description, scenarios, methods), argv)
    return args.scenarios, chosen, args.horizon


def main(argv=None) -> int:
    count, methods, horizon = road_arguments(argv, __doc__.splitlines()[0], 4096, "paper,apf,dwa,direct")
    config = jaxavoid.SimConfig(horizon=horizon)
    roads = jaxavoid.random_road(jax.random.key(0), count, road=True)
    closed = closed_roads(roads, float(jaxavoid.Params().vehicle.radius))
    print(f"random_road(key(0), {count}, road=True), default parameters, {horizon} steps "
          f"({horizon * config.dt:g} s); rates in %")
    print(f"roads closed by parked cars to the vehicle's disc: {int(closed.sum())} of {count} "
          f"({100 * closed.mean():.1f} %)")
    print(f"{'method':>7} {'roads':>6} {'success':>8} {'collision':>10} {'off-road':>9} {'timeout':>8}")
    for method in methods:
        start = time.perf_counter()
        metrics = jaxavoid.evaluate(roads, jaxavoid.Params(), dataclasses.replace(config, method=method)).metrics
        outcomes = [np.asarray(getattr(metrics, name)) for name in OUTCOMES]
        for label, rows in (("all", np.ones_like(closed)), ("open", ~closed)):
            if rows.any():
                rates = " ".join(f"{100 * outcome[rows].mean():>{w}.1f}"
                                 for outcome, w in zip(outcomes, (8, 10, 9, 8), strict=True))
                print(f"{method:>7} {label:>6} {rates}", flush=True)
        print(f"{'':>7} ({time.perf_counter() - start:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
