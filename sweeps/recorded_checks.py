"""The recorded scenes' acceptance checks: no ego starts in overlap, every collision is a true rectangle overlap
(shapely on commonroad-io's occupancies), and jaxavoid's goal test agrees with ``GoalRegion.is_reached`` at every
step of the rollouts that reach a positional goal.

    python sweeps/recorded_checks.py ../shared/scenarios/commonroad [--methods paper,apf,dwa,direct]

Each file runs at its own dt (so every step is one of the file's) for 20 s, every method, default ``Params()`` or
with ``--sweep`` 24 parameter sets of the tracking law, or with ``--limits`` each scene once per given speed limit
(the goals' time windows are narrow: arriving too early passes the route's end, a miss).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import jaxavoid
from jaxavoid.model.params import stack_params
from jaxavoid.model.scene_rules import SceneLimits
from jaxavoid.recorded import checks
from jaxavoid.recorded.commonroad import expand_paths, read_many


def sweep_params(count: int = 8) -> jaxavoid.Params:
    """``count`` × 3 parameter sets: the tracking law's speed gain k_v from 0.3 to 3 /s and the guiding
    coefficient α in {0.005, 0.02, 0.08} /m, which set when the car arrives (goal windows are narrow)."""
    base = jaxavoid.Params()
    sets = [base.replace(**{"tracking.speed_gain": float(gain), "tracking.alpha": alpha})
            for gain in np.linspace(0.3, 3.0, count) for alpha in (0.005, 0.02, 0.08)]
    return stack_params(sets)


def with_limits(batch, infos, limits):
    """Each scene of ``batch`` once per speed limit of ``limits`` (m/s), as that scene's limit."""
    count = len(limits)
    repeated = jax.tree_util.tree_map(lambda leaf: jnp.repeat(leaf, count, axis=0), batch)
    speed = jnp.tile(jnp.asarray(limits, repeated.limits.speed_limit.dtype), len(infos))
    repeated = dataclasses.replace(repeated, limits=SceneLimits(speed_limit=speed))
    return repeated, [info for info in infos for _ in limits]


def check_method(batch, infos, method: str, dt: float, horizon: int, params=None) -> dict:
    config = jaxavoid.SimConfig(dt=dt, horizon=horizon, obstacle_capacity=batch.obstacles.capacity, method=method,
                                record=True)
    episode = jax.device_get(jaxavoid.evaluate(batch, params, config=config))
    metrics, vehicle = episode.metrics, episode.trajectory.vehicle
    sets = 1 if np.ndim(metrics.steps) == 1 else np.shape(metrics.steps)[0]
    found = {"collisions": 0, "true_overlaps": 0, "goal_rollouts": set(), "goal_count": 0, "goal_steps": 0,
             "goal_differ": 0, "start_overlap": int(np.sum(metrics.start_overlap))}

    def pick(leaf, p, row):
        leaf = np.asarray(leaf)
        return leaf[row] if np.ndim(metrics.steps) == 1 else leaf[p, row]

    for p in range(sets):
        for row, info in enumerate(infos):
            steps = int(pick(metrics.steps, p, row))
            last = steps - 1
            state = [pick(getattr(vehicle, name), p, row) for name in ("x", "y", "heading", "speed")]
            if pick(metrics.collision, p, row):
                hit = int(info.obstacle_ids[int(pick(metrics.collision_obstacle, p, row))])
                found["collisions"] += 1
                found["true_overlaps"] += checks.collision_is_overlap(info, hit, steps * dt, state[0][last],
                                                                      state[1][last], state[2][last])
            if pick(metrics.success, p, row) and info.goal == "position":
                times = np.arange(1, steps + 1) * dt
                goal = jax.tree_util.tree_map(lambda leaf: leaf[row], batch.goal)  # noqa: B023
                compared, differ = checks.goal_agreement(info, goal, times, *(s[:steps] for s in state))
                found["goal_rollouts"].add(info.scenario_id)
                found["goal_count"] += 1
                found["goal_steps"] += compared
                found["goal_differ"] += differ
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+")
    parser.add_argument("--methods", default="paper,apf,dwa,direct")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--sweep", action="store_true", help="24 parameter sets (sweep_params) instead of Params()")
    parser.add_argument("--limits", default="", help="comma-separated speed limits, m/s: each scene run once with "
                        "each as its limit instead of the map's (arrival times against the goals' windows)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    files = expand_paths(args.paths)
    _, infos = read_many(files, dt=0.1)
    by_dt: dict[float, list] = {}
    for file, info in zip(files, infos, strict=True):
        by_dt.setdefault(info.file_dt, []).append(file)
    for file_dt, members in by_dt.items():
        batch, member_infos = read_many(members, dt=file_dt)
        if args.limits:
            batch, member_infos = with_limits(batch, member_infos, [float(v) for v in args.limits.split(",")])
        overlaps = {info.scenario_id: checks.start_overlaps(info) for info in member_infos}
        print(f"dt {file_dt:g} s: {[info.scenario_id for info in member_infos]}; ego rectangle overlapping at the "
              f"start (shapely): {overlaps}")
        for method in args.methods.split(","):
            found = check_method(batch, member_infos, method, file_dt, round(args.seconds / file_dt),
                                 sweep_params() if args.sweep else None)
            print(f"  {method:7s} start overlaps {found['start_overlap']}, collisions {found['collisions']} "
                  f"(true rectangle overlaps {found['true_overlaps']}), positional goals reached in "
                  f"{found['goal_count']} rollouts of {sorted(found['goal_rollouts'])}: {found['goal_steps']} steps "
                  f"compared with is_reached, {found['goal_differ']} differ", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
