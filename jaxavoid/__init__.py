"""jaxavoid: the moving-sub-target obstacle-avoidance method as a JAX-vectorised batch evaluator.

Layers, each importing only the ones before it (``tests/test_architecture.py`` checks this):

- ``core``: geometry, validation, pytrees, JAX configuration, device meshes, atomic files;
- ``model``: parameters, path and sub-target (eq 1–7), bicycle model (eq 8–9, 11), obstacles (eq 10), reward
  (eq 12–17), scenarios, metrics;
- ``recorded``: importers of recorded traffic (CommonRoad), scenario files;
- ``suites``: graded scenario families and named benchmark suites;
- ``planners``: one module per planner, hard and relaxed side by side (free sectors eq 18–20, APF, DWA, direct),
  behind one protocol and a registry;
- ``sim``: the closed loop, one ``lax.scan`` for every mode, and batched ``evaluate``;
- ``rl``: learning environments and training;
- ``experiments``: the paper's comparison, sweeps, samplers, sensitivity indices, tuning, objectives, gradient
  checks, statistics and storage;
- ``viz``: figures (the only layer that imports matplotlib);
- ``cli``: the command line (the only layer that imports argparse).

``import jaxavoid`` loads the layers up to ``sim`` (JAX and NumPy only); ``experiments``, ``viz`` and their heavy
dependencies (pandas, pyarrow, optax, SALib, tqdm, matplotlib) load when first used, and so does
``jaxavoid.commonroad`` (CommonRoad scenarios in, solutions out; commonroad-io from the ``commonroad`` extra).
"""

from __future__ import annotations

import importlib as _importlib

from jaxavoid.core.config import configure_at_import as _configure_at_import
from jaxavoid.core.config import configure_cpu
from jaxavoid.core.version import __version__ as __version__

_configure_at_import()

from jaxavoid.core.validation import ValidationError  # noqa: E402
from jaxavoid.model.dynamics import Control, VehicleState  # noqa: E402
from jaxavoid.model.metrics import Metrics  # noqa: E402
from jaxavoid.model.obstacles import Obstacles  # noqa: E402
from jaxavoid.model.params import (  # noqa: E402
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
from jaxavoid.model.path import Path, make_path  # noqa: E402
from jaxavoid.model.scenarios import (  # noqa: E402
    Scenario,
    concatenate_scenarios,
    from_arrays,
    paper_road,
    random_road,
    stack_scenarios,
)
from jaxavoid.sim.loop import Episode, Trajectory, evaluate, rollout  # noqa: E402

# Public modules of earlier versions, and the heavy parts, by their new homes; imported on first use (PEP 562).
_LAZY_MODULES = {
    "geometry": "jaxavoid.core.geometry", "validation": "jaxavoid.core.validation",
    "params": "jaxavoid.model.params", "path": "jaxavoid.model.path", "dynamics": "jaxavoid.model.dynamics",
    "obstacles": "jaxavoid.model.obstacles", "reward": "jaxavoid.model.reward",
    "scenarios": "jaxavoid.model.scenarios", "metrics": "jaxavoid.model.metrics",
    "sectors": "jaxavoid.planners.free_sectors", "apf": "jaxavoid.planners.apf", "dwa": "jaxavoid.planners.dwa",
    "planners": "jaxavoid.planners", "loop": "jaxavoid.sim.loop", "relaxed": "jaxavoid.sim.soft",
    "compare": "jaxavoid.experiments.compare", "gradcheck": "jaxavoid.experiments.gradcheck",
    "objectives": "jaxavoid.experiments.objectives", "samplers": "jaxavoid.experiments.samplers",
    "sensitivity": "jaxavoid.experiments.sensitivity", "sweep": "jaxavoid.experiments.sweep",
    "tuning": "jaxavoid.experiments.tuning", "viz": "jaxavoid.viz", "suites": "jaxavoid.suites",
    "commonroad": "jaxavoid.recorded.commonroad",  # needs the extra: pip install 'jaxavoid[commonroad]'
}
_LAZY_FUNCTIONS = {
    "load_results": ("jaxavoid.experiments.sweep_storage", "load_results"),
    "run_sweep": ("jaxavoid.experiments.sweep", "run_sweep"),
    "tune": ("jaxavoid.experiments.tuning", "tune"),
    "load_policy": ("jaxavoid.rl.policy_file", "load_policy"),
    "suite": ("jaxavoid.suites.registry", "suite"),
    "save_scenarios": ("jaxavoid.recorded.scene_file", "save_scenarios"),
    "load_scenarios": ("jaxavoid.recorded.scene_file", "load_scenarios"),
}


def __getattr__(name: str):
    if name in _LAZY_MODULES:
        module = _importlib.import_module(_LAZY_MODULES[name])
    elif name in _LAZY_FUNCTIONS:
        home, attribute = _LAZY_FUNCTIONS[name]
        module = getattr(_importlib.import_module(home), attribute)
    else:
        raise AttributeError(f"module 'jaxavoid' has no attribute {name!r}")
    globals()[name] = module
    return module


def __dir__():
    return sorted(set(globals()) | set(_LAZY_MODULES) | set(_LAZY_FUNCTIONS))


__all__ = [
    "Control", "Episode", "Metrics", "Obstacles", "Params", "Path", "PlannerParams", "RelaxationParams",
    "RewardParams", "Scenario", "SimConfig", "TrackingParams", "Trajectory", "ValidationError", "VehicleParams",
    "VehicleState", "commonroad", "compare", "concatenate_scenarios", "configure_cpu", "dynamics", "evaluate",
    "from_arrays", "geometry", "gradcheck", "load_policy", "load_results", "load_scenarios", "loop", "make_path",
    "objectives", "obstacles", "paper_road", "parameter_names", "path", "random_road", "relaxed", "reward",
    "rollout", "run_sweep", "samplers", "save_scenarios", "scenarios", "sectors", "sensitivity", "stack_params",
    "stack_scenarios", "suite", "suites", "tune", "tuning",
]
