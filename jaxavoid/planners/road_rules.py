"""The road rules of the paper's planner (``tests/closed_loop_spec.md``, "Road edges", free sectors 5–7): what the
free-sector search (:mod:`jaxavoid.planners.free_sectors`, eq 18–20) cannot see by itself on a road.

- :func:`close_to_edges`: an obstacle that leaves no corridor to an edge blocks every direction past it on that side;
- :func:`target_reachable`: the sub-target direction is judged as far as the sub-target, not the edges' look-ahead;
- :func:`passage_speed_limit`: the speed from which the vehicle can still stop before a closed road;
- :func:`squeeze_plan`: a lateral plan past a parked obstacle beside which the vehicle fits, but not with the margin
  (the rooms of a chain of parked obstacles that stand in each other's way,
  :func:`~jaxavoid.model.road.chain_rooms`);
  :func:`stuck_pass`: the same plan past any parked obstacle it fits beside, for a car that finds no free sector;
- :func:`lane_view`: gap acceptance (the lane is left to pass only when the oncoming traffic leaves time: else the
  lane line is the road's left edge, :func:`restricted_edges`) and car following (a speed cap behind a car ahead).

All of them act only on a road (``edges`` not None); step 1's obstacle rows (:class:`ObstacleRows`, N rows) are
shared with the sector analysis.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import TWO_PI, safe_hypot, safe_sqrt, wrap_angle
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.obstacles import Obstacles, sensed_mask
from jaxavoid.model.params import Params
from jaxavoid.model.road import (
    RoadEdges,
    chain_rooms,
    closed_distance,
    edge_lookahead,
    edge_rows,
    road_heading,
    side_edge_distances,
)
from jaxavoid.planners.base import CLEARANCE_CAP, Situation, product, stopping_speed


@pytree_dataclass
class ObstacleRows:
    """Step 1's obstacle rows of one decision, computed once and shared by the gap search, the sub-target test
    and the closed-road speed limit (N rows).

    Attributes:
        low, high: (N,) blocked interval [β_i − γ_i, β_i + γ_i], vehicle frame, not yet clipped to the view; on a
            road widened to the view's edge on a side that leaves no corridor (:func:`close_to_edges`).
        sensed: (N,) bool.
        offset_x, offset_y: (N,) predicted offsets q̂_i − p, world frame (eq 10).
        grown: (N,) r_i + d_safe, the obstacle radius grown by the safety margin, m.
        room: (N, 2) room the disc grown by the safety margin leaves to the (left, right) edge, m
            (:func:`~jaxavoid.model.road.obstacle_room`); None off road.
        disc_low, disc_high: (N,) the interval [β_i − γ_i, β_i + γ_i] before the road's widening.
    """

    low: Any
    high: Any
    sensed: Any
    offset_x: Any
    offset_y: Any
    grown: Any
    room: Any = None
    disc_low: Any = None
    disc_high: Any = None


def passage_speed_limit(heading, rows: ObstacleRows, params: Params, edges, decel=None, buffer=None):
    """The speed from which the vehicle can still stop before a closed road, m/s (+inf when the road ahead is
    open; None without edges): √(2·b·max(D − r_v − B, 0)), b = ``decel`` (default a_max), B = ``buffer`` (default
    ``stop_buffer``), D the distance of the nearest
    obstacle ahead that leaves no corridor for the vehicle beside it (:func:`~jaxavoid.model.road.
    passage_stop_distance`, obstacles as the sector analysis sees them: its ``rows``,
    :func:`~jaxavoid.planners.free_sectors.obstacle_rows`).
    Without it a closed passage is found only when its free sector vanishes, nearer than the braking distance.
    A passage closes when it leaves less than the corridor 2·r_v + ``edge_margin`` plus ``passage_slack``: one that
    leaves the corridor barely has a free sector narrower than θ_min until the car is on top of it, and the car
    drove into it and met the obstacle."""
    if edges is None:
        return None
    planner, vehicle = params.planner, params.vehicle
    ex, ey = rows.offset_x, rows.offset_y
    ahead = jnp.cos(heading) * ex + jnp.sin(heading) * ey > 0.0
    corridor = 2.0 * vehicle.radius + planner.edge_margin + planner.passage_slack
    distance = closed_distance(ex, ey, rows.room, rows.grown, rows.sensed & ahead, corridor)
    buffer = planner.stop_buffer if buffer is None else buffer
    decel = vehicle.max_accel if decel is None else decel
    return stopping_speed(jnp.minimum(distance - vehicle.radius - buffer, 1e6), decel)


def close_to_edges(low, high, room, params: Params):
    """Obstacle intervals [low, high] (N,) widened to the view's edge on each side where the obstacle, grown by the
    safety margin, leaves less than the vehicle's corridor 2·r_v + ``edge_margin`` to the road's edge (``room``
    (N, 2), :func:`~jaxavoid.model.road.obstacle_room`): nothing passes there, however free the directions between
    the obstacle and the edge look within the edges' look-ahead. (The road's left is the vehicle's left while it
    drives along the road.)"""
    planner = params.planner
    corridor = 2.0 * params.vehicle.radius + planner.edge_margin
    half_fov = 0.5 * planner.fov
    high = jnp.where(room[:, 0] < corridor, jnp.maximum(high, half_fov), high)
    low = jnp.where(room[:, 1] < corridor, jnp.minimum(low, -half_fov), low)
    return low, high


def target_reachable(position, heading, speed, rows: ObstacleRows, target, target_distance, params: Params, edges,
                     obstacles: Obstacles):
    """Whether the ray toward the sub-target (vehicle-frame angle ``target``) is clear as far as the sub-target: no
    sensed obstacle interval of step 1 holds it, and neither road side within min(L(v), ρ) does. The gap search
    looks for the edges up to L(v) in every direction, so the ray toward a sub-target nearer than L(v) is judged
    beyond it: after an avoidance on a straight road, the way back to the lane meets the far edge past the
    sub-target and is refused, and the car stays in the oncoming lane.

    For the same reason an obstacle whose enlarged disc begins beyond the sub-target by more than the distance the
    vehicle needs to slow to its speed, d_i − R_i − ρ > c_i²/(2·``follow_decel``) (d_i its predicted distance, R_i
    = r_i + r_v + d_safe, c_i = max(v − u_i·(cos θ, sin θ), 0) the closing speed), holds only its own interval here,
    not its widening to the view's edge (:func:`close_to_edges`): the ray ends before the passage that the widening
    closes, and the car can still stop or follow behind it. Without this a car out of its lane could not return
    behind a slower car in it and drove on beside it into oncoming traffic; without the closing term it returned
    behind a parked car too near to stop. The relaxed planner has no counterpart: its sub-target weight comes from
    the gaps alone. ``rows``: step 1's (:func:`~jaxavoid.planners.free_sectors.obstacle_rows`) of ``obstacles``."""
    beyond_target = safe_hypot(rows.offset_x, rows.offset_y) - rows.grown - params.vehicle.radius - target_distance
    closing = jnp.maximum(speed - jnp.cos(heading) * obstacles.velocity[:, 0] - jnp.sin(heading)
                          * obstacles.velocity[:, 1], 0.0)
    beyond = beyond_target > closing * closing / (2.0 * params.planner.follow_decel)
    low, high = jnp.where(beyond, rows.disc_low, rows.low), jnp.where(beyond, rows.disc_high, rows.high)
    sensed = rows.sensed
    lookahead = jnp.minimum(edge_lookahead(speed, params), target_distance)
    centre, half, edge_sensed = edge_rows(position, heading, speed, edges, params, lookahead)
    low = jnp.concatenate([low, centre - half])
    high = jnp.concatenate([high, centre + half])
    sensed = jnp.concatenate([sensed, edge_sensed])
    covered = functools.reduce(jnp.logical_or, [(low <= angle) & (angle <= high)
                                                for angle in (target, target + TWO_PI, target - TWO_PI)])
    return ~jnp.any(sensed & covered) & (jnp.abs(target) <= 0.5 * params.planner.fov)


