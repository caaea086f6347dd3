"""The closed loop: one ``lax.scan`` over time for one scenario, and :func:`evaluate` over batches.

One step (Δt = ``config.dt``), from the state at t_n = n·Δt:

1. sub-target: P(s), ρ = ‖P(s) − p‖, φ_d its bearing; ṡ = v_n·e^(−αρ) (eq 3–5), past L along the run-out; φ̇_d
   (eq 6).
2. planner: φ_s and has_candidate from the free sectors around the obstacles' current and predicted positions
   (eq 10, 18–20), with φ_T = φ_d and φ_{s−1} the previous choice.
3. tracking law (eq 6–7) toward φ_s, then the low-level mapping to (a, ω).
4. bicycle step (eq 8, 9, 11); obstacles step (eq 10); s ← s + Δt·ṡ.
5. clearance after the step, reward (eq 12–17), termination: the goal reached or a collision (clearance < 0).

Once an episode is done its state is frozen: no reward, no metric updates (with ``planner_mode="relaxed"`` the state
runs on under a soft survival weight instead, see :mod:`jaxavoid.relaxed`). The normative description of every
step and metric, which the NumPy reference in ``tests/`` follows independently, is ``tests/closed_loop_spec.md``.

Metrics accumulate inside the scan (running minima, sums, first-event times), so memory is O(1) in the horizon;
whole trajectories are recorded only with ``SimConfig(record=True)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from jaxavoid._pytree import pytree_dataclass
from jaxavoid.apf import apf_direction, apf_unobstructed_direction
from jaxavoid.dwa import dwa_control
from jaxavoid.dynamics import Control, VehicleState, bicycle_step, clip_control, lateral_acceleration, low_level_control
from jaxavoid.geometry import angle_difference, safe_norm, safe_sqrt
from jaxavoid.obstacles import Obstacles, clearances, on_collision_course, step_obstacles, time_to_collision
from jaxavoid.params import Params, SimConfig, param_batch_size, validate_params
from jaxavoid.path import (
    bearing,
    bearing_rate,
    control_objectives,
    distance_to_path,
    point_at,
    subtarget_speed,
    tracking_law,
)
from jaxavoid.relaxed import initial_soft_stats, relaxed_plan, soft_step
from jaxavoid.reward import step_reward
from jaxavoid.scenarios import Scenario, validate_scenario
from jaxavoid.sectors import analyse_sectors
from jaxavoid.validation import ValidationError


@pytree_dataclass
class Metrics:
    """Episode metrics. Scalars for one episode; (S,) or (P, S) from :func:`evaluate`.

    Times are simulated seconds; NaN marks "did not happen" (time_to_goal without success, reaction_time without
    a threat and a reaction); min_clearance and min_ttc are +inf without obstacles.

    Attributes:
        success, collision, timeout: bool outcomes (exactly one holds).
        steps: active steps (until the goal, a collision, or the horizon).
        time_to_goal: s.  path_length: m, travelled.  min_clearance: m, smallest surface distance.
        min_ttc: s, smallest time-to-collision at constant velocities.
        steering_reversals: sign changes of δ outside ±``reversal_deadband`` (unnecessary manoeuvres).
        maneuvers_without_threat: avoiding commands started while no obstacle was a threat (see ``first_threat_time``);
            a command is avoiding when it differs from the method's own choice with no obstacle in view (see
            :func:`plan`), the same definition for every method.
        first_threat_time: s, first time an obstacle was on a collision course with a vehicle driving straight at
            the sub-target (within the time to cross the sensing range): the method-independent threat event.
        reaction_time: s, from that moment to the first avoiding command.
        rms_jerk: m/s³, RMS of the change of (longitudinal, lateral) acceleration.
        max_lateral_deviation: m, largest distance from the global path.
        episode_return: Σ r_t (eq 12); reward_goal … reward_angle: Σ of each term.
        share_eq1, share_eq2: share of steps meeting the control objectives eq 1 (ρ < d_ρ) and eq 2 (|θ − φ_d| ≤ d_θ).
    """

    success: Any
    collision: Any
    timeout: Any
    steps: Any
    time_to_goal: Any
    path_length: Any
    min_clearance: Any
    min_ttc: Any
    steering_reversals: Any
    maneuvers_without_threat: Any
    first_threat_time: Any
    reaction_time: Any
    rms_jerk: Any
    max_lateral_deviation: Any
    episode_return: Any
    reward_goal: Any
    reward_collision: Any
    reward_time: Any
    reward_distance: Any
    reward_angle: Any
    share_eq1: Any
    share_eq2: Any


@pytree_dataclass
class Trajectory:
    """Per-step records (leading axis = time, H steps), post-step values; frozen once the episode is done.

    vehicle: VehicleState of (H,) arrays; subtarget (H, 2) and subtarget_s (H,); direction (H,) the chosen φ_s;
    has_candidate, threat, avoiding, done (H,) bool; control: the clipped Control applied; reward (H,) r_t;
    obstacle_position (H, N, 2).
    """

    vehicle: VehicleState
    subtarget: Any
    subtarget_s: Any
    direction: Any
    has_candidate: Any
    threat: Any
    avoiding: Any
    done: Any
    control: Control
    reward: Any
    obstacle_position: Any


@pytree_dataclass
class Episode:
    """What :func:`rollout` and :func:`evaluate` return: ``metrics``, and ``trajectory`` (None unless recording)."""

    metrics: Metrics
    trajectory: Any = None


@pytree_dataclass
class _Carry:
    vehicle: VehicleState
    obstacle_position: Any
    subtarget_s: Any
    previous_direction: Any
    done: Any
    step: Any
    success: Any
    collision: Any
    time_to_goal: Any
    path_length: Any
    min_clearance: Any
    min_ttc: Any
    threat_seen: Any
    first_threat_time: Any
    reacted: Any
    reaction_time: Any
    maneuvers_without_threat: Any
    avoiding_prev: Any
    steering_reversals: Any
    last_steer_side: Any
    jerk_squared_sum: Any
    jerk_count: Any
    prev_accel_lon: Any
    prev_accel_lat: Any
    max_lateral_deviation: Any
    episode_return: Any
    reward_goal: Any
    reward_collision: Any
    reward_time: Any
    reward_distance: Any
    reward_angle: Any
    eq1_count: Any
    eq2_count: Any
    soft: Any = None  # relaxed.SoftStats outside the hard mode


def _initial_carry(scenario: Scenario, config: SimConfig | None = None) -> _Carry:
    vehicle = scenario.vehicle
    dtype = jnp.result_type(vehicle.x)
    zero, nan, inf = jnp.zeros((), dtype), jnp.full((), jnp.nan, dtype), jnp.full((), jnp.inf, dtype)
    count, false = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
    return _Carry(
        vehicle=vehicle, obstacle_position=scenario.obstacles.position, subtarget_s=scenario.subtarget_s,
        previous_direction=vehicle.heading, done=false, step=count,
        success=false, collision=false, time_to_goal=nan, path_length=zero, min_clearance=inf, min_ttc=inf,
        threat_seen=false, first_threat_time=nan, reacted=false, reaction_time=nan,
        maneuvers_without_threat=count, avoiding_prev=false, steering_reversals=count, last_steer_side=count,
        jerk_squared_sum=zero, jerk_count=count, prev_accel_lon=zero, prev_accel_lat=zero,
        max_lateral_deviation=zero, episode_return=zero, reward_goal=zero, reward_collision=zero, reward_time=zero,
        reward_distance=zero, reward_angle=zero, eq1_count=count, eq2_count=count,
        soft=None if config is None or config.planner_mode == "hard" else initial_soft_stats(scenario),
    )


def plan(state: VehicleState, obstacles: Obstacles, target, rho, target_direction, target_rate, previous_direction,
         params: Params, config: SimConfig):
    """One decision of ``config.method`` for one vehicle.

    Returns (control, direction, has_candidate, deviates): the clipped :class:`Control`, the chosen direction φ_s,
    whether a free direction exists, and whether the command differs from the one the same method would give with
    no obstacle in view, from the same state and memory. A command is *avoiding* when it brakes for want of a free
    direction or deviates: one definition for every method, behind the reaction time and the manoeuvre counts.
    Deviating means a direction more than ``config.avoid_tolerance`` away from the unobstructed one, and for DWA,
    whose command also sets the speed, a different acceleration too. For the paper's method the unobstructed
    choice is φ_T itself (with every angle free, φ_T is a candidate, and eq 20 gives every other candidate a cost
    at least (k1 − k2 − k3)·Δ(φ_c, φ_T) higher, so φ_T wins whenever k1 ≥ k2 + k3, as in the defaults and VFH+).
    """
    vehicle, tracking = params.vehicle, params.tracking
    position = state.position
    if config.planner_mode != "hard" and config.method != "apf":  # softmin / straight-through (jaxavoid.relaxed)
        return relaxed_plan(state, obstacles, target, rho, target_direction, target_rate, previous_direction, params,
                            config)
    if config.method == "dwa":
        control, direction, has_candidate, unobstructed = dwa_control(state, obstacles, target, target_direction,
                                                                      params, config)
        deviates = (angle_difference(direction, unobstructed.direction) > config.avoid_tolerance) | (
            control.accel != unobstructed.accel)
    else:
        if config.method == "apf":
            direction, has_candidate = apf_direction(position, state.heading, state.speed, obstacles, target,
                                                     previous_direction, params)
            unobstructed_direction = apf_unobstructed_direction(position, state.heading, target,
                                                                previous_direction, params)
        else:
            sectors = analyse_sectors(position, state.heading, state.speed, obstacles, target_direction,
                                      previous_direction, params, candidates=config.candidates)
            direction, has_candidate = sectors.direction, sectors.has_candidate
            unobstructed_direction = target_direction
        deviates = angle_difference(direction, unobstructed_direction) > config.avoid_tolerance
        v_ref, omega_ref = tracking_law(direction, state.heading, rho, target_rate, has_candidate, tracking,
                                        vehicle.max_speed)
        control = low_level_control(state, v_ref, omega_ref, vehicle, tracking)
    return clip_control(control, vehicle), direction, has_candidate, deviates


def subtarget_view(path, subtarget_s, state: VehicleState, tracking):
    """What the vehicle sees of the sub-target P(s): (P(s) (2,), ρ, φ_d, φ̇_d, ṡ) (eq 3–6)."""
    target, tangent = point_at(path, subtarget_s)
    rho, target_direction = bearing(state.position, state.heading, target)
    s_dot, _ = subtarget_speed(rho, tangent, tracking.nominal_speed, tracking.alpha)
    target_rate = bearing_rate(state.position, state.heading, state.speed, target, s_dot * tangent)
    return target, rho, target_direction, target_rate, s_dot


def decide(scenario: Scenario, params: Params, config: SimConfig):
    """The first decision of the closed loop, at the scenario's initial state: :func:`plan` after
    :func:`subtarget_view`, with φ_{s−1} the initial heading. The unit the decision latency times (traceable; jit
    it, and vmap it for a batch)."""
    state = scenario.vehicle
    target, rho, target_direction, target_rate, _ = subtarget_view(scenario.path, scenario.subtarget_s, state,
                                                                   params.tracking)
    return plan(state, scenario.obstacles, target, rho, target_direction, target_rate, state.heading, params, config)


def _step(carry: _Carry, scenario: Scenario, params: Params, config: SimConfig):
    """One closed-loop step (see the module docstring); returns the new carry and this step's record."""
    dt = config.dt
    vehicle, tracking, planner = params.vehicle, params.tracking, params.planner
    path = scenario.path
    state = carry.vehicle
    position = state.position
    obstacles = Obstacles(carry.obstacle_position, scenario.obstacles.velocity, scenario.obstacles.radius,
                          scenario.obstacles.valid)

    # 1. sub-target (eq 3-7 inputs)
    target, rho, target_direction, target_rate, s_dot = subtarget_view(path, carry.subtarget_s, state, tracking)

    # 2-3. planner, tracking law and low-level mapping
    control, direction, has_candidate, deviates = plan(
        state, obstacles, target, rho, target_direction, target_rate, carry.previous_direction, params, config)

    # 4. integrate (eq 8-11)
    new_state = bicycle_step(state, control, vehicle, dt)
    new_obstacles = step_obstacles(obstacles, dt)
    new_s = carry.subtarget_s + dt * s_dot
    new_position = new_state.position

    # 5. clearance, reward, termination
    clearance = jnp.min(clearances(new_obstacles, new_position, vehicle.radius))
    reward = step_reward(position, new_position, state.heading, new_state.heading, path.goal, clearance,
                         params.reward, goal_direction=path.goal_direction)
    collided = clearance < 0.0
    reached = reward.reached
    finished_by_goal = reached & ~collided

    # metrics
    time_now = carry.step.astype(rho.dtype) * dt
    threat = on_collision_course(obstacles, position, target_direction, jnp.maximum(state.speed,
                                 tracking.min_steer_speed), vehicle.radius, planner.sensing_range)
    avoiding = ~has_candidate | deviates
    threat_seen = carry.threat_seen | threat
    first_threat_time = jnp.where(threat & ~carry.threat_seen, time_now, carry.first_threat_time)
    reacts_now = threat_seen & avoiding & ~carry.reacted
    steer_side = jnp.where(new_state.steer > config.reversal_deadband, 1,
                           jnp.where(new_state.steer < -config.reversal_deadband, -1, 0)).astype(jnp.int32)
    reversal = (steer_side != 0) & (carry.last_steer_side != 0) & (steer_side != carry.last_steer_side)
    accel_lat = lateral_acceleration(new_state, vehicle)
    has_previous_accel = carry.step > 0
    jerk_squared = ((control.accel - carry.prev_accel_lon) / dt) ** 2 + ((accel_lat - carry.prev_accel_lat) / dt) ** 2
    velocity = new_state.speed * jnp.stack([jnp.cos(new_state.heading), jnp.sin(new_state.heading)])
    ttc = jnp.min(time_to_collision(new_obstacles, new_position, velocity, vehicle.radius))
    eq1, eq2 = control_objectives(rho, state.heading, target_direction, tracking)

    updated = _Carry(
        vehicle=new_state, obstacle_position=new_obstacles.position, subtarget_s=new_s,
        previous_direction=direction, done=reached | collided, step=carry.step + 1,
        success=finished_by_goal, collision=collided,
        time_to_goal=jnp.where(finished_by_goal, time_now + dt, carry.time_to_goal),
        path_length=carry.path_length + safe_norm(new_position - position),
        min_clearance=jnp.minimum(carry.min_clearance, clearance),
        min_ttc=jnp.minimum(carry.min_ttc, ttc),
        threat_seen=threat_seen, first_threat_time=first_threat_time,
        reacted=carry.reacted | reacts_now,
        reaction_time=jnp.where(reacts_now, time_now - first_threat_time, carry.reaction_time),
        maneuvers_without_threat=carry.maneuvers_without_threat + (avoiding & ~carry.avoiding_prev & ~threat),
        avoiding_prev=avoiding,
        steering_reversals=carry.steering_reversals + reversal,
        last_steer_side=jnp.where(steer_side != 0, steer_side, carry.last_steer_side),
        jerk_squared_sum=carry.jerk_squared_sum + jnp.where(has_previous_accel, jerk_squared, 0.0),
        jerk_count=carry.jerk_count + has_previous_accel,
        prev_accel_lon=control.accel, prev_accel_lat=accel_lat,
        max_lateral_deviation=jnp.maximum(carry.max_lateral_deviation, distance_to_path(path, new_position)),
        episode_return=carry.episode_return + reward.total,
        reward_goal=carry.reward_goal + reward.goal,
        reward_collision=carry.reward_collision + reward.collision,
        reward_time=carry.reward_time + reward.time,
        reward_distance=carry.reward_distance + reward.distance,
        reward_angle=carry.reward_angle + reward.angle,
        eq1_count=carry.eq1_count + eq1, eq2_count=carry.eq2_count + eq2,
        soft=None if carry.soft is None else soft_step(carry.soft, position, new_position, state.heading,
                                                       new_state.heading, new_state.steer, path.goal,
                                                       path.goal_direction, clearance, params, config),
    )
    active = ~carry.done
    new_carry = jax.tree_util.tree_map(lambda new, old: jnp.where(active, new, old).astype(jnp.result_type(old)),
                                       updated, carry)
    if config.planner_mode == "relaxed":  # soft termination: the state runs on, weighted by soft.alive
        new_carry = dataclasses.replace(new_carry, vehicle=updated.vehicle, obstacle_position=updated.obstacle_position,
                                        subtarget_s=updated.subtarget_s, previous_direction=updated.previous_direction,
                                        soft=updated.soft)
    record = None
    if config.record:
        new_target, _ = point_at(path, new_carry.subtarget_s)
        record = Trajectory(
            vehicle=new_carry.vehicle, subtarget=new_target, subtarget_s=new_carry.subtarget_s,
            direction=new_carry.previous_direction, has_candidate=has_candidate & active, threat=threat & active,
            avoiding=avoiding & active, done=new_carry.done,
            control=jax.tree_util.tree_map(lambda x: jnp.where(active, x, 0.0), control),
            reward=jnp.where(active, reward.total, 0.0), obstacle_position=new_carry.obstacle_position,
        )
    return new_carry, record


