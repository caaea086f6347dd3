"""Rollouts out as CommonRoad solution files (commonroad-io's writer; the ``commonroad`` extra).

A solution is the ego's trajectory as states of the kinematic single-track model "KS" (x, y, δ, v, ψ), the same
system as the paper's eq 8, at the *file's* time steps k = k_0 … : the rollout's states at n·Δt (the initial state
and one after each active step) are interpolated to (k − k_0)·Δt_f, linearly for position, steering and speed,
and for the heading after unwrapping it, so that ψ stays continuous as CommonRoad's feasibility checks expect. The
states end with the last file step inside the episode (its goal, collision or horizon).

The vehicle type is :data:`VEHICLE_TYPE`, CommonRoad's vehicle 2, a BMW 320i (length 4.508 m, width 1.610 m,
wheelbase 2.578 m); the cost function is :data:`COST_FUNCTION` (JB1: the time). jaxavoid's own vehicle is a disc
of ``Params.vehicle.radius`` with wheelbase ``Params.vehicle.wheelbase`` (2.7 m by default): the solution names
the nearest CommonRoad type, and part two of the recorded-traffic work gives the ego that type's footprint.
"""

from __future__ import annotations

import os
from pathlib import Path as FilePath

import numpy as np

from jaxavoid.recorded.files import INSTALL_HINT

VEHICLE_TYPE = "BMW_320i"  # commonroad.common.solution.VehicleType
VEHICLE_MODEL = "KS"
COST_FUNCTION = "JB1"


def file_step_states(times, x, y, heading, speed, steer, file_dt: float) -> dict[str, np.ndarray]:
    """The rollout's states (``times`` (H + 1,) s from the start, each other array (H + 1,)) at the file's steps
    j·Δt_f, j = 0 … ⌊t_end / Δt_f⌋: a dict of ``step`` (j) and ``x, y, heading, speed, steer``."""
    times = np.asarray(times, float)
    steps = np.arange(int(np.floor(times[-1] / file_dt + 1e-9)) + 1)
    at = steps * file_dt
    unwrapped = np.unwrap(np.asarray(heading, float))
    return {"step": steps, **{name: np.interp(at, times, np.asarray(value, float)) for name, value in
                             (("x", x), ("y", y), ("heading", unwrapped), ("speed", speed), ("steer", steer))}}


def write_solution(folder: str | os.PathLike, scenario_id: str, planning_problem_id: int, start_step: int,
                   states: dict[str, np.ndarray], *, overwrite: bool = True) -> FilePath:
    """Write one solution file into ``folder`` (created if missing) with commonroad-io's
    ``CommonRoadSolutionWriter`` under its default file name; ``states`` from :func:`file_step_states`, their
    steps counted from the planning problem's ``start_step``. Returns the file's path."""
    try:
        from commonroad.common.common_scenario import ScenarioID
        from commonroad.common.solution import (
            CommonRoadSolutionWriter,
            CostFunction,
            PlanningProblemSolution,
            Solution,
            VehicleModel,
            VehicleType,
        )
        from commonroad.scenario.state import KSState
        from commonroad.scenario.trajectory import Trajectory
    except ImportError as error:
        raise ImportError(INSTALL_HINT) from error
    state_list = [KSState(time_step=int(start_step + step), position=np.array([x, y]), steering_angle=float(steer),
                          velocity=float(speed), orientation=float(heading))
                  for step, x, y, heading, speed, steer in zip(states["step"], states["x"], states["y"],
                                                               states["heading"], states["speed"], states["steer"],
                                                               strict=True)]
    trajectory = Trajectory(initial_time_step=int(start_step + states["step"][0]), state_list=state_list)
    solution = Solution(ScenarioID.from_benchmark_id(scenario_id, "2020a"), [PlanningProblemSolution(
        planning_problem_id=planning_problem_id, vehicle_model=VehicleModel[VEHICLE_MODEL],
        vehicle_type=VehicleType[VEHICLE_TYPE], cost_function=CostFunction[COST_FUNCTION], trajectory=trajectory)])
    folder = FilePath(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name = f"solution_{solution.benchmark_id}.xml"  # the writer's own default name, e.g. KS2:JB1:USA_...:2020a
    CommonRoadSolutionWriter(solution).write_to_file(output_path=str(folder), filename=name, overwrite=overwrite)
    return folder / name


def read_solution(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The first planning problem's states of a solution file, read with commonroad-io's
    ``CommonRoadSolutionReader``: ``step``, ``x``, ``y``, ``heading``, ``speed``, ``steer`` arrays."""
    try:
        from commonroad.common.solution import CommonRoadSolutionReader
    except ImportError as error:
        raise ImportError(INSTALL_HINT) from error
    solution = CommonRoadSolutionReader.open(str(path))
    states = solution.planning_problem_solutions[0].trajectory.state_list
    return {"step": np.array([s.time_step for s in states]),
            "x": np.array([s.position[0] for s in states]), "y": np.array([s.position[1] for s in states]),
            "heading": np.array([s.orientation for s in states]), "speed": np.array([s.velocity for s in states]),
            "steer": np.array([s.steering_angle for s in states])}
