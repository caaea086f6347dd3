"""The relaxed, differentiable closed loop: one planner, two modes.

The hard loop (``SimConfig(planner_mode="hard")``, the default) is the truth every evaluation is judged by; its
decisions (argmin over candidates, θ_min/θ_mid thresholds, collision and goal tests, termination) are piecewise
constant in the parameters, so their gradients are zero almost everywhere. ``planner_mode="relaxed"`` replaces each
hard decision by a smooth one whose width is a traced temperature of :class:`~jaxavoid.params.RelaxationParams`
(``params.relaxation``); as every temperature goes to 0 the relaxed loop tends to the hard one.
``planner_mode="straight_through"`` keeps the hard forward pass exactly and differentiates the relaxed one:
x_st = x_hard + x_soft − stop_gradient(x_soft).

**Planner (eq 18–20).** The free gaps (θ_r, θ_l) are the hard planner's own (:func:`jaxavoid.sectors.free_gaps`,
exact and smooth in the obstacle positions). With w = ``threshold_width`` and σ the logistic function, a gap of
width θ = θ_l − θ_r > 0 is

    free f = σ((θ − θ_min)/w),   wide ω = f·σ((θ − θ_mid)/w),   narrow ν = f − ω                  (eq 18–19)

and the sub-target direction t is free with weight 1 − Π_k (1 − f_k·σ((t − θ_r,k)/w)·σ((θ_l,k − t)/w)).
The paper's "nearest sector on each side" becomes a soft *first free gap*: on the left side (gaps reaching past
t, ordered by their distance d_k = max(θ_r,k − t, 0)) gap k is selected with weight f_k·Π_{j: d_j < d_k}(1 − f_j),
the same on the right, and s_k = max(left, right); ``candidates="all"`` selects every gap (s_k = 1). Candidate
c (midline with weight ν·s, boundaries with ω·s, the target with its free weight) has validity v_c ∈ [0, 1] and
the eq 20 cost C_c; the choice is the soft argmin over candidates (:func:`soft_argmin`: a missing candidate pays a
penalty Λ larger than any cost difference), averaged as unit vectors (never as angles, which wrap):

    p_c ∝ exp(−(C_c + Λ·(1 − v_c))/τ),   m = Σ_c p_c (cos c, sin c),   τ = ``cost_temperature``
    h = 1 − Π_c (1 − v_c)                                     (soft "has a candidate")
    φ_s = θ + atan2(h·m + (1 − h)·(cos φ⁻, sin φ⁻))             (φ⁻ = φ_{s−1} − θ: no candidate keeps it)

and the speed reference is V_ref·h (the hard planner brakes, V_ref = 0, without a candidate). DWA's argmax over
its samples becomes the same soft argmin of the scores at ``dwa_temperature`` (colliding samples weighted by
σ((c_m − d_safe)/σ_c) instead of refused); APF is smooth already and plans the same in every mode.

**Reward and termination (eq 12–17).** With σ_c = ``clearance_softness`` and σ_g = ``goal_softness``, per step

    p_coll = σ(−c/σ_c),   p_risk = σ((m_c − c)/σ_c)        (c the clearance after the step, m_c eq 14's margin)
    p_goal = 1 − (1 − σ((r_g − ‖g − segment‖)/σ_g))·(1 − σ(−a/σ_g)·σ(a'/σ_g)·σ((h_f − lateral)/σ_g))

(the swept-segment goal test and the finish-line crossing a < 0 ≤ a'), and the soft reward
r̃ = r^g·p_goal + r^c·p_risk + (1 − p_goal)·(r^t + η·Δd + β·|Δ∠|·σ((|Δ∠| − threshold)/w)).

*Soft termination (decision).* The hard loop freezes a finished episode with ``where(active, new, old)``: the
select itself passes gradients, but the moment of the freeze is a step function of the parameters, so nothing
in the gradient says that avoiding a collision would have let the episode run on, or that reaching the goal one
step earlier saves the time terms. In relaxed mode the physical state is never frozen; instead a survival weight

    A_0 = 1,   A_{n+1} = A_n·(1 − p_goal,n)·(1 − p_coll,n)

multiplies every accumulated quantity (r̃, path length, time, …): a smooth "probability the episode is still
running". With hard indicators A_n is exactly the hard loop's ``active``, and the sums equal the hard masked sums
(the state that runs on after the end is weighted by 0). The hard metrics of a relaxed rollout stay frozen at
the first hard end; they describe the relaxed trajectory, not the hard planner. In straight-through mode the
forward pass is the hard rollout, so the state and the surrogates freeze at the hard end as usual.

**Surrogates** (:class:`SoftStats`, accumulated inside the scan, O(1) memory in the horizon): the soft return,
the expected collision and success, the expected time to goal with a failure counted as the whole horizon
T = H·Δt (Σ_n A_n·Δt + Σ_n A_n·p_coll,n·(H − n − 1)·Δt), the weighted path length, a soft minimum clearance
−σ_c·log Σ_n A_n·e^(−c_n/σ_c), and soft steering reversals ½·Σ_n A_n·|s_n − s_{n−1}| with
s = tanh(δ/deadband) (a sign change of δ outside the deadband counts ≈ 1, as in the hard metric).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid._pytree import pytree_dataclass
from jaxavoid.dwa import dwa_control, predict, predicted_clearance, reference_speed, sample_controls, sample_score
from jaxavoid.dynamics import Control, VehicleState, clip_control, low_level_control
from jaxavoid.geometry import angle_difference, point_segment_distance, safe_atan2, safe_norm, wrap_angle
from jaxavoid.obstacles import Obstacles
from jaxavoid.params import Params, SimConfig
from jaxavoid.path import tracking_law
from jaxavoid.reward import goal_angle
from jaxavoid.sectors import analyse_sectors, blocked_intervals, candidate_cost, free_gaps

# Clearances are capped here (m) before entering a sigmoid or an exponential: +inf means "no obstacle", and an
# inf inside exp/sigmoid would give 0·inf = NaN in the backward pass.
CLEARANCE_CAP = 1e3
# The survival weight is floored here before its logarithm enters the soft minimum clearance, so that a finished
# episode (A = 0) adds a finite, negligible term with a zero gradient.
_TINY_WEIGHT = 1e-30


def _product(factors, axis=None):
    """Π of ``factors`` in [0, 1] along ``axis`` as exp(Σ log max(x, 10⁻³⁰)): the same value (a product with a
    zero factor comes out ≤ 10⁻³⁰), but XLA's CPU gradient of a product reduction (the all-but-one products) made
    value_and_grad of the relaxed loop about 35 % slower (measured on 256 roads: 2.27 s against 1.65 s)."""
    return jnp.exp(jnp.sum(jnp.log(jnp.maximum(factors, _TINY_WEIGHT)), axis=axis))


def through(soft):
    """``soft − stop_gradient(soft)``: exactly 0 in the forward pass, the gradient of ``soft`` in the backward one.
    Added to a hard value it gives the straight-through estimator."""
    return soft - jax.lax.stop_gradient(soft)


@pytree_dataclass
class SoftChoice:
    """The relaxed planner's decision for one vehicle (see the module docstring).

    Attributes:
        direction: world angle φ_s of the softmin choice (φ_{s−1} blended in when no candidate is likely).
        has_weight: h ∈ [0, 1], the soft "some candidate exists".
        candidate_angle, candidate_weight, probability: (3G + 1,) angles (vehicle frame), validities v_c and
            softmin probabilities p_c, in the hard planner's candidate order.
    """

    direction: Any
    has_weight: Any
    candidate_angle: Any
    candidate_weight: Any
    probability: Any


def soft_argmin(cost, weight, temperature):
    """Soft argmin over K candidates of ``cost`` (K,) that exist with weights ``weight`` (K,) in [0, 1]:

        p_c ∝ exp(−(C_c + Λ·(1 − v_c))/τ),    Λ = max C − min C + 1

    A candidate of validity v pays Λ·(1 − v) in cost units: with v ∈ {0, 1} every missing candidate costs more
    than every existing one, so as τ → 0 this is the hard argmin among the existing candidates (exact ties
    share), and it is smooth in the costs and the weights. The textbook p_c ∝ v_c·exp(−C_c/τ) is not: a barely
    existing candidate (v = e⁻⁵) that is much cheaper (ΔC/τ = 40) wins it, and the relaxed vehicle drove into
    obstacles whose edge left the sub-target direction almost free (77 % collisions on 256 random roads). The
    pairwise form v_c·Π_{j≠c}(1 − v_j·σ((C_c − C_j)/τ)) also converges but is O(K²): it tripled the relaxed
    step's cost (measured). Returns p (K,).
    """
    penalty = jnp.max(cost) - jnp.min(cost) + 1.0
    return jax.nn.softmax(-(cost + penalty * (1.0 - weight)) / temperature)


def _unshadowed(free, distance):
    """Weight that no free gap lies closer than gap k in order of ``distance`` (+inf: gap k is not on this side):
    Π_{j: d_j < d_k}(1 − f_j), so that f_k times it is the weight of "gap k is the first free gap". Equal
    distances do not shadow each other (the hard rule selects both)."""
    on_side = jnp.isfinite(distance)
    closer = on_side[None, :] & (distance[None, :] < distance[:, None])  # [k, j]: j is closer than k
    shadow = _product(jnp.where(closer, 1.0 - free[None, :], 1.0), axis=1)
    return jnp.where(on_side, shadow, 0.0)


def soft_sector_choice(position, heading, speed, obstacles: Obstacles, target_direction, previous_direction,
                       params: Params, *, candidates: str = "nearest") -> SoftChoice:
    """The relaxed eq 18–20 for one vehicle; arguments as :func:`jaxavoid.sectors.analyse_sectors`."""
    planner, relax = params.planner, params.relaxation
    right, left = free_gaps(blocked_intervals(position, heading, speed, obstacles, params), 0.5 * planner.fov,
                            unroll=False)
    width = left - right
    exists = width > 0.0  # empty slots (width 0) are no gaps at all, whatever the temperature
    sharpness = 1.0 / relax.threshold_width
    free = jnp.where(exists, jax.nn.sigmoid((width - planner.theta_min) * sharpness), 0.0)
    wide = free * jax.nn.sigmoid((width - planner.theta_mid) * sharpness)
    narrow = free - wide

    target = wrap_angle(target_direction - heading)
    inside = jax.nn.sigmoid((target - right) * sharpness) * jax.nn.sigmoid((left - target) * sharpness)
    target_free = 1.0 - _product(1.0 - free * inside)
    if candidates == "all":
        selected = jnp.ones_like(free)
    elif candidates == "nearest":
        left_distance = jnp.where(exists & (left >= target), jnp.maximum(right - target, 0.0), jnp.inf)
        right_distance = jnp.where(exists & (right <= target), jnp.maximum(target - left, 0.0), jnp.inf)
        selected = jnp.maximum(_unshadowed(free, left_distance), _unshadowed(free, right_distance))
    else:
        raise ValueError(f"candidates must be 'nearest' or 'all', got {candidates!r}")

    angle = jnp.concatenate([0.5 * (right + left), right, left, target[None]])
    weight = jnp.concatenate([narrow * selected, wide * selected, wide * selected, target_free[None]])
    previous = wrap_angle(previous_direction - heading)
    cost = candidate_cost(angle, target, previous, planner)
    probability = soft_argmin(cost, weight, relax.cost_temperature)
    has_weight = 1.0 - _product(1.0 - weight)
    mean_x = has_weight * jnp.sum(probability * jnp.cos(angle)) + (1.0 - has_weight) * jnp.cos(previous)
    mean_y = has_weight * jnp.sum(probability * jnp.sin(angle)) + (1.0 - has_weight) * jnp.sin(previous)
    relative = safe_atan2(mean_y, mean_x, fallback=previous)
    return SoftChoice(direction=wrap_angle(heading + relative), has_weight=has_weight, candidate_angle=angle,
                      candidate_weight=weight, probability=probability)


def _soft_dwa(state: VehicleState, obstacles: Obstacles, target, target_direction, params: Params,
              config: SimConfig):
    """DWA with a soft argmax over the samples (:func:`soft_argmin` of −score, the score of
    :func:`jaxavoid.dwa.dwa_scores`; a sample exists with weight σ((c_m − d_safe)/σ_c) instead of being
    refused). Returns (control, direction, feasible weight): the probability-weighted control, blended toward
    braking by the chance that every sample collides, and the bearing of the weighted end point."""
    dtype = jnp.result_type(state.x)
    dwa, relax = params.dwa, params.relaxation
    controls = sample_controls(params, config, dtype)
    xs, ys, end = predict(state, controls, params, config)
    clearance = jnp.minimum(predicted_clearance(xs, ys, state, obstacles, params, config), CLEARANCE_CAP)
    v_ref = reference_speed(state, target, target_direction, params)
    score = sample_score(end, clearance, target_direction, v_ref, dwa)  # colliding samples are down-weighted below
    safe = (clearance - dwa.safety_margin) / relax.clearance_softness
    probability = soft_argmin(-score, jax.nn.sigmoid(safe), relax.dwa_temperature)
    feasible = 1.0 - jnp.exp(jnp.sum(jax.nn.log_sigmoid(-safe)))
    brake = -params.vehicle.max_accel
    control = Control(accel=feasible * jnp.sum(probability * controls.accel) + (1.0 - feasible) * brake,
                      steer_rate=feasible * jnp.sum(probability * controls.steer_rate))
    end_x, end_y = jnp.sum(probability * end.x), jnp.sum(probability * end.y)
    direction = safe_atan2(end_y - state.y, end_x - state.x, fallback=state.heading)
    return control, direction, feasible


def relaxed_plan(state: VehicleState, obstacles: Obstacles, target, rho, target_direction, target_rate,
                 previous_direction, params: Params, config: SimConfig):
    """:func:`jaxavoid.loop.plan` for ``planner_mode`` "relaxed" or "straight_through" (methods "paper" and
    "dwa"; APF plans the same in every mode). Same arguments and returns: (clipped control, direction φ_s,
    has_candidate, deviates), the last two bools for the metrics only.

    Relaxed: the soft argmin direction, V_ref·h; has_candidate is h > ½, and deviates compares φ_s with the
    sub-target direction (for DWA too: a diagnostic, the relaxed metrics judge nothing). Straight-through: every
    returned value equals the hard planner's exactly, and carries the relaxed planner's gradient.
    """
    vehicle, tracking = params.vehicle, params.tracking
    straight_through = config.planner_mode == "straight_through"
    if config.method == "dwa":
        soft_control, soft_direction, feasible = _soft_dwa(state, obstacles, target, target_direction, params,
                                                           config)
        if not straight_through:
            deviates = angle_difference(soft_direction, target_direction) > config.avoid_tolerance
            return clip_control(soft_control, vehicle), soft_direction, feasible > 0.5, deviates
        control, direction, has_candidate, unobstructed = dwa_control(state, obstacles, target, target_direction,
                                                                      params, config)
        deviates = (angle_difference(direction, unobstructed.direction) > config.avoid_tolerance) | (
            control.accel != unobstructed.accel)
        soft_control = clip_control(soft_control, vehicle)
        control = Control(accel=control.accel + through(soft_control.accel),
                          steer_rate=control.steer_rate + through(soft_control.steer_rate))
        return clip_control(control, vehicle), direction + through(wrap_angle(soft_direction - direction)), \
            has_candidate, deviates

    position = state.position
    soft = soft_sector_choice(position, state.heading, state.speed, obstacles, target_direction, previous_direction,
                              params, candidates=config.candidates)
    if straight_through:
        hard = analyse_sectors(position, state.heading, state.speed, obstacles, target_direction, previous_direction,
                               params, candidates=config.candidates)
        direction = hard.direction + through(wrap_angle(soft.direction - hard.direction))
        has_candidate = hard.has_candidate
    else:
        direction, has_candidate = soft.direction, soft.has_weight > 0.5
    v_ref, omega_ref = tracking_law(direction, state.heading, rho, target_rate, True, tracking, vehicle.max_speed)
    soft_v_ref = v_ref * soft.has_weight
    if straight_through:
        v_ref = jnp.where(has_candidate, v_ref, 0.0) + through(soft_v_ref)
    else:
        v_ref = soft_v_ref
    control = low_level_control(state, v_ref, omega_ref, vehicle, tracking)
    deviates = angle_difference(direction, target_direction) > config.avoid_tolerance
    return clip_control(control, vehicle), direction, has_candidate, deviates


# ------------------------------------------------------------------------------------------ reward and surrogates


@pytree_dataclass
class SoftStats:
    """Smooth surrogates of one episode, accumulated in the scan (module docstring); scalars per episode.

    Attributes:
        alive: A_H, the survival weight after the last step (≈ timeout).
        episode_return: Σ A_n·r̃_n, the soft eq 12 return.
        collision: Σ A_n·p_coll,n, the expected collision.  success: Σ A_n·p_goal,n·(1 − p_coll,n).
        time: s, expected time to goal, a failure counted as the whole horizon.
        path_length: m, Σ A_n·‖p_{n+1} − p_n‖.
        clearance_logsumexp: log Σ_n A_n·e^(−c_n/σ_c); the soft minimum clearance is −σ_c times it.
        steering_reversals: ½·Σ A_n·|s_n − s_{n−1}|, s = tanh(δ/deadband).
        steer_side: s of the last step.  step: the step index n.
    """

    alive: Any
    episode_return: Any
    collision: Any
    success: Any
    time: Any
    path_length: Any
    clearance_logsumexp: Any
    steering_reversals: Any
    steer_side: Any
    step: Any


def initial_soft_stats(scenario) -> SoftStats:
    """Zero sums and A_0 = 1, in the scenario's float type."""
    dtype = jnp.result_type(scenario.vehicle.x)
    zero = jnp.zeros((), dtype)
    return SoftStats(alive=jnp.ones((), dtype), episode_return=zero, collision=zero, success=zero, time=zero,
                     path_length=zero, clearance_logsumexp=jnp.full((), -jnp.inf, dtype), steering_reversals=zero,
                     steer_side=zero, step=jnp.zeros((), jnp.int32))


