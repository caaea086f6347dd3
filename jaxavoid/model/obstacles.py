"""Moving obstacles (eq 10): discs moving at constant velocity, padded to a fixed capacity with a ``valid`` mask.

    ẋ = v_obs cos φ_obs,   ẏ = v_obs sin φ_obs                                               (eq 10)

stored as a velocity vector (v_obs cos φ_obs, v_obs sin φ_obs). Invalid rows are padding: every function here
masks them out, so adding padding or permuting rows never changes a result.

Recorded traffic is *replayed* instead (:class:`Recording`, :func:`replay_at`): the discs' positions, velocities
and validity per simulation step, resampled on the host. A planner still sees only the current rows and predicts
them at constant velocity (eq 10); :func:`nearest_obstacles` hands it the K nearest ones in crowded scenes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import safe_hypot
from jaxavoid.core.pytree import pytree_dataclass


@pytree_dataclass
class Obstacles:
    """position (N, 2) m, velocity (N, 2) m/s, radius (N,) m, valid (N,) bool."""

    position: Any
    velocity: Any
    radius: Any
    valid: Any

    @property
    def capacity(self) -> int:
        return self.radius.shape[-1]


@pytree_dataclass
class Recording:
    """Replayed obstacle discs, resampled to the simulation step Δt (T recorded steps, N disc rows).

    Attributes:
        position: (T, N, 2) disc centres at t_n = n·Δt, m.
        velocity: (T, N, 2) the recorded velocity of each disc's obstacle at t_n, m/s: what a planner predicts with.
        valid: (T, N) bool, the disc's obstacle is recorded at t_n (road users appear and disappear; padding rows
            are never valid).
        persistent: (N,) bool, rows that stay at their last row after the recording ends (static obstacles);
            every other row is invalid from step T on.
    """

    position: Any
    velocity: Any
    valid: Any
    persistent: Any

    @property
    def steps(self) -> int:
        """T, the recorded steps."""
        return self.valid.shape[-2]


def replay_at(recording: Recording, radius, index) -> Obstacles:
    """The recorded discs at step ``index`` (an int32 scalar, may exceed T − 1): row min(index, T − 1), valid
    only while the recording lasts (persistent rows always, where valid at the last row). ``radius`` (N,)."""
    last = recording.steps - 1
    row = jnp.minimum(index, last)
    valid = recording.valid[row] & ((index <= last) | recording.persistent)
    return Obstacles(recording.position[row], recording.velocity[row], radius, valid)


def nearest_obstacles(obstacles: Obstacles, position, count: int) -> Obstacles:
    """The ``count`` (static K < N) valid rows nearest to ``position`` by surface distance ‖q_i − p‖ − r_i,
    picked with ``lax.top_k``: what a planner looks at in a crowded scene, so that its cost grows with K, not N.
    Fewer valid rows than K leave invalid rows (padding) in the result. (K, ...) rows."""
    surface = safe_hypot(*_offsets(obstacles, position)) - obstacles.radius
    score = jnp.where(obstacles.valid, -surface, -jnp.inf)
    _, rows = jax.lax.top_k(score, count)
    return Obstacles(obstacles.position[rows], obstacles.velocity[rows], obstacles.radius[rows],
                     obstacles.valid[rows])


def step_obstacles(obstacles: Obstacles, dt) -> Obstacles:
    """One Euler step of eq 10 (exact for constant velocity)."""
    return Obstacles(obstacles.position + dt * obstacles.velocity, obstacles.velocity, obstacles.radius,
                     obstacles.valid)


def time_to_reach(distance, obstacle_radius, vehicle_radius, vehicle_speed, min_speed, horizon):
    """τ_i = min(max(d_i − r_i − r_v, 0) / max(v, v_min), horizon): when the vehicle, at its current speed, would
    reach obstacle i whose centre is ``distance`` away now (s)."""
    gap = jnp.maximum(distance - obstacle_radius - vehicle_radius, 0.0)
    return jnp.minimum(gap / jnp.maximum(vehicle_speed, min_speed), horizon)


def sensed_mask(obstacles: Obstacles, position, sensing_range):
    """(N,) bool: rows that are valid and within ``sensing_range`` of ``position`` (current surface distance)."""
    return obstacles.valid & (safe_hypot(*_offsets(obstacles, position)) - obstacles.radius <= sensing_range)


def sensed_predicted_offsets(position, speed, obstacles: Obstacles, vehicle_radius, sensing_range, min_speed,
                              horizon):
    """What a planner at ``position`` moving at ``speed`` sees (eq 10): the offsets q̂_i − p, x and y each (N,), of
    the obstacles at their predicted positions q̂_i = q_i + τ_i·u_i (τ_i from :func:`time_to_reach`, with the current
    centre distance), and the (N,) mask of rows that are valid and within ``sensing_range`` (current surface
    distance). Components are kept apart: they vectorise better than (N, 2) rows."""
    dx, dy = _offsets(obstacles, position)
    current_distance = safe_hypot(dx, dy)
    sensed = sensed_mask(obstacles, position, sensing_range)
    tau = time_to_reach(current_distance, obstacles.radius, vehicle_radius, speed, min_speed, horizon)
    return dx + tau * obstacles.velocity[:, 0], dy + tau * obstacles.velocity[:, 1], sensed


def _offsets(obstacles: Obstacles, point):
    """x and y components of q_i − p, (N,) each: separate components vectorise better than (N, 2) rows."""
    return obstacles.position[:, 0] - point[0], obstacles.position[:, 1] - point[1]


def clearances(obstacles: Obstacles, vehicle_position, vehicle_radius):
    """Surface distance of each obstacle, ‖q_i − p‖ − r_i − r_v; +inf for padding rows. (N,)"""
    dx, dy = _offsets(obstacles, vehicle_position)
    return jnp.where(obstacles.valid, safe_hypot(dx, dy) - obstacles.radius - vehicle_radius, jnp.inf)


def time_to_collision(obstacles: Obstacles, vehicle_position, vehicle_velocity, vehicle_radius):
    """Time until each disc touches the vehicle disc if both keep their velocities; 0 if they overlap,
    +inf if they never touch or for padding rows. (N,)

    Solves ‖e + w·t‖ = R for the smallest t ≥ 0, e = q_i − p, w = u_i − v_vehicle, R = r_i + r_v.
    """
    ex, ey = _offsets(obstacles, vehicle_position)
    wx = obstacles.velocity[:, 0] - vehicle_velocity[0]
    wy = obstacles.velocity[:, 1] - vehicle_velocity[1]
    reach = obstacles.radius + vehicle_radius
    c = ex * ex + ey * ey - reach * reach
    b = ex * wx + ey * wy
    a = wx * wx + wy * wy
    discriminant = b * b - a * c
    approaching = (b < 0.0) & (a >= 1e-12) & (discriminant >= 0.0)
    root = jnp.sqrt(jnp.where(approaching, discriminant, 0.0))
    ttc = jnp.where(approaching, (-b - root) / jnp.where(approaching, a, 1.0), jnp.inf)
    ttc = jnp.where(c <= 0.0, 0.0, ttc)
    return jnp.where(obstacles.valid, ttc, jnp.inf)


def on_collision_course(obstacles: Obstacles, origin, direction, speed, vehicle_radius, sensing_range):
    """The method-independent *threat* event: some sensed obstacle would touch a vehicle that drove from ``origin``
    straight along the world angle ``direction`` at ``speed`` (> 0) before it crossed the sensing range, all at
    constant velocity: time-to-collision ≤ sensing_range / speed."""
    velocity = speed * jnp.stack([jnp.cos(direction), jnp.sin(direction)])
    ttc = time_to_collision(obstacles, origin, velocity, vehicle_radius)
    return jnp.any(sensed_mask(obstacles, origin, sensing_range) & (ttc <= sensing_range / speed))
