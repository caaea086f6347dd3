"""Per-scene rules of recorded scenes: speed limits (:class:`SceneLimits`) and goal regions (:class:`GoalRegion`).

Both are traced per scenario, so one batch mixes highway and city scenes. Synthetic scenes have neither (None),
and then :class:`~jaxavoid.model.params.Params` alone rules, exactly as before.

**Limits** (:func:`scene_params`): a recorded scene's ``speed_limit`` is the map's (the lowest posted along the
route, :mod:`jaxavoid.recorded.commonroad`) or NaN where the map gives none. In the loop, case by case:

| quantity | map gives a limit v_map | map gives none | synthetic scene |
|---|---|---|---|
| v_max (``vehicle.max_speed``) | v_map | max(v_0, ``Params.vehicle.max_speed``) | ``Params`` |
| v_n (``tracking.nominal_speed``) | v_c·exp(α·v_c / k_v), v_c = v_max | same | ``Params`` |
| sensing range | max(``Params``' range, v_max² / (2·a_max) + :data:`SENSING_MARGIN`) | same | ``Params`` |

v_n is chosen so that the sub-target's cruise equilibrium k_v·ρ* = v_n·e^(−α·ρ*) (eq 3 with the tracking law)
is v_c = k_v·ρ* = v_max: the car cruises at the limit (a 30 m/s ego on an empty highway keeps 30 m/s), with α and
k_v from ``Params``. The sensing range covers the braking distance at v_max plus a margin, and with it every
look-ahead capped by it (the road's edge look-ahead, :func:`~jaxavoid.model.road.edge_lookahead`).

**Goals** (:func:`goal_reached`): CommonRoad's ``GoalRegion.is_reached``: some goal state holds, each state being
a time window, and where given a position (a polygon), a speed interval and an orientation interval (an
``AngleInterval``: 0 ≤ wrap(θ − θ_start) ≤ wrap(θ_end − θ_start), wrap into [−π, π); a plain ``Interval``
compares θ itself). A goal without any position (time only) is reached by surviving its window: t ≥ its end.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from jaxavoid.core.pytree import pytree_dataclass

SENSING_MARGIN = 10.0  # m beyond the braking distance at the scene's top speed
NO_ANGLE, ANGLE_INTERVAL, PLAIN_INTERVAL = 0, 1, 2  # how a goal state's orientation is given
# Windows are whole file steps (CommonRoad's integer time steps); t = n·Δt in floating point may miss a one-step
# window [5.2, 5.2] s by a rounding error, so the window is widened by this much, far below any Δt.
TIME_TOLERANCE = 1e-4  # s


@pytree_dataclass
class SceneLimits:
    """``speed_limit``: the map's speed limit, m/s, NaN where the map gives none (module docstring)."""

    speed_limit: Any


def scene_speeds(limits: SceneLimits, start_speed, params):
    """(v_max, v_n, sensing range) of a scene (module docstring), traced."""
    vehicle, tracking = params.vehicle, params.tracking
    fallback = jnp.maximum(start_speed, vehicle.max_speed)
    top = jnp.where(jnp.isnan(limits.speed_limit), fallback, limits.speed_limit)
    nominal = top * jnp.exp(tracking.alpha * top / tracking.speed_gain)
    sensing = jnp.maximum(params.planner.sensing_range, top * top / (2.0 * vehicle.max_accel) + SENSING_MARGIN)
    return top, nominal, sensing


def scene_params(params, limits: SceneLimits | None, start_speed):
    """``params`` with the scene's v_max, v_n and sensing range (module docstring); unchanged without limits."""
    if limits is None:
        return params
    top, nominal, sensing = scene_speeds(limits, start_speed, params)
    return dataclasses.replace(
        params, vehicle=dataclasses.replace(params.vehicle, max_speed=top),
        tracking=dataclasses.replace(params.tracking, nominal_speed=nominal),
        planner=dataclasses.replace(params.planner, sensing_range=sensing))


@pytree_dataclass
class GoalRegion:
    """A CommonRoad goal as G rows, one per (goal state, shape) pair, padded (``valid``).

    Attributes:
        vertices: (G, V, 2) the shape's polygon, m (closed implicitly; padded by repeating the last vertex).
        has_shape: (G,) bool, the row has a position condition.
        time: (G, 2) the window [t_lo, t_hi], s from the planning problem's start.
        speed: (G, 2) the speed interval, m/s (±inf where not given).
        angle: (G, 2) the orientation interval (start, end), rad.  angle_kind: (G,) int32, :data:`NO_ANGLE`,
            :data:`ANGLE_INTERVAL` or :data:`PLAIN_INTERVAL`.
        valid: (G,) bool.
        positional: bool, some row has a position (False: a time-only goal, success by surviving the window).
    """

    vertices: Any
    has_shape: Any
    time: Any
    speed: Any
    angle: Any
    angle_kind: Any
    valid: Any
    positional: Any


def _wrap(angle):
    """Into [−π, π), as CommonRoad's ``vectorized_angle_difference``."""
    return jnp.arctan2(jnp.sin(angle), jnp.cos(angle))


def inside_polygon(vertices, point):
    """(G,) bool: ``point`` (2,) inside each polygon (G, V, 2), by the crossing number (any simple polygon; a
    zero-length padding edge crosses nothing)."""
    ax, ay = vertices[..., 0], vertices[..., 1]
    bx, by = jnp.roll(ax, -1, axis=-1), jnp.roll(ay, -1, axis=-1)
    straddles = (ay > point[1]) != (by > point[1])
    span = jnp.where(straddles, by - ay, 1.0)
    x_cross = ax + (point[1] - ay) * (bx - ax) / span
    crossings = jnp.sum(straddles & (point[0] < x_cross), axis=-1)
    return crossings % 2 == 1


def goal_reached(goal: GoalRegion, position, speed, heading, time):
    """Whether the state (position (2,), speed, heading, time t s) reaches the goal (module docstring)."""
    in_time = (time >= goal.time[:, 0] - TIME_TOLERANCE) & (time <= goal.time[:, 1] + TIME_TOLERANCE)
    in_shape = ~goal.has_shape | inside_polygon(goal.vertices, position)
    in_speed = (speed >= goal.speed[:, 0]) & (speed <= goal.speed[:, 1])
    width = _wrap(goal.angle[:, 1] - goal.angle[:, 0])
    offset = _wrap(heading - goal.angle[:, 0])
    in_angle = jnp.where(goal.angle_kind == ANGLE_INTERVAL, (offset >= 0.0) & (offset <= width),
                         jnp.where(goal.angle_kind == PLAIN_INTERVAL,
                                   (heading >= goal.angle[:, 0]) & (heading <= goal.angle[:, 1]), True))
    positional = jnp.any(goal.valid & in_time & in_shape & in_speed & in_angle)
    survived = time >= jnp.max(jnp.where(goal.valid, goal.time[:, 1], -jnp.inf)) - TIME_TOLERANCE
    return jnp.where(goal.positional, positional, survived)
