"""Gap acceptance, car following and squeezing past parked cars of the paper's planner on a road
(``jaxavoid.planners.road_rules``, spec "Lanes and gaps" and "Squeezing past"): hand-computed judgements, small
hand-built scenes against the NumPy reference, the collision each rule prevents, and nothing without edges."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.model.road import chain_rooms, edges_from_polylines
from jaxavoid.planners import free_sectors, road_rules
from jaxavoid.planners.road_rules import lane_line, lane_view, pass_time
from tests import numpy_reference

STRAIGHT = np.array([[0.0, 0.0], [150.0, 0.0]])
LEFT = STRAIGHT + [0.0, 5.25]
RIGHT = STRAIGHT - [0.0, 1.75]
GAP_OFF = {"planner.gap_range": 0.0}  # no oncoming car is ever considered: every pass is accepted


def _edges():
    return edges_from_polylines(LEFT, RIGHT, 1, jnp.float32)


def _obstacles(position, velocity):
    count = len(position)
    return Obstacles(position=jnp.asarray(position, jnp.float32), velocity=jnp.asarray(velocity, jnp.float32),
                     radius=jnp.ones(count, jnp.float32), valid=jnp.ones(count, bool))


def _view(position, velocity, params=None):
    return lane_view(jnp.zeros(2), jnp.float32(10.0), _obstacles(position, velocity), params or ja.Params(), _edges(),
                     jnp.float32(0.0))


def test_pass_time_by_hand():
    """Gaining 31 m from 10 m/s at 2 m/s²: (√(100 + 124) − 10)/2 = 2.4833 s, more than 31/15 = 2.07 s at v_max.
    Gaining 26 m from rest on a car at 4 m/s (relative speed −4): (√(16 + 104) + 4)/2 s. Gaining 60 m at 14 m/s
    would take 1.37 s accelerating, but at v_max = 15 m/s it takes 4 s."""
    assert float(pass_time(31.0, 10.0, 2.0, 15.0)) == pytest.approx((np.sqrt(224.0) - 10.0) / 2.0, rel=1e-6)
    assert float(pass_time(26.0, -4.0, 2.0, 11.0)) == pytest.approx((np.sqrt(16.0 + 104.0) + 4.0) / 2.0, rel=1e-6)
    assert float(pass_time(60.0, 14.0, 2.0, 15.0)) == pytest.approx(4.0, rel=1e-6)  # the top-speed bound holds
    assert float(pass_time(0.0, 0.0, 2.0, 15.0)) == 0.0


def test_gap_acceptance_by_hand():
    """A parked car (r = 1) 20 m ahead in the lane blocks it (its disc grown by 1 m leaves −0.25 m to either side):
    X = 20 + 2 + 1 + 8 = 31 m, T = 2.4833 s. With 2 s to spare (gap_margin) an oncoming car 60 m ahead at 8 m/s has
    the slack 60 − 8·(T + 2) − 3 − 31 = −9.87 m: the pass is refused and the lane kept; at 80 m it is +10.13 m:
    accepted. With the default 10 s the car at 80 m is refused too: 80 − 8·(T + 10) − 34 = −53.87 m."""
    time = (np.sqrt(224.0) - 10.0) / 2.0
    default = _view([[20.0, 0.0], [80.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0]])
    assert float(default.slack[1]) == pytest.approx(80.0 - 8.0 * (time + 10.0) - 3.0 - 31.0, abs=1e-4)
    assert not bool(default.allowed) and bool(default.restrict)
    two_seconds = ja.Params().replace(**{"planner.gap_margin": 2.0})
    view = _view([[20.0, 0.0], [60.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0]], two_seconds)
    assert float(view.slack[1]) == pytest.approx(60.0 - 8.0 * (time + 2.0) - 3.0 - 31.0, abs=1e-4)
    assert float(view.slack[0]) == np.inf  # the parked car is no oncoming car
    assert bool(view.in_lane) and not bool(view.allowed) and bool(view.restrict)
    view = _view([[20.0, 0.0], [80.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0]], two_seconds)
    assert float(view.slack[1]) == pytest.approx(80.0 - 8.0 * (time + 2.0) - 3.0 - 31.0, abs=1e-4)
    assert bool(view.allowed) and not bool(view.restrict)
    # an oncoming car already behind the vehicle, or one in the ego lane's direction, does not count
    view = _view([[20.0, 0.0], [-5.0, 3.5], [40.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0], [8.0, 0.0]], two_seconds)
    assert bool(view.allowed)


def test_car_following_by_hand():
    """A car 15 m ahead in the lane at 4 m/s: surface gap 14 m, v ≤ 4 + √(2·2·(14 − 1 − 3)) = 10.32 m/s. Beside the
    lane (in the oncoming lane) it caps nothing."""
    view = _view([[15.0, 0.0]], [[4.0, 0.0]])
    assert float(view.follow_limit) == pytest.approx(4.0 + np.sqrt(40.0), rel=1e-6)
    assert float(_view([[15.0, 3.5]], [[4.0, 0.0]]).follow_limit) == np.inf


def test_the_lane_line_is_the_right_edge_shifted_by_the_lane_width():
    lane = lane_line(_edges(), 3.5)
    np.testing.assert_allclose(np.asarray(lane.start[0]), [[0.0, 1.75]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(lane.end[0]), [[150.0, 1.75]], atol=1e-5)
    np.testing.assert_array_equal(np.asarray(lane.start[1]), np.asarray(_edges().start[1]))


def _scene(obstacles, velocities, edges=True):
    """A scene on the straight road (every scene three rows, so that all share one compilation)."""
    road = {"left_edge": LEFT, "right_edge": RIGHT} if edges else {}
    return ja.from_arrays(STRAIGHT, obstacles, velocities, [1.0] * len(obstacles), capacity=3, start_speed=10.0,
                          **road)


PASS_SCENE = ([[40.0, 0.0], [80.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0]])  # a parked car, an oncoming car at 8 m/s


def _run(scenario, params, horizon=400):
    config = ja.SimConfig(horizon=horizon, obstacle_capacity=3, record=True)
    return ja.evaluate(ja.stack_scenarios([scenario]), params, config), config


def _reference(scenario, config, start=(0.0, 0.0), speed=10.0):
    """The NumPy reference on a scene that starts at ``start``, heading along the road at ``speed``."""
    return numpy_reference.simulate(
        np.asarray(scenario.path.points), np.asarray(scenario.obstacles.position),
        np.asarray(scenario.obstacles.velocity), np.asarray(scenario.obstacles.radius),
        np.asarray(scenario.obstacles.valid),
        {"x": start[0], "y": start[1], "heading": 0.0, "speed": speed, "steer": 0.0},
        float(scenario.subtarget_s), horizon=config.horizon, dt=config.dt, edge_start=np.asarray(scenario.edges.start),
        edge_end=np.asarray(scenario.edges.end), edge_valid=np.asarray(scenario.edges.valid))


def _float64_matches_reference(make_scene, params, config, **start):
    """The scene ``make_scene()`` built and run in float64 drives the NumPy reference's trajectory (x, y, speed to
    1e-6); returns the reference's (trajectory, metrics). ``start``: :func:`_reference`'s start and speed."""
    with jax.enable_x64(True):
        episode, _ = _run(make_scene(), params)
        reference, reference_metrics = _reference(make_scene(), config, **start)
    for field in ("x", "y", "speed"):
        np.testing.assert_allclose(np.asarray(getattr(episode.trajectory.vehicle, field)[0]), reference[field],
                                   rtol=1e-6, atol=1e-6, err_msg=field)
    return reference, reference_metrics


def test_the_car_waits_for_the_oncoming_car_then_passes():
    """A car parked in the lane 40 m ahead, an oncoming car 80 m ahead at 8 m/s. Without gap acceptance the car
    swerves into the oncoming lane and meets the oncoming car; with it, it stops in its lane behind the parked car,
    lets the oncoming car pass, then passes and reaches the goal. The NumPy reference (spec "Lanes and gaps")
    drives the same trajectory."""
    scenario = _scene(*PASS_SCENE)
    blind, _ = _run(scenario, ja.Params().replace(**GAP_OFF))
    assert bool(blind.metrics.collision[0]) and int(blind.metrics.collision_obstacle[0]) == 1
    episode, config = _run(scenario, ja.Params())
    metrics, trajectory = episode.metrics, episode.trajectory
    assert bool(metrics.success[0]) and not bool(metrics.collision[0]) and not bool(metrics.off_road[0])
    x, y = np.asarray(trajectory.vehicle.x[0]), np.asarray(trajectory.vehicle.y[0])
    oncoming_x = np.asarray(trajectory.obstacle_position[0, :, 1, 0])
    before = oncoming_x > x - 3.0  # the oncoming car has not yet passed the vehicle
    assert np.all(y[before] < 1.75)  # ... and the vehicle's centre stays in its lane meanwhile
    assert float(np.min(np.asarray(trajectory.vehicle.speed[0]))) < 0.5  # it waited
    assert np.all(x[before] < 40.0 - 2.0 - 1.0)  # behind the parked car
    with jax.enable_x64(True):
        scenario64 = _scene(*PASS_SCENE)
        episode64, _ = _run(scenario64, ja.Params())
        reference, reference_metrics = _reference(scenario64, config)
    for field in ("x", "y", "speed"):
        np.testing.assert_allclose(np.asarray(getattr(episode64.trajectory.vehicle, field)[0]), reference[field],
                                   rtol=1e-6, atol=1e-6, err_msg=field)
    assert reference_metrics["success"]


def test_the_car_follows_a_slower_car_while_the_pass_is_refused():
    """A car at 4 m/s 25 m ahead in the lane, oncoming cars at 8 m/s 90 m and 125 m ahead: passing is refused, and
    the car follows at the slower car's speed (not stopping dead), a safe gap behind it, without a collision."""
    scenario = _scene([[25.0, 0.0], [90.0, 3.5], [125.0, 3.5]], [[4.0, 0.0], [-8.0, 0.0], [-8.0, 0.0]])
    episode, config = _run(scenario, ja.Params())
    trajectory = episode.trajectory
    assert not bool(episode.metrics.collision[0])
    speed = np.asarray(trajectory.vehicle.speed[0])
    following = slice(int(6.0 / config.dt), int(9.0 / config.dt))  # before the oncoming cars have passed
    assert np.all((speed[following] > 3.5) & (speed[following] < 5.0))
    gap = np.asarray(trajectory.obstacle_position[0, :, 0, 0]) - np.asarray(trajectory.vehicle.x[0]) - 2.0
    before = np.asarray(trajectory.obstacle_position[0, :, 2, 0]) > np.asarray(trajectory.vehicle.x[0])
    assert np.min(gap[before]) > ja.Params().planner.follow_buffer
    assert np.all(np.asarray(trajectory.vehicle.y[0])[before] < 1.75)


