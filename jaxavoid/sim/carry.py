"""The closed loop's carry, nested by what each part is: the physical state, the hard statistics behind
:class:`~jaxavoid.model.metrics.Metrics`, and the relaxed surrogates (:class:`~jaxavoid.sim.soft.SoftStats`).

Statistics accumulate inside the scan (running minima, sums, first-event times), so memory is O(1) in the horizon.
:func:`update_statistics` is one step's update of the hard statistics from what the step observed
(:class:`StepObservation`), and :func:`finalize` turns the last carry into metrics.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from jaxavoid.core.geometry import safe_sqrt
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.dynamics import VehicleState
from jaxavoid.model.metrics import Metrics
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.model.params import SimConfig
from jaxavoid.model.scenarios import Scenario
from jaxavoid.model.traffic import lane_obstacles
from jaxavoid.sim.soft import SoftStats, initial_soft_stats


@pytree_dataclass
class LoopState:
    """The physical state of one episode, and whether it is done.

    Attributes:
        vehicle: :class:`~jaxavoid.model.dynamics.VehicleState`.  obstacle_position: (N, 2), every row's position
        at the state's step (with lane traffic the lane followers' q_i(t) too).
        subtarget_s: s, the sub-target's arc length (m).  previous_direction: φ_{s−1}, world rad.
        done: bool, the goal was reached or a collision happened.  step: int32, active steps so far.
        obstacle_velocity: (N, 2) with lane traffic (``scenario.lanes``): every row's velocity at the state's step
        (u_i(t) of the lane followers, the scenario's own of the others), so that the loop evaluates the lanes once
        per step, not twice; None otherwise (constant velocity, or a recording, replayed from its rows).
    """

    vehicle: VehicleState
    obstacle_position: Any
    subtarget_s: Any
    previous_direction: Any
    done: Any
    step: Any
    obstacle_velocity: Any = None


@pytree_dataclass
class Statistics:
    """The hard accumulators behind :class:`~jaxavoid.model.metrics.Metrics` (scalars per episode)."""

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
    off_road: Any
    min_edge_clearance: Any
    off_road_steps: Any
    collision_obstacle: Any
    start_overlap: Any


@pytree_dataclass
class Carry:
    """What the scan carries: ``state`` (:class:`LoopState`), ``stats`` (:class:`Statistics`) and ``soft``
    (:class:`~jaxavoid.sim.soft.SoftStats` outside the hard mode, else None)."""

    state: LoopState
    stats: Statistics
    soft: SoftStats | None = None


@pytree_dataclass
class StepObservation:
    """What one step observed, for the statistics (scalars; times in s, lengths in m).

    Attributes:
        time: t_n, the step's start.  reached, collided: this step's goal and collision tests.  missed: past the
        route's end without the goal region (recorded goals; False otherwise).  off_road: the
        vehicle's disc is over a road edge after the step.  edge_clearance: signed edge distance minus r_v.
        travelled: ‖p_{n+1} − p_n‖.  clearance: the minimum surface distance after the step (over the row
        ``nearest_row``, int32).  ttc: the minimum
        time-to-collision after the step.  threat: the method-independent threat event.  avoiding: the command
        brakes or deviates.  steer_side: −1, 0 or +1 outside the reversal deadband.  accel_lon, accel_lat: the
        applied acceleration and the lateral one.  lateral_deviation: the distance from the path.
        reward: :class:`~jaxavoid.model.reward.RewardTerms`.  eq1, eq2: the control objectives held.
    """

    time: Any
    reached: Any
    missed: Any
    collided: Any
    off_road: Any
    edge_clearance: Any
    travelled: Any
    clearance: Any
    nearest_row: Any
    ttc: Any
    threat: Any
    avoiding: Any
    steer_side: Any
    accel_lon: Any
    accel_lat: Any
    lateral_deviation: Any
    reward: Any
    eq1: Any
    eq2: Any


def carries_obstacles(scenario: Scenario) -> bool:
    """Whether the loop carries the obstacles' velocity (:attr:`LoopState.obstacle_velocity`): with lane traffic
    and no recording (static: the scenario's pytree structure)."""
    return scenario.recording is None and scenario.lanes is not None


def carried_obstacles(state: LoopState, scenario: Scenario) -> Obstacles:
    """Every row at the state's step from the carry (:func:`carries_obstacles`): position and velocity, the
    scenario's radius and valid."""
    return Obstacles(state.obstacle_position, state.obstacle_velocity, scenario.obstacles.radius,
                     scenario.obstacles.valid)


def initial_carry(scenario: Scenario, config: SimConfig | None = None) -> Carry:
    """The carry before the first step of ``scenario`` (unbatched), in its float type; with lane traffic the
    obstacles at t = 0 (the lane followers at q_i(0), u_i(0))."""
    vehicle = scenario.vehicle
    dtype = jnp.result_type(vehicle.x)
    zero, nan, inf = jnp.zeros((), dtype), jnp.full((), jnp.nan, dtype), jnp.full((), jnp.inf, dtype)
    count, false = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
    position, velocity = scenario.obstacles.position, None
    if carries_obstacles(scenario):  # t = 0·Δt, as the loop's step index 0 gives it
        start = lane_obstacles(scenario.obstacles, scenario.lanes, count.astype(position.dtype))
        position, velocity = start.position, start.velocity
    state = LoopState(vehicle=vehicle, obstacle_position=position, subtarget_s=scenario.subtarget_s,
                      previous_direction=vehicle.heading, done=false, step=count, obstacle_velocity=velocity)
    stats = Statistics(
        success=false, collision=false, time_to_goal=nan, path_length=zero, min_clearance=inf, min_ttc=inf,
        threat_seen=false, first_threat_time=nan, reacted=false, reaction_time=nan,
        maneuvers_without_threat=count, avoiding_prev=false, steering_reversals=count, last_steer_side=count,
        jerk_squared_sum=zero, jerk_count=count, prev_accel_lon=zero, prev_accel_lat=zero,
        max_lateral_deviation=zero, episode_return=zero, reward_goal=zero, reward_collision=zero, reward_time=zero,
        reward_distance=zero, reward_angle=zero, eq1_count=count, eq2_count=count, off_road=false,
        min_edge_clearance=inf, off_road_steps=count, collision_obstacle=jnp.full((), -1, jnp.int32),
        start_overlap=false)
    soft = None if config is None or config.planner_mode == "hard" else initial_soft_stats(scenario)
    return Carry(state=state, stats=stats, soft=soft)


def update_statistics(stats: Statistics, seen: StepObservation, step, dt, terminate_off_road: bool = True
                      ) -> Statistics:
    """One step's update of the hard statistics (``step`` the active-step count before it). With
    ``terminate_off_road`` leaving the road is an outcome (it ends the episode and success needs the road);
    otherwise ``off_road`` is a flag that stays set once the road was left."""
    finished_by_goal = seen.reached & ~seen.collided
    if terminate_off_road:
        finished_by_goal = finished_by_goal & ~seen.off_road
        off_road = seen.off_road & ~seen.collided
    else:
        off_road = stats.off_road | seen.off_road
    threat_seen = stats.threat_seen | seen.threat
    first_threat_time = jnp.where(seen.threat & ~stats.threat_seen, seen.time, stats.first_threat_time)
    reacts_now = threat_seen & seen.avoiding & ~stats.reacted
    reversal = (seen.steer_side != 0) & (stats.last_steer_side != 0) & (seen.steer_side != stats.last_steer_side)
    has_previous_accel = step > 0
    jerk_squared = ((seen.accel_lon - stats.prev_accel_lon) / dt) ** 2 + (
        (seen.accel_lat - stats.prev_accel_lat) / dt) ** 2
    reward = seen.reward
    return Statistics(
        success=finished_by_goal, collision=seen.collided,
        time_to_goal=jnp.where(finished_by_goal, seen.time + dt, stats.time_to_goal),
        path_length=stats.path_length + seen.travelled,
        min_clearance=jnp.minimum(stats.min_clearance, seen.clearance),
        min_ttc=jnp.minimum(stats.min_ttc, seen.ttc),
        threat_seen=threat_seen, first_threat_time=first_threat_time,
        reacted=stats.reacted | reacts_now,
        reaction_time=jnp.where(reacts_now, seen.time - first_threat_time, stats.reaction_time),
        maneuvers_without_threat=stats.maneuvers_without_threat + (seen.avoiding & ~stats.avoiding_prev
                                                                   & ~seen.threat),
        avoiding_prev=seen.avoiding,
        steering_reversals=stats.steering_reversals + reversal,
        last_steer_side=jnp.where(seen.steer_side != 0, seen.steer_side, stats.last_steer_side),
        jerk_squared_sum=stats.jerk_squared_sum + jnp.where(has_previous_accel, jerk_squared, 0.0),
        jerk_count=stats.jerk_count + has_previous_accel,
        prev_accel_lon=seen.accel_lon, prev_accel_lat=seen.accel_lat,
        max_lateral_deviation=jnp.maximum(stats.max_lateral_deviation, seen.lateral_deviation),
        episode_return=stats.episode_return + reward.total,
        reward_goal=stats.reward_goal + reward.goal,
        reward_collision=stats.reward_collision + reward.collision,
        reward_time=stats.reward_time + reward.time,
        reward_distance=stats.reward_distance + reward.distance,
        reward_angle=stats.reward_angle + reward.angle,
        eq1_count=stats.eq1_count + seen.eq1, eq2_count=stats.eq2_count + seen.eq2, off_road=off_road,
        min_edge_clearance=jnp.minimum(stats.min_edge_clearance, seen.edge_clearance),
        off_road_steps=stats.off_road_steps + seen.off_road,
        # Statistics freeze once the episode is done, so the collision's step keeps its row.
        collision_obstacle=jnp.where(seen.collided, seen.nearest_row, -1).astype(jnp.int32),
        start_overlap=stats.start_overlap,
    )


def finalize(carry: Carry, config: SimConfig | None = None) -> Metrics:
    """The episode's :class:`~jaxavoid.model.metrics.Metrics` from its last carry (``config`` for
    ``road_departure`` and Δt; default ``SimConfig()``)."""
    config = SimConfig() if config is None else config
    stats, steps = carry.stats, carry.state.step
    failed = stats.collision | stats.off_road if config.road_departure == "terminate" else stats.collision
    per_step = jnp.maximum(steps, 1).astype(stats.path_length.dtype)
    return Metrics(
        success=stats.success, collision=stats.collision, timeout=~stats.success & ~failed, steps=steps,
        time_to_goal=stats.time_to_goal, path_length=stats.path_length, min_clearance=stats.min_clearance,
        min_ttc=stats.min_ttc, steering_reversals=stats.steering_reversals,
        maneuvers_without_threat=stats.maneuvers_without_threat, first_threat_time=stats.first_threat_time,
        reaction_time=stats.reaction_time,
        rms_jerk=safe_sqrt(stats.jerk_squared_sum / jnp.maximum(stats.jerk_count, 1).astype(per_step.dtype)),
        max_lateral_deviation=stats.max_lateral_deviation, episode_return=stats.episode_return,
        reward_goal=stats.reward_goal, reward_collision=stats.reward_collision, reward_time=stats.reward_time,
        reward_distance=stats.reward_distance, reward_angle=stats.reward_angle,
        share_eq1=stats.eq1_count / per_step, share_eq2=stats.eq2_count / per_step, off_road=stats.off_road,
        min_edge_clearance=stats.min_edge_clearance,
        time_off_road=stats.off_road_steps.astype(per_step.dtype) * config.dt,
        collision_obstacle=stats.collision_obstacle, start_overlap=stats.start_overlap,
    )

