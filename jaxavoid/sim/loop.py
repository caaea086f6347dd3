"""The closed loop: one ``lax.scan`` over time for one scenario, in every mode, and :func:`evaluate` over batches.

One step (Δt = ``config.dt``), from the state at t_n = n·Δt:

1. sub-target: P(s), ρ = ‖P(s) − p‖, φ_d its bearing; ṡ = v_n·e^(−αρ) (eq 3–5), past L along the run-out; φ̇_d
   (eq 6).
2. planner: the :class:`~jaxavoid.planners.base.Decision` of ``config.method`` (:data:`jaxavoid.planners.PLANNERS`)
   in ``config.planner_mode``, from the :class:`~jaxavoid.planners.base.Situation` (φ_T = φ_d, φ_{s−1} the
   previous choice): the direction φ_s and the clipped control (a, ω). With more than
   ``config.planner_obstacles`` = K rows the situation holds the K nearest valid ones.
3. bicycle step (eq 8, 9, 11); obstacles step: eq 10, or with ``scenario.recording`` the recorded row of step
   n + 1 (:func:`~jaxavoid.model.obstacles.replay_at`), and with ``scenario.lanes`` the cars in a lane at
   t_{n+1} along it (:func:`~jaxavoid.model.traffic.lane_obstacles`); s ← s + Δt·ṡ.
4. clearance after the step, edge clearance (the road, :mod:`jaxavoid.model.road`), reward (eq 12–17),
   termination: the goal reached, a collision (clearance < 0), or (``road_departure="terminate"``) the vehicle's
   disc over a road edge.

Once an episode is done its state is frozen: no reward, no statistics updates (with ``planner_mode="relaxed"`` the
state runs on under a soft survival weight instead, see :mod:`jaxavoid.sim.soft`). The normative description of
every step and metric, which the NumPy reference in ``tests/`` follows independently, is
``tests/closed_loop_spec.md``.

The hard, relaxed and straight-through modes share this one scan; how gradients flow through it is an argument of
:func:`rollout_unchecked` (:class:`Backprop`), not a second copy of the loop. The carry is nested
(:mod:`jaxavoid.sim.carry`); whole trajectories are recorded only with ``SimConfig(record=True)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.devices import gather_rows, pad_to_devices, replicate, shard_leading
from jaxavoid.core.geometry import safe_norm
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.core.validation import ValidationError, check_int
from jaxavoid.model.dynamics import Control, VehicleState, bicycle_step, lateral_acceleration
from jaxavoid.model.footprints import ego_clearances, ego_corners
from jaxavoid.model.metrics import Metrics
from jaxavoid.model.obstacles import (
    Obstacles,
    clearances,
    nearest_obstacles,
    on_collision_course,
    replay_at,
    step_obstacles,
    time_to_collision,
)
from jaxavoid.model.params import Params, SimConfig, param_batch_size, validate_params
from jaxavoid.model.path import bearing, bearing_rate, control_objectives, distance_to_path, point_at, subtarget_speed
from jaxavoid.model.reward import step_reward
from jaxavoid.model.road import pad_segments, signed_edge_distance
from jaxavoid.model.scenarios import Scenario, validate_scenario
from jaxavoid.model.scene_rules import goal_reached, scene_params
from jaxavoid.model.traffic import lane_obstacles
from jaxavoid.planners import Context, Decision, Situation, get_planner
from jaxavoid.planners import decide as planner_decision
from jaxavoid.sim.carry import (
    Carry,
    LoopState,
    StepObservation,
    carried_obstacles,
    carries_obstacles,
    finalize,
    initial_carry,
    update_statistics,
)
from jaxavoid.sim.soft import SoftStats, soft_step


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
    """What :func:`rollout` and :func:`evaluate` return: ``metrics``; ``trajectory`` (None unless recording);
    ``soft``, the relaxed surrogates (:class:`~jaxavoid.sim.soft.SoftStats`, None in the hard mode)."""

    metrics: Metrics
    trajectory: Any = None
    soft: SoftStats | None = None


@dataclasses.dataclass(frozen=True)
class Backprop:
    """How gradients flow through the scan (static): for ``value_and_grad`` of a relaxed rollout.

    Attributes:
        checkpoint: rematerialise each step (``jax.checkpoint``), so the backward pass stores only the carry of
            each step: memory O(H·carry) instead of O(H·every intermediate).
        truncation: K > 0 cuts the gradient of the *state* (vehicle, obstacles, sub-target, previous direction,
            survival weight; not the accumulated sums) with ``stop_gradient`` every K steps, truncated BPTT: the
            forward values are unchanged, and each step's loss is differentiated through at most the last K steps.
        hard_statistics: let gradients flow through the hard statistics too. Off by default: the hard metrics of a
            relaxed rollout feed no objective, and carrying their cotangents through every step costs about half
            of the backward pass.
    """

    checkpoint: bool = True
    truncation: int = 0
    hard_statistics: bool = False

    def __post_init__(self):
        check_int("backprop.truncation", self.truncation, 0)


def context_of(scenario: Scenario) -> Context:
    """The scenario's static planning context."""
    return Context(path=scenario.path, edges=scenario.edges)


