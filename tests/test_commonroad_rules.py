"""Recorded traffic, part two (issue 14): per-scene speeds, CommonRoad goal regions, exact footprints, the dt
check, uncertain states, and grouping by size; on hand-written fixtures.

``_highway`` writes a straight one-lane road (y ∈ [−3.5, 0], x from 0 to 1,500 m, one lanelet) with an ego at
(5, −1.75) heading +x, an optional speed-limit sign on the lanelet and a time-only goal; ``two_lanes.xml`` is
part one's fixture (see ``tests/test_commonroad.py``).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.model.scene_rules import SceneLimits, goal_reached, scene_params, scene_speeds

FIXTURE = Path(__file__).parent / "data" / "two_lanes.xml"


def _highway(folder: Path, name: str, speed: float, limit: float | None = None, goal_end: int = 50) -> Path:
    sign = ("" if limit is None else
            f'<trafficSign id="500"><trafficSignElement><trafficSignID>274</trafficSignID>'
            f'<additionalValue>{limit}</additionalValue></trafficSignElement>'
            f'<position><point><x>10</x><y>-3.5</y></point></position></trafficSign>')
    sign_ref = "" if limit is None else '<trafficSignRef ref="500"/>'
    bound = "".join(f"<point><x>{x}</x><y>{{y}}</y></point>" for x in range(0, 1501, 100))
    text = f"""<?xml version="1.0" encoding="UTF-8"?>
<commonRoad timeStepSize="0.1" commonRoadVersion="2020a" author="jaxavoid tests" affiliation="jaxavoid"
 source="hand-written" benchmarkID="ZAM_Highway-1_1_T-1" date="2026-12-15">
  <location><geoNameId>-999</geoNameId><gpsLatitude>999</gpsLatitude><gpsLongitude>999</gpsLongitude></location>
  <scenarioTags><highway/></scenarioTags>
  <lanelet id="1"><leftBound>{bound.format(y=0)}</leftBound><rightBound>{bound.format(y=-3.5)}</rightBound>
    <laneletType>highway</laneletType>{sign_ref}</lanelet>
  {sign}
  <planningProblem id="100">
    <initialState>
      <position><point><x>5</x><y>-1.75</y></point></position>
      <orientation><exact>0</exact></orientation><time><exact>0</exact></time>
      <velocity><exact>{speed}</exact></velocity><yawRate><exact>0</exact></yawRate>
      <slipAngle><exact>0</exact></slipAngle>
    </initialState>
    <goalState><time><intervalStart>0</intervalStart><intervalEnd>{goal_end}</intervalEnd></time></goalState>
  </planningProblem>
