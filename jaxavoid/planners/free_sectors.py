"""Free sectors and the choice of the avoidance direction (paper §1.4, eq 18–20).

All angles here are in the vehicle frame (relative to the heading θ, counter-clockwise = left) unless a name
says *world*. For one vehicle and N obstacle rows:

1. Each sensed obstacle, at its position predicted for the time the vehicle needs to reach it (eq 10), enlarged
   by the vehicle radius and the safety margin (R_i = r_i + r_v + d_safe), blocks the angles
   [β_i − γ_i, β_i + γ_i], γ_i = asin(min(1, R_i / d_i)) (as in VFH+). Two *wrap* intervals carry what reaches
   past ±π back into fields of view wider than π.
2. Intervals are clipped to the field of view [−F/2, F/2]; the free sectors are exactly the gaps between them
   (N + 2 slots, most of them empty), computed without sorting. Exact, and the boundaries θ_r < θ_l are smooth
   in the obstacle positions, which matters for gradients (an angular histogram is neither).
3. A gap of width θ = θ_l − θ_r gives no candidate when θ ≤ θ_min, its midline (θ_l + θ_r)/2 when
   θ_min < θ < θ_mid (narrow, eq 18), and both boundaries θ_l, θ_r when θ ≥ θ_mid (wide, eq 19). With the
   paper's rule (``candidates="nearest"``) only the free sector nearest the sub-target direction φ_T on the left
   and the one nearest on the right contribute; ``"all"`` lets every free sector contribute. The sub-target
   direction itself is a candidate when it lies inside a free sector (*addition*, the VFH+ rule).
4. Each candidate φ_c costs C = k1·Δ(φ_c, φ_T) + k2·Δ(φ_c, φ_{s−1}) + k3·Δ(φ_c, φ_v) (eq 20), minus
   ``side_bias``·φ_c to break exact symmetric ties; the cheapest wins (hard argmin; the leftmost among exact
   ties).
   With no candidate the previous direction is kept and the vehicle brakes.

**Planner (eq 18–20).** The free gaps (θ_r, θ_l) are the hard planner's own (:func:`free_gaps`, exact and
smooth in the obstacle positions). With w = ``threshold_width`` and σ the logistic function, a gap of width
θ = θ_l − θ_r > 0 is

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

and the speed reference is V_ref·h (the hard planner brakes, V_ref = 0, without a candidate).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import TWO_PI, angle_difference, arctan2, safe_atan2, wrap_angle
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.obstacles import Obstacles, sensed_predicted_offsets
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.road import edge_rows, obstacle_room, road_heading
from jaxavoid.planners.base import Context, Decision, Planner, Situation, follow_direction, product, soft_argmin
from jaxavoid.planners.road_rules import (
    ObstacleRows,
    close_to_edges,
    holds_direction,
    lane_geometry,
    lane_rules,
    lane_view,
    restricted_edges,
    road_speed_limit,
    soft_restriction,
    squeeze_plan,
    stuck_pass,
    target_reachable,
    with_margin,
)


@pytree_dataclass
class BlockedIntervals:
    """The blocked angle intervals of one decision, vehicle frame, clipped to the view [−W, W], W = F/2.

    Attributes:
        start, end: (N,) one interval per obstacle row; inactive rows (not sensed, or outside the view) hold the
            empty interval [W, W] at the view's left edge, where it can neither cover a point nor close a gap early.
        active: (N,) bool.
        wrap_left_end: the interval [−W, wrap_left_end] re-entering from past +π (−W when empty).
        wrap_right_start: the interval [wrap_right_start, W] re-entering from past −π (W when empty).
    """

    start: Any
    end: Any
    active: Any
    wrap_left_end: Any
    wrap_right_start: Any


@pytree_dataclass
class SectorAnalysis:
    """Everything the planner computed for one decision (N obstacle rows, G = N + 2 gap slots).

    Attributes:
        gap_right, gap_left: (G,) boundaries θ_r ≤ θ_l of each gap slot, vehicle frame (width ≤ 0: no gap).
            Slots: the one opening at the view's right edge, the one opening after the left wrap interval, then
            one opening after each obstacle's interval.
        free, narrow, wide, selected: (G,) bool masks.
        candidate_angle: (3G + 1,) candidate directions, vehicle frame: the G midlines, the G right boundaries,
            the G left boundaries, then the sub-target direction φ_T.
        candidate_valid: (3G + 1,) bool.
        cost: (3G + 1,) eq 20 (+ tie-break); +inf for invalid candidates.
        target_free: bool, φ_T lies in a free sector.
        direction: chosen world direction φ_s (the previous one when there is no candidate).
        has_candidate: bool.
    """

    gap_right: Any
    gap_left: Any
    free: Any
    narrow: Any
    wide: Any
    selected: Any
    candidate_angle: Any
    candidate_valid: Any
    cost: Any
    target_free: Any
    direction: Any
    has_candidate: Any


def obstacle_rows(position, heading, speed, obstacles: Obstacles, params: Params, edges=None) -> ObstacleRows:
    """Step 1's obstacle rows for one vehicle at ``position`` (2,) with world ``heading`` and ``speed``
    (:class:`~jaxavoid.planners.road_rules.ObstacleRows`).

    Obstacle i is sensed when valid and ‖q_i − p‖ − r_i ≤ sensing range. It is seen at q_i + τ_i·u_i with
    τ_i = min(max(‖q_i − p‖ − r_i − r_v, 0) / max(v, v_min), prediction horizon) (eq 10), at centre angle β_i and
    distance d_i in the vehicle frame, and blocks [β_i − γ_i, β_i + γ_i], γ_i = asin(R_i/d_i) (π/2 when d_i ≤ R_i,
    the vehicle inside the enlarged disc). On a road (``edges``) an interval is widened to the view's edge on a
    side where the obstacle leaves no corridor to the road's edge
    (:func:`~jaxavoid.planners.road_rules.close_to_edges`).

    Components are handled separately (x and y, no (…, 2) reductions) and the centre angle comes from rotating
    the offset into the vehicle frame, so no angle needs wrapping: both matter for speed on the CPU.
    """
    planner, vehicle = params.planner, params.vehicle
    ex, ey, sensed = sensed_predicted_offsets(position, speed, obstacles, vehicle.radius, planner.sensing_range,
                                              params.tracking.min_steer_speed, planner.prediction_horizon)
    cos_h, sin_h = jnp.cos(heading), jnp.sin(heading)
    forward, leftward = cos_h * ex + sin_h * ey, cos_h * ey - sin_h * ex
    squared = forward * forward + leftward * leftward
    apart = squared > 1e-18
    centre = jnp.where(apart, arctan2(jnp.where(apart, leftward, 0.0), jnp.where(apart, forward, 1.0)), 0.0)
    enlarged = obstacles.radius + vehicle.radius + planner.safety_margin
    outside = enlarged * enlarged < squared
    tangent_length = jnp.sqrt(jnp.where(outside, squared - enlarged * enlarged, 1.0))
    half_width = jnp.where(outside, arctan2(enlarged, tangent_length), 0.5 * jnp.pi)
    low, high = centre - half_width, centre + half_width
    grown, room, disc = obstacles.radius + planner.safety_margin, None, (low, high)
    if edges is not None:
        room = obstacle_room(edges, jnp.stack([position[0] + ex, position[1] + ey], axis=-1), grown)
        low, high = close_to_edges(low, high, room, params)
    return ObstacleRows(low=low, high=high, sensed=sensed, offset_x=ex, offset_y=ey, grown=grown, room=room,
                        disc_low=disc[0], disc_high=disc[1])


def blocked_intervals(position, heading, speed, obstacles: Obstacles, params: Params, edges=None,
                      rows: ObstacleRows | None = None) -> BlockedIntervals:
    """Step 1 for one vehicle: the obstacle rows (:func:`obstacle_rows`) and, on a road, one row per road
    side (:func:`~jaxavoid.model.road.edge_rows`), clipped to the view. The part of an interval past +π re-enters at
    −π: inside a view of half-width W ≤ π the union of those overhangs is exactly [−W, max_i(β_i + γ_i) − 2π], and
    symmetrically [min_i(β_i − γ_i) + 2π, W], the same blocked set as a copy of every interval shifted by ∓2π.
    ``rows``: step 1's obstacle rows when already computed (:func:`obstacle_rows`)."""
    planner = params.planner
    if rows is None:
        rows = obstacle_rows(position, heading, speed, obstacles, params, edges)
    low, high, sensed = rows.low, rows.high, rows.sensed
    if edges is not None:
        edge_centre, edge_half, edge_sensed = edge_rows(position, heading, speed, edges, params)
        low = jnp.concatenate([low, edge_centre - edge_half])
        high = jnp.concatenate([high, edge_centre + edge_half])
        sensed = jnp.concatenate([sensed, edge_sensed])
    half_fov = 0.5 * planner.fov
    start, end = jnp.maximum(low, -half_fov), jnp.minimum(high, half_fov)
    active = sensed & (start < end)
    wrap_left_end = jnp.minimum(jnp.max(jnp.where(sensed, high, -jnp.inf)) - TWO_PI, half_fov)
    wrap_right_start = jnp.maximum(jnp.min(jnp.where(sensed, low, jnp.inf)) + TWO_PI, -half_fov)
    return BlockedIntervals(
        start=jnp.where(active, start, half_fov), end=jnp.where(active, end, half_fov), active=active,
        wrap_left_end=jnp.maximum(wrap_left_end, -half_fov), wrap_right_start=jnp.minimum(wrap_right_start, half_fov),
    )


