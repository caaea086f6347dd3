"""The artificial-potential-field reference planner (jaxavoid.planners.apf)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.planners.apf import DISTANCE_FLOOR, apf_direction, repulsion


def _obstacles(positions, radii, velocities=None, valid=None):
    positions = jnp.asarray(positions, jnp.float32).reshape(-1, 2)
    count = positions.shape[0]
    velocities = jnp.zeros((count, 2), jnp.float32) if velocities is None else jnp.asarray(velocities, jnp.float32)
    valid = jnp.ones((count,), bool) if valid is None else jnp.asarray(valid)
    return Obstacles(positions, velocities, jnp.asarray(radii, jnp.float32).reshape(count), valid)


def _params(**changes):
    return jaxavoid.Params().replace(**changes)


ORIGIN = jnp.zeros(2, jnp.float32)


def test_repulsion_magnitude_direction_and_cutoff():
    params = _params(**{"apf.repulsion_gain": 10.0, "apf.influence_distance": 8.0})
    # Vehicle radius 1, obstacle radius 1: surface distances 3 (inside ρ_0 = 8) and 12 (outside), and one row at
    # exactly ρ_0 (continuity: zero there).
    centres = jnp.array([[5.0, 0.0], [0.0, -14.0], [-10.0, 0.0]], jnp.float32)
    fx, fy, surface = repulsion(ORIGIN, centres, jnp.ones(3), jnp.ones(3, bool), params)
    np.testing.assert_allclose(surface, [3.0, 12.0, 8.0], rtol=1e-6)
    expected = 10.0 * (1 / 3 - 1 / 8) / 9  # 0.2315
    np.testing.assert_allclose([fx[0], fy[0]], [-expected, 0.0], rtol=1e-5, atol=1e-7)  # away from the obstacle
    np.testing.assert_allclose([fx[1], fy[1], fx[2], fy[2]], 0.0, atol=1e-7)
    # Diagonal obstacle: the force points from the obstacle to the vehicle.
    fx, fy, _ = repulsion(ORIGIN, jnp.array([[3.0, 4.0]]), jnp.array([0.5]), jnp.ones(1, bool), params)
    magnitude = 10.0 * (1 / 3.5 - 1 / 8) / 3.5**2  # ρ = 5 − 0.5 − 1
    np.testing.assert_allclose([fx[0], fy[0]], [-0.6 * magnitude, -0.8 * magnitude], rtol=1e-5)
    # Inactive rows repel nothing; overlapping discs use the floor value.
    fx, fy, _ = repulsion(ORIGIN, centres, jnp.ones(3), jnp.zeros(3, bool), params)
    assert float(jnp.abs(fx).max() + jnp.abs(fy).max()) == 0.0
    fx, _, _ = repulsion(ORIGIN, jnp.array([[1.0, 0.0]]), jnp.ones(1), jnp.ones(1, bool), params)
    floor = 10.0 * (1 / DISTANCE_FLOOR - 1 / 8) / DISTANCE_FLOOR**2
    np.testing.assert_allclose(fx[0], -floor, rtol=1e-5)


def test_repulsion_via_direction_points_away():
    # Attraction made tiny, no vortex, no smoothing: the direction is that of the repulsion.
    params = _params(**{"apf.attraction_gain": 1e-6, "apf.vortex_gain": 0.0, "apf.smoothing": 0.0})
    obstacles = _obstacles([[4.0, 4.0]], [1.0])
    direction, has_candidate = apf_direction(ORIGIN, jnp.float32(-2.0), jnp.float32(5.0), obstacles,
                                             jnp.array([10.0, 0.0]), jnp.float32(-2.0), params)
    # Away from the obstacle is −3π/4, within ±1.2 rad of the heading (−2.0 rad), so not limited.
    np.testing.assert_allclose(direction, -0.75 * np.pi, atol=1e-4)
    assert bool(has_candidate)


def test_attraction_alone_points_at_target():
    params = _params(**{"apf.smoothing": 0.0})
    empty = _obstacles([[0.0, 0.0]], [1.0], valid=[False])
    position = jnp.array([2.0, 1.0])
    for target, expected in [((12.0, 1.0), 0.0), ((7.0, 6.0), np.pi / 4), ((4.0, -1.0), -np.pi / 4)]:
        direction, has_candidate = apf_direction(position, jnp.float32(0.0), jnp.float32(10.0), empty,
                                                 jnp.asarray(target), jnp.float32(0.0), params)
        np.testing.assert_allclose(direction, expected, atol=1e-5)
        assert bool(has_candidate)
    # With smoothing λ the step is (1 − λ) of the way.
    direction, _ = apf_direction(position, jnp.float32(0.0), jnp.float32(10.0), empty, jnp.array([7.0, 6.0]),
                                 jnp.float32(0.0), _params(**{"apf.smoothing": 0.5}))
    np.testing.assert_allclose(direction, np.pi / 8, atol=1e-5)


def test_head_on_vortex_turns_left_not_stalls():
    # Obstacle straight ahead, target straight behind it: without the vortex the force has no lateral part.
    params = _params(**{"apf.smoothing": 0.0})
    obstacles = _obstacles([[6.0, 0.0]], [1.0])
    direction, _ = apf_direction(ORIGIN, jnp.float32(0.0), jnp.float32(10.0), obstacles, jnp.array([12.0, 0.0]),
                                 jnp.float32(0.0), params)
    assert float(direction) > 0.3


def test_padding_and_permutation_change_nothing():
    params = jaxavoid.Params()
    position, heading, speed = jnp.array([1.0, 0.5]), jnp.float32(0.1), jnp.float32(8.0)
    target, previous = jnp.array([9.0, 1.0]), jnp.float32(0.05)
    pos = [[9.0, 1.5], [14.0, -2.0], [6.0, -3.0]]
    vel = [[0.0, -1.0], [-4.0, 0.0], [0.0, 1.5]]
    rad = [0.4, 1.0, 0.4]
    base = apf_direction(position, heading, speed, _obstacles(pos, rad, vel), target, previous, params)
    order = [2, 0, 1]
    permuted = apf_direction(position, heading, speed,
                             _obstacles([pos[i] for i in order], [rad[i] for i in order], [vel[i] for i in order]),
                             target, previous, params)
    padded = apf_direction(position, heading, speed,
                           _obstacles(pos + [[1.0, 0.5], [5.0, 0.0]], rad + [1.0, 3.0], vel + [[0.0, 0.0]] * 2,
                                      valid=[True] * 3 + [False] * 2), target, previous, params)
    assert abs(float(base[0])) > 0.0
    np.testing.assert_allclose(permuted[0], base[0], atol=1e-6)
    np.testing.assert_allclose(padded[0], base[0], atol=0.0)
    assert bool(base[1]) and bool(permuted[1]) and bool(padded[1])


def test_inside_enlarged_disc_brakes():
    obstacles = _obstacles([[1.5, 0.0]], [1.0])
    _, has_candidate = apf_direction(ORIGIN, jnp.float32(0.0), jnp.float32(5.0), obstacles, jnp.array([10.0, 0.0]),
                                     jnp.float32(0.0), jaxavoid.Params())
    assert not bool(has_candidate)


@pytest.mark.parametrize("case", ["on_top", "target_at_vehicle", "zero_speed"])
def test_finite_values_and_gradients(case):
    position = jnp.array([3.0, 1.0])
    target = position if case == "target_at_vehicle" else jnp.array([10.0, 1.0])
    obstacle = position if case == "on_top" else jnp.array([6.0, 2.0])
    speed = 0.0 if case == "zero_speed" else 6.0
    obstacles = _obstacles(obstacle[None], [1.0], [[1.0, -0.5]])

    def f(position, params):
        direction, _ = apf_direction(position, jnp.float32(0.2), jnp.float32(speed), obstacles, target,
                                     jnp.float32(0.1), params)
        return direction

    params = jaxavoid.Params()
    value = f(position, params)
    grad_position, grad_params = jax.grad(f, argnums=(0, 1))(position, params)
    assert np.isfinite(float(value))
    assert np.all(np.isfinite(grad_position))
    assert all(np.all(np.isfinite(g)) for g in jax.tree_util.tree_leaves(grad_params))
    # Everything at once: obstacle on top, target at the vehicle, zero speed → previous direction.
    if case == "target_at_vehicle":
        empty = _obstacles(position[None], [1.0], valid=[False])
        direction, has_candidate = apf_direction(position, jnp.float32(0.2), jnp.float32(0.0), empty, position,
                                                 jnp.float32(0.1), params)
        np.testing.assert_allclose(direction, 0.1, atol=1e-6)
        assert bool(has_candidate)


def test_closed_loop_empty_road_reaches_goal():
    scenario = jaxavoid.from_arrays([[0.0, 0.0], [60.0, 0.0]], capacity=4, start_speed=10.0)
    metrics = jaxavoid.rollout(scenario, jaxavoid.Params(),
                               jaxavoid.SimConfig(method="apf", horizon=200, obstacle_capacity=4)).metrics
    assert bool(metrics.success) and not bool(metrics.collision)
    assert float(metrics.max_lateral_deviation) < 0.05


def test_closed_loop_parked_car_avoided():
    scenario = jaxavoid.paper_road((25.0,), kind="static")[0]
    metrics = jaxavoid.rollout(scenario, jaxavoid.Params(), jaxavoid.SimConfig(method="apf", horizon=400)).metrics
    assert not bool(metrics.collision)
    assert bool(metrics.success)
    assert float(metrics.min_clearance) > 0.0


def test_batch_runs_with_some_successes():
    metrics = jaxavoid.evaluate(jaxavoid.random_road(jax.random.key(0), 64), jaxavoid.Params(),
                                jaxavoid.SimConfig(method="apf")).metrics
    assert metrics.success.shape == (64,)
    assert int(metrics.success.sum()) > 0
    outcomes = metrics.success.astype(int) + metrics.collision.astype(int) + metrics.timeout.astype(int)
    assert np.all(np.asarray(outcomes) == 1)
