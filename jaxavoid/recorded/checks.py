"""Rollouts on recorded scenes checked against commonroad-io's own geometry and goal test (host side).

- :func:`start_overlaps`: the ego's rectangle (CommonRoad vehicle type 2 at the initial state, centred on its
  position) against every obstacle's occupancy at the planning problem's initial time step, with shapely.
- :func:`collision_is_overlap`: the ego's rectangle after the colliding step against the occupancy of the obstacle
  hit at that time step (the simulation step must divide the file's, so that the step is one of the file's).
- :func:`goal_agreement`: at every step of a rollout, jaxavoid's goal test
  (:func:`~jaxavoid.model.scene_rules.goal_reached`) against ``GoalRegion.is_reached`` of the same state.

These need commonroad-io (the ``commonroad`` extra) and read the files again.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.model.footprints import corners
from jaxavoid.model.scene_rules import goal_reached
from jaxavoid.recorded.commonroad import EGO_LENGTH, EGO_WIDTH
from jaxavoid.recorded.files import open_scenario


def ego_polygon(x, y, heading):
    """The ego's rectangle as a shapely polygon."""
    import shapely

    points = np.asarray(corners(jnp.array([x, y]), jnp.asarray(heading), jnp.asarray(0.5 * EGO_LENGTH),
                                jnp.asarray(0.5 * EGO_WIDTH)), float)
    return shapely.Polygon(points)


def _occupancy(obstacle, time_step: int):
    occupancy = obstacle.occupancy_at_time(time_step)
    return None if occupancy is None else getattr(occupancy, "shape", occupancy).shapely_object


def _problem(info):
    scenario, problems = open_scenario(info.file)
    return scenario, problems.planning_problem_dict[info.planning_problem_id]


def start_overlaps(info) -> list[int]:
    """The ids of the obstacles the ego's rectangle overlaps at its initial state."""
    scenario, problem = _problem(info)
    state = problem.initial_state
    ego = ego_polygon(*np.asarray(state.position, float).reshape(2), float(state.orientation))
    hits = []
    for obstacle in scenario.obstacles:
        shape = _occupancy(obstacle, info.start_step)
        if shape is not None and ego.intersects(shape):
            hits.append(int(obstacle.obstacle_id))
    return hits


def collision_is_overlap(info, obstacle_id: int, time: float, x, y, heading) -> bool:
    """Whether the ego's rectangle at (x, y, heading) overlaps obstacle ``obstacle_id`` at ``time`` s after the
    planning problem's start (a whole number of file steps)."""
    scenario, _ = _problem(info)
    step = time / info.file_dt
    if abs(step - round(step)) > 1e-6:
        raise ValueError(f"{time} s is not a time step of {info.file.name} (dt {info.file_dt} s)")
    shape = _occupancy(scenario.obstacle_by_id(obstacle_id), info.start_step + round(step))
    return shape is not None and ego_polygon(x, y, heading).intersects(shape)


def goal_agreement(info, goal, times, x, y, heading, speed) -> tuple[int, int]:
    """(steps compared, steps where the two goal tests differ) along the states (times (K,) s after the start,
    whole file steps) of one rollout; ``goal`` the scene's unbatched GoalRegion."""
    from commonroad.scenario.state import InitialState

    _, problem = _problem(info)
    ours = np.asarray(jax.vmap(goal_reached, in_axes=(None, 0, 0, 0, 0))(
        goal, jnp.stack([jnp.asarray(x), jnp.asarray(y)], axis=-1), jnp.asarray(speed), jnp.asarray(heading),
        jnp.asarray(times)))
    differ = 0
    for k, t in enumerate(times):
        state = InitialState(position=np.array([x[k], y[k]], float), velocity=float(speed[k]),
                             orientation=float(heading[k]), time_step=info.start_step + round(t / info.file_dt))
        differ += bool(problem.goal.is_reached(state)) != bool(ours[k])
    return len(times), differ