def free_gaps(blocked: BlockedIntervals, half_fov, *, unroll: bool = True):
    """Step 2: the free gaps (θ_r, θ_l) between the blocked intervals, exactly, without sorting.

    A gap opens at the view's right edge −W, at the end of the left wrap interval, or at the end of an active
    obstacle interval, unless some interval covers that point; it closes at the nearest interval start at or
    beyond it, or at the left edge W. This is O(N²) comparisons, which vectorise far better than a sort, and gives
    the same set of gaps as sorting the starts and merging with a running maximum of the ends. Slots that hold no
    gap get width 0. Returns (right, left), each (N + 2,), for one vehicle.

    An opening o is covered by row j when s_j ≤ o < e_j, and row j can close its gap when s_j ≥ o; both tests fold
    into one value per pair, s_j when s_j ≥ o, −∞ when row j covers o, W otherwise, whose minimum over the rows is
    the closing point, or −∞ for a covered opening (at s_j = o either reading gives a gap of width 0). Inactive rows
    hold [W, W] and contribute W, so no mask enters.

    ``unroll`` only chooses how XLA sees the same arithmetic, with identical results. Unrolled (the default), the
    rows are N elementwise passes over the (N + 2,) openings: on the CPU the hard planner runs about twice as fast
    as with the (N + 2, N) matrix and its row reduction. The relaxed planner, whose many smooth consumers of the
    gaps make XLA recompute the unrolled chain in each of them, is faster with the matrix (``unroll=False``): 1.6
    against 1.9 µs per vehicle-step forward and 8.5 against 10.2 µs for ``value_and_grad``, measured in one process
    (``sweeps/tune.py --gradient-cost`` times the relaxed objective).
    """
    start, end, active = blocked.start, blocked.end, blocked.active
    left_end, right_start = blocked.wrap_left_end, blocked.wrap_right_start
    opening = jnp.concatenate([jnp.stack([-half_fov, left_end]).astype(start.dtype), end])
    can_open = jnp.concatenate([jnp.ones((1,), bool), (left_end > -half_fov)[None], active])
    covered = (opening < left_end) | ((right_start <= opening) & (opening < half_fov))
    closing = jnp.where(covered, -jnp.inf, jnp.where(right_start >= opening, right_start, half_fov))

    def closing_by(row_start, row_end, point):
        return jnp.where(row_start >= point, row_start, jnp.where(point < row_end, -jnp.inf, half_fov))

    if unroll:
        for row in range(start.shape[-1]):
            closing = jnp.minimum(closing, closing_by(start[row], end[row], opening))
    else:
        closing = jnp.minimum(closing, jnp.min(closing_by(start[None, :], end[None, :], opening[:, None]), axis=1))
    return opening, jnp.where(can_open & (closing > -jnp.inf), closing, opening)