def test_without_edges_the_lane_rules_do_nothing():
    """The same scene in an open area: changing every lane parameter changes no metric."""
    scenario = _scene(*PASS_SCENE, edges=False)
    changed = ja.Params().replace(**{"planner.gap_range": 0.0, "planner.lane_width": 1.0, "planner.wait_buffer": 0.0,
                                     "planner.follow_decel": 9.0, "planner.follow_buffer": 0.0})
    first, _ = _run(scenario, ja.Params())
    second, _ = _run(scenario, changed)
    for name in type(first.metrics).__dataclass_fields__:
        np.testing.assert_array_equal(np.asarray(getattr(first.metrics, name)),
                                      np.asarray(getattr(second.metrics, name)), err_msg=name)


def test_values_and_gradients_stay_finite_through_the_lane_rules():
    """At a slack of exactly 0, a car exactly at the follow buffer, and through the relaxed decision where the
    lane is kept: finite values and gradients."""
    time = (np.sqrt(224.0) - 10.0) / 2.0
    at_zero = 8.0 * (time + 2.0) + 3.0 + 31.0  # the oncoming car's distance that gives slack 0

    def judged(shift):
        view = _view(jnp.asarray([[20.0, 0.0], [at_zero, 3.5]]) + shift[None, :], [[0.0, 0.0], [-8.0, 0.0]])
        return jnp.sum(jnp.where(jnp.isfinite(view.slack), view.slack, 0.0))

    # under jit, as the package runs them: op-by-op (eager) differentiation compiles every primitive on its own
    # (the same slack, -3.8e-6 in float32, either way)
    value, gradient = jax.jit(jax.value_and_grad(judged))(jnp.zeros(2))
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(gradient)))
    follow = jax.jit(jax.grad(lambda x: _view(jnp.stack([x, jnp.float32(0.0)])[None], [[4.0, 0.0]]).follow_limit))
    assert np.isfinite(float(follow(jnp.float32(5.0))))  # surface gap 4 = r_v + buffer: the √ at 0
    waiting = _scene([[20.0, 0.0], [60.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0]])  # the lane is kept: both blended
    config = ja.SimConfig(obstacle_capacity=3, planner_mode="relaxed")

    def loss(params):
        control = ja.loop.decide(waiting, params, config).control
        return control.accel + control.steer_rate

    grads = jax.jit(jax.grad(loss))(ja.Params())
    assert all(np.isfinite(np.asarray(leaf)).all() for leaf in jax.tree_util.tree_leaves(grads))


