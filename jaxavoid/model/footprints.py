"""Footprints: oriented rectangles and discs, their signed distances and overlaps (the separating-axis test).

A rectangle is its centre c (2,), heading θ and half extents (a, b) along its own x (length) and y (width) axes;
its corners are c ± a·u ± b·n, u = (cos θ, sin θ), n = (−sin θ, cos θ).

- **Overlap** (separating-axis theorem): two convex polygons are disjoint iff some edge normal of either separates
  their projections. For rectangles A, B with axes u_A, n_A, u_B, n_B and centre offset d = c_B − c_A, the gap
  along an axis k is

      g_k = |d·k| − (a_A|u_A·k| + b_A|n_A·k|) − (a_B|u_B·k| + b_B|n_B·k|),

  and g = max_k g_k over the four axes: they overlap iff g < 0 (touching, g = 0, is no overlap).
- **Signed distance** (:func:`rectangle_distance`): separated, the exact Euclidean distance, the smallest
  distance of a corner of either rectangle to an edge of the other (the closest points of two disjoint convex
  polygons include a vertex); overlapping, g < 0, minus the penetration depth (for convex polygons in the plane
  the smallest translation that separates them is along an edge normal).
- **Point** (:func:`point_rectangle_distance`): in the rectangle's frame q = (|x| − a, |y| − b): ‖max(q, 0)‖
  outside, max(q_x, q_y) ≤ 0 inside; a disc of radius r subtracts r.

All functions broadcast over leading axes and are differentiable-safe: norms go through
:func:`~jaxavoid.core.geometry.safe_hypot`, so coincident points give finite values and gradients.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from jaxavoid.core.geometry import safe_hypot
from jaxavoid.core.pytree import pytree_dataclass

DISC, RECTANGLE, COVERED = 0, 1, 2  # footprint kinds of an obstacle row


@pytree_dataclass
class Footprints:
    """The exact shapes behind a recording's disc rows (T recorded steps, N rows), and the ego's rectangle.

    Attributes:
        kind: (N,) int32: :data:`DISC` (the row's own disc is the shape: pedestrians, circles, polygons),
            :data:`RECTANGLE` (the row carries its obstacle's rectangle) or :data:`COVERED` (another row of the
            same obstacle carries it; this row counts for no collision).
        half_length, half_width: (N,) m, the rectangle's half extents (0 for other kinds).
        centre: (T, N, 2) the rectangle's centre at t_n, m.  heading: (T, N) its heading, rad.
        ego_half_length, ego_half_width: scalars, m: the ego's rectangle, centred on the vehicle's position and
            aligned with its heading.
    """

    kind: Any
    half_length: Any
    half_width: Any
    centre: Any
    heading: Any
    ego_half_length: Any
    ego_half_width: Any


def footprints_at(footprints: Footprints, index):
    """(centre (N, 2), heading (N,)) of the rectangles at step ``index`` (held at the last row after T − 1)."""
    row = jnp.minimum(index, footprints.heading.shape[-2] - 1)
    return footprints.centre[row], footprints.heading[row]


def corners(centre, heading, half_length, half_width):
    """(..., 4, 2) the corners in counter-clockwise order from the front left."""
    centre, heading, half_length, half_width = jnp.broadcast_arrays(
        centre, jnp.asarray(heading)[..., None], jnp.asarray(half_length)[..., None],
        jnp.asarray(half_width)[..., None])  # (..., 2) each
    ux, uy = jnp.cos(heading[..., :1]), jnp.sin(heading[..., :1])  # (..., 1)
    a, b = half_length[..., :1], half_width[..., :1]
    along = jnp.concatenate([a, -a, -a, a], axis=-1)  # (..., 4)
    across = jnp.concatenate([b, b, -b, -b], axis=-1)
    x = centre[..., :1] + along * ux - across * uy
    y = centre[..., 1:] + along * uy + across * ux
    return jnp.stack([x, y], axis=-1)


def separation(centre_a, heading_a, half_a, centre_b, heading_b, half_b):
    """The separating-axis gap g (module docstring), broadcasting: < 0 exactly where the rectangles overlap.
    ``half_a`` and ``half_b`` are (half length, half width) pairs."""
    length_a, width_a = half_a
    length_b, width_b = half_b
    dx, dy = centre_b[..., 0] - centre_a[..., 0], centre_b[..., 1] - centre_a[..., 1]
    ca, sa, cb, sb = jnp.cos(heading_a), jnp.sin(heading_a), jnp.cos(heading_b), jnp.sin(heading_b)
    axes = ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb))  # u_A, n_A, u_B, n_B

    def reach(kx, ky, c, s, length, width):  # the projection radius of a rectangle on the axis k
        return length * jnp.abs(c * kx + s * ky) + width * jnp.abs(-s * kx + c * ky)

    gaps = [jnp.abs(dx * kx + dy * ky) - reach(kx, ky, ca, sa, length_a, width_a)
            - reach(kx, ky, cb, sb, length_b, width_b) for kx, ky in axes]
    return jnp.max(jnp.stack(gaps), axis=0)


def point_segment_distance(px, py, ax, ay, bx, by):
    """Distance from points p to segments ab, broadcasting; zero-length segments give ‖p − a‖."""
    ux, uy = bx - ax, by - ay
    length2 = ux * ux + uy * uy
    t = jnp.clip(((px - ax) * ux + (py - ay) * uy) / jnp.maximum(length2, 1e-12), 0.0, 1.0)
    return safe_hypot(px - ax - t * ux, py - ay - t * uy)


def _corner_to_edges(points, polygon):
    """min over the 4 points and the 4 edges of ``polygon`` (..., 4, 2) of the point-segment distance."""
    ax, ay = polygon[..., :, 0], polygon[..., :, 1]
    bx, by = jnp.roll(ax, -1, axis=-1), jnp.roll(ay, -1, axis=-1)
    px, py = points[..., :, None, 0], points[..., :, None, 1]  # (..., 4, 1)
    distance = point_segment_distance(px, py, ax[..., None, :], ay[..., None, :], bx[..., None, :], by[..., None, :])
    return jnp.min(distance, axis=(-2, -1))


def rectangle_distance(centre_a, heading_a, half_a, centre_b, heading_b, half_b):
    """Signed distance of two rectangles (module docstring): the Euclidean distance when apart, minus the
    penetration depth when they overlap. Broadcasting over leading axes."""
    gap = separation(centre_a, heading_a, half_a, centre_b, heading_b, half_b)
    corners_a = corners(centre_a, heading_a, *half_a)
    corners_b = corners(centre_b, heading_b, *half_b)
    corners_a, corners_b = jnp.broadcast_arrays(corners_a, corners_b)
    apart = jnp.minimum(_corner_to_edges(corners_a, corners_b), _corner_to_edges(corners_b, corners_a))
    return jnp.where(gap < 0.0, gap, apart)


def point_rectangle_distance(point, centre, heading, half_length, half_width):
    """Signed distance of ``point`` (..., 2) to a rectangle: positive outside, negative inside."""
    dx, dy = point[..., 0] - centre[..., 0], point[..., 1] - centre[..., 1]
    c, s = jnp.cos(heading), jnp.sin(heading)
    qx = jnp.abs(c * dx + s * dy) - half_length
    qy = jnp.abs(-s * dx + c * dy) - half_width
    outside = safe_hypot(jnp.maximum(qx, 0.0), jnp.maximum(qy, 0.0))
    return jnp.where((qx > 0.0) | (qy > 0.0), outside, jnp.maximum(qx, qy))


def ego_clearances(footprints: Footprints, obstacles, index, position, heading):
    """(N,) the signed distance from the ego's rectangle at ``position``, ``heading`` to every row's shape at
    step ``index``: rectangles by :func:`rectangle_distance`, discs (``obstacles`` at that step, their positions
    and radii) by :func:`point_rectangle_distance` minus the radius; +inf for invalid and covered rows."""
    centre, rect_heading = footprints_at(footprints, index)
    ego_half = (footprints.ego_half_length, footprints.ego_half_width)
    rect = rectangle_distance(position, heading, ego_half, centre, rect_heading,
                              (footprints.half_length, footprints.half_width))
    disc = point_rectangle_distance(obstacles.position, position, heading, *ego_half) - obstacles.radius
    each = jnp.where(footprints.kind == RECTANGLE, rect, disc)
    return jnp.where(obstacles.valid & (footprints.kind != COVERED), each, jnp.inf)


def ego_corners(footprints: Footprints, position, heading):
    """(4, 2) the ego rectangle's corners."""
    return corners(position, heading, footprints.ego_half_length, footprints.ego_half_width)
