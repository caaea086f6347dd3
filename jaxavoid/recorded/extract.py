"""What jaxavoid takes from commonroad-io's objects: the ego's start, the goal, the route, the obstacles' records.

Read by attribute (duck typing) so that no commonroad-io class is imported here. Uncertain values (A9 stores
positions as occupancy sets and orientations and speeds as intervals) are taken at their centre: the centroid of
the occupancy, the midpoint of the interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxavoid.core.validation import ValidationError
from jaxavoid.recorded.discs import MAX_DISCS, polygon_disc, rectangle_discs
from jaxavoid.recorded.lanelets import find_route, follow_lane, is_drivable, project


def point_of(value) -> np.ndarray:
    """(2,) a position: an array, or the centroid of an occupancy (uncertain position)."""
    shape = getattr(value, "shapely_object", None)
    if shape is not None:
        return np.array([shape.centroid.x, shape.centroid.y], float)
    return np.asarray(value, float).reshape(2)


def scalar_of(value) -> float | None:
    """A number, the midpoint of an interval (``start``, ``end``), or None."""
    if value is None:
        return None
    if hasattr(value, "start") and hasattr(value, "end"):
        return 0.5 * (float(value.start) + float(value.end))
    return float(value)


def time_of(value) -> int:
    """A time step, or the start of a time-step interval."""
    return int(value.start) if hasattr(value, "start") else int(value)


@dataclass(frozen=True)
class Track:
    """One obstacle's record: ``times`` (K,) s from the planning problem's start, ``position`` (K, 2) of its
    reference point, ``heading`` (K,), ``speed`` (K,) or None; its disc cover ``centres`` (n, 2) in the body frame
    and ``radius``; ``static`` (stays for ever); ``box``, its rectangle (half length, half width, centre offset x,
    y in the body frame, angle) or None for other shapes; ``steps`` (K,) its file time steps; ``uncertain``, some
    state was an occupancy set or an interval."""

    obstacle_id: int
    times: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray | None
    centres: np.ndarray
    radius: float
    static: bool
    box: tuple | None = None
    steps: np.ndarray | None = None
    uncertain: bool = False


def is_uncertain(state) -> bool:
    """Whether a state stores a position as an occupancy set or a value as an interval."""
    values = [getattr(state, name, None) for name in ("position", "orientation", "velocity")]
    return any(hasattr(v, "shapely_object") or (hasattr(v, "start") and hasattr(v, "end")) for v in values)


def shape_box(obstacle):
    """A rectangle's (half length, half width, centre offset x, y, angle) in the body frame, or None."""
    shape = obstacle.obstacle_shape
    if not (hasattr(shape, "length") and hasattr(shape, "width")):
        return None
    offset = (np.asarray(shape.center, float) if hasattr(shape, "center")
              else np.array([-float(getattr(shape, "origin_x_shift", 0.0)), 0.0]))
    return (0.5 * float(shape.length), 0.5 * float(shape.width), float(offset[0]), float(offset[1]),
            float(getattr(shape, "orientation", 0.0) or 0.0))


def shape_discs(file, obstacle, max_discs: int = MAX_DISCS) -> tuple[np.ndarray, float]:
    """The disc cover of an obstacle's shape in its body frame: rectangles (2026: ``width``, ``length``,
    ``origin_x_shift``; 2024: ``center`` and ``orientation`` too), circles, polygons."""
    shape = obstacle.obstacle_shape
    if hasattr(shape, "length") and hasattr(shape, "width"):
        centres, radius = rectangle_discs(float(shape.length), float(shape.width), max_discs)
        angle = float(getattr(shape, "orientation", 0.0) or 0.0)
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        offset = (np.asarray(shape.center, float) if hasattr(shape, "center")
                  else np.array([-float(getattr(shape, "origin_x_shift", 0.0)), 0.0]))
        return centres @ rotation.T + offset, radius
    if hasattr(shape, "radius"):
        centre = np.asarray(getattr(shape, "center", (0.0, 0.0)), float).reshape(1, 2)
        return centre, float(shape.radius)
    if hasattr(shape, "vertices"):
        return polygon_disc(shape.vertices)
    raise ValidationError(f"{file}: obstacle {obstacle.obstacle_id} has a shape jaxavoid cannot cover with discs "
                          f"({type(shape).__name__})")


def track_of(file, obstacle, dt_file: float, start_step: int, static: bool, max_discs: int = MAX_DISCS) -> Track:
    """An obstacle's :class:`Track`: its initial state and, for a dynamic one, its trajectory's states."""
    states = [obstacle.initial_state]
    trajectory = getattr(getattr(obstacle, "prediction", None), "trajectory", None)
    if not static and trajectory is not None:
        states += [s for s in trajectory.state_list if time_of(s.time_step) > time_of(states[0].time_step)]
    if not states or states[0] is None:
        raise ValidationError(f"{file}: obstacle {obstacle.obstacle_id} has no state")
    steps = np.array([time_of(s.time_step) for s in states])
    times = (steps - start_step) * dt_file
    position = np.stack([point_of(s.position) for s in states])
    heading = np.array([scalar_of(getattr(s, "orientation", 0.0)) or 0.0 for s in states])
    speeds = [scalar_of(getattr(s, "velocity", None)) for s in states]
    speed = None if any(v is None for v in speeds) else np.array(speeds)
    centres, radius = shape_discs(file, obstacle, max_discs)
    return Track(int(obstacle.obstacle_id), times, position, heading, speed, centres, radius, static,
                 shape_box(obstacle), steps, any(is_uncertain(s) for s in states))