def subtarget_view(path, subtarget_s, state: VehicleState, tracking):
    """What the vehicle sees of the sub-target P(s): (P(s) (2,), ρ, φ_d, φ̇_d, ṡ) (eq 3–6)."""
    target, tangent = point_at(path, subtarget_s)
    rho, target_direction = bearing(state.position, state.heading, target)
    s_dot, _ = subtarget_speed(rho, tangent, tracking.nominal_speed, tracking.alpha)
    target_rate = bearing_rate(state.position, state.heading, state.speed, target, s_dot * tangent)
    return target, rho, target_direction, target_rate, s_dot


def situation_of(path, subtarget_s, state: VehicleState, obstacles: Obstacles, previous_direction, params: Params):
    """The planner's :class:`~jaxavoid.planners.base.Situation` at this step, and the sub-target speed ṡ."""
    target, rho, target_direction, target_rate, s_dot = subtarget_view(path, subtarget_s, state, params.tracking)
    situation = Situation(state=state, obstacles=obstacles, target=target, rho=rho, target_direction=target_direction,
                          target_rate=target_rate, previous_direction=previous_direction)
    return situation, s_dot


def planner_view(obstacles: Obstacles, position, config: SimConfig) -> Obstacles:
    """The rows a planner sees: all N when N ≤ ``config.planner_obstacles`` = K (synthetic scenes, unchanged),
    else the K nearest valid ones (``lax.top_k``)."""
    if obstacles.capacity <= config.planner_obstacles:
        return obstacles
    return nearest_obstacles(obstacles, position, config.planner_obstacles)


def obstacles_at(scenario: Scenario, position, index, dt) -> Obstacles:
    """The obstacles at step ``index``: the recorded row when the scenario has a recording, else the constant
    velocity ones at ``position`` (N, 2), the cars that follow a lane (``scenario.lanes``) at t = index·``dt``."""
    if scenario.recording is not None:
        return replay_at(scenario.recording, scenario.obstacles.radius, index)
    obstacles = Obstacles(position, scenario.obstacles.velocity, scenario.obstacles.radius, scenario.obstacles.valid)
    if scenario.lanes is None:
        return obstacles
    return lane_obstacles(obstacles, scenario.lanes, _time(index, position.dtype, dt))


def _time(index, dtype, dt):
    return index.astype(dtype) * dt


def plan(situation: Situation, context: Context, params: Params, config: SimConfig) -> Decision:
    """One decision of ``config.method`` in ``config.planner_mode`` for one vehicle."""
    return planner_decision(get_planner(config.method), situation, params, context, config)


def decide(scenario: Scenario, params: Params, config: SimConfig) -> Decision:
    """The first decision of the closed loop, at the scenario's initial state, with φ_{s−1} the initial heading.
    The unit the decision latency times (traceable; jit it, and vmap it for a batch)."""
    state = scenario.vehicle
    params = scene_params(params, scenario.limits, state.speed)
    scenario = dataclasses.replace(scenario, edges=pad_segments(scenario.edges))
    seen = planner_view(scenario.obstacles, state.position, config)
    situation, _ = situation_of(scenario.path, scenario.subtarget_s, state, seen, state.heading, params)
    return plan(situation, context_of(scenario), params, config)


