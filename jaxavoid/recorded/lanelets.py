"""Routes, paths and road edges from a lanelet network (host side, NumPy; no commonroad-io import here).

The network is read through the attributes that commonroad-io's ``Lanelet`` has (``lanelet_id``, ``successor``,
``adj_left``/``adj_right`` with ``adj_*_same_direction``, ``center_vertices``, ``left_vertices``,
``right_vertices``, ``lanelet_type``), so any object with them works (the tests use small stand-ins).

- **Route** (:func:`find_route`): a shortest-path search (Dijkstra) over lanelets, from the start lanelets to the
  goal lanelets. Moving to a successor costs the current lanelet's length; a lane change to a same-direction
  neighbour costs :data:`LANE_CHANGE_COST`, so a route changes lanes only where it must. commonroad-route-planner
  would do the same job but pins commonroad-io < 2026 through commonroad-clcs (a compiled extension), so this
  search stands in for it.
- **Lane following** (:func:`follow_lane`, for time-only goals): the lanelet and its first successors, until the
  chain ends, repeats, or exceeds :data:`FOLLOW_LENGTH`.
- **Path** (:func:`route_path`): the centre lines of the route from the ego's projection onto the first one to the
  goal's projection onto the last one. A lane change from A to its neighbour B runs diagonally: the path leaves
  A's centre line a third of the way from where it entered A to A's end, and joins B's centre line at two thirds.
- **Edges** (:func:`route_edges`): for each route lanelet, the left boundary of its leftmost same-direction
  neighbour and the right boundary of its rightmost one (itself where there is none), without repeats; segments
  of consecutive lanelets need not join (``RoadEdges`` holds independent segments).
"""

from __future__ import annotations

import heapq

import numpy as np

LANE_CHANGE_COST = 10.0  # m: the price of a lane change in the route search, against the lengths of lanelets
FOLLOW_LENGTH = 2000.0  # m: how far a lane is followed for a goal without position
NOT_DRIVABLE = frozenset({"sidewalk", "crosswalk", "bicycleLane", "busLane"})  # LaneletType values