def candidate_cost(angle, target, previous, planner):
    """Eq 20 plus the tie-break, C = k1·Δ(φ_c, φ_T) + k2·Δ(φ_c, φ_{s−1}) + k3·Δ(φ_c, φ_v) − side_bias·φ_c, for
    candidate angles ``angle`` (any shape), all three directions relative to the heading (vehicle frame)."""
    # Candidates are within [−π, π] of the heading, so Δ(θ + c, θ) = |c| needs no wrapping.
    return (
        planner.k1 * angle_difference(angle, target)
        + planner.k2 * angle_difference(angle, previous)
        + planner.k3 * jnp.abs(angle)
        - planner.side_bias * angle
    )


def analyse_sectors(position, heading, speed, obstacles: Obstacles, target_direction, previous_direction,
                    params: Params, *, candidates: str = "nearest", edges=None, target_distance=None,
                    rows: ObstacleRows | None = None) -> SectorAnalysis:
    """Steps 1–4 for one vehicle. Directions ``target_direction`` (φ_T) and ``previous_direction`` (φ_{s−1})
    are world angles; see the module docstring for the rules. ``rows``: step 1's obstacle rows when the caller
    has them (:func:`obstacle_rows`)."""
    planner = params.planner
    if rows is None:
        rows = obstacle_rows(position, heading, speed, obstacles, params, edges)
    right, left = free_gaps(blocked_intervals(position, heading, speed, obstacles, params, edges, rows),
                            0.5 * planner.fov)
    width = left - right
    free = width > planner.theta_min
    narrow = free & (width < planner.theta_mid)
    wide = free & (width >= planner.theta_mid)

    target = wrap_angle(target_direction - heading)
    target_free = jnp.any(free & (right <= target) & (target <= left))
    if edges is not None and target_distance is not None:
        target_free = target_free | target_reachable(position, heading, speed, rows, target, target_distance,
                                                     params, edges, obstacles)
    if candidates == "all":
        selected = free
    elif candidates == "nearest":
        left_distance = jnp.where(free & (left >= target), jnp.maximum(right - target, 0.0), jnp.inf)
        right_distance = jnp.where(free & (right <= target), jnp.maximum(target - left, 0.0), jnp.inf)
        # Comparing with the minimum instead of an argmin (slow on the CPU); two distinct gaps at exactly the same
        # distance would both be selected, which only happens for duplicated obstacles (identical candidates).
        selected = (jnp.isfinite(left_distance) & (left_distance == jnp.min(left_distance))) | (
            jnp.isfinite(right_distance) & (right_distance == jnp.min(right_distance)))
    else:
        raise ValueError(f"candidates must be 'nearest' or 'all', got {candidates!r}")

    previous = previous_direction - heading
    # The four candidate groups of step 3, costed and minimised group by group: a concatenation of them inside the
    # cost computation makes XLA:CPU emit one slow gather-like loop over all 3G + 1 candidates (measured).
    groups = ((0.5 * (right + left), narrow & selected), (right, wide & selected), (left, wide & selected),
              (target, target_free))
    costs = [jnp.where(valid, candidate_cost(angle, target, previous, planner), jnp.inf) for angle, valid in groups]
    lowest = functools.reduce(jnp.minimum, [jnp.min(cost) for cost in costs])
    has_candidate = jnp.isfinite(lowest)
    # The cheapest candidate, without an argmin: among exact ties (duplicated candidates, or a symmetric scene
    # with side_bias = 0) the leftmost angle wins.
    best = functools.reduce(jnp.maximum, [jnp.max(jnp.where(cost == lowest, angle, -jnp.inf))
                                          for (angle, _), cost in zip(groups, costs, strict=True)])
    # Without a candidate the car brakes; on a road it steers along the road meanwhile, never off it.
    fallback = previous_direction if edges is None else road_heading(edges, position, previous_direction)
    direction = jnp.where(has_candidate, wrap_angle(heading + best), fallback)
    return SectorAnalysis(
        gap_right=right, gap_left=left, free=free, narrow=narrow, wide=wide, selected=selected,
        candidate_angle=jnp.concatenate([jnp.atleast_1d(angle) for angle, _ in groups]),
        candidate_valid=jnp.concatenate([jnp.atleast_1d(valid) for _, valid in groups]),
        cost=jnp.concatenate([jnp.atleast_1d(cost) for cost in costs]), target_free=target_free,
        direction=direction, has_candidate=has_candidate,
    )