def test_out_of_its_lane_the_car_returns_before_an_oncoming_car():
    """The car starts in the oncoming lane at 8 m/s beside its own lane, a car parked in its lane 20 m ahead, an
    oncoming car 60 m ahead at 8 m/s. Its slack is negative, so the oncoming car leaves the planner's rows (returning
    has priority: braking for it in its lane only waits for it): the car slips back into its lane past the parked car
    and reaches the goal. (Planning around the oncoming car instead, it braked in the oncoming lane and was hit.)"""
    scenario = ja.from_arrays(STRAIGHT, [[60.0, 3.5], [20.0, 0.0]], [[-8.0, 0.0], [0.0, 0.0]], [1.0, 1.0], capacity=3,
                              start_speed=8.0, start_position=[0.0, 3.5], left_edge=LEFT, right_edge=RIGHT)
    state = scenario.vehicle
    situation = ja.loop.situation_of(scenario.path, scenario.subtarget_s, state, scenario.obstacles, state.heading,
                                     ja.Params())[0]
    lane, seen = road_rules.lane_rules(situation, ja.Params(), scenario.edges)
    assert not bool(lane.in_lane) and float(lane.slack[0]) < 0.0
    np.testing.assert_array_equal(np.asarray(seen.obstacles.valid), [False, True, False])
    episode, _ = _run(scenario, ja.Params())
    assert bool(episode.metrics.success[0]) and not bool(episode.metrics.collision[0])


BEHIND_SCENE = ([[50.0, 3.5], [15.0, 0.0]], [[-8.0, 0.0], [6.0, 0.0]])  # an oncoming car, a slower car in the lane


def _behind_scene():
    return ja.from_arrays(STRAIGHT, *BEHIND_SCENE, [1.0, 1.0], capacity=3, start_speed=8.0, start_position=[0.0, 3.5],
                          left_edge=LEFT, right_edge=RIGHT)