@pytree_dataclass
class LaneView:
    """The lane rules' judgement of one decision on a road (``tests/closed_loop_spec.md``, "Lanes and gaps").

    Attributes:
        in_lane: bool, the vehicle's centre is in its own lane: less than ``lane_width`` from the right edge.
        slack: (N,) gap acceptance's slack of each oncoming car, m (+inf for rows that are no oncoming car).
        allowed: bool, every slack ≥ 0: the oncoming traffic leaves time to pass.
        restrict: bool, in its lane and not allowed: the lane line becomes the road's left edge.
        follow_limit: the car-following speed cap, m/s (+inf without a car ahead in the lane).
        opening: (N,) how far each sensed row ahead leaves the road open, m: the larger room to an edge beside its
            disc grown by the safety margin, less the corridor plus ``passage_slack`` (+inf for the other rows).
        closed: bool, some opening < 0: what closes the road ahead cannot be passed in either lane.
    """

    in_lane: Any
    slack: Any
    allowed: Any
    restrict: Any
    follow_limit: Any
    opening: Any = None
    closed: Any = None


def lane_line(edges: RoadEdges, width) -> RoadEdges:
    """The road with its left edge replaced by the lane line: each right-edge segment shifted ``width`` m to its
    left (its own normal; on the generators' gently curved roads the shifted segments meet within millimetres)."""
    ux = edges.end[1, :, 0] - edges.start[1, :, 0]
    uy = edges.end[1, :, 1] - edges.start[1, :, 1]
    length = jnp.maximum(safe_hypot(ux, uy), 1e-9)
    shift = jnp.stack([-uy / length, ux / length], axis=-1) * width
    return RoadEdges(start=jnp.stack([edges.start[1] + shift, edges.start[1]]),
                     end=jnp.stack([edges.end[1] + shift, edges.end[1]]),
                     valid=jnp.stack([edges.valid[1], edges.valid[1]]))


