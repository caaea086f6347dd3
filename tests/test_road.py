"""Road edges (jaxavoid.model.road and the planners that see them): hand-computed distances, leaving the road as an
outcome, braking instead of leaving, invariance under rigid motion and padding, finite values and gradients."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.model.road import (
    chains,
    clip_to_disc,
    closed_by_parked,
    edge_rows,
    edges_from_polylines,
    linked_discs,
    pad_segments,
    passage_stop_distance,
    road_heading,
    signed_edge_distance,
)
from tests import numpy_reference

STRAIGHT = np.array([[0.0, 0.0], [150.0, 0.0]])
LEFT = STRAIGHT + [0.0, 5.25]
RIGHT = STRAIGHT - [0.0, 1.75]


def _edges(capacity=1):
    return edges_from_polylines(LEFT, RIGHT, capacity, jnp.float32)


@pytest.mark.parametrize("point, expected", [((10.0, 0.0), 1.75), ((10.0, -2.0), -0.25), ((10.0, 5.0), 0.25),
                                             ((10.0, 6.0), -0.75), ((-3.0, 0.0), math.hypot(3.0, 1.75))])
def test_signed_edge_distance_by_hand(point, expected):
    assert float(signed_edge_distance(_edges(), jnp.asarray(point))) == pytest.approx(expected, abs=1e-5)


def test_no_valid_segment_is_infinitely_far():
    edges = edges_from_polylines(None, None, 3, jnp.float32)
    assert float(signed_edge_distance(edges, jnp.zeros(2))) == math.inf


def test_clip_to_disc_keeps_the_part_within_range():
    x0, y0, x1, y1, active = clip_to_disc(_edges(), jnp.asarray([10.0, 0.0]), 5.0)
    # the right edge y = -1.75 meets the circle of radius 5 at x = 10 ± sqrt(25 - 1.75²); the left edge is out of reach
    half_chord = math.sqrt(25.0 - 1.75 ** 2)
    assert bool(active[1, 0]) and not bool(active[0, 0])
    assert float(x0[1, 0]) == pytest.approx(-half_chord, abs=1e-4) and float(x1[1, 0]) == pytest.approx(half_chord,
                                                                                                      abs=1e-4)
    assert float(y0[1, 0]) == pytest.approx(-1.75) and float(y1[1, 0]) == pytest.approx(-1.75)


def test_right_edge_interval_by_hand():
    """At the lane centre, heading along the road at rest: the look-ahead is edge_lookahead; the right edge seen to
    that range ends at x = sqrt(L² − 1.75²), whose cone (R = r_v + edge_margin) gives the interval's upper end."""
    params = ja.Params().replace(**{"planner.edge_lookahead": 20.0})
    centre, half, sensed = edge_rows(jnp.asarray([50.0, 0.0]), jnp.float32(0.0), jnp.float32(0.0), _edges(), params)
    reach, look = 1.25, 20.0
    far = math.sqrt(look ** 2 - 1.75 ** 2)
    expected_high = math.atan2(-1.75, far) + math.asin(reach / look)
    assert bool(sensed[1])
    assert float(centre[1] + half[1]) == pytest.approx(expected_high, abs=1e-5)
    assert float(centre[1] - half[1]) == pytest.approx(math.atan2(-1.75, -far) - math.asin(reach / look), abs=1e-5)


def test_inside_the_widened_edge_blocks_the_half_plane():
    params = ja.Params()
    centre, half, _ = edge_rows(jnp.asarray([50.0, -1.0]), jnp.float32(0.0), jnp.float32(5.0), _edges(), params)
    assert float(centre[1]) == pytest.approx(-math.pi / 2, abs=1e-5) and float(half[1]) == pytest.approx(math.pi / 2)


def _road_scenario(heading=0.0, obstacles=None, capacity=1, **options):
    position, velocity, radius = obstacles if obstacles is not None else (None, None, None)
    return ja.from_arrays(STRAIGHT, position, velocity, radius, capacity=max(1, 0 if position is None else
                                                                             len(position)), start_speed=10.0,
                          start_heading=heading, left_edge=LEFT, right_edge=RIGHT, edge_capacity=capacity, **options)


@pytest.mark.parametrize("method", ["paper", "apf", "dwa"])
def test_a_car_aimed_at_an_edge_never_crosses_it(method):
    """An empty road, the car on the centre line between the lanes (2.5 m of room on either side of its disc) aimed
    0.3 rad at the right and at the left edge at 10 m/s, recorded rather than ended at the edge. (Aimed from the
    lane centre, 0.75 m from the edge, no bicycle within its steering limits can turn in time.)"""
    scenarios = ja.stack_scenarios([_road_scenario(heading=side * 0.3, start_position=[0.0, 1.75])
                                    for side in (-1.0, 1.0)])
    config = ja.SimConfig(method=method, horizon=300, obstacle_capacity=1, road_departure="record")
    metrics = ja.evaluate(scenarios, ja.Params(), config).metrics
    assert not np.any(np.asarray(metrics.off_road)), np.asarray(metrics.min_edge_clearance)
    assert np.all(np.asarray(metrics.min_edge_clearance) >= 0.0)
    assert np.all(np.asarray(metrics.time_off_road) == 0.0)