def _observe(situation: Situation, decision: Decision, obstacles: Obstacles, new_state: VehicleState,
             new_obstacles: Obstacles, scenario: Scenario, step, params: Params, config: SimConfig, row=None):
    """The step's observation for the statistics, and its reward terms and clearance; ``obstacles`` every row
    at the step's start (the threat event is judged on all of them, not on the planner's view)."""
    vehicle, tracking, planner = params.vehicle, params.tracking, params.planner
    state, path = situation.state, scenario.path
    position, new_position = state.position, new_state.position
    row = step + 1 if row is None else row  # the recorded step the new obstacles are at
    each, edge_clearance, off_road = _contact(scenario, new_obstacles, row, new_state, vehicle.radius)
    clearance = jnp.min(each)
    reward = step_reward(position, new_position, state.heading, new_state.heading, path.goal, clearance,
                         params.reward, goal_direction=path.goal_direction, off_road=off_road)
    reached, missed = reward.reached, jnp.zeros((), bool)
    if scenario.goal is not None:  # CommonRoad's goal region at t_{n+1}; past the route's end it is missed
        reached = goal_reached(scenario.goal, new_position, new_state.speed, new_state.heading,
                               (step + 1).astype(clearance.dtype) * config.dt)
        missed = ~reached & (jnp.dot(new_position - path.goal, path.goal_direction) > 0.0)
    threat = on_collision_course(obstacles, position, situation.target_direction,
                                 jnp.maximum(state.speed, tracking.min_steer_speed), vehicle.radius,
                                 planner.sensing_range)
    steer_side = jnp.where(new_state.steer > config.reversal_deadband, 1,
                           jnp.where(new_state.steer < -config.reversal_deadband, -1, 0)).astype(jnp.int32)
    velocity = new_state.speed * jnp.stack([jnp.cos(new_state.heading), jnp.sin(new_state.heading)])
    eq1, eq2 = control_objectives(situation.rho, state.heading, situation.target_direction, tracking)
    return StepObservation(
        time=step.astype(situation.rho.dtype) * config.dt, reached=reached, missed=missed, collided=clearance < 0.0,
        off_road=jnp.zeros((), bool) if off_road is None else off_road, edge_clearance=edge_clearance,
        travelled=safe_norm(new_position - position), clearance=clearance,
        nearest_row=jnp.argmin(each).astype(jnp.int32),
        ttc=jnp.min(time_to_collision(new_obstacles, new_position, velocity, vehicle.radius)), threat=threat,
        avoiding=~decision.has_candidate | decision.deviates, steer_side=steer_side,
        accel_lon=decision.control.accel, accel_lat=lateral_acceleration(new_state, vehicle),
        lateral_deviation=distance_to_path(path, new_position), reward=reward, eq1=eq1, eq2=eq2)


def _contact(scenario: Scenario, obstacles: Obstacles, index, state: VehicleState, radius):
    """(each row's clearance (N,), edge clearance, off road or None) after a step, at recorded step ``index``:
    the vehicle's disc of ``radius`` against discs and the edges; with ``scenario.footprints`` its rectangle
    against each row's exact shape (:func:`~jaxavoid.model.footprints.ego_clearances`) and its corners against
    the edges (exact for straight edge segments)."""
    position = state.position
    if scenario.footprints is None:
        each = clearances(obstacles, position, radius)
    else:
        each = ego_clearances(scenario.footprints, obstacles, index, position, state.heading)
    if scenario.edges is None:
        return each, jnp.full((), jnp.inf, each.dtype), None
    if scenario.footprints is None:
        edge_clearance = signed_edge_distance(scenario.edges, position) - radius
    else:
        points = ego_corners(scenario.footprints, position, state.heading)
        edge_clearance = jnp.min(jax.vmap(signed_edge_distance, in_axes=(None, 0))(scenario.edges, points))
    return each, edge_clearance, edge_clearance < 0.0


def sense(state: LoopState, scenario: Scenario, params: Params, config: SimConfig, index=None):
    """Step 1 of the loop (module docstring): the obstacles at step ``index`` (every row: the recorded row of a
    recording, the carried positions and velocities with lane traffic, which :func:`advance` evaluated at this
    step, else the constant-velocity positions), the planner's :class:`~jaxavoid.planners.base.Situation`
    (its K nearest rows when N > K) and the sub-target speed ṡ (eq 3–6). ``index`` defaults to the state's
    active-step count. Returns (situation, s_dot, obstacles)."""
    index = state.step if index is None else index
    if carries_obstacles(scenario):
        obstacles = carried_obstacles(state, scenario)
    else:
        obstacles = obstacles_at(scenario, state.obstacle_position, index, config.dt)
    situation, s_dot = situation_of(scenario.path, state.subtarget_s, state.vehicle,
                                    planner_view(obstacles, state.vehicle.position, config),
                                    state.previous_direction, params)
    return situation, s_dot, obstacles