def restricted_edges(edges: RoadEdges, restrict, params: Params) -> RoadEdges:
    """``edges``, or the lane (:func:`lane_line`) where ``restrict``: the car keeps to its lane, and the road rules
    (a closed road ahead, :func:`passage_speed_limit`) stop it behind what blocks the lane."""
    lane = lane_line(edges, params.planner.lane_width)
    return RoadEdges(start=jnp.where(restrict, lane.start, edges.start), end=jnp.where(restrict, lane.end, edges.end),
                     valid=jnp.where(restrict, lane.valid, edges.valid))


def pass_time(distance, relative_speed, accel, top_speed):
    """Time to gain ``distance`` m on a car ahead at ``relative_speed`` (ego minus it) accelerating at ``accel``:
    (√(w² + 2aX) − w)/a, and at least X over the speed ``top_speed`` (v_max minus the car's speed)."""
    accelerating = (safe_sqrt(relative_speed * relative_speed + 2.0 * accel * distance) - relative_speed) / accel
    return jnp.maximum(accelerating, distance / jnp.maximum(top_speed, 0.1))


@pytree_dataclass
class LaneGeometry:
    """What the lane rules and the squeeze plan measure of one decision's scene, whatever their parameters: computed
    once per decision and shared (N rows).

    Attributes:
        direction: the road's world direction at the vehicle (:func:`~jaxavoid.model.road.road_heading`).
        vehicle_right: e_R(p), the vehicle's signed distance to the right edge, m.
        along, forward: (N,) each obstacle's offset q_i − p and velocity u_i along ``direction``.
        left, right: (N,) e_L(q_i), e_R(q_i), each obstacle centre's signed distances to the edges, m.
        sensed: (N,) bool, valid and within the sensing range (surface distance).
        surface: (N,) ‖q_i − p‖ − r_i, m.
    """

    direction: Any
    vehicle_right: Any
    along: Any
    forward: Any
    left: Any
    right: Any
    sensed: Any
    surface: Any