def test_out_of_its_lane_the_car_returns_behind_a_slower_car():
    """The car starts in the oncoming lane at 8 m/s, a car 15 m ahead in its own lane at 6 m/s, an oncoming car
    50 m ahead at 8 m/s. The slower car leaves no corridor to the right edge, so its interval is widened to the
    view's right edge, and the widening holds the sub-target, 7–8 m ahead in the lane; but the slower car's
    enlarged disc begins beyond the sub-target by more than the 1 m the car needs to brake from 8 to 6 m/s at
    ``follow_decel`` (spec "Road edges", free sectors 7), so the way back is open. The
    car returns behind the slower car, stays behind it until the oncoming car has passed, and reaches the goal.
    (Judged with the widening, the way back stayed closed, and the car drove on beside the slower car into the
    oncoming one.) The NumPy reference drives the same trajectory."""
    scenario, params = _behind_scene(), ja.Params()
    state = scenario.vehicle
    situation = ja.loop.situation_of(scenario.path, scenario.subtarget_s, state, scenario.obstacles, state.heading,
                                     params)[0]
    _, seen = road_rules.lane_rules(situation, params, scenario.edges)
    rows = free_sectors.obstacle_rows(state.position, state.heading, state.speed, seen.obstacles, params,
                                      scenario.edges)
    target, rho = float(situation.target_direction), float(situation.rho)
    reach = float(jnp.hypot(rows.offset_x[1], rows.offset_y[1])) - (1.0 + 1.0 + 1.0)  # d − (r + d_safe + r_v)
    assert 7.0 < rho and reach - rho > (8.0 - 6.0) ** 2 / (2.0 * 2.0)  # beyond the sub-target by more than braking
    assert float(rows.low[1]) <= target <= float(rows.high[1])  # the widened interval holds the sub-target
    assert not float(rows.disc_low[1]) <= target <= float(rows.disc_high[1])  # the disc's own does not
    assert bool(road_rules.target_reachable(state.position, state.heading, state.speed, rows,
                                            situation.target_direction, situation.rho, params, scenario.edges,
                                            seen.obstacles))
    episode, config = _run(scenario, params)
    metrics, trajectory = episode.metrics, episode.trajectory
    assert bool(metrics.success[0]) and not bool(metrics.collision[0]) and not bool(metrics.off_road[0])
    x, y = np.asarray(trajectory.vehicle.x[0]), np.asarray(trajectory.vehicle.y[0])
    oncoming_x, slower_x = (np.asarray(trajectory.obstacle_position[0, :, row, 0]) for row in (0, 1))
    meeting = np.argmax(oncoming_x < x)  # the first step with the oncoming car behind the vehicle
    assert meeting > 0 and y[meeting] < 1.75 and x[meeting] < slower_x[meeting]  # back in its lane, behind
    with jax.enable_x64(True):
        scenario64 = _behind_scene()
        episode64, _ = _run(scenario64, params)
        reference, reference_metrics = _reference(scenario64, config, start=(0.0, 3.5), speed=8.0)
    for field in ("x", "y", "speed"):
        np.testing.assert_allclose(np.asarray(getattr(episode64.trajectory.vehicle, field)[0]), reference[field],
                                   rtol=1e-6, atol=1e-6, err_msg=field)
    assert reference_metrics["success"]


NO_SQUEEZE = {"planner.squeeze_range": 0.0}  # spec "Squeezing past" off: margin-closed passages are waited at


def test_barely_open_passage_closes_the_road():
    """A parked car (r = 1.09) 0.78 m left of the path leaves 2.38 m between its disc grown by the 1 m margin and
    the left edge: the corridor 2·r_v + edge_margin = 2.25 m fits, but the free sector through it is narrower than
    θ_min until the car is on top of it, and without ``passage_slack`` the car drives into the parked car. With the
    default slack (0.5 m: 2.38 < 2.75) the passage closes the road, and, without squeezing past it, the car stops
    before it, on the road."""
    scene = ja.from_arrays(STRAIGHT, [[40.0, 0.78]], [[0.0, 0.0]], [1.09], capacity=1, start_speed=10.0,
                           left_edge=LEFT, right_edge=RIGHT)
    scenarios, config = ja.stack_scenarios([scene]), ja.SimConfig(horizon=150, obstacle_capacity=1, record=True)
    loose = ja.evaluate(scenarios, ja.Params().replace(**{"planner.passage_slack": 0.0}, **NO_SQUEEZE), config)
    kept = ja.evaluate(scenarios, ja.Params().replace(**NO_SQUEEZE), config)
    assert bool(loose.metrics.collision[0])
    metrics = kept.metrics
    assert not bool(metrics.collision[0]) and not bool(metrics.off_road[0]) and bool(metrics.timeout[0])
    assert float(metrics.min_clearance[0]) > 0.1
    assert float(np.max(np.asarray(kept.trajectory.vehicle.x[0]))) < 40.0 - 1.09 - 1.0  # stopped before it


# The parked car of the barely open passage, and the vehicle 15 m before it: rooms l = 5.25 − 0.78 − 1.09 = 3.38 m
# (left) and g = 0.78 + 1.75 − 1.09 = 1.44 m (right), passage P = 3.38 m ≥ 2·(1 + 0.3), f = 3.38 − 2.25 − 0.5 = 0.63 m
# below the 1 m margin: squeezable, fitted margin 0.58 m.
SQUEEZE_CAR = ([40.0, 0.78], 1.09)


def _squeeze_scene(others=(), velocities=(), start=(25.0, 0.0), **options):
    position, radius = SQUEEZE_CAR
    return ja.from_arrays(STRAIGHT, [position, *others], [[0.0, 0.0], *velocities], [radius] + [1.0] * len(others),
                          capacity=3, start_position=list(start), left_edge=LEFT, right_edge=RIGHT,
                          **{"start_speed": 10.0} | options)


def _squeeze_rules(scene):
    state = scene.vehicle
    situation = ja.loop.situation_of(scene.path, scene.subtarget_s, state, scene.obstacles, state.heading,
                                     ja.Params())[0]
    return free_sectors.squeeze_rules(situation, ja.Params(), scene.edges)[:3]