def advance(state: LoopState, situation: Situation, s_dot, decision: Decision, obstacles: Obstacles,
            scenario: Scenario, params: Params, config: SimConfig, index=None):
    """Steps 3–4 of the loop (module docstring) for a given ``decision``, whoever made it (a planner, or a learner
    through :mod:`jaxavoid.rl`): the next :class:`LoopState` (not frozen when ``state`` is done: the caller masks)
    and what the step observed (:class:`~jaxavoid.sim.carry.StepObservation`, its reward terms eq 12–17).
    ``obstacles`` are every row at the step's start (:func:`sense`), ``index`` the step as in :func:`sense`."""
    index = state.step if index is None else index
    new_vehicle = bicycle_step(state.vehicle, decision.control, params.vehicle, config.dt)
    # Rows that follow no lane move by eq 10 from where they are; the lane followers and a recording are exact
    # functions of the step, which obstacles_at evaluates.
    moved = None if scenario.recording is not None else step_obstacles(obstacles, config.dt).position
    new_obstacles = obstacles_at(scenario, moved, index + 1, config.dt)
    seen = _observe(situation, decision, obstacles, new_vehicle, new_obstacles, scenario, state.step, params,
                    config, index + 1)
    new_state = LoopState(vehicle=new_vehicle, obstacle_position=new_obstacles.position,
                          subtarget_s=state.subtarget_s + config.dt * s_dot, previous_direction=decision.direction,
                          done=_ends(seen, config), step=state.step + 1,
                          obstacle_velocity=new_obstacles.velocity if carries_obstacles(scenario) else None)
    return new_state, seen


def step(carry: Carry, scenario: Scenario, params: Params, config: SimConfig, index=None):
    """One closed-loop step (module docstring) of one scenario; returns the new carry and this step's record
    (a :class:`Trajectory` row when ``config.record``, else None).

    ``index`` is the scan's step n, the row a recording is replayed from and the time t_n = n·Δt of lane traffic
    (default: the carry's active-step count,
    equal to n while the episode runs). The scan's own counter is the same for every scenario of a batch, so the
    row is a plain slice of each recording rather than a gather with an index per scenario (measured: 1.7x the
    vehicle-steps/s with 64 rows, batch 256), and after a relaxed rollout's soft termination the replay goes on
    in time."""
    state = carry.state
    situation, s_dot, obstacles = sense(state, scenario, params, config, index)
    decision = plan(situation, context_of(scenario), params, config)
    new_state, seen = advance(state, situation, s_dot, decision, obstacles, scenario, params, config, index)
    new_vehicle = new_state.vehicle
    updated = Carry(
        state=new_state,
        stats=update_statistics(carry.stats, seen, state.step, config.dt, config.road_departure == "terminate"),
        soft=None if carry.soft is None else soft_step(
            carry.soft, state.vehicle.position, new_vehicle.position, state.vehicle.heading, new_vehicle.heading,
            new_vehicle.steer, scenario.path.goal, scenario.path.goal_direction, seen.clearance, params, config,
            edge_clearance=None if scenario.edges is None else seen.edge_clearance),
    )
    active = ~state.done
    new_carry = jax.tree_util.tree_map(lambda new, old: jnp.where(active, new, old).astype(jnp.result_type(old)),
                                       updated, carry)
    if config.planner_mode == "relaxed":  # soft termination: the state runs on, weighted by soft.alive
        running = dataclasses.replace(updated.state, done=new_carry.state.done, step=new_carry.state.step)
        new_carry = Carry(state=running, stats=new_carry.stats, soft=updated.soft)
    record = _record(new_carry, decision, seen, active, scenario) if config.record else None
    return new_carry, record


def _ends(seen: StepObservation, config: SimConfig):
    """The episode ends at the goal, at a collision, past the route's end without the goal region (a miss), and
    (``road_departure="terminate"``) off the road."""
    ended = seen.reached | seen.collided | seen.missed
    return ended | seen.off_road if config.road_departure == "terminate" else ended