def choose_direction(position, heading, speed, obstacles: Obstacles, target_direction, previous_direction,
                     params: Params, *, candidates: str = "nearest"):
    """The paper's choice of direction (eq 18–20, hard argmin). Returns (φ_s world direction, has_candidate)."""
    analysis = analyse_sectors(position, heading, speed, obstacles, target_direction, previous_direction, params,
                               candidates=candidates)
    return analysis.direction, analysis.has_candidate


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


def _unshadowed(free, distance):
    """Weight that no free gap lies closer than gap k in order of ``distance`` (+inf: gap k is not on this side):
    Π_{j: d_j < d_k}(1 − f_j), so that f_k times it is the weight of "gap k is the first free gap". Equal
    distances do not shadow each other (the hard rule selects both)."""
    on_side = jnp.isfinite(distance)
    closer = on_side[None, :] & (distance[None, :] < distance[:, None])  # [k, j]: j is closer than k
    shadow = product(jnp.where(closer, 1.0 - free[None, :], 1.0), axis=1)
    return jnp.where(on_side, shadow, 0.0)


def soft_sector_choice(position, heading, speed, obstacles: Obstacles, target_direction, previous_direction,
                       params: Params, *, candidates: str = "nearest", edges=None,
                       rows: ObstacleRows | None = None) -> SoftChoice:
    """The relaxed eq 18–20 for one vehicle (module docstring); arguments as :func:`analyse_sectors`."""
    planner, relax = params.planner, params.relaxation
    right, left = free_gaps(blocked_intervals(position, heading, speed, obstacles, params, edges, rows),
                            0.5 * planner.fov, unroll=False)
    width = left - right
    exists = width > 0.0  # empty slots (width 0) are no gaps at all, whatever the temperature
    sharpness = 1.0 / relax.threshold_width
    free = jnp.where(exists, jax.nn.sigmoid((width - planner.theta_min) * sharpness), 0.0)
    wide = free * jax.nn.sigmoid((width - planner.theta_mid) * sharpness)
    narrow = free - wide

    target = wrap_angle(target_direction - heading)
    inside = jax.nn.sigmoid((target - right) * sharpness) * jax.nn.sigmoid((left - target) * sharpness)
    target_free = 1.0 - product(1.0 - free * inside)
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
    has_weight = 1.0 - product(1.0 - weight)
    fallback = previous if edges is None else wrap_angle(road_heading(edges, position, previous_direction) - heading)
    mean_x = has_weight * jnp.sum(probability * jnp.cos(angle)) + (1.0 - has_weight) * jnp.cos(fallback)
    mean_y = has_weight * jnp.sum(probability * jnp.sin(angle)) + (1.0 - has_weight) * jnp.sin(fallback)
    relative = safe_atan2(mean_y, mean_x, fallback=previous)
    return SoftChoice(direction=wrap_angle(heading + relative), has_weight=has_weight, candidate_angle=angle,
                      candidate_weight=weight, probability=probability)


