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

       G_m = −w_h·Δ(φ_{m,K}, φ_T) + w_c·min(c_m, c_cap) − w_v·|v_{m,K} − V_ref| − w_s·|δ'_m|,
       V_ref = clip(k_v·ρ·cos Δ(φ, φ_T), 0, v_max)

   (``heading_weight``, ``clearance_weight``, ``clearance_cap``, ``speed_weight``, ``steer_effort_weight``), δ'_m
   the steering angle held over the prediction (step 2; the end state's δ_{m,K} = δ'_m), Δ the smallest absolute angle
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

   The clearance earns nothing beyond c_cap = 1 m (``clearance_cap``): with a larger cap DWA prefers, among the
   admissible samples, those that keep far from everything, and on a road that is the sample that brakes short of
   whatever blocks the lane. Chosen on ``random_road(key(0), 4096)``, defaults otherwise (success / collisions /
   off-road / timeouts): with edges, c_cap = 3 m 37.9 / 1.7 / 1.3 / 59.1 %, 1 m 49.7 / 2.9 / 1.2 / 46.2 %, 0.75 m
   50.8 / 2.8 / 1.2 / 45.2 %, 0.5 m (= d_safe: only the curve term of step 6 is left) 51.2 / 2.6 / 1.2 / 45.0 %;
   without edges 3 m 88.1 / 0.3 / 0 / 11.6 %, 1 m 91.4 / 1.2 / 0 / 7.4 %, 0.75 m 91.4 / 1.4 / 0 / 7.2 %, 0.5 m
   91.1 / 1.4 / 0 / 7.5 %. 1 m is the best without edges and keeps a clearance objective; held out, on
   ``random_road(key(1), 4096, road=True)``: 3 m 38.6 / 1.9 / 1.2 / 58.3 %, 1 m 52.6 / 3.1 / 1.0 / 43.3 %.

   The steering effort w_s·|δ'_m| (``steer_effort_weight``, 0.1 rad⁻¹) is an *addition*. Chosen on the same roads
   with edges: w_s = 0 49.7 / 2.9 / 1.2 / 46.2 %, 0.01 53.3 / 2.9 / 1.4 / 42.4 %, 0.05 53.3 / 2.9 / 1.3 / 42.4 %,
   0.1 53.3 / 2.9 / 1.3 / 42.5 %, 0.3 53.6 / 3.0 / 1.3 / 42.1 %, 1 52.8 / 2.8 / 1.3 / 43.1 %, 3 50.0 / 2.6 / 1.5 /
   45.9 %: flat from 0.01 to 0.3, so it acts mostly where the other terms tie; 0.1 is inside that plateau. Held
   out (key 1, edges): 0 52.6 / 3.1 / 1.0 / 43.3 %, 0.1 56.3 / 3.0 / 1.1 / 39.6 %; without edges (key 0) both
   91.4 / 1.2 / 0 / 7.4 %.

   The heading weight w_h = 0.5 rad⁻¹ (``heading_weight``; 1 before) was chosen on the same roads: w_h = 1
   53.3 / 2.9 / 1.3 / 42.5 %, 0.7 56.3 / 3.1 / 1.3 / 39.3 %, 0.5 58.8 / 2.7 / 1.3 / 37.2 % (4,096 roads with edges);
   on the first 1,024 of them 0.3 gives 60.0 / 2.5 / 2.6 / 34.9 %, past the road's 2 % off-road limit (0.5: 58.2 /
   2.7 / 2.0 / 37.1 %). A lighter heading term lets the clearance and speed terms pick the sample that keeps moving
   past a parked car instead of the one that faces the sub-target and brakes. Without edges (first 1,024 roads) 1:
   91.2 / 1.4 / 0 / 7.4 %, 0.5: 92.6 / 1.2 / 0 / 6.2 %; held out (``random_road(key(1), 1024)``): with edges 57.6 /
   3.0 / 1.3 / 38.1 → 62.7 / 3.4 / 1.0 / 32.9 %, without 92.4 / 1.1 / 0 / 6.5 → 94.1 / 0.7 / 0 / 5.2 %.

   On a road (edges given, step 6) the score also loses w_e·t^e_m (``edge_weight``), t^e_m the sample's predicted
   time off the road, and its heading term aims past a parked car in the way (:func:`pass_aim`). Colliding samples
   score −inf; the best wins (``argmax``: among exact ties the first in sample order, i.e. the lowest acceleration
   and then the leftmost steering rate, like the paper planner's left bias).
5. **No free sample.** When every sample collides the planner brakes in a straight line: a = −a_max, ω = 0,
   ``has_candidate`` = False, and the reported direction is the sub-target bearing φ_T (the loop counts any
   braking step as avoiding whatever the direction). On a road it follows the least bad sample instead
   (:func:`road_escape`): the one with the largest c_m among those that can still stop on the road, or, when none
   can, the one whose stopping window keeps the largest edge clearance. Braking straight on, a car that had
   swerved into the oncoming lane stopped there and was hit (on 256 random roads: 4.7 % collisions against 1.2 %).
6. **Road edges** (a scenario with edges; without them none of this runs, and the decisions are unchanged bit for
   bit). The edges are obstacles in Fox et al.'s sense: a velocity is admissible when the robot can stop before
   it reaches one. Braking at a held steering angle follows the same curve as any acceleration, so a sample is
   admissible when its predicted points within its stopping distance D_m = Δt·v + v'_m²/(2·a_max) +
   ``edge_stop_margin`` (v'_m = clip(v + Δt·a_m, 0, v_max)) stay on the road, c^e = e(p) − r_v ≥ 0
   (:func:`stopping_window`); others collide. The part of the prediction past D_m only enters the score, as
   t^e_m = h·(number of points from the first one off the road on). Refusing every sample whose whole 2.5 s
   prediction leaves the road, as first built, left on a curved road with an obstacle in the lane only the braking
   samples (a swerve at a held steering angle keeps turning and leaves the road after it has passed the obstacle):
   16.9 % success and 80.4 % timeouts on 4,096 random roads, the car stopped behind parked cars. With the stopping
   window: 23.0 % success, 1.6 % collisions, 0.9 % off the road, 74.5 % timeouts (``random_road(key(0), 4096,
   road=True)``, defaults). What still stops the car is the clearance term: a sample that brakes short of a parked
   car in its lane keeps the full c_cap, a swerve past it scores its smaller clearance, and braking wins.
   ``curve_share`` λ scores, on a road, the clearance of each sample's curve to the obstacles at rest instead
   (:func:`curve_blend`, Fox et al.'s dist): the parked car in the lane is then passed, but the 2.5 s prediction
   also takes the car into the oncoming lane ahead of oncoming traffic it cannot see coming in time (the same 4,096
   roads, λ = 1: 46.4 % success, 8.5 % collisions, 1.9 % off the road, 43.2 % timeouts). With step 7's gap
   acceptance λ = 1 is the default (below).
7. **Gap acceptance** (on a road, ``gap_acceptance`` g > 0). In its lane, when an oncoming car would not leave
   time to pass what blocks the lane (:func:`~jaxavoid.planners.road_rules.lane_view`, the paper planner's rule,
   judged with DWA's own d_safe and without its closed-road part),
   steps 5–6 see the lane line as the road's left edge (:func:`keeps_lane`): a swerve into the oncoming lane is
   refused like one off the road, and the car waits behind the parked car. On the first 1,024 roads of
   ``random_road(key(0), 4096, road=True)``: λ = 0, g = 0: 23.3 % success, 2.3 % collisions, 0.8 % off the
   road, 73.5 % timeouts; λ = 0, g = 1: 20.0 / 1.1 / 1.0 / 77.9; λ = 1, g = 1: 40.8 / 2.5 / 1.1 / 55.6 (the
   defaults, measured before the closed-road rule joined the lane rules; the figures since are in
   :func:`keeps_lane`). What still stops the car: stopped behind a parked car with the wheels turned to the right
   lock, every accelerating sample holds nearly that angle (one period changes δ by Δt·Ω_max = 0.05 rad) and its
   curve hits the car or leaves the road, so only the samples at rest are admissible, and among them the curve
   term prefers the steering rate that keeps the wheels turned away from the car.

The direction reported for the metrics is the bearing from p to the chosen sample's predicted end point p_{m,K}
(the current heading when that point coincides with p, at standstill).

Everything is branch-free with static shapes (M × K × N work per decision); distances and angles use the
double-where guards of :mod:`jaxavoid.core.geometry`, so values and gradients stay finite at zero speed and with an
obstacle on top of the vehicle. The choice itself is piecewise constant in the inputs (a hard argmax), so its
gradient is zero almost everywhere; the reported direction is differentiable through the chosen prediction.

**The relaxed decision** (``SimConfig(planner_mode="relaxed")``, for gradients only). The argmax over the
samples becomes the same soft argmin of the scores at ``dwa_temperature`` (colliding samples weighted by
σ((c_m − d_safe)/σ_c) instead of refused; on a road by σ(min(c_m − d_safe, c^e_window)/σ_c), and t^e_m counts
the points off the road with the products of σ(c^e/σ_c) in place of the indicators). Step 7 blends the edge terms
computed with the road's edges and with the lane's, (1 − k)·(road) + k·(lane), k = g times the soft gap
acceptance's weight (:func:`~jaxavoid.planners.road_rules.soft_restriction`), the window clearances capped first.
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
from jaxavoid.model.road import RoadEdges, road_heading, side_edge_distances, signed_edge_distance
from jaxavoid.planners.base import CLEARANCE_CAP, Context, Decision, Planner, Situation, soft_argmin
from jaxavoid.planners.road_rules import gap_walls, lane_view, restricted_edges, soft_restriction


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

    Returns (xs, ys, speeds, end): xs, ys, speeds (K, M) the predicted positions p_{m,1} … p_{m,K} and speeds
    v_{m,1} … v_{m,K}, and ``end`` the VehicleState of (M,) arrays after K steps.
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
        return new, (new.x, new.y, new.speed)

    end, (xs, ys, speeds) = jax.lax.scan(body, start, None, length=config.dwa_prediction_steps)
    return xs, ys, speeds, end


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


def sample_score(end: VehicleState, clearance, target_direction, v_ref, dwa, off_road_time=None):
    """Step 4's score of each sample, before colliding ones are refused:
    G_m = −w_h·Δ(φ_{m,K}, φ_T) + w_c·min(c_m, c_cap) − w_v·|v_{m,K} − V_ref| − w_s·|δ_{m,K}| (``end``: the predicted
    end states; δ_{m,K} = δ'_m = clip(δ + Δt·ω_m, ±δ_max), the steering angle reached in one period and held over the
    prediction, so w_s = ``steer_effort_weight`` charges the steering effort of the sample),
    minus w_e·t^e_m on a road (``off_road_time`` t^e_m (M,), the prediction time from the first point off the road
    on; None: no road)."""
    score = (-dwa.heading_weight * angle_difference(end.heading, target_direction)
             + dwa.clearance_weight * jnp.minimum(clearance, dwa.clearance_cap)
             - dwa.speed_weight * jnp.abs(end.speed - v_ref)
             - dwa.steer_effort_weight * jnp.abs(end.steer))
    if off_road_time is None:
        return score
    return score - dwa.edge_weight * off_road_time


def point_edge_clearance(xs, ys, edges, params: Params):
    """(K, M): the edge clearance (signed edge distance minus r_v, :func:`jaxavoid.model.road.signed_edge_distance`)
    of each predicted point (xs, ys (K, M)). Below 0 the disc there is over an edge."""
    distance = jax.vmap(jax.vmap(lambda x, y: signed_edge_distance(edges, jnp.stack([x, y]))))(xs, ys)
    return distance - params.vehicle.radius


def stopping_window(speeds, state: VehicleState, controls: Control, params: Params, config: SimConfig):
    """(K, M) bool: the predicted points within each sample's stopping distance, those with s_{m,k−1} ≤ D_m.

    s_{m,k} is the distance the prediction has covered at step k (s_{m,0} = 0, s_{m,k} = s_{m,k−1} + h·v_{m,k−1},
    v_{m,0} = v: the Euler steps); D_m = Δt·v + v'_m²/(2·a_max) + ``edge_stop_margin``, v'_m = clip(v + Δt·a_m, 0,
    v_max): one control period on the sample, then full braking. Braking at constant steering angle follows the
    same curve as any acceleration does, so a sample whose curve stays on the road for D_m can still be braked to
    a stop on it at the next decision (Fox et al.'s admissible velocities, v ≤ √(2·dist·a_brake), with the edge as
    the obstacle); point p_{m,k} is kept while the distance before it is within D_m, so that the first point at
    or past D_m is checked too."""
    vehicle = params.vehicle
    step = params.dwa.prediction_time / config.dwa_prediction_steps
    prior = jnp.concatenate([jnp.broadcast_to(state.speed, speeds.shape[1:])[None], speeds[:-1]])  # v_{m,k−1}
    before = step * (jnp.cumsum(prior, axis=0) - prior)  # s_{m,k−1}
    next_speed = jnp.clip(state.speed + config.dt * controls.accel, 0.0, vehicle.max_speed)
    reach = (config.dt * state.speed + next_speed * next_speed / (2.0 * vehicle.max_accel)
             + params.dwa.edge_stop_margin)
    return before <= reach[None, :]


def predicted_edge_clearance(xs, ys, speeds, state: VehicleState, controls: Control, edges, params: Params,
                             config: SimConfig, softness=None):
    """(window, off_time), each (M,): the smallest edge clearance over each sample's points within its stopping
    distance (:func:`stopping_window`), +inf without edges, and the prediction time from its first point off the
    road on, t^e_m = h·(K − Σ_k Π_{j≤k} [c^e_{m,j} ≥ 0]) (h times the points from the first one off the road on),
    0 without edges. A sample whose window clearance is below 0 could not stop before its curve leaves the road.
    With ``softness`` σ (the relaxed decision) each indicator is σ(min(c^e, 10³)/σ) instead."""
    if edges is None:
        return jnp.full(xs.shape[1:], jnp.inf, xs.dtype), jnp.zeros(xs.shape[1:], xs.dtype)
    clearance = point_edge_clearance(xs, ys, edges, params)
    window = stopping_window(speeds, state, controls, params, config)
    step = params.dwa.prediction_time / config.dwa_prediction_steps
    on_road = (clearance >= 0.0).astype(xs.dtype) if softness is None else jax.nn.sigmoid(
        jnp.minimum(clearance, CLEARANCE_CAP) / softness)
    leading = jnp.cumprod(on_road, axis=0)
    off_time = step * (config.dwa_prediction_steps - jnp.sum(leading, axis=0))
    return jnp.min(jnp.where(window, clearance, jnp.inf), axis=0), off_time


def keeps_lane(state: VehicleState, obstacles: Obstacles, params: Params, edges: RoadEdges, relaxed=False):
    """Step 7, gap acceptance: the weight g·[lane kept] with which the lane line replaces the road's left edge in
    the edge terms, g = ``dwa.gap_acceptance``. The lane is kept when the vehicle is in its lane and an oncoming car
    would not leave time to pass what blocks it (``in_lane`` and not ``allowed`` of
    :func:`~jaxavoid.planners.road_rules.lane_view` with DWA's clearance d_safe = ``dwa.safety_margin``, the road's
    direction from :func:`~jaxavoid.model.road.road_heading`); ``relaxed``: the soft gap acceptance's weight
    (:func:`~jaxavoid.planners.road_rules.soft_restriction` without the openings) in place of the indicator.

    The free-sector planner also keeps its lane while something closes the road ahead (``LaneView.closed``); DWA
    does not need that rule, since each of its samples must stop short of every obstacle (its stopping window).
    Judged with the free-sector planner's 1 m margin, the rule closed passages that DWA's samples pass and DWA
    waited behind them: on all 4,096 roads of ``random_road(key(0), 4096, road=True)``, 30.6 % success with the
    rule and that margin, 35.1 % with the rule and DWA's margin, 41.2 % without the rule and with DWA's margin
    (collisions 2.2, 2.2 and 2.7 %)."""
    position = jnp.stack([state.x, state.y])
    view = lane_view(position, state.speed, obstacles, params, edges, road_heading(edges, position, state.heading),
                     margin=params.dwa.safety_margin)
    kept = (soft_restriction(view, params, closure=False) if relaxed
            else (view.in_lane & ~view.allowed).astype(jnp.result_type(state.x)))
    return params.dwa.gap_acceptance * kept


def curve_blend(xs, ys, state: VehicleState, obstacles: Obstacles, clearance, params: Params, config: SimConfig,
                edges: RoadEdges):
    """On a road, the clearance that enters the score (M,): (1 − λ)·ĉ_m + λ·min(ĉ_m, ĉ^curve_m), λ =
    ``dwa.curve_share``, ĉ = min(·, c_cap). c^curve_m is the clearance to the obstacles at rest (zero velocity) of the
    sample's curve, the least over every sample of the same steering rate (a held steering angle draws the same curve
    at any acceleration; the fastest sample follows it furthest): Fox et al.'s dist, the distance to the first
    obstacle on the curve whatever the speed. With λ = 0 a sample that brakes short of a parked car in its lane
    keeps the full clearance c_cap and braking outscores every swerve; with λ = 1 the lane behind the parked car
    scores as blocked. Refusal always uses c_m itself. The walls of :func:`~jaxavoid.planners.road_rules.gap_walls`
    fill the gaps narrower than 2·r_v + d_safe (a curve through one scored free, and the car drove in and stopped); a
    blocked curve (c^curve_m < d_safe) scores −r_v whatever its depth (the depth favoured grazing over passing)."""
    cap, margin, radius = params.dwa.clearance_cap, params.dwa.safety_margin, params.vehicle.radius
    at_rest = gap_walls(obstacles, edges, 2.0 * radius + margin)  # the rows at rest, then the walls
    count_accel, count_steer = config.dwa_samples
    curve = jnp.reshape(predicted_clearance(xs, ys, state, at_rest, params, config), (count_accel, count_steer))
    curve = jnp.reshape(jnp.broadcast_to(jnp.min(curve, axis=0), curve.shape), clearance.shape)
    curve = jnp.where(curve < margin, -radius, curve)
    own, share = jnp.minimum(clearance, cap), params.dwa.curve_share
    return (1.0 - share) * own + share * jnp.minimum(own, jnp.minimum(curve, cap))


def pass_aim(state: VehicleState, obstacles: Obstacles, edges: RoadEdges, target_direction, params: Params):
    """On a road, the bearing the heading term aims at: the middle of the gap g ≥ 2·r_v + d_safe needing the smaller
    shift beside the nearest sensed row at rest ahead within r_i + r_v + d_safe of the line along the road; else φ_T."""
    position, margin, radius = jnp.stack([state.x, state.y]), params.dwa.safety_margin, params.vehicle.radius
    direction = road_heading(edges, position, state.heading)
    ux, uy, dx, dy = jnp.cos(direction), jnp.sin(direction), *(obstacles.position - position[None]).T
    along, side = ux * dx + uy * dy, ux * dy - uy * dx
    gap = jax.vmap(lambda point: side_edge_distances(edges, point))(obstacles.position) - obstacles.radius[:, None]
    in_way = (sensed_mask(obstacles, position, params.planner.sensing_range) & jnp.all(obstacles.velocity == 0.0, -1)
              & (along > 0.0) & (jnp.abs(side) < obstacles.radius + radius + margin))
    first = jnp.argmin(jnp.where(in_way, along, jnp.inf))
    fits, shift = gap[first] >= 2.0 * radius + margin, side[first] + jnp.array([1.0, -1.0]) * (
        obstacles.radius[first] + 0.5 * gap[first])  # (left, right)
    lateral = jnp.where(fits[0] & (~fits[1] | (jnp.abs(shift[0]) <= jnp.abs(shift[1]))), shift[0], shift[1])
    aim = safe_atan2(along[first] * uy + lateral * ux, along[first] * ux - lateral * uy, fallback=state.heading)
    return jnp.where(jnp.any(in_way) & jnp.any(fits), aim, target_direction)


def dwa_scores(state: VehicleState, obstacles: Obstacles, target, target_direction, params: Params,
               config: SimConfig, edges=None):
    """Steps 1–4 for every sample: (controls, score, clearance, collides, end_x, end_y, unobstructed_score,
    edge_clearance), all (M,) (controls a Control of (M,)). ``score`` is −inf for colliding samples;
    ``unobstructed_score`` is the score with no obstacle in view (every sample free, clearance at its cap).

    With road edges (step 6) a sample that could not stop on the road is refused too, and its score loses
    w_e·t^e_m; ``edge_clearance`` is then the stopping-window edge clearance (+inf without edges)."""
    dtype = jnp.result_type(state.x)
    dwa = params.dwa
    if edges is not None:  # road: the road's edges, edges: the lane's while gap acceptance keeps the lane
        road, edges = edges, restricted_edges(edges, keeps_lane(state, obstacles, params, edges) > 0.0, params)
    controls = sample_controls(params, config, dtype)
    xs, ys, speeds, end = predict(state, controls, params, config)
    clearance = predicted_clearance(xs, ys, state, obstacles, params, config)
    edge_clearance, off_time = predicted_edge_clearance(xs, ys, speeds, state, controls, edges, params, config)
    off_time = None if edges is None else off_time
    stays = edge_clearance >= 0.0
    collides = (clearance < dwa.safety_margin) | ~stays
    v_ref = reference_speed(state, target, target_direction, params)
    scored = clearance if edges is None else curve_blend(xs, ys, state, obstacles, clearance, params, config, road)
    aim = target_direction if edges is None else pass_aim(state, obstacles, road, target_direction, params)
    score = jnp.where(collides, -jnp.inf, sample_score(end, scored, aim, v_ref, dwa, off_time))
    unobstructed_score = sample_score(end, dwa.clearance_cap, target_direction, v_ref, dwa, off_time)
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
        ω = 0, on a road :func:`road_escape`'s sample, and direction = ``target_direction``), and the
        :class:`UnobstructedChoice` of the sample DWA would choose with no obstacle in view (the reference of the
        loop's *avoiding* test). ``edges``: the road's edges, or None (no road).
    """
    controls, score, clearance, collides, end_x, end_y, unobstructed_score, edge_clearance = dwa_scores(
        state, obstacles, target, target_direction, params, config, edges)
    best = jnp.argmax(score)
    has_candidate = jnp.any(~collides)
    direction = safe_atan2(end_y[best] - state.y, end_x[best] - state.x, fallback=state.heading)
    free = jnp.argmax(unobstructed_score)
    unobstructed = UnobstructedChoice(
        direction=safe_atan2(end_y[free] - state.y, end_x[free] - state.x, fallback=state.heading),
        accel=controls.accel[free])
    if edges is None:  # step 5: brake in a straight line
        fallback = Control(accel=-params.vehicle.max_accel * jnp.ones_like(controls.accel[best]),
                           steer_rate=jnp.zeros_like(controls.steer_rate[best]))
    else:
        escape = road_escape(clearance, edge_clearance)
        fallback = Control(accel=controls.accel[escape], steer_rate=controls.steer_rate[escape])
    control = Control(accel=jnp.where(has_candidate, controls.accel[best], fallback.accel),
                      steer_rate=jnp.where(has_candidate, controls.steer_rate[best], fallback.steer_rate))
    direction = jnp.where(has_candidate, direction, target_direction)
    return control, direction, has_candidate, unobstructed


def road_escape(clearance, edge_clearance):
    """Step 5 on a road, the sample to follow when none is admissible: among the samples that can stop on the road
    (stopping-window edge clearance ≥ 0) the one with the largest obstacle clearance c_m; when none can, the one
    with the largest stopping-window edge clearance. Index into the M samples (the first among exact ties)."""
    stays = edge_clearance >= 0.0
    return jnp.where(jnp.any(stays), jnp.argmax(jnp.where(stays, clearance, -jnp.inf)), jnp.argmax(edge_clearance))


def soft_dwa(state: VehicleState, obstacles: Obstacles, target, target_direction, params: Params,
              config: SimConfig, edges=None):
    """DWA with a soft argmax over the samples (:func:`soft_argmin` of −score, the score of
    :func:`dwa_scores`; a sample exists with weight σ((c_m − d_safe)/σ_c) instead of being
    refused). Returns (control, direction, feasible weight): the probability-weighted control, blended toward
    braking by the chance that every sample collides, and the bearing of the weighted end point."""
    dtype = jnp.result_type(state.x)
    dwa, relax = params.dwa, params.relaxation
    controls = sample_controls(params, config, dtype)
    xs, ys, speeds, end = predict(state, controls, params, config)
    clearance = jnp.minimum(predicted_clearance(xs, ys, state, obstacles, params, config), CLEARANCE_CAP)
    v_ref = reference_speed(state, target, target_direction, params)
    edge_clearance, off_time = predicted_edge_clearance(xs, ys, speeds, state, controls, edges, params, config,
                                                        relax.clearance_softness)
    if edges is not None:  # step 7 relaxed: the edge terms of the road and of the lane, blended by the kept weight
        kept = keeps_lane(state, obstacles, params, edges, relaxed=True)
        lane_clearance, lane_time = predicted_edge_clearance(xs, ys, speeds, state, controls,
                                                             restricted_edges(edges, True, params), params, config,
                                                             relax.clearance_softness)
        edge_clearance = ((1.0 - kept) * jnp.minimum(edge_clearance, CLEARANCE_CAP)
                          + kept * jnp.minimum(lane_clearance, CLEARANCE_CAP))
        off_time = (1.0 - kept) * off_time + kept * lane_time
    off_time = None if edges is None else off_time
    scored = clearance if edges is None else curve_blend(xs, ys, state, obstacles, clearance, params, config, edges)
    aim = target_direction if edges is None else pass_aim(state, obstacles, edges, target_direction, params)
    score = sample_score(end, scored, aim, v_ref, dwa, off_time)  # colliding samples are down-weighted below
    edge_clearance = jnp.minimum(edge_clearance, CLEARANCE_CAP)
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
