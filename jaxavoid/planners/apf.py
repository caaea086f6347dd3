"""Artificial potential field (APF) reference planner (``SimConfig(method="apf")``).

The classic potential field of Khatib (1986, "Real-time obstacle avoidance for manipulators and mobile robots",
IJRR 5(1)), steering the vehicle toward the resulting force through the same tracking law (eq 6–7) as the paper's
method. For one vehicle at p with heading θ and N obstacle rows (``params.apf`` unless said otherwise):

1. Attraction toward the sub-target P(s), of constant magnitude so that it does not fade with distance:

       F_att = k_att · (P(s) − p) / ‖P(s) − p‖            (0 when the sub-target is at the vehicle)

2. Each valid obstacle i within sensing range (‖q_i − p‖ − r_i ≤ ``planner.sensing_range``) is seen at its
   predicted position q̂_i = q_i + τ_i·u_i, τ_i from :func:`jaxavoid.model.obstacles.time_to_reach` with the current
   centre distance (eq 10, exactly as :func:`jaxavoid.planners.free_sectors.blocked_intervals`). With the surface
   distance
   ρ_i = ‖p − q̂_i‖ − r_i − r_v and n_i = (p − q̂_i)/‖p − q̂_i‖ the unit vector from the obstacle to the vehicle,

       F_rep,i = k_rep · max(1/ρ̄_i − 1/ρ_0, 0) / ρ̄_i² · n_i,     ρ̄_i = max(ρ_i, ρ_floor),

   the gradient of Khatib's FIRAS potential ½·k_rep·(1/ρ − 1/ρ_0)² (up to its sign convention), zero beyond
   the influence distance ρ_0 and continuous there. ρ_floor = :data:`DISTANCE_FLOOR` = 0.1 m keeps it finite
   (and its gradient finite) when the discs touch or overlap: below the floor the magnitude is held at its floor
   value, k_rep·(10 − 1/ρ_0)·100 — far stronger than any attraction. When q̂_i is on top of the vehicle n_i is
   undefined; −(cos θ, sin θ) (backwards) is used.

3. Vortex (circulating field): the classic remedy for the local minima of a potential field — a vehicle facing an
   obstacle head-on with the target straight behind it feels attraction and repulsion cancel, or at least no
   lateral force (De Medio & Oriolo 1991, "Robot obstacle avoidance using vortex fields"; the "circulating
   fields" of later work). Each repulsion is complemented by a tangential term of the same magnitude times
   k_vortex, perpendicular to it:

       F_vor,i = k_vortex · σ_i · R(−90°) F_rep,i,       R(−90°)(x, y) = (y, −x),

   with σ_i = +1 when that tangent does not point backwards (R(−90°)F_rep,i · (cos θ, sin θ) ≥ 0) and −1 otherwise:
   the vehicle circulates around each obstacle in its direction of travel. Head-on (the tie) σ_i = +1, which turns
   the vehicle to its *left* — the overtaking side, the same tie-break as the paper planner's ``side_bias``. Once
   the vehicle turns left the heading keeps the same sense (hysteresis for free); an obstacle alongside pushes the
   vehicle forwards, never round.

4. Direction: φ_F = atan2(F_y, F_x) of F = F_att + Σ_i (F_rep,i + F_vor,i); when F is numerically zero (the
   sub-target at the vehicle and nothing near) φ_F = φ_{s−1}, the previous direction. Oscillation guard: a first
   order low-pass filter on the direction,

       φ_s = wrap(φ_{s−1} + (1 − λ)·wrap(φ_F − φ_{s−1})),     λ = ``smoothing`` ∈ [0, 1),

   then limited to θ ± :data:`MAX_RELATIVE_DIRECTION` (1.2 rad, *addition*): a direction behind the vehicle would
   give V_ref = k_v·ρ·cos Δφ ≤ 0 (eq 7), and a stopped bicycle cannot turn, so it would stand still for good.

5. Braking: APF always has a direction, so ``has_candidate`` is True except when the vehicle lies inside some
   sensed obstacle's enlarged disc (ρ_i ≤ 0 at the predicted position, r_i + r_v): steering cannot move it away
   in time, so it brakes (V_ref = 0) like the paper's method with no free sector.

On a road (``edges``; ``tests/closed_loop_spec.md``, "Road edges", APF), four additions, none of them active
without edges (open areas plan exactly as above). The edges' repulsion (:func:`edge_repulsion`) alone does not keep
the vehicle on the road: an oncoming car's repulsion, about k_rep/ρ² with ρ ≈ 1.5 m as it passes in its lane,
pushed 93 % of the vehicles over the right edge of ``random_road(key(0), 4096, road=True)`` (measured).

6. Vortex side: σ_i as in step 3, flipped when the side it passes on (σ = +1: the obstacle's left) leaves less than
   the vehicle's corridor 2·r_v + ``planner.edge_margin`` between the obstacle (at q̂_i, radius r_i) and that edge
   while the other side leaves more: a car parked at the right edge is passed on its left, an oncoming car in its
   lane on its right.
7. Turning envelope: φ_s is clipped to the directions from which the vehicle can still turn back parallel to the
   road before reaching an edge (:func:`turning_envelope`). When the heading itself is outside it, has_candidate
   is False and φ_s is the road's heading: the vehicle brakes while it steers back.
8. Speed: V_ref (eq 7) times clip(F·u/k_att, 0, 1), u the unit vector of φ_s: 1 in free driving, less while the
   force pushes off the road or backwards (the velocity-from-force reading of APF, where the road takes only the
   direction).
9. Stopping: V_ref at most the speed from which the vehicle stops before the first obstacle disc its ray along φ_s
   meets (:func:`corridor_speed`): on a road it cannot always swerve.

Everything is traced and branch-free; x and y components are handled separately (no (N, 2) reductions), as in
:mod:`jaxavoid.planners.free_sectors`, and values and gradients stay finite at the singular points (obstacle on the
vehicle,
zero speed, sub-target at the vehicle). Padding rows (``valid`` False) contribute exactly zero.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxavoid.core.geometry import angle_difference, offset_from_segment, safe_atan2, safe_hypot, wrap_angle
from jaxavoid.model.obstacles import Obstacles, sensed_predicted_offsets
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.road import (
    clip_to_disc,
    edge_lookahead,
    first_nearest,
    obstacle_room,
    road_heading,
    side_edge_distances,
)
from jaxavoid.planners.base import Context, Decision, Planner, Situation, follow_direction, stopping_speed

# ρ_floor (m): surface distances below it use the floor's repulsion, so the force stays finite on contact.
DISTANCE_FLOOR = 0.1

# The chosen direction stays within ±this of the heading (rad): a direction behind the vehicle gives V_ref = 0
# through cos Δφ (eq 7), and a stopped bicycle cannot turn, a deadlock.
MAX_RELATIVE_DIRECTION = 1.2

# Below this squared length (m²) an offset has no direction.
_TINY_SQUARED = 1e-12


def _unit(x, y, fallback_x, fallback_y):
    """(x, y)/‖(x, y)‖ and the norm, or the fallback unit vector (and norm 0) at the origin; finite gradients."""
    squared = x * x + y * y
    nonzero = squared > _TINY_SQUARED
    norm = jnp.sqrt(jnp.where(nonzero, squared, 1.0))
    return (jnp.where(nonzero, x / norm, fallback_x), jnp.where(nonzero, y / norm, fallback_y),
            jnp.where(nonzero, norm, 0.0))


def predicted_offsets(position, speed, obstacles: Obstacles, params: Params):
    """Offsets q̂_i − p (x, y), each (N,), of the obstacles at their predicted positions (eq 10), and the (N,) bool
    mask of rows that are valid and within sensing range (current surface distance ≤ sensing range)."""
    return sensed_predicted_offsets(position, speed, obstacles, params.vehicle.radius, params.planner.sensing_range,
                                    params.tracking.min_steer_speed, params.planner.prediction_horizon)


def repulsion(position, predicted_position, radius, active, params: Params, heading=0.0):
    """Khatib's repulsion from each obstacle row (step 2 of the module docstring), without the vortex.

    Args:
        position: (2,) vehicle position p.
        predicted_position: (N, 2) obstacle centres q̂_i (already predicted).
        radius: (N,) obstacle radii r_i; the vehicle radius r_v is ``params.vehicle.radius``.
        active: (N,) bool; inactive rows give exactly zero.
        heading: world heading θ, only for the direction used when q̂_i = p (backwards).
    Returns:
        (fx, fy, surface_distance): the force components, each (N,), and ρ_i (N,) (+inf for inactive rows).
    """
    ex = predicted_position[:, 0] - position[0]
    ey = predicted_position[:, 1] - position[1]
    fx, fy, surface = _repulsion_components(ex, ey, radius, active, heading, params)
    return fx, fy, surface


def _repulsion_components(ex, ey, radius, active, heading, params: Params):
    """Repulsion from offsets e_i = q̂_i − p (components (N,)); see :func:`repulsion`."""
    apf = params.apf
    nx, ny, distance = _unit(-ex, -ey, -jnp.cos(heading), -jnp.sin(heading))
    surface = distance - radius - params.vehicle.radius
    floored = jnp.maximum(surface, DISTANCE_FLOOR)
    inverse = 1.0 / floored
    magnitude = apf.repulsion_gain * jnp.maximum(inverse - 1.0 / apf.influence_distance, 0.0) * inverse * inverse
    magnitude = jnp.where(active, magnitude, 0.0)
    return magnitude * nx, magnitude * ny, jnp.where(active, surface, jnp.inf)


def edge_repulsion(position, speed, edges, params: Params):
    """The road edges' repulsion (``tests/closed_loop_spec.md``, "Road edges"): each side whose edge reaches into
    the look-ahead L(v) repels from its nearest point q_s there, k_e·max(1/ρ̄ − 1/ρ_e, 0)/ρ̄² along
    (p − q_s)/‖p − q_s‖, ρ̄ = max(‖p − q_s‖ − r_v, ρ_floor), with ``edge_gain`` k_e and ``edge_influence`` ρ_e; no
    vortex. Returns (F_x, F_y)."""
    apf = params.apf
    x0, y0, x1, y1, active = clip_to_disc(edges, position, edge_lookahead(speed, params))
    gx, gy = offset_from_segment(-x0, -y0, x1 - x0, y1 - y0)  # p − q, the vehicle relative to the nearest point
    distance = jnp.where(active, safe_hypot(gx, gy), jnp.inf)
    chosen = first_nearest(distance) & active
    px, py = jnp.sum(jnp.where(chosen, gx, 0.0), axis=-1), jnp.sum(jnp.where(chosen, gy, 0.0), axis=-1)
    nx, ny, norm = _unit(px, py, 0.0, 0.0)
    floored = jnp.maximum(norm - params.vehicle.radius, DISTANCE_FLOOR)
    inverse = 1.0 / floored
    magnitude = apf.edge_gain * jnp.maximum(inverse - 1.0 / apf.edge_influence, 0.0) * inverse * inverse
    magnitude = jnp.where(jnp.any(active, axis=-1), magnitude, 0.0)
    return jnp.sum(magnitude * nx), jnp.sum(magnitude * ny)


def apf_force(position, heading, speed, obstacles: Obstacles, target, params: Params, edges=None):
    """The net force F = F_att + Σ_i (F_rep,i + F_vor,i) (steps 1–3). Returns (F_x, F_y, inside): inside is True
    when the vehicle lies within some sensed obstacle's enlarged disc r_i + r_v at its predicted position."""
    apf = params.apf
    ex, ey, sensed = predicted_offsets(position, speed, obstacles, params)
    rx, ry, surface = _repulsion_components(ex, ey, obstacles.radius, sensed, heading, params)
    # Vortex: R(−90°)F_rep = (F_y, −F_x), its sign chosen not to point backwards (ties: left when head-on).
    cos_h, sin_h = jnp.cos(heading), jnp.sin(heading)
    tx, ty = ry, -rx
    sign = jnp.where(tx * cos_h + ty * sin_h >= 0.0, 1.0, -1.0)
    if edges is not None:
        sign = _road_vortex_sign(sign, position, ex, ey, obstacles.radius, edges, params)
    obstacle_x = jnp.sum(rx + apf.vortex_gain * sign * tx)
    obstacle_y = jnp.sum(ry + apf.vortex_gain * sign * ty)
    ax, ay, _ = _unit(target[0] - position[0], target[1] - position[1], 0.0, 0.0)
    inside = jnp.any(sensed & (surface <= 0.0))
    if edges is not None:
        edge_x, edge_y = edge_repulsion(position, speed, edges, params)
        obstacle_x, obstacle_y = obstacle_x + edge_x, obstacle_y + edge_y
    return apf.attraction_gain * ax + obstacle_x, apf.attraction_gain * ay + obstacle_y, inside