def lane_geometry(position, obstacles: Obstacles, params: Params, edges: RoadEdges, direction) -> LaneGeometry:
    """The :class:`LaneGeometry` of a vehicle at ``position`` among ``obstacles`` at their current positions."""
    cos_d, sin_d = jnp.cos(direction), jnp.sin(direction)
    dx, dy = obstacles.position[:, 0] - position[0], obstacles.position[:, 1] - position[1]
    rooms = jax.vmap(lambda point: side_edge_distances(edges, point))(obstacles.position)
    return LaneGeometry(direction=direction, vehicle_right=side_edge_distances(edges, position)[1],
                        along=cos_d * dx + sin_d * dy,
                        forward=cos_d * obstacles.velocity[:, 0] + sin_d * obstacles.velocity[:, 1],
                        left=rooms[:, 0], right=rooms[:, 1],
                        sensed=sensed_mask(obstacles, position, params.planner.sensing_range),
                        surface=safe_hypot(dx, dy) - obstacles.radius)


def lane_view(position, speed, obstacles: Obstacles, params: Params, edges: RoadEdges, direction,
              margin=None, geometry: LaneGeometry | None = None, closure_margin=None) -> LaneView:
    """Gap acceptance and car following for one vehicle (:class:`LaneView`); ``direction`` the road's world
    direction at the vehicle (:func:`~jaxavoid.model.road.road_heading`), obstacles at their current positions
    q_i with velocities u_i, lanes told by the signed distance e_R to the right edge (N rows).

    Gap acceptance: the blocking row B is the nearest sensed row ahead (along the road) that leaves less than the
    corridor 2·r_v + ``edge_margin`` both to the right edge and to the lane line (grown by the safety margin):
    passing it means leaving the lane. Gaining X = ℓ_B + G_B + r_v +
    ``pass_return`` on it (ℓ the distance along the road, G = r + d_safe; X = 0 without B) takes T
    (:func:`pass_time`, ``pass_accel``), during which the vehicle covers X + w_B·T. An oncoming car j (valid,
    within ``gap_range``, e_R(q_j) > ``lane_width``, closing at c_j = −u_j·dir > 0.5 m/s, not yet passed) moves by
    eq 10 at constant velocity; its slack is ℓ_j − c_j·(T + ``gap_margin``) − (r_j + r_v + d_safe) − (X + w_B·T).
    The lane is also kept while a sensed row ahead closes the road (``LaneView.closed``: less than the corridor plus
    ``passage_slack`` to either edge beside it, grown by the safety margin): it cannot be passed in either lane, and
    swerving before it (a pedestrian crossing from the oncoming lane) only leads into the oncoming lane.

    Car following: behind a car ahead in the lane (sensed, e_R(q_i) − r_i < ``lane_width``, u_i·dir = w_i > 0.5
    m/s), v ≤ w_i + √(2·b·max(g_i − ``follow_buffer``, 0)), g_i its current surface distance, b =
    ``follow_decel`` (below a_max: the tracking law lags behind a cap that falls at a_max).

    ``margin``: d_safe, the clearance the calling planner keeps to obstacles (default the free-sector planner's
    ``planner.safety_margin``; DWA judges its lane with its own ``dwa.safety_margin``). ``geometry``: the scene's
    :func:`lane_geometry` when already measured (``position``, ``edges`` and ``direction`` are then not read).
    ``closure_margin``: the margin (N,) of the closure test alone (default ``margin``; :func:`lane_rules`).
    """
    planner, vehicle = params.planner, params.vehicle
    margin = planner.safety_margin if margin is None else margin
    width, corridor = planner.lane_width, 2.0 * vehicle.radius + planner.edge_margin
    if geometry is None:
        geometry = lane_geometry(position, obstacles, params, edges, direction)
    in_lane = geometry.vehicle_right < width
    along, forward, left_room, right = geometry.along, geometry.forward, geometry.left, geometry.right
    sensed, surface = geometry.sensed, geometry.surface
    grown = obstacles.radius + margin
    blocking = sensed & (along > 0.0) & (right - grown < corridor) & (width - right - grown < corridor)
    nearest = jnp.min(jnp.where(blocking, along, jnp.inf))
    first = blocking & (along == nearest)
    found = jnp.any(blocking)
    carried = jnp.max(jnp.where(first, along + grown, -jnp.inf))
    gain = jnp.where(found, carried + vehicle.radius + planner.pass_return, 0.0)
    lead = jnp.where(found, jnp.maximum(jnp.max(jnp.where(first, forward, -jnp.inf)), 0.0), 0.0)
    time = pass_time(gain, speed - lead, planner.pass_accel, vehicle.max_speed - lead)
    travel = gain + lead * time
    closing = -forward
    oncoming = (obstacles.valid & (surface <= planner.gap_range) & (right > width) & (closing > 0.5)
                & (along + obstacles.radius + vehicle.radius > 0.0))
    reach = obstacles.radius + vehicle.radius + margin
    slack = jnp.where(oncoming, along - closing * (time + planner.gap_margin) - reach - travel, jnp.inf)
    allowed = jnp.all(slack >= 0.0)
    ahead = sensed & (right - obstacles.radius < width) & (forward > 0.5) & (along > 0.0) & in_lane
    cap = forward + stopping_speed(jnp.minimum(surface - vehicle.radius - planner.follow_buffer, 1e6),
                                   planner.follow_decel)
    follow_limit = jnp.min(jnp.where(ahead, cap, jnp.inf))
    closure = grown if closure_margin is None else obstacles.radius + closure_margin
    opening = jnp.where(sensed & (along > 0.0),
                        jnp.maximum(left_room, right) - closure - corridor - planner.passage_slack, jnp.inf)
    closed = jnp.any(opening < 0.0)
    return LaneView(in_lane=in_lane, slack=slack, allowed=allowed, restrict=in_lane & ~(allowed & ~closed),
                    follow_limit=follow_limit, opening=opening, closed=closed)


