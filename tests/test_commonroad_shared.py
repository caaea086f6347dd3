"""The five recorded CommonRoad scenarios of ``../shared/scenarios/commonroad/`` (issue 13's acceptance).

Skipped, with the reason, where the folder is absent (a fresh clone) or commonroad-io is not installed; CI has
both. The expectations come from commonroad-io's own objects, read here independently of the loader.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

import jaxavoid
from jaxavoid.model.road import signed_edge_distance

SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "scenarios" / "commonroad"
FILES = sorted(SHARED.glob("*.xml")) if SHARED.is_dir() else []

pytestmark = [
    pytest.mark.skipif(len(FILES) != 5, reason=f"the five shared CommonRoad scenarios are not in {SHARED}"),
    # A9 stores uncertain states: the loader says so (checked below), the other tests need not hear it
    pytest.mark.filterwarnings("ignore:.*uncertain states:UserWarning"),
]


@pytest.fixture(scope="module")
def commonroad():
    return pytest.importorskip("commonroad.common.file_reader",
                               reason="needs the commonroad extra: pip install -e '.[commonroad]'")


def _open(commonroad, file):
    logging.getLogger("commonroad").setLevel(logging.ERROR)
    return commonroad.CommonRoadFileReader(str(file)).open()


def _centre(position) -> np.ndarray:
    """The recorded centre: the point, or the centre of an uncertain (occupancy) position."""
    if hasattr(position, "rect_center"):  # commonroad-io 2026's rectangle occupancy: a shapely point
        return np.array([position.rect_center.x, position.rect_center.y])
    return np.asarray(position, float)


@pytest.fixture(scope="module")
def at_file_dt(commonroad):
    """Each file loaded at its own dt, with commonroad-io's objects."""
    loaded = {}
    for file in FILES:
        scenario, problems = _open(commonroad, file)
        loaded[file.name] = (jaxavoid.commonroad.read(file, dt=scenario.dt), scenario, problems)
    return loaded


def test_all_five_load_with_the_time_only_goal_following_the_ego_lane(at_file_dt):
    goals = {name: info.goal for name, ((_, info), _, _) in at_file_dt.items()}
    assert goals == {"DEU_A9-3_1_T-1.xml": "time", "USA_Lanker-1_1_T-1.xml": "position",
                     "USA_Peach-4_8_T-1.xml": "position", "USA_US101-3_3_T-1.xml": "position",
                     "USA_US101-4_1_T-1.xml": "position"}
    (_, info), scenario, problems = at_file_dt["DEU_A9-3_1_T-1.xml"]
    network = scenario.lanelet_network
    problem = next(iter(problems.planning_problem_dict.values()))
    assert info.route[0] in network.find_lanelet_by_position([problem.initial_state.position])[0]
    for before, after in zip(info.route, info.route[1:], strict=False):
        assert after in network.find_lanelet_by_id(before).successor


def test_replayed_discs_equal_the_recorded_centres_at_every_recorded_step(at_file_dt):
    for name, ((loaded, info), scenario, _) in at_file_dt.items():
        position = np.asarray(loaded.recording.position, float)
        valid = np.asarray(loaded.recording.valid)
        checked = 0
        for obstacle in scenario.dynamic_obstacles:
            rows = info.obstacle_ids == obstacle.obstacle_id
            assert rows.any(), (name, obstacle.obstacle_id)
            states = [obstacle.initial_state] + list(obstacle.prediction.trajectory.state_list)
            for state in states:
                step = int(state.time_step) - info.start_step
                assert valid[step, rows].all(), (name, obstacle.obstacle_id, step)
                error = np.linalg.norm(position[step, rows].mean(axis=0) - _centre(state.position))
                assert error < 1e-3, (name, obstacle.obstacle_id, step, error)
                checked += 1
            last = int(states[-1].time_step) - info.start_step
            assert not valid[last + 1:, rows].any()  # gone once its record ends
        assert checked > 100, name


