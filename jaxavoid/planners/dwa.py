"""The dynamic window approach (Fox, Burgard and Thrun, "The dynamic window approach to collision avoidance",
IEEE Robotics & Automation Magazine 4(1), 1997), adapted to the kinematic bicycle model: a reference planner
(``SimConfig(method="dwa")``) that chooses the model's controls u = (a, ω) directly.

For one vehicle in state z_0 = (X, Y, φ, v, δ) and N obstacle rows, with (A, B) = ``config.dwa_samples``,
K = ``config.dwa_prediction_steps``, T = ``params.dwa.prediction_time`` and h = T / K:

1. **Window.** M = A·B samples on a static grid,

       a_j = a_max·g_A(j),   ω_k = Ω_max·g_B(k),   g_n = linspace(−1, 1, n) (g_1 = (0,)),

   accelerations major, steering rates minor and from left (+Ω_max) to right (−Ω_max). The bicycle model's
   inputs are (a, ω) themselves, bounded by eq 9 and by nothing that depends on the current ones, so the set
   reachable in one step, Fox et al.'s dynamic window, is the whole clipped control box |a| ≤ a_max, |ω| ≤ Ω_max.
   The dynamics' own bounds (0 ≤ v ≤ v_max, |δ| ≤ δ_max) act through the prediction.
2. **Prediction.** Fox et al. hold the velocities reached at the end of the next control interval constant over
   the prediction (circular arcs). The bicycle analogue: the steering angle reached in one control period Δt
   (``config.dt``, the period over which the loop applies the command), δ'_m = clip(δ + Δt·ω_m, ±δ_max), is held
   (constant curvature at each speed), and the acceleration a_m is held over the whole prediction, so braking
   samples come to a stop (Fox et al.'s admissible velocities). Then K Euler steps of
   :func:`jaxavoid.model.dynamics.bicycle_step` with step h and controls (a_m, 0) (eq 8, 9, 11), all M samples at once
   (``bicycle_step`` is elementwise, so the (M,) batch is a plain broadcast; the K steps are a ``lax.scan``):
   z_{m,k+1} = z_{m,k} + h·f(z_{m,k}, (a_m, 0)), z_{m,0} = (X, Y, φ, v, δ'_m). Obstacles move at constant
   velocity over the same times (eq 10): q_i(t_k) = q_i + t_k·u_i, t_k = k·h.

   Holding the steering *rate* ω_m itself over T instead was tried and rejected: from δ = 0 any |ω| ≥ Ω_max/4
   (every nonzero sample of the default 9) saturates δ within T = 2.5 s, so every turning sample predicts a
   full-lock circle of several radians at road speed, and the closed loop could only brake or go straight
   (measured on 128 random roads at T = 2.5 s: 5 % success, 91 % timeouts; parked car: it stops and waits;
   with δ' held: 87 % success, 1 % collisions, the parked car passed).
3. **Collision check.** Only obstacles that are valid and sensed now (‖q_i − p‖ − r_i ≤ sensing range, as for
   the paper's planner) count. The clearance of sample m is the minimum, over the predicted path p_{m,1} …
   p_{m,K} and the sensed obstacles, of the centre distance minus r_i + r_v. Between two prediction steps the
   vehicle and each obstacle are taken to move linearly, so the relative offset e(s) = e_k + s·(e_{k+1} − e_k),
   s ∈ [0, 1], runs along a segment and its exact minimum norm is the point-segment distance from the origin:

       c_m = min_{i sensed} min_{k=1..K−1} min_{s∈[0,1]} ‖e_{m,i,k}(s)‖ − r_i − r_v        (‖e_{m,i,1}‖ if K = 1)

   This contains the clearance at every predicted step and also catches a fast vehicle passing *through* a
   small obstacle between two steps (at 15 m/s one step of h = 0.25 s is 3.75 m, more than a pedestrian's
   enlarged diameter). The current point p_{m,0} = p is left out: no control can change it, and a vehicle already
   within the margin of an obstacle that moves away should not be forced to brake; p_{m,1} does not depend on
   the control either (Euler), so an obstacle on top of the vehicle still refuses every sample. A sample
   *collides* when c_m < d_safe (``dwa.safety_margin``).
4. **Score.** For each sample that does not collide,

       G_m = −w_h·Δ(φ_{m,K}, φ_T) + w_c·min(c_m, c_cap) − w_v·|v_{m,K} − V_ref|,
       V_ref = clip(k_v·ρ·cos Δ(φ, φ_T), 0, v_max)

   (``heading_weight``, ``clearance_weight``, ``clearance_cap``, ``speed_weight``), Δ the smallest absolute angle
   (eq 20), φ_T the bearing of the sub-target from the vehicle *now*, ρ its distance and k_v
   ``tracking.speed_gain``. Two adaptations to the moving sub-target, both measured:

   - Fox et al. score the angle to the goal seen from the predicted pose; the sub-target is only ρ* ≈ 7 m ahead
     while a prediction reaches 20–40 m, so seen from the predicted end point it would mostly lie behind and
     reward turning round. The end heading is scored against the current bearing instead ("end facing the
     sub-target"), re-evaluated every step.
   - Fox et al.'s velocity term rewards speed itself. Toward a sub-target that moves at most at v_n = 12 m/s that
     makes the vehicle (v_max = 15 m/s) overtake it within 50 m, after which the sub-target lies behind and the
     vehicle drifts off the road (measured on a straight empty 150 m road). The speed term is therefore scored
     against eq 7's speed reference V_ref, the same one the paper's tracking law follows (10.4 m/s at cruise).

   Colliding samples score −inf; the best sample wins (``argmax``: among exact ties the first in sample order,
   i.e. the lowest acceleration and then the leftmost steering rate, like the paper planner's left bias).
5. **No free sample.** When every sample collides the planner brakes in a straight line: a = −a_max, ω = 0,
   ``has_candidate`` = False, and the reported direction is the sub-target bearing φ_T (the loop counts any
   braking step as avoiding whatever the direction).

The direction reported for the metrics is the bearing from p to the chosen sample's predicted end point p_{m,K}
(the current heading when that point coincides with p, at standstill).

Everything is branch-free with static shapes (M × K × N work per decision); distances and angles use the
double-where guards of :mod:`jaxavoid.core.geometry`, so values and gradients stay finite at zero speed and with an
obstacle on top of the vehicle. The choice itself is piecewise constant in the inputs (a hard argmax), so its
gradient is zero almost everywhere; the reported direction is differentiable through the chosen prediction.

**The relaxed decision** (``SimConfig(planner_mode="relaxed")``, for gradients only). The argmax over the
samples becomes the same soft argmin of the scores at ``dwa_temperature`` (colliding samples weighted by
σ((c_m − d_safe)/σ_c) instead of refused).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.geometry import angle_difference, offset_from_segment, safe_atan2, safe_hypot
from jaxavoid.model.dynamics import Control, VehicleState, bicycle_step, clip_control
from jaxavoid.model.obstacles import Obstacles, sensed_mask
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.path import tracking_law
from jaxavoid.model.road import signed_edge_distance
from jaxavoid.planners.base import CLEARANCE_CAP, Context, Decision, Planner, Situation, soft_argmin


def _unit_grid(count: int) -> np.ndarray:
    """``count`` values evenly spread over [−1, 1]; the single value 0 for ``count`` = 1."""
    return np.linspace(-1.0, 1.0, count) if count > 1 else np.zeros(1)


def sample_controls(params: Params, config: SimConfig, dtype=jnp.float32) -> Control:
    """The window (step 1): a Control of (M,) arrays, M = A·B, accelerations major, steering rates from
    +Ω_max (left) down to −Ω_max (right) minor."""
    count_accel, count_steer = config.dwa_samples
    accel = jnp.asarray(_unit_grid(count_accel), dtype) * params.vehicle.max_accel
    steer_rate = jnp.asarray(_unit_grid(count_steer)[::-1], dtype) * params.vehicle.max_steer_rate
    return Control(accel=jnp.repeat(accel, count_steer), steer_rate=jnp.tile(steer_rate, count_accel))


def predict(state: VehicleState, controls: Control, params: Params, config: SimConfig):
    """Step 2: the steering angle each sample reaches in one control period, δ' = clip(δ + Δt·ω, ±δ_max), then K
    Euler steps of h = T/K of :func:`bicycle_step` with (a, 0): acceleration held, steering angle held.

    Returns (xs, ys, end): xs, ys (K, M) the predicted positions p_{m,1} … p_{m,K}, and ``end`` the VehicleState of
    (M,) arrays after K steps.
    """
    vehicle = params.vehicle
    step = params.dwa.prediction_time / config.dwa_prediction_steps
    batch = jnp.shape(controls.accel)
    start = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, batch), state)
    steer = jnp.clip(start.steer + config.dt * controls.steer_rate, -vehicle.max_steer, vehicle.max_steer)
    start = VehicleState(x=start.x, y=start.y, heading=start.heading, speed=start.speed, steer=steer)
    held = Control(accel=controls.accel, steer_rate=jnp.zeros_like(controls.steer_rate))

    def body(current, _):
        new = bicycle_step(current, held, vehicle, step)
        return new, (new.x, new.y)

    end, (xs, ys) = jax.lax.scan(body, start, None, length=config.dwa_prediction_steps)
    return xs, ys, end


def _segment_norm(x0, y0, x1, y1):
    """min over s ∈ [0, 1] of ‖(x0, y0) + s·((x1, y1) − (x0, y0))‖, elementwise: the origin's distance to that
    segment (a zero-length segment is a point)."""
    return safe_hypot(*offset_from_segment(-x0, -y0, x1 - x0, y1 - y0))


def predicted_clearance(xs, ys, state: VehicleState, obstacles: Obstacles, params: Params, config: SimConfig):
    """Step 3: c_m of each sample (M,), +inf when no obstacle is sensed.

    xs, ys (K, M) from :func:`predict`. Obstacle i is at q_i + t_k·u_i at step k (t_k = k·h, k = 1..K); the relative
    offsets e = q_i(t_k) − p_{m,k} have shape (K, M, N), and consecutive ones bound a segment whose minimum norm is
    taken exactly.
    """
    steps = config.dwa_prediction_steps
    step = params.dwa.prediction_time / steps
    times = step * jnp.arange(1, steps + 1, dtype=xs.dtype)  # (K,)
    obstacle_x = obstacles.position[None, :, 0] + times[:, None] * obstacles.velocity[None, :, 0]  # (K, N)
    obstacle_y = obstacles.position[None, :, 1] + times[:, None] * obstacles.velocity[None, :, 1]
    ex = obstacle_x[:, None, :] - xs[:, :, None]  # (K, M, N)
    ey = obstacle_y[:, None, :] - ys[:, :, None]
    if steps > 1:
        distance = jnp.min(_segment_norm(ex[:-1], ey[:-1], ex[1:], ey[1:]), axis=0)  # (M, N)
    else:
        distance = safe_hypot(ex[0], ey[0])
    sensed = sensed_mask(obstacles, jnp.stack([state.x, state.y]), params.planner.sensing_range)  # (N,)
    clearance = jnp.where(sensed[None, :], distance - obstacles.radius[None, :] - params.vehicle.radius, jnp.inf)
    return jnp.min(clearance, axis=-1)


class UnobstructedChoice(NamedTuple):
    """The sample DWA would choose with no obstacle in view: its end-point direction (rad) and acceleration."""

    direction: Any
    accel: Any


def reference_speed(state: VehicleState, target, target_direction, params: Params):
    """V_ref = clip(k_v·ρ·cos Δ(φ, φ_T), 0, v_max), eq 7's speed reference toward the sub-target."""
    rho = safe_hypot(target[0] - state.x, target[1] - state.y)
    v_ref, _ = tracking_law(target_direction, state.heading, rho, 0.0, True, params.tracking, params.vehicle.max_speed)
    return v_ref