DT_TOLERANCE = 0.25  # a stated dt within this relative gap of the motion's own is accepted


def check_dt(file, tracks: list[Track], dt_file: float, overridden: bool) -> None:
    """Refuse a stated dt that the recorded motion contradicts: over consecutive states (one time step apart)
    of the moving dynamic tracks with speeds, the implied step Σ‖Δp‖ / Σ v̄ (v̄ the mean of the two speeds) must be
    within :data:`DT_TOLERANCE` of ``dt_file``, unless ``file_dt=`` set it (``overridden``)."""
    moved, speed_sum = 0.0, 0.0
    for track in tracks:
        if track.static or track.speed is None or track.steps is None or len(track.steps) < 2:
            continue
        one_step = np.diff(track.steps) == 1
        mean_speed = 0.5 * (track.speed[1:] + track.speed[:-1])
        use = one_step & (mean_speed > 0.5)  # standing still says nothing about the step
        moved += float(np.linalg.norm(np.diff(track.position, axis=0), axis=1)[use].sum())
        speed_sum += float(mean_speed[use].sum())
    if overridden or speed_sum <= 0.0:
        return
    implied = moved / speed_sum
    if abs(implied / dt_file - 1.0) > DT_TOLERANCE:
        raise ValidationError(f"{file}: the stated time step {dt_file:g} s contradicts the recorded motion, whose "
                              f"positions and speeds imply {implied:.3g} s per step; pass file_dt= to override the "
                              "file's dt")


def tracks_of(file, scenario, start_step: int, max_discs: int = MAX_DISCS) -> list[Track]:
    """Every static and dynamic obstacle's :class:`Track`, sorted by id."""
    return tracks_at(file, scenario, scenario.dt, start_step, max_discs)


def tracks_at(file, scenario, dt_file: float, start_step: int, max_discs: int = MAX_DISCS) -> list[Track]:
    """:func:`tracks_of` with the file's time step ``dt_file`` (s)."""
    tracks = [track_of(file, o, dt_file, start_step, True, max_discs) for o in scenario.static_obstacles]
    tracks += [track_of(file, o, dt_file, start_step, False, max_discs) for o in scenario.dynamic_obstacles]
    return sorted(tracks, key=lambda track: track.obstacle_id)


@dataclass(frozen=True)
class Ego:
    """The planning problem's initial state: position (2,), heading, speed, steer, and its time step."""

    position: np.ndarray
    heading: float
    speed: float
    steer: float
    time_step: int


def ego_of(problem) -> Ego:
    state = problem.initial_state
    return Ego(point_of(state.position), scalar_of(state.orientation) or 0.0,
               max(scalar_of(getattr(state, "velocity", 0.0)) or 0.0, 0.0),
               scalar_of(getattr(state, "steering_angle", 0.0)) or 0.0, time_of(state.time_step))


def start_lanelets(file, network, lanelets: dict, ego: Ego) -> list[int]:
    """Drivable lanelets under the ego's start whose direction is within 90° of its heading, best aligned first."""
    found = network.find_lanelet_by_position([ego.position])[0]
    scored = []
    for lanelet_id in found:
        lanelet = lanelets[lanelet_id]
        centre = np.asarray(lanelet.center_vertices, float)
        s = project(centre, ego.position)
        lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centre, axis=0), axis=1))])
        j = int(np.clip(np.searchsorted(lengths, s, side="right") - 1, 0, len(centre) - 2))
        tangent = centre[j + 1] - centre[j]
        misalignment = abs(np.angle(np.exp(1j * (np.arctan2(tangent[1], tangent[0]) - ego.heading))))
        if is_drivable(lanelet) and misalignment < 0.5 * np.pi:
            scored.append((misalignment, int(lanelet_id)))
    if not scored:
        raise ValidationError(f"{file}: the ego's start {tuple(np.round(ego.position, 2))} lies on no drivable "
                              "lanelet in its direction")
    return [lanelet_id for _, lanelet_id in sorted(scored)]


def goal_shapes(problem) -> list:
    """The occupancies of the goal's first positional state (an occupancy group gives its members); [] for a
    goal without position."""
    for state in problem.goal.state_list:
        position = getattr(state, "position", None)
        if position is not None:
            return list(getattr(position, "shapes", None) or [position])
    return []


def goal_route(file, network, lanelets: dict, problem, starts: list[int]):
    """(route, goal point (2,) or None): the route to the goal's lanelets and the centre of the goal shape on its
    last lanelet; for a goal without position, the ego's lane and its successors."""
    shapes = goal_shapes(problem)
    if not shapes:
        return follow_lane(lanelets, starts[0]), None
    centres = [point_of(shape) for shape in shapes]
    on_goal = network.find_lanelet_by_position(centres)
    goal_ids = {int(i) for ids in on_goal for i in ids}
    known = getattr(problem.goal, "lanelets_of_goal_position", None) or {}
    goal_ids |= {int(i) for ids in known.values() for i in ids}
    route = find_route(lanelets, starts, goal_ids)
    if route is None:
        raise ValidationError(f"{file}: no route from the ego's lanelet {starts[0]} to the goal (lanelets "
                              f"{sorted(goal_ids) or 'none under the goal region'}) of planning problem "
                              f"{problem.planning_problem_id}")
    last = lanelets[route[-1][0]]
    centre = np.asarray(last.center_vertices, float)
    distance = [np.min(np.linalg.norm(centre - point, axis=1)) for point in centres]
    return route, centres[int(np.argmin(distance))]