def test_the_ego_starts_on_the_road_and_positional_goals_lie_on_the_path(at_file_dt):
    import shapely

    for name, ((loaded, info), _, problems) in at_file_dt.items():
        problem = problems.planning_problem_dict[info.planning_problem_id]
        start = np.asarray(problem.initial_state.position, float)
        np.testing.assert_allclose(np.asarray(loaded.vehicle.position), start, atol=1e-4)
        assert float(loaded.vehicle.heading) == pytest.approx(float(problem.initial_state.orientation), abs=1e-6)
        assert float(signed_edge_distance(loaded.edges, loaded.vehicle.position)) > 0.0, name
        if info.goal == "position":
            region = problem.goal.state_list[0].position.shapely_object
            path = shapely.LineString(np.asarray(loaded.path.points, float))
            assert region.distance(shapely.Point(*np.asarray(loaded.path.goal, float))) < 1e-3, name
            assert path.intersects(region.buffer(1e-3)), name


def test_every_method_runs_all_five_in_one_batched_evaluate(commonroad):
    batch, infos = jaxavoid.commonroad.read_many(FILES, dt=0.05)
    assert batch.count == 5 and batch.obstacles.capacity >= 64
    config = jaxavoid.SimConfig(dt=0.05, horizon=60, obstacle_capacity=batch.obstacles.capacity)
    for method in jaxavoid.planners.METHODS:
        metrics = jaxavoid.evaluate(batch, config=config.replace(method=method)).metrics
        outcomes = np.stack([np.asarray(metrics.success), np.asarray(metrics.collision),
                             np.asarray(metrics.off_road), np.asarray(metrics.timeout)])
        np.testing.assert_array_equal(outcomes.sum(axis=0), 1)
        hit = np.asarray(metrics.collision_obstacle)
        np.testing.assert_array_equal(hit >= 0, np.asarray(metrics.collision))
        for row, info in enumerate(infos):
            if hit[row] >= 0:
                assert info.obstacle_ids[hit[row]] >= 0  # a real obstacle, not padding


def test_no_ego_starts_in_overlap_and_a9_warns_of_its_uncertain_states(commonroad):
    from jaxavoid.model.footprints import ego_clearances
    from jaxavoid.recorded import checks

    with pytest.warns(UserWarning, match="DEU_A9-3_1_T-1.xml: uncertain states"):
        batch, infos = jaxavoid.commonroad.read_many(FILES, dt=0.1)
    for row, info in enumerate(infos):
        assert checks.start_overlaps(info) == [], info.scenario_id  # shapely on commonroad-io's occupancies
        scene = batch[row]
        ours = ego_clearances(scene.footprints, scene.obstacles, 0, scene.vehicle.position, scene.vehicle.heading)
        assert float(np.min(np.asarray(ours))) > 0.0, info.scenario_id


def test_collisions_are_true_rectangle_overlaps_and_the_goal_test_agrees_with_is_reached(commonroad):
    """The four NGSIM files at their own dt 0.1 s (every step one of the files'), the paper's method for 6 s:
    each collision is checked with shapely on commonroad-io's occupancy of the obstacle hit, and each rollout
    that reaches a positional goal with ``GoalRegion.is_reached`` at every step."""
    from jaxavoid.recorded import checks

    files = [f for f in FILES if f.name.startswith("USA_")]
    batch, infos = jaxavoid.commonroad.read_many(files, dt=0.1)
    config = jaxavoid.SimConfig(dt=0.1, horizon=60, obstacle_capacity=batch.obstacles.capacity, record=True)
    import jax

    episode = jax.device_get(jaxavoid.evaluate(batch, config=config))
    metrics, vehicle = episode.metrics, episode.trajectory.vehicle
    collisions = reached = 0
    for row, info in enumerate(infos):
        steps = int(metrics.steps[row])
        x, y, heading, speed = (np.asarray(getattr(vehicle, n))[row, :steps] for n in ("x", "y", "heading", "speed"))
        if metrics.collision[row]:
            hit = int(info.obstacle_ids[int(metrics.collision_obstacle[row])])
            assert checks.collision_is_overlap(info, hit, steps * 0.1, x[-1], y[-1], heading[-1]), info.scenario_id
            collisions += 1
        if metrics.success[row]:
            goal = jax.tree_util.tree_map(lambda leaf, r=row: leaf[r], batch.goal)
            compared, differ = checks.goal_agreement(info, goal, np.arange(1, steps + 1) * 0.1, x, y, heading, speed)
            assert compared == steps and differ == 0, info.scenario_id
            reached += 1
    assert collisions >= 1 and reached >= 1  # both checks ran
