"""The idealised car's earliest arrival (``jaxavoid.experiments.reachability``): hand-computed cases on a straight
road, a closed carriageway, and properties on random roads (an obstacle less or a smaller margin never delays it)."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import reachability
from tests.sweep_scripts import load_sweep

LENGTH = 60.0
STRAIGHT = np.array([[0.0, 0.0], [LENGTH, 0.0]])
LEFT, RIGHT = STRAIGHT + [0.0, 5.25], STRAIGHT - [0.0, 1.75]
RADIUS, FINISH = 1.0, 3.5


def _arrival(scenario, grid):
    return float(jax.jit(lambda s: reachability.arrival_time(s, grid, RADIUS, FINISH))(scenario))


def _road(obstacles=None, start_speed=10.0):
    position, velocity, radius = obstacles if obstacles is not None else (None, None, None)
    capacity = 1 if position is None else len(position)
    return ja.from_arrays(STRAIGHT, position, velocity, radius, capacity=capacity, start_speed=start_speed,
                          left_edge=LEFT, right_edge=RIGHT)


def test_the_empty_road_is_driven_at_full_acceleration_then_top_speed():
    """From 4 m/s with V = 10 m/s and a = 4 m/s² (Δt = 0.2 s: U = 12 levels of 5/6 m/s, cells of 1/6 m): the
    start level ⌈4/(5/6)⌉ = 5, then levels 6 … 12 over 7 steps (63 cells = 10.5 m in 1.4 s), then 12 cells a
    step for the other 360 − 63 = 297 cells: 25 steps. 32 steps = 6.4 s, against the continuous 1.5 s of
    acceleration over 10.5 m and 49.5 m at 10 m/s, 6.45 s (the grid's advance at each step's end speed gains
    the difference)."""
    grid = reachability.make_grid(LENGTH, 10.0, 20.0, accel=4.0)
    assert (grid.levels, grid.spacing) == (12, pytest.approx(1.0 / 6.0))
    assert _arrival(_road(start_speed=4.0), grid) == pytest.approx(6.4, abs=1e-5)
    continuous = (10.0 - 4.0) / 4.0 + (LENGTH - (10.0 ** 2 - 4.0 ** 2) / (2 * 4.0)) / 10.0
    assert abs(6.4 - continuous) <= grid.dt
    assert _arrival(_road(start_speed=10.0), grid) == pytest.approx(LENGTH / 10.0, abs=1e-5)


def test_a_carriageway_closed_by_parked_cars_is_never_finished():
    """Four discs of 0.9 m every 1.5 m across the road at x = 40 m: the largest gap, 5.25 − 4.4 = 0.85 m to the
    left edge, is narrower than the vehicle (2 m)."""
    wall = [[40.0, y] for y in np.arange(-1.0, 5.0, 1.5)]
    scenario = _road((wall, np.zeros((len(wall), 2)), np.full(len(wall), 0.9)))
    grid = reachability.make_grid(LENGTH, 10.0, 20.0, static_margin=0.0)
    assert math.isinf(_arrival(scenario, grid))


def test_an_oncoming_car_beside_a_parked_one_makes_the_car_wait():
    """A parked car on the lane's centre at x = 30 m can only be passed in the oncoming lane (1.75 − 1 = 0.75 m to
    its right). Alone it costs the car nothing (1 m/s sideways over 25 m is room enough), so the arrival is
    L/V = 6 s; an oncoming car on the other lane at 8 m/s, level with it at t = 3 s when the car would pass,
    holds the car back until it has gone by."""
    grid = reachability.make_grid(LENGTH, 10.0, 20.0, margin=1.0, static_margin=0.15)
    parked = _road(([[30.0, 0.0]], [[0.0, 0.0]], [1.0]))
    assert _arrival(parked, grid) == pytest.approx(LENGTH / 10.0, abs=1e-5)
    both = _road(([[30.0, 0.0], [54.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0]], [1.0, 1.0]))
    waited = _arrival(both, grid)
    assert waited > LENGTH / 10.0 + 0.5 and math.isfinite(waited)


def test_refuses_bad_grids_naming_the_field():
    for options, field in (({"accel": 0.0}, "accel"), ({"margin": -0.1}, "margin"),
                           ({"static_margin": math.inf}, "static_margin"), ({"lateral_speed": math.nan},
                                                                             "lateral_speed"),
                           ({"lateral_cells_per_step": 0}, "lateral_cells_per_step"),
                           ({"lateral_range": (0.5, 4.0)}, "lateral_range")):
        with pytest.raises(ValidationError, match=field):
            reachability.make_grid(LENGTH, 10.0, 20.0, **options)
    with pytest.raises(ValidationError, match="speed"):
        reachability.make_grid(LENGTH, -1.0, 20.0)


def test_cruise_speed_solves_the_equilibrium():
    tracking = ja.Params().tracking
    speed = reachability.cruise_speed(tracking)
    gap = speed / float(tracking.speed_gain)
    assert speed == pytest.approx(float(tracking.nominal_speed) * math.exp(-float(tracking.alpha) * gap), rel=1e-9)
    assert speed == pytest.approx(10.44, abs=0.01)  # the figure TrackingParams' docstring gives


@pytest.fixture(scope="module")
def random_roads():
    return ja.random_road(jax.random.key(3), 6, road=True)


def test_an_obstacle_less_never_delays_the_arrival(random_roads):
    """Every obstacle removed in turn (its row made invalid): the arrival is never later, and padding rows (already
    invalid) change nothing."""
    grid = reachability.make_grid(160.0, 10.44, 20.0, margin=1.0, static_margin=0.15)
    run = jax.jit(jax.vmap(lambda s: reachability.arrival_time(s, grid, RADIUS, FINISH)))
    base = np.asarray(run(random_roads))
    valid = np.asarray(random_roads.obstacles.valid)
    for row in range(valid.shape[1]):
        removed = dataclasses.replace(random_roads, obstacles=dataclasses.replace(
            random_roads.obstacles, valid=random_roads.obstacles.valid.at[:, row].set(False)))
        times = np.asarray(run(removed))
        assert np.all(times <= base)
        assert np.array_equal(times[~valid[:, row]], base[~valid[:, row]])


def test_batches_share_one_compilation_per_grid(random_roads):
    """Chunks of one call, and further calls with an equal grid (another radius too: it is traced), compile nothing
    new."""
    grid = reachability.make_grid(160.0, 10.44, 20.0, margin=1.0, static_margin=0.15)
    first = reachability.arrival_times(random_roads, grid, RADIUS, FINISH, chunk=4)
    compiled = reachability._batched_arrivals._cache_size()
    reachability.arrival_times(random_roads, grid, 1.1, FINISH, chunk=4)
    again = reachability.arrival_times(random_roads, dataclasses.replace(grid), RADIUS, FINISH, chunk=4)
    assert reachability._batched_arrivals._cache_size() == compiled
    np.testing.assert_array_equal(first, again)


def test_a_larger_margin_never_gives_an_earlier_arrival(random_roads):
    times = []
    for margin in (0.0, 0.5, 1.0):
        grid = reachability.make_grid(160.0, 10.44, 20.0, margin=margin, static_margin=0.15)
        times.append(np.asarray(jax.vmap(lambda s, g=grid: reachability.arrival_time(s, g, RADIUS, FINISH))(
            random_roads)))
    assert np.all(times[0] <= times[1]) and np.all(times[1] <= times[2])


def test_the_script_refuses_bad_options_in_one_line(capsys):
    script = load_sweep("road_reachability")
    for argv, field in ((["--margin", "-1"], "margin"), (["--speed", "fast"], "--speed"),
                        (["--methods", "paper,warp"], "--methods"), (["--scenarios", "0"], "--scenarios"),
                        (["--key", "-1"], "--key"), (["--accel", "nan"], "accel")):
        with pytest.raises(SystemExit) as stop:
            script.main(argv)
        assert stop.value.code == 2
        assert field in capsys.readouterr().err.strip().splitlines()[-1]


def test_the_script_reports_the_share_its_roads_are_finished(capsys):
    script = load_sweep("road_reachability")
    assert script.main(["--scenarios", "3", "--key", "3", "--methods", "", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    roads = jax.tree_util.tree_map(lambda leaf: leaf[:3], ja.random_road(jax.random.key(3), 3, road=True))
    grid = reachability.make_grid(float(np.max(np.asarray(roads.path.arc_length[:, -1]))),
                                  reachability.cruise_speed(ja.Params().tracking), 20.0, margin=1.0,
                                  static_margin=0.15)
    times = reachability.arrival_times(roads, grid, RADIUS, FINISH)
    assert report["bound_success_rate"] == pytest.approx(np.mean(times <= 20.0))
