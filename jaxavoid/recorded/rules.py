"""A file's per-scene rules on the host: its speed limit and its goal region as arrays
(:class:`~jaxavoid.model.scene_rules.SceneLimits`, :class:`~jaxavoid.model.scene_rules.GoalRegion`).

- **Speed limit**: the lowest posted along the route, from the route lanelets' own speed-limit attribute
  (``speed_limit``, the 2018b format) and the speed-limit signs (``MAX_SPEED`` elements, value in m/s) the route
  lanelets refer to; NaN where there is none (the loop then takes max(v_0, ``Params.vehicle.max_speed``)).
- **Goal**: one row per (goal state, shape): the shape's outline (a shape group gives its members), its time
  window in seconds from the planning problem's start, its speed interval and its orientation interval; a state
  without a position gives one row without a shape.

Read by attribute, without importing commonroad-io.
"""

from __future__ import annotations

import math

import numpy as np

from jaxavoid.model.scene_rules import ANGLE_INTERVAL, NO_ANGLE, PLAIN_INTERVAL


def route_speed_limit(network, lanelets: dict, route) -> float:
    """The lowest speed limit posted along ``route`` ((lanelet id, ...) pairs), m/s, or NaN."""
    limits = []
    for lanelet_id, *_ in route:
        lanelet = lanelets[lanelet_id]
        own = getattr(lanelet, "speed_limit", None)
        if own is not None and math.isfinite(float(own)):
            limits.append(float(own))
        for sign_id in getattr(lanelet, "traffic_signs", None) or ():
            sign = network.find_traffic_sign_by_id(sign_id)
            for element in getattr(sign, "traffic_sign_elements", ()):
                kind = getattr(element.traffic_sign_element_id, "name", "")
                if kind == "MAX_SPEED" and element.additional_values:
                    limits.append(float(element.additional_values[0]))
    return min(limits) if limits else math.nan


def _interval(value, default):
    if value is None:
        return default
    if hasattr(value, "start") and hasattr(value, "end"):
        return float(value.start), float(value.end)
    return float(value), float(value)


def goal_rows(problem, start_step: int, dt_file: float) -> list[dict]:
    """The goal's rows (module docstring) as dicts of host values."""
    rows = []
    for state in problem.goal.state_list:
        low, high = _interval(getattr(state, "time_step", None), (-math.inf, math.inf))
        orientation = getattr(state, "orientation", None)
        kind = (NO_ANGLE if orientation is None
                else ANGLE_INTERVAL if type(orientation).__name__ == "AngleInterval" else PLAIN_INTERVAL)
        common = {"time": ((low - start_step) * dt_file, (high - start_step) * dt_file),
                  "speed": _interval(getattr(state, "velocity", None), (-math.inf, math.inf)),
                  "angle": _interval(orientation, (0.0, 0.0)), "angle_kind": kind}
        position = getattr(state, "position", None)
        if position is None:
            rows.append({**common, "vertices": None})
            continue
        for shape in list(getattr(position, "shapes", None) or [position]):
            outline = np.asarray(shape.shapely_object.exterior.coords, float)[:-1]
            rows.append({**common, "vertices": outline})
    return rows


def goal_arrays(rows: list[dict], count: int, vertices: int) -> dict:
    """The rows padded to ``count`` rows of ``vertices`` points (the last point repeated; padding rows invalid),
    as the fields of :class:`~jaxavoid.model.scene_rules.GoalRegion` (NumPy)."""
    outline = np.zeros((count, vertices, 2))
    for i, row in enumerate(rows):
        if row["vertices"] is not None:
            points = row["vertices"]
            outline[i] = np.concatenate([points, np.repeat(points[-1:], vertices - len(points), 0)])
    pad = count - len(rows)
    return {"vertices": outline,
            "has_shape": np.array([row["vertices"] is not None for row in rows] + [False] * pad),
            "time": np.array([row["time"] for row in rows] + [(0.0, 0.0)] * pad, float),
            "speed": np.array([row["speed"] for row in rows] + [(0.0, 0.0)] * pad, float),
            "angle": np.array([row["angle"] for row in rows] + [(0.0, 0.0)] * pad, float),
            "angle_kind": np.array([row["angle_kind"] for row in rows] + [NO_ANGLE] * pad, np.int32),
            "valid": np.arange(count) < len(rows),
            "positional": np.array(any(row["vertices"] is not None for row in rows))}


def goal_sizes(rows: list[dict]) -> tuple[int, int]:
    """(rows, most vertices) of a goal."""
    return len(rows), max([len(row["vertices"]) for row in rows if row["vertices"] is not None], default=1)
