"""Road edges: the carriageway's left and right boundary as padded chains of segments, and the signed distance to
them (``tests/closed_loop_spec.md``, "Road edges").

:class:`RoadEdges` holds, for side 0 (left) and side 1 (right), K segments a_k → b_k in the driving direction;
the road lies to the *right* of the left edge and to the *left* of the right edge. Padding segments are invalid; a
road whose segments are all invalid is an open area (no edges). For a point p and a segment, with u = b − a and
t = clip((p − a)·u / u·u, 0, 1), the nearest point is q = a + t·u and the cross product u × (p − a) tells the side.

The signed edge distance e(p) is, for each side with a valid segment, the distance to its nearest segment, positive
on the road's side (σ_left = −1, σ_right = +1 times the cross product ≥ 0) and negative beyond it; the minimum over
both sides, +inf without edges. The vehicle's disc has left the road when e(p) − r_v < 0.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.geometry import (
    arctan2,
    from_pseudo_angle,
    offset_from_segment,
    pseudo_angle,
    safe_atan2,
    safe_hypot,
    safe_sqrt,
    wrap_angle,
)
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.params import Params

SIDE_SIGN = (-1.0, 1.0)  # σ of the left and the right edge: the road is on the side where σ·(u × (p − a)) ≥ 0
_TINY_SQUARED = 1e-12


@pytree_dataclass
class RoadEdges:
    """Both edges of one road (or a batch, with a leading axis S on every leaf).

    Attributes:
        start, end: (2, K, 2) segment end points a_k, b_k; axis 0 is (left, right).
        valid: (2, K) bool.
    """

    start: Any
    end: Any
    valid: Any


def edges_from_polylines(left, right, capacity: int, dtype) -> RoadEdges:
    """Host: edges from the left and right boundary polylines, (M_l, 2) and (M_r, 2) points in the driving
    direction (None: that side has no edge), padded to ``capacity`` segments per side."""
    starts, ends, valids = [], [], []
    for points in (left, right):
        points = np.zeros((0, 2)) if points is None else np.asarray(points, float)
        count = max(points.shape[0] - 1, 0)
        pad = capacity - count
        starts.append(np.concatenate([points[:-1] if count else np.zeros((0, 2)), np.zeros((pad, 2))]))
        ends.append(np.concatenate([points[1:] if count else np.zeros((0, 2)), np.zeros((pad, 2))]))
        valids.append(np.arange(capacity) < count)
    return RoadEdges(start=jnp.asarray(np.stack(starts), dtype), end=jnp.asarray(np.stack(ends), dtype),
                     valid=jnp.asarray(np.stack(valids)))


SEGMENT_LANES = 16  # float32 lanes of an AVX-512 register (two of AVX2's): rows of segments are padded to a multiple


def pad_segments(edges: RoadEdges | None, multiple: int = SEGMENT_LANES) -> RoadEdges | None:
    """``edges`` with each side's K segments padded by invalid ones to a multiple of ``multiple`` (None stays None).
    Invalid segments add nothing (every reduction over segments masks them), but a row of 15 segments keeps
    XLA:CPU from vectorising the per-segment work: 16 run the planner's edge rows 3.7x faster (measured, batch
    4,096). The code XLA emits for 16 rounds a few results differently (1 ulp in 160 of 24,576 edge-row values).
    Rows of 8 (the scenario suites' roads) are padded to 16 too: on an AVX-512 CPU the whole closed loop on them
    ran 1.2-1.35x (paper), 1.1-1.3x (APF) and 1.5x (DWA) faster than with rows of 8, every outcome unchanged
    (docs/performance.md). Traceable; shapes are static."""
    if edges is None:
        return None
    pad = -edges.valid.shape[-1] % multiple
    if pad == 0:
        return edges
    widths = [(0, 0)] * (edges.valid.ndim - 1) + [(0, pad)]
    return RoadEdges(start=jnp.pad(edges.start, widths + [(0, 0)]), end=jnp.pad(edges.end, widths + [(0, 0)]),
                     valid=jnp.pad(edges.valid, widths))


def offset_polyline(points, offset):
    """The polyline ``points`` (M, 2) shifted by ``offset`` (m, positive to the left) along its vertex normals
    (the mean of the adjoining segments' unit normals, rescaled so that straight stretches keep their distance).
    Traceable."""
    delta = points[1:] - points[:-1]
    length = safe_hypot(delta[:, 0], delta[:, 1])
    tangent = delta / jnp.maximum(length, 1e-9)[:, None]
    normal = jnp.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    before = jnp.concatenate([normal[:1], normal])  # the normal of the segment ending at each vertex
    after = jnp.concatenate([normal, normal[-1:]])  # ... and of the one starting there
    summed = before + after
    unit = summed / jnp.maximum(safe_hypot(summed[:, 0], summed[:, 1]), 1e-9)[:, None]
    vertex = unit / jnp.maximum(jnp.sum(unit * before, axis=-1), 0.3)[:, None]  # a miter, bounded at sharp corners
    return points + offset * vertex


def offset_edges(points, left_offset, right_offset) -> RoadEdges:
    """Edges parallel to the path ``points`` (M, 2): the left one ``left_offset`` m to its left, the right one
    ``right_offset`` m to its right; M − 1 segments per side. Traceable (used by the scenario generators)."""
    left = offset_polyline(points, left_offset)
    right = offset_polyline(points, -right_offset)
    count = points.shape[0] - 1
    return RoadEdges(start=jnp.stack([left[:-1], right[:-1]]), end=jnp.stack([left[1:], right[1:]]),
                     valid=jnp.ones((2, count), bool))


def segment_offsets(edges: RoadEdges, point):
    """For every segment: the offset q − p to its nearest point (x, y, each (2, K)) and the cross product
    u × (p − a) (2, K)."""
    ux = edges.end[..., 0] - edges.start[..., 0]
    uy = edges.end[..., 1] - edges.start[..., 1]
    px = point[0] - edges.start[..., 0]
    py = point[1] - edges.start[..., 1]
    ox, oy = offset_from_segment(px, py, ux, uy)  # p − q
    return -ox, -oy, ux * py - uy * px


def first_nearest(distance):
    """One-hot mask (same shape) of the smallest entry along the last axis, the first one among exact ties: for
    each side, its nearest segment."""
    # The first tie as the smallest index that holds the minimum: a second min-reduction, where a cumulative sum
    # (the same mask) made XLA:CPU run a slow scan (13 % of a step with edges, measured).
    index = jax.lax.broadcasted_iota(jnp.int32, distance.shape, distance.ndim - 1)
    nearest = distance == jnp.min(distance, axis=-1, keepdims=True)
    first = jnp.min(jnp.where(nearest, index, distance.shape[-1]), axis=-1, keepdims=True)
    return index == first


def signed_edge_distance(edges: RoadEdges, point):
    """e(p) (module docstring): positive on the road, negative beyond an edge, +inf without edges. Scalar."""
    return jnp.min(side_edge_distances(edges, point))


def side_edge_distances(edges: RoadEdges, point):
    """The signed distance to each side's edge (2,), in the order of ``edges`` (left, right): positive on the
    road side, +inf for a side without segments. e(p) is their minimum."""
    qx, qy, cross = segment_offsets(edges, point)
    # Nearest by squared distance, one square root per side (√ is monotone): the roots of every segment's distance
    # were a fifth of a step with edges.
    squared = jnp.where(edges.valid, qx * qx + qy * qy, jnp.inf)  # (2, K)
    nearest = safe_sqrt(jnp.min(squared, axis=-1))
    side_cross = jnp.sum(jnp.where(first_nearest(squared), cross, 0.0), axis=-1)
    sign = jnp.asarray(SIDE_SIGN, side_cross.dtype)
    inside = sign * side_cross >= 0.0
    return jnp.where(inside, nearest, -nearest)


def clip_to_disc(edges: RoadEdges, position, radius):
    """Every segment clipped to the disc of ``radius`` around ``position``: the clipped end points relative to
    ``position`` (x0, y0, x1, y1, each (2, K)) and whether anything of the segment lies in the disc (2, K).

    With d = a − p it solves ‖d + t·u‖² = radius² for t and keeps [max(t₁, 0), min(t₂, 1)]; a zero-length segment
    is kept when its point lies in the disc."""
    dx = edges.start[..., 0] - position[0]
    dy = edges.start[..., 1] - position[1]
    ux = edges.end[..., 0] - edges.start[..., 0]
    uy = edges.end[..., 1] - edges.start[..., 1]
    a = ux * ux + uy * uy
    half_b = dx * ux + dy * uy
    c = dx * dx + dy * dy - radius * radius
    long_enough = a > _TINY_SQUARED
    safe_a = jnp.where(long_enough, a, 1.0)
    discriminant = half_b * half_b - a * c
    crosses = long_enough & (discriminant >= 0.0)
    # A segment tangent to the disc (discriminant 0) clips to one point; √'s infinite slope there would give NaN.
    positive = crosses & (discriminant > 0.0)
    root = jnp.where(positive, jnp.sqrt(jnp.where(positive, discriminant, 1.0)), 0.0)
    low = jnp.where(long_enough, jnp.maximum((-half_b - root) / safe_a, 0.0), 0.0)
    high = jnp.where(long_enough, jnp.minimum((-half_b + root) / safe_a, 1.0), 0.0)
    active = edges.valid & jnp.where(long_enough, crosses & (low <= high), c <= 0.0)
    return dx + low * ux, dy + low * uy, dx + high * ux, dy + high * uy, active


def edge_lookahead(speed, params: Params):
    """L(v) = min(v·``edge_preview`` + ``edge_lookahead``, sensing range), m: how far along a ray the edges are
    looked for. A preview time, not the braking distance: the planner decides again at every step and turns back
    long before it would have to stop (the braking case follows the road, :func:`road_heading`)."""
    planner = params.planner
    return jnp.minimum(speed * planner.edge_preview + planner.edge_lookahead, planner.sensing_range)


def edge_rows(position, heading, speed, edges: RoadEdges, params: Params, lookahead=None):
    """The road's blocked directions as one row per side (``tests/closed_loop_spec.md``, "Road edges"):
    (centre, half_width, sensed), each (2,), vehicle frame.

    A direction is blocked when its ray meets an edge widened by R = r_v + ``edge_margin`` within the look-ahead
    L(v) (:func:`edge_lookahead`). Each segment is clipped to the disc of radius L(v); seen from p, a clipped
    segment widened by R (a capsule) blocks exactly the directions between the extreme tangents to its two end
    caps (end point e at distance d_e: the directions e rotated by ±γ_e, sin γ_e = R/d_e): the extreme tangents of a
    convex capsule touch its end caps. From inside the capsule (nearest point q within R) it blocks the half-plane
    of directions within π/2 of q. The segments of one side form a connected chain, whose angular image is
    connected, so their union is one interval, measured from the direction of the side's nearest point q* so that
    it does not wrap.

    The tangent directions are kept as vectors, c·e ± R·e⊥ with c = √(d_e² − R²), and compared by a pseudo-angle
    (monotone in the angle from q*, no transcendental); only each side's two extremes and q* become angles, so a
    side costs three atan2 whatever its segment count (the per-segment atan2 were half of a step with edges).
    """
    reach = params.vehicle.radius + params.planner.edge_margin
    lookahead = edge_lookahead(speed, params) if lookahead is None else lookahead
    x0, y0, x1, y1, active = clip_to_disc(edges, position, lookahead)
    cos_h, sin_h = jnp.cos(heading), jnp.sin(heading)

    def frame(x, y):
        return cos_h * x + sin_h * y, cos_h * y - sin_h * x

    (f0, l0), (f1, l1) = frame(x0, y0), frame(x1, y1)
    gx, gy = offset_from_segment(-f0, -l0, f1 - f0, l1 - l0)  # −q: origin minus the nearest point
    qx, qy = -gx, -gy
    length_squared = qx * qx + qy * qy
    squared = jnp.where(active, length_squared, jnp.inf)
    nearest = first_nearest(squared) & active
    # The direction of q (straight ahead where the vehicle is on the segment itself, q = 0).
    apart = length_squared > 1e-12
    dx, dy = jnp.where(apart, qx, 1.0), jnp.where(apart, qy, 0.0)
    ux = jnp.sum(jnp.where(nearest, dx, 0.0), axis=-1)
    uy = jnp.sum(jnp.where(nearest, dy, 0.0), axis=-1)
    # Pseudo-angles measured from the reference's, modulo the full turn 4: the same cyclic order as the angles.
    reference_pseudo = pseudo_angle(ux, uy)[:, None]

    def from_reference(x, y):
        turn = pseudo_angle(x, y) - reference_pseudo
        return turn - 4.0 * jnp.round(turn / 4.0)

    def cone(x, y):  # from the reference: the right and left tangent directions of the end cap at (x, y)
        c = safe_sqrt(x * x + y * y - reach * reach)  # 0 (unused) for a cap around the vehicle
        right = from_reference(c * x + reach * y, c * y - reach * x)
        return right, from_reference(c * x - reach * y, c * y + reach * x)

    (right0, left0), (right1, left1) = cone(f0, l0), cone(f1, l1)
    inside = squared <= reach * reach
    lows = jnp.where(inside, from_reference(dy, -dx), jnp.minimum(right0, right1))
    highs = jnp.where(inside, from_reference(-dy, dx), jnp.maximum(left0, left1))
    sensed = jnp.any(active, axis=-1)
    low = jnp.min(jnp.where(active, lows, jnp.inf), axis=-1)
    high = jnp.max(jnp.where(active, highs, -jnp.inf), axis=-1)
    reference = arctan2(uy, ux)

    def side_angle(turn):
        absolute = from_pseudo_angle(reference_pseudo[:, 0] + jnp.where(sensed, turn, 0.0))
        return jnp.where(sensed, reference + wrap_angle(absolute - reference), 0.0)

    side_low, side_high = side_angle(low), side_angle(high)
    return 0.5 * (side_low + side_high), 0.5 * (side_high - side_low), sensed


def road_heading(edges: RoadEdges, position, fallback):
    """The road's direction at ``position``, world angle: the sum over both sides of the mean unit direction of
    that side's nearest valid segments (those within 1 µm of its nearest distance: outside a corner both segments
    meet at the vertex, and rounding must not pick one), ``fallback`` where no side has one. What a car that
    brakes for want of a legal direction steers along, so that braking never drives it off the road."""
    qx, qy, _ = segment_offsets(edges, position)
    distance = jnp.where(edges.valid, safe_hypot(qx, qy), jnp.inf)
    nearest = edges.valid & (distance <= jnp.min(distance, axis=-1, keepdims=True) + 1e-6)  # (2, K)
    count = jnp.maximum(jnp.sum(nearest, axis=-1, keepdims=True), 1)
    ux = edges.end[..., 0] - edges.start[..., 0]
    uy = edges.end[..., 1] - edges.start[..., 1]
    length = jnp.maximum(safe_hypot(ux, uy), 1e-9)
    x = jnp.sum(jnp.where(nearest, ux / length, 0.0) / count)
    y = jnp.sum(jnp.where(nearest, uy / length, 0.0) / count)
    return safe_atan2(y, x, fallback=fallback)


def passage_stop_distance(edges: RoadEdges, position, offset_x, offset_y, enlarged, sensed, corridor):
    """How far ahead the road is closed, m (+inf when it is open): the smallest surface distance ‖q̂_i − p‖ − R_i
    over the sensed obstacles ahead whose enlarged disc (radius R_i, centre p + offset) leaves, on both sides,
    less than ``corridor`` (the width the vehicle needs: its diameter plus the edge margin) between it and the
    edge. Obstacles are judged one at a time; two that close the road only together are not seen as closing it.
    All obstacle arguments are (N,)."""
    points = jnp.stack([position[0] + offset_x, position[1] + offset_y], axis=-1)
    return closed_distance(offset_x, offset_y, obstacle_room(edges, points, enlarged), enlarged, sensed, corridor)


def obstacle_room(edges: RoadEdges, points, radius):
    """(N, 2): the room each disc (centre ``points`` (N, 2), ``radius`` (N,)) leaves to the (left, right) edge, m:
    the signed edge distances of its centre minus its radius."""
    return jax.vmap(lambda point: side_edge_distances(edges, point))(points) - radius[:, None]


def closed_distance(offset_x, offset_y, room, enlarged, sensed, corridor):
    """:func:`passage_stop_distance` from the obstacles' ``room`` (N, 2) (:func:`obstacle_room`)."""
    closed = sensed & jnp.all(room < corridor, axis=-1)
    distance = safe_hypot(offset_x, offset_y) - enlarged
    return jnp.min(jnp.where(closed, distance, jnp.inf))


def linked_discs(position, radius, member, width):
    """(N, N) bool: discs i and j (``position`` (N, 2), ``radius`` (N,)), both ``member``, stand closer than
    ``width``, ‖q_i − q_j‖ − r_i − r_j < width: a disc of diameter ``width`` cannot pass between them."""
    px, py = position[:, 0], position[:, 1]
    gap = safe_hypot(px[:, None] - px[None, :], py[:, None] - py[None, :]) - radius[:, None] - radius[None, :]
    return member[:, None] & member[None, :] & (gap < width)


def _union(mask, sets):
    """(N, W) uint32: row i the union of the bit sets ``sets`` (N, W) of the j with ``mask`` (N, N) [i, j]."""
    chosen = jnp.where(mask[:, :, None], sets[None, :, :], jnp.uint32(0))
    return jax.lax.reduce(chosen, jnp.uint32(0), jax.lax.bitwise_or, (1,))


def chains(linked):
    """(N, N) bool: j belongs to i's chain, the transitive closure of the symmetric relation ``linked`` (N, N) and
    the identity (j reached from i through linked pairs, i itself included).

    Each row's members are a bit set of ⌈N/32⌉ uint32 words. Starting from the linked pairs (paths of one link), each
    round replaces a row's set by the union of its members' sets, doubling the longest path covered, so
    ⌈log₂(N − 1)⌉ rounds reach every member of a chain of N. Spreading one link per round took N rounds of N² work:
    at N = 16 (the planner's rows in crowded scenes) 12× the time of this, measured."""
    count = linked.shape[0]
    words = -(-count // 32)
    index = np.arange(count)
    bits = np.uint32(1) << (index % 32).astype(np.uint32)
    single = jnp.asarray(np.where(index[:, None] // 32 == np.arange(words)[None, :], bits[:, None], 0), jnp.uint32)
    sets = _union(linked | jnp.eye(count, dtype=bool), single)
    shift = jnp.asarray(index % 32, jnp.uint32)

    def members(sets):  # [i, j]: bit j of row i's set
        return ((jnp.repeat(sets, 32, axis=1)[:, :count] >> shift[None, :]) & 1) == 1

    for _ in range(math.ceil(math.log2(count - 1)) if count > 2 else 0):
        sets = _union(members(sets), sets)
    return members(sets)


def closed_by_parked(edges: RoadEdges, position, radius, static, vehicle_radius):
    """Whether obstacles at rest close the road to the vehicle's disc: true when a chain of them joins the two
    edges with no gap of 2·r_v (the vehicle's width) anywhere along it: between the first and the left edge,
    between neighbours of the chain, and between the last and the right edge. Exact for discs at rest (the
    vehicle's centre must pass between the discs grown by r_v, which then touch each other and both edges); moving
    obstacles are left out. ``position`` (N, 2), ``radius`` (N,), ``static`` (N,) bool (valid and at rest).
    Traceable; scalar bool."""
    width = 2.0 * vehicle_radius
    rooms = obstacle_room(edges, position, radius)
    left, right = static & (rooms[:, 0] < width), static & (rooms[:, 1] < width)
    reach = jnp.any(left[:, None] & chains(linked_discs(position, radius, static, width)), axis=0)
    return jnp.any(reach & right)


def chain_rooms(position, radius, parked, left_room, right_room, width):
    """The rooms (N,), (N,) that a chain of parked discs leaves (``position`` (N, 2), ``radius`` (N,)): discs i ≠ j,
    both ``parked`` (sensed, at rest), are linked when they are closer than ``width`` (:func:`linked_discs`: the
    vehicle cannot pass between them), and every disc gets the least ``left_room`` and the least ``right_room`` over
    its chain (:func:`chains`), as :func:`closed_by_parked` links them. A passage beside the chain is a passage
    beside each of its members. Measured to the edges alone, each row of a wall of parked cars across the road had
    a passage of its own, the squeeze's approach cap let the car come at ``squeeze_speed``, and the rows that close
    the road only together were seen too late to stop (``tests/test_road.py``'s blocked carriageway)."""
    members = chains(linked_discs(position, radius, parked, width))
    return (jnp.min(jnp.where(members, left_room[None, :], jnp.inf), axis=1),
            jnp.min(jnp.where(members, right_room[None, :], jnp.inf), axis=1))