def _road_vortex_sign(sign, position, ex, ey, radius, edges, params: Params):
    """σ_i on a road (step 6 of the module docstring): the travel-sense sign, unless the side it passes on (σ = +1:
    the obstacle's left, the road's left while driving along it) leaves the vehicle less than its corridor
    2·r_v + ``planner.edge_margin`` to the edge and the other side leaves more."""
    points = jnp.stack([position[0] + ex, position[1] + ey], axis=-1)
    room = obstacle_room(edges, points, radius)  # (N, 2): (left, right) room beside each predicted obstacle
    corridor = 2.0 * params.vehicle.radius + params.planner.edge_margin
    left, right = room[:, 0], room[:, 1]
    flip = jnp.where(sign > 0.0, (left < corridor) & (right > left), (right < corridor) & (left > right))
    return jnp.where(flip, -sign, sign)


def turning_envelope(position, heading, speed, edges, params: Params):
    """Step 7: the vehicle-frame interval [low, high] of directions from which the vehicle can still turn back
    parallel to the road before its disc, widened by ``planner.edge_margin``, reaches either edge.

    For a side with room d = e_s − r_v − ``planner.edge_margin`` (e_s its signed edge distance,
    :func:`~jaxavoid.model.road.side_edge_distances`), a direction at angle a toward that edge, from the road's
    heading (:func:`~jaxavoid.model.road.road_heading`), needs the lateral room of a reaction time T =
    ``apf.edge_preview`` at speed v, v·T·sin a, plus the turn back at the tightest radius ϱ = L_w / tan δ_max,
    ϱ·(1 − cos a). The largest such a solves v·T·sin a + ϱ·(1 − cos a) = d:

        a_s = ψ + asin(clip((d − ϱ)/√(ϱ² + (vT)²), −1, 1)),    ψ = atan2(ϱ, vT),

    0 at d = 0 (parallel only) and negative beyond (turn away). A side without edge gives π/2. Straight-edge
    geometry: the generated roads curve gently (radius ≥ 60 m) against ϱ = 4.9 m.
    Returns (low, high) = (β − a_right, β + a_left), β the road's heading relative to θ."""
    vehicle = params.vehicle
    room = side_edge_distances(edges, position) - vehicle.radius - params.planner.edge_margin  # (left, right)
    turn_radius = vehicle.wheelbase / jnp.tan(vehicle.max_steer)
    lag = speed * params.apf.edge_preview
    scale = jnp.sqrt(turn_radius * turn_radius + lag * lag)
    finite = jnp.isfinite(room)
    ratio = (jnp.where(finite, room, 0.0) - turn_radius) / scale
    # asin of the clipped ratio, with the clipped ends as constants: asin' is infinite at ±1, and 0·inf = NaN.
    inner = jnp.abs(ratio) < 1.0
    arc = jnp.where(inner, jnp.arcsin(jnp.where(inner, ratio, 0.0)), jnp.sign(ratio) * 0.5 * jnp.pi)
    reach = jnp.where(finite, jnp.arctan2(turn_radius, lag) + arc, 0.5 * jnp.pi)
    road = wrap_angle(road_heading(edges, position, heading) - heading)
    return road - reach[1], road + reach[0]