def sample_score(end: VehicleState, clearance, target_direction, v_ref, dwa):
    """Step 4's score of each sample, before colliding ones are refused:
    G_m = −w_h·Δ(φ_{m,K}, φ_T) + w_c·min(c_m, c_cap) − w_v·|v_{m,K} − V_ref| (``end``: the predicted end states)."""
    return (-dwa.heading_weight * angle_difference(end.heading, target_direction)
            + dwa.clearance_weight * jnp.minimum(clearance, dwa.clearance_cap)
            - dwa.speed_weight * jnp.abs(end.speed - v_ref))


def predicted_edge_clearance(xs, ys, edges, params: Params):
    """(M,): the smallest edge clearance (signed edge distance minus r_v,
    :func:`jaxavoid.model.road.signed_edge_distance`) over each sample's predicted points (xs, ys (K, M));
    +inf without edges. Below 0 the sample's prediction leaves the road."""
    if edges is None:
        return jnp.full(xs.shape[1:], jnp.inf, xs.dtype)
    distance = jax.vmap(jax.vmap(lambda x, y: signed_edge_distance(edges, jnp.stack([x, y]))))(xs, ys)
    return jnp.min(distance, axis=0) - params.vehicle.radius


def dwa_scores(state: VehicleState, obstacles: Obstacles, target, target_direction, params: Params,
               config: SimConfig, edges=None):
    """Steps 1–4 for every sample: (controls, score, clearance, collides, end_x, end_y, unobstructed_score,
    edge_clearance), all (M,) (controls a Control of (M,)). ``score`` is −inf for colliding samples;
    ``unobstructed_score`` is the score with no obstacle in view (every sample free, clearance at its cap).

    With road edges a sample whose prediction leaves the road is refused too, but only while some sample stays on
    it: when none does (the car already heading off the road faster than any sample can turn back within the
    prediction), refusing them all would brake in a straight line, off the road; :func:`dwa_control` then turns
    toward the sample that stays on the road longest (the largest ``edge_clearance``) while braking."""
    dtype = jnp.result_type(state.x)
    dwa = params.dwa
    controls = sample_controls(params, config, dtype)
    xs, ys, end = predict(state, controls, params, config)
    clearance = predicted_clearance(xs, ys, state, obstacles, params, config)
    edge_clearance = predicted_edge_clearance(xs, ys, edges, params)
    stays = edge_clearance >= 0.0
    collides = (clearance < dwa.safety_margin) | (~stays & jnp.any(stays))
    v_ref = reference_speed(state, target, target_direction, params)
    score = jnp.where(collides, -jnp.inf, sample_score(end, clearance, target_direction, v_ref, dwa))
    unobstructed_score = sample_score(end, dwa.clearance_cap, target_direction, v_ref, dwa)
    return controls, score, clearance, collides, end.x, end.y, unobstructed_score, edge_clearance