def test_squeeze_plan_by_hand():
    """The pass line is the middle of the left room, y* = e_R(q) + r + l/2 = 2.53 + 1.09 + 1.69 = 5.31 m from the
    right edge; the vehicle at e_R = 1.75 m aims at it D = max(15 − 1.09 − 1, 4) = 12.91 m ahead:
    φ = atan2(3.56, 12.91). The car squeezes (nothing else in view), and sees the parked car with the fitted margin
    f − 0.05 = 0.58 m. A moving obstacle, a wider passage (f ≥ 1 m) and a narrower one (P < 2·(1 + 0.15) = 2.3 m)
    are not squeezable."""
    plan, squeezing, params = _squeeze_rules(_squeeze_scene())
    assert bool(plan.active) and bool(squeezing)
    np.testing.assert_array_equal(np.asarray(plan.squeezable), [True, False, False])
    assert float(plan.direction) == pytest.approx(np.arctan2(5.31 - 1.75, 12.91), abs=1e-5)
    assert float(params.planner.safety_margin[0]) == pytest.approx(0.63 - 0.05, abs=1e-5)
    assert float(params.planner.safety_margin[1]) == 1.0
    # a slow car (0.2 m/s), a passage of 4.38 m (f = 1.63 m: open with the margin), one of 3.5 − 1.3 = 2.2 m on
    # either side of a disc of r = 1.3 in the middle of the road (too narrow)
    scene = ja.from_arrays(STRAIGHT, [[40.0, 0.78], [40.0, -0.22], [40.0, 1.75]], [[0.2, 0.0], [0.0, 0.0], [0.0, 0.0]],
                           [1.09, 1.09, 1.3], capacity=3, start_speed=10.0, start_position=[25.0, 0.0],
                           left_edge=LEFT, right_edge=RIGHT)
    plan, squeezing, _ = _squeeze_rules(scene)
    np.testing.assert_array_equal(np.asarray(plan.squeezable), [False, False, False])
    assert not bool(plan.active) and not bool(squeezing)


def test_what_stands_in_the_pass_line_or_comes_toward_it_stops_the_squeeze():
    """A slow obstacle (r = 1 at 0.3 m/s, so not squeezable) 6 m ahead on the pass line's direction (3.56 m left
    over 12.91 m) holds it: no squeeze. An oncoming car 50 m ahead at 8 m/s leaves no time to pass at squeeze_speed:
    no squeeze either (gap acceptance), and the parked car keeps the full margin."""
    _, squeezing, _ = _squeeze_rules(_squeeze_scene([[31.0, 6.0 * 3.56 / 12.91]], [[0.0, 0.3]]))
    assert not bool(squeezing)
    plan, squeezing, params = _squeeze_rules(_squeeze_scene([[75.0, 3.5]], [[-8.0, 0.0]]))
    assert bool(plan.active) and not bool(squeezing)
    assert float(params.planner.safety_margin[0]) == 1.0


def test_the_car_squeezes_past_a_margin_closed_parked_car():
    """The barely open passage from 0 m at 10 m/s: with squeezing on (the default) the car passes the parked car on
    its pass line, at most squeeze_speed beside it, and reaches the goal without touching it or the edge; with it
    off it waits before the car until the time runs out. The NumPy reference (spec "Squeezing past") drives the
    same trajectory, squeezing on some steps."""
    scene = _squeeze_scene(start=(0.0, 0.0))
    waiting, _ = _run(scene, ja.Params().replace(**NO_SQUEEZE))
    assert bool(waiting.metrics.timeout[0])
    episode, config = _run(scene, ja.Params())
    metrics, trajectory = episode.metrics, episode.trajectory
    assert bool(metrics.success[0]) and not bool(metrics.collision[0]) and not bool(metrics.off_road[0])
    assert float(metrics.min_clearance[0]) > 0.1 and float(metrics.min_edge_clearance[0]) > 0.1
    x, speed = np.asarray(trajectory.vehicle.x[0]), np.asarray(trajectory.vehicle.speed[0])
    beside = np.abs(x - 40.0) < 2.0
    # V_ref is capped at squeeze_speed; the speed follows V_ref through the first-order low-level loop, from above
    assert np.any(beside) and np.all(speed[beside] <= float(ja.Params().planner.squeeze_speed) + 0.01)
    reference, reference_metrics = _float64_matches_reference(lambda: _squeeze_scene(start=(0.0, 0.0)), ja.Params(),
                                                              config)
    assert reference_metrics["success"] and np.sum(reference["squeezing"]) > 20


def _chain_of_two_scene(start=(0.0, 0.0)):
    """Two parked cars (r = 1) 2.5 m apart on the lane, A at (40, 1.0), B at (42.5, 0.9): their discs 0.5 m apart,
    too close for the vehicle (2.3 m with the squeeze clearance), so one chain. A's rooms ℓ = 5.25 − 1 − 1 = 3.25
    and ϱ = 1.75; B's 3.35 and 1.65. The chain's: ℓ = 3.25, ϱ = 1.65, passage 3.25 m on the left, f = 3.25 − 2.25
    − 0.5 = 0.5 m below the margin, so both rows are squeezable with the fitted margin 0.45 m."""
    return ja.from_arrays(STRAIGHT, [[40.0, 1.0], [42.5, 0.9]], [[0.0, 0.0], [0.0, 0.0]], [1.0, 1.0], capacity=3,
                          start_position=list(start), start_speed=10.0, left_edge=LEFT, right_edge=RIGHT)


