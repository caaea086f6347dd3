"""Throughput of the closed loop against the NumPy reference, in one run, on this machine.

    python sweeps/throughput.py            # the full table (about 9 minutes on 2 cores)
    python sweeps/throughput.py --quick    # small sizes and 100-step episodes, a smoke run
    python sweeps/throughput.py --json     # ... and a last line holding a JSON object of the headline figures
    python sweeps/throughput.py --recorded-only [--commonroad DIR]   # only the recorded-traffic section
    python sweeps/throughput.py --profile  # where one step's time goes, by function (own and inclusive shares)

For every planner (``paper``, ``apf``, ``dwa``), batch size and obstacle capacity it reports vehicle-steps per
second of the whole closed loop (planner, dynamics, reward, metrics; metrics only, no trajectory recording) and the
compile time apart from the run time; then, for the paper's method, the single-decision latency of the planner
under ``jit``, peak memory, ``value_and_grad`` against the forward pass, and the NumPy reference run one scenario
at a time on the same scenarios, checked to give the same metrics.
Speed claims are ratios measured here, in this run; timings are medians of repeated runs.

The main figure (``vehicle_steps_per_s`` in the JSON, also ``edges_vehicle_steps_per_s``) is the paper's method at
batch 4,096 (64 with ``--quick``) with 8 obstacles and the road's edges; ``no_edges_vehicle_steps_per_s`` is the
same without edges, the table's figure and the one the NumPy reference's ``ratio`` compares with.
``crowded_vehicle_steps_per_s`` times crowded roads at the same batch: ``random_road`` with 32 to 64 obstacles
(capacity 64), edges on, the planner looking at the K = 16 nearest (``SimConfig.planner_obstacles``).

The recorded-traffic section times scenes as ``jaxavoid.commonroad`` builds them: obstacles *replayed* from a
(T, N, 2) recording, road edges, N = 64 and 192 disc rows of which each planner sees the K = 16 nearest
(``SimConfig.planner_obstacles``). The scenes are random roads with their constant-velocity motion written out as
a recording (so the sizes are exact and no data is needed); with ``--commonroad DIR`` (and the ``commonroad``
extra) the files in DIR, loaded at Δt = 0.05 s and repeated to the batch size, are timed too. The section starts
with synthetic roads (8 discs, constant velocity, no edges) at the same batch sizes, as its yardstick.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import gzip
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time

import jax
import numpy as np

import jaxavoid
from jaxavoid.experiments.compare import decision_latency
from jaxavoid.experiments.stats import timed_calls
from jaxavoid.experiments.tuning import gradient_cost
from jaxavoid.model.obstacles import Recording
from jaxavoid.planners import METHODS

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from tests import numpy_reference as reference  # noqa: E402  (the independent NumPy reference of the test suite)

HORIZON = 400
QUICK_BATCH = 64  # --quick: every section's batch (main()'s comment says why one)


def scenarios_for(batch: int, obstacles: int, seed: int = 0):
    return jaxavoid.random_road(jax.random.key(seed), batch, num_obstacles=(obstacles // 2, obstacles),
                                capacity=obstacles)


def road_cost(batch: int, methods, repeats: int, horizon: int = HORIZON) -> list[dict[str, float]]:
    """Vehicle-steps per second of each method on the same ``batch`` random roads (8 obstacles) without and with
    the carriageway's edges, measured back to back in this process, and their ratio."""
    rows = []
    for method in methods:
        config = jaxavoid.SimConfig(horizon=horizon, method=method)
        rates = {}
        for road in (False, True):
            scenarios = jaxavoid.random_road(jax.random.key(0), batch, num_obstacles=(4, 8), capacity=8, road=road)
            _, run_s = time_evaluate(scenarios, jaxavoid.Params(), config, repeats)
            rates[road] = batch * horizon / run_s
        rows.append({"method": method, "batch": batch, "without_edges": rates[False], "with_edges": rates[True],
                     "with_over_without": rates[True] / rates[False]})
    return rows