def dwa_control(state: VehicleState, obstacles: Obstacles, target, target_direction, params: Params,
                config: SimConfig, edges=None):
    """One DWA decision (see the module docstring) for one vehicle.

    Args:
        state: VehicleState of scalars. obstacles: N rows (padding rows change nothing). target: (2,) the
            sub-target point (its distance ρ sets V_ref); ``target_direction``: its bearing φ_T, world rad.
        params: the full Params (``dwa``, ``vehicle``, ``planner.sensing_range``). config: static SimConfig
            (``dwa_samples``, ``dwa_prediction_steps``).

    Returns:
        (control, direction, has_candidate, unobstructed): the Control (a, ω) to apply now, the world bearing from
        the vehicle to the chosen sample's predicted end point, False when every sample collides (then a = −a_max,
        ω = 0 and direction = ``target_direction``), and the :class:`UnobstructedChoice` of the sample DWA would
        choose with no obstacle in view (the reference of the loop's *avoiding* test).
    """
    controls, score, _, collides, end_x, end_y, unobstructed_score, edge_clearance = dwa_scores(
        state, obstacles, target, target_direction, params, config, edges)
    best = jnp.argmax(score)
    has_candidate = jnp.any(~collides)
    direction = safe_atan2(end_y[best] - state.y, end_x[best] - state.x, fallback=state.heading)
    free = jnp.argmax(unobstructed_score)
    unobstructed = UnobstructedChoice(
        direction=safe_atan2(end_y[free] - state.y, end_x[free] - state.x, fallback=state.heading),
        accel=controls.accel[free])
    brake = -params.vehicle.max_accel * jnp.ones_like(controls.accel[best])
    control = Control(
        accel=jnp.where(has_candidate, controls.accel[best], brake),
        steer_rate=jnp.where(has_candidate, controls.steer_rate[best], _off_road_turn(controls, edge_clearance)),
    )
    direction = jnp.where(has_candidate, direction, target_direction)
    return control, direction, has_candidate, unobstructed