def squeeze_rules(situation: Situation, params: Params, edges):
    """On a road: the squeeze plan (:func:`~jaxavoid.planners.road_rules.squeeze_plan`), whether the car squeezes
    now, the parameters the rest of the decision sees (a safety margin per obstacle row), the scene's
    :func:`~jaxavoid.planners.road_rules.lane_geometry`, for the lane rules, and the obstacle rows with ``params``
    (the full safety margin, no road), which :func:`~jaxavoid.planners.road_rules.stuck_pass` reads too;
    (None, False, params, None, None) off road.

    The car squeezes when a squeezable row is near ahead, the lane rules let it leave its lane (out of it, or gap
    acceptance with the full safety margin and the top speed capped at ``squeeze_speed`` allows the pass, or the
    pass line keeps it in its lane; and, with the fitted margins, nothing closes the road ahead: lane_view), and no
    other sensed row's step 1 interval (eq 10's prediction, the full safety margin, without the road's widening)
    holds the pass line's direction: a pedestrian or a car in the way is waited for as before. While it squeezes,
    the squeezable rows are seen with their fitted margins (the road rules then find their passages open; the
    direction is the pass line's, so their free-sector intervals do not matter). Squeezable rows it has passed
    keep their fitted margin, at least 0, at every step: with d_safe their room to the edge is below the corridor,
    and :func:`~jaxavoid.planners.road_rules.close_to_edges` would close every direction on that side."""
    if edges is None:
        return None, False, params, None, None
    state, obstacles = situation.state, situation.obstacles
    road = road_heading(edges, state.position, state.heading)
    geometry = lane_geometry(state.position, obstacles, params, edges, road)
    squeeze = squeeze_plan(state.position, obstacles, params, edges, road, geometry)
    plain = obstacle_rows(state.position, state.heading, state.speed, obstacles, params)
    held = holds_direction(plain, squeeze.direction - state.heading)
    slow = dataclasses.replace(params, vehicle=dataclasses.replace(
        params.vehicle, max_speed=jnp.minimum(params.vehicle.max_speed, params.planner.squeeze_speed)))
    gap = lane_view(state.position, state.speed, obstacles, slow, edges, road, geometry=geometry)
    fitted = lane_view(state.position, state.speed, obstacles, with_margin(params, squeeze.margin), edges, road,
                       geometry=geometry)
    leaves = gap.in_lane & (fitted.closed | (~gap.allowed & ~squeeze.own_lane))
    squeezing = squeeze.active & ~leaves & ~jnp.any(plain.sensed & ~squeeze.squeezable & held)
    kept = jnp.where(squeeze.passed, jnp.maximum(squeeze.margin, 0.0), params.planner.safety_margin)
    return squeeze, squeezing, with_margin(params, jnp.where(squeezing, squeeze.margin, kept)), geometry, plain