def _finalize(carry: _Carry) -> Metrics:
    steps = carry.step
    per_step = jnp.maximum(steps, 1).astype(carry.path_length.dtype)
    return Metrics(
        success=carry.success, collision=carry.collision, timeout=~carry.success & ~carry.collision, steps=steps,
        time_to_goal=carry.time_to_goal, path_length=carry.path_length, min_clearance=carry.min_clearance,
        min_ttc=carry.min_ttc, steering_reversals=carry.steering_reversals,
        maneuvers_without_threat=carry.maneuvers_without_threat, first_threat_time=carry.first_threat_time,
        reaction_time=carry.reaction_time,
        rms_jerk=safe_sqrt(carry.jerk_squared_sum / jnp.maximum(carry.jerk_count, 1).astype(per_step.dtype)),
        max_lateral_deviation=carry.max_lateral_deviation, episode_return=carry.episode_return,
        reward_goal=carry.reward_goal, reward_collision=carry.reward_collision, reward_time=carry.reward_time,
        reward_distance=carry.reward_distance, reward_angle=carry.reward_angle,
        share_eq1=carry.eq1_count / per_step, share_eq2=carry.eq2_count / per_step,
    )


def rollout_unchecked(scenario: Scenario, params: Params, config: SimConfig) -> Episode:
    """The closed loop for one scenario, traceable (no host validation): ``lax.scan`` over ``config.horizon``."""
    def body(carry, _):
        return _step(carry, scenario, params, config)

    carry, records = jax.lax.scan(body, _initial_carry(scenario, config), None, length=config.horizon)
    return Episode(metrics=_finalize(carry), trajectory=records)