def _off_road_turn(controls: Control, edge_clearance):
    """The steering rate of the braking fallback: 0 (straight), unless every sample leaves the road, then that of
    the sample that stays on it longest."""
    return jnp.where(jnp.any(edge_clearance >= 0.0), 0.0, controls.steer_rate[jnp.argmax(edge_clearance)])


def soft_dwa(state: VehicleState, obstacles: Obstacles, target, target_direction, params: Params,
              config: SimConfig, edges=None):
    """DWA with a soft argmax over the samples (:func:`soft_argmin` of −score, the score of
    :func:`dwa_scores`; a sample exists with weight σ((c_m − d_safe)/σ_c) instead of being
    refused). Returns (control, direction, feasible weight): the probability-weighted control, blended toward
    braking by the chance that every sample collides, and the bearing of the weighted end point."""
    dtype = jnp.result_type(state.x)
    dwa, relax = params.dwa, params.relaxation
    controls = sample_controls(params, config, dtype)
    xs, ys, end = predict(state, controls, params, config)
    clearance = jnp.minimum(predicted_clearance(xs, ys, state, obstacles, params, config), CLEARANCE_CAP)
    v_ref = reference_speed(state, target, target_direction, params)
    score = sample_score(end, clearance, target_direction, v_ref, dwa)  # colliding samples are down-weighted below
    edge_clearance = jnp.minimum(predicted_edge_clearance(xs, ys, edges, params), CLEARANCE_CAP)
    safe = jnp.minimum(clearance - dwa.safety_margin, edge_clearance) / relax.clearance_softness
    probability = soft_argmin(-score, jax.nn.sigmoid(safe), relax.dwa_temperature)
    feasible = 1.0 - jnp.exp(jnp.sum(jax.nn.log_sigmoid(-safe)))
    brake = -params.vehicle.max_accel
    control = Control(accel=feasible * jnp.sum(probability * controls.accel) + (1.0 - feasible) * brake,
                      steer_rate=feasible * jnp.sum(probability * controls.steer_rate))
    end_x, end_y = jnp.sum(probability * end.x), jnp.sum(probability * end.y)
    direction = safe_atan2(end_y - state.y, end_x - state.x, fallback=state.heading)
    return control, direction, feasible


