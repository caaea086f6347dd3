"""Polyline thinning (host side): the Douglas–Peucker rule.

Lanelet boundaries of recorded maps carry a vertex every metre or so, most of them collinear (up to 129 per
lanelet in US-101). Every path vertex and edge segment costs the planners work at every step, so polylines are
thinned: a vertex is dropped when the chord that replaces it stays within ``tolerance`` of it, and the first and
last vertices are kept. The result deviates from the original by at most ``tolerance``.
"""

from __future__ import annotations

import numpy as np


def _deviation(points, first: int, last: int) -> np.ndarray:
    """Distances of points[first + 1 : last] from the segment points[first] → points[last]."""
    a, b = points[first], points[last]
    inner = points[first + 1:last]
    delta = b - a
    squared = float(delta @ delta)
    if squared <= 1e-24:
        return np.linalg.norm(inner - a, axis=1)
    t = np.clip((inner - a) @ delta / squared, 0.0, 1.0)
    return np.linalg.norm(inner - (a + t[:, None] * delta), axis=1)


def simplify(points, tolerance: float) -> np.ndarray:
    """The vertices of the (M, 2) polyline ``points`` that Douglas–Peucker keeps at ``tolerance`` (m), in order."""
    points = np.asarray(points, float)
    if points.shape[0] <= 2:
        return points
    keep = np.zeros(points.shape[0], bool)
    keep[[0, -1]] = True
    stack = [(0, points.shape[0] - 1)]
    while stack:  # explicit stack: a recursion would be as deep as the polyline on a smooth curve
        first, last = stack.pop()
        if last - first < 2:
            continue
        deviation = _deviation(points, first, last)
        worst = int(np.argmax(deviation))
        if deviation[worst] > tolerance:
            middle = first + 1 + worst
            keep[middle] = True
            stack += [(first, middle), (middle, last)]
    return points[keep]
