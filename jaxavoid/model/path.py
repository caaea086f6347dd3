"""The global path and the dynamic sub-target that runs along it (paper §1.1, eq 1–7).

A path is a polyline p_0 … p_{M−1} parametrised by arc length s ∈ [0, L]: cumulative lengths c_k, unit tangents
t_j of each segment, P(s) = p_j + (s − c_j)·t_j on the segment with c_j ≤ s < c_{j+1}, and P′(s) = t_j, so
‖P′(s)‖ = 1 (eq 5). Paths of one batch share M; shorter ones are padded by repeating their last point, and a
zero-length segment inherits the tangent of its neighbour, so padding changes nothing.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import offset_from_segment, safe_atan2, safe_norm, safe_sqrt, small_min, wrap_angle
from jaxavoid.core.pytree import pytree_dataclass

# A floor on ρ² in the bearing rate φ̇_d (eq 6): (0.5 m)², so that φ̇_d stays bounded as the car reaches the
# sub-target instead of blowing up like 1/ρ.
MIN_BEARING_DISTANCE_SQUARED = 0.25  # m²


@pytree_dataclass
class Path:
    """An arc-length parametrised polyline.

    Attributes:
        points: (M, 2) vertices, M ≥ 2.
        arc_length: (M,) cumulative length c_k at each vertex, c_0 = 0, c_{M−1} = L.
        tangent: (M−1, 2) unit tangent of each segment.
    """

    points: Any
    arc_length: Any
    tangent: Any

    @property
    def length(self):
        """L, the total arc length."""
        return self.arc_length[..., -1]

    @property
    def goal(self):
        """g, the path's last point (eq 13–17)."""
        return self.points[..., -1, :]

    @property
    def goal_direction(self):
        """t_g, the unit tangent of the last segment: the finish line through g is normal to it."""
        return self.tangent[..., -1, :]


def make_path(points) -> Path:
    """Build a :class:`Path` from (M, 2) vertices (traceable; validate on the host first)."""
    points = jnp.asarray(points)
    segment = points[1:] - points[:-1]
    segment_length = safe_norm(segment)
    arc_length = jnp.concatenate([jnp.zeros((1,), points.dtype), jnp.cumsum(segment_length)])
    nonzero = segment_length > 0.0
    raw = segment / jnp.where(nonzero, segment_length, 1.0)[:, None]
    count = segment.shape[0]
    index = jnp.arange(count)
    # Zero-length segments take the tangent of the nearest earlier non-zero segment, else of the first later one.
    earlier = jax.lax.cummax(jnp.where(nonzero, index, -1))
    later = jax.lax.cummin(jnp.where(nonzero, index, count), reverse=True)
    first_nonzero = jnp.min(jnp.where(nonzero, index, count))
    source = jnp.where(earlier >= 0, earlier, jnp.where(later < count, later, first_nonzero))
    tangent = raw[jnp.clip(source, 0, count - 1)]
    return Path(points=points, arc_length=arc_length, tangent=tangent)


def segment_index(path: Path, s):
    """Index j of the segment holding arc length ``s``: j = clip(#{k ≥ 1 : c_k ≤ s}, 0, M − 2).

    A count of comparisons rather than ``searchsorted``: for road paths of a few dozen points it is faster under
    vmap (measured), and equal to ``searchsorted(c, s, side="right") − 1``."""
    segments = path.tangent.shape[-2]
    return jnp.clip(jnp.sum(path.arc_length[1:] <= s), 0, segments - 1)


def point_at(path: Path, s):
    """P(s) and P′(s): the point at arc length ``s`` and the unit tangent there.

    s < 0 is clipped to 0. Beyond L the path runs on straight along its last tangent (the *run-out*, an
    *addition*): the sub-target drives through the goal rather than parking on it, so the vehicle crosses the goal
    at cruise speed instead of having to stop on a point it may not be able to reach.
    """
    return extended_point(path, jnp.maximum(s, 0.0))


