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
from pathlib import Path as FilePath

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.validation import POSITIVE, ValidationError, check_float
from jaxavoid.model.obstacles import Obstacles, Recording
from jaxavoid.model.road import RoadEdges
from jaxavoid.model.scenarios import Scenario, from_arrays, stack_scenarios
from jaxavoid.recorded.discs import MAX_DISCS, place_discs
from jaxavoid.recorded.extract import Track, ego_of, goal_route, start_lanelets, tracks_of
from jaxavoid.recorded.files import check_file, open_scenario
from jaxavoid.recorded.lanelets import route_edges, route_path
from jaxavoid.recorded.resample import resample_track, simulation_steps
from jaxavoid.recorded.simplify import simplify

PATH_TOLERANCE = 0.02  # m: the thinned path stays this close to the centre lines
EDGE_TOLERANCE = 0.02  # m: the same for the road edges
DEFAULT_SUBTARGET_S = 7.0  # m, as for the synthetic roads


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


def _discs(tracks: list[Track], dt: float):
    """(T, N, 2) positions and velocities, (T, N) valid, (N,) persistent, radius and ids of every track's discs."""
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
                        np.full(count, track.obstacle_id)))
    if not columns:
        return (np.zeros((steps, 0, 2)), np.zeros((steps, 0, 2)), np.zeros((steps, 0), bool), np.zeros(0, bool),
                np.zeros(0), np.zeros(0, np.int64))
    position, velocity, valid, persistent, radius, ids = zip(*columns, strict=True)
    return (np.concatenate(position, axis=1), np.concatenate(velocity, axis=1), np.concatenate(valid, axis=1),
            np.concatenate(persistent), np.concatenate(radius), np.concatenate(ids))


def _scene(path: str | os.PathLike, dt: float, max_discs: int) -> _Scene:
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
    tracks = tracks_of(file, scenario, ego.time_step, max_discs)
    position, velocity, valid, persistent, radius, ids = _discs(tracks, dt)
    outlines = tuple(np.concatenate([np.asarray(lanelet.left_vertices, float),
                                     np.asarray(lanelet.right_vertices, float)[::-1]])
                     for lanelet in network.lanelets)
    info = RecordedInfo(file=file, scenario_id=str(scenario.scenario_id),
                        planning_problem_id=int(problem.planning_problem_id), file_dt=float(scenario.dt),
                        start_step=ego.time_step, goal="time" if goal_point is None else "position",
                        route=tuple(lanelet_id for lanelet_id, _ in route), obstacle_ids=ids.astype(np.int32),
                        lanelets=outlines)
    return _Scene(info, points, [simplify(p, EDGE_TOLERANCE) for p in left],
                  [simplify(p, EDGE_TOLERANCE) for p in right], ego, position, velocity, valid, persistent, radius)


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


def _pad(array, size: int, axis: int, mode: str = "zero"):
    """``array`` padded along ``axis`` to ``size``: zeros (False), or repeats of its last entry (``"edge"``)."""
    missing = size - array.shape[axis]
    if missing <= 0:
        return array
    widths = [(0, 0)] * array.ndim
    widths[axis] = (0, missing)
    return np.pad(array, widths, mode="edge" if mode == "edge" and array.shape[axis] else "constant")


