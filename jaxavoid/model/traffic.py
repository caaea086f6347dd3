"""Lane-following traffic: cars that keep to their lane on a curved road instead of moving at constant velocity.

A car on a road follows its lane's centre line ℓ_i, a polyline (M, 2) parametrised by its own arc length σ like the
global path (:mod:`jaxavoid.model.path`): vertices l_k, cumulative lengths c_k, unit tangents t_j of each segment.
It drives at a constant signed speed w_i along it (w_i < 0: against the path's direction, an oncoming car):

    σ_i(t) = σ_i(0) + w_i·t,    q_i(t) = l_j + (σ_i(t) − c_j)·t_j,    u_i(t) = w_i·t_j,

with j = clip(#{k ≥ 1 : c_k ≤ σ}, 0, M − 2) the segment holding σ. Before the first vertex and beyond the last the
lane runs on straight along its first and its last tangent (the same formula with j = 0 or M − 2), so a car never
stops at a lane's end. Position and velocity are a function of time alone: the step is exact, not an Euler step.

The generators build lane i as the path offset by a constant lateral distance d_i along its vertex normals
(:func:`~jaxavoid.model.road.offset_polyline`, the construction of the road edges), so a car stays parallel to the
edges and its position is continuous at the path's vertices. u_i is what the planners predict with (eq 10 stays their
prediction model); only the motion of the scene differs.

Rows with ``follows`` False (parked cars, crossing pedestrians, padding) keep eq 10: :func:`lane_obstacles` takes
their position from the caller and their velocity from the scenario.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.model.path import Path, extended_point, make_path, segment_index
from jaxavoid.model.road import offset_polyline


@pytree_dataclass
class LaneTraffic:
    """Which obstacle rows follow a lane, and how (a leading axis S on every leaf for a batch).

    Attributes:
        lane: the lane centre lines, a :class:`~jaxavoid.model.path.Path` with a leading row axis: points (N, M, 2),
            arc_length (N, M), tangent (N, M − 1, 2). Rows that do not follow a lane hold any valid polyline.
        start: (N,) σ_i(0), the arc length along its lane at t = 0, m.
        speed: (N,) w_i, the signed speed along the lane, m/s (negative: against the lane's direction).
        follows: (N,) bool, the row follows its lane; False: eq 10 (parked, crossing, padding).
    """

    lane: Path
    start: Any
    speed: Any
    follows: Any


def lane_obstacles(obstacles: Obstacles, traffic: LaneTraffic, time) -> Obstacles:
    """The obstacles at ``time`` (s, scalar): rows that follow their lane at q_i(t), u_i(t) (module docstring), the
    others as given in ``obstacles`` (positions (N, 2) of eq 10, the scenario's velocities). Radius and valid are
    unchanged."""
    sigma = traffic.start + traffic.speed * time
    point, tangent = jax.vmap(extended_point)(traffic.lane, sigma)
    follows = traffic.follows[:, None]
    return Obstacles(position=jnp.where(follows, point, obstacles.position),
                     velocity=jnp.where(follows, traffic.speed[:, None] * tangent, obstacles.velocity),
                     radius=obstacles.radius, valid=obstacles.valid)


def follow_lanes(path_points, offset, s, speed, follows) -> LaneTraffic:
    """Lanes parallel to the path ``path_points`` (M, 2): row i's lane offset by ``offset`` (N,) m to the left, its
    car starting level with the path's arc length ``s`` (N,) and driving at ``speed`` (N,) m/s, signed, along it.
    Traceable (used by :func:`~jaxavoid.model.scenarios.random_road`).

    σ_i(0) is the projection of the point P(s_i) + d_i·n_j onto lane segment j (n_j the left normal of the path's
    segment j holding s_i): an offset segment is parallel to its path segment, so the car starts where a car at s_i
    and offset d_i would stand."""
    lanes = jax.vmap(lambda d: make_path(offset_polyline(path_points, d)))(offset)
    path = make_path(path_points)

    def start_of(lane, s_i, d_i):
        j = segment_index(path, s_i)
        tangent = path.tangent[j]
        point = path.points[j] + (s_i - path.arc_length[j]) * tangent + d_i * jnp.stack([-tangent[1], tangent[0]])
        return lane.arc_length[j] + jnp.dot(point - lane.points[j], lane.tangent[j])

    start = jax.vmap(start_of)(lanes, s, offset)
    return LaneTraffic(lane=lanes, start=start, speed=jnp.where(follows, speed, 0.0), follows=follows)