def road_guard(direction, position, heading, speed, edges, previous_direction, force, params: Params):
    """Steps 7–8 on a road: ``direction`` (world) clipped into the turning envelope (:func:`turning_envelope`,
    within θ ± MAX_RELATIVE_DIRECTION) and the speed factor clip(F·u/k_att, 0, 1) of the net force ``force``
    (F_x, F_y) along that direction's unit vector u (1 in free driving; less while the force pushes off the road
    or backwards). When the heading itself is outside the envelope (it must turn back before it could reach the
    edge) or the envelope is empty: the road's heading (:func:`~jaxavoid.model.road.road_heading`) and no candidate,
    so that the tracking law brakes while steering along the road.
    Returns (direction, speed_factor, exists)."""
    low, high = turning_envelope(position, heading, speed, edges, params)
    low = jnp.maximum(low, -MAX_RELATIVE_DIRECTION)
    high = jnp.minimum(high, MAX_RELATIVE_DIRECTION)
    exists = (low <= 0.0) & (0.0 <= high)  # also low ≤ high
    world = heading + jnp.clip(wrap_angle(direction - heading), low, high)
    along = (force[0] * jnp.cos(world) + force[1] * jnp.sin(world)) / params.apf.attraction_gain
    factor = jnp.clip(along, 0.0, 1.0)
    fallback = road_heading(edges, position, previous_direction)
    return jnp.where(exists, wrap_angle(world), fallback), factor, exists