def _record(carry: Carry, decision: Decision, seen: StepObservation, active, scenario: Scenario) -> Trajectory:
    state = carry.state
    new_target, _ = point_at(scenario.path, state.subtarget_s)
    return Trajectory(
        vehicle=state.vehicle, subtarget=new_target, subtarget_s=state.subtarget_s,
        direction=state.previous_direction, has_candidate=decision.has_candidate & active,
        threat=seen.threat & active, avoiding=seen.avoiding & active, done=state.done,
        control=jax.tree_util.tree_map(lambda x: jnp.where(active, x, 0.0), decision.control),
        reward=jnp.where(active, seen.reward.total, 0.0), obstacle_position=state.obstacle_position,
    )


def _cut_state_gradient(carry: Carry, cut) -> Carry:
    """Cut the gradient of the *state* where ``cut``: the physical state and the survival weight, not the sums
    of the objective, which must keep the gradient of every step already accumulated."""
    def stop(x):
        return jnp.where(cut, jax.lax.stop_gradient(x), x)

    state = carry.state
    state = dataclasses.replace(state, vehicle=jax.tree_util.tree_map(stop, state.vehicle),
                                obstacle_position=stop(state.obstacle_position),
                                obstacle_velocity=None if state.obstacle_velocity is None
                                else stop(state.obstacle_velocity),
                                subtarget_s=stop(state.subtarget_s), previous_direction=stop(state.previous_direction))
    soft = carry.soft
    if soft is not None:
        soft = dataclasses.replace(soft, alive=stop(soft.alive), steer_side=stop(soft.steer_side))
    return Carry(state=state, stats=carry.stats, soft=soft)


def rollout_unchecked(scenario: Scenario, params: Params, config: SimConfig, backprop: Backprop | None = None
                      ) -> Episode:
    """The closed loop for one scenario, traceable (no host validation): ``lax.scan`` over ``config.horizon``.

    ``backprop`` (:class:`Backprop`) shapes the backward pass of a relaxed or straight-through rollout; None (the
    default) leaves the scan as it is, the form every evaluation uses. Forward values are the same either way.
    """
    truncation = 0 if backprop is None else backprop.truncation
    timed = scenario.recording is not None or scenario.lanes is not None  # the scan's step n moves the obstacles
    params = scene_params(params, scenario.limits, scenario.vehicle.speed)  # a recorded scene's own speeds
    scenario = dataclasses.replace(scenario, edges=pad_segments(scenario.edges))  # rows of the CPU's vector width

    def body(carry, index):
        if truncation:
            carry = _cut_state_gradient(carry, (index % truncation == 0) & (index > 0))
        carry, record = step(carry, scenario, params, config, index if timed else None)
        if backprop is not None and not backprop.hard_statistics:
            carry = dataclasses.replace(carry, stats=jax.lax.stop_gradient(carry.stats),
                                        state=dataclasses.replace(carry.state,
                                                                  done=jax.lax.stop_gradient(carry.state.done),
                                                                  step=jax.lax.stop_gradient(carry.state.step)))
        return carry, record

    if backprop is not None and backprop.checkpoint:
        body = jax.checkpoint(body)
    # the step index only where truncation, a replay or lane traffic needs it
    steps = jnp.arange(config.horizon) if truncation or timed else None
    carry, records = jax.lax.scan(body, _initial(scenario, params, config), steps, length=config.horizon)
    return Episode(metrics=finalize(carry, config), trajectory=records, soft=carry.soft)


def _initial(scenario: Scenario, params: Params, config: SimConfig) -> Carry:
    """The initial carry, with whether the vehicle starts in overlap with some obstacle (at row 0)."""
    carry = initial_carry(scenario, config)
    obstacles = obstacles_at(scenario, scenario.obstacles.position, jnp.zeros((), jnp.int32), config.dt)
    each, _, _ = _contact(scenario, obstacles, jnp.zeros((), jnp.int32), scenario.vehicle, params.vehicle.radius)
    return dataclasses.replace(carry, stats=dataclasses.replace(carry.stats, start_overlap=jnp.min(each) < 0.0))


_rollout_jit = jax.jit(rollout_unchecked, static_argnames=("config", "backprop"))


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
    scenarios, padded = pad_to_devices(scenarios, count, devices)
    return shard_leading(scenarios, devices), replicate(params, devices), padded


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
        episode = gather_rows(episode, count, 1 if parameter_axis else 0, devices)
    return episode
