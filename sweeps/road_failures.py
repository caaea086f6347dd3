"""Why episodes fail on roads: each planner's collisions by what it hit and the lane it was in, and its timeouts by
what stood ahead when the time ran out.

    python sweeps/road_failures.py [--scenarios 1024] [--methods paper,apf,dwa] [--horizon 400]

On ``random_road(key(0), S, road=True)`` with default parameters, trajectories recorded. Obstacles are told apart as
the generator makes them (:func:`jaxavoid.random_road`): at rest, *parked*; a radius below 0.7 m, *crossing* (the
pedestrians and cyclists are 0.3–0.6 m, the cars 0.8–1.2 m); otherwise a car, *oncoming* when its velocity points
against the road's direction where it starts, else *same* direction. The car is in its *own* lane when its centre is
less than ``planner.lane_width`` from the right edge, else in the *oncoming* one.

- **Collisions**, by (the kind of ``collision_obstacle``, the car's lane at its last step).
- **Timeouts**, by the nearest valid obstacle ahead at the end (along the road, its centre within the carriageway's
  width of the car sideways): its kind, the car's lane, and whether the car was stopped (below 0.3 m/s).
- **Margin-closed parked cars**: a parked car beside which the vehicle's disc fits (its larger room to an edge is
  at least the corridor 2·r_v + ``edge_margin``) but which the paper's closed-road rule closes (less than the
  corridor plus ``safety_margin`` plus ``passage_slack``): counted over all roads, and among the timeouts stopped
  behind a parked car.
"""

from __future__ import annotations

import collections
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxavoid
from jaxavoid.model.metrics import OUTCOMES
from jaxavoid.model.road import obstacle_room, road_heading, side_edge_distances

CROSSING_RADIUS = 0.7  # m: between the generator's pedestrians and cyclists (≤ 0.6) and its cars (≥ 0.8)
STOPPED = 0.3  # m/s


def at_rest(obstacles) -> np.ndarray:
    """(S, N) bool: rows whose initial velocity is zero (the generator's parked cars, and padding rows)."""
    return np.all(np.asarray(obstacles.velocity) == 0.0, axis=-1)


def obstacle_kinds(roads) -> np.ndarray:
    """(S, N) str: parked, crossing, oncoming or same, from each row's initial velocity and radius."""
    obstacles = roads.obstacles
    heading = jax.vmap(jax.vmap(road_heading, in_axes=(None, 0, None)), in_axes=(0, 0, None))(
        roads.edges, obstacles.position, 0.0)
    along = np.asarray(jnp.cos(heading) * obstacles.velocity[..., 0] + jnp.sin(heading) * obstacles.velocity[..., 1])
    return np.where(at_rest(obstacles), "parked", np.where(np.asarray(obstacles.radius) < CROSSING_RADIUS, "crossing",
                                                            np.where(along < 0.0, "oncoming", "same")))


def margin_closed(roads, params) -> np.ndarray:
    """(S, N) bool: parked rows that the vehicle's disc can pass but the closed-road rule closes (module doc)."""
    planner, vehicle = params.planner, params.vehicle
    rooms = np.asarray(jax.vmap(obstacle_room)(roads.edges, roads.obstacles.position, roads.obstacles.radius))
    larger = rooms.max(axis=-1)
    corridor = 2.0 * float(vehicle.radius) + float(planner.edge_margin)
    needed = corridor + float(planner.safety_margin) + float(planner.passage_slack)
    parked = np.asarray(roads.obstacles.valid) & at_rest(roads.obstacles)
    return parked & (larger >= corridor) & (larger < needed)


def lanes(roads, points, width: float) -> np.ndarray:
    """(S,) str own / oncoming of the car's centre ``points`` (S, 2), one per road."""
    right = np.asarray(jax.vmap(lambda e, p: side_edge_distances(e, p)[1])(roads.edges, points))
    return np.where(right < width, "own", "oncoming")


def table(title: str, counts: collections.Counter, total: int) -> None:
    print(f"  {title} ({sum(counts.values())} of {total} episodes)")
    for key, count in counts.most_common():
        label = " / ".join(key) if isinstance(key, tuple) else key
        print(f"    {label:<40} {count:>6} {100 * count / total:>6.1f} %")


def main(argv=None) -> int:
    from road_outcomes import road_arguments  # the sibling script, on sys.path when this one runs as a script

    count, methods, horizon = road_arguments(argv, __doc__.splitlines()[0], 1024, "paper,apf,dwa")
    params = jaxavoid.Params()
    roads = jaxavoid.random_road(jax.random.key(0), count, road=True)
    kinds = obstacle_kinds(roads)
    closed = margin_closed(roads, params)
    valid = np.asarray(roads.obstacles.valid)
    width = float(params.planner.lane_width)
    print(f"random_road(key(0), {count}, road=True), default parameters, {horizon} steps")
    print(f"roads with a margin-closed parked car: {int(closed.any(axis=1).sum())} "
          f"({100 * closed.any(axis=1).mean():.1f} %)")
    for method in methods:
        start = time.perf_counter()
        episode = jaxavoid.evaluate(roads, params, jaxavoid.SimConfig(method=method, record=True,
                                                                        horizon=horizon))
        metrics, trajectory = episode.metrics, episode.trajectory
        last = np.asarray(metrics.steps) - 1
        rows = np.arange(count)  # each episode's values at its last step: (S,) after [rows, last]
        x, y = np.asarray(trajectory.vehicle.x)[rows, last], np.asarray(trajectory.vehicle.y)[rows, last]
        speed = np.asarray(trajectory.vehicle.speed)[rows, last]
        lane = lanes(roads, np.stack([x, y], axis=-1), width)
        outcomes = {name: np.asarray(getattr(metrics, name)) for name in OUTCOMES}
        print(f"\n{method}: " + ", ".join(f"{name} {100 * value.mean():.1f} %" for name, value in outcomes.items())
              + f" ({time.perf_counter() - start:.0f} s)")
        hit = np.asarray(metrics.collision_obstacle)
        collisions = collections.Counter(
            (kinds[i, hit[i]], lane[i]) for i in np.flatnonzero(outcomes["collision"]))
        table("collisions: kind hit / car's lane", collisions, count)
        positions = np.asarray(trajectory.obstacle_position)[rows, last]  # (S, N, 2) at each episode's last step
        heading = np.asarray(trajectory.vehicle.heading)[rows, last]
        ahead_counts, behind_margin = collections.Counter(), 0
        for i in np.flatnonzero(outcomes["timeout"]):
            offset = positions[i] - np.array([x[i], y[i]])
            along = offset @ np.array([np.cos(heading[i]), np.sin(heading[i])])
            side = offset @ np.array([-np.sin(heading[i]), np.cos(heading[i])])
            ahead = valid[i] & (along > 0.0) & (np.abs(side) < 2.0 * width)
            if not ahead.any():
                ahead_counts[("nothing ahead",)] += 1
                continue
            j = int(np.flatnonzero(ahead)[np.argmin(np.hypot(along, side)[ahead])])
            stopped = speed[i] < STOPPED
            ahead_counts[(kinds[i, j], lane[i], "stopped" if stopped else "moving")] += 1
            behind_margin += bool(stopped and closed[i, j])
        table("timeouts: nearest ahead / car's lane / stopped", ahead_counts, count)
        print(f"  timeouts stopped behind a margin-closed parked car: {behind_margin} "
              f"({100 * behind_margin / count:.1f} % of episodes)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