def corridor_speed(position, speed, direction, obstacles: Obstacles, params: Params):
    """Step 9 on a road: the speed from which the vehicle stops before the nearest sensed obstacle (at its
    predicted position q̂_i) whose disc of radius r_i + r_v + ``planner.safety_margin`` the ray along ``direction``
    (world) meets ahead, √(2·a_max·max(D − ``planner.stop_buffer``, 0)), D the distance along the ray to that disc;
    about 4.5·10³ m/s (no limit) when it meets none. On a road APF cannot always swerve: it must be able to stop."""
    ex, ey, sensed = predicted_offsets(position, speed, obstacles, params)
    cos_d, sin_d = jnp.cos(direction), jnp.sin(direction)
    along = cos_d * ex + sin_d * ey
    across = cos_d * ey - sin_d * ex
    reach = obstacles.radius + params.vehicle.radius + params.planner.safety_margin
    met = sensed & (along > 0.0) & (jnp.abs(across) < reach)
    entry = jnp.sqrt(jnp.where(met, reach * reach - across * across, 1.0))
    distance = jnp.min(jnp.where(met, along - entry, 1e6))
    return stopping_speed(distance - params.planner.stop_buffer, params.vehicle.max_accel)


def _filtered_direction(force_x, force_y, heading, previous_direction, params: Params):
    """Step 4: the force's direction through the low-pass filter, limited to θ ± MAX_RELATIVE_DIRECTION."""
    force_direction = safe_atan2(force_y, force_x, fallback=previous_direction)
    step = (1.0 - params.apf.smoothing) * wrap_angle(force_direction - previous_direction)
    relative = jnp.clip(wrap_angle(previous_direction + step - heading), -MAX_RELATIVE_DIRECTION,
                        MAX_RELATIVE_DIRECTION)
    return wrap_angle(heading + relative)


