"""Free sectors and the choice of the avoidance direction (paper §1.4, eq 18–20).

All angles here are in the vehicle frame (relative to the heading θ, counter-clockwise = left) unless a name
says *world*. For one vehicle and N obstacle rows:

1. Each sensed obstacle, at its position predicted for the time the vehicle needs to reach it (eq 10), enlarged
   by the vehicle radius and the safety margin (R_i = r_i + r_v + d_safe), blocks the angles
   [β_i − γ_i, β_i + γ_i], γ_i = asin(min(1, R_i / d_i)) (as in VFH+). A shifted copy (β_i ∓ 2π) of every
   interval handles fields of view wider than π.
2. Intervals are clipped to the field of view [−F/2, F/2], sorted by their start, and merged with a running
   maximum of their ends: the free sectors are exactly the gaps between the merged intervals (2N + 1 slots,
   most of them empty). O(N log N), exact, and the boundaries θ_r < θ_l are smooth in the obstacle positions.
3. A gap of width θ = θ_l − θ_r gives no candidate when θ ≤ θ_min, its midline (θ_l + θ_r)/2 when
   θ_min < θ < θ_mid (narrow, eq 18), and both boundaries θ_l, θ_r when θ ≥ θ_mid (wide, eq 19). With the
   paper's rule (``candidates="nearest"``) only the free sector nearest the sub-target direction φ_T on the left
   and the one nearest on the right contribute; ``"all"`` lets every free sector contribute. The sub-target
   direction itself is a candidate when it lies inside a free sector (*addition*, the VFH+ rule).
4. Each candidate φ_c costs C = k1·Δ(φ_c, φ_T) + k2·Δ(φ_c, φ_{s−1}) + k3·Δ(φ_c, φ_v) (eq 20), minus
   ``side_bias``·φ_c to break exact symmetric ties; the cheapest wins (hard argmin, first index among ties).
   With no candidate the previous direction is kept and the vehicle brakes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid._pytree import pytree_dataclass
from jaxavoid.geometry import TWO_PI, angle_difference, safe_atan2, safe_norm, wrap_angle
from jaxavoid.obstacles import Obstacles, predict_positions
from jaxavoid.params import Params


@pytree_dataclass
class SectorAnalysis:
    """Everything the planner computed for one decision (shapes for N obstacle rows, G = 2N + 1 gaps).

    Attributes:
        gap_right, gap_left: (G,) boundaries θ_r ≤ θ_l of each gap, vehicle frame (width ≤ 0: no gap).
        free, narrow, wide, selected: (G,) bool masks.
        candidate_angle: (3G + 1,) candidate directions, vehicle frame: per gap [midline, θ_r, θ_l], then φ_T.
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


def blocked_intervals(position, heading, speed, obstacles: Obstacles, params: Params):
    """Step 1: the (2N,) starts, ends and activity mask of the blocked angle intervals, clipped to the view."""
    planner, vehicle = params.planner, params.vehicle
    current_distance = safe_norm(obstacles.position - position)
    sensed = obstacles.valid & (current_distance - obstacles.radius <= planner.sensing_range)
    predicted = predict_positions(obstacles, position, speed, vehicle.radius, params.tracking.min_steer_speed,
                                  planner.prediction_horizon)
    offset = predicted - position
    distance = safe_norm(offset)
    centre = wrap_angle(safe_atan2(offset[:, 1], offset[:, 0], fallback=heading) - heading)
    enlarged = obstacles.radius + vehicle.radius + planner.safety_margin
    outside = enlarged < distance
    ratio = jnp.where(outside, enlarged / jnp.where(outside, distance, 1.0), 0.0)
    half_width = jnp.where(outside, jnp.arcsin(ratio), 0.5 * jnp.pi)
    centre = jnp.concatenate([centre, centre - TWO_PI * jnp.sign(centre)])
    half_width = jnp.concatenate([half_width, half_width])
    sensed = jnp.concatenate([sensed, sensed])
    half_fov = 0.5 * planner.fov
    start = jnp.maximum(centre - half_width, -half_fov)
    end = jnp.minimum(centre + half_width, half_fov)
    active = sensed & (start < end)
    return jnp.where(active, start, -half_fov), jnp.where(active, end, -half_fov), active


