"""Obstacle shapes as discs (host side, NumPy): the planners and the collision test see discs only.

A rectangle of length l and width w (l ≥ w after swapping the axes) is cut into n = ⌈l / w⌉ equal pieces along its
length (at most ``max_discs``); piece k has its centre at x_k = −l/2 + (k + ½)·l/n on the long axis and is covered
by the disc of radius r = √((l/2n)² + (w/2)²) around it, the piece's circumscribed circle. Every point of the
rectangle lies in some piece, so the union covers the rectangle, its corners included (a corner lies on the
boundary of its end disc). The covers overstate the rectangle by r − w/2 to each side, 0.27 m for a 4.5 × 1.8 m
car with three discs; part two of the recorded-traffic work judges collisions on exact rectangles instead.

A circle is one disc. A polygon is one disc around its vertices' centroid through its farthest vertex.
"""

from __future__ import annotations

import math

import numpy as np

MAX_DISCS = 8  # per rectangle: a 40 m articulated bus at 2.5 m width would need 16; 8 keeps N bounded


def rectangle_discs(length: float, width: float, max_discs: int = MAX_DISCS) -> tuple[np.ndarray, float]:
    """The cover of a rectangle centred at the origin with its length along x: (n, 2) disc centres in the body
    frame and their common radius r (module docstring)."""
    along_x = length >= width
    long, short = (length, width) if along_x else (width, length)
    count = int(min(max(math.ceil(long / max(short, 1e-9) - 1e-9), 1), max_discs))
    piece = long / count
    offsets = -0.5 * long + (np.arange(count) + 0.5) * piece
    centres = np.stack([offsets, np.zeros(count)], axis=-1)
    if not along_x:
        centres = centres[:, ::-1]
    return centres, float(math.hypot(0.5 * piece, 0.5 * short))


def polygon_disc(vertices) -> tuple[np.ndarray, float]:
    """One disc covering a polygon: centred on the mean of its (K, 2) vertices, through the farthest one."""
    vertices = np.asarray(vertices, float)
    centre = vertices.mean(axis=0)
    return centre[None, :], float(np.max(np.linalg.norm(vertices - centre, axis=1)))


def place_discs(centres, position, heading) -> np.ndarray:
    """Disc centres in the world: ``centres`` (n, 2) in the body frame, rotated by ``heading`` (T,) and moved to
    ``position`` (T, 2): (T, n, 2)."""
    cos, sin = np.cos(heading)[:, None], np.sin(heading)[:, None]
    x = position[:, None, 0] + cos * centres[None, :, 0] - sin * centres[None, :, 1]
    y = position[:, None, 1] + sin * centres[None, :, 0] + cos * centres[None, :, 1]
    return np.stack([x, y], axis=-1)