def _assemble(scene: _Scene, steps: int, capacity: int, points: int, edge_capacity: int,
              subtarget_s: float) -> Scenario:
    """One Scenario of a scene at the common sizes: T steps, N discs, M path points, K edge segments."""
    path = _pad(scene.path, points, 0, "edge")  # repeated last points: zero-length segments change nothing
    # A recording holds its last row after its end (invalid): the rows of later steps repeat it.
    position = _pad(_pad(scene.position, steps, 0, "edge"), capacity, 1)
    velocity = _pad(_pad(scene.velocity, steps, 0, "edge"), capacity, 1)
    valid = _pad(_pad(scene.valid, steps, 0), capacity, 1).copy()
    valid[scene.valid.shape[0]:, :scene.persistent.shape[0]] |= scene.persistent  # static rows stay
    persistent = _pad(scene.persistent, capacity, 0)
    radius = _pad(scene.radius, capacity, 0)
    ids = np.concatenate([scene.info.obstacle_ids, np.full(capacity - scene.radius.shape[0], -1, np.int32)])
    ego = scene.ego
    base = from_arrays(path, capacity=capacity, start_speed=ego.speed, start_heading=ego.heading,
                       start_position=ego.position, start_steer=ego.steer, subtarget_s=subtarget_s)
    dtype = base.path.points.dtype
    recording = Recording(position=jnp.asarray(position, dtype), velocity=jnp.asarray(velocity, dtype),
                          valid=jnp.asarray(valid), persistent=jnp.asarray(persistent))
    obstacles = Obstacles(recording.position[0], recording.velocity[0], jnp.asarray(radius, dtype),
                          recording.valid[0])
    return dataclasses.replace(base, obstacles=obstacles, edges=_edges((scene.left, scene.right), edge_capacity,
                                                                       dtype),
                               recording=recording, obstacle_ids=jnp.asarray(ids, jnp.int32))


def read_many(paths, *, dt: float, capacity: int | None = None, max_discs: int = MAX_DISCS,
              subtarget_s: float = DEFAULT_SUBTARGET_S) -> tuple[Scenario, list[RecordedInfo]]:
    """Every file of ``paths`` as one batched Scenario (leading axis S, in the given order) and their
    :class:`RecordedInfo`. Scenes are padded to common sizes: the longest recording T, the most discs N (or
    ``capacity``, at least that), the longest path M and the most edge segments per side K.

    Args:
        paths: CommonRoad XML files. dt: the simulation step, s; it must equal the ``SimConfig.dt`` of the run.
        capacity: N, disc rows after padding (default: the largest scene's count). max_discs: discs per rectangle.
        subtarget_s: the sub-target's initial arc length, m.
    """
    check_float("dt", dt, POSITIVE, unit="s")
    paths = list(paths)
    if not paths:
        raise ValidationError("commonroad.load_many needs at least one file")
    scenes = [_scene(path, dt, max_discs) for path in paths]
    count = max(max(scene.radius.shape[0] for scene in scenes), 1)
    if capacity is not None and capacity < count:
        raise ValidationError(f"capacity must be >= {count}, the most discs in a scene, got {capacity}")
    capacity = count if capacity is None else capacity
    steps = max(scene.position.shape[0] for scene in scenes)
    points = max(scene.path.shape[0] for scene in scenes)
    edge_capacity = max(max(_segments(scene.left), _segments(scene.right)) for scene in scenes)
    batch = stack_scenarios([_assemble(scene, steps, capacity, points, max(edge_capacity, 1), subtarget_s)
                             for scene in scenes])
    infos = [dataclasses.replace(scene.info, obstacle_ids=np.asarray(ids))
             for scene, ids in zip(scenes, jax.device_get(batch.obstacle_ids), strict=True)]
    return batch, infos


def read(path: str | os.PathLike, *, dt: float, **options) -> tuple[Scenario, RecordedInfo]:
    """One file as an unbatched Scenario and its :class:`RecordedInfo` (options as for :func:`read_many`)."""
    batch, infos = read_many([path], dt=dt, **options)
    return batch[0], infos[0]


def load(path: str | os.PathLike, *, dt: float, **options) -> Scenario:
    """One CommonRoad file as an unbatched :class:`~jaxavoid.model.scenarios.Scenario` (module docstring); bad
    files raise :class:`~jaxavoid.core.validation.ValidationError` naming the file and the problem."""
    return read(path, dt=dt, **options)[0]


def load_many(paths, *, dt: float, **options) -> Scenario:
    """CommonRoad files as one batched Scenario padded to common sizes (:func:`read_many`)."""
    return read_many(paths, dt=dt, **options)[0]


def expand_paths(paths) -> list[FilePath]:
    """Files and folders as a sorted list of files: a folder gives its ``*.xml`` files (not recursively)."""
    files: list[FilePath] = []
    for path in paths:
        path = FilePath(path)
        files += sorted(path.glob("*.xml")) if path.is_dir() else [path]
    return files