def test_the_direct_planner_leaves_the_road_and_that_ends_the_episode():
    """The lower baseline, aimed at the edge, crosses it: with "terminate" that is the one outcome, with "record"
    it drives on and reaches the goal with the flag set."""
    scenarios = ja.stack_scenarios([_road_scenario(heading=-1.0)])
    base = ja.SimConfig(method="direct", horizon=400, obstacle_capacity=1)
    ended = ja.evaluate(scenarios, ja.Params(), base).metrics
    assert bool(ended.off_road[0]) and not bool(ended.success[0] | ended.collision[0] | ended.timeout[0])
    assert float(ended.min_edge_clearance[0]) < 0.0 and float(ended.time_off_road[0]) == pytest.approx(base.dt)
    assert float(ended.reward_collision[0]) == pytest.approx(-15.0)
    recorded = ja.evaluate(scenarios, ja.Params(), base.replace(road_departure="record")).metrics
    assert bool(recorded.off_road[0]) and bool(recorded.success[0])
    assert float(recorded.time_off_road[0]) > base.dt


_BLOCKED_ROWS = 4  # the parked cars across the carriageway below; the closed-road test pads to the same rows


def test_a_blocked_carriageway_makes_the_car_brake_not_leave():
    """Parked cars across both lanes at 40 m: no legal gap for the vehicle's disc, so the car stops before them."""
    wall = [[40.0, y] for y in np.arange(-1.0, 5.0, 1.5)]
    assert len(wall) == _BLOCKED_ROWS
    scenario = _road_scenario(obstacles=(wall, np.zeros((len(wall), 2)), np.full(len(wall), 0.9)))
    config = ja.SimConfig(horizon=300, obstacle_capacity=len(wall))
    episode = ja.evaluate(ja.stack_scenarios([scenario]), ja.Params(), config.replace(record=True))
    metrics = episode.metrics
    assert bool(metrics.timeout[0]) and not bool(metrics.off_road[0] | metrics.collision[0])
    assert float(episode.trajectory.vehicle.speed[0, -1]) < 0.1


def test_road_heading_follows_the_nearest_segments():
    """Both sides along +x: heading 0. A left edge turned by 0.4 rad beside a straight right edge: the mean of the
    two unit directions, 0.2 rad. No valid segment: the fallback."""
    assert float(road_heading(_edges(), jnp.asarray([50.0, 0.0]), 1.0)) == pytest.approx(0.0, abs=1e-6)
    turned = ja.from_arrays(STRAIGHT, left_edge=[[0.0, 5.25], [100.0 * math.cos(0.4), 5.25 + 100.0 * math.sin(0.4)]],
                            right_edge=RIGHT).edges
    assert float(road_heading(turned, jnp.asarray([1.0, 0.0]), 1.0)) == pytest.approx(0.2, abs=1e-6)
    empty = _edges()
    empty = type(empty)(start=empty.start, end=empty.end, valid=jnp.zeros_like(empty.valid))
    assert float(road_heading(empty, jnp.asarray([1.0, 0.0]), 1.0)) == pytest.approx(1.0)


def test_a_closed_road_is_found_obstacle_by_obstacle():
    """Edges at +5.25 and −1.75, corridor 2.25 m (a 1 m disc twice plus 0.25 m), obstacles grown to r + 1 m.
    At (20, 0), r = 1: 3.25 m of room on the left, open. At (20, 2), r = 1.1: 1.15 m on the left and 1.65 m on the
    right, closed, 20.1 − 2.1 m ahead. Not sensed: open."""
    position = jnp.zeros(2)
    x, y = jnp.asarray([20.0, 20.0]), jnp.asarray([0.0, 2.0])
    grown = jnp.asarray([2.0, 2.1])
    both = jnp.asarray([True, True])
    distance = passage_stop_distance(_edges(), position, x, y, grown, both, 2.25)
    assert float(distance) == pytest.approx(math.hypot(20.0, 2.0) - 2.1, rel=1e-6)
    assert float(passage_stop_distance(_edges(), position, x[:1], y[:1], grown[:1], both[:1], 2.25)) == math.inf
    assert float(passage_stop_distance(_edges(), position, x, y, grown, jnp.asarray([True, False]), 2.25)) == math.inf