def soft_restriction(view: LaneView, params: Params, closure: bool = True):
    """The relaxed gap acceptance: the weight that the lane is kept, [in lane]·(1 − Π_j σ(slack_j / s)·Π_i
    σ(opening_i / s)), s = ``relaxation.gap_softness`` (+inf: factor 1); it tends to ``view.restrict`` as s → 0.
    ``closure=False`` leaves the openings out: the weight then tends to [in lane]·[not allowed]."""
    softness = params.relaxation.gap_softness
    rows = jnp.concatenate([view.slack, view.opening]) if closure else view.slack
    scaled = jnp.minimum(rows, CLEARANCE_CAP) / softness
    allowed = product(jax.nn.sigmoid(scaled))
    return jnp.where(view.in_lane, 1.0 - allowed, 0.0)


@pytree_dataclass
class SqueezePlan:
    """A lateral plan past parked obstacles beside which the vehicle fits, but not with the safety margin
    (``tests/closed_loop_spec.md``, "Squeezing past"; N rows).

    Attributes:
        squeezable: (N,) bool, sensed rows at rest whose larger room beside them fits the vehicle with
            ``squeeze_clearance`` on each side but closes the road with the safety margin.
        margin: (N,) the safety margin that leaves each squeezable row's passage open by ``SQUEEZE_OPENING``
            (negative for a passage narrower than the corridor plus ``passage_slack``); d_safe for the other rows.
        passed: (N,) bool, squeezable rows not ahead of the vehicle (along ≤ 0): they keep the fitted margin.
        active: bool, a squeezable row is ahead within ``squeeze_range`` (or beside the vehicle).
        own_lane: bool, active and the pass line keeps the vehicle's disc in its lane (y* + r_v ≤ ``lane_width``):
            such a squeeze never meets the oncoming traffic, so gap acceptance does not judge it.
        direction: world direction toward the pass line of the nearest such row.
        left_room, right_room: (N,) each row's rooms ℓ_i, ϱ_i over its chain (:func:`~jaxavoid.model.road.
            chain_rooms`), whatever the plan's rows: :func:`stuck_pass`'s plan of the same scene reads them.
    """

    squeezable: Any
    margin: Any
    passed: Any
    active: Any
    own_lane: Any
    direction: Any
    left_room: Any
    right_room: Any


# The fitted margin leaves a squeezed passage this much open (m): the road rules compare the same rooms with the
# corridor, and a margin fitted exactly would leave each comparison to rounding.
SQUEEZE_OPENING = 0.05