def soft_goal(prev_position, position, goal, goal_direction, reward_params, softness):
    """p_goal: the smooth eq 13 test on the swept segment, or-ed with the smooth finish-line crossing."""
    near = jax.nn.sigmoid((reward_params.goal_radius - point_segment_distance(goal, prev_position, position))
                          / softness)
    before = jnp.dot(prev_position - goal, goal_direction)
    after = jnp.dot(position - goal, goal_direction)
    denominator = before - after
    apart = jnp.abs(denominator) > 1e-9
    fraction = jnp.clip(before / jnp.where(apart, denominator, 1.0), 0.0, 1.0)
    point = prev_position + fraction * (position - prev_position) - goal
    lateral = jnp.abs(point[0] * goal_direction[1] - point[1] * goal_direction[0])
    crossed = (jax.nn.sigmoid(-before / softness) * jax.nn.sigmoid(after / softness)
               * jax.nn.sigmoid((reward_params.finish_half_width - lateral) / softness))
    return 1.0 - (1.0 - near) * (1.0 - crossed)


def _smooth_abs(x, epsilon=1e-3):
    return jnp.sqrt(x * x + epsilon * epsilon) - epsilon


def soft_step(soft: SoftStats, prev_position, position, prev_heading, heading, new_steer, goal, goal_direction,
              clearance, params: Params, config: SimConfig) -> SoftStats:
    """One step's update of :class:`SoftStats` (the soft eq 12–17 reward and termination, module docstring).
    ``clearance`` is the minimum surface distance after the step (+inf without obstacles)."""
    reward, relax = params.reward, params.relaxation
    dtype = soft.alive.dtype
    clearance = jnp.minimum(clearance, CLEARANCE_CAP)
    p_goal = soft_goal(prev_position, position, goal, goal_direction, reward, relax.goal_softness)
    p_collision = jax.nn.sigmoid(-clearance / relax.clearance_softness)
    p_risk = jax.nn.sigmoid((reward.collision_margin - clearance) / relax.clearance_softness)
    distance_change = safe_norm(position - goal) - safe_norm(prev_position - goal)
    angle_change = jnp.abs(wrap_angle(goal_angle(position, heading, goal) - goal_angle(prev_position, prev_heading,
                                                                                         goal)))
    over_threshold = jax.nn.sigmoid((angle_change - reward.angle_threshold) / relax.threshold_width)
    running = reward.r_time + reward.eta * distance_change + reward.beta * angle_change * over_threshold
    step_reward = reward.r_goal * p_goal + reward.r_collision * p_risk + (1.0 - p_goal) * running
    alive = soft.alive
    remaining = (config.horizon - soft.step - 1).astype(dtype) * config.dt
    side = jnp.tanh(new_steer / jnp.maximum(config.reversal_deadband, 1e-6))
    reversal = jnp.where(soft.step > 0, 0.5 * _smooth_abs(side - soft.steer_side), 0.0)
    return SoftStats(
        alive=alive * (1.0 - p_goal) * (1.0 - p_collision),
        episode_return=soft.episode_return + alive * step_reward,
        collision=soft.collision + alive * p_collision,
        success=soft.success + alive * p_goal * (1.0 - p_collision),
        time=soft.time + alive * (config.dt + p_collision * remaining),
        path_length=soft.path_length + alive * safe_norm(position - prev_position),
        clearance_logsumexp=jnp.logaddexp(soft.clearance_logsumexp,
                                          jnp.log(jnp.maximum(alive, _TINY_WEIGHT)) - clearance
                                          / relax.clearance_softness),
        steering_reversals=soft.steering_reversals + alive * reversal,
        steer_side=side, step=soft.step + 1,
    )
