"""Recorded traffic (issue 13): disc covers, resampling, routes, the loader on the hand-written fixture
``tests/data/two_lanes.xml``, replay in the loop, the K nearest discs, ``collision_obstacle``, bad files, solution
files and the command line.

The fixture (CommonRoad 2020a, dt 0.1 s): two same-direction lanes (y ∈ [−3.5, 0] and [0, 3.5]) of lanelets
1 → 3 (right) and 2 → 4 (left), x from 0 to 120 m, and lanelet 5 apart (y ∈ [10, 13.5], connected to nothing);
a parked 4 × 2 m car (id 10) at (40, −1.75); a 4.5 × 1.8 m car (id 20) at (20 + k, 1.75) for k = 0 … 10 (10 m/s);
a pedestrian disc of radius 0.4 m (id 21) at (70, −5 + 0.15·(k − 5)) for k = 5 … 15. The ego starts at
(5, −1.75) heading +x at 8 m/s; the goal is a 6 × 3 m rectangle centred at (100, 1.75), in the left lane.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.model.obstacles import Obstacles, nearest_obstacles, replay_at
from jaxavoid.model.road import signed_edge_distance
from jaxavoid.recorded.discs import place_discs, rectangle_discs
from jaxavoid.recorded.lanelets import find_route, follow_lane
from jaxavoid.recorded.resample import resample_track
from jaxavoid.recorded.simplify import simplify

FIXTURE = Path(__file__).parent / "data" / "two_lanes.xml"


def test_rectangle_cover_is_hand_computed_for_a_car():
    centres, radius = rectangle_discs(4.5, 1.8)
    np.testing.assert_allclose(centres, [[-1.5, 0.0], [0.0, 0.0], [1.5, 0.0]])
    assert radius == pytest.approx(math.hypot(0.75, 0.9))
    square, r = rectangle_discs(2.0, 2.0)
    np.testing.assert_allclose(square, [[0.0, 0.0]])
    assert r == pytest.approx(math.sqrt(2.0))


def test_every_corner_and_point_of_a_rectangle_lies_in_its_discs():
    rng = np.random.default_rng(0)
    for _ in range(300):
        length, width = rng.uniform(0.3, 18.0), rng.uniform(0.3, 3.0)
        heading, centre = rng.uniform(-math.pi, math.pi), rng.uniform(-50, 50, 2)
        discs, radius = rectangle_discs(length, width)
        world = place_discs(discs, centre[None], np.array([heading]))[0]
        local = np.concatenate([[[sx * length / 2, sy * width / 2] for sx in (-1, 1) for sy in (-1, 1)],
                                rng.uniform(-0.5, 0.5, (200, 2)) * [length, width]])
        rotation = np.array([[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]])
        points = local @ rotation.T + centre
        gaps = np.min(np.linalg.norm(points[:, None] - world[None], axis=-1), axis=1) - radius
        assert np.all(gaps <= 1e-9), (length, width, gaps.max())
        assert np.allclose(world.mean(axis=0), centre)  # the discs' mean is the rectangle's centre


def test_headings_resample_through_unit_vectors_and_validity_follows_the_record():
    times = np.array([0.5, 1.0])
    position = np.array([[0.0, 0.0], [2.0, 4.0]])
    heading = np.array([3.0, -3.0])  # 0.28 rad apart across ±π, not 6 rad
    out, angle, speed, valid = resample_track(times, position, heading, np.array([1.0, 3.0]), 0.25, 6)
    np.testing.assert_array_equal(valid, [False, False, True, True, True, False])
    np.testing.assert_allclose(out[2:5], [[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]])
    assert abs(abs(angle[3]) - math.pi) < 1e-12
    np.testing.assert_allclose(speed[2:5], [1.0, 2.0, 3.0])


def test_simplify_drops_collinear_vertices_and_stays_within_tolerance():
    x = np.linspace(0.0, 10.0, 101)
    line = np.stack([x, 0.5 * x], axis=-1)
    np.testing.assert_allclose(simplify(line, 0.01), line[[0, -1]])
    curve = np.stack([x, np.sin(x)], axis=-1)
    thin = simplify(curve, 0.02)
    assert 2 < len(thin) < 60
    a, b = thin[:-1], thin[1:]  # every original vertex lies within the tolerance of the thinned polyline
    t = np.clip(np.einsum("pkd,kd->pk", curve[:, None] - a, b - a) / np.sum((b - a) ** 2, axis=1), 0.0, 1.0)
    distance = np.linalg.norm(curve[:, None] - (a + t[..., None] * (b - a)), axis=-1).min(axis=1)
    assert distance.max() <= 0.02 + 1e-12


def _lanelet(i, successor=(), left=None, right=None, length=10.0):
    centre = np.array([[0.0, 0.0], [length, 0.0]])
    return SimpleNamespace(lanelet_id=i, successor=list(successor), adj_left=left, adj_left_same_direction=True,
                           adj_right=right, adj_right_same_direction=True, center_vertices=centre,
                           left_vertices=centre + [0, 1.75], right_vertices=centre - [0, 1.75], lanelet_type=set())


def test_route_follows_successors_and_changes_lane_only_where_it_must():
    lanelets = {1: _lanelet(1, [3], left=2), 2: _lanelet(2, [4], right=1), 3: _lanelet(3, [5], left=4),
                4: _lanelet(4, right=3), 5: _lanelet(5)}
    assert find_route(lanelets, [1], {5}) == [(1, "start"), (3, "successor"), (5, "successor")]
    assert find_route(lanelets, [1], {4}) == [(1, "start"), (3, "successor"), (4, "change")]
    assert find_route(lanelets, [5], {1}) is None
    assert follow_lane(lanelets, 1) == [(1, "start"), (3, "successor"), (5, "successor")]


def test_nearest_obstacles_are_the_k_nearest_valid_rows():
    position = jnp.array([[10.0, 0.0], [3.0, 0.0], [1.0, 0.0], [6.0, 0.0], [2.0, 0.0]])
    obstacles = Obstacles(position, jnp.zeros((5, 2)), jnp.array([0.5, 0.5, 0.5, 3.0, 0.5]),
                          jnp.array([True, True, True, True, False]))
    seen = nearest_obstacles(obstacles, jnp.zeros(2), 3)
    # surface distances 9.5, 2.5, 0.5, 3.0 and an invalid row: rows 2, 1, 3
    np.testing.assert_allclose(np.asarray(seen.position)[:, 0], [1.0, 3.0, 6.0])
    assert bool(jnp.all(seen.valid))


# ------------------------------------------------------------------------------------- with commonroad-io


@pytest.fixture(scope="module")
def fixture_scene():
    pytest.importorskip("commonroad", reason="needs the commonroad extra: pip install -e '.[commonroad]'")
    return jaxavoid.commonroad.read(FIXTURE, dt=0.1)


def _mean_by_id(scenario, ids, step):
    position = np.asarray(scenario.recording.position[step])
    return {i: position[ids == i].mean(axis=0) for i in set(ids.tolist()) - {-1}}


def test_fixture_loads_route_path_ego_and_discs(fixture_scene):
    scenario, info = fixture_scene
    assert info.route == (1, 2, 4) and info.goal == "position" and info.scenario_id == "ZAM_Tests-1_1_T-1"
    points = np.asarray(scenario.path.points)
    np.testing.assert_allclose(points[0], [5.0, -1.75], atol=1e-5)  # the ego's projection onto lanelet 1
    np.testing.assert_allclose(points[-1], [100.0, 1.75], atol=1e-4)  # the goal's centre, on lanelet 4
    assert 97.0 <= points[-1, 0] <= 103.0 and 0.25 <= points[-1, 1] <= 3.25  # inside the goal rectangle
    vehicle = scenario.vehicle
    assert (float(vehicle.x), float(vehicle.y), float(vehicle.heading), float(vehicle.speed)) == (5.0, -1.75, 0.0,
                                                                                                   8.0)
    np.testing.assert_array_equal(info.obstacle_ids, [10, 10, 20, 20, 20, 21])
    np.testing.assert_allclose(np.asarray(scenario.obstacles.radius),
                               [math.sqrt(2)] * 2 + [math.hypot(0.75, 0.9)] * 3 + [0.4], rtol=1e-6)
    assert float(signed_edge_distance(scenario.edges, vehicle.position)) == pytest.approx(1.75, abs=1e-5)


def test_replay_at_file_dt_equals_the_record(fixture_scene):
    scenario, info = fixture_scene
    ids, recording = info.obstacle_ids, scenario.recording
    assert recording.steps == 16
    valid = np.asarray(recording.valid)
    for k in range(16):
        means = _mean_by_id(scenario, ids, k)
        np.testing.assert_allclose(means[10], [40.0, -1.75], atol=1e-5)
        assert valid[k, ids == 10].all()
        assert valid[k, ids == 20].all() == (k <= 10) and valid[k, ids == 21].all() == (5 <= k <= 15)
        if k <= 10:
            np.testing.assert_allclose(means[20], [20.0 + k, 1.75], atol=1e-5)
        if k >= 5:
            np.testing.assert_allclose(means[21], [70.0, -5.0 + 0.15 * (k - 5)], atol=1e-5)
    later = replay_at(recording, scenario.obstacles.radius, jnp.asarray(40, jnp.int32))
    np.testing.assert_array_equal(np.asarray(later.valid), ids == 10)  # only the parked car outlives the record
    np.testing.assert_allclose(np.asarray(recording.velocity[3])[ids == 20], [[10.0, 0.0]] * 3, atol=1e-5)


def test_resampling_to_a_finer_dt_interpolates_linearly():
    pytest.importorskip("commonroad")
    scenario, info = jaxavoid.commonroad.read(FIXTURE, dt=0.05)
    assert scenario.recording.steps == 31
    np.testing.assert_allclose(_mean_by_id(scenario, info.obstacle_ids, 3)[20], [21.5, 1.75], atol=1e-5)
    assert not np.asarray(scenario.recording.valid)[9, info.obstacle_ids == 21].any()  # 0.45 s < 0.5 s
    assert np.asarray(scenario.recording.valid)[10, info.obstacle_ids == 21].all()


def test_the_loop_replays_the_recording_and_plans_only_on_the_present(fixture_scene):
    scenario, _ = fixture_scene
    config = jaxavoid.SimConfig(dt=0.1, horizon=12, obstacle_capacity=6, record=True)
    episode = jaxavoid.rollout(scenario, config=config)
    steps = int(episode.metrics.steps)
    np.testing.assert_allclose(np.asarray(episode.trajectory.obstacle_position[:steps]),
                               np.asarray(scenario.recording.position[1:steps + 1]))
    # The future of the recording (rows >= 6) changes nothing before step 6: planners do not see it.
    moved = dataclasses.replace(scenario.recording, position=scenario.recording.position.at[6:].add(3.0))
    other = jaxavoid.rollout(dataclasses.replace(scenario, recording=moved), config=config)
    for name in ("accel", "steer_rate"):
        np.testing.assert_array_equal(np.asarray(getattr(episode.trajectory.control, name))[:5],
                                      np.asarray(getattr(other.trajectory.control, name))[:5])


def test_planners_see_the_k_nearest_discs_only_when_there_are_more():
    rng = np.random.default_rng(1)
    position = np.concatenate([[[12.0, 0.5], [20.0, -0.5]], rng.uniform([30, -20], [90, 20], (18, 2))])
    scenario = jaxavoid.from_arrays([[0.0, 0.0], [150.0, 0.0]], position, np.zeros((20, 2)), 1.0, capacity=20)
    config = jaxavoid.SimConfig(obstacle_capacity=20, planner_obstacles=4)
    nearest = np.argsort(np.linalg.norm(position, axis=1))[:4]
    reduced = jaxavoid.from_arrays([[0.0, 0.0], [150.0, 0.0]], position[nearest], np.zeros((4, 2)), 1.0, capacity=4)
    for method in ("paper", "dwa", "apf"):
        ours = jaxavoid.loop.decide(scenario, jaxavoid.Params(), config.replace(method=method))
        theirs = jaxavoid.loop.decide(reduced, jaxavoid.Params(), config.replace(method=method, obstacle_capacity=4))
        np.testing.assert_allclose(float(ours.direction), float(theirs.direction), rtol=1e-6, atol=1e-7)


def test_collision_obstacle_names_the_row_hit():
    position = [[60.0, 30.0], [-40.0, 0.0], [25.0, 0.0]]
    scenario = jaxavoid.from_arrays([[0.0, 0.0], [150.0, 0.0]], position, np.zeros((3, 2)), 1.0, capacity=8)
    batch = jaxavoid.stack_scenarios([scenario, jaxavoid.from_arrays([[0.0, 0.0], [150.0, 0.0]], capacity=8)])
    metrics = jaxavoid.evaluate(batch, config=jaxavoid.SimConfig(method="direct", horizon=200)).metrics
    assert bool(metrics.collision[0]) and not bool(metrics.collision[1])
    np.testing.assert_array_equal(np.asarray(metrics.collision_obstacle), [2, -1])


# ------------------------------------------------------------------------------------------------ bad files


def _variant(tmp_path, name, old, new, count=1):
    text = FIXTURE.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, count))
    return path


def test_missing_and_non_commonroad_files_are_refused_naming_the_file(tmp_path):
    cases = {tmp_path / "absent.xml": "no such file"}
    (tmp_path / "text.xml").write_text("lanelets, but not XML <")
    cases[tmp_path / "text.xml"] = "not XML"
    (tmp_path / "other.xml").write_text("<osm version='0.6'><node id='1'/></osm>")
    cases[tmp_path / "other.xml"] = "root element <osm>"
    for path, problem in cases.items():
        with pytest.raises(jaxavoid.ValidationError, match=problem) as error:
            jaxavoid.commonroad.load(path, dt=0.1)
        assert str(path) in str(error.value)


def test_scenarios_without_a_planning_problem_or_an_obstacle_state_are_refused(tmp_path):
    text = FIXTURE.read_text()
    start, end = text.index("  <planningProblem"), text.index("</planningProblem>") + len("</planningProblem>\n")
    no_problem = tmp_path / "no_problem.xml"
    no_problem.write_text(text[:start] + text[end:])
    with pytest.raises(jaxavoid.ValidationError, match="no planning problem") as error:
        jaxavoid.commonroad.load(no_problem, dt=0.1)
    assert "no_problem.xml" in str(error.value)
    block = text[text.index('  <dynamicObstacle id="21">'):]
    block = block[:block.index("</dynamicObstacle>")]
    stateless = block[:block.index("    <initialState>")] + "  "
    path = tmp_path / "stateless.xml"
    path.write_text(text.replace(block, stateless))
    with pytest.raises(jaxavoid.ValidationError, match="dynamic obstacle 21 has no state") as error:
        jaxavoid.commonroad.load(path, dt=0.1)
    assert "stateless.xml" in str(error.value)


def test_a_positional_goal_without_a_route_is_refused(tmp_path):
    pytest.importorskip("commonroad")
    path = _variant(tmp_path, "unreachable.xml", "<center><x>100</x><y>1.75</y></center>",
                    "<center><x>30</x><y>11.75</y></center>")  # on lanelet 5, which nothing leads to
    with pytest.raises(jaxavoid.ValidationError, match="no route") as error:
        jaxavoid.commonroad.load(path, dt=0.1)
    assert "unreachable.xml" in str(error.value) and "planning problem 100" in str(error.value)


def test_load_many_pads_to_a_common_capacity(fixture_scene):
    batch = jaxavoid.commonroad.load_many([FIXTURE, FIXTURE], dt=0.1, capacity=9)
    assert batch.count == 2 and batch.obstacles.capacity == 9
    np.testing.assert_array_equal(np.asarray(batch.obstacle_ids[1]), [10, 10, 20, 20, 20, 21, -1, -1, -1])
    assert not np.asarray(batch.recording.valid)[:, :, 6:].any()
    with pytest.raises(jaxavoid.ValidationError, match="capacity must be >= 6"):
        jaxavoid.commonroad.load_many([FIXTURE], dt=0.1, capacity=3)


# -------------------------------------------------------------------------------- solutions, command line


def test_a_solution_file_reads_back_with_the_rollouts_states(fixture_scene, tmp_path):
    from commonroad.common.solution import CommonRoadSolutionReader, VehicleModel, VehicleType

    from jaxavoid.recorded.solutions import file_step_states, write_solution

    scenario, info = fixture_scene
    fine = jaxavoid.commonroad.load(FIXTURE, dt=0.05)
    config = jaxavoid.SimConfig(dt=0.05, horizon=30, obstacle_capacity=6, record=True)
    episode = jax.device_get(jaxavoid.rollout(fine, config=config))
    steps = int(episode.metrics.steps)
    names = ("x", "y", "heading", "speed", "steer")
    series = {n: np.concatenate([[float(getattr(fine.vehicle, n))], np.asarray(getattr(episode.trajectory.vehicle,
                                                                                       n))[:steps]])
              for n in names}
    states = file_step_states(np.arange(steps + 1) * 0.05, *(series[n] for n in names), info.file_dt)
    path = write_solution(tmp_path, info.scenario_id, info.planning_problem_id, info.start_step, states)
    solution = CommonRoadSolutionReader.open(str(path))
    problem = solution.planning_problem_solutions[0]
    assert problem.planning_problem_id == 100
    assert problem.vehicle_model == VehicleModel.KS and problem.vehicle_type == VehicleType.BMW_320i
    read = problem.trajectory.state_list
    assert [s.time_step for s in read] == list(range(steps // 2 + 1))
    for j, state in enumerate(read):  # file step j is the rollout's state n = 2j (dt 0.05 s against 0.1 s)
        np.testing.assert_allclose(state.position, [series["x"][2 * j], series["y"][2 * j]], atol=1e-6)
        np.testing.assert_allclose([state.orientation, state.velocity, state.steering_angle],
                                   [series["heading"][2 * j], series["speed"][2 * j], series["steer"][2 * j]],
                                   atol=1e-6)


def test_cli_refuses_bad_input_with_one_line_and_exit_2(tmp_path, capsys):
    from jaxavoid.cli import main

    assert main(["compare", "--out", str(tmp_path / "out"), "--commonroad", str(tmp_path / "absent.xml")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.count("\n") == 0 and "absent.xml: no such file" in error
    with pytest.raises(SystemExit) as stop:
        main(["compare", "--out", str(tmp_path / "out"), "--solutions", str(tmp_path / "s")])
    assert stop.value.code == 2


def test_cli_runs_every_method_and_writes_tables_figures_and_solutions(fixture_scene, tmp_path, capsys):
    import pandas as pd

    from jaxavoid.cli import main

    out, solutions = tmp_path / "out", tmp_path / "solutions"
    assert main(["compare", "--commonroad", str(FIXTURE.parent), "--out", str(out), "--horizon", "40",
                 "--solutions", str(solutions)]) == 0
    printed = capsys.readouterr().out
    assert "two_lanes.xml (position goal" in printed and "obstacle hit" in printed
    table = pd.read_parquet(out / "per_scenario.parquet")
    assert set(table["method"]) == set(jaxavoid.planners.METHODS) and set(table["file"]) == {"two_lanes.xml"}
    outcomes = {"goal", "collision", "off road", "timeout", "start overlap"}
    assert set(table["outcome"]) <= outcomes and set(table["outcome_synthetic"]) <= outcomes
    assert "synthetic rule" in printed and "goal rates" in printed
    assert (out / "recorded_ZAM_Tests-1_1_T-1.png").stat().st_size > 10_000
    assert sorted(p.parent.name for p in solutions.glob("*/*.xml")) == sorted(jaxavoid.planners.METHODS)


def test_jaxavoid_commonroad_resolves_lazily_without_loading_commonroad_io():
    import subprocess
    import sys

    code = ("import sys, jaxavoid; module = jaxavoid.commonroad; "
            "print(module.__name__, 'commonroad' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert result.stdout.split() == ["jaxavoid.recorded.commonroad", "False"]
