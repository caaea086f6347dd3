"""jaxavoid: the moving-sub-target obstacle-avoidance method as a JAX-vectorised batch evaluator.

The public surface re-exports the building blocks; each concept lives in its own module:
``path`` (global path and sub-target, eq 1–7), ``dynamics`` (bicycle model, eq 8–9, 11), ``obstacles`` (eq 10),
``reward`` (eq 12–17), ``sectors`` (eq 18–20), ``loop`` (the closed loop: ``rollout`` and batched ``evaluate``),
``scenarios`` (builders) and ``params`` (parameters and configuration); ``apf`` and ``dwa`` (reference planners);
``compare`` (the paper's tests and statistics); ``sweep``, ``samplers``, ``sensitivity`` (parameter sweeps and
Sobol/Morris indices); ``relaxed``, ``objectives``, ``tuning``, ``gradcheck`` (the differentiable planner and
gradient-based tuning).
"""

import os as _os

__version__ = "0.1.0"

import jax as _jax


def _use_every_cpu_core() -> None:
    """Split the CPU into one JAX device per core, so that ``evaluate`` shards scenarios over all of them.

    ``JAXAVOID_CPU_DEVICES=N`` asks for N devices (1 turns this off). Nothing is changed when the user already chose
    (``jax_num_cpu_devices``, or ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``) or when JAX has already
    started its backends (jaxavoid imported after a first JAX computation). Accelerators are not affected.
    """
    wanted = _os.environ.get("JAXAVOID_CPU_DEVICES", "")
    count = int(wanted) if wanted.strip().isdigit() else (_os.cpu_count() or 1)
    if count <= 1 or _jax.config.jax_num_cpu_devices != -1:
        return
    if "xla_force_host_platform_device_count" in _os.environ.get("XLA_FLAGS", ""):
        return
    try:
        _jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:
        pass  # backends already initialised: keep what the user has


def _run_small_calls_inline() -> None:
    """Run single-device CPU computations on the calling thread (``jax_cpu_enable_async_dispatch=False``).

    Every jaxavoid call waits for its result, so dispatching to a worker thread buys no overlap, and the hand-over
    costs more than a single-vehicle decision itself: 54–96 µs per decision with it, 24 µs without (measured with
    ``compare.decision_latency``). Sharded computations (``evaluate`` over several devices) are not affected. Left
    alone when ``JAX_CPU_ENABLE_ASYNC_DISPATCH`` is set (the user's choice) or JAX has already started its backends.
    """
    if "JAX_CPU_ENABLE_ASYNC_DISPATCH" in _os.environ:
        return
    try:
        _jax.config.update("jax_cpu_enable_async_dispatch", False)
    except RuntimeError:
        pass


_use_every_cpu_core()
_run_small_calls_inline()

from jaxavoid import (
    compare,
    dynamics,
    geometry,
    gradcheck,
    loop,
    objectives,
    obstacles,
    path,
    relaxed,
    reward,
    samplers,
    scenarios,
    sectors,
    sensitivity,
    tuning,
)
from jaxavoid.dynamics import Control, VehicleState
from jaxavoid.loop import Episode, Metrics, Trajectory, evaluate, rollout
from jaxavoid.obstacles import Obstacles
from jaxavoid.params import (
    Params,
    PlannerParams,
    RelaxationParams,
    RewardParams,
    SimConfig,
    TrackingParams,
    VehicleParams,
    parameter_names,
    stack_params,
)
from jaxavoid.path import Path, make_path
from jaxavoid.scenarios import Scenario, concatenate_scenarios, from_arrays, paper_road, random_road, stack_scenarios
from jaxavoid.sweep import load_results, run_sweep
from jaxavoid.tuning import tune
from jaxavoid.validation import ValidationError

__all__ = [
    "Control", "Episode", "Metrics", "Obstacles", "Params", "Path", "PlannerParams", "RelaxationParams",
    "RewardParams", "Scenario", "SimConfig", "TrackingParams", "Trajectory", "ValidationError", "VehicleParams",
    "VehicleState", "compare", "concatenate_scenarios", "dynamics", "evaluate", "from_arrays", "geometry",
    "gradcheck", "load_results", "loop", "make_path", "objectives", "obstacles", "paper_road", "parameter_names",
    "path", "random_road", "relaxed", "reward", "rollout", "run_sweep", "samplers", "scenarios", "sectors",
    "sensitivity", "stack_params", "stack_scenarios", "tune", "tuning",
]