def test_a_chain_of_parked_cars_is_squeezed_past_by_its_own_passage():
    """Both rows of the chain squeezable with the chain's rooms (pass line y* = e_R + e_L − ℓ/2 = 7 − 1.625 =
    5.375 m from the right edge, the vehicle at 1.75 m, D = max(15 − 1 − 1, 4) = 13 m); the chain's rooms by hand.
    From 0 m the car passes both and reaches the goal, as the NumPy reference does. (When B's passage counted as
    narrowed by A, B was not squeezable and closed the road with the 1 m margin: the car waited to the end.)"""
    scene = _chain_of_two_scene(start=(25.0, 0.0))
    geometry = road_rules.lane_geometry(scene.vehicle.position, scene.obstacles, ja.Params(), scene.edges,
                                        jnp.float32(0.0))
    left, right = chain_rooms(scene.obstacles.position, scene.obstacles.radius, scene.obstacles.valid,
                              geometry.left - scene.obstacles.radius, geometry.right - scene.obstacles.radius, 2.3)
    np.testing.assert_allclose(np.asarray(left)[:2], [3.25, 3.25], atol=1e-5)
    np.testing.assert_allclose(np.asarray(right)[:2], [1.65, 1.65], atol=1e-5)
    plan, squeezing, params = _squeeze_rules(scene)
    np.testing.assert_array_equal(np.asarray(plan.squeezable), [True, True, False])
    assert bool(squeezing) and not bool(plan.own_lane)
    assert float(plan.direction) == pytest.approx(np.arctan2(5.375 - 1.75, 13.0), abs=1e-5)
    np.testing.assert_allclose(np.asarray(params.planner.safety_margin)[:2], [0.45, 0.45], atol=1e-5)
    episode, config = _run(_chain_of_two_scene(), ja.Params())
    metrics = episode.metrics
    assert bool(metrics.success[0]) and not bool(metrics.collision[0]) and not bool(metrics.off_road[0])
    _, reference_metrics = _float64_matches_reference(_chain_of_two_scene, ja.Params(), config)
    assert reference_metrics["success"]


def _own_lane_scene(start=(0.0, 0.0)):
    """A parked car (r = 0.7) on the lane line, at e_R = 3.55 m: rooms ϱ = 3.55 − 0.7 = 2.85 m (right) and
    ℓ = 5.25 − 1.8 − 0.7 = 2.75 m (left), passage 2.85 m, f = 2.85 − 2.25 − 0.5 = 0.10 m below the margin:
    squeezable on the right, pass line y* = 2.85/2 = 1.425 m from the right edge, y* + r_v = 2.425 m inside the
    3.5 m lane. An oncoming car on the other lane at 8 m/s reaches the parked car at t = 35/8 = 4.4 s."""
    return ja.from_arrays(STRAIGHT, [[40.0, 1.8], [75.0, 3.8]], [[0.0, 0.0], [-8.0, 0.0]], [0.7, 1.0], capacity=3,
                          start_position=list(start), start_speed=10.0, left_edge=LEFT, right_edge=RIGHT)


def test_a_squeeze_that_keeps_the_lane_needs_no_gap():
    """Gap acceptance refuses every pass while the oncoming car comes (50 m ahead at 8 m/s from 25 m: the slack is
    below 0 with the 10 s margin), but the pass line keeps the car's disc in its lane, so it squeezes: from 15 m
    before the parked car it aims at the line D = max(15 − 0.7 − 1, 4) = 13.3 m ahead, φ = atan2(1.425 − 1.75,
    13.3). From 0 m at 10 m/s it passes the parked car beside the oncoming car without waiting (it slows toward
    the 9 m/s squeeze cap, the low-level loop undershooting to about 7.5 m/s, and never stops), its disc never
    over the lane line (y ≤ 1.75 − 1), and the NumPy reference drives the same trajectory."""
    plan, squeezing, _ = _squeeze_rules(_own_lane_scene(start=(25.0, 0.0)))
    assert bool(plan.active) and bool(plan.own_lane) and bool(squeezing)
    assert float(plan.direction) == pytest.approx(np.arctan2(1.425 - 1.75, 13.3), abs=1e-5)
    episode, config = _run(_own_lane_scene(), ja.Params())
    metrics, trajectory = episode.metrics, episode.trajectory
    assert bool(metrics.success[0]) and not bool(metrics.collision[0]) and not bool(metrics.off_road[0])
    steps = int(metrics.steps[0])
    x, y = np.asarray(trajectory.vehicle.x[0])[:steps], np.asarray(trajectory.vehicle.y[0])[:steps]
    speed = np.asarray(trajectory.vehicle.speed[0])[:steps]
    assert float(np.min(speed)) > 7.0 and float(np.max(y)) <= 0.75
    assert float(x[int(4.4 / config.dt)]) > 40.0  # level with the parked car before the oncoming car is
    reference, reference_metrics = _float64_matches_reference(_own_lane_scene, ja.Params(), config)
    assert reference_metrics["success"] and np.sum(reference["squeezing"]) > 20


def _stuck_scene():
    """A parked car in the lane, its passage open with the margin, and the car 12 m before it just over the lane line
    at 10 m/s (as random road 134 of key 0 met it)."""
    return ja.from_arrays(STRAIGHT, [[40.0, 0.45]], [[0.0, 0.0]], [1.03], capacity=3, start_position=[28.0, 2.3],
                          start_speed=10.0, left_edge=LEFT, right_edge=RIGHT)


