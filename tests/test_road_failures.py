"""sweeps/road_failures.py: its obstacle kinds and its margin-closed parked cars, on hand-made straight roads."""

import jax
import numpy as np
import pytest

import jaxavoid
from tests.sweep_scripts import load_sweep

PATH = [[0.0, 0.0], [150.0, 0.0]]
LEFT, RIGHT = [[0.0, 5.25], [150.0, 5.25]], [[0.0, -1.75], [150.0, -1.75]]  # random_road's carriageway


@pytest.fixture(scope="module")
def failures():
    return load_sweep("road_failures")


def batch(position, velocity, radius):
    scenario = jaxavoid.from_arrays(PATH, position, velocity, radius, left_edge=LEFT, right_edge=RIGHT)
    return jax.tree_util.tree_map(lambda leaf: leaf[None], scenario)


def test_kinds_follow_the_generator_rows(failures):
    roads = batch([[40.0, 0.0], [50.0, -3.0], [60.0, 3.5], [70.0, 0.0]],
                  [[0.0, 0.0], [0.0, 1.5], [-8.0, 0.0], [4.0, 0.0]], [1.0, 0.4, 1.0, 1.0])
    kinds = failures.obstacle_kinds(roads)
    assert kinds[0, :4].tolist() == ["parked", "crossing", "oncoming", "same"]


def test_margin_closed_is_between_the_vehicles_corridor_and_the_rules(failures):
    # A parked disc of radius r at lateral offset o leaves 5.25 − o − r to the left edge and o + 1.75 − r to the
    # right one. The corridor is 2·r_v + edge_margin = 2.25 m; the rule needs 2.25 + safety_margin 1.0 +
    # passage_slack 0.5 = 3.75 m. Larger rooms: 4.25, 3.75, 2.75, 2.74 m (r = 1), then 1.0 m (r = 2.5 at the
    # carriageway's middle: the disc does not fit, the road is truly closed).
    offsets, radii = [0.0, 0.5, 1.5, 1.99, 1.75], [1.0, 1.0, 1.0, 1.0, 2.5]
    roads = batch([[40.0 + 20.0 * k, o] for k, o in enumerate(offsets)], np.zeros((5, 2)), radii)
    closed = failures.margin_closed(roads, jaxavoid.Params())
    assert closed[0, :5].tolist() == [False, False, True, True, False]
    moving = batch([[40.0, 1.5]], [[2.0, 0.0]], 1.0)  # the same room, but not at rest: not counted
    assert not failures.margin_closed(moving, jaxavoid.Params()).any()


def test_road_scripts_take_a_horizon_and_refuse_a_bad_one(capsys):
    outcomes = load_sweep("road_outcomes")
    assert outcomes.road_arguments([], "d", 4096, "paper") == (4096, ["paper"], jaxavoid.SimConfig().horizon)
    assert outcomes.road_arguments(["--horizon", "800", "--methods", "dwa,apf"], "d", 8, "paper") == (
        8, ["dwa", "apf"], 800)
    for bad in (["--horizon", "0"], ["--horizon", "-5"], ["--horizon", "x"]):
        with pytest.raises(SystemExit) as stop:
            outcomes.road_arguments(bad, "d", 8, "paper")
        assert stop.value.code == 2
        assert "--horizon" in capsys.readouterr().err


def test_outcomes_within_a_limit_equal_a_run_at_that_horizon():
    # The loop reads its horizon only as its scan's length, so cutting a 400-step run at 300 steps must give what
    # a 300-step run gives: the same successes, collisions and departures, and timeouts for the rest.
    budget = load_sweep("road_time_budget")
    roads = jaxavoid.random_road(jax.random.key(2), 8, road=True)
    long = jaxavoid.evaluate(roads, jaxavoid.Params(), jaxavoid.SimConfig(method="apf", horizon=400)).metrics
    short = jaxavoid.evaluate(roads, jaxavoid.Params(), jaxavoid.SimConfig(method="apf", horizon=300)).metrics
    within = budget.outcomes_within(long, 300)
    for name in budget.OUTCOMES:
        np.testing.assert_array_equal(within[name], np.asarray(getattr(short, name)), err_msg=name)
    # Not vacuous: some episode that ends after step 300 of the long run is a timeout of the short one.
    late = (np.asarray(long.steps) > 300) & ~np.asarray(long.timeout)
    assert late.any() and within["timeout"][late].all()
    assert np.asarray(short.success).any() or np.asarray(short.collision).any()


def test_the_time_budget_refuses_limits_beyond_its_horizon(capsys):
    budget = load_sweep("road_time_budget")
    args, methods, limits = budget.parse(["--horizon", "600", "--limits", "10,30", "--methods", "paper,dwa"])
    assert (args.horizon, methods, limits) == (600, ["paper", "dwa"], [10.0, 30.0])
    for bad in (["--horizon", "600", "--limits", "31"], ["--limits", "0"], ["--limits", "ten"], ["--horizon", "0"],
                ["--methods", "fast"]):
        with pytest.raises(SystemExit) as stop:
            budget.parse(bad)
        assert stop.value.code == 2
        assert "error" in capsys.readouterr().err
