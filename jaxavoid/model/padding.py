"""Padding scenes to common sizes, on the host: one helper for every padded axis (recorded scenes in
:mod:`jaxavoid.recorded.commonroad`, mixed scenario banks in :mod:`jaxavoid.rl.bank`).

Padding is chosen so that it changes nothing the loop computes from a scene:

- obstacle rows: zeros with ``valid`` False (masked everywhere);
- edge segments: zeros with ``valid`` False;
- path vertices: repeats of the last vertex, its arc length and its tangent (zero-length segments at the goal:
  the path's length L, goal g and goal direction t_g are unchanged, and so is P(s) for s < L). Beyond L, the
  run-out P(s) = g + (s − L)·t_g is then evaluated from g instead of from the last real vertex: the same point up
  to float rounding.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxavoid.core.validation import ValidationError
from jaxavoid.model.traffic import LaneTraffic


def pad_axis(array, size: int, axis: int, mode: str = "zero"):
    """``array`` (host) padded along ``axis`` to ``size``: zeros (False), or repeats of its last entry
    (``"edge"``)."""
    array = np.asarray(array)
    missing = size - array.shape[axis]
    if missing <= 0:
        return array
    widths = [(0, 0)] * array.ndim
    widths[axis] = (0, missing)
    return np.pad(array, widths, mode="edge" if mode == "edge" and array.shape[axis] else "constant")


def scene_sizes(batch) -> tuple[int, int, int]:
    """(M path vertices, N obstacle rows, K edge segments per side; 0 without edges) of a batched Scenario."""
    edges = 0 if batch.edges is None else int(np.shape(batch.edges.valid)[-1])
    return (int(np.shape(batch.path.points)[-2]), int(np.shape(batch.obstacles.valid)[-1]), edges)


def pad_scenarios(batch, *, points: int, capacity: int, edge_segments: int, lanes: bool = False):
    """A batched synthetic Scenario (leading axis S) padded to ``points`` path vertices (M), ``capacity`` obstacle
    rows (N) and ``edge_segments`` edge segments per side (K) as the module docstring says. Recorded scenes
    (``recording`` and the other recorded fields set) are refused: their rows pad over time as well
    (:func:`jaxavoid.recorded.commonroad.read_many`).

    Lane traffic (:class:`~jaxavoid.model.traffic.LaneTraffic`) pads like the path (each lane's vertices, repeats
    of its last one) and the obstacle rows (rows that follow no lane). ``lanes=True`` gives a batch without lane
    traffic one in which no row follows a lane (each row's lane is the padded path, never read), so that it joins
    a batch with lane traffic: the same pytree, the same steps to float32 rounding (eq 10 for every row)."""
    if any(getattr(batch, name) is not None for name in ("recording", "obstacle_ids", "limits", "goal",
                                                         "footprints")):
        raise ValidationError("pad_scenarios pads synthetic scenes only (no recording, ids, limits, goal or "
                              "footprints)")
    m, n, k = scene_sizes(batch)
    if points < m or capacity < n or edge_segments < k:
        raise ValidationError(f"pad_scenarios cannot shrink a batch: it has M = {m}, N = {n}, K = {k}; asked for "
                              f"M = {points}, N = {capacity}, K = {edge_segments}")

    def pad(array, size, axis, mode="zero"):
        return jnp.asarray(pad_axis(array, size, axis, mode), jnp.asarray(array).dtype)

    path = batch.path
    path = dataclasses.replace(path, points=pad(path.points, points, 1, "edge"),
                               arc_length=pad(path.arc_length, points, 1, "edge"),
                               tangent=pad(path.tangent, points - 1, 1, "edge"))
    obstacles = batch.obstacles
    obstacles = dataclasses.replace(obstacles, position=pad(obstacles.position, capacity, 1),
                                    velocity=pad(obstacles.velocity, capacity, 1),
                                    radius=pad(obstacles.radius, capacity, 1), valid=pad(obstacles.valid, capacity, 1))
    edges = batch.edges
    if edges is not None:
        edges = dataclasses.replace(edges, start=pad(edges.start, edge_segments, 2),
                                    end=pad(edges.end, edge_segments, 2), valid=pad(edges.valid, edge_segments, 2))
    traffic = batch.lanes
    if traffic is None and lanes:
        count = np.shape(path.points)[0]
        rows = lambda array: jnp.broadcast_to(array[:, None], (count, capacity) + array.shape[1:])  # noqa: E731
        traffic = LaneTraffic(lane=dataclasses.replace(path, points=rows(path.points), arc_length=rows(
            path.arc_length), tangent=rows(path.tangent)), start=jnp.zeros((count, capacity), path.points.dtype),
            speed=jnp.zeros((count, capacity), path.points.dtype), follows=jnp.zeros((count, capacity), bool))
    elif traffic is not None:
        lane = traffic.lane
        lane = dataclasses.replace(lane, points=pad(pad(lane.points, points, 2, "edge"), capacity, 1),
                                   arc_length=pad(pad(lane.arc_length, points, 2, "edge"), capacity, 1),
                                   tangent=pad(pad(lane.tangent, points - 1, 2, "edge"), capacity, 1))
        traffic = LaneTraffic(lane=lane, start=pad(traffic.start, capacity, 1), speed=pad(traffic.speed, capacity, 1),
                              follows=pad(traffic.follows, capacity, 1))
    return dataclasses.replace(batch, path=path, obstacles=obstacles, edges=edges, lanes=traffic)


def with_lane_traffic(batches: list) -> list:
    """Batches to join: when some carry lane traffic and others none, the others get lane traffic that no row
    follows (:func:`pad_scenarios` with ``lanes=True`` at their own sizes), so that all share one pytree."""
    if all(batch.lanes is None for batch in batches) or all(batch.lanes is not None for batch in batches):
        return batches
    return [batch if batch.lanes is not None else pad_scenarios(batch, **dict(zip(
        ("points", "capacity", "edge_segments"), scene_sizes(batch), strict=True)), lanes=True)
            for batch in batches]
