"""Lane-following traffic (jaxavoid.model.traffic): hand-computed positions, padding, gradients, the closed loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.model.path import distance_to_path, make_path
from jaxavoid.model.scenarios import LANE_WIDTH
from jaxavoid.model.traffic import LaneTraffic, follow_lanes, lane_obstacles

CORNER = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])  # 10 m along +x, then a left turn of 90°, 10 m along +y


def _one_row(position=(0.0, 0.0), velocity=(0.0, 0.0)):
    return Obstacles(jnp.asarray([position]), jnp.asarray([velocity]), jnp.ones(1), jnp.ones(1, bool))


def _corner_traffic(offset, s, speed, follows=True):
    return follow_lanes(jnp.asarray(CORNER), jnp.asarray([offset]), jnp.asarray([s]), jnp.asarray([speed]),
                        jnp.asarray([follows]))


@pytest.mark.parametrize("time, speed, position, velocity", [
    (3.0, 2.0, (9.0, 3.0), (0.0, 2.0)),      # σ = 5 + 6 = 11: 2 m up the second lane segment (9, 1) → (9, 10)
    (10.0, 2.0, (9.0, 17.0), (0.0, 2.0)),    # σ = 25, beyond the lane's end (18 m): on along its last tangent
    (4.0, -2.0, (-3.0, 1.0), (-2.0, 0.0)),   # oncoming: σ = −3, before the first vertex, back along the first tangent
])
def test_a_car_follows_its_lane_round_a_corner_by_hand(time, speed, position, velocity):
    """Offset d = 1 m to the left of the corner path: the lane is (0, 1) → (9, 1) → (9, 10) (the miter at the
    corner is (−1, 1)), 18 m long; a car level with s = 5 starts at (5, 1), σ(0) = 5."""
    traffic = _corner_traffic(1.0, 5.0, speed)
    np.testing.assert_allclose(traffic.lane.points[0], [[0.0, 1.0], [9.0, 1.0], [9.0, 10.0]], atol=1e-6)
    np.testing.assert_allclose(traffic.start, [5.0], atol=1e-6)
    moved = lane_obstacles(_one_row(), traffic, time)
    np.testing.assert_allclose(moved.position[0], position, atol=1e-5)
    np.testing.assert_allclose(moved.velocity[0], velocity, atol=1e-6)


def test_rows_that_do_not_follow_keep_their_own_motion():
    traffic = _corner_traffic(1.0, 5.0, 2.0, follows=False)
    moved = lane_obstacles(_one_row((3.0, -4.0), (0.5, 1.0)), traffic, 3.0)
    np.testing.assert_array_equal(moved.position, [[3.0, -4.0]])
    np.testing.assert_array_equal(moved.velocity, [[0.5, 1.0]])


def test_the_closed_loop_moves_a_car_round_the_corner_step_by_step():
    """Through the loop (Δt = 0.05 s): after n steps the car is at σ = 5 + 2·n·Δt along its lane, by hand."""
    road = np.array([[0.0, -60.0], [150.0, -60.0]])  # the vehicle drives far from the car
    scenario = ja.from_arrays(road, [[5.0, 1.0]], [[2.0, 0.0]], [1.0], capacity=2)
    traffic = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x]), _corner_traffic(1.0, 5.0, 2.0))
    traffic = dataclasses.replace(traffic, follows=jnp.asarray([True, False]))  # row 1 is padding
    scenario = dataclasses.replace(scenario, lanes=traffic)
    config = ja.SimConfig(horizon=160, record=True, obstacle_capacity=2)
    position = np.asarray(ja.rollout(scenario, ja.Params(), config).trajectory.obstacle_position[:, 0])
    for n in (20, 40, 120, 160):  # σ = 7, 9, 17, 21: on the first segment, at the corner, on the second, beyond
        sigma = 5.0 + 2.0 * n * config.dt
        expected = (sigma, 1.0) if sigma <= 9.0 else (9.0, 1.0 + sigma - 9.0)
        np.testing.assert_allclose(position[n - 1], expected, atol=1e-4, err_msg=f"step {n}")


def _padded(scenario, rows, points):
    """``scenario`` with ``rows`` invalid obstacle rows and each lane with its last point repeated ``points`` times."""
    def pad_rows(x):
        return jnp.concatenate([x, jnp.zeros((rows,) + x.shape[1:], x.dtype)])

    obstacles = jax.tree_util.tree_map(pad_rows, scenario.obstacles)
    def repeat_last(x):  # make_path of the padded points: the last point, length and tangent repeated
        return jnp.concatenate([x, jnp.repeat(x[:, -1:], points, axis=1)], axis=1)

    lanes = jax.tree_util.tree_map(repeat_last, scenario.lanes.lane)
    lanes = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], rows, axis=0)]), lanes)
    traffic = LaneTraffic(lane=lanes, start=pad_rows(scenario.lanes.start), speed=pad_rows(scenario.lanes.speed),
                          follows=pad_rows(scenario.lanes.follows))
    return dataclasses.replace(scenario, obstacles=obstacles, lanes=traffic)


def test_padding_rows_and_lane_points_change_nothing():
    scenarios = ja.random_road(jax.random.key(4), 4, road=True)
    assert bool(np.any(np.asarray(scenarios.lanes.follows)))
    config = ja.SimConfig(horizon=120)
    plain = ja.evaluate(scenarios, ja.Params(), config).metrics
    padded = jax.vmap(lambda s: _padded(s, 3, 4))(scenarios)
    wide = ja.evaluate(padded, ja.Params(), dataclasses.replace(config, obstacle_capacity=11)).metrics
    for field in dataclasses.fields(plain):
        np.testing.assert_array_equal(np.asarray(getattr(wide, field.name)), np.asarray(getattr(plain, field.name)),
                                      err_msg=field.name)


def test_lane_cars_keep_their_offset_from_the_path_on_curved_roads():
    """The invariant the constant-velocity cars broke: on sine roads of 4 m amplitude a car in a lane stays at its
    lane's offset from the path (3.5 m for oncoming cars, 0 for same-direction ones) over the whole horizon."""
    scenarios = ja.random_road(jax.random.key(2), 4, road=True)
    lanes = scenarios.lanes
    for time in (0.0, 5.0, 10.0, 20.0):
        moved = jax.vmap(lane_obstacles, in_axes=(0, 0, None))(scenarios.obstacles, lanes, time)
        distance = jax.vmap(jax.vmap(distance_to_path, in_axes=(None, 0)))(scenarios.path, moved.position)
        inside = np.asarray(lanes.follows & (lanes.start + lanes.speed * time > 0.0)
                            & (lanes.start + lanes.speed * time < 150.0))
        oncoming = np.asarray(lanes.speed < 0.0)
        expected = np.where(oncoming, LANE_WIDTH, 0.0)
        assert np.abs(np.asarray(distance) - expected)[inside].max() < 0.05, time