def crowded_rate(batch: int, repeats: int, obstacles: int = 64, horizon: int = HORIZON) -> float:
    """Vehicle-steps per second of the paper's method on ``batch`` crowded random roads with edges: ``obstacles``/2 …
    ``obstacles`` rows of capacity ``obstacles``, the planner seeing the K = ``SimConfig.planner_obstacles`` (16)
    nearest."""
    scenarios = jaxavoid.random_road(jax.random.key(0), batch, num_obstacles=(obstacles // 2, obstacles),
                                     capacity=obstacles, road=True)
    config = jaxavoid.SimConfig(horizon=horizon, obstacle_capacity=obstacles)
    _, run_s = time_evaluate(scenarios, jaxavoid.Params(), config, repeats)
    return batch * horizon / run_s


def recorded_scenes(batch: int, discs: int, steps: int, seed: int = 0):
    """Random roads with edges whose obstacles (discs/2 … discs of ``discs`` rows) are replayed from a recording of
    ``steps`` + 1 rows: their constant-velocity motion, written out."""
    scenarios = jaxavoid.random_road(jax.random.key(seed), batch, num_obstacles=(discs // 2, discs), capacity=discs,
                                     road=True, lane_traffic=False)  # the recording replaces the scene's own motion
    obstacles, dt = scenarios.obstacles, jaxavoid.SimConfig().dt
    times = dt * jax.numpy.arange(steps + 1, dtype=obstacles.position.dtype)
    recording = Recording(
        position=obstacles.position[:, None] + times[None, :, None, None] * obstacles.velocity[:, None],
        velocity=jax.numpy.broadcast_to(obstacles.velocity[:, None], (batch, steps + 1, discs, 2)),
        valid=jax.numpy.broadcast_to(obstacles.valid[:, None], (batch, steps + 1, discs)),
        persistent=jax.numpy.zeros((batch, discs), bool))
    ids = jax.numpy.where(obstacles.valid, jax.numpy.arange(discs), -1).astype(jax.numpy.int32)
    return dataclasses.replace(scenarios, recording=recording, obstacle_ids=ids)


def commonroad_scenes(folder: str, batch: int):
    """The CommonRoad files of ``folder`` at Δt = 0.05 s, repeated to ``batch`` scenes."""
    files = sorted(glob.glob(os.path.join(folder, "*.xml")))
    scenes = jaxavoid.commonroad.load_many(files, dt=jaxavoid.SimConfig().dt)
    return scenes[np.arange(batch) % scenes.count], len(files)


def recorded_rows(methods, batches, params, config, repeats: int, commonroad: str | None) -> list[dict]:
    """The recorded-traffic section (module docstring): one row per method, disc rows and batch, episodes of
    ``config.horizon`` steps."""
    horizon = config.horizon
    print(f"recorded traffic: replayed obstacles, road edges, planners see the K = {config.planner_obstacles} "
          f"nearest discs, {horizon} steps")
    print(f"{'method':>6} {'scenes':>18} {'discs':>6} {'batch':>7} {'compile s':>10} {'run s':>8} "
          f"{'vehicle-steps/s':>16}")
    sources = [("synthetic (CV)", lambda b: scenarios_for(b, 8))]  # the same run's yardstick
    sources += [("replay + edges", lambda b, d=discs: recorded_scenes(b, d, horizon)) for discs in (64, 192)]
    if commonroad:
        sources.append(("commonroad files", lambda b: commonroad_scenes(commonroad, b)[0]))
    rows = []
    for method in methods:
        for label, build in sources:
            for batch in batches:
                scenarios = build(batch)
                capacity = scenarios.obstacles.capacity
                cfg = config.replace(obstacle_capacity=capacity, method=method)
                compile_s, run_s = time_evaluate(scenarios, params, cfg, repeats)
                rate = batch * horizon / run_s
                rows.append({"method": method, "scenes": label, "obstacles": capacity, "batch": batch,
                             "planner_obstacles": config.planner_obstacles, "compile_s": compile_s,
                             "run_s": run_s, "vehicle_steps_per_s": rate})
                print(f"{method:>6} {label:>18} {capacity:>6} {batch:>7} {compile_s:>10.2f} {run_s:>8.3f} "
                      f"{rate:>16.3g}", flush=True)
    return rows


def time_evaluate(scenarios, params, config, repeats: int):
    """(compile seconds, median run seconds): the first call compiles and runs, later calls only run."""
    timing = timed_calls(jaxavoid.evaluate, (scenarios, params, config), repeats)
    run = float(statistics.median(timing.runs))
    return max(timing.first - run, 0.0), run


def single_decision_us(calls: int = 200, config: jaxavoid.SimConfig | None = None, scenario=None) -> float:
    """Median wall-clock of one planner decision for one vehicle under jit (8 obstacles), microseconds; at
    ``scenario`` (unbatched), by default the one road of ``scenarios_for(1, 8)``."""
    config = jaxavoid.SimConfig() if config is None else config
    scenario = scenarios_for(1, 8)[0] if scenario is None else scenario
    times = decision_latency(scenario, jaxavoid.Params(), config, calls)
    return 1e6 * float(np.median(times))


def gradient_costs(batch: int, horizon: int, repeats: int) -> dict[str, float]:
    """Seconds per vehicle-step of the hard forward pass, the relaxed objective's forward pass and its
    ``value_and_grad`` w.r.t. every parameter (``jaxavoid.tuning.gradient_cost``, the safety objective)."""
    return gradient_cost(scenarios_for(batch, 8), jaxavoid.Params(), jaxavoid.SimConfig(horizon=horizon),
                         repeats=repeats)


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


def profile_step(batch: int = 4096, horizon: int = 100, method: str = "paper", road: bool = True):
    """Where the time of one closed-loop step goes: XLA's own trace of every compiled kernel (``jax.profiler``) of
    ``evaluate`` on one CPU device, each kernel attributed through the stack frames XLA keeps in the optimised HLO
    to the jaxavoid functions its root operation was built in (a kernel also computes the cheap producers XLA
    fused into it, which may come from other functions). Runs in a fresh interpreter, since the HLO dump must be
    asked for before JAX starts. ``road``: the roads with their edges (the default, as the main figure).

    Returns (own, inclusive): two lists of (function, µs per step, share of the step) rows, largest first. *Own*
    charges each kernel to the innermost jaxavoid function (the shares sum to 1); *inclusive* charges it to every
    jaxavoid function on its call stack, so a stage (``free_sectors.squeeze_rules``) holds all it calls. The profiler
    slows every kernel a little, so the shares are the figure to read."""
    with tempfile.TemporaryDirectory() as directory:
        env = dict(os.environ, JAXAVOID_CPU_DEVICES="1",
                   XLA_FLAGS=f"--xla_dump_to={directory}/hlo --xla_dump_hlo_as_text "
                             "--xla_dump_hlo_module_re=.*_evaluate_unchecked.*")
        code = textwrap.dedent(f"""
            import jax, jaxavoid
            scenarios = jaxavoid.random_road(jax.random.key(0), {batch}, road={road!r})
            config = jaxavoid.SimConfig(horizon={horizon}, method={method!r})
            jax.block_until_ready(jaxavoid.evaluate(scenarios, jaxavoid.Params(), config))
            with jax.profiler.trace({directory!r} + "/trace"):
                jax.block_until_ready(jaxavoid.evaluate(scenarios, jaxavoid.Params(), config))
        """)
        subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True)
        trace = glob.glob(os.path.join(directory, "trace", "**", "*.trace.json.gz"), recursive=True)
        hlo = glob.glob(os.path.join(directory, "hlo", "*cpu_after_optimizations.txt"))
        if not trace or not hlo:
            raise RuntimeError(f"no profile was written under {directory}")
        kernel_seconds = kernel_times(trace[0])
        with open(hlo[0]) as handle:
            stacks = kernel_stacks(handle.read())
    own, inclusive = attribute(kernel_seconds, stacks)
    total = sum(own.values())
    return shares(own, total, horizon), shares(inclusive, total, horizon)


def print_profile(own, inclusive) -> None:
    """Print the (own, inclusive) tables of :func:`profile_step` (or ``rl_throughput.profile_env``), rows of at least
    0.5 %."""
    for title, rows in (("own (innermost function)", own), ("inclusive (every function on the stack)", inclusive)):
        print(title)
        for name, microseconds, share in rows:
            if share >= 0.005:
                print(f"  {name:<48} {microseconds:8.1f} us/step {100 * share:5.1f} %")


def attribute(kernel_seconds: dict[str, float], stacks: dict[str, list[str]]):
    """(own, inclusive) seconds per function of a profile: each kernel's time charged to the first name of its
    :func:`kernel_stacks` entry, and to every name on it (a recursive stack counts a function once)."""
    own, inclusive = {}, {}
    for kernel, stack in stacks.items():
        seconds = kernel_seconds.get(kernel, 0.0)
        own[stack[0]] = own.get(stack[0], 0.0) + seconds
        for name in dict.fromkeys(stack):
            inclusive[name] = inclusive.get(name, 0.0) + seconds
    return own, inclusive


def shares(per_function: dict[str, float], total: float, steps: int) -> list[tuple[str, float, float]]:
    """(function, µs per step, share of ``total``) rows, largest first, functions without time left out."""
    listed = [(name, 1e6 * seconds / steps, seconds / total) for name, seconds in per_function.items() if seconds]
    return sorted(listed, key=lambda row: -row[1])


OTHER = "(other)"


def kernel_times(trace_file: str) -> dict[str, float]:
    """Seconds per kernel name in a ``jax.profiler`` trace (its ``*.trace.json.gz``), summed over its runs."""
    with gzip.open(trace_file) as handle:
        events = json.load(handle)["traceEvents"]
    seconds = {}
    for event in events:
        if event.get("ph") == "X":
            seconds[event["name"]] = seconds.get(event["name"], 0.0) + 1e-6 * event["dur"]
    return seconds


def kernel_stacks(hlo_text: str) -> dict[str, list[str]]:
    """Map each instruction of an optimised HLO module (its text dump) to the "module.function" names of the
    jaxavoid frames of the operation it was built from, innermost first (``[OTHER]`` when it has no frame), via
    the module's FileNames / FunctionNames / FileLocations / StackFrames tables. An operation built outside the
    package (gymnax's auto-reset, a random draw) is named by its innermost frame in parentheses, ``(file.function)``.

    The text dump writes each frame's parent one above its number: ``parent_frame_id=p`` names frame p − 1, and 1
    a frame without one (the dump's first frame, the outermost call, is written with 1). Read as frame p itself, the
    parents went astray: a lane car's placement (``traffic.lane_obstacles``) became its own caller instead of
    ``carry.initial_carry``."""
    def table(title):
        block = re.search(rf"^{title}\n(.*?)(?:\n\n|\Z)", hlo_text, re.S | re.M)
        return dict(re.findall(r"^(\d+) (.*)$", block.group(1), re.M)) if block else {}

    files = {k: v.strip('"') for k, v in table("FileNames").items()}
    functions = {k: v.strip('"') for k, v in table("FunctionNames").items()}
    locations = {k: re.search(r"file_name_id=(\d+) function_name_id=(\d+)", v).groups()
                 for k, v in table("FileLocations").items()}
    frames = {int(k): (m.group(1), int(m.group(2) or 0)) for k, v in table("StackFrames").items()
              for m in [re.search(r"file_location_id=(\d+)(?: parent_frame_id=(\d+))?", v)]}

    def stack(frame):
        names, outside, seen = [], None, set()
        while frame in frames and frame not in seen:
            seen.add(frame)
            location, parent = frames[frame]
            file_id, function_id = locations[location]
            path = files.get(file_id, "")
            name = f"{os.path.splitext(os.path.basename(path))[0]}.{functions.get(function_id, '?')}"
            if f"{os.sep}jaxavoid{os.sep}" in path:
                names.append(name)
            elif outside is None and not names:
                outside = f"({name})"
            frame = parent - 1
        return names or [outside or OTHER]

    return {name: stack(int(frame)) for name, frame in
            re.findall(r"^\s*(?:ROOT )?%([\w.-]+) = .*?stack_frame_id=(\d+)", hlo_text, re.M)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    parser.add_argument("--json", action="store_true", help="end with one line holding a JSON object")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per configuration (median)")
    parser.add_argument("--profile", action="store_true", help="only the per-stage profile of one step")
    parser.add_argument("--methods", default="paper,apf,dwa",
                        help="comma-separated planners to time (default: paper,apf,dwa)")
    parser.add_argument("--recorded-only", action="store_true", help="only the recorded-traffic section")
    parser.add_argument("--commonroad", metavar="DIR",
                        help="also time the CommonRoad files of DIR in the recorded-traffic section")
    args = parser.parse_args(argv)
    if args.profile:
        own, inclusive = profile_step()
        print("where one closed-loop step goes: paper method, batch 4096, 8 obstacles, road edges, one CPU device, "
              "XLA's kernel trace attributed to the jaxavoid functions of each kernel")
        print_profile(own, inclusive)
        return 0
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or "paper" not in methods:
        parser.error(f"--methods must list 'paper' and only known planners {list(METHODS)}, "
                     f"got {args.methods!r}")
    # --quick: a smoke run whose time is almost all XLA compiling (about 10 s per distinct program), so every section
    # runs at one batch, QUICK_BATCH, and 100-step episodes: then the road rows without edges, the hard forward pass
    # of the gradient section, the synthetic recorded-traffic row and the peak-memory process draw the headline
    # row's roads and evaluate its very program (jit's own cache in this process, the persistent cache where one is
    # set) instead of compiling their own; random_road compiles once per batch and obstacle shape (about 3 s on an
    # idle 2-core machine, a third of a closed loop).
    horizon = 100 if args.quick else HORIZON
    batches = [QUICK_BATCH] if args.quick else [1, 64, 1024, 4096, 16384, 65536]
    # The reference planners are timed up to 4,096 vehicles (DWA predicts 45 samples per decision).
    reference_batches = [QUICK_BATCH] if args.quick else [1, 64, 1024, 4096]
    capacities = [8] if args.quick else [8, 32]
    params = jaxavoid.Params()
    config = jaxavoid.SimConfig(horizon=horizon)
    # Recorded scenes are few and large (a 401 x 192 recording is 0.6 MB per scene): batches up to 256.
    recorded_methods, recorded_batches = (["paper"], [QUICK_BATCH]) if args.quick else (methods, [64, 256])
    if args.recorded_only:
        recorded = recorded_rows(recorded_methods, recorded_batches, params, config, args.repeats, args.commonroad)
        if args.json:
            print(json.dumps({"recorded_rows": recorded}))
        return 0

    print(f"jaxavoid {jaxavoid.__version__}, jax {jax.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPU cores, devices: {len(jax.devices())} x {jax.devices()[0].platform}")
    print(f"closed loop, {horizon} steps, metrics only")
    print(f"{'method':>6} {'obstacles':>9} {'batch':>7} {'compile s':>10} {'run s':>8} {'vehicle-steps/s':>16}")
    rows = []
    for method in methods:
        for capacity in capacities:
            for batch in batches if method == "paper" else reference_batches:
                scenarios = scenarios_for(batch, capacity)
                cfg = config.replace(obstacle_capacity=capacity, method=method)
                compile_s, run_s = time_evaluate(scenarios, params, cfg, args.repeats if batch <= 16384 else 1)
                rate = batch * horizon / run_s
                rows.append({"method": method, "obstacles": capacity, "batch": batch, "compile_s": compile_s,
                             "run_s": run_s, "vehicle_steps_per_s": rate})
                print(f"{method:>6} {capacity:>9} {batch:>7} {compile_s:>10.2f} {run_s:>8.3f} {rate:>16.3g}",
                      flush=True)

    headline = next(r for r in rows if r["method"] == "paper" and r["obstacles"] == 8
                    and r["batch"] == (QUICK_BATCH if args.quick else 4096))
    road_batch = QUICK_BATCH if args.quick else 4096
    road_rows = road_cost(road_batch, ["paper"] if args.quick else methods, args.repeats, horizon)
    print(f"road edges, batch {road_batch}, 8 obstacles (same roads, back to back):")
    for row in road_rows:
        print(f"  {row['method']:>6}: {row['without_edges']:.3g} without, {row['with_edges']:.3g} with edges "
              f"vehicle-steps/s: {100 * (1 - row['with_over_without']):.0f} % cost")
    paper_road = next(row for row in road_rows if row["method"] == "paper")
    crowded = crowded_rate(road_batch, args.repeats, horizon=horizon)
    print(f"crowded roads, batch {road_batch}, 32-64 obstacles, edges, K = {config.planner_obstacles} nearest: "
          f"{crowded:.3g} vehicle-steps/s, {crowded / paper_road['with_edges']:.2f}x the 8-obstacle figure with edges")
    # --quick: the first of the headline's roads, whose drawing is compiled already (random_road compiles once per
    # batch size)
    decision_us = single_decision_us(scenario=scenarios_for(QUICK_BATCH, 8)[0] if args.quick else None)
    print(f"single decision (1 vehicle, 8 obstacles, jit): {decision_us:.1f} us (median of 200)")
    gradient_batch = QUICK_BATCH if args.quick else 1024
    costs = gradient_costs(gradient_batch, horizon, args.repeats)
    over_relaxed = costs["relaxed_value_and_grad"] / costs["relaxed_forward"]
    over_hard = costs["relaxed_value_and_grad"] / costs["hard_forward"]
    print(f"relaxed objective, batch {gradient_batch}: value_and_grad {1e6 * costs['relaxed_value_and_grad']:.2f} us, "
          f"forward {1e6 * costs['relaxed_forward']:.2f} us, hard forward {1e6 * costs['hard_forward']:.2f} us per "
          f"vehicle-step: value_and_grad = {over_relaxed:.2f}x the relaxed forward pass, {over_hard:.2f}x the hard one")
    # --quick: the headline's batch and horizon, so that a persistent compilation cache (the test suite's) serves it
    memory_batch, memory_horizon = (QUICK_BATCH, horizon) if args.quick else (65536, HORIZON)
    memory = peak_memory_mb(memory_batch, memory_horizon)
    print(f"peak memory, batch {memory_batch} x {memory_horizon} steps, metrics only: {memory:.0f} MB")
    ref_rate, agree, count = reference_comparison(4 if args.quick else 16, 200 if args.quick else HORIZON)
    print(f"NumPy reference, one scenario at a time: {ref_rate:.3g} vehicle-steps/s; "
          f"metrics agree with the JAX loop (float64) on {agree}/{count} scenarios")
    ratio = headline["vehicle_steps_per_s"] / ref_rate
    print(f"ratio, JAX batch {headline['batch']} (no edges, as the reference) / NumPy reference: {ratio:.0f}x")
    recorded = recorded_rows(recorded_methods, recorded_batches, params, config, args.repeats, args.commonroad)
    summary = {
        "vehicle_steps_per_s": paper_road["with_edges"], "edges_vehicle_steps_per_s": paper_road["with_edges"],
        "no_edges_vehicle_steps_per_s": headline["vehicle_steps_per_s"], "crowded_vehicle_steps_per_s": crowded,
        "crowded_over_edges": crowded / paper_road["with_edges"], "batch": headline["batch"],
        "numpy_reference_vehicle_steps_per_s": ref_rate, "ratio": ratio, "compile_s": headline["compile_s"],
        "single_decision_us": decision_us, "peak_rss_mb": memory, "peak_rss_batch": memory_batch,
        "value_and_grad_over_forward": over_relaxed, "value_and_grad_over_hard_forward": over_hard,
        "reference_agreement": f"{agree}/{count}", "road": road_rows,
        "devices": len(jax.devices()), "cpu_count": os.cpu_count(), "rows": rows, "recorded_rows": recorded,
    }
    if args.json:
        print(json.dumps(summary))
    return 0 if agree == count else 1


if __name__ == "__main__":
    sys.exit(main())