_rollout_jit = jax.jit(rollout_unchecked, static_argnames="config")


def rollout(scenario: Scenario, params: Params | None = None, config: SimConfig | None = None) -> Episode:
    """Roll out one (unbatched) scenario with one parameter set; validated on the host, then jitted.

    Returns an :class:`Episode`: scalar :class:`Metrics`, and a :class:`Trajectory` of length ``config.horizon``
    when ``config.record``.
    """
    params = Params() if params is None else params
    config = SimConfig() if config is None else config
    validate_params(params)
    if param_batch_size(params) is not None:
        raise ValidationError("rollout takes one parameter set (scalar leaves); use evaluate for a parameter axis")
    validate_scenario(scenario, config, batched=False)
    return _rollout_jit(scenario, params, config)


def _evaluate_unchecked(scenarios: Scenario, params: Params, config: SimConfig, parameter_axis: bool) -> Episode:
    over_scenarios = jax.vmap(rollout_unchecked, in_axes=(0, None, None))
    if parameter_axis:
        return jax.vmap(over_scenarios, in_axes=(None, 0, None))(scenarios, params, config)
    return over_scenarios(scenarios, params, config)


_evaluate_jit = jax.jit(_evaluate_unchecked, static_argnames=("config", "parameter_axis"))


def shard_scenarios(scenarios: Scenario, params: Params, count: int, devices=None):
    """Pad a batch of ``count`` scenarios to a multiple of the device count (copies of the last scenario) and
    shard it over ``devices`` (default: all of ``jax.devices()``), ``params`` replicated. Returns (scenarios,
    params, padded count); the caller drops rows ``count:`` of the results again."""
    devices = list(jax.devices() if devices is None else devices)
    padded = -(-count // len(devices)) * len(devices)
    if padded != count:
        scenarios = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - count, axis=0)]), scenarios)
    if len(devices) > 1:
        mesh = jax.sharding.Mesh(np.asarray(devices), ("scenarios",))
        scenarios = jax.device_put(scenarios, NamedSharding(mesh, PartitionSpec("scenarios")))
        params = jax.device_put(params, NamedSharding(mesh, PartitionSpec()))
    return scenarios, params, padded