def test_without_a_free_sector_beside_an_open_passage_the_car_takes_its_pass_line():
    """Spec "Squeezing past", 8. The left room is l = 5.25 − 0.45 − 1.03 = 3.77 m and f = l − 2.25 − 0.5 = 1.02 m ≥
    d_safe: open with the margin, so no squeeze. But seen from 12 m, 1.85 m left of the parked car's centre, its disc
    grown by d_safe and the left edge widened within the look-ahead leave no sector as wide as θ_min: the car had no
    candidate, braked along the road and ran into the parked car (the rule off, squeeze_range = 0). With the rule it
    steers for the middle of the passage, y* = e_R(q) + r + l/2 = 2.2 + 1.03 + 1.885 = 5.115 m from the right edge,
    aimed D = max(12 − 1.03 − 1, 4) = 9.97 m ahead: φ = atan2(5.115 − 4.05, 9.97); it passes and reaches the goal.
    The NumPy reference drives the same trajectory."""
    scene, params = _stuck_scene(), ja.Params()
    state = scene.vehicle
    situation = ja.loop.situation_of(scene.path, scene.subtarget_s, state, scene.obstacles, state.heading, params)[0]
    sectors = free_sectors.analyse_sectors(state.position, state.heading, state.speed, situation.obstacles,
                                           situation.target_direction, situation.previous_direction, params,
                                           edges=scene.edges, target_distance=situation.rho)
    squeeze, squeezing, _ = free_sectors.squeeze_rules(situation, params, scene.edges)[:3]
    assert not bool(sectors.has_candidate) and not bool(squeeze.squeezable[0]) and not bool(squeezing)
    decision = free_sectors.hard_decision(situation, params.planner, params, ja.loop.context_of(scene), ja.SimConfig())
    assert bool(decision.has_candidate)
    assert float(decision.direction) == pytest.approx(np.arctan2(5.115 - 4.05, 9.97), abs=1e-5)
    braking, _ = _run(scene, params.replace(**NO_SQUEEZE))
    assert bool(braking.metrics.collision[0])
    episode, config = _run(scene, params)
    metrics = episode.metrics
    assert bool(metrics.success[0]) and not bool(metrics.collision[0]) and not bool(metrics.off_road[0])
    assert float(metrics.min_clearance[0]) > 0.5 and float(metrics.min_edge_clearance[0]) > 0.1
    reference, reference_metrics = _float64_matches_reference(_stuck_scene, params, config, start=(28.0, 2.3))
    assert reference_metrics["success"] and np.sum(reference["stuck_pass"]) > 0


def _chain_scene():
    """Two parked cars in a row, the car at rest 14 m before the first (as random road 66 of key 0 met them): the
    first, (30, −0.4), r = 1, blocks the lane but leaves l = 5.25 + 0.4 − 1 = 4.65 m on its left (open with the
    margin); the second, (42, 0.9), r = 1.1, 26 m ahead (beyond squeeze_range), leaves l = 3.25 m and g = 1.55 m:
    squeezable, f = 3.25 − 2.25 − 0.5 = 0.5 m < d_safe, fitted margin 0.45 m."""
    return ja.from_arrays(STRAIGHT, [[30.0, -0.4], [42.0, 0.9]], [[0.0, 0.0], [0.0, 0.0]], [1.0, 1.1], capacity=3,
                          start_speed=0.0, start_position=[16.0, 0.0], left_edge=LEFT, right_edge=RIGHT)


def test_a_squeezable_parked_car_ahead_does_not_close_the_road():
    """Spec "Lanes and gaps" 3, the closed test with a squeezable row's fitted margin. Judged with d_safe the second
    car's opening is 4.35 − (1.1 + 1) − 2.25 − 0.5 = −0.5 m: it closed the road, the lane was kept, and the car
    waited behind the first car until the time ran out (beyond squeeze_range the squeeze could not start). With its
    fitted margin the opening is 4.35 − (1.1 + 0.45) − 2.75 = 0.05 m: nothing closes the road, the car passes the
    first car in the oncoming lane, squeezes past the second and reaches the goal. The NumPy reference drives the
    same trajectory."""
    scene, params = _chain_scene(), ja.Params()
    state = scene.vehicle
    situation = ja.loop.situation_of(scene.path, scene.subtarget_s, state, scene.obstacles, state.heading, params)[0]
    squeeze, squeezing, step_params, geometry = free_sectors.squeeze_rules(situation, params, scene.edges)[:4]
    assert bool(squeeze.squeezable[1]) and not bool(squeeze.active) and not bool(squeezing)
    judged = road_rules.lane_rules(situation, step_params, scene.edges, geometry, squeeze)[0]
    plain = road_rules.lane_rules(situation, step_params, scene.edges, geometry)[0]
    assert float(judged.opening[1]) == pytest.approx(0.05, abs=1e-5)
    assert not bool(judged.closed) and not bool(judged.restrict)
    assert float(plain.opening[1]) == pytest.approx(-0.5, abs=1e-5) and bool(plain.closed) and bool(plain.restrict)
    episode, config = _run(scene, params)
    metrics = episode.metrics
    assert bool(metrics.success[0]) and not bool(metrics.collision[0]) and not bool(metrics.off_road[0])
    assert float(metrics.min_clearance[0]) > 0.1 and float(metrics.min_edge_clearance[0]) > 0.1
    reference, reference_metrics = _float64_matches_reference(_chain_scene, params, config, start=(16.0, 0.0),
                                                              speed=0.0)
    assert reference_metrics["success"] and np.sum(reference["squeezing"]) > 20