def polyline_length(points) -> np.ndarray:
    """(M,) cumulative arc length of (M, 2) points."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def project(points, point) -> float:
    """Arc length along the polyline ``points`` (M, 2) of its nearest point to ``point`` (2,)."""
    start, delta = points[:-1], np.diff(points, axis=0)
    squared = np.maximum(np.sum(delta * delta, axis=1), 1e-18)
    t = np.clip(np.sum((point - start) * delta, axis=1) / squared, 0.0, 1.0)
    distance = np.linalg.norm(start + t[:, None] * delta - point, axis=1)
    best = int(np.argmin(distance))
    return float(polyline_length(points)[best] + t[best] * np.sqrt(squared[best]))


def cut(points, low: float, high: float) -> np.ndarray:
    """The part of the polyline ``points`` (M, 2) between arc lengths ``low`` ≤ ``high``, its ends interpolated."""
    length = polyline_length(points)
    low, high = np.clip([low, high], 0.0, length[-1])
    inner = points[(length > low) & (length < high)]
    ends = np.stack([np.interp(s, length, points[:, i]) for s in (low, high) for i in (0, 1)]).reshape(2, 2)
    return np.concatenate([ends[:1], inner, ends[1:]])


def is_drivable(lanelet) -> bool:
    types = {getattr(kind, "value", str(kind)) for kind in (lanelet.lanelet_type or ())}
    return not types & NOT_DRIVABLE


def _neighbours(lanelet, lanelets) -> list[tuple[int, float, str]]:
    """(next id, cost, "successor" | "change") of every move out of ``lanelet``."""
    length = float(polyline_length(np.asarray(lanelet.center_vertices))[-1])
    moves = [(int(i), length, "successor") for i in lanelet.successor or () if i in lanelets]
    for side in ("left", "right"):
        other = getattr(lanelet, f"adj_{side}")
        if other is not None and getattr(lanelet, f"adj_{side}_same_direction") and other in lanelets:
            moves.append((int(other), LANE_CHANGE_COST, "change"))
    return [move for move in moves if is_drivable(lanelets[move[0]])]


def find_route(lanelets: dict, starts, goals) -> list[tuple[int, str]] | None:
    """The cheapest route (module docstring) from any of ``starts`` to any of ``goals`` (lanelet ids): a list of
    (lanelet id, how it was entered: "start", "successor" or "change"), or None when none exists."""
    goals = set(goals)
    queue = [(0.0, order, int(start)) for order, start in enumerate(starts) if start in lanelets]
    heapq.heapify(queue)
    came: dict[int, tuple[int | None, str]] = {start: (None, "start") for _, _, start in queue}
    cost = {start: 0.0 for _, _, start in queue}
    counter = len(queue)
    while queue:
        so_far, _, current = heapq.heappop(queue)
        if so_far > cost[current]:
            continue
        if current in goals:
            route = []
            while current is not None:
                previous, how = came[current]
                route.append((current, how))
                current = previous
            return route[::-1]
        for following, step, how in _neighbours(lanelets[current], lanelets):
            total = so_far + step
            if total < cost.get(following, np.inf):
                cost[following], came[following] = total, (current, how)
                counter += 1
                heapq.heappush(queue, (total, counter, following))
    return None


def follow_lane(lanelets: dict, start: int) -> list[tuple[int, str]]:
    """``start`` and its first successors (module docstring)."""
    route, seen, length = [(start, "start")], {start}, 0.0
    current = lanelets[start]
    while length < FOLLOW_LENGTH:
        length += float(polyline_length(np.asarray(current.center_vertices))[-1])
        following = [int(i) for i in current.successor or () if i in lanelets and int(i) not in seen]
        if not following:
            break
        seen.add(following[0])
        route.append((following[0], "successor"))
        current = lanelets[following[0]]
    return route


def route_path(lanelets: dict, route, start_point, goal_point=None) -> np.ndarray:
    """The path (M, 2) along ``route`` (module docstring), from the projection of ``start_point`` onto the first
    centre line to that of ``goal_point`` onto the last (None: the last lanelet's end)."""
    pieces, entry = [], None
    for index, (lanelet_id, _) in enumerate(route):
        centre = np.asarray(lanelets[lanelet_id].center_vertices, float)
        total = polyline_length(centre)[-1]
        if entry is None:
            entry = project(centre, np.asarray(start_point, float))
        following = route[index + 1][1] if index + 1 < len(route) else None
        if following == "change":
            leave, join = entry + (total - entry) / 3.0, entry + 2.0 * (total - entry) / 3.0
        elif following is None:
            leave = total if goal_point is None else max(project(centre, np.asarray(goal_point, float)), entry)
            join = None
        else:
            leave, join = total, 0.0
        pieces.append(cut(centre, entry, leave))
        entry = join
    points = np.concatenate(pieces)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
    return points[keep]


def _outermost(lanelets: dict, lanelet, side: str):
    seen = {lanelet.lanelet_id}
    while True:
        other = getattr(lanelet, f"adj_{side}")
        if (other is None or not getattr(lanelet, f"adj_{side}_same_direction") or other not in lanelets
                or other in seen or not is_drivable(lanelets[other])):
            return lanelet
        seen.add(other)
        lanelet = lanelets[other]


def route_edges(lanelets: dict, route) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The left and right boundary polylines of the route's carriageway (module docstring), one per lanelet."""
    left, right, used = [], [], (set(), set())
    for lanelet_id, _ in route:
        lanelet = lanelets[lanelet_id]
        for side, polylines, taken, attribute in (("left", left, used[0], "left_vertices"),
                                                  ("right", right, used[1], "right_vertices")):
            outer = _outermost(lanelets, lanelet, side)
            if outer.lanelet_id not in taken:
                taken.add(outer.lanelet_id)
                polylines.append(np.asarray(getattr(outer, attribute), float))
    return left, right
