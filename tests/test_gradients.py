"""Values and gradients stay finite at the singular points of the closed loop.

Singular points: zero speed (vehicle at rest), zero distance (vehicle on its sub-target, goal on the vehicle, a
zero-length step), no free sector (the vehicle surrounded), and an obstacle exactly on top of the vehicle. Each
test differentiates a scalar built from the library with ``jax.grad`` / ``jax.value_and_grad`` with respect to
positions, speeds and the :class:`~jaxavoid.Params` pytree, asserts every value and every gradient leaf is finite,
and where the derivative is known in closed form compares it with a hand computation.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.model import dynamics, obstacles, path, reward
from jaxavoid.planners import free_sectors as sectors
from jaxavoid.sim.loop import rollout_unchecked

F32 = jnp.float32
DT = 0.05
PARAMS = jax.tree_util.tree_map(lambda value: jnp.asarray(value, F32), ja.Params())
DEFAULT = ja.Params()


def f32(value):
    return jnp.asarray(value, F32)


def assert_finite(tree, what):
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    assert leaves, f"{what}: nothing to check"
    for key, leaf in leaves:
        array = np.asarray(leaf)
        assert np.all(np.isfinite(array)), f"{what}{jax.tree_util.keystr(key)} is not finite: {array}"


def vehicle_state(x=0.0, y=0.0, heading=0.0, speed=0.0, steer=0.0):
    return ja.VehicleState(f32(x), f32(y), f32(heading), f32(speed), f32(steer))


# ----------------------------------------------------------------------------------------------------- zero speed
@pytest.mark.parametrize("accel", [1.5, -1.5], ids=["accelerating", "braking-at-rest"])
def test_bicycle_step_at_rest(accel):
    heading, steer = 0.7, 0.2
    state = vehicle_state(x=1.0, y=-2.0, heading=heading, speed=0.0, steer=steer)
    control = ja.Control(f32(accel), f32(-0.3))

    def total(state, control, vehicle):
        new = dynamics.bicycle_step(state, control, vehicle, DT)
        return new.x + new.y + new.heading + new.speed + new.steer

    value, grads = jax.value_and_grad(total, argnums=(0, 1, 2))(state, control, PARAMS.vehicle)
    assert_finite(value, "bicycle_step value")
    assert_finite(grads, "d bicycle_step")

    jac = jax.jacobian(lambda s: dynamics.bicycle_step(s, control, PARAMS.vehicle, DT))(state)
    wheelbase = DEFAULT.vehicle.wheelbase
    np.testing.assert_allclose(jac.x.speed, DT * math.cos(heading), rtol=1e-6)
    np.testing.assert_allclose(jac.y.speed, DT * math.sin(heading), rtol=1e-6)
    np.testing.assert_allclose(jac.heading.speed, DT * math.tan(steer) / wheelbase, rtol=1e-5)
    # at rest the position and heading do not depend on the heading or the steering angle yet
    np.testing.assert_allclose([jac.x.heading, jac.y.heading, jac.heading.steer], 0.0, atol=1e-9)
    # v' = clip(v + dt·a, 0, v_max): inside the range when accelerating, clipped at 0 when braking from rest
    np.testing.assert_allclose(jac.speed.speed, 1.0 if accel > 0 else 0.0, atol=1e-7)


def test_low_level_control_at_rest():
    state = vehicle_state(heading=0.3, speed=0.0, steer=0.05)
    omega_ref = 0.1

    def total(state, v_ref, omega_ref, vehicle, tracking):
        control = dynamics.low_level_control(state, v_ref, omega_ref, vehicle, tracking)
        return control.accel + control.steer_rate

    args = (state, f32(3.0), f32(omega_ref), PARAMS.vehicle, PARAMS.tracking)
    value, grads = jax.value_and_grad(total, argnums=(0, 1, 2, 3, 4))(*args)
    assert_finite(value, "low_level_control value")
    assert_finite(grads, "d low_level_control")
    d_state, d_vref, d_omega, _, _ = grads
    gain = DEFAULT.tracking.accel_gain
    np.testing.assert_allclose(d_vref, gain, rtol=1e-6)  # a = k_a·(V_ref − v)
    # at v = 0 < v_min the steering reference does not depend on v: only −k_a remains
    np.testing.assert_allclose(d_state.speed, -gain, rtol=1e-6)
    # ω = k_δ·(atan(ω_ref·L_w / v_min) − δ)
    u = omega_ref * DEFAULT.vehicle.wheelbase / DEFAULT.tracking.min_steer_speed
    expected = DEFAULT.tracking.steer_gain * DEFAULT.vehicle.wheelbase / DEFAULT.tracking.min_steer_speed / (1 + u * u)
    np.testing.assert_allclose(d_omega, expected, rtol=1e-5)
    np.testing.assert_allclose(d_state.steer, -DEFAULT.tracking.steer_gain, rtol=1e-6)


def one_obstacle(position, velocity=(0.0, 0.0), radius=1.0, capacity=4):
    """``capacity`` rows: the obstacle, then invalid junk rows (one of them on the origin)."""
    rows = capacity - 1
    return (
        f32(np.concatenate([[position], np.zeros((rows, 2))])),
        f32(np.concatenate([[velocity], np.full((rows, 2), 3.0)])),
        f32(np.concatenate([[radius], np.full(rows, 2.0)])),
        jnp.asarray(np.arange(capacity) < 1),
    )


def _direction(position, heading, speed, obstacle_position, obstacle_velocity, obstacle_radius, target, previous,
               params, valid):
    obs = ja.Obstacles(obstacle_position, obstacle_velocity, obstacle_radius, valid)
    chosen, has_candidate = sectors.choose_direction(position, heading, speed, obs, target, previous, params)
    return chosen, has_candidate


# jitted only to keep the test fast (one compilation instead of hundreds of eager ones)
_direction_value_and_grad = jax.jit(jax.value_and_grad(_direction, argnums=tuple(range(9)), has_aux=True))


def test_choose_direction_at_rest_matches_hand_derivative():
    """A parked car at q = (8, 0.5) seen from rest at the origin: the planner picks the right boundary β − γ,
    β = atan2(q_y, q_x), γ = asin(R/d), R = r + r_v + d_safe, d = |q|."""
    q = np.array([8.0, 0.5])
    position, velocity, radius, valid = one_obstacle(q)
    args = (f32([0.0, 0.0]), f32(0.0), f32(0.0), position, velocity, radius, f32(0.0), f32(0.0), PARAMS)
    (value, has_candidate), grads = _direction_value_and_grad(*args, valid)
    assert_finite(value, "choose_direction value")
    assert_finite(grads, "d choose_direction")
    assert bool(has_candidate)

    d = float(np.hypot(*q))
    big_r = 1.0 + DEFAULT.vehicle.radius + DEFAULT.planner.safety_margin
    root = math.sqrt(1.0 - (big_r / d) ** 2)
    np.testing.assert_allclose(value, math.atan2(q[1], q[0]) - math.asin(big_r / d), rtol=1e-5)
    d_qx = -q[1] / d**2 + (big_r / d**2) * (q[0] / d) / root
    d_qy = q[0] / d**2 + (big_r / d**2) * (q[1] / d) / root
    d_big_r = -1.0 / (d * root)
    d_pos, d_heading, d_speed, d_obs_pos, d_obs_vel, d_radius, d_target, d_previous, d_params = grads
    np.testing.assert_allclose(d_obs_pos[0], [d_qx, d_qy], rtol=1e-4)
    np.testing.assert_allclose(d_pos, [-d_qx, -d_qy], rtol=1e-4)
    np.testing.assert_allclose(d_obs_pos[1:], 0.0, atol=0)  # padding row
    # at rest the time-to-reach is capped by the prediction horizon: q̂ = q + τ·u, τ = 3 s
    tau = DEFAULT.planner.prediction_horizon
    np.testing.assert_allclose(d_obs_vel[0], [tau * d_qx, tau * d_qy], rtol=1e-4)
    np.testing.assert_allclose(d_radius[0], d_big_r, rtol=1e-4)
    np.testing.assert_allclose(d_params.planner.safety_margin, d_big_r, rtol=1e-4)
    np.testing.assert_allclose(d_params.vehicle.radius, d_big_r, rtol=1e-4)
    # a world direction does not turn with the heading; the argmin is locally constant in φ_T and φ_{s−1}
    np.testing.assert_allclose([d_heading, d_target, d_previous, d_speed], 0.0, atol=1e-6)


@pytest.mark.parametrize("speed", [0.0, 1e-8, 6.0])
def test_choose_direction_moving_obstacle_finite(speed):
    position, velocity, radius, valid = one_obstacle([9.0, -3.0], velocity=(0.0, 1.5), radius=0.5)
    args = (f32([0.0, 0.0]), f32(0.1), f32(speed), position, velocity, radius, f32(0.1), f32(0.0), PARAMS)
    (value, has_candidate), grads = _direction_value_and_grad(*args, valid)
    assert bool(has_candidate)
    assert_finite(value, "choose_direction value")
    assert_finite(grads, "d choose_direction")
    assert abs(float(np.asarray(grads[4][0][1]))) > 0.0, "the prediction should depend on the obstacle velocity"


# ----------------------------------------------------------------------------------------------------- zero distance
def test_bearing_on_the_subtarget():
    point = f32([4.0, -1.5])

    def total(position, heading, target):
        rho, direction = path.bearing(position, heading, target)
        return rho + direction

    (rho, direction) = path.bearing(point, f32(0.4), point)
    np.testing.assert_allclose([rho, direction], [0.0, 0.4], atol=1e-7)
    value, (d_position, d_heading, d_target) = jax.value_and_grad(total, argnums=(0, 1, 2))(point, f32(0.4), point)
    assert_finite((value, d_position, d_heading, d_target), "bearing")
    np.testing.assert_allclose(d_heading, 1.0, rtol=1e-6)  # φ_d falls back to the heading
    for index, name in enumerate(("rho", "phi_d")):
        grads = jax.grad(lambda p, h, t, i=index: path.bearing(p, h, t)[i], argnums=(0, 1, 2))(point, f32(0.4), point)
        assert_finite(grads, f"d bearing {name}")


@pytest.mark.parametrize("speed", [0.0, 7.0])
def test_bearing_rate_on_the_subtarget(speed):
    point, heading = f32([4.0, -1.5]), 0.4
    target_velocity = np.array([2.0, 0.5])

    def rate(position, heading, speed, target, target_velocity):
        return path.bearing_rate(position, heading, speed, target, target_velocity)

    args = (point, f32(heading), f32(speed), point, f32(target_velocity))
    value, grads = jax.value_and_grad(rate, argnums=tuple(range(5)))(*args)
    assert_finite((value, grads), "bearing_rate")
    np.testing.assert_allclose(value, 0.0, atol=1e-7)
    # φ̇_d = (r × ṙ) / max(|r|², 0.25): at r = 0 the gradient in the target is (ṙ_y, −ṙ_x) / 0.25
    relative = target_velocity - speed * np.array([math.cos(heading), math.sin(heading)])
    expected = np.array([relative[1], -relative[0]]) / path.MIN_BEARING_DISTANCE_SQUARED
    np.testing.assert_allclose(grads[3], expected, rtol=1e-5)
    np.testing.assert_allclose(grads[0], -expected, rtol=1e-5)


STEP_CASES = {
    # name: prev_position, position, prev_heading, heading, goal
    "goal-on-new-position": ([9.5, 0.0], [10.0, 0.0], 0.0, 0.0, [10.0, 0.0]),
    "goal-on-previous-position": ([10.0, 0.0], [10.5, 0.0], 0.0, 0.1, [10.0, 0.0]),
    "zero-length-step": ([3.0, 4.0], [3.0, 4.0], 0.0, 1.5, [10.0, 4.0]),
    "zero-length-step-on-goal": ([10.0, 0.0], [10.0, 0.0], 0.2, 0.3, [10.0, 0.0]),
    "ordinary-step": ([0.0, 0.0], [0.6, 0.1], 0.0, 0.05, [10.0, 0.0]),
}


@pytest.mark.parametrize("case", list(STEP_CASES))
def test_step_reward_singular_steps(case):
    prev_position, position, prev_heading, heading, goal = STEP_CASES[case]
    args = (f32(prev_position), f32(position), f32(prev_heading), f32(heading), f32(goal), f32(2.0), PARAMS.reward)

    def total(*args):
        return reward.step_reward(*args).total

    terms = reward.step_reward(*args)
    assert_finite(dataclasses.replace(terms, reached=jnp.zeros(())), "step_reward terms")
    value, grads = jax.value_and_grad(total, argnums=tuple(range(7)))(*args)
    assert_finite(value, "step_reward total")
    assert_finite(grads, "d step_reward")
    for name in ("distance", "angle", "goal", "time"):
        assert_finite(jax.grad(lambda *a, n=name: getattr(reward.step_reward(*a), n), argnums=tuple(range(7)))(*args),
                      f"d step_reward.{name}")

    # hand-computed parameter derivatives
    p0, p1, g = (np.asarray(v, np.float64) for v in (prev_position, position, goal))
    segment = p1 - p0
    lam = 0.0 if segment @ segment <= 1e-12 else np.clip((g - p0) @ segment / (segment @ segment), 0.0, 1.0)
    reached = np.linalg.norm(g - (p0 + lam * segment)) < DEFAULT.reward.goal_radius
    assert bool(terms.reached) == reached
    d_reward = grads[6]
    np.testing.assert_allclose(d_reward.r_goal, 1.0 if reached else 0.0)
    np.testing.assert_allclose(d_reward.r_time, 0.0 if reached else 1.0)
    progress = 0.0 if reached else np.linalg.norm(p1 - g) - np.linalg.norm(p0 - g)
    np.testing.assert_allclose(d_reward.eta, progress, rtol=1e-5, atol=1e-6)

    def wrap(angle):
        return (angle + math.pi) % (2 * math.pi) - math.pi

    def goal_angle(p, h):
        offset = g - p
        return 0.0 if offset @ offset <= 1e-12 else wrap(math.atan2(offset[1], offset[0]) - h)

    change = abs(wrap(goal_angle(p1, heading) - goal_angle(p0, prev_heading)))
    expected_beta = change if (change > DEFAULT.reward.angle_threshold and not reached) else 0.0  # off at the goal
    np.testing.assert_allclose(d_reward.beta, expected_beta, rtol=1e-5, atol=1e-6)
    if case == "zero-length-step":
        assert expected_beta > 0.0, "the heading swing should trigger the angle term"
    if case == "ordinary-step":
        assert progress < 0.0


# ----------------------------------------------------------------------------------------------------- obstacle on top
def surrounding_obstacles(distance=3.5, radius=1.2):
    angles = np.array([0.0, 0.5, -0.5, 1.0]) * np.pi
    position = distance * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return f32(position), f32(np.zeros((4, 2))), f32(np.full(4, radius)), jnp.ones(4, bool)


def _analysis(position, heading, speed, obstacle_position, obstacle_velocity, obstacle_radius, target, previous,
              params, valid):
    obs = ja.Obstacles(obstacle_position, obstacle_velocity, obstacle_radius, valid)
    return sectors.analyse_sectors(position, heading, speed, obs, target, previous, params)


def _analysis_scalar(*args):
    result = _analysis(*args)
    return result.direction + jnp.sum(result.gap_right) + jnp.sum(result.gap_left) + jnp.sum(result.candidate_angle)


@jax.jit
def _analysis_with_grads(*args):
    """The analysis and d(direction + Σ gap boundaries + Σ candidate angles) (jitted for speed)."""
    value, grads = jax.value_and_grad(_analysis_scalar, argnums=tuple(range(9)))(*args)
    return _analysis(*args), value, grads


def check_analysis_finite(result, what):
    finite = dataclasses.replace(result, cost=jnp.where(result.candidate_valid, result.cost, 0.0))
    assert_finite(jax.tree_util.tree_map(lambda x: x.astype(F32), finite), what)


SECTOR_CASES = {
    "obstacle-on-top-at-rest": (lambda: one_obstacle([0.0, 0.0], radius=1.0), 0.0),
    "obstacle-on-top-moving": (lambda: one_obstacle([0.0, 0.0], velocity=(1.0, -2.0), radius=1.0), 5.0),
    "surrounded-at-rest": (surrounding_obstacles, 0.0),
    "surrounded-moving": (surrounding_obstacles, 4.0),
}


@pytest.mark.parametrize("case", list(SECTOR_CASES))
def test_analyse_sectors_without_free_sector(case):
    make, speed = SECTOR_CASES[case]
    position, velocity, radius, valid = make()
    previous = 0.3
    args = (f32([0.0, 0.0]), f32(0.0), f32(speed), position, velocity, radius, f32(0.05), f32(previous), PARAMS)
    result, value, grads = _analysis_with_grads(*args, valid)
    check_analysis_finite(result, "analyse_sectors")
    assert not bool(result.has_candidate), "every direction in view should be blocked"
    assert not np.any(np.asarray(result.free))
    np.testing.assert_allclose(result.direction, previous, rtol=1e-6)  # keeps the previous choice
    assert_finite((value, grads), "d analyse_sectors")
    # the gaps and candidates do not depend on φ_{s−1}, and φ_s = φ_{s−1} without a candidate
    np.testing.assert_allclose(grads[7], 1.0, rtol=1e-6)


TTC_CASES = {
    # name: obstacle position, obstacle velocity, vehicle velocity, valid, expected ttc
    "on-top": ([0.0, 0.0], [1.0, 0.0], [5.0, 0.0], True, 0.0),
    "on-top-same-velocity": ([0.0, 0.0], [5.0, 0.0], [5.0, 0.0], True, 0.0),
    "on-top-both-at-rest": ([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], True, 0.0),
    "head-on": ([10.0, 0.0], [-5.0, 0.0], [0.0, 0.0], True, 1.6),
    "receding": ([10.0, 0.0], [5.0, 0.0], [0.0, 0.0], True, math.inf),
    "padding-on-top": ([0.0, 0.0], [1.0, 0.0], [5.0, 0.0], False, math.inf),
}


@pytest.mark.parametrize("case", list(TTC_CASES))
def test_time_to_collision_singular(case):
    q, u, w, valid, expected = TTC_CASES[case]
    radius, vehicle_radius = 1.0, 1.0

    def ttc(position, velocity, radius, vehicle_position, vehicle_velocity, vehicle_radius):
        obs = ja.Obstacles(position[None, :], velocity[None, :], radius[None], jnp.asarray([valid]))
        return obstacles.time_to_collision(obs, vehicle_position, vehicle_velocity, vehicle_radius)[0]

    args = (f32(q), f32(u), f32(radius), f32([0.0, 0.0]), f32(w), f32(vehicle_radius))
    value = ttc(*args)
    np.testing.assert_allclose(value, expected, rtol=1e-5)
    grads = jax.grad(ttc, argnums=tuple(range(6)))(*args)
    assert_finite(grads, "d time_to_collision")
    if case == "head-on":  # t = (|e| − R) / |w|
        np.testing.assert_allclose(grads[0], [1.0 / 5.0, 0.0], rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(grads[1], [8.0 / 25.0, 0.0], rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(grads[2], -1.0 / 5.0, rtol=1e-5)


@pytest.mark.parametrize("valid", [True, False])
def test_clearances_obstacle_on_top(valid):
    def clearance(position, radius, vehicle_position, vehicle_radius):
        obs = ja.Obstacles(position[None, :], jnp.zeros((1, 2), F32), radius[None], jnp.asarray([valid]))
        return obstacles.clearances(obs, vehicle_position, vehicle_radius)[0]

    point = f32([2.0, -1.0])
    args = (point, f32(0.7), point, f32(1.0))
    value = clearance(*args)
    grads = jax.grad(clearance, argnums=(0, 1, 2, 3))(*args)
    assert_finite(grads, "d clearances")
    if valid:
        np.testing.assert_allclose(value, -1.7, rtol=1e-6)
        np.testing.assert_allclose([grads[1], grads[3]], -1.0, rtol=1e-6)
    else:
        assert value == np.inf
        assert_finite(grads, "d clearances (padding)")
        np.testing.assert_allclose(np.concatenate([np.ravel(g) for g in grads]), 0.0, atol=0)


# ----------------------------------------------------------------------------------------------------- rollouts
CAPACITY = 4
ROLLOUT_CONFIG = ja.SimConfig(horizon=20, obstacle_capacity=CAPACITY, record=True)
# rms_jerk is excluded from the generic loss and tested on its own (test_rms_jerk_gradient_at_zero_jerk)
LOSS_METRICS = tuple(f.name for f in dataclasses.fields(ja.Metrics)
                     if f.name not in ("success", "collision", "timeout", "steps", "steering_reversals",
                                       "maneuvers_without_threat", "rms_jerk"))


def scenario_inputs(obstacle_position=(), obstacle_radius=(), obstacle_velocity=None, speed=0.0, subtarget_s=7.0):
    x = np.linspace(0.0, 60.0, 16)
    count = len(obstacle_position)
    position = np.zeros((CAPACITY, 2))
    position[:count] = np.reshape(obstacle_position, (count, 2))
    velocity = np.zeros((CAPACITY, 2))
    if obstacle_velocity is not None:
        velocity[:count] = obstacle_velocity
    radius = np.zeros(CAPACITY)
    radius[:count] = obstacle_radius
    inputs = {
        "points": f32(np.stack([x, np.zeros_like(x)], axis=-1)), "obstacle_position": f32(position),
        "obstacle_velocity": f32(velocity), "obstacle_radius": f32(radius), "x": f32(0.0), "y": f32(0.0),
        "heading": f32(0.0), "speed": f32(speed), "steer": f32(0.0), "subtarget_s": f32(subtarget_s),
    }
    return inputs, jnp.asarray(np.arange(CAPACITY) < count)


def build_scenario(inputs, valid):
    return ja.Scenario(
        path=ja.make_path(inputs["points"]),
        obstacles=ja.Obstacles(inputs["obstacle_position"], inputs["obstacle_velocity"], inputs["obstacle_radius"],
                               valid),
        vehicle=ja.VehicleState(inputs["x"], inputs["y"], inputs["heading"], inputs["speed"], inputs["steer"]),
        subtarget_s=inputs["subtarget_s"],
    )


def _rollout_loss(inputs, params, valid, weights):
    """Σ_k w_k·m_k over the metrics m_k that are finite (inf/NaN mean 'none' or 'did not happen')."""
    episode = rollout_unchecked(build_scenario(inputs, valid), params, ROLLOUT_CONFIG)
    values = jnp.stack([getattr(episode.metrics, name).astype(F32) for name in LOSS_METRICS])
    return jnp.sum(jnp.where(jnp.isfinite(values), weights * values, 0.0)), episode


_rollout_value_and_grad = jax.jit(jax.value_and_grad(_rollout_loss, argnums=(0, 1), has_aux=True))


def weights(*names):
    chosen = names or LOSS_METRICS
    return f32([1.0 if name in chosen else 0.0 for name in LOSS_METRICS])


ROLLOUT_CASES = {
    "at-rest-parked-car": lambda: scenario_inputs([[12.0, 0.4]], [1.0]),
    "at-rest-on-subtarget": lambda: scenario_inputs([[12.0, 0.4]], [1.0], subtarget_s=0.0),
    "at-rest-crossing-pedestrian": lambda: scenario_inputs([[9.0, -3.0]], [0.4], obstacle_velocity=[[0.0, 1.5]]),
    "obstacle-on-top": lambda: scenario_inputs([[0.0, 0.0]], [1.0], speed=5.0),
    "obstacle-on-top-at-rest": lambda: scenario_inputs([[0.0, 0.0]], [1.0]),
    "surrounded-at-rest": lambda: scenario_inputs(np.asarray(surrounding_obstacles()[0]), [1.2] * 4),
    "empty-road-at-rest": lambda: scenario_inputs(),
}


@pytest.mark.parametrize("case", list(ROLLOUT_CASES))
def test_rollout_gradients_finite(case):
    inputs, valid = ROLLOUT_CASES[case]()
    (loss, episode), (d_inputs, d_params) = _rollout_value_and_grad(inputs, PARAMS, valid, weights())
    metrics, trajectory = episode.metrics, episode.trajectory
    assert_finite(loss, f"{case}: loss")
    assert_finite(d_inputs, f"{case}: d loss / d scenario")
    assert_finite(d_params, f"{case}: d loss / d params")
    for name in ("episode_return", "path_length", "max_lateral_deviation", "reward_distance", "share_eq1"):
        assert_finite(getattr(metrics, name), f"{case}: {name}")
    if case.startswith("obstacle-on-top"):
        assert bool(metrics.collision) and int(metrics.steps) == 1
        assert np.isfinite(float(metrics.min_clearance)) and float(metrics.min_clearance) < 0
    elif case == "surrounded-at-rest":
        assert not np.any(np.asarray(trajectory.has_candidate)), "the surrounded vehicle should have no candidate"
        assert not bool(metrics.collision)
    else:
        assert not bool(metrics.collision) and int(metrics.steps) == ROLLOUT_CONFIG.horizon
        assert float(metrics.path_length) > 0.5, "the vehicle should start moving"
    if case in ("at-rest-parked-car", "at-rest-crossing-pedestrian"):
        assert float(np.max(np.abs(np.asarray(d_inputs["obstacle_position"][0])))) > 0.0


def test_rollout_reward_parameter_gradients_by_hand():
    """Empty road from rest, 20 steps (the goal is not reached): d(return)/dη = Σ(|p_t − g| − |p_{t−1} − g|) and
    d(return)/dr_t = steps; the car accelerates at the clip limit, so path length = Δt²·a_max·Σn."""
    inputs, valid = scenario_inputs()
    (value, episode), (_, d_params) = _rollout_value_and_grad(inputs, PARAMS, valid, weights("episode_return"))
    assert_finite((value, d_params), "return")
    np.testing.assert_allclose(value, episode.metrics.episode_return, rtol=1e-6)
    steps = ROLLOUT_CONFIG.horizon
    assert int(episode.metrics.steps) == steps and not bool(episode.metrics.success)
    # straight ahead along x at v_n = n·Δt·a_max (clipped acceleration): x_H = Δt²·a_max·Σn, and the distance to
    # the goal (60, 0) telescopes to |x_H − 60| − 60 = −x_H
    n = np.arange(steps)
    x_final = DT**2 * DEFAULT.vehicle.max_accel * n.sum()
    np.testing.assert_allclose(episode.trajectory.vehicle.x[-1], x_final, rtol=1e-5)
    np.testing.assert_allclose(episode.trajectory.vehicle.y, 0.0, atol=1e-6)
    np.testing.assert_allclose(d_params.reward.eta, -x_final, rtol=1e-4)
    np.testing.assert_allclose(d_params.reward.r_time, steps, rtol=1e-6)  # r^t is added on every step
    np.testing.assert_allclose(d_params.reward.r_goal, 0.0, atol=0)

    (length, _), (d_inputs, d_params) = _rollout_value_and_grad(inputs, PARAMS, valid, weights("path_length"))
    np.testing.assert_allclose(length, x_final, rtol=1e-5)
    np.testing.assert_allclose(d_params.vehicle.max_accel, DT**2 * n.sum(), rtol=1e-4)
    # each step moves Δt·v_n with v_n = v_0 + n·Δt·a_max, but the first step is zero-length (v_0 = 0) and the norm of
    # a zero vector has the zero (sub)gradient (geometry.safe_norm): Δt·(steps − 1)
    np.testing.assert_allclose(d_inputs["speed"], DT * (steps - 1), rtol=1e-4)


ZERO_JERK_CASES = {
    # accelerating at the clip limit in a straight line: the jerk is exactly zero
    "empty-road-at-rest": lambda: scenario_inputs(),
    # at rest with no free sector: the vehicle never moves
    "surrounded-at-rest": lambda: scenario_inputs(np.asarray(surrounding_obstacles()[0]), [1.2] * 4),
}


@jax.jit
def _rms_jerk_value_and_grad(inputs, params, valid):
    """d rms_jerk / d(initial speed) (one input only, to save compile time)."""
    def rms_jerk(speed):
        scenario = build_scenario(dict(inputs, speed=speed), valid)
        return rollout_unchecked(scenario, params, ROLLOUT_CONFIG).metrics.rms_jerk

    return jax.value_and_grad(rms_jerk)(inputs["speed"])


@pytest.mark.parametrize("case", list(ZERO_JERK_CASES))
def test_rms_jerk_gradient_at_zero_jerk(case):
    """rms_jerk = sqrt(mean j²) is 0 when the jerk is 0; like safe_norm at the zero vector, its gradient should be
    finite there (a norm's subgradient 0), not NaN."""
    inputs, valid = ZERO_JERK_CASES[case]()
    value, grads = _rms_jerk_value_and_grad(inputs, PARAMS, valid)
    np.testing.assert_allclose(value, 0.0, atol=1e-6)
    assert_finite(grads, f"{case}: d rms_jerk")
