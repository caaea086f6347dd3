"""How much success the random roads allow: an idealised car's earliest arrival, against the planners' outcomes.

    python sweeps/road_reachability.py [--scenarios 1024] [--key 0] [--methods paper,apf,dwa] [--speed cruise]
        [--margin 1.0] [--static-margin 0.15] [--lateral-speed 1.0] [--accel A] [--check] [--figure FILE] [--json]

The idealised car (``jaxavoid.experiments.reachability``) drives at most ``--speed`` (``cruise``: the paper's
tracking law's cruise speed, 10.4 m/s; ``max``: v_max; or a number), accelerates and brakes at up to ``--accel``
(default a_max), moves sideways at up to ``--lateral-speed`` while it moves, and keeps ``--margin`` to moving
obstacles and ``--static-margin`` to parked ones. The share of ``random_road(key(K), S, road=True)`` it finishes
within the episode (SimConfig's horizon·Δt, 20 s) bounds from above the success of any planner that keeps those
margins and limits. Each method's outcomes are then split by whether the bound finishes the road, and the figure
(``--figure``) draws the share finished by each time. ``--check`` re-runs the first 64 roads at half the time step
(a quarter of the cells along, half across) and prints how many arrivals change.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import jax
import numpy as np
from road_outcomes import chosen_methods  # the sibling script (sweeps/ on sys.path)

import jaxavoid
from jaxavoid.experiments import reachability
from jaxavoid.model.metrics import OUTCOMES

CHECK_ROADS = 64
SLACK = 0.5  # s: an arrival this close to L/V counts as one that never slowed


def parse(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=1024, help="random roads (default 1024)")
    parser.add_argument("--key", type=int, default=0, help="random_road's key (default 0)")
    parser.add_argument("--methods", default="paper,apf,dwa", help="comma-separated planners ('' for none)")
    parser.add_argument("--speed", default="cruise", help="top speed: cruise, max or m/s (default cruise)")
    parser.add_argument("--margin", type=float, default=1.0, help="clearance to moving obstacles, m (default 1)")
    parser.add_argument("--static-margin", type=float, default=0.15,
                        help="clearance to parked obstacles, m (default 0.15, the squeeze's)")
    parser.add_argument("--lateral-speed", type=float, default=1.0, help="sideways speed, m/s (default 1)")
    parser.add_argument("--accel", type=float, default=None, help="|acceleration|, m/s² (default a_max)")
    parser.add_argument("--check", action="store_true", help="re-run 64 roads on a finer grid")
    parser.add_argument("--figure", default=None, help="write the finished-by-time figure here (PNG)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object at the end")
    args = parser.parse_args(argv)
    if args.scenarios < 1:
        parser.error(f"--scenarios must be >= 1, got {args.scenarios}")
    if args.key < 0:
        parser.error(f"--key must be >= 0, got {args.key}")
    chosen = chosen_methods(parser, args.methods, allow_none=True)
    params = jaxavoid.Params()
    if args.speed in ("cruise", "max"):
        speed = (reachability.cruise_speed(params.tracking) if args.speed == "cruise"
                 else float(params.vehicle.max_speed))
    else:
        try:
            speed = float(args.speed)
        except ValueError:
            parser.error(f"--speed must be cruise, max or a number of m/s, got {args.speed!r}")
    accel = float(params.vehicle.max_accel) if args.accel is None else args.accel
    return parser, args, chosen, speed, accel


def finished_by_time(arrival, times, duration, path):
    """The share of roads finished by each time: the idealised car's bound and each method's successes."""
    from jaxavoid.viz.canvas import new_figure, save

    figure = new_figure(6.4, 4.0)
    axis = figure.add_subplot()
    grid = np.linspace(0.0, duration, 201)
    axis.plot(grid, [100 * np.mean(arrival <= t + 1e-6) for t in grid], color="black", lw=2,
              label="idealised car (the bound)")
    for method, finished in times.items():
        axis.plot(grid, [100 * np.mean(finished <= t + 1e-6) for t in grid], label=method)
    axis.set_xlabel("time, s")
    axis.set_ylabel("roads finished, %")
    earliest = np.min(arrival[np.isfinite(arrival)], initial=duration)
    axis.set_xlim(max(0.0, math.floor(earliest) - 2.0), duration)
    axis.set_ylim(0.0, 100.0)
    axis.grid(alpha=0.3)
    axis.legend(loc="upper left")
    save(figure, path)


def main(argv=None) -> int:
    parser, args, methods, speed, accel = parse(argv)
    params, config = jaxavoid.Params(), jaxavoid.SimConfig()
    duration = config.horizon * config.dt
    roads = jaxavoid.random_road(jax.random.key(args.key), args.scenarios, road=True)
    longest = float(np.max(np.asarray(roads.path.arc_length[:, -1])))
    options = dict(accel=accel, lateral_speed=args.lateral_speed, margin=args.margin,
                   static_margin=args.static_margin)
    try:
        grid = reachability.make_grid(longest, speed, duration, **options)
    except jaxavoid.ValidationError as error:
        parser.error(str(error))
    radius, finish = float(params.vehicle.radius), float(params.reward.finish_half_width)
    from tqdm import tqdm

    start = time.perf_counter()
    with tqdm(total=args.scenarios, desc="reachability", unit="road", file=sys.stderr) as bar:
        arrival = reachability.arrival_times(roads, grid, radius, finish, progress=bar.update)
    elapsed = time.perf_counter() - start
    finished = arrival <= duration + 1e-6
    fastest = np.asarray(roads.path.arc_length[:, -1]) / speed
    print(f"random_road(key({args.key}), {args.scenarios}, road=True); the idealised car: V = {speed:.2f} m/s, "
          f"|a| <= {accel:g} m/s², {args.lateral_speed:g} m/s sideways, margins {args.margin:g} m (moving) and "
          f"{args.static_margin:g} m (parked); grid {grid.cells} x {len(grid.offsets)} cells x {grid.levels + 1} "
          f"speeds, dt {grid.dt:g} s ({elapsed:.0f} s)")
    print(f"finished within {duration:g} s: {int(finished.sum())} of {args.scenarios} "
          f"({100 * finished.mean():.1f} %), the bound on success; arrival median "
          f"{np.median(arrival[finished]) if finished.any() else math.nan:.1f} s; "
          f"without slowing (within {SLACK:g} s of the path's length at V): "
          f"{100 * np.mean(arrival <= fastest + SLACK):.1f} %")
    report = {"scenarios": args.scenarios, "key": args.key, "speed": speed, "accel": accel,
              "lateral_speed": args.lateral_speed, "margin": args.margin, "static_margin": args.static_margin,
              "bound_success_rate": float(finished.mean()),
              "bound_unslowed_rate": float(np.mean(arrival <= fastest + SLACK)), "seconds": elapsed, "methods": {}}
    times = {}
    if methods:
        print(f"{'method':>7} {'roads':>10} {'count':>6} {'success':>8} {'collision':>10} {'off-road':>9} "
              f"{'timeout':>8}")
    for method in methods:
        metrics = jaxavoid.evaluate(roads, params, dataclasses.replace(config, method=method)).metrics
        outcomes = {name: np.asarray(getattr(metrics, name)) for name in OUTCOMES}
        times[method] = np.where(outcomes["success"], np.asarray(metrics.time_to_goal), np.inf)
        entry = {}
        for label, rows in (("all", np.ones_like(finished)), ("bound ok", finished), ("bound not", ~finished)):
            if not rows.any():
                continue
            rates = {name: float(outcome[rows].mean()) for name, outcome in outcomes.items()}
            entry[label.replace(" ", "_")] = {"count": int(rows.sum()), **rates}
            cells = " ".join(f"{100 * rates[name]:>{w}.1f}" for name, w in zip(OUTCOMES, (8, 10, 9, 8), strict=True))
            print(f"{method:>7} {label:>10} {int(rows.sum()):>6} {cells}", flush=True)
        report["methods"][method] = entry
    if args.check:
        fine = reachability.make_grid(longest, speed, duration, dt=grid.dt / 2, **options)
        count = min(CHECK_ROADS, args.scenarios)
        few = jax.tree_util.tree_map(lambda leaf: leaf[:count], roads)
        finer = reachability.arrival_times(few, fine, radius, finish, chunk=16)
        changed = int(np.sum((finer <= duration + 1e-6) != finished[:count]))
        both = np.isfinite(finer) & np.isfinite(arrival[:count])
        spread = float(np.max(np.abs(finer[both] - arrival[:count][both]))) if both.any() else 0.0
        print(f"check: dt {fine.dt:g} s, {fine.cells} x {len(fine.offsets)} cells x {fine.levels + 1} speeds on "
              f"{count} roads: finished {int(np.sum(finer <= duration + 1e-6))} against "
              f"{int(finished[:count].sum())} ({changed} change); arrivals move by at most {spread:.2f} s")
        report["check"] = {"roads": count, "changed": changed, "largest_move_s": spread}
    if args.figure:
        finished_by_time(arrival, times, duration, args.figure)
        print(f"wrote {args.figure}")
    if args.json:
        print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
