"""The road rules of the paper's planner (``tests/closed_loop_spec.md``, "Road edges", free sectors 5–7): what the
free-sector search (:mod:`jaxavoid.planners.free_sectors`, eq 18–20) cannot see by itself on a road.

- :func:`close_to_edges`: an obstacle that leaves no corridor to an edge blocks every direction past it on that side;
- :func:`target_reachable`: the sub-target direction is judged as far as the sub-target, not the edges' look-ahead;
- :func:`passage_speed_limit`: the speed from which the vehicle can still stop before a closed road.

All of them act only on a road (``edges`` not None); step 1's obstacle rows (:class:`ObstacleRows`, N rows) are
shared with the sector analysis.
"""

from __future__ import annotations

import functools
from typing import Any

import jax.numpy as jnp

from jaxavoid.core.geometry import TWO_PI
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.params import Params
from jaxavoid.model.road import closed_distance, edge_lookahead, edge_rows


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
    """

    low: Any
    high: Any
    sensed: Any
    offset_x: Any
    offset_y: Any
    grown: Any
    room: Any = None


def passage_speed_limit(heading, rows: ObstacleRows, params: Params, edges):
    """The speed from which the vehicle can still stop before a closed road, m/s (+inf when the road ahead is
    open; None without edges): √(2·a_max·max(D − r_v − ``stop_buffer``, 0)), D the distance of the nearest
    obstacle ahead that leaves no corridor for the vehicle beside it (:func:`~jaxavoid.model.road.
    passage_stop_distance`, obstacles as the sector analysis sees them: its ``rows``,
    :func:`~jaxavoid.planners.free_sectors.obstacle_rows`).
    Without it a closed passage is found only when its free sector vanishes, nearer than the braking distance."""
    if edges is None:
        return None
    planner, vehicle = params.planner, params.vehicle
    ex, ey = rows.offset_x, rows.offset_y
    ahead = jnp.cos(heading) * ex + jnp.sin(heading) * ey > 0.0
    corridor = 2.0 * vehicle.radius + planner.edge_margin
    distance = closed_distance(ex, ey, rows.room, rows.grown, rows.sensed & ahead, corridor)
    room = jnp.minimum(distance - vehicle.radius - planner.stop_buffer, 1e6)
    positive = room > 1e-9  # √ has an infinite slope at 0: its gradient would be NaN there
    return jnp.where(positive, jnp.sqrt(2.0 * vehicle.max_accel * jnp.where(positive, room, 1.0)), 0.0)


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


def target_reachable(position, heading, speed, rows: ObstacleRows, target, target_distance, params: Params, edges):
    """Whether the ray toward the sub-target (vehicle-frame angle ``target``) is clear as far as the sub-target: no
    sensed obstacle interval of step 1 holds it, and neither road side within min(L(v), ρ) does. The gap search
    looks for the edges up to L(v) in every direction, so the ray toward a sub-target nearer than L(v) is judged
    beyond it: after an avoidance on a straight road, the way back to the lane meets the far edge past the
    sub-target and is refused, and the car stays in the oncoming lane. The relaxed planner has no
    counterpart: its sub-target weight comes from the gaps alone. ``rows``: step 1's
    (:func:`~jaxavoid.planners.free_sectors.obstacle_rows`)."""
    low, high, sensed = rows.low, rows.high, rows.sensed
    lookahead = jnp.minimum(edge_lookahead(speed, params), target_distance)
    centre, half, edge_sensed = edge_rows(position, heading, speed, edges, params, lookahead)
    low = jnp.concatenate([low, centre - half])
    high = jnp.concatenate([high, centre + half])
    sensed = jnp.concatenate([sensed, edge_sensed])
    covered = functools.reduce(jnp.logical_or, [(low <= angle) & (angle <= high)
                                                for angle in (target, target + TWO_PI, target - TWO_PI)])
    return ~jnp.any(sensed & covered) & (jnp.abs(target) <= 0.5 * params.planner.fov)

