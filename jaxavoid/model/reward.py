"""The gradient-guided reward (paper §1.3, eq 12–17).

    r_t = r^g_t + r^c_t + r^t_t + r^d_t + r^a_t                                               (eq 12)
    r^g_t = r^g                       if the goal is reached, else 0                          (eq 13)
    r^c_t = r^c                       if there is a collision risk, else 0                    (eq 14)
    r^t_t = r^t                       while the goal is not reached, else 0                   (eq 15)
    r^d_t = η·(‖p_t − g‖ − ‖p_{t−1} − g‖)   while the goal is not reached, else 0              (eq 16)
    r^a_t = β·|∠p_t g − ∠p_{t−1} g|   if that change exceeds the angle threshold and the goal is not
                                      reached, else 0                                         (eq 17)

"Reached" tests the swept segment p_{t−1}→p_t against the goal radius, since at 15 m/s and Δt = 0.05 s the
vehicle moves 0.75 m per step, more than the 0.3 m radius; crossing the finish line through g (normal to the
path's end) within ``finish_half_width`` of g counts too (an *addition*, see
:class:`~jaxavoid.model.params.RewardParams`). "Collision risk" is clearance below
``collision_margin`` (default 0: overlap). ∠p_t g is the angle between the vehicle's heading and the line from p_t
to g, wrapped to [−π, π]. Eq 17 is silent about the goal step; like eq 15–16 it is off there, since passing
through g swings ∠p g by up to π, which says nothing about the manoeuvre. Every constant is a traced field of
:class:`~jaxavoid.model.params.RewardParams`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import point_segment_distance, safe_atan2, safe_norm, wrap_angle
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.params import RewardParams


@pytree_dataclass
class RewardTerms:
    """The five terms of eq 12 and their total, plus whether the goal was reached on this step."""

    goal: Any
    collision: Any
    time: Any
    distance: Any
    angle: Any
    total: Any
    reached: Any


def goal_angle(position, heading, goal):
    """∠p g: the angle from the heading to the line p→g, in [−π, π] (0 when p = g)."""
    offset = goal - position
    return wrap_angle(safe_atan2(offset[..., 1], offset[..., 0], fallback=heading) - heading)


def crosses_finish_line(prev_position, position, goal, goal_direction, half_width):
    """Whether the step p_{t−1}→p_t crosses the line through g normal to ``goal_direction`` (t_g, a unit vector)
    at a distance below ``half_width`` from g."""
    before = jnp.dot(prev_position - goal, goal_direction)
    after = jnp.dot(position - goal, goal_direction)
    crossing = (before < 0.0) & (after >= 0.0)
    fraction = before / jnp.where(crossing, before - after, -1.0)
    point = prev_position + fraction * (position - prev_position) - goal
    lateral = jnp.abs(point[0] * goal_direction[1] - point[1] * goal_direction[0])
    return crossing & (lateral < half_width)


def step_reward(prev_position, position, prev_heading, heading, goal, clearance,
                reward_params: RewardParams, goal_direction=None, off_road=None) -> RewardTerms:
    """Eq 12–17 for one step from (p_{t−1}, θ_{t−1}) to (p_t, θ_t); ``clearance`` is the minimum surface distance
    to any obstacle after the step (m). Positions are (2,), everything else scalar. With ``goal_direction`` (the
    path's final unit tangent) the finish-line test applies too; with ``off_road`` (bool: the vehicle's disc is over
    a road edge after the step) eq 14's failure term also pays ``r_off_road``."""
    reached = point_segment_distance(goal, prev_position, position) < reward_params.goal_radius
    if goal_direction is not None:
        reached |= crosses_finish_line(prev_position, position, goal, goal_direction,
                                       reward_params.finish_half_width)
    distance_now = safe_norm(position - goal)
    distance_before = safe_norm(prev_position - goal)
    angle_change = jnp.abs(wrap_angle(goal_angle(position, heading, goal) - goal_angle(prev_position, prev_heading,
                                                                                          goal)))
    zero = jnp.zeros_like(distance_now)
    goal_term = jnp.where(reached, reward_params.r_goal, zero)
    collision_term = jnp.where(clearance < reward_params.collision_margin, reward_params.r_collision, zero)
    if off_road is not None:
        collision_term = collision_term + jnp.where(off_road, reward_params.r_off_road, zero)
    time_term = jnp.where(reached, zero, reward_params.r_time)
    distance_term = jnp.where(reached, zero, reward_params.eta * (distance_now - distance_before))
    angle_term = jnp.where((angle_change > reward_params.angle_threshold) & ~reached,
                           reward_params.beta * angle_change, zero)
    total = goal_term + collision_term + time_term + distance_term + angle_term
    return RewardTerms(goal=goal_term, collision=collision_term, time=time_term, distance=distance_term,
                       angle=angle_term, total=total, reached=reached)


def soft_goal(prev_position, position, goal, goal_direction, reward_params, softness):
    """p_goal, the relaxed twin of the goal test of :func:`step_reward`: the smooth eq 13 test on the swept segment,
    or-ed with the smooth finish-line crossing, each a logistic step of width ``softness`` (m):

        p_goal = 1 − (1 − σ((r_g − ‖g − segment‖)/σ_g))·(1 − σ(−a/σ_g)·σ(a'/σ_g)·σ((h_f − lateral)/σ_g))

    with a, a' the signed distances of p_{t−1} and p_t past the finish line."""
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
