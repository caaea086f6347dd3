"""Throughput of the closed loop against the NumPy reference, in one run, on this machine.

    python sweeps/throughput.py            # the full table (about 12 minutes on 2 cores)
    python sweeps/throughput.py --quick    # small sizes, a smoke run
    python sweeps/throughput.py --json     # ... and a last line holding a JSON object of the headline figures

For every planner (``paper``, ``apf``, ``dwa``), batch size and obstacle capacity it reports vehicle-steps per
second of the whole closed loop (planner, dynamics, reward, metrics; metrics only, no trajectory recording) and the
compile time apart from the run time; then, for the paper's method, the single-decision latency of the planner
under ``jit``, peak memory, ``value_and_grad`` against the forward pass, and the NumPy reference run one scenario
at a time on the same scenarios, checked to give the same metrics.
Speed claims are ratios measured here, in this run; timings are medians of repeated runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxavoid
from jaxavoid.compare import decision_latency
from jaxavoid.loop import rollout_unchecked

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from tests import numpy_reference as reference  # noqa: E402  (the independent NumPy reference of the test suite)

HORIZON = 400


def scenarios_for(batch: int, obstacles: int, seed: int = 0):
    return jaxavoid.random_road(jax.random.key(seed), batch, num_obstacles=(obstacles // 2, obstacles),
                                capacity=obstacles)


def time_evaluate(scenarios, params, config, repeats: int):
    """(compile seconds, median run seconds): the first call compiles and runs, later calls only run."""
    start = time.perf_counter()
    jax.block_until_ready(jaxavoid.evaluate(scenarios, params, config))
    first = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(jaxavoid.evaluate(scenarios, params, config))
        runs.append(time.perf_counter() - start)
    run = statistics.median(runs)
    return max(first - run, 0.0), run


def single_decision_us(calls: int = 200, config: jaxavoid.SimConfig | None = None) -> float:
    """Median wall-clock of one planner decision for one vehicle under jit (8 obstacles), microseconds."""
    config = jaxavoid.SimConfig() if config is None else config
    times = decision_latency(scenarios_for(1, 8)[0], jaxavoid.Params(), config, calls)
    return 1e6 * float(np.median(times))


def gradient_ratio(batch: int, repeats: int) -> tuple[float, float]:
    """(forward s, value_and_grad s) of the mean episode return w.r.t. every parameter, per batch.

    The relaxed planner does not exist yet, so this differentiates the hard rollout: the same arithmetic, and so
    the same cost, as a relaxed one of the same structure.
    """
    scenarios = scenarios_for(batch, 8)
    config = jaxavoid.SimConfig(horizon=HORIZON)

    def objective(params):
        episodes = jax.vmap(rollout_unchecked, in_axes=(0, None, None))(scenarios, params, config)
        return jnp.mean(episodes.metrics.episode_return)

    forward, both = jax.jit(objective), jax.jit(jax.value_and_grad(objective))
    params = jaxavoid.Params()
    timings = []
    for function in (forward, both):
        jax.block_until_ready(function(params))
        runs = []
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(function(params))
            runs.append(time.perf_counter() - start)
        timings.append(statistics.median(runs))
    return timings[0], timings[1]


def peak_memory_mb(batch: int, horizon: int) -> float:
    """Peak resident memory (MB) of a fresh process evaluating ``batch`` scenarios for ``horizon`` steps."""
    # VmHWM, not ru_maxrss: the latter survives exec on Linux and would report the (larger) parent's peak.
    code = textwrap.dedent(f"""
        import jax, jaxavoid
        scenarios = jaxavoid.random_road(jax.random.key(0), {batch})
        jax.block_until_ready(jaxavoid.evaluate(scenarios, jaxavoid.Params(), jaxavoid.SimConfig(horizon={horizon})))
        print(next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM")))
    """)
    output = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return int(output.split()[-1]) / 1024.0


def reference_comparison(count: int, horizon: int):
    """Time the NumPy reference one scenario at a time and check it against the JAX loop on the same scenarios.

    The check runs the JAX loop in float64 (as the test suite does), where it must agree to 1e-6; the timed JAX
    figures elsewhere are float32. Returns (reference vehicle-steps/s, agreeing scenarios, count).
    """
    with jax.enable_x64(True):
        scenarios = scenarios_for(count, 8)
        config = jaxavoid.SimConfig(horizon=horizon)
        metrics = jaxavoid.evaluate(scenarios, jaxavoid.Params(), config).metrics
        agree, elapsed = 0, 0.0
        for i in range(count):
            scenario = scenarios[i]
            start = time.perf_counter()
            _, expected = reference.simulate(
                np.asarray(scenario.path.points), np.asarray(scenario.obstacles.position),
                np.asarray(scenario.obstacles.velocity), np.asarray(scenario.obstacles.radius),
                np.asarray(scenario.obstacles.valid),
                {k: float(getattr(scenario.vehicle, k)) for k in ("x", "y", "heading", "speed", "steer")},
                float(scenario.subtarget_s), horizon=horizon)
            elapsed += time.perf_counter() - start
            same = all(np.isclose(float(np.asarray(getattr(metrics, "episode_return" if k == "return" else k)[i])),
                                  float(v), rtol=1e-6, atol=1e-6, equal_nan=True) for k, v in expected.items())
            agree += same
    return count * horizon / elapsed, agree, count


def profile_step(batch: int = 4096, repeats: int = 20) -> list[tuple[str, float]]:
    """Where the time of one closed-loop step goes: each stage jitted and vmapped over ``batch`` vehicles on one
    device, median milliseconds per batch step. Stages overlap a little (each recomputes its inputs' cheap parts)."""
    from jaxavoid import loop as rollout_model
    from jaxavoid import obstacles as obstacle_model
    from jaxavoid import path as path_model
    from jaxavoid import sectors

    scenarios = scenarios_for(batch, 8)
    params, config = jaxavoid.Params(), jaxavoid.SimConfig()
    device = jax.devices()[0]
    scenarios = jax.device_put(scenarios, device)
    carry = jax.jit(jax.vmap(rollout_model._initial_carry))(scenarios)

    def one(function):
        return jax.jit(jax.vmap(function))

    def subtarget(c, s):
        target, tangent = path_model.point_at(s.path, c.subtarget_s)
        rho, direction = path_model.bearing(c.vehicle.position, c.vehicle.heading, target)
        return rho, direction, path_model.bearing_rate(c.vehicle.position, c.vehicle.heading, c.vehicle.speed, target,
                                                       tangent)

    def intervals(c, s):
        return sectors.blocked_intervals(c.vehicle.position, c.vehicle.heading, c.vehicle.speed, s.obstacles, params)

    def gaps(c, s):
        return sectors.free_gaps(intervals(c, s), 0.5 * params.planner.fov)

    def planner(c, s):
        return sectors.choose_direction(c.vehicle.position, c.vehicle.heading, c.vehicle.speed, s.obstacles,
                                        c.vehicle.heading, c.previous_direction, params)

    def safety_metrics(c, s):
        velocity = c.vehicle.speed * jnp.stack([jnp.cos(c.vehicle.heading), jnp.sin(c.vehicle.heading)])
        return (obstacle_model.time_to_collision(s.obstacles, c.vehicle.position, velocity, 1.0),
                obstacle_model.on_collision_course(s.obstacles, c.vehicle.position, c.vehicle.heading,
                                                   jnp.maximum(c.vehicle.speed, 1.0), 1.0, 30.0),
                path_model.distance_to_path(s.path, c.vehicle.position))

    def whole(c, s):
        return rollout_model._step(c, s, params, config)[0]

    stages = [("sub-target, bearing, bearing rate (eq 3-7)", subtarget), ("blocked intervals (eq 10, 18)", intervals),
              ("blocked intervals + free gaps", gaps), ("whole planner (eq 18-20)", planner),
              ("TTC, threat, lateral deviation (metrics)", safety_metrics), ("whole closed-loop step", whole)]
    results = []
    for name, function in stages:
        compiled = one(function)
        jax.block_until_ready(compiled(carry, scenarios))
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(compiled(carry, scenarios))
            times.append(time.perf_counter() - start)
        results.append((name, 1e3 * statistics.median(times)))
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    parser.add_argument("--json", action="store_true", help="end with one line holding a JSON object")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per configuration (median)")
    parser.add_argument("--profile", action="store_true", help="only the per-stage profile of one step")
    parser.add_argument("--methods", default="paper,apf,dwa",
                        help="comma-separated planners to time (default: paper,apf,dwa)")
    args = parser.parse_args(argv)
    if args.profile:
        print("one closed-loop step, batch 4096, 8 obstacles, one device: median ms per batch step")
        for name, milliseconds in profile_step():
            print(f"  {name:<45} {milliseconds:7.3f} ms")
        return 0
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - set(jaxavoid.params.METHODS))
    if unknown or "paper" not in methods:
        parser.error(f"--methods must list 'paper' and only known planners {list(jaxavoid.params.METHODS)}, "
                     f"got {args.methods!r}")
    batches = [1, 64, 1024] if args.quick else [1, 64, 1024, 4096, 16384, 65536]
    # The reference planners are timed up to 4,096 vehicles (DWA predicts 45 samples per decision).
    reference_batches = [1, 64] if args.quick else [1, 64, 1024, 4096]
    capacities = [8] if args.quick else [8, 32]
    params = jaxavoid.Params()
    config = jaxavoid.SimConfig(horizon=HORIZON)

    print(f"jaxavoid {jaxavoid.__version__}, jax {jax.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPU cores, devices: {len(jax.devices())} x {jax.devices()[0].platform}")
    print(f"closed loop, {HORIZON} steps, metrics only")
    print(f"{'method':>6} {'obstacles':>9} {'batch':>7} {'compile s':>10} {'run s':>8} {'vehicle-steps/s':>16}")
    rows = []
    for method in methods:
        for capacity in capacities:
            for batch in batches if method == "paper" else reference_batches:
                scenarios = scenarios_for(batch, capacity)
                cfg = config.replace(obstacle_capacity=capacity, method=method)
                compile_s, run_s = time_evaluate(scenarios, params, cfg, args.repeats if batch <= 16384 else 1)
                rate = batch * HORIZON / run_s
                rows.append({"method": method, "obstacles": capacity, "batch": batch, "compile_s": compile_s,
                             "run_s": run_s, "vehicle_steps_per_s": rate})
                print(f"{method:>6} {capacity:>9} {batch:>7} {compile_s:>10.2f} {run_s:>8.3f} {rate:>16.3g}",
                      flush=True)

    headline = next(r for r in rows if r["method"] == "paper" and r["obstacles"] == 8
                    and r["batch"] == (1024 if args.quick else 4096))
    decision_us = single_decision_us()
    print(f"single decision (1 vehicle, 8 obstacles, jit): {decision_us:.1f} us (median of 200)")
    forward_s, grad_s = gradient_ratio(256 if args.quick else 1024, args.repeats)
    print(f"value_and_grad / forward (batch {256 if args.quick else 1024}): {grad_s / forward_s:.2f}x "
          f"({forward_s:.3f} s vs {grad_s:.3f} s)")
    memory_batch, memory_horizon = (4096, 100) if args.quick else (65536, HORIZON)
    memory = peak_memory_mb(memory_batch, memory_horizon)
    print(f"peak memory, batch {memory_batch} x {memory_horizon} steps, metrics only: {memory:.0f} MB")
    ref_rate, agree, count = reference_comparison(4 if args.quick else 16, 200 if args.quick else HORIZON)
    print(f"NumPy reference, one scenario at a time: {ref_rate:.3g} vehicle-steps/s; "
          f"metrics agree with the JAX loop (float64) on {agree}/{count} scenarios")
    ratio = headline["vehicle_steps_per_s"] / ref_rate
    print(f"ratio, JAX batch {headline['batch']} / NumPy reference: {ratio:.0f}x")
    summary = {
        "vehicle_steps_per_s": headline["vehicle_steps_per_s"], "batch": headline["batch"],
        "numpy_reference_vehicle_steps_per_s": ref_rate, "ratio": ratio, "compile_s": headline["compile_s"],
        "single_decision_us": decision_us, "peak_rss_mb": memory, "peak_rss_batch": memory_batch,
        "value_and_grad_over_forward": grad_s / forward_s, "reference_agreement": f"{agree}/{count}",
        "devices": len(jax.devices()), "cpu_count": os.cpu_count(), "rows": rows,
    }
    if args.json:
        print(json.dumps(summary))
    return 0 if agree == count else 1


if __name__ == "__main__":
    sys.exit(main())