def free_gaps(start, end, half_fov):
    """Step 2: merge the intervals and return the (2N + 1,) gaps (θ_r, θ_l) between them, in angle order.

    Inactive intervals must be passed as the empty interval [−F/2, −F/2]; they sort first and leave empty gaps.
    """
    order = jnp.argsort(start)
    start, end = start[order], end[order]
    reach = jax.lax.associative_scan(jnp.maximum, jnp.maximum(end, -half_fov))
    edge = jnp.broadcast_to(half_fov, (1,)).astype(start.dtype)
    return jnp.concatenate([-edge, reach]), jnp.concatenate([start, edge])


def analyse_sectors(position, heading, speed, obstacles: Obstacles, target_direction, previous_direction,
                    params: Params, *, candidates: str = "nearest") -> SectorAnalysis:
    """Steps 1–4 for one vehicle. Directions ``target_direction`` (φ_T) and ``previous_direction`` (φ_{s−1})
    are world angles; see the module docstring for the rules."""
    planner = params.planner
    start, end, _ = blocked_intervals(position, heading, speed, obstacles, params)
    right, left = free_gaps(start, end, 0.5 * planner.fov)
    width = left - right
    free = width > planner.theta_min
    narrow = free & (width < planner.theta_mid)
    wide = free & (width >= planner.theta_mid)

    target = wrap_angle(target_direction - heading)
    target_free = jnp.any(free & (right <= target) & (target <= left))
    if candidates == "all":
        selected = free
    elif candidates == "nearest":
        left_distance = jnp.where(free & (left >= target), jnp.maximum(right - target, 0.0), jnp.inf)
        right_distance = jnp.where(free & (right <= target), jnp.maximum(target - left, 0.0), jnp.inf)
        gap_index = jnp.arange(width.shape[0])
        nearest_left, nearest_right = jnp.argmin(left_distance), jnp.argmin(right_distance)
        selected = ((gap_index == nearest_left) & jnp.isfinite(left_distance[nearest_left])) | (
            (gap_index == nearest_right) & jnp.isfinite(right_distance[nearest_right])
        )
    else:
        raise ValueError(f"candidates must be 'nearest' or 'all', got {candidates!r}")

    midline = 0.5 * (right + left)
    angle = jnp.concatenate([jnp.stack([midline, right, left], axis=-1).reshape(-1), target[None]])
    valid = jnp.concatenate([
        jnp.stack([narrow & selected, wide & selected, wide & selected], axis=-1).reshape(-1), target_free[None]
    ])
    world = heading + angle
    cost = (
        planner.k1 * angle_difference(world, target_direction)
        + planner.k2 * angle_difference(world, previous_direction)
        + planner.k3 * angle_difference(world, heading)
        - planner.side_bias * angle
    )
    cost = jnp.where(valid, cost, jnp.inf)
    has_candidate = jnp.any(valid)
    chosen = jnp.argmin(cost)
    direction = jnp.where(has_candidate, wrap_angle(heading + angle[chosen]), previous_direction)
    return SectorAnalysis(
        gap_right=right, gap_left=left, free=free, narrow=narrow, wide=wide, selected=selected,
        candidate_angle=angle, candidate_valid=valid, cost=cost, target_free=target_free,
        direction=direction, has_candidate=has_candidate,
    )


def choose_direction(position, heading, speed, obstacles: Obstacles, target_direction, previous_direction,
                     params: Params, *, candidates: str = "nearest"):
    """The paper's choice of direction (eq 18–20, hard argmin). Returns (φ_s world direction, has_candidate)."""
    analysis = analyse_sectors(position, heading, speed, obstacles, target_direction, previous_direction, params,
                               candidates=candidates)
    return analysis.direction, analysis.has_candidate