def squeeze_plan(position, obstacles: Obstacles, params: Params, edges: RoadEdges, direction,
                 geometry: LaneGeometry | None = None, *, open_passages: bool = False,
                 rooms: tuple | None = None) -> SqueezePlan:
    """The pass line past the nearest squeezable row for one vehicle (:class:`SqueezePlan`); ``direction`` the
    road's world direction at the vehicle (:func:`~jaxavoid.model.road.road_heading`), obstacles at their current
    positions q_i (N rows).

    With e_L, e_R the signed distances to the left and right edge, a row's rooms are ℓ_i and ϱ_i, the least
    e_L(q_j) − r_j and e_R(q_j) − r_j over its chain of parked rows (:func:`~jaxavoid.model.road.chain_rooms`;
    the row alone when none stands within 2·(r_v + ``squeeze_clearance``) of it), its passage g_i = max(ℓ_i, ϱ_i).
    It is *squeezable* when it is sensed, at rest (u_i = 0), g_i ≥ 2·(r_v + ``squeeze_clearance``) and
    f_i = g_i − (2·r_v + ``edge_margin``) − ``passage_slack`` < d_safe:
    with d_safe the closed-road rule closes it, with the margin m_i = f_i − ``SQUEEZE_OPENING`` its passage is
    open (m_i < 0 where the passage is narrower than the corridor and the slack: it still fits the vehicle). The
    nearest squeezable row B ahead (along the road, −(r_B + r_v) < a_B < ``squeeze_range``) sets the pass line,
    the middle of its passage as a distance from the right edge: y* = e_R(q_B) + e_L(q_B) − ℓ_B/2 when ℓ_B ≥ ϱ_B,
    else ϱ_B/2. The vehicle at e_R(p) steers toward it as a pure pursuit of a point D ahead on that line,

        φ = d + atan2(y* − e_R(p), D),   D = max(a_B − r_B − ``squeeze_aim``, ``squeeze_preview``),

    so that, approaching, it aims at the line just before the obstacle and, beside it, holds the line.
    ``geometry``: the scene's :func:`lane_geometry` when already measured. ``open_passages``: rows whose passage
    is open with d_safe count too (f_i ≥ d_safe; their ``margin`` is then f_i − ``SQUEEZE_OPENING`` as well): the
    pass line for a car that has no free sector beside such a row (spec "Squeezing past", 8). ``rooms``: the
    scene's chain rooms (``SqueezePlan.left_room``, ``right_room`` of a plan of the same scene) when already linked.
    """
    planner, vehicle = params.planner, params.vehicle
    corridor = 2.0 * vehicle.radius + planner.edge_margin
    if geometry is None:
        geometry = lane_geometry(position, obstacles, params, edges, direction)
    along, sensed = geometry.along, geometry.sensed
    still = (obstacles.velocity[:, 0] == 0.0) & (obstacles.velocity[:, 1] == 0.0)
    width = 2.0 * (vehicle.radius + planner.squeeze_clearance)
    if rooms is None:
        rooms = chain_rooms(obstacles.position, obstacles.radius, sensed & still, geometry.left - obstacles.radius,
                            geometry.right - obstacles.radius, width)
    left_room, right_room = rooms
    passage = jnp.maximum(left_room, right_room)
    fit = passage - corridor - planner.passage_slack
    squeezable = sensed & still & (passage >= width)
    if not open_passages:
        squeezable = squeezable & (fit < planner.safety_margin)
    near = squeezable & (along > -(obstacles.radius + vehicle.radius)) & (along < planner.squeeze_range)
    first = near & (along == jnp.min(jnp.where(near, along, jnp.inf)))
    active = jnp.any(near)
    line = jnp.where(left_room >= right_room, geometry.right + geometry.left - 0.5 * left_room, 0.5 * right_room)
    # Finite stand-ins where no row is chosen keep the unused branch's gradients finite.
    target = jnp.max(jnp.where(first, line, -CLEARANCE_CAP))
    front = jnp.max(jnp.where(first, along - obstacles.radius, -CLEARANCE_CAP))
    offset = jnp.where(active, target - geometry.vehicle_right, 0.0)
    preview = jnp.maximum(jnp.where(active, front - planner.squeeze_aim, 0.0), planner.squeeze_preview)
    margin = jnp.where(squeezable, fit - SQUEEZE_OPENING, planner.safety_margin)
    return SqueezePlan(squeezable=squeezable, margin=margin,
                       passed=squeezable & (along <= 0.0), active=active,
                       own_lane=active & (target + vehicle.radius <= planner.lane_width),
                       direction=direction + jnp.arctan2(offset, preview), left_room=left_room, right_room=right_room)