def test_a_closed_road_is_braked_for_in_time():
    """One parked car that closes the road (1.15 m and 1.65 m of room beside its grown disc) 30 m ahead of a car at
    12 m/s, whose braking distance is 24 m: the speed limit √(2·a_max·(D − r_v − stop_buffer)) makes it stop
    before the car, without a collision. (Its 2.65 m on the right fit the vehicle with 0.33 m a side: by default
    the car squeezes past it there, without touching it or the edge; the cap is checked with squeezing off.)"""
    # padded to the four obstacle rows of the blocked-carriageway test above, whose compiled loop it then shares
    # (padding rows change nothing: test_invariants.py)
    scenario = ja.from_arrays(STRAIGHT, [[31.0, 2.0]], [[0.0, 0.0]], [1.1], start_speed=12.0, left_edge=LEFT,
                              right_edge=RIGHT, capacity=_BLOCKED_ROWS)
    config = ja.SimConfig(horizon=300, obstacle_capacity=_BLOCKED_ROWS, record=True)
    episode = ja.evaluate(ja.stack_scenarios([scenario]), ja.Params().replace(**{"planner.squeeze_range": 0.0}),
                          config)
    assert not bool(episode.metrics.collision[0]) and not bool(episode.metrics.off_road[0])
    assert float(episode.trajectory.vehicle.speed[0, -1]) < 0.1
    assert float(episode.metrics.min_clearance[0]) > 0.5
    squeezed = ja.evaluate(ja.stack_scenarios([scenario]), ja.Params(), config)
    assert not bool(squeezed.metrics.collision[0]) and not bool(squeezed.metrics.off_road[0])
    assert float(np.max(np.asarray(squeezed.trajectory.vehicle.x[0]))) > 31.0 + 1.1 + 1.0  # past it
    assert float(squeezed.metrics.min_clearance[0]) > 0.1 and float(squeezed.metrics.min_edge_clearance[0]) > 0.1


def test_parked_cars_close_the_road_only_as_a_chain_without_a_gap():
    """Edges at +5.25 and −1.75, a 1 m vehicle disc (it needs 2 m): one car of r = 1 at y = 1 leaves 3.25 m on the
    left and 1.75 m on the right, open. A second at (20, 4.2) leaves the left 0.05 m, and between the two
    3.2 − 2 = 1.2 m: closed. Moved to (40, 4.2), the gap between them is 20 m: open. Moving: not counted."""
    def closed(points, static=(True, True)):
        points = jnp.asarray(points)
        return bool(closed_by_parked(_edges(), points, jnp.ones(len(points)), jnp.asarray(static[:len(points)]), 1.0))

    assert not closed([[20.0, 1.0]])
    assert closed([[20.0, 1.0], [20.0, 4.2]])
    assert not closed([[20.0, 1.0], [40.0, 4.2]])
    assert not closed([[20.0, 1.0], [20.0, 4.2]], static=(True, False))


@pytest.mark.parametrize("count", [1, 2, 3, 8, 17, 33])
def test_a_line_of_discs_linked_to_their_neighbours_only_is_one_chain(count):
    """The longest path a chain of N can hold, N − 1 links: the bit-set squaring must reach its far end, also past one
    32-bit word (N = 33)."""
    position = jnp.stack([jnp.arange(count, dtype=jnp.float32) * 3.0, jnp.zeros(count)], axis=-1)
    linked = linked_discs(position, jnp.ones(count), jnp.ones(count, dtype=bool), 1.5)  # gaps of 1 m link
    np.testing.assert_array_equal(np.asarray(linked), np.abs(np.subtract.outer(range(count), range(count))) <= 1)
    assert np.asarray(chains(linked)).all()


@pytest.mark.parametrize("count", [8, 16, 40])
def test_chains_are_the_connected_components_of_the_links(count):
    rng = np.random.default_rng(count)
    for spread in (15.0, 60.0, 250.0):
        position = rng.uniform([0.0, 0.0], [spread, 5.0], size=(count, 2)).astype(np.float32)
        member = rng.random(count) < 0.7
        linked = np.asarray(linked_discs(jnp.asarray(position), jnp.ones(count), jnp.asarray(member), 2.3))
        expected = numpy_reference.linked_components(linked)
        np.testing.assert_array_equal(np.asarray(chains(jnp.asarray(linked))), expected)


