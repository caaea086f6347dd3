"""The artificial-potential-field reference planner (jaxavoid.planners.apf)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.planners import apf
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


# On a road (the spec's "Road edges", APF): the edges' repulsion, the turning envelope, the stop on the chosen ray.

STRAIGHT = np.array([[0.0, 0.0], [150.0, 0.0]])
LEFT_EDGE, RIGHT_EDGE = STRAIGHT + [0.0, 5.25], STRAIGHT - [0.0, 1.75]


def _road_edges():
    from jaxavoid.model.road import edges_from_polylines
    return edges_from_polylines(LEFT_EDGE, RIGHT_EDGE, 1, jnp.float32)


def test_edge_force_by_hand():
    """0.5 m right of the path the right edge (y = -1.75) is 1.25 m away, its surface 0.25 m: with the defaults
    (k_e = 0.5 m, rho_e = 1 m) it pushes along +y with 0.5·(1/0.25 - 1)/0.25² = 24; the left edge (4.75 m) is beyond
    its influence. At the lane centre (surface 0.75 m): 0.5·(4/3 - 1)/0.75² = 0.2963."""
    params = jaxavoid.Params()
    for y, expected in ((-0.5, 24.0), (0.0, 0.5 * (1 / 0.75 - 1.0) / 0.75**2)):
        fx, fy = apf.edge_repulsion(jnp.array([50.0, y]), jnp.float32(10.0), _road_edges(), params)
        np.testing.assert_allclose([float(fx), float(fy)], [0.0, expected], rtol=1e-5, atol=1e-6)


def test_turning_envelope_by_hand():
    """At the lane centre heading along the road at 10 m/s: room 1.75 - 1.25 = 0.5 m on the right, 4 m on the left;
    rr = 2.7/tan 0.5, B = 10 m: a_s = atan2(rr, B) + asin((d_s - rr)/sqrt(rr² + B²))."""
    rr, lag = 2.7 / math.tan(0.5), 10.0
    expected = [math.atan2(rr, lag) + math.asin((d - rr) / math.hypot(rr, lag)) for d in (4.0, 0.5)]
    low, high = apf.turning_envelope(jnp.array([50.0, 0.0]), jnp.float32(0.0), jnp.float32(10.0), _road_edges(),
                                     jaxavoid.Params())
    np.testing.assert_allclose([float(-low), float(high)], [expected[1], expected[0]], rtol=1e-5)
    # On the widened edge itself (room 0) only the road's direction and away from the edge are left.
    low, _ = apf.turning_envelope(jnp.array([50.0, -0.5]), jnp.float32(0.0), jnp.float32(10.0), _road_edges(),
                                  jaxavoid.Params())
    assert abs(float(low)) < 1e-5


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_aimed_at_an_edge_never_crosses_it(side):
    """An empty road whose path leads across an edge: the sub-target pulls the car over the right (side -1) or the
    left (side +1) edge at 10 m/s from the lane centre. Recorded rather than ended at the edge: the disc never
    crosses it. It is not a car that only brakes: it drives the straight 20 m before the path turns away."""
    path = [[0.0, 0.0], [20.0, 0.0], [60.0, side * 12.0], [150.0, side * 12.0]]
    scenario = jaxavoid.from_arrays(path, capacity=1, start_speed=10.0, left_edge=LEFT_EDGE, right_edge=RIGHT_EDGE)
    config = jaxavoid.SimConfig(method="apf", horizon=300, obstacle_capacity=1, road_departure="record")
    metrics = jaxavoid.evaluate(jaxavoid.stack_scenarios([scenario]), jaxavoid.Params(), config).metrics
    assert not bool(metrics.off_road[0]) and float(metrics.min_edge_clearance[0]) >= 0.0
    assert float(metrics.path_length[0]) > 20.0


@pytest.mark.parametrize("speed", [0.0, 8.0])
def test_finite_values_and_gradients_on_an_edge(speed):
    """The disc on the widened right edge, the vehicle's centre on the edge (at rest the envelope's asin ratio is
    then past −1, where asin' is infinite), the disc near the left edge; an obstacle ahead: the direction, the speed
    factor and the stopping speed and their gradients stay finite."""
    obstacles = _obstacles([[58.0, 0.0]], [1.0])
    edges = _road_edges()

    def f(position, params):
        direction, (factor, limit), _ = apf._plan(position, jnp.float32(-0.3), jnp.float32(speed), obstacles,
                                                  jnp.array([57.0, 0.0]), jnp.float32(-0.2), params, edges)
        return direction + factor + 1e-3 * limit

    params = jaxavoid.Params()
    value_and_grad = jax.jit(jax.value_and_grad(f, argnums=(0, 1)))
    for y in (-0.75, -1.75, 4.0, 2.0):  # the right edge 1 m and 0 m off, the left edge 1.25 m and 3.25 m off
        value, (grad_position, grad_params) = value_and_grad(jnp.array([50.0, y]), params)
        assert np.isfinite(float(value))
        assert np.all(np.isfinite(np.asarray(grad_position)))
        assert all(np.all(np.isfinite(g)) for g in jax.tree_util.tree_leaves(grad_params))


def _reference_states(count=6, per_road=20, seed=0):
    """(road, position, heading, speed, target, previous direction) drawn on random roads with edges: anywhere
    across the carriageway (from 0.5 m right of the path to 4.5 m left of it), heading up to ±0.5 rad from the
    path's, 0-14 m/s, the sub-target 7 m ahead on the path; the obstacles where the road starts them."""
    scenarios = jaxavoid.random_road(jax.random.key(3), count, road=True)
    rng = np.random.default_rng(seed)
    points, tangents = np.asarray(scenarios.path.points), np.asarray(scenarios.path.tangent)
    states = []
    for i in range(count):
        for _ in range(per_road):
            j = int(rng.integers(1, tangents.shape[1] - 1))
            t = tangents[i, j]
            normal = np.array([-t[1], t[0]])
            base = points[i, j] + rng.uniform(0.0, 1.0) * (points[i, j + 1] - points[i, j])
            position = base + rng.uniform(-0.5, 4.5) * normal
            heading = math.atan2(t[1], t[0]) + rng.uniform(-0.5, 0.5)
            states.append((i, position, heading, rng.uniform(0.0, 14.0), base + 7.0 * t,
                           heading + rng.uniform(-0.3, 0.3)))
    return scenarios, states


