"""CommonRoad scenarios as jaxavoid Scenarios: ``jaxavoid.commonroad`` (needs ``pip install 'jaxavoid[commonroad]'``,
commonroad-io 2026.1; ``import jaxavoid`` never loads it).

    scenario = jaxavoid.commonroad.load("USA_US101-3_3_T-1.xml", dt=0.05)          # one Scenario
    batch = jaxavoid.commonroad.load_many(files, dt=0.05)                          # (S, ...), padded
    episode = jaxavoid.evaluate(batch, config=SimConfig(dt=0.05, obstacle_capacity=batch.obstacles.capacity))

What a file becomes (the first planning problem, by id):

- **the global path**: the centre lines of the route from the ego's lanelet to the goal's (a shortest search over
  successors and same-direction neighbours, :mod:`jaxavoid.recorded.lanelets`), from the ego's projection to the
  goal region's centre projected onto the last centre line, so the path ends inside a positional goal; a goal with
  time only follows the ego's lane and its successors; a positional goal that no route reaches is refused. The
  vertices are thinned (Douglas–Peucker, :data:`PATH_TOLERANCE`).
- **the road edges**: the outer boundaries of the route's carriageway, same-direction neighbours included,
  thinned with :data:`EDGE_TOLERANCE`.
- **the ego's start**: the planning problem's initial state (position, orientation, speed; steering 0 unless
  given); the sub-target starts ``subtarget_s`` metres along the path.
- **the obstacles**: every static and dynamic obstacle as discs (:mod:`jaxavoid.recorded.discs`), replayed from
  the record resampled to ``dt`` (:mod:`jaxavoid.recorded.resample`): a ``Scenario.recording`` of (T, N, ...) rows
  and ``Scenario.obstacle_ids``, each disc's obstacle id. A disc moves with its obstacle's recorded velocity
  v·(cos θ, sin θ), which is what the planners predict with (finite differences where the file has no speeds).

:func:`read` and :func:`read_many` also return what the tables, figures and solution files need
(:class:`RecordedInfo`).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path as FilePath

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.validation import POSITIVE, ValidationError, check_float
from jaxavoid.model.footprints import COVERED, DISC, RECTANGLE, Footprints
from jaxavoid.model.obstacles import Obstacles, Recording
from jaxavoid.model.padding import pad_axis
from jaxavoid.model.params import TrackingParams
from jaxavoid.model.road import RoadEdges
from jaxavoid.model.scenarios import Scenario, from_arrays, stack_scenarios
from jaxavoid.model.scene_rules import GoalRegion, SceneLimits
from jaxavoid.recorded.discs import MAX_DISCS, place_discs
from jaxavoid.recorded.extract import Track, check_dt, ego_of, goal_route, is_uncertain, start_lanelets, tracks_at
from jaxavoid.recorded.files import check_file, open_scenario
from jaxavoid.recorded.lanelets import route_edges, route_path
from jaxavoid.recorded.resample import resample_track, simulation_steps
from jaxavoid.recorded.rules import goal_arrays, goal_rows, goal_sizes, route_speed_limit
from jaxavoid.recorded.simplify import simplify

PATH_TOLERANCE = 0.02  # m: the thinned path stays this close to the centre lines
EDGE_TOLERANCE = 0.02  # m: the same for the road edges
DEFAULT_SUBTARGET_S = 7.0  # m, as for the synthetic roads
# The ego's footprint: CommonRoad's vehicle type 2 (BMW 320i), the type the solution files name.
EGO_LENGTH, EGO_WIDTH = 4.508, 1.610  # m


@dataclasses.dataclass(frozen=True)
class RecordedInfo:
    """Host facts of one loaded file: ``file``, ``scenario_id`` (the benchmark id), ``planning_problem_id``,
    ``file_dt`` (s), ``start_step`` (the planning problem's initial time step), ``goal`` ("position" or "time"),
    ``route`` (lanelet ids), ``obstacle_ids`` (N,) per disc (−1 padding) and ``lanelets``, each lanelet's outline
    (K, 2) for figures."""

    file: FilePath
    scenario_id: str
    planning_problem_id: int
    file_dt: float
    start_step: int
    goal: str
    route: tuple[int, ...]
    obstacle_ids: np.ndarray
    lanelets: tuple[np.ndarray, ...]


@dataclasses.dataclass(frozen=True)
class _Scene:
    """One file on the host, before padding to a batch's common sizes."""

    info: RecordedInfo
    path: np.ndarray
    left: list
    right: list
    ego: object
    position: np.ndarray  # (T, N, 2)
    velocity: np.ndarray  # (T, N, 2)
    valid: np.ndarray  # (T, N)
    persistent: np.ndarray  # (N,)
    radius: np.ndarray  # (N,)
    shapes: tuple  # (kind (N,), half length (N,), half width (N,), centre (T, N, 2), heading (T, N))
    speed_limit: float  # m/s, NaN where the map gives none
    goal: list  # rows of recorded.rules.goal_rows


def _discs(tracks: list[Track], dt: float):
    """(T, N, 2) positions and velocities, (T, N) valid, (N,) persistent, radius and ids of every track's discs,
    and their exact shapes (the ``_Scene.shapes`` tuple): a rectangle on its obstacle's first row."""
    ends = [track.times[-1] for track in tracks if not track.static]
    steps = simulation_steps(max(ends, default=0.0), dt)
    columns = []
    for track in tracks:
        position, heading, speed, valid = resample_track(track.times, track.position, track.heading,
                                                         np.zeros_like(track.heading) if track.speed is None
                                                         else track.speed, dt, steps)
        if track.static:
            valid = np.ones(steps, bool)
        velocity = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        if track.speed is None and not track.static and valid.sum() > 1:
            velocity = np.gradient(position, dt, axis=0)  # no recorded speed: the record's own motion
        centres = place_discs(track.centres, position, heading)  # (T, n, 2)
        count = centres.shape[1]
        columns.append((centres, np.repeat(velocity[:, None], count, 1), np.repeat(valid[:, None], count, 1),
                        np.full(count, track.static), np.full(count, track.radius),
                        np.full(count, track.obstacle_id), *_box_columns(track.box, position, heading, count)))
    if not columns:
        empty = np.zeros((steps, 0))
        return (np.zeros((steps, 0, 2)), np.zeros((steps, 0, 2)), empty.astype(bool), np.zeros(0, bool),
                np.zeros(0), np.zeros(0, np.int64),
                (np.zeros(0, np.int32), np.zeros(0), np.zeros(0), np.zeros((steps, 0, 2)), empty))
    joined = [np.concatenate(parts, axis=1 if parts[0].ndim > 1 else 0)
              for parts in zip(*columns, strict=True)]
    return (*joined[:6], tuple(joined[6:]))


def _box_columns(box, position, heading, count: int):
    """A track's shape columns for its ``count`` rows: kind (n,), half length, half width (n,), centre (T, n, 2)
    and heading (T, n) of its rectangle (the first row; the others are covered), or its discs."""
    steps = position.shape[0]
    if box is None:
        return (np.full(count, DISC, np.int32), np.zeros(count), np.zeros(count), np.zeros((steps, count, 2)),
                np.zeros((steps, count)))
    half_length, half_width, offset_x, offset_y, angle = box
    cos, sin = np.cos(heading), np.sin(heading)
    centre = position + np.stack([cos * offset_x - sin * offset_y, sin * offset_x + cos * offset_y], axis=-1)
    kind = np.full(count, COVERED, np.int32)
    kind[0] = RECTANGLE
    return (kind, np.full(count, half_length), np.full(count, half_width), np.repeat(centre[:, None], count, 1),
            np.repeat((heading + angle)[:, None], count, 1))


def _scene(path: str | os.PathLike, dt: float, max_discs: int, file_dt: float | None = None) -> _Scene:
    file = check_file(path)
    scenario, problems = open_scenario(file)
    if not problems.planning_problem_dict:
        raise ValidationError(f"{file}: the scenario has no planning problem")
    problem = problems.planning_problem_dict[min(problems.planning_problem_dict)]
    ego = ego_of(problem)
    network = scenario.lanelet_network
    lanelets = {int(lanelet.lanelet_id): lanelet for lanelet in network.lanelets}
    starts = start_lanelets(file, network, lanelets, ego)
    route, goal_point = goal_route(file, network, lanelets, problem, starts)
    points = simplify(route_path(lanelets, route, ego.position, goal_point), PATH_TOLERANCE)
    if points.shape[0] < 2:
        raise ValidationError(f"{file}: the route from the ego's start to the goal has no length")
    left, right = route_edges(lanelets, route)
    step = float(scenario.dt) if file_dt is None else file_dt
    tracks = tracks_at(file, scenario, step, ego.time_step, max_discs)
    check_dt(file, tracks, step, file_dt is not None)
    if is_uncertain(problem.initial_state) or any(track.uncertain for track in tracks):
        warnings.warn(f"{file}: uncertain states (occupancy sets, intervals) are taken at the centre of the "
                      "occupancy and the midpoints of the intervals", stacklevel=3)
    position, velocity, valid, persistent, radius, ids, shapes = _discs(tracks, dt)
    outlines = tuple(np.concatenate([np.asarray(lanelet.left_vertices, float),
                                     np.asarray(lanelet.right_vertices, float)[::-1]])
                     for lanelet in network.lanelets)
    info = RecordedInfo(file=file, scenario_id=str(scenario.scenario_id),
                        planning_problem_id=int(problem.planning_problem_id), file_dt=step,
                        start_step=ego.time_step, goal="time" if goal_point is None else "position",
                        route=tuple(lanelet_id for lanelet_id, _ in route), obstacle_ids=ids.astype(np.int32),
                        lanelets=outlines)
    return _Scene(info, points, [simplify(p, EDGE_TOLERANCE) for p in left],
                  [simplify(p, EDGE_TOLERANCE) for p in right], ego, position, velocity, valid, persistent, radius,
                  shapes, route_speed_limit(network, lanelets, route), goal_rows(problem, ego.time_step, step))


def _edges(polylines_by_side, capacity: int, dtype) -> RoadEdges:
    """RoadEdges of every segment of each side's polylines, padded to ``capacity`` per side."""
    starts, ends, valids = [], [], []
    for polylines in polylines_by_side:
        start = np.concatenate([p[:-1] for p in polylines] or [np.zeros((0, 2))])
        end = np.concatenate([p[1:] for p in polylines] or [np.zeros((0, 2))])
        pad = np.zeros((capacity - start.shape[0], 2))
        starts.append(np.concatenate([start, pad]))
        ends.append(np.concatenate([end, pad]))
        valids.append(np.arange(capacity) < start.shape[0])
    return RoadEdges(start=jnp.asarray(np.stack(starts), dtype), end=jnp.asarray(np.stack(ends), dtype),
                     valid=jnp.asarray(np.stack(valids)))


def _segments(polylines) -> int:
    return sum(p.shape[0] - 1 for p in polylines)


@dataclasses.dataclass(frozen=True)
class _Sizes:
    """A batch's common sizes: T steps, N disc rows, M path points, K edge segments per side, G goal rows of V
    vertices."""

    steps: int
    capacity: int
    points: int
    edges: int
    goal_rows: int
    goal_vertices: int


def _sizes(scenes, capacity: int | None = None) -> _Sizes:
    count = max(max(scene.radius.shape[0] for scene in scenes), 1)
    if capacity is not None and capacity < count:
        raise ValidationError(f"capacity must be >= {count}, the most discs in a scene, got {capacity}")
    goals = [goal_sizes(scene.goal) for scene in scenes]
    return _Sizes(steps=max(scene.position.shape[0] for scene in scenes),
                  capacity=count if capacity is None else capacity,
                  points=max(scene.path.shape[0] for scene in scenes),
                  edges=max(max(max(_segments(scene.left), _segments(scene.right)) for scene in scenes), 1),
                  goal_rows=max(g[0] for g in goals), goal_vertices=max(g[1] for g in goals))


def _assemble(scene: _Scene, sizes: _Sizes, subtarget_s: float) -> Scenario:
    """One Scenario of a scene at the common ``sizes``."""
    steps, capacity = sizes.steps, sizes.capacity
    path = pad_axis(scene.path, sizes.points, 0, "edge")  # zero-length segments at the goal change nothing
    # A recording holds its last row after its end (invalid): the rows of later steps repeat it.
    position = pad_axis(pad_axis(scene.position, steps, 0, "edge"), capacity, 1)
    velocity = pad_axis(pad_axis(scene.velocity, steps, 0, "edge"), capacity, 1)
    valid = pad_axis(pad_axis(scene.valid, steps, 0), capacity, 1).copy()
    valid[scene.valid.shape[0]:, :scene.persistent.shape[0]] |= scene.persistent  # static rows stay
    persistent = pad_axis(scene.persistent, capacity, 0)
    radius = pad_axis(scene.radius, capacity, 0)
    ids = np.concatenate([scene.info.obstacle_ids, np.full(capacity - scene.radius.shape[0], -1, np.int32)])
    ego = scene.ego
    # The sub-target starts at least the cruise gap ρ* = v_0 / k_v ahead, so that a fast ego keeps its speed.
    start_gap = max(subtarget_s, ego.speed / float(TrackingParams().speed_gain))
    base = from_arrays(path, capacity=capacity, start_speed=ego.speed, start_heading=ego.heading,
                       start_position=ego.position, start_steer=ego.steer, subtarget_s=start_gap)
    dtype = base.path.points.dtype
    recording = Recording(position=jnp.asarray(position, dtype), velocity=jnp.asarray(velocity, dtype),
                          valid=jnp.asarray(valid), persistent=jnp.asarray(persistent))
    obstacles = Obstacles(recording.position[0], recording.velocity[0], jnp.asarray(radius, dtype),
                          recording.valid[0])
    kind, half_length, half_width, centre, heading = scene.shapes
    footprints = Footprints(
        kind=jnp.asarray(pad_axis(kind, capacity, 0)),
        half_length=jnp.asarray(pad_axis(half_length, capacity, 0), dtype),
        half_width=jnp.asarray(pad_axis(half_width, capacity, 0), dtype),
        centre=jnp.asarray(pad_axis(pad_axis(centre, steps, 0, "edge"), capacity, 1), dtype),
        heading=jnp.asarray(pad_axis(pad_axis(heading, steps, 0, "edge"), capacity, 1), dtype),
        ego_half_length=jnp.asarray(0.5 * EGO_LENGTH, dtype), ego_half_width=jnp.asarray(0.5 * EGO_WIDTH, dtype))
    goal = {name: jnp.asarray(value, dtype if value.dtype == np.float64 else None) for name, value in
            goal_arrays(scene.goal, sizes.goal_rows, sizes.goal_vertices).items()}
    return dataclasses.replace(base, obstacles=obstacles,
                               edges=_edges((scene.left, scene.right), sizes.edges, dtype), recording=recording,
                               obstacle_ids=jnp.asarray(ids, jnp.int32),
                               limits=SceneLimits(speed_limit=jnp.asarray(scene.speed_limit, dtype)),
                               goal=GoalRegion(**goal), footprints=footprints)


def _batch(scenes, sizes: _Sizes, subtarget_s: float) -> tuple[Scenario, list[RecordedInfo]]:
    batch = stack_scenarios([_assemble(scene, sizes, subtarget_s) for scene in scenes])
    infos = [dataclasses.replace(scene.info, obstacle_ids=np.asarray(ids))
             for scene, ids in zip(scenes, jax.device_get(batch.obstacle_ids), strict=True)]
    return batch, infos


def read_many(paths, *, dt: float, capacity: int | None = None, max_discs: int = MAX_DISCS,
              subtarget_s: float = DEFAULT_SUBTARGET_S, file_dt: float | None = None, group: bool = False):
    """Every file of ``paths`` as one batched Scenario (leading axis S, in the given order) and their
    :class:`RecordedInfo`. Scenes are padded to common sizes: the longest recording T, the most discs N (or
    ``capacity``, at least that), the longest path M, the most edge segments per side K, the largest goal.

    Args:
        paths: CommonRoad XML files. dt: the simulation step, s; it must equal the ``SimConfig.dt`` of the run.
        capacity: N, disc rows after padding (default: the largest scene's count). max_discs: discs per rectangle.
        subtarget_s: the sub-target's initial arc length, m (at least v_0 / k_v, the cruise gap at the ego's
            speed). file_dt: the recordings' time step, s, instead of the files' own (their stated dt is checked
            against their motion and refused where it contradicts it, :func:`~jaxavoid.recorded.extract.check_dt`).
        group: return :class:`~jaxavoid.recorded.groups.Groups` instead, batches of similar sizes
            (:mod:`jaxavoid.recorded.groups`), so no scene is padded to the largest one.
    """
    check_float("dt", dt, POSITIVE, unit="s")
    if file_dt is not None:
        check_float("file_dt", file_dt, POSITIVE, unit="s")
    paths = list(paths)
    if not paths:
        raise ValidationError("commonroad.load_many needs at least one file")
    scenes = [_scene(path, dt, max_discs, file_dt) for path in paths]
    if group:
        from jaxavoid.recorded.groups import group_scenes

        return group_scenes(scenes, lambda members: _batch(members, _sizes(members, capacity), subtarget_s))
    return _batch(scenes, _sizes(scenes, capacity), subtarget_s)


def read(path: str | os.PathLike, *, dt: float, **options) -> tuple[Scenario, RecordedInfo]:
    """One file as an unbatched Scenario and its :class:`RecordedInfo` (options as for :func:`read_many`)."""
    batch, infos = read_many([path], dt=dt, **options)
    return batch[0], infos[0]


def load(path: str | os.PathLike, *, dt: float, **options) -> Scenario:
    """One CommonRoad file as an unbatched :class:`~jaxavoid.model.scenarios.Scenario` (module docstring); bad
    files raise :class:`~jaxavoid.core.validation.ValidationError` naming the file and the problem."""
    return read(path, dt=dt, **options)[0]


def load_many(paths, *, dt: float, group: bool = False, **options):
    """CommonRoad files as one batched Scenario padded to common sizes (:func:`read_many`), or with
    ``group=True`` as :class:`~jaxavoid.recorded.groups.Groups` of similar sizes."""
    loaded = read_many(paths, dt=dt, group=group, **options)
    return loaded if group else loaded[0]


def expand_paths(paths) -> list[FilePath]:
    """Files and folders as a sorted list of files: a folder gives its ``*.xml`` files (not recursively)."""
    files: list[FilePath] = []
    for path in paths:
        path = FilePath(path)
        files += sorted(path.glob("*.xml")) if path.is_dir() else [path]
    return files