def hard_decision(situation: Situation, own, params: Params, context: Context, config: SimConfig, *,
                  choose=None) -> Decision:
    """The paper's decision (eq 18–20, hard argmin), then the tracking law toward φ_s (eq 6–7). ``own`` is
    ``params.planner``. It deviates when φ_s is more than ``config.avoid_tolerance`` from φ_T: with every angle
    free φ_T is a candidate, and eq 20 gives every other candidate a cost at least (k1 − k2 − k3)·Δ(φ_c, φ_T)
    higher, so φ_T is the unobstructed choice whenever k1 ≥ k2 + k3, as in the defaults and VFH+. On a road, where
    gap acceptance refuses to leave the lane, the lane line is the road's left edge (:mod:`~jaxavoid.planners.
    road_rules`). ``choose(sectors) -> φ_s``, when given, replaces eq 19–20's choice and nothing else (a learned
    policy's aim: :mod:`~jaxavoid.planners.policy`'s ``"free_direction"``)."""
    road, plain_params = context.edges, params
    squeeze, squeezing, params, geometry, plain = squeeze_rules(situation, params, road)
    lane, situation = lane_rules(situation, params, road, geometry, squeeze)
    state = situation.state
    edges = road if lane is None else restricted_edges(road, lane.restrict, params)
    rows = obstacle_rows(state.position, state.heading, state.speed, situation.obstacles, params, edges)
    sectors = analyse_sectors(state.position, state.heading, state.speed, situation.obstacles,
                              situation.target_direction, situation.previous_direction, params,
                              candidates=config.candidates, edges=edges, target_distance=situation.rho, rows=rows)
    has_candidate, direction = sectors.has_candidate, sectors.direction if choose is None else choose(sectors)
    limit = road_speed_limit(state.heading, rows, params, edges, lane)
    if squeeze is not None:  # squeezing past a parked obstacle: its pass line replaces the free-sector choice
        direction = jnp.where(squeezing, squeeze.direction, direction)
        has_candidate = has_candidate | squeezing
        limit = jnp.where(squeezing, jnp.minimum(limit, params.planner.squeeze_speed), limit)
        stuck, passes = stuck_pass(state.position, state.heading, situation.obstacles, plain_params, road, geometry,
                                   lane, plain, (squeeze.left_room, squeeze.right_room))
        passes = passes & ~has_candidate
        direction = jnp.where(passes, stuck.direction, direction)
        has_candidate = has_candidate | passes
        limit = jnp.where(passes, jnp.minimum(limit, params.planner.squeeze_speed), limit)
    deviates = angle_difference(direction, situation.target_direction) > config.avoid_tolerance
    # Kept to its lane, the car without a candidate still drives on along the lane up to the road rules' caps:
    # whatever stands in the lane closes it, and the closed-road cap stops the car behind it.
    moves = has_candidate if lane is None else has_candidate | lane.restrict
    control = follow_direction(situation, direction, moves, params, speed_limit=limit)
    return Decision(control=control, direction=direction, has_candidate=has_candidate,
                    deviates=deviates, diagnostics=sectors)