def apf_direction(position, heading, speed, obstacles: Obstacles, target, previous_direction, params: Params,
                  edges=None):
    """The APF planner for one vehicle: position (2,), world heading and speed (scalars), obstacles (N rows),
    target (2,) the sub-target P(s), previous_direction φ_{s−1}; ``edges`` the road or None.

    Returns (φ_s, has_candidate): the low-pass filtered world direction of the net force, in [−π, π], and False
    when the vehicle is inside an obstacle's enlarged disc (then the tracking law brakes); on a road φ_s is the
    admissible one (:func:`road_guard`), and has_candidate is also False when no direction is admissible.
    """
    direction, _, has_candidate = _plan(position, heading, speed, obstacles, target, previous_direction, params,
                                        edges)
    return direction, has_candidate


def _plan(position, heading, speed, obstacles, target, previous_direction, params: Params, edges):
    """(φ_s, speed factor or None without edges, has_candidate): :func:`apf_direction` with the road's speed
    factor."""
    force_x, force_y, inside = apf_force(position, heading, speed, obstacles, target, params, edges)
    direction = _filtered_direction(force_x, force_y, heading, previous_direction, params)
    if edges is None:
        return direction, None, ~inside
    direction, factor, exists = road_guard(direction, position, heading, speed, edges, previous_direction,
                                           (force_x, force_y), params)
    factor = (factor, corridor_speed(position, speed, direction, obstacles, params))
    return direction, factor, ~inside & exists