</commonRoad>
"""
    path = folder / name
    path.write_text(text)
    return path


def _variant(tmp_path: Path, name: str, *replacements) -> Path:
    text = FIXTURE.read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / name
    path.write_text(text)
    return path


def test_scene_speeds_follow_the_documented_precedence_case_by_case():
    params = jaxavoid.Params()
    alpha, gain = float(params.tracking.alpha), float(params.tracking.speed_gain)
    cases = [  # (map limit or NaN, v0, Params' v_max, expected v_max)
        (13.4112, 7.0, 15.0, 13.4112),   # the map's limit wins, below Params' v_max
        (27.78, 28.3, 15.0, 27.78),      # and above it; an ego faster than the limit brakes to it
        (math.nan, 28.3, 15.0, 28.3),    # no limit: the ego's own speed when faster than Params' v_max
        (math.nan, 5.0, 15.0, 15.0),     # no limit, a slow ego: Params' v_max
        (math.nan, 5.0, 20.0, 20.0),     # ... whatever Params says
    ]
    for limit, v0, v_max, expected in cases:
        p = params.replace(**{"vehicle.max_speed": v_max})
        top, nominal, sensing = (float(x) for x in scene_speeds(SceneLimits(jnp.asarray(limit)), v0, p))
        assert top == pytest.approx(expected, rel=1e-6)
        rho = top / gain  # the cruise gap at v_max: k_v·ρ* = v_n·exp(−α·ρ*)
        assert gain * rho == pytest.approx(nominal * math.exp(-alpha * rho), rel=1e-5)
        assert sensing == pytest.approx(max(30.0, top ** 2 / (2 * 4.0) + 10.0), rel=1e-6)
    assert scene_params(params, None, 30.0) is params  # synthetic scenes: Params alone


def test_a_30_m_s_ego_on_an_empty_highway_keeps_its_speed_and_a_signed_one_slows_in_one_batch(tmp_path):
    files = [_highway(tmp_path, "free.xml", 30.0), _highway(tmp_path, "signed.xml", 30.0, limit=13.89)]
    batch = jaxavoid.commonroad.load_many(files, dt=0.05)
    config = jaxavoid.SimConfig(dt=0.05, horizon=120, obstacle_capacity=batch.obstacles.capacity, record=True)
    episode = jaxavoid.evaluate(batch, config=config)
    speed = np.asarray(episode.trajectory.vehicle.speed)
    assert np.all((speed[0] >= 29.5) & (speed[0] <= 30.0 + 1e-4)), speed[0].min()
    assert speed[1, -1] == pytest.approx(13.89, abs=0.3) and np.all(speed[1] <= 30.0)
    metrics = episode.metrics  # time-only goal (5 s): surviving the window is success, at its end
    assert bool(metrics.success[0]) and int(metrics.steps[0]) == 100


def test_a_stated_dt_that_the_positions_contradict_is_refused_unless_overridden(tmp_path):
    wrong = _variant(tmp_path, "wrong_dt.xml", ('timeStepSize="0.1"', 'timeStepSize="0.05"'))
    with pytest.raises(jaxavoid.ValidationError, match=r"wrong_dt\.xml.*0\.05 s.*0\.1 s per step.*file_dt"):
        jaxavoid.commonroad.load(wrong, dt=0.05)
    scene = jaxavoid.commonroad.load(wrong, dt=0.05, file_dt=0.1)
    assert int(scene.recording.steps) == int(jaxavoid.commonroad.load(FIXTURE, dt=0.05).recording.steps)


def test_uncertain_states_are_taken_at_their_centre_with_a_warning(tmp_path):
    uncertain = _variant(tmp_path, "uncertain.xml", (
        "<velocity><exact>8</exact></velocity>\n      <yawRate>",
        "<velocity><intervalStart>7</intervalStart><intervalEnd>9</intervalEnd></velocity>\n      <yawRate>"))
    with pytest.warns(UserWarning, match="uncertain states"):
        scene = jaxavoid.commonroad.load(uncertain, dt=0.1)
    assert float(scene.vehicle.speed) == pytest.approx(8.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jaxavoid.commonroad.load(FIXTURE, dt=0.1)


def test_goal_test_agrees_with_commonroad_is_reached_on_random_states(tmp_path):
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.scenario.state import InitialState

    angled = _variant(tmp_path, "angled.xml", (
        "<time><intervalStart>0</intervalStart><intervalEnd>80</intervalEnd></time>",
        "<orientation><intervalStart>-0.5</intervalStart><intervalEnd>0.5</intervalEnd></orientation>"
        "<time><intervalStart>20</intervalStart><intervalEnd>80</intervalEnd></time>"
        "<velocity><intervalStart>5</intervalStart><intervalEnd>12</intervalEnd></velocity>"))
    for path in (FIXTURE, angled):
        goal = jaxavoid.commonroad.load(path, dt=0.1).goal
        problem = CommonRoadFileReader(path).open()[1].planning_problem_dict[100]
        rng = np.random.default_rng(0)
        count = 3000
        position = rng.uniform([94.0, -1.0], [106.0, 4.5], (count, 2))
        # headings near the interval, some a turn away: an AngleInterval holds them too
        speed = rng.uniform(3.0, 14.0, count)
        heading = rng.uniform(-1.0, 1.0, count) + 2 * np.pi * rng.integers(-1, 2, count)
        step = rng.integers(0, 100, count)
        ours = np.asarray(jax.jit(jax.vmap(goal_reached, in_axes=(None, 0, 0, 0, 0)))(
            goal, jnp.asarray(position), jnp.asarray(speed), jnp.asarray(heading), jnp.asarray(step * 0.1)))
        theirs = np.array([problem.goal.is_reached(InitialState(position=position[k], velocity=float(speed[k]),
                                                                orientation=float(heading[k]),
                                                                time_step=int(step[k]))) for k in range(count)])
        assert 100 < theirs.sum() < count - 100  # both outcomes are well represented
        np.testing.assert_array_equal(ours, theirs)


def test_passing_the_route_end_outside_the_goal_window_ends_the_episode_as_a_miss(tmp_path):
    late = _variant(tmp_path, "late.xml", ("<intervalStart>0</intervalStart><intervalEnd>80</intervalEnd>",
                                           "<intervalStart>300</intervalStart><intervalEnd>310</intervalEnd>"))
    scene = jaxavoid.commonroad.load(late, dt=0.1)
    config = jaxavoid.SimConfig(dt=0.1, horizon=400, obstacle_capacity=scene.obstacles.capacity, record=True,
                                method="direct")
    episode = jaxavoid.rollout(scene, config=config)
    metrics, steps = episode.metrics, int(episode.metrics.steps)
    assert bool(metrics.timeout) and not bool(metrics.success) and steps < 300  # ended long before the window
    x, y = float(episode.trajectory.vehicle.x[steps - 1]), float(episode.trajectory.vehicle.y[steps - 1])
    goal, direction = np.asarray(scene.path.goal), np.asarray(scene.path.goal_direction)
    assert np.dot([x - goal[0], y - goal[1]], direction) > 0.0  # past the route's end
    assert np.dot([float(episode.trajectory.vehicle.x[steps - 2]) - goal[0],
                   float(episode.trajectory.vehicle.y[steps - 2]) - goal[1]], direction) <= 0.0


def test_start_overlap_is_judged_on_rectangles_not_discs(tmp_path):
    # A 4 x 2 m car 1.95 m beside the ego: the rectangles are 0.145 m apart, the discs (1 m and 1.41 m) overlap.
    beside = _variant(tmp_path, "beside.xml", ("<x>40</x><y>-1.75</y>", "<x>5</x><y>0.2</y>"))
    on_top = _variant(tmp_path, "on_top.xml", ("<x>40</x><y>-1.75</y>", "<x>6</x><y>-1.2</y>"))
    batch = jaxavoid.commonroad.load_many([beside, on_top], dt=0.1)
    config = jaxavoid.SimConfig(dt=0.1, horizon=2, obstacle_capacity=batch.obstacles.capacity, method="direct")
    assert np.asarray(jaxavoid.evaluate(batch, config=config).metrics.start_overlap).tolist() == [False, True]
    discs = dataclasses.replace(batch, footprints=None)
    assert np.asarray(jaxavoid.evaluate(discs, config=config).metrics.start_overlap).tolist() == [True, True]


def test_scenes_group_by_rounded_size():
    from jaxavoid.recorded.groups import size_key

    assert size_key(25, 41, 121) == (32, 64, 128)
    assert size_key(3, 2, 30) == size_key(8, 16, 64) == (8, 16, 64)
    assert size_key(9, 17, 65) == (16, 32, 128)


def test_groups_evaluate_in_one_call_in_input_order(tmp_path):
    from jaxavoid.sim.groups import evaluate_groups

    fixture = jaxavoid.commonroad.load_many([FIXTURE, FIXTURE], dt=0.1, capacity=12)
    highway = jaxavoid.commonroad.load_many([_highway(tmp_path, "free.xml", 30.0)], dt=0.1)
    grouped = jaxavoid.commonroad.load_many([FIXTURE, highway_file := tmp_path / "free.xml"], dt=0.1, group=True)
    assert grouped.count == 2 and grouped.infos[1].file == highway_file
    config = jaxavoid.SimConfig(dt=0.1, horizon=40, method="direct")
    metrics = evaluate_groups([(highway, (1,)), (fixture, (0, 2))], config=config)
    for positions, batch in (((0, 2), fixture), ((1,), highway)):
        alone = jaxavoid.evaluate(batch, config=config.replace(obstacle_capacity=batch.obstacles.capacity)).metrics
        for name in ("steps", "path_length", "min_clearance", "success"):
            np.testing.assert_array_equal(getattr(metrics, name)[list(positions)], np.asarray(getattr(alone, name)))