def _relaxed_on(situation: Situation, params: Params, config: SimConfig, edges, lane, kept=False):
    """The relaxed choice and its control with the road ``edges`` (SoftChoice, Control), ``kept``: the lane's."""
    state = situation.state
    rows = obstacle_rows(state.position, state.heading, state.speed, situation.obstacles, params, edges)
    soft = soft_sector_choice(state.position, state.heading, state.speed, situation.obstacles,
                              situation.target_direction, situation.previous_direction, params,
                              candidates=config.candidates, edges=edges, rows=rows)
    limit = road_speed_limit(state.heading, rows, params, edges, lane, kept)
    weight = 1.0 if kept else soft.has_weight  # kept to its lane the car drives on up to the caps, as the hard one
    return soft, follow_direction(situation, soft.direction, True, params, speed_weight=weight, speed_limit=limit)


def relaxed_decision(situation: Situation, own, params: Params, context: Context, config: SimConfig) -> Decision:
    """The relaxed decision: the soft argmin direction, V_ref·h; has_candidate is h > ½, and deviates compares φ_s
    with φ_T (a diagnostic: the relaxed metrics judge nothing). On a road the decisions with the road's edges and
    with the lane's are blended by the soft gap acceptance's weight k (:func:`~jaxavoid.planners.road_rules.
    soft_restriction`): the controls linearly, the directions as unit vectors, h linearly."""
    edges, plain_params = context.edges, params
    squeeze, squeezing, params, geometry, plain = squeeze_rules(situation, params, edges)
    lane, situation = lane_rules(situation, params, edges, geometry, squeeze)
    soft, control = _relaxed_on(situation, params, config, edges, lane)
    if lane is not None:
        keep = soft_restriction(lane, params)
        kept, kept_control = _relaxed_on(situation, params, config, restricted_edges(edges, True, params), lane,
                                         True)
        control = jax.tree_util.tree_map(lambda road, own_lane: (1.0 - keep) * road + keep * own_lane,
                                         control, kept_control)
        x = (1.0 - keep) * jnp.cos(soft.direction) + keep * jnp.cos(kept.direction)
        y = (1.0 - keep) * jnp.sin(soft.direction) + keep * jnp.sin(kept.direction)
        soft = dataclasses.replace(soft, direction=safe_atan2(y, x, fallback=soft.direction),
                                   has_weight=(1.0 - keep) * soft.has_weight + keep * kept.has_weight)
    if squeeze is not None:  # squeezing: the hard planner's pass line, a switch as returning's is
        state = situation.state
        road = restricted_edges(edges, lane.restrict, params)
        rows = obstacle_rows(state.position, state.heading, state.speed, situation.obstacles, params, road)
        limit = jnp.minimum(road_speed_limit(state.heading, rows, params, road, lane), params.planner.squeeze_speed)
        passing = follow_direction(situation, squeeze.direction, True, params, speed_limit=limit)
        control = jax.tree_util.tree_map(lambda own, past: jnp.where(squeezing, past, own), control, passing)
        soft = dataclasses.replace(soft, direction=jnp.where(squeezing, squeeze.direction, soft.direction),
                                   has_weight=jnp.where(squeezing, 1.0, soft.has_weight))
        stuck, passes = stuck_pass(state.position, state.heading, situation.obstacles, plain_params, edges,
                                   geometry, lane, plain, (squeeze.left_room, squeeze.right_room))
        passes = passes & (soft.has_weight <= 0.5)  # the hard rule's "no candidate": a switch, as squeezing
        passing = follow_direction(situation, stuck.direction, True, params, speed_limit=limit)
        control = jax.tree_util.tree_map(lambda own, past: jnp.where(passes, past, own), control, passing)
        soft = dataclasses.replace(soft, direction=jnp.where(passes, stuck.direction, soft.direction),
                                   has_weight=jnp.where(passes, 1.0, soft.has_weight))
    deviates = angle_difference(soft.direction, situation.target_direction) > config.avoid_tolerance
    return Decision(control=control, direction=soft.direction, has_candidate=soft.has_weight > 0.5,
                    deviates=deviates, diagnostics=soft)


PLANNER = Planner(name="paper", description="paper (free sectors)", parameters=lambda params: params.planner,
                  hard=hard_decision, relaxed=relaxed_decision)
