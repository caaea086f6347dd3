"""Scenarios: a global path, padded moving obstacles and the vehicle's initial state.

Builders:

- :func:`from_arrays` — one scenario from plain arrays (validated, padded to the obstacle capacity).
- :func:`paper_road` — the paper's §2 test road: 150 m straight, v_max 15 m/s, one obstacle per scenario placed at
  each given distance ahead of the vehicle (a parked car, a slower car in the lane, or a crossing pedestrian).
- :func:`random_road` — ``count`` random roads from a PRNG key, generated in one vectorised call: gently curved
  paths, and parked, crossing, oncoming and same-direction obstacles at random places and speeds.

Every builder returns a batched :class:`Scenario` (leading axis = scenarios) except :func:`from_arrays`
(unbatched; :func:`stack_scenarios` batches a list).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.core.validation import (
    ANY,
    MAX_SEED,
    NON_NEGATIVE,
    POSITIVE,
    Interval,
    ValidationError,
    check_float,
    check_int,
    check_shape,
    check_values,
    host_array,
)
from jaxavoid.model.dynamics import VehicleState
from jaxavoid.model.footprints import Footprints
from jaxavoid.model.obstacles import Obstacles, Recording
from jaxavoid.model.padding import with_lane_traffic
from jaxavoid.model.params import SimConfig
from jaxavoid.model.path import Path, make_path, point_at
from jaxavoid.model.road import RoadEdges, edges_from_polylines, offset_edges
from jaxavoid.model.scenario_checks import (
    shape_text,
    validate_edges,
    validate_footprints,
    validate_goal,
    validate_lanes,
    validate_limits,
    validate_recording,
)
from jaxavoid.model.scene_rules import GoalRegion, SceneLimits
from jaxavoid.model.traffic import LaneTraffic, follow_lanes, lane_obstacles

ROAD_LENGTH = 150.0  # m, the paper's test section
# tan δ must stay finite: the bicycle step clips δ to ±max_steer only after using the initial one.
STEER_RANGE = Interval(-math.pi / 2, math.pi / 2, low_open=True, high_open=True)
LANE_WIDTH = 3.5  # m


@pytree_dataclass
class Scenario:
    """One scenario, or a batch with a leading axis S on every leaf.

    Attributes:
        path: the global path (:class:`~jaxavoid.model.path.Path`), points (M, 2).
        obstacles: (N, 2)/(N,) padded obstacles, N = ``SimConfig.obstacle_capacity``.
        vehicle: initial :class:`~jaxavoid.model.dynamics.VehicleState`.
        subtarget_s: initial arc length s_0 of the sub-target, m.
        edges: the road's :class:`~jaxavoid.model.road.RoadEdges`, (2, K, 2) segments per side; None for an open
            area (no road: nothing is off the road, and the planners see no edges).
        recording: recorded obstacles to replay (:class:`~jaxavoid.model.obstacles.Recording`, (T, N, ...) rows);
            None (synthetic scenes): the obstacles move at constant velocity (eq 10). With a recording,
            ``obstacles`` holds its first row.
        obstacle_ids: (N,) int32, the id (in the source file) of the obstacle each row covers, −1 for padding;
            None for synthetic scenes.
        limits, goal, footprints: a recorded scene's speed limit and CommonRoad goal region
            (:mod:`jaxavoid.model.scene_rules`) and its exact shapes (:mod:`jaxavoid.model.footprints`); None
            (synthetic scenes): ``Params`` set the speeds, the path's end is the goal, everything is a disc.
        lanes: :class:`~jaxavoid.model.traffic.LaneTraffic`, (N, ...) rows of cars that follow their lane (generated
            roads with edges); None: every row moves at constant velocity (eq 10).
    """

    path: Path
    obstacles: Obstacles
    vehicle: VehicleState
    subtarget_s: Any
    edges: RoadEdges | None = None
    recording: Recording | None = None
    obstacle_ids: Any = None
    limits: SceneLimits | None = None
    goal: GoalRegion | None = None
    footprints: Footprints | None = None
    lanes: LaneTraffic | None = None

    def __getitem__(self, index) -> Scenario:
        """Select scenarios of a batch (an int gives one unbatched scenario)."""
        return jax.tree_util.tree_map(lambda x: x[index], self)

    @property
    def count(self) -> int:
        """S, the number of scenarios of a batch."""
        return int(np.shape(self.subtarget_s)[0])


def stack_scenarios(scenarios) -> Scenario:
    """Batch unbatched scenarios of equal shapes along a new leading axis."""
    scenarios = list(scenarios)
    if not scenarios:
        raise ValidationError("stack_scenarios needs at least one scenario")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *scenarios)


def concatenate_scenarios(batches) -> Scenario:
    """Join batches of one kind and of equal sizes M, N, K along the scenario axis; lane traffic is reconciled
    (:func:`~jaxavoid.model.padding.with_lane_traffic`)."""
    try:
        return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *with_lane_traffic(list(batches)))
    except (TypeError, ValueError) as error:
        raise ValidationError(f"concatenate_scenarios needs batches of one kind (recorded or not, edges or not) "
                              f"and equal M, N, K (see pad_scenarios): {error}") from None


def validate_scenario(scenario: Scenario, config: SimConfig, *, batched: bool) -> int:
    """Refuse wrong shapes, NaN/inf, negative radii or speeds, and degenerate paths; returns S (1 if unbatched)."""
    if not isinstance(scenario, Scenario):
        raise ValidationError(f"scenario must be a jaxavoid.Scenario, got {type(scenario).__name__}")
    lead = (None,) if batched else ()
    if batched and np.ndim(scenario.subtarget_s) != 1:
        raise ValidationError(f"scenarios must have a leading scenario axis: subtarget_s must have shape (S,), "
                              f"got {np.shape(scenario.subtarget_s)} (use rollout for one scenario)")
    count = int(np.shape(scenario.subtarget_s)[0]) if batched else 1
    if batched and count < 1:
        raise ValidationError("scenarios must hold at least one scenario (S >= 1)")
    lead = (count,) if batched else ()
    capacity = config.obstacle_capacity
    points = scenario.path.points
    if np.ndim(points) != len(lead) + 2 or np.shape(points)[-1] != 2:
        raise ValidationError(f"path.points must have shape {shape_text(lead + ('M', 2))}, got {np.shape(points)}")
    m = np.shape(points)[-2]
    if m < 2:
        raise ValidationError(f"path.points must hold at least 2 points (M >= 2), got M = {m}")
    checks = [
        ("path.points", points, lead + (m, 2), ANY),
        ("path.arc_length", scenario.path.arc_length, lead + (m,), NON_NEGATIVE),
        ("path.tangent", scenario.path.tangent, lead + (m - 1, 2), ANY),
        ("obstacles.position", scenario.obstacles.position, lead + (capacity, 2), ANY),
        ("obstacles.velocity", scenario.obstacles.velocity, lead + (capacity, 2), ANY),
        ("obstacles.radius", scenario.obstacles.radius, lead + (capacity,), NON_NEGATIVE),
        ("vehicle.x", scenario.vehicle.x, lead, ANY),
        ("vehicle.y", scenario.vehicle.y, lead, ANY),
        ("vehicle.heading", scenario.vehicle.heading, lead, ANY),
        ("vehicle.speed", scenario.vehicle.speed, lead, NON_NEGATIVE),
        ("vehicle.steer", scenario.vehicle.steer, lead, STEER_RANGE),
        ("subtarget_s", scenario.subtarget_s, lead, NON_NEGATIVE),
    ]
    for name, value, shape, allowed in checks:
        if np.shape(value) != shape:
            hint = f" (config.obstacle_capacity is {capacity})" if name.startswith("obstacles") else ""
            raise ValidationError(f"{name} must have shape {shape_text(shape)}, got {np.shape(value)}{hint}")
        unit = {"vehicle.speed": "m/s", "vehicle.steer": "rad", "vehicle.heading": "rad"}.get(
            name, "m" if "radius" in name or name == "subtarget_s" else "")
        check_values(name, value, allowed, unit=unit)
    if np.shape(scenario.obstacles.valid) != lead + (capacity,):
        raise ValidationError(f"obstacles.valid must have shape {shape_text(lead + (capacity,))}, "
                              f"got {np.shape(scenario.obstacles.valid)}")
    valid = host_array("obstacles.valid", scenario.obstacles.valid, dtype=None)
    if valid is not None and valid.dtype != np.bool_:
        raise ValidationError(f"obstacles.valid must be boolean, got dtype {valid.dtype}")
    if scenario.edges is not None:
        validate_edges(scenario.edges, lead)
    if scenario.recording is not None:
        validate_recording(scenario.recording, lead, capacity)
    if scenario.lanes is not None:
        if scenario.recording is not None:
            raise ValidationError("a scenario holds a recording or lane traffic, not both (lanes must be None)")
        validate_lanes(scenario.lanes, lead, capacity)
    if scenario.limits is not None:
        validate_limits(scenario.limits, lead)
    if scenario.goal is not None:
        validate_goal(scenario.goal, lead)
    if scenario.footprints is not None:
        validate_footprints(scenario.footprints, lead, capacity)
    if scenario.obstacle_ids is not None and np.shape(scenario.obstacle_ids) != lead + (capacity,):
        raise ValidationError(f"obstacle_ids must have shape {shape_text(lead + (capacity,))}, "
                              f"got {np.shape(scenario.obstacle_ids)}")
    length = host_array("path.arc_length", scenario.path.arc_length)
    if length is not None and np.any(length[..., -1] <= 0.0):
        raise ValidationError("path.points must hold at least 2 distinct points (path length > 0 m)")
    return count


def _road_offsets(lane_width: float, lanes: tuple[int, int]) -> tuple[float, float]:
    """(left, right) edge offsets from the path, m: the ego lane centred on the path, ``lanes`` = (lanes to its
    left, lanes to its right)."""
    check_float("lane_width", lane_width, POSITIVE, unit="m")
    if not (isinstance(lanes, (tuple, list)) and len(lanes) == 2):
        raise ValidationError(f"lanes must be a pair (lanes left of the ego lane, lanes right of it), got {lanes!r}")
    check_int("lanes (left)", lanes[0], 0)
    check_int("lanes (right)", lanes[1], 0)
    return lane_width * (0.5 + lanes[0]), lane_width * (0.5 + lanes[1])


def _float_dtype():
    return jax.dtypes.canonicalize_dtype(jnp.float64)


def from_arrays(path_points, obstacle_position=None, obstacle_velocity=None, obstacle_radius=None, *,
                capacity: int = 8, start_speed: float = 10.0, start_heading: float | None = None,
                start_position=None, start_steer: float = 0.0, subtarget_s: float = 7.0, left_edge=None,
                right_edge=None, edge_capacity: int | None = None) -> Scenario:
    """One scenario from plain arrays.

    Args:
        path_points: (M, 2), M ≥ 2 with at least two distinct points.
        obstacle_position, obstacle_velocity: (K, 2) with K ≤ ``capacity`` (omitted: no obstacles).
        obstacle_radius: (K,) m, ≥ 0 (a scalar is broadcast).
        capacity: N, rows after padding; padding rows are invalid.
        start_speed: m/s, ≥ 0. start_heading: rad (default: the path's initial tangent).
        start_position: (2,) (default: the path's first point). subtarget_s: initial sub-target arc length, m.
        left_edge, right_edge: the road's boundary polylines, (M_l, 2) and (M_r, 2) points in the driving direction
            (the road to the right of the left one, to the left of the right one); both omitted: an open area.
        edge_capacity: K, segments per side after padding (default: the longer polyline's segment count).
    """
    check_int("capacity", capacity, 1)
    points = host_array("path_points", path_points)
    check_shape("path_points", points, (None, 2))
    if points.shape[0] < 2:
        raise ValidationError(f"path_points must hold at least 2 points (M >= 2), got M = {points.shape[0]}")
    check_values("path_points", points)
    if not np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) > 0.0):
        raise ValidationError("path_points must hold at least 2 distinct points (path length > 0 m)")
    if obstacle_position is None:
        position = np.zeros((0, 2))
    else:
        position = host_array("obstacle_position", obstacle_position)
        check_shape("obstacle_position", position, (None, 2))
    count = position.shape[0]
    velocity = np.zeros((count, 2)) if obstacle_velocity is None else host_array("obstacle_velocity",
                                                                                 obstacle_velocity)
    check_shape("obstacle_velocity", velocity, (count, 2))
    radius = np.full((count,), 1.0) if obstacle_radius is None else host_array("obstacle_radius", obstacle_radius)
    radius = np.broadcast_to(radius, (count,)) if radius.ndim == 0 else radius
    check_shape("obstacle_radius", radius, (count,))
    if count > capacity:
        raise ValidationError(f"obstacle count must be <= capacity ({capacity}), got {count} obstacles")
    check_values("obstacle_position", position)
    check_values("obstacle_velocity", velocity)
    check_values("obstacle_radius", radius, NON_NEGATIVE, unit="m")
    check_float("start_speed", start_speed, NON_NEGATIVE, unit="m/s")
    check_float("start_steer", start_steer, STEER_RANGE, unit="rad")
    check_float("subtarget_s", subtarget_s, NON_NEGATIVE, unit="m")
    pad = capacity - count
    dtype = _float_dtype()
    path = make_path(jnp.asarray(points, dtype))
    if start_position is None:
        start = points[0]
    else:
        start = host_array("start_position", start_position)
        check_shape("start_position", start, (2,))
        check_values("start_position", start)
    if start_heading is None:
        start_heading = float(np.arctan2(path.tangent[0, 1], path.tangent[0, 0]))
    check_float("start_heading", start_heading, ANY, unit="rad")
    obstacles = Obstacles(
        position=jnp.asarray(np.concatenate([position, np.zeros((pad, 2))]), dtype),
        velocity=jnp.asarray(np.concatenate([velocity, np.zeros((pad, 2))]), dtype),
        radius=jnp.asarray(np.concatenate([radius, np.zeros(pad)]), dtype),
        valid=jnp.asarray(np.arange(capacity) < count),
    )
    vehicle = VehicleState(*(jnp.asarray(v, dtype) for v in (start[0], start[1], start_heading, start_speed,
                                                               start_steer)))
    edges = _edges_from_arrays(left_edge, right_edge, edge_capacity, dtype)
    return Scenario(path=path, obstacles=obstacles, vehicle=vehicle, subtarget_s=jnp.asarray(subtarget_s, dtype),
                    edges=edges)


def _edges_from_arrays(left_edge, right_edge, edge_capacity, dtype) -> RoadEdges | None:
    if left_edge is None and right_edge is None:
        return None
    polylines = []
    for name, points in (("left_edge", left_edge), ("right_edge", right_edge)):
        if points is None:
            polylines.append(None)
            continue
        points = host_array(name, points)
        check_shape(name, points, (None, 2))
        if points.shape[0] < 2:
            raise ValidationError(f"{name} must hold at least 2 points, got {points.shape[0]}")
        check_values(name, points, unit="m")
        polylines.append(points)
    needed = max(0 if p is None else p.shape[0] - 1 for p in polylines)
    capacity = needed if edge_capacity is None else edge_capacity
    check_int("edge_capacity", capacity, max(needed, 1))
    return edges_from_polylines(polylines[0], polylines[1], capacity, dtype)


OBSTACLE_KINDS = ("static", "vehicle", "pedestrian")


def paper_road(obstacle_distances=(30.0, 20.0, 10.0), *, kind: str = "pedestrian", obstacle_speed: float | None = None,
               obstacle_radius: float | None = None, lateral_offset: float = 0.0, start_speed: float = 10.0,
               capacity: int = 8, road_length: float = ROAD_LENGTH, lane_width: float = LANE_WIDTH,
               lanes: tuple[int, int] = (1, 0), road: bool = False) -> Scenario:
    """The paper's §2 road: one scenario per distance, each with one obstacle that many metres ahead of the vehicle.

    The road runs from (0, 0) to (``road_length``, 0); the vehicle starts at the origin at ``start_speed``.

    Args:
        obstacle_distances: metres between the vehicle and the obstacle at t = 0, one scenario each (> 0).
        kind: ``"static"`` (a parked car, radius 1.0 m, in the lane at ``lateral_offset``), ``"vehicle"`` (a slower
            car in the lane driving +x at ``obstacle_speed``, default 5 m/s, radius 1.0 m) or ``"pedestrian"`` (radius
            0.4 m, starting 4 m to the right of the lane centre and crossing to the left at ``obstacle_speed``,
            default 1.5 m/s: it reaches the lane centre about 2.7 s later).
        lane_width, lanes: the carriageway: the ego lane centred on the path, ``lanes`` = (lanes to its left, lanes
            to its right); the default is the ego lane and the oncoming lane to its left, edges 1.75 m right and
            5.25 m left of the path, with ``road=True`` (off by default for now); ``road=False``: an open area.
    """
    if kind not in OBSTACLE_KINDS:
        raise ValidationError(f"kind must be one of {list(OBSTACLE_KINDS)}, got {kind!r}")
    distances = host_array("obstacle_distances", obstacle_distances)
    if distances.ndim != 1 or distances.size == 0:
        raise ValidationError(f"obstacle_distances must be a non-empty 1-D sequence, got shape {distances.shape}")
    check_values("obstacle_distances", distances, POSITIVE, unit="m")
    check_float("road_length", road_length, POSITIVE, unit="m")
    defaults = {"static": (0.0, 1.0), "vehicle": (5.0, 1.0), "pedestrian": (1.5, 0.4)}[kind]
    speed = defaults[0] if obstacle_speed is None else obstacle_speed
    radius = defaults[1] if obstacle_radius is None else obstacle_radius
    check_float("obstacle_speed", speed, NON_NEGATIVE, unit="m/s")
    check_float("obstacle_radius", radius, NON_NEGATIVE, unit="m")
    path = np.array([[0.0, 0.0], [road_length, 0.0]])
    left_offset, right_offset = _road_offsets(lane_width, lanes)
    edges = {"left_edge": path + [0.0, left_offset], "right_edge": path - [0.0, right_offset]} if road else {}
    scenarios = []
    for distance in distances:
        if kind == "pedestrian":
            position, velocity = [distance, lateral_offset - 4.0], [0.0, speed]
        elif kind == "vehicle":
            position, velocity = [distance, lateral_offset], [speed, 0.0]
        else:
            position, velocity = [distance, lateral_offset], [0.0, 0.0]
        scenarios.append(from_arrays(path, [position], [velocity], [radius], capacity=capacity,
                                     start_speed=start_speed, **edges))
    return stack_scenarios(scenarios)


def random_road(key, count: int, *, num_obstacles: int | tuple[int, int] = (4, 8), capacity: int = 8,
                road_length: float = ROAD_LENGTH, curvature_amplitude: float = 4.0, path_points: int = 16,
                start_speed: tuple[float, float] = (8.0, 12.0),
                kind_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
                crossing_speed: tuple[float, float] = (0.5, 2.5), oncoming_speed: tuple[float, float] = (3.0, 10.0),
                same_direction_speed: tuple[float, float] = (2.0, 6.0), lane_width: float = LANE_WIDTH,
                lanes: tuple[int, int] = (1, 0), road: bool = False, lane_traffic: bool | None = None) -> Scenario:
    """``count`` random road scenarios from ``key``, generated in one vectorised call (no Python loop).

    Each path runs ``road_length`` metres along x with a lateral sine of random amplitude in
    [0, ``curvature_amplitude``] m and wavelength in [100, 300] m, as ``path_points`` vertices. Each scenario holds a
    random number of obstacles in ``num_obstacles`` (an int, or an inclusive (low, high) range), padded to
    ``capacity``, each of one kind drawn with probabilities proportional to ``kind_weights`` (parked, crossing,
    oncoming, same direction):

    - parked: radius 0.8–1.2 m, at rest, lateral offset up to ±2 m from the path, moved inward where needed so
      that the whole car stands on the carriageway;
    - crossing: a pedestrian or cyclist, radius 0.3–0.6 m, starting 3–8 m to one side and crossing at
      ``crossing_speed`` (m/s, a (low, high) range);
    - oncoming: a car, radius 1.0 m, in the opposite lane (+3.5 m) driving toward the vehicle at ``oncoming_speed``;
    - same direction: a slower car, radius 1.0 m, in the lane driving at ``same_direction_speed``.

    Obstacles start between min(25 m, L/5) and min(140 m, 0.95·L) along the path (arc length), so no scenario
    starts in collision. The vehicle starts on the path's first point at a speed drawn from ``start_speed``.

    The road (``road=True``; off by default until every planner meets the road's targets): edges parallel to the
    path, the ego lane of ``lane_width`` centred on it and
    ``lanes`` = (lanes to its left, to its right) beside it; by default the oncoming lane to the left, so the right
    edge is 1.75 m right of the path and the left edge 5.25 m left of it. Crossing pedestrians start on the right
    shoulder (outside the right edge) or in the oncoming lane.

    ``lane_traffic`` (default: ``road``): oncoming and same-direction cars follow their lane at a constant speed
    along it (:mod:`jaxavoid.model.traffic`) instead of moving at constant velocity; parked cars and crossing
    pedestrians keep eq 10.
    """
    check_int("count", count, 1)
    check_int("capacity", capacity, 1)
    check_int("path_points", path_points, 2)
    if not isinstance(num_obstacles, (int, np.integer)) and not (
            isinstance(num_obstacles, (tuple, list)) and len(num_obstacles) == 2):
        raise ValidationError(f"num_obstacles must be an integer or a (low, high) pair, got {num_obstacles!r}")
    low, high = (num_obstacles, num_obstacles) if isinstance(num_obstacles, (int, np.integer)) else num_obstacles
    check_int("num_obstacles (low)", low, 0)
    check_int("num_obstacles (high)", high, low)
    if high > capacity:
        raise ValidationError(f"num_obstacles must be <= capacity ({capacity}), got up to {high}")
    check_float("road_length", road_length, POSITIVE, unit="m")
    check_float("curvature_amplitude", curvature_amplitude, NON_NEGATIVE, unit="m")
    speeds = tuple(_speed_range(name, value) for name, value in (
        ("start_speed", start_speed), ("crossing_speed", crossing_speed), ("oncoming_speed", oncoming_speed),
        ("same_direction_speed", same_direction_speed)))
    weights = host_array("kind_weights", kind_weights)
    check_shape("kind_weights", weights, (4,))
    check_values("kind_weights", weights, NON_NEGATIVE)
    if not weights.sum() > 0.0:
        raise ValidationError("kind_weights must have a positive sum (weights of parked, crossing, oncoming, same "
                              f"direction), got {tuple(weights.tolist())}")
    offsets = _road_offsets(lane_width, lanes) if road else None
    follow = bool(road if lane_traffic is None else lane_traffic)
    key = _random_key(key)
    return _random_road(key, count, low, high, capacity, float(road_length), float(curvature_amplitude), path_points,
                        speeds, tuple(float(w) for w in weights / weights.sum()), offsets, follow)


def _random_key(key):
    """A PRNG key from a key (typed or raw uint32 array) or an integer seed in [0, MAX_SEED]."""
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        if not 0 <= key <= MAX_SEED:
            raise ValidationError(f"key must be a jax.random.key or an integer seed in [0, {MAX_SEED}], got {key!r}")
        return jax.random.key(int(key))
    if isinstance(key, (jax.Array, np.ndarray)) and (jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
                                                     or key.dtype == np.uint32):
        return jnp.asarray(key)
    raise ValidationError(f"key must be a jax.random.key or an integer seed in [0, {MAX_SEED}], got "
                          f"{type(key).__name__}")


def _speed_range(name: str, value) -> tuple[float, float]:
    pair = host_array(name, value)
    check_shape(name, pair, (2,))
    check_values(name, pair, NON_NEGATIVE, unit="m/s")
    if not pair[0] <= pair[1]:
        raise ValidationError(f"{name} must be a (low, high) range with low <= high, got {tuple(pair.tolist())}")
    return float(pair[0]), float(pair[1])


@partial(jax.jit, static_argnums=tuple(range(1, 12)))
def _random_road(key, count, low, high, capacity, road_length, amplitude, path_points, speeds, weights, offsets,
                 follow):
    dtype = _float_dtype()
    keys = jax.random.split(key, count)
    return jax.vmap(lambda k: _one_random_road(k, low, high, capacity, road_length, amplitude, path_points,
                                               speeds, weights, offsets, follow, dtype))(keys)


def _one_random_road(key, low, high, capacity, road_length, amplitude, path_points, speeds, weights, offsets,
                     follow, dtype):
    keys = jax.random.split(key, 11)
    k_amp, k_wave, k_phase, k_count, k_kind, k_s, k_side, k_lat, k_speed, k_radius, k_start = keys
    uniform = partial(jax.random.uniform, dtype=dtype)
    x = jnp.linspace(0.0, road_length, path_points, dtype=dtype)
    wave = uniform(k_wave, (), minval=100.0, maxval=300.0)
    phase = uniform(k_phase, (), minval=0.0, maxval=2 * math.pi)
    y = uniform(k_amp, (), maxval=amplitude) * (jnp.sin(2 * math.pi * x / wave + phase) - jnp.sin(phase))
    path = make_path(jnp.stack([x, y], axis=-1))

    number = jax.random.randint(k_count, (), low, high + 1)
    valid = jnp.arange(capacity) < number
    kind = jax.random.choice(k_kind, 4, (capacity,), p=jnp.asarray(weights, dtype))
    s = uniform(k_s, (capacity,), minval=min(25.0, 0.2 * road_length), maxval=min(140.0, 0.95 * road_length))
    base, tangent = jax.vmap(point_at, in_axes=(None, 0))(path, s)
    normal = jnp.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)  # to the left
    side = jnp.where(jax.random.bernoulli(k_side, 0.5, (capacity,)), 1.0, -1.0).astype(dtype)
    unit_lat = uniform(k_lat, (capacity,))
    unit_speed = uniform(k_speed, (capacity,))
    unit_radius = uniform(k_radius, (capacity,))
    parked, crossing, oncoming = kind == 0, kind == 1, kind == 2
    lateral = jnp.where(parked, side * 2.0 * unit_lat,
                        jnp.where(crossing, side * (3.0 + 5.0 * unit_lat),
                                  jnp.where(oncoming, LANE_WIDTH, 0.0)))
    (start_low, start_high), crossing_range, oncoming_range, same_range = speeds

    def within(bounds):
        return bounds[0] + (bounds[1] - bounds[0]) * unit_speed

    speed = jnp.where(parked, 0.0, jnp.where(crossing, within(crossing_range),
                                             jnp.where(oncoming, within(oncoming_range), within(same_range))))
    direction = jnp.where(crossing[:, None], -side[:, None] * normal,
                          jnp.where(oncoming[:, None], -tangent, tangent))
    radius = jnp.where(parked, 0.8 + 0.4 * unit_radius, jnp.where(crossing, 0.3 + 0.3 * unit_radius, 1.0))
    if offsets is not None:  # a parked car stands wholly on the carriageway
        lateral = jnp.where(parked, jnp.clip(lateral, -offsets[1] + radius, offsets[0] - radius), lateral)
    position = base + lateral[:, None] * normal
    obstacles = Obstacles(
        position=jnp.where(valid[:, None], position, 0.0),
        velocity=jnp.where(valid[:, None], speed[:, None] * direction, 0.0),
        radius=jnp.where(valid, radius, 0.0).astype(dtype),
        valid=valid,
    )
    traffic = None
    if follow:  # the cars in a lane start where they would, then keep to the lane
        traffic = follow_lanes(path.points, lateral, s, jnp.where(oncoming, -speed, speed),
                               valid & ~parked & ~crossing)
        obstacles = lane_obstacles(obstacles, traffic, jnp.zeros((), dtype))
    heading = jnp.arctan2(path.tangent[0, 1], path.tangent[0, 0])
    zero = jnp.zeros((), dtype)
    vehicle = VehicleState(x=path.points[0, 0], y=path.points[0, 1], heading=heading,
                           speed=uniform(k_start, (), minval=start_low, maxval=start_high), steer=zero)
    edges = None if offsets is None else offset_edges(path.points, offsets[0], offsets[1])
    return Scenario(path=path, obstacles=obstacles, vehicle=vehicle, subtarget_s=jnp.full((), 7.0, dtype),
                    edges=edges, lanes=traffic)
