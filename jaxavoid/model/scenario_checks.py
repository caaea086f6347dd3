"""Host-side checks of a scenario's road edges and recording, before any tracing (the scenario's own fields are
checked by :func:`jaxavoid.model.scenarios.validate_scenario`, which calls these)."""

from __future__ import annotations

import numpy as np

from jaxavoid.core.validation import ANY, ValidationError, check_values, host_array
from jaxavoid.model.obstacles import Recording
from jaxavoid.model.road import RoadEdges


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


def shape_text(shape) -> str:
    """A shape for an error message, ``None`` (the batch) written S."""
    inner = ", ".join("S" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"