def apf_unobstructed_direction(position, heading, speed, target, previous_direction, params: Params, edges=None):
    """The direction APF would choose with no obstacle in view (attraction alone, on a road with the edges'
    repulsion and :func:`road_guard`; the same filter and limit): the reference against which the loop decides
    whether a command is *avoiding*. The road is not an obstacle: keeping to it is not avoiding."""
    ax, ay, _ = _unit(target[0] - position[0], target[1] - position[1], 0.0, 0.0)
    force_x, force_y = params.apf.attraction_gain * ax, params.apf.attraction_gain * ay
    if edges is None:
        return _filtered_direction(ax, ay, heading, previous_direction, params)
    edge_x, edge_y = edge_repulsion(position, speed, edges, params)
    direction = _filtered_direction(force_x + edge_x, force_y + edge_y, heading, previous_direction, params)
    return road_guard(direction, position, heading, speed, edges, previous_direction, (force_x + edge_x,
                      force_y + edge_y), params)[0]


def hard_decision(situation: Situation, own, params: Params, context: Context, config: SimConfig) -> Decision:
    """The APF decision (:func:`apf_direction`) through the tracking law, on a road with V_ref times the road's
    speed factor (:func:`road_guard`); ``own`` is ``params.apf``. It deviates when its direction is more than
    ``config.avoid_tolerance`` from :func:`apf_unobstructed_direction`'s. APF is smooth already: it plans the same
    in every mode."""
    state = situation.state
    direction, factor, has_candidate = _plan(state.position, state.heading, state.speed, situation.obstacles,
                                             situation.target, situation.previous_direction, params, context.edges)
    unobstructed = apf_unobstructed_direction(state.position, state.heading, state.speed, situation.target,
                                              situation.previous_direction, params, context.edges)
    deviates = angle_difference(direction, unobstructed) > config.avoid_tolerance
    if factor is None:
        control = follow_direction(situation, direction, has_candidate, params)
    else:
        control = follow_direction(situation, direction, has_candidate, params, speed_weight=factor[0],
                                   speed_limit=factor[1])
    return Decision(control=control, direction=direction, has_candidate=has_candidate, deviates=deviates)


PLANNER = Planner(name="apf", description="APF", parameters=lambda params: params.apf, hard=hard_decision)