def holds_direction(rows: ObstacleRows, angle):
    """(N,) whether each row's interval [low, high] holds the vehicle-frame ``angle`` (taken modulo 2π)."""
    angle = wrap_angle(angle)
    return functools.reduce(jnp.logical_or, [(rows.low <= a) & (a <= rows.high)
                                             for a in (angle, angle + TWO_PI, angle - TWO_PI)])


def stuck_pass(position, heading, obstacles: Obstacles, params: Params, edges: RoadEdges, geometry: LaneGeometry,
               lane: LaneView, plain: ObstacleRows, rooms: tuple | None = None):
    """Spec "Squeezing past", 8: the pass line for a car on a road that has no free sector while a parked row
    whose passage fits it is near ahead, open with the safety margin or not (:func:`squeeze_plan` with
    ``open_passages``); (plan, passes). A passage open with d_safe can still leave no free sector: the disc grown by
    d_safe and the edge widened by r_v + ``edge_margin`` within the look-ahead leave a gap narrower than θ_min seen
    from a car that is not yet on the passage's line, and the car braked along the road into the parked car
    beside it. It passes when the lane is not kept (``lane.restrict``) and no other sensed row's step 1 interval
    (``plain``: the full safety margin, without the road's widening) holds the pass line's direction, as for
    squeezing. ``obstacles``: as the planner sees them after the lane rules; ``params``: before the squeeze's
    margins; ``geometry``: the decision's :func:`lane_geometry`; ``plain`` may be the rows of the obstacles before
    the lane rules (returning only hides rows: a row's interval does not depend on its validity). ``rooms``: the
    decision's chain rooms, from its squeeze plan (the chains link rows by their discs, whatever their validity)."""
    plan = squeeze_plan(position, obstacles, params, edges, geometry.direction, geometry, open_passages=True,
                        rooms=rooms)
    held = jnp.any(plain.sensed & obstacles.valid & ~plan.squeezable & holds_direction(plain, plan.direction - heading))
    return plan, plan.active & ~lane.restrict & ~held


def road_speed_limit(heading, rows: ObstacleRows, params: Params, edges, lane: LaneView | None, kept=None):
    """The road's speed caps: a closed road ahead (:func:`passage_speed_limit`, braking at ``follow_decel`` to
    ``wait_buffer`` where the lane is ``kept``) and car following (``lane.follow_limit``); None without edges."""
    if lane is None:
        return passage_speed_limit(heading, rows, params, edges)
    kept = lane.restrict if kept is None else kept
    planner = params.planner
    decel = jnp.where(kept, planner.follow_decel, params.vehicle.max_accel)
    buffer = jnp.where(kept, planner.wait_buffer, planner.stop_buffer)
    return jnp.minimum(passage_speed_limit(heading, rows, params, edges, decel, buffer), lane.follow_limit)


def squeeze_approach_limit(squeeze: SqueezePlan, obstacles: Obstacles, params: Params, geometry: LaneGeometry):
    """The speed from which the vehicle slows at ``follow_decel`` to ``squeeze_speed`` by the time a squeezable
    row ahead or beside it is within ``squeeze_range`` of its front, √(v_q² + 2·b·max(a_i − r_i − r_v − s_q, 0)),
    m/s (+inf without one, or with squeezing off: s_q = 0): the car that no longer waits for a squeezable row
    (:func:`lane_rules`) is at the squeeze speed when the squeeze can begin, not braking into it (the low-level loop
    lags V_ref by about b/k_a, and the car reached the parked car above ``squeeze_speed``)."""
    planner = params.planner
    ahead = squeeze.squeezable & (geometry.along > -(obstacles.radius + params.vehicle.radius)) & (
        planner.squeeze_range > 0)
    room = jnp.maximum(geometry.along - obstacles.radius - params.vehicle.radius - planner.squeeze_range, 0.0)
    cap = safe_sqrt(planner.squeeze_speed * planner.squeeze_speed + 2.0 * planner.follow_decel * room)
    return jnp.min(jnp.where(ahead, cap, jnp.inf))


