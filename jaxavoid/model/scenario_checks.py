"""Host-side checks of a scenario's road edges, recording, scene limits, goal region and footprints, before any
tracing (the scenario's own fields are
checked by :func:`jaxavoid.model.scenarios.validate_scenario`, which calls these)."""

from __future__ import annotations

import numpy as np

from jaxavoid.core.validation import (
    ANY,
    NON_NEGATIVE,
    POSITIVE,
    Interval,
    ValidationError,
    check_values,
    host_array,
)
from jaxavoid.model.footprints import COVERED, DISC, Footprints
from jaxavoid.model.obstacles import Recording
from jaxavoid.model.road import RoadEdges
from jaxavoid.model.scene_rules import NO_ANGLE, PLAIN_INTERVAL, GoalRegion, SceneLimits
from jaxavoid.model.traffic import LaneTraffic


def validate_edges(edges: RoadEdges, lead: tuple) -> None:
    """Refuse road edges of the wrong type, shape (``lead`` + (2, K, 2)), dtype or values."""
    if not isinstance(edges, RoadEdges):
        raise ValidationError(f"edges must be a jaxavoid RoadEdges or None, got {type(edges).__name__}")
    shape = np.shape(edges.start)
    if len(shape) != len(lead) + 3 or shape[len(lead)] != 2 or shape[-1] != 2:
        raise ValidationError(f"edges.start must have shape {shape_text(lead + (2, 'K', 2))}, got {shape}")
    capacity = shape[-2]
    for name, value, expected in (("edges.start", edges.start, lead + (2, capacity, 2)),
                                  ("edges.end", edges.end, lead + (2, capacity, 2)),
                                  ("edges.valid", edges.valid, lead + (2, capacity))):
        if np.shape(value) != expected:
            raise ValidationError(f"{name} must have shape {shape_text(expected)}, got {np.shape(value)}")
    check_values("edges.start", edges.start, ANY, unit="m")
    check_values("edges.end", edges.end, ANY, unit="m")
    valid = host_array("edges.valid", edges.valid, dtype=None)
    if valid is not None and valid.dtype != np.bool_:
        raise ValidationError(f"edges.valid must be boolean, got dtype {valid.dtype}")


def validate_recording(recording: Recording, lead: tuple, capacity: int) -> None:
    """Refuse a recording of the wrong type, shape (``lead`` + (T, ``capacity``, …)), dtype or values."""
    if not isinstance(recording, Recording):
        raise ValidationError(f"recording must be a jaxavoid Recording or None, got {type(recording).__name__}")
    shape = np.shape(recording.valid)
    if len(shape) != len(lead) + 2 or shape[-1] != capacity or shape[-2] < 1:
        raise ValidationError(f"recording.valid must have shape {shape_text(lead + ('T', capacity))} with T >= 1, "
                              f"got {shape} (config.obstacle_capacity is {capacity})")
    steps = shape[-2]
    for name, value, expected in (("recording.position", recording.position, lead + (steps, capacity, 2)),
                                  ("recording.velocity", recording.velocity, lead + (steps, capacity, 2)),
                                  ("recording.persistent", recording.persistent, lead + (capacity,))):
        if np.shape(value) != expected:
            raise ValidationError(f"{name} must have shape {shape_text(expected)}, got {np.shape(value)}")
    check_values("recording.position", recording.position, ANY, unit="m")
    check_values("recording.velocity", recording.velocity, ANY, unit="m/s")
    for name, value in (("recording.valid", recording.valid), ("recording.persistent", recording.persistent)):
        array = host_array(name, value, dtype=None)
        if array is not None and array.dtype != np.bool_:
            raise ValidationError(f"{name} must be boolean, got dtype {array.dtype}")


def validate_lanes(lanes: LaneTraffic, lead: tuple, capacity: int) -> None:
    """Refuse lane traffic of the wrong type, shape (``lead`` + (``capacity``, …)), dtype or values."""
    if not isinstance(lanes, LaneTraffic):
        raise ValidationError(f"lanes must be a jaxavoid LaneTraffic or None, got {type(lanes).__name__}")
    shape = np.shape(lanes.lane.points)
    if len(shape) != len(lead) + 3 or shape[len(lead)] != capacity or shape[-2] < 2 or shape[-1] != 2:
        raise ValidationError(f"lanes.lane.points must have shape {shape_text(lead + (capacity, 'M', 2))} with "
                              f"M >= 2, got {shape} (config.obstacle_capacity is {capacity})")
    points = shape[-2]
    for name, value, expected in (("lanes.lane.arc_length", lanes.lane.arc_length, lead + (capacity, points)),
                                  ("lanes.lane.tangent", lanes.lane.tangent, lead + (capacity, points - 1, 2)),
                                  ("lanes.start", lanes.start, lead + (capacity,)),
                                  ("lanes.speed", lanes.speed, lead + (capacity,)),
                                  ("lanes.follows", lanes.follows, lead + (capacity,))):
        if np.shape(value) != expected:
            raise ValidationError(f"{name} must have shape {shape_text(expected)}, got {np.shape(value)}")
    check_values("lanes.lane.points", lanes.lane.points, ANY, unit="m")
    check_values("lanes.lane.arc_length", lanes.lane.arc_length, NON_NEGATIVE, unit="m")
    check_values("lanes.start", lanes.start, ANY, unit="m")
    check_values("lanes.speed", lanes.speed, ANY, unit="m/s")
    follows = host_array("lanes.follows", lanes.follows, dtype=None)
    if follows is not None and follows.dtype != np.bool_:
        raise ValidationError(f"lanes.follows must be boolean, got dtype {follows.dtype}")