def evaluate(scenarios: Scenario, params: Params | None = None, config: SimConfig | None = None, *,
             devices=None) -> Episode:
    """Evaluate S scenarios (leading axis) under one parameter set, or the product P × S for P sets.

    The scenario axis is sharded over ``devices`` (default: all of ``jax.devices()``); S is padded to a multiple of
    the device count with copies of the last scenario and the padding is dropped again, so results do not depend on
    the number of devices. Returns an :class:`Episode` whose metrics have shape (S,) or (P, S).
    """
    params = Params() if params is None else params
    config = SimConfig() if config is None else config
    validate_params(params)
    count = validate_scenario(scenarios, config, batched=True)
    parameter_axis = param_batch_size(params) is not None
    scenarios, params, padded = shard_scenarios(scenarios, params, count, devices)
    episode = _evaluate_jit(scenarios, params, config, parameter_axis)
    if padded != count:
        # Gather onto one device before dropping the padding: slicing a sharded array to a length the devices do
        # not divide compiles one small cross-device program per leaf, and on the CPU such collective programs,
        # queued behind other sharded work, can deadlock the device threads. A copy is not a collective.
        axis = 1 if parameter_axis else 0
        gathered = jax.device_put(episode, jax.devices()[0] if devices is None else list(devices)[0])
        episode = jax.tree_util.tree_map(lambda x: jax.lax.slice_in_dim(x, 0, count, axis=axis), gathered)
    return episode
