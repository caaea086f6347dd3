"""Host-side road geometry for the figures: the path's vertex normals and a scenario's edges as polylines."""

from __future__ import annotations

import numpy as np


def vertex_normals(points: np.ndarray) -> np.ndarray:
    """(M, 2) unit left normals at the vertices of an (M, 2) polyline (mean of the adjacent segments' tangents)."""
    segment = np.diff(points, axis=0)
    length = np.linalg.norm(segment, axis=1, keepdims=True)
    tangent = np.divide(segment, length, out=np.zeros_like(segment), where=length > 0)
    nonzero = np.flatnonzero(length[:, 0] > 0)
    if nonzero.size:  # zero-length (padding) segments take the nearest earlier non-zero tangent, else the first
        index = np.maximum.accumulate(np.where(length[:, 0] > 0, np.arange(len(segment)), -1))
        tangent = tangent[np.where(index >= 0, index, nonzero[0])]
    vertex = np.concatenate([tangent[:1], tangent[:-1] + tangent[1:], tangent[-1:]])
    norm = np.linalg.norm(vertex, axis=1, keepdims=True)
    vertex = np.where(norm > 1e-9, vertex / np.where(norm > 1e-9, norm, 1.0), np.concatenate([tangent, tangent[-1:]]))
    return np.stack([-vertex[:, 1], vertex[:, 0]], axis=-1)


def edge_polylines(start: np.ndarray, end: np.ndarray, valid: np.ndarray):
    """Host: (left, right) polylines (M, 2) from one road's padded segments (2, K, 2), or None when no segment is
    valid (an open area)."""
    if not valid.any():
        return None
    sides = []
    for side in range(2):
        keep = np.flatnonzero(valid[side])
        sides.append(np.concatenate([start[side, keep], end[side, keep[-1:]]]) if keep.size else np.zeros((0, 2)))
    return sides
