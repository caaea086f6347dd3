"""jaxavoid: the moving-sub-target obstacle-avoidance method as a JAX-vectorised batch evaluator.

The public surface re-exports the building blocks; each concept lives in its own module:
``path`` (global path and sub-target, eq 1–7), ``dynamics`` (bicycle model, eq 8–9, 11), ``obstacles`` (eq 10),
``reward`` (eq 12–17), ``sectors`` (eq 18–20), ``rollout`` (the closed loop and batched evaluation),
``scenarios`` (builders) and ``params`` (parameters and configuration).
"""

from jaxavoid import dynamics, geometry, obstacles, path, reward, scenarios, sectors
from jaxavoid import rollout as rollout_module
from jaxavoid.dynamics import Control, VehicleState
from jaxavoid.obstacles import Obstacles
from jaxavoid.params import (
    Params,
    PlannerParams,
    RewardParams,
    SimConfig,
    TrackingParams,
    VehicleParams,
    parameter_names,
    stack_params,
)
from jaxavoid.path import Path, make_path
from jaxavoid.rollout import Episode, Metrics, Trajectory, evaluate, rollout
from jaxavoid.scenarios import Scenario, from_arrays, paper_road, random_road, stack_scenarios
from jaxavoid.validation import ValidationError

__version__ = "0.1.0"

__all__ = [
    "Control", "Episode", "Metrics", "Obstacles", "Params", "Path", "PlannerParams", "RewardParams", "Scenario",
    "SimConfig", "TrackingParams", "Trajectory", "ValidationError", "VehicleParams", "VehicleState", "dynamics",
    "evaluate", "from_arrays", "geometry", "make_path", "obstacles", "paper_road", "parameter_names", "path",
    "random_road", "reward", "rollout", "rollout_module", "scenarios", "sectors", "stack_params", "stack_scenarios",
]