def test_gradients_stay_finite_while_squeezing():
    """The relaxed decision of the paper's planner while it squeezes (the vehicle 15 m before the parked car, at the
    squeeze speed and heading along the pass line, so that no control saturates): finite gradients with respect to
    every parameter, and the pass line's aim D = front − squeeze_aim shapes the steering."""
    scene = _squeeze_scene(start_speed=6.0, start_heading=float(np.arctan2(3.56, 12.91)))
    config = ja.SimConfig(obstacle_capacity=3, planner_mode="relaxed")

    def loss(params):
        control = ja.loop.decide(scene, params, config).control
        return control.accel + control.steer_rate

    grads = jax.jit(jax.grad(loss))(ja.Params())
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(np.isfinite(np.asarray(leaf)).all() for leaf in leaves)
    assert float(jnp.abs(grads.planner.squeeze_aim)) > 0.0


def test_what_closes_the_road_keeps_the_car_in_its_lane():
    """A disc (r = 1) on the lane line 20 m ahead, grown by the 1 m margin, leaves 1.5 m to either edge, less than
    the corridor 2.25 m plus passage_slack 0.5 m: it closes the road, so the lane is kept with no oncoming car at
    all. A pedestrian (r = 0.4) crossing from the oncoming lane at 1.4 m/s closes it while it is on the road: the
    car's centre stays in its lane (it reached 1.84 m left of the path, in the oncoming lane, without this rule)
    and the car reaches the goal."""
    view = _view([[20.0, 1.75]], [[0.0, 0.0]])
    assert float(view.opening[0]) == pytest.approx(1.5 - 2.25 - 0.5, abs=1e-5)
    assert bool(view.closed) and bool(view.allowed) and bool(view.restrict)
    scene = ja.from_arrays(STRAIGHT, [[40.0, 3.5]], [[0.0, -1.4]], [0.4], capacity=3, start_speed=10.0,
                           left_edge=LEFT, right_edge=RIGHT)
    episode, _ = _run(scene, ja.Params())
    assert bool(episode.metrics.success[0])
    assert float(np.max(np.asarray(episode.trajectory.vehicle.y[0]))) < 1.75


def test_the_closure_is_judged_with_the_callers_margin():
    """A parked disc of radius 1 at (30, 0.9): 5.25 − 0.9 = 4.35 m from its centre to the left edge, so its opening
    is 4.35 − (1 + d) − (2·1 + 0.25) − 0.5 = 0.6 − d: closed with the free-sector planner's d = 1 m (−0.4), open
    with DWA's d = 0.5 m (+0.1)."""
    parked = ([[30.0, 0.9]], [[0.0, 0.0]])
    paper, dwa = _view(*parked), lane_view(jnp.zeros(2), jnp.float32(10.0), _obstacles(*parked), ja.Params(),
                                           _edges(), jnp.float32(0.0), margin=0.5)
    assert float(paper.opening[0]) == pytest.approx(-0.4, abs=1e-5) and bool(paper.closed) and bool(paper.restrict)
    assert float(dwa.opening[0]) == pytest.approx(0.1, abs=1e-5) and not bool(dwa.closed) and not bool(dwa.restrict)


@pytest.mark.parametrize("relaxed", [False, True])
def test_dwa_keeps_its_lane_for_oncoming_traffic_only(relaxed):
    """DWA's gap acceptance ignores the closed-road rule: with DWA's margin raised to 1 m the parked car of the test
    above closes the road, yet the lane is not kept. An oncoming car 60 m ahead closing at 10 m/s keeps it: the pass
    gains X = 30 + 1.5 + 1 + 8 = 40.5 m from 10 m/s at 2 m/s², T = (√(100 + 162) − 10)/2 = 3.09 s, and the car's
    slack is 60 − 10·(3.09 + 2) − 2.5 − 40.5 = −33.9 m. Relaxed (gap softness 0.1 m): the same within 1e-6."""
    import dataclasses

    from jaxavoid.model.dynamics import VehicleState
    from jaxavoid.planners.dwa import keeps_lane

    params = ja.Params()
    params = dataclasses.replace(params, dwa=dataclasses.replace(params.dwa, safety_margin=1.0),
                                 relaxation=dataclasses.replace(params.relaxation, gap_softness=0.1))
    state = VehicleState(*(jnp.float32(value) for value in (0.0, 0.0, 0.0, 10.0, 0.0)))
    parked = _obstacles([[30.0, 0.9]], [[0.0, 0.0]])
    assert bool(lane_view(jnp.zeros(2), jnp.float32(10.0), parked, params, _edges(), jnp.float32(0.0),
                          margin=1.0).closed)
    assert float(keeps_lane(state, parked, params, _edges(), relaxed)) == pytest.approx(0.0, abs=1e-6)
    oncoming = _obstacles([[30.0, 0.9], [60.0, 3.5]], [[0.0, 0.0], [-10.0, 0.0]])
    assert float(keeps_lane(state, oncoming, params, _edges(), relaxed)) == pytest.approx(1.0, abs=1e-6)