def extended_point(path: Path, s):
    """The point at arc length ``s`` (any real) and the unit tangent there, the polyline continued straight past
    either end: along its first tangent for s < 0, its last beyond L. :func:`point_at` clips s at 0 first; a lane of
    :mod:`jaxavoid.model.traffic` runs on at both ends."""
    j = segment_index(path, s)
    tangent = path.tangent[j]
    return path.points[j] + (s - path.arc_length[j]) * tangent, tangent


def distance_to_path(path: Path, point):
    """Lateral deviation: distance from ``point`` (2,) to the polyline continued by its run-out (the ray from g
    along the last tangent), so that driving on through the goal is no deviation."""
    sx, sy = path.points[:-1, 0], path.points[:-1, 1]
    vx, vy = path.points[1:, 0] - sx, path.points[1:, 1] - sy
    gx, gy = offset_from_segment(point[0] - sx, point[1] - sy, vx, vy)
    to_goal = point - path.goal
    beyond = jnp.maximum(jnp.dot(to_goal, path.goal_direction), 0.0)
    ray = to_goal - beyond * path.goal_direction
    return safe_sqrt(jnp.minimum(small_min(gx * gx + gy * gy), ray[0] * ray[0] + ray[1] * ray[1]))


def subtarget_speed(rho, tangent, nominal_speed, alpha):
    """Eq 3–5: ṡ = v_n·e^(−α·ρ) / ‖P′(s)‖, and the sub-target's world speed s_v = ṡ·‖P′(s)‖ (eq 4).

    v_n is the *nominal* cruise speed (with the vehicle's actual speed, as the garbled text reads, the loop decays to
    standstill). Returns (ṡ, s_v).
    """
    tangent_norm = safe_norm(tangent)
    s_dot = nominal_speed * jnp.exp(-alpha * rho) / jnp.maximum(tangent_norm, 1e-6)
    return s_dot, s_dot * tangent_norm


def bearing(position, heading, target):
    """ρ, φ_d: distance and world-frame direction from ``position`` to ``target``; φ_d = heading when they coincide."""
    offset = target - position
    return safe_norm(offset), safe_atan2(offset[..., 1], offset[..., 0], fallback=heading)


def bearing_rate(position, heading, speed, target, target_velocity):
    """φ̇_d of eq 6: the rate of change of the bearing to a target moving at ``target_velocity``.

    With r = P − p and ṙ = Ṗ − v·(cos θ, sin θ), φ̇_d = (r × ṙ) / ‖r‖², the denominator floored at
    ``MIN_BEARING_DISTANCE_SQUARED``.
    """
    offset = target - position
    relative_velocity = target_velocity - speed * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    cross = offset[0] * relative_velocity[1] - offset[1] * relative_velocity[0]
    return cross / jnp.maximum(jnp.sum(offset * offset), MIN_BEARING_DISTANCE_SQUARED)


def tracking_law(chosen_direction, heading, rho, bearing_rate_value, has_candidate, tracking, max_speed):
    """Eq 6–7: ω_ref = k·Δφ + φ̇_d and V_ref = clip(k_v·ρ·cos Δφ, 0, v_max), Δφ = wrap(φ_s − θ).

    The reference direction is the planner's choice φ_s (the sub-target direction φ_d itself whenever it is free);
    with no candidate the vehicle brakes (V_ref = 0). Returns (V_ref, ω_ref).
    """
    heading_error = wrap_angle(chosen_direction - heading)
    omega_ref = tracking.k * heading_error + bearing_rate_value
    v_ref = jnp.clip(tracking.speed_gain * rho * jnp.cos(heading_error), 0.0, max_speed)
    return jnp.where(has_candidate, v_ref, 0.0), omega_ref


def control_objectives(rho, heading, target_direction, tracking):
    """Eq 1–2, monitored: (ρ < d_ρ, |θ − φ_d| ≤ d_θ) as booleans."""
    return rho < tracking.d_rho, jnp.abs(wrap_angle(heading - target_direction)) <= tracking.d_theta