def hard_decision(situation: Situation, own, params: Params, context: Context, config: SimConfig) -> Decision:
    """One DWA decision (:func:`dwa_control`); ``own`` is ``params.dwa``. It deviates when its end-point
    direction is more than ``config.avoid_tolerance`` from the unobstructed choice's, or its acceleration differs."""
    control, direction, has_candidate, unobstructed = dwa_control(situation.state, situation.obstacles,
                                                                  situation.target, situation.target_direction,
                                                                  params, config, context.edges)
    deviates = (angle_difference(direction, unobstructed.direction) > config.avoid_tolerance) | (
        control.accel != unobstructed.accel)
    return Decision(control=clip_control(control, params.vehicle), direction=direction, has_candidate=has_candidate,
                    deviates=deviates)


def relaxed_decision(situation: Situation, own, params: Params, context: Context, config: SimConfig) -> Decision:
    """The soft DWA (:func:`soft_dwa`): has_candidate is the feasible weight > ½, and deviates compares the
    direction with φ_T (a diagnostic)."""
    control, direction, feasible = soft_dwa(situation.state, situation.obstacles, situation.target,
                                            situation.target_direction, params, config, context.edges)
    deviates = angle_difference(direction, situation.target_direction) > config.avoid_tolerance
    return Decision(control=clip_control(control, params.vehicle), direction=direction, has_candidate=feasible > 0.5,
                    deviates=deviates)


PLANNER = Planner(name="dwa", description="DWA", parameters=lambda params: params.dwa, hard=hard_decision,
                  relaxed=relaxed_decision)