def shape_text(shape) -> str:
    """A shape for an error message, ``None`` (the batch) written S."""
    inner = ", ".join("S" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def _check_shape(name: str, value, expected: tuple) -> None:
    if np.shape(value) != expected:
        raise ValidationError(f"{name} must have shape {shape_text(expected)}, got {np.shape(value)}")


def validate_limits(limits: SceneLimits, lead: tuple) -> None:
    """Refuse a scene speed limit that is not NaN (no limit on the map) or a positive finite speed."""
    _check_shape("limits.speed_limit", limits.speed_limit, lead)
    array = host_array("limits.speed_limit", limits.speed_limit)
    if array is not None and np.any(~np.isnan(array) & ~(np.isfinite(array) & (array > 0.0))):
        raise ValidationError("limits.speed_limit must be NaN (no limit) or a finite speed > 0 m/s, got "
                              f"{array[~np.isnan(array) & ~(np.isfinite(array) & (array > 0.0))].ravel()[0]!r}")


def validate_goal(goal: GoalRegion, lead: tuple) -> None:
    """Refuse a goal region whose rows disagree in shape, or whose polygons and windows are not finite, ordered
    windows (speed bounds may be ±inf: not given)."""
    shape = np.shape(goal.valid)
    if len(shape) != len(lead) + 1:
        raise ValidationError(f"goal.valid must have shape {shape_text(lead + ('G',))}, got {shape}")
    rows = shape[-1]
    vertices = np.shape(goal.vertices)
    if len(vertices) != len(lead) + 3 or vertices[len(lead)] != rows or vertices[-1] != 2:
        raise ValidationError(f"goal.vertices must have shape {shape_text(lead + (rows, 'V', 2))}, got {vertices}")
    for name, value, expected in (("goal.has_shape", goal.has_shape, lead + (rows,)),
                                  ("goal.time", goal.time, lead + (rows, 2)),
                                  ("goal.speed", goal.speed, lead + (rows, 2)),
                                  ("goal.angle", goal.angle, lead + (rows, 2)),
                                  ("goal.angle_kind", goal.angle_kind, lead + (rows,)),
                                  ("goal.positional", goal.positional, lead)):
        _check_shape(name, value, expected)
    check_values("goal.vertices", goal.vertices, ANY, unit="m")
    check_values("goal.angle", goal.angle, ANY, unit="rad")
    check_values("goal.angle_kind", goal.angle_kind, Interval(NO_ANGLE, PLAIN_INTERVAL))
    for name, value, unit in (("goal.time", goal.time, "s"), ("goal.speed", goal.speed, "m/s")):
        array = host_array(name, value)
        if array is not None and (np.any(np.isnan(array)) or np.any(array[..., 0] > array[..., 1])):
            raise ValidationError(f"{name} must hold (low, high) windows with low <= high, no NaN, {unit}")
    time = host_array("goal.time", goal.time)
    if time is not None and not np.all(np.isfinite(time)):
        raise ValidationError("goal.time must be finite, s")


def validate_footprints(footprints: Footprints, lead: tuple, capacity: int) -> None:
    """Refuse footprints whose kinds are unknown, extents negative or not finite, or whose rectangles' track
    does not match the disc rows (``lead`` + (T, ``capacity``, 2))."""
    for name, value in (("footprints.kind", footprints.kind), ("footprints.half_length", footprints.half_length),
                        ("footprints.half_width", footprints.half_width)):
        _check_shape(name, value, lead + (capacity,))
    centre = np.shape(footprints.centre)
    if len(centre) != len(lead) + 3 or centre[-2:] != (capacity, 2):
        raise ValidationError(f"footprints.centre must have shape {shape_text(lead + ('T', capacity, 2))}, "
                              f"got {centre}")
    _check_shape("footprints.heading", footprints.heading, centre[:-1])
    for name in ("ego_half_length", "ego_half_width"):
        _check_shape(f"footprints.{name}", getattr(footprints, name), lead)
        check_values(f"footprints.{name}", getattr(footprints, name), POSITIVE, unit="m")
    check_values("footprints.kind", footprints.kind, Interval(DISC, COVERED))
    check_values("footprints.half_length", footprints.half_length, NON_NEGATIVE, unit="m")
    check_values("footprints.half_width", footprints.half_width, NON_NEGATIVE, unit="m")
    check_values("footprints.centre", footprints.centre, ANY, unit="m")
    check_values("footprints.heading", footprints.heading, ANY, unit="rad")