def test_rigid_motion_moves_the_trajectory_with_the_road():
    angle, shift = 0.7, np.array([12.0, -30.0])
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])

    def move(points):
        return np.asarray(points) @ rotation.T + shift

    obstacles = ([[30.0, 0.3]], [[0.0, 0.0]], [1.0])
    base = _road_scenario(obstacles=obstacles)
    moved = ja.from_arrays(move(STRAIGHT), move(obstacles[0]), [[0.0, 0.0]], [1.0], capacity=1, start_speed=10.0,
                           start_heading=angle, left_edge=move(LEFT), right_edge=move(RIGHT), edge_capacity=1)
    config = ja.SimConfig(horizon=200, obstacle_capacity=1, record=True)
    a = ja.rollout(base, ja.Params(), config)
    b = ja.rollout(moved, ja.Params(), config)
    xy = np.stack([np.asarray(a.trajectory.vehicle.x), np.asarray(a.trajectory.vehicle.y)], axis=-1)
    xy_moved = np.stack([np.asarray(b.trajectory.vehicle.x), np.asarray(b.trajectory.vehicle.y)], axis=-1)
    np.testing.assert_allclose(move(xy), xy_moved, atol=2e-2)
    np.testing.assert_allclose(float(a.metrics.min_edge_clearance), float(b.metrics.min_edge_clearance), atol=2e-3)


def test_padding_edge_segments_changes_nothing():
    obstacles = ([[30.0, 0.3]], [[0.0, 0.0]], [1.0])
    # recorded, as in the rigid-motion test above: the tight case is that test's compiled loop (recording adds the
    # trajectory and changes no metric)
    config = ja.SimConfig(horizon=200, obstacle_capacity=1, record=True)
    tight = ja.rollout(_road_scenario(obstacles=obstacles, capacity=1), ja.Params(), config).metrics
    padded = ja.rollout(_road_scenario(obstacles=obstacles, capacity=6), ja.Params(), config).metrics
    for name in type(tight).__dataclass_fields__:
        np.testing.assert_array_equal(np.asarray(getattr(tight, name)), np.asarray(getattr(padded, name)), name)


def test_segment_rows_padded_to_the_vector_width_give_the_same_edge_rows():
    roads = ja.random_road(jax.random.key(3), 64, road=True)  # 15 segments a side
    padded = pad_segments(roads.edges)
    assert padded.valid.shape == (64, 2, 16) and padded.start.shape == (64, 2, 16, 2)
    assert not np.asarray(padded.valid[..., 15]).any() and pad_segments(padded) is padded and pad_segments(None) is None
    offsets = jax.random.uniform(jax.random.key(4), (64, 2), minval=-8.0, maxval=8.0)
    position = jnp.stack([roads.vehicle.x + 10.0, roads.vehicle.y], axis=-1) + offsets
    params = ja.Params()

    def rows(edges):
        return jax.vmap(lambda p, h, v, e: (*edge_rows(p, h, v, e, params), signed_edge_distance(e, p),
                                            road_heading(e, p, h)))(position, roads.vehicle.heading,
                                                                    roads.vehicle.speed, edges)

    for a, b in zip(rows(roads.edges), rows(padded), strict=True):
        if a.dtype == bool:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        else:  # the same arithmetic; the vectorised code may round an angle's last bit differently
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-6)


def test_values_and_gradients_are_finite_on_an_edge():
    on_edge = jnp.asarray([20.0, -1.75])

    def measures(point):
        distance = signed_edge_distance(_edges(), point)
        centre, half, _ = edge_rows(point, jnp.float32(0.0), jnp.float32(0.0), _edges(), ja.Params())
        return distance + jnp.sum(centre) + jnp.sum(half)

    # under jit, as everywhere else in the package: op-by-op (eager) differentiation compiles every primitive
    value, gradient = jax.jit(jax.value_and_grad(measures))(on_edge)
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(gradient)))
    # and through a whole relaxed rollout started on the edge
    scenario = ja.from_arrays(STRAIGHT, start_speed=5.0, start_position=[0.0, -1.75], left_edge=LEFT,
                              right_edge=RIGHT, capacity=1)
    config = ja.SimConfig(horizon=30, obstacle_capacity=1, planner_mode="relaxed", road_departure="record")

    def loss(params):
        return ja.loop.rollout_unchecked(scenario, params, config).soft.episode_return

    grads = jax.jit(jax.grad(loss))(ja.Params())
    assert all(np.isfinite(np.asarray(leaf)).all() for leaf in jax.tree_util.tree_leaves(grads))


def test_random_roads_with_a_road_put_parked_cars_on_the_carriageway():
    scenarios = ja.random_road(jax.random.key(3), 64, kind_weights=(1.0, 0.0, 0.0, 0.0), road=True)
    points, normal_distance = np.asarray(scenarios.obstacles.position), []
    for i in range(scenarios.count):
        edges = jax.tree_util.tree_map(lambda x, i=i: x[i], scenarios.edges)
        for row in np.flatnonzero(np.asarray(scenarios.obstacles.valid[i])):
            normal_distance.append(float(signed_edge_distance(edges, jnp.asarray(points[i, row])))
                                   - float(scenarios.obstacles.radius[i, row]))
    assert min(normal_distance) >= -1e-4