def lane_rules(situation: Situation, params: Params, edges, geometry: LaneGeometry | None = None,
               squeeze: SqueezePlan | None = None):
    """On a road: the lane rules' judgement (:func:`~jaxavoid.planners.road_rules.lane_view`, the road's direction
    from :func:`~jaxavoid.model.road.road_heading`) and the situation the planner then sees; (None, situation)
    without edges. Out of its lane with an oncoming car whose slack is negative, returning has priority: such cars
    keep to their lane and do not react, so braking for them there only waits for them; they leave the planner's
    rows, and the car steers back toward its sub-target in its lane. ``geometry``: the situation's
    :func:`lane_geometry` when already measured. ``squeeze``: the decision's :func:`squeeze_plan`; while squeezing
    is on (``squeeze_range`` > 0) a squeezable row is judged by the closure test with its fitted margin, whether the
    car squeezes now or not: the car can pass it by squeezing, so it closes nothing (with d_safe a squeezable row
    more than ``squeeze_range`` ahead kept the car in its lane behind a parked car it could pass, and it waited
    there until the time ran out)."""
    if edges is None:
        return None, situation
    state, obstacles = situation.state, situation.obstacles
    if geometry is None:
        geometry = lane_geometry(state.position, obstacles, params, edges,
                                 road_heading(edges, state.position, state.heading))
    closure = None if squeeze is None else jnp.where(squeeze.squeezable & (params.planner.squeeze_range > 0),
                                                     squeeze.margin, params.planner.safety_margin)
    lane = lane_view(state.position, state.speed, obstacles, params, edges, geometry.direction, geometry=geometry,
                     closure_margin=closure)
    if squeeze is not None:
        lane = dataclasses.replace(lane, follow_limit=jnp.minimum(lane.follow_limit, squeeze_approach_limit(
            squeeze, obstacles, params, geometry)))
    returning = ~lane.in_lane & (lane.slack < 0.0)
    seen = dataclasses.replace(obstacles, valid=obstacles.valid & ~returning)
    return lane, dataclasses.replace(situation, obstacles=seen)


def gap_walls(obstacles: Obstacles, edges: RoadEdges, width) -> Obstacles:
    """The rows at rest (N rows, the others invalid), then walls in the gaps too narrow to pass (2N rows, left then
    right): for each row at rest, on each side where it leaves a gap g ∈ (0, ``width``) to that edge, a disc of radius
    g about the edge point beside it (along the road's normal), which fills the gap; the other rows invalid. What
    DWA's curve clearance sees (``dwa.curve_blend``)."""
    q = obstacles.position
    heading = jax.vmap(road_heading, in_axes=(None, 0, None))(edges, q, 0.0)
    normal = jnp.stack([-jnp.sin(heading), jnp.cos(heading)], axis=-1)  # (N, 2), to the left
    rooms = jax.vmap(lambda point: side_edge_distances(edges, point))(q)  # (N, 2): left, right
    gap, parked = rooms - obstacles.radius[:, None], obstacles.valid & jnp.all(obstacles.velocity == 0.0, axis=-1)
    walls = [Obstacles(q, obstacles.velocity, obstacles.radius, parked)] + [
        Obstacles(q + sign * rooms[:, side, None] * normal, jnp.zeros_like(q), gap[:, side],
                  parked & (gap[:, side] > 0.0) & (gap[:, side] < width)) for side, sign in ((0, 1.0), (1, -1.0))]
    return jax.tree_util.tree_map(lambda *rows: jnp.concatenate(rows), *walls)


def with_margin(params: Params, margin) -> Params:
    """``params`` with the planner's safety margin replaced by ``margin`` ((N,): one per obstacle row)."""
    return dataclasses.replace(params, planner=dataclasses.replace(params.planner, safety_margin=margin))
