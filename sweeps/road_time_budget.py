"""How the planners' outcomes on roads depend on the episode's time limit: each planner run once at the longest
limit, the outcomes under every shorter one read from that run.

    python sweeps/road_time_budget.py [--scenarios 4096] [--methods paper,apf,dwa] [--horizon 800]
        [--limits 10,15,20,25,30,40] [--plot FILE] [--stops]

On ``random_road(key(0), S, road=True)`` with default parameters. Nothing in the closed loop reads its horizon
beyond the length of its scan, so an episode's first L steps are the same under every horizon H ≥ L. Under a limit
of L steps an episode therefore ends as it ends under H when it ends within L steps (success, collision or off the
road at its ``steps`` ≤ L), and times out otherwise (:func:`outcomes_within`; ``tests/test_road_failures.py``
checks it against a run at the shorter horizon). The default limit is ``SimConfig().horizon`` = 400 steps of
0.05 s, 20 s, on a 150 m road that the car drives in about 14.4 s at its cruise speed: a planner that waits loses
its episode after 5–6 s of waiting, whether or not it would have finished.

Prints, per method and limit (seconds), success / collision / off-road / timeout in %, and with ``--plot FILE``
draws success and timeouts against the limit. ``--stops`` records the trajectories and says where the episodes
that succeed only after the default limit lost their time (:func:`stop_context`).
"""

from __future__ import annotations

import dataclasses
import sys
import time

import jax
import numpy as np
from road_outcomes import road_options, road_parser  # the sibling script (sweeps/ on sys.path)

import jaxavoid
from jaxavoid.model.metrics import OUTCOMES


def outcomes_within(metrics, limit: int) -> dict[str, np.ndarray]:
    """The four outcomes (S,) bool of episodes cut at ``limit`` steps, from ``metrics`` of a run whose horizon is
    at least ``limit``: an episode that ended within ``limit`` steps keeps its outcome, every other one times
    out."""
    steps = np.asarray(metrics.steps)
    ended = {name: np.asarray(getattr(metrics, name)) & (steps <= limit) for name in OUTCOMES[:3]}
    ended["timeout"] = ~(ended["success"] | ended["collision"] | ended["off_road"])
    return ended


def stop_context(episode, roads, limit: int, dt: float) -> str:
    """Where the episodes that succeed, but only after ``limit`` steps, stood still: their mean time below 1 m/s,
    and the share of it with a parked car (at rest) 0–25 m ahead and an oncoming car (moving against the x axis,
    the random roads' direction) within 100 m. Distances are taken along x, as the random roads run along it."""
    metrics, trajectory = episode.metrics, episode.trajectory
    late = np.asarray(metrics.success) & (np.asarray(metrics.steps) > limit)
    if not late.any():
        return "no episode succeeds after the default limit"
    alive = ~np.asarray(trajectory.done)[late]
    stopped = (np.asarray(trajectory.vehicle.speed)[late] < 1.0) & alive  # (L, T)
    x = np.asarray(trajectory.vehicle.x)[late][..., None]
    y = np.asarray(trajectory.vehicle.y)[late][..., None]
    obstacles = np.asarray(trajectory.obstacle_position)[late]  # (L, T, N, 2)
    velocity = np.diff(obstacles, axis=1, prepend=obstacles[:, :1]) / dt
    velocity[:, 0] = velocity[:, 1]
    valid = np.asarray(roads.obstacles.valid)[late][:, None, :]
    ahead = obstacles[..., 0] - x
    parked = valid & (np.hypot(velocity[..., 0], velocity[..., 1]) < 1e-3) & (ahead > 0.0) & (ahead < 25.0)
    oncoming = valid & (velocity[..., 0] < -0.5) & (ahead > -2.0) & (
        np.hypot(ahead, obstacles[..., 1] - y) < 100.0)
    both = stopped & parked.any(-1) & oncoming.any(-1)
    total = stopped.sum()
    return (f"{late.sum()} episodes ({100 * late.mean():.1f} %) succeed after {limit * dt:g} s; they stand still "
            f"(below 1 m/s) {total * dt / late.sum():.2f} s each on average, {100 * both.sum() / max(total, 1):.0f} % "
            f"of it behind a parked car with an oncoming car within 100 m")


def parse(argv):
    """(args, methods, limits in s): :func:`road_outcomes.road_options` (the longest limit as ``--horizon``, 800
    steps by default) and ``--limits``, each in (0, horizon]; a bad value ends the script with exit 2."""
    parser = road_parser(__doc__.splitlines()[0], 4096, "paper,apf,dwa", 800)
    parser.add_argument("--limits", default="10,15,20,25,30,40", help="limits to report, s (default 10,...,40)")
    parser.add_argument("--plot", help="write the figure here (PNG)")
    parser.add_argument("--stops", action="store_true", help="where the late successes stood still")
    args, methods = road_options(parser, argv)
    dt = jaxavoid.SimConfig().dt
    try:
        limits = [float(x) for x in args.limits.split(",") if x.strip()]
    except ValueError:
        parser.error(f"--limits must be comma-separated seconds, got {args.limits!r}")
    if not limits or any(not 0.0 < x <= args.horizon * dt + 1e-9 for x in limits):
        parser.error(f"--limits must lie in (0, {args.horizon * dt:g}] s (the horizon), got {args.limits!r}")
    return args, methods, limits


def main(argv=None) -> int:
    args, methods, limits = parse(argv)
    config = jaxavoid.SimConfig(horizon=args.horizon)
    roads = jaxavoid.random_road(jax.random.key(0), args.scenarios, road=True)
    print(f"random_road(key(0), {args.scenarios}, road=True), default parameters, each method run once for "
          f"{args.horizon * config.dt:g} s; success / collision / off-road / timeout in %")
    table = {}
    for method in methods:
        start = time.perf_counter()
        episode = jaxavoid.evaluate(roads, jaxavoid.Params(),
                                    dataclasses.replace(config, method=method, record=args.stops))
        metrics = episode.metrics
        rows = []
        for seconds in limits:
            ended = outcomes_within(metrics, int(round(seconds / config.dt)))
            rows.append([100.0 * ended[name].mean() for name in OUTCOMES])
            print(f"{method:>7} {seconds:5g} s  " + " / ".join(f"{r:5.1f}" for r in rows[-1]), flush=True)
        table[method] = np.array(rows)
        if args.stops:
            print(f"{'':>7} " + stop_context(episode, roads, jaxavoid.SimConfig().horizon, config.dt), flush=True)
        print(f"{'':>7} ({time.perf_counter() - start:.0f} s)", flush=True)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for method, rows in table.items():
            line, = ax.plot(limits, rows[:, 0], marker="o", label=f"{method}: success")
            ax.plot(limits, rows[:, 3], marker="x", linestyle="--", color=line.get_color(),
                    label=f"{method}: timeout")
        ax.axvline(jaxavoid.SimConfig().horizon * config.dt, color="grey", linewidth=0.8)
        ax.text(jaxavoid.SimConfig().horizon * config.dt, 1.0, " default limit", color="grey", fontsize=8)
        ax.set_xlabel("episode time limit, s")
        ax.set_ylabel("share of roads, %")
        ax.set_ylim(0.0, 100.0)
        ax.set_title(f"random_road(key(0), {args.scenarios}, road=True)")
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