def test_planner_matches_numpy_reference_on_roads():
    """Direction, has_candidate, speed factor and stopping speed against tests/numpy_reference.apf_planner (float64)
    at 120 states drawn on six random roads with edges."""
    from tests import numpy_reference
    params = jaxavoid.Params()
    with jax.enable_x64(True):
        scenarios, states = _reference_states()
        plan = jax.jit(apf._plan)
        checked = clipped = stopping = 0
        for i, position, heading, speed, target, previous in states:
            scenario = jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], scenarios)
            obstacles = scenario.obstacles
            direction, (factor, limit), has = plan(jnp.asarray(position), heading, speed, obstacles,
                                                   jnp.asarray(target), previous, params, scenario.edges)
            expected = numpy_reference.apf_planner(
                position, heading, speed, np.asarray(obstacles.position), np.asarray(obstacles.velocity),
                np.asarray(obstacles.radius), np.asarray(obstacles.valid), target, previous,
                edge_start=np.asarray(scenario.edges.start), edge_end=np.asarray(scenario.edges.end),
                edge_valid=np.asarray(scenario.edges.valid))
            where = f"road {i}, position {position}, heading {heading}, speed {speed}"
            assert bool(has) == expected["has_candidate"], where
            assert abs(float(jaxavoid.core.geometry.wrap_angle(direction - expected["direction"]))) < 1e-6, where
            assert float(factor) == pytest.approx(expected["speed_factor"], abs=1e-6), where
            assert float(limit) == pytest.approx(expected["speed_limit"], rel=1e-6, abs=1e-6), where
            checked += 1
            clipped += expected["speed_factor"] < 1.0 or not expected["has_candidate"]
            stopping += expected["speed_limit"] < 100.0
    # The set exercises the road's additions, not free driving alone.
    assert checked == 120 and clipped >= 10 and stopping >= 5, (clipped, stopping)