def test_road_off_and_lane_traffic_off_scenes_have_no_lanes():
    assert ja.random_road(jax.random.key(0), 4).lanes is None
    assert ja.random_road(jax.random.key(0), 4, road=True, lane_traffic=False).lanes is None
    with_lanes = ja.random_road(jax.random.key(0), 4, road=True)
    without = ja.random_road(jax.random.key(0), 4, road=True, lane_traffic=False)
    np.testing.assert_allclose(with_lanes.obstacles.position, without.obstacles.position, atol=1e-5)  # same start


def test_a_batch_without_lane_traffic_joins_one_with_it_unchanged():
    """concatenate_scenarios gives the batch without lanes lane traffic that no row follows: every row's
    obstacles at every step are those of its own batch, bit for bit (eq 10 for the rows that follow no lane)."""
    from jaxavoid.sim.loop import obstacles_at

    lanes = ja.random_road(jax.random.key(1), 2, road=True)
    plain = ja.random_road(jax.random.key(3), 2, road=True, lane_traffic=False)
    joined = ja.concatenate_scenarios([lanes, plain])
    assert joined.count == 4 and not bool(np.any(np.asarray(joined.lanes.follows[2:])))

    def rows(batch, index):
        moved = batch.obstacles.position + 0.1 * index * batch.obstacles.velocity
        return jax.vmap(obstacles_at, in_axes=(0, 0, None, None))(batch, moved, jnp.asarray(index), 0.1)

    for index in (0, 7, 60):
        for part, where in ((lanes, slice(0, 2)), (plain, slice(2, 4))):
            expected, got = rows(part, index), rows(joined, index)
            for field in ("position", "velocity"):
                np.testing.assert_array_equal(np.asarray(getattr(got, field))[where],
                                              np.asarray(getattr(expected, field)), err_msg=f"{field} {index}")
    with pytest.raises(ja.ValidationError, match="concatenate_scenarios.*equal M, N, K"):
        ja.concatenate_scenarios([lanes, ja.random_road(jax.random.key(3), 2)])


def test_values_and_gradients_are_finite_at_vertices_ends_and_padding():
    lane_points = jnp.asarray(np.concatenate([CORNER, CORNER[-1:], CORNER[-1:]]))
    lane = jax.tree_util.tree_map(lambda x: x[None], make_path(lane_points))  # two zero-length padding segments

    def position(params, time):
        start, speed, points = params
        traffic = LaneTraffic(lane=dataclasses.replace(lane, points=points[None]), start=start[None],
                              speed=speed[None], follows=jnp.ones(1, bool))
        moved = lane_obstacles(_one_row(), traffic, time)
        return jnp.sum(moved.position) + jnp.sum(moved.velocity)

    for time in (0.0, 2.5, 5.0, 20.0, -10.0):  # σ = 10 at t = 2.5 is the corner vertex; 20 s: past the padded end
        params = (jnp.asarray(5.0), jnp.asarray(2.0), lane_points)
        value, grads = jax.value_and_grad(position)(params, time)
        assert np.isfinite(float(value)), time
        for grad in grads:
            assert np.all(np.isfinite(np.asarray(grad))), time


def test_bad_lane_traffic_is_refused_naming_the_field():
    scenarios = ja.random_road(jax.random.key(0), 4, road=True)
    bad = dataclasses.replace(scenarios, lanes=dataclasses.replace(scenarios.lanes, speed=scenarios.lanes.speed[:, :3]))
    with pytest.raises(ja.ValidationError, match="lanes.speed"):
        ja.evaluate(bad, ja.Params(), ja.SimConfig(horizon=5))
    nan = dataclasses.replace(scenarios, lanes=dataclasses.replace(scenarios.lanes,
                                                                   start=scenarios.lanes.start.at[0, 0].set(jnp.nan)))
    with pytest.raises(ja.ValidationError, match="lanes.start"):
        ja.evaluate(nan, ja.Params(), ja.SimConfig(horizon=5))
