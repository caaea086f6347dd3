"""Angles and distances that stay finite, with finite gradients, at their singular points.

Every helper here is branch-free and differentiable. The "double where" pattern (jax-md's ``safe_mask``) keeps
gradients finite where the plain formula is singular: the singular input is swapped for a harmless one *before*
the singular operation, and the result is swapped back afterwards.
"""

from __future__ import annotations

import jax.numpy as jnp

TWO_PI = 2.0 * jnp.pi

# Below this squared length a vector has no direction; the value is far below float32 resolution at road scale.
_TINY_SQUARED = 1e-12


def wrap_angle(angle):
    """Wrap an angle to [-π, π]: ``a - 2π·round(a / 2π)``.

    Cheaper than ``arctan2(sin a, cos a)`` (no transcendental) and with derivative exactly 1 everywhere.
    ``round`` is round-half-to-even, so ±π map to ±π.
    """
    return angle - TWO_PI * jnp.round(angle / TWO_PI)


def angle_difference(a, b):
    """Δ(a, b) of eq 20: the smallest absolute angle between two directions, in [0, π]."""
    return jnp.abs(wrap_angle(a - b))


def safe_norm(vector, axis=-1):
    """Euclidean norm over ``axis`` whose gradient at the zero vector is 0 instead of NaN."""
    squared = jnp.sum(vector * vector, axis=axis)
    nonzero = squared > _TINY_SQUARED
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, squared, 1.0)), 0.0)


def safe_atan2(y, x, fallback=0.0):
    """``atan2(y, x)``, or ``fallback`` where (x, y) is (numerically) the zero vector; gradients stay finite."""
    nonzero = x * x + y * y > _TINY_SQUARED
    angle = jnp.arctan2(jnp.where(nonzero, y, 0.0), jnp.where(nonzero, x, 1.0))
    return jnp.where(nonzero, angle, fallback)


def point_segment_distance(point, start, end):
    """Distance from ``point`` (..., 2) to the segment ``start``→``end`` (..., 2); a zero-length segment is a point."""
    segment = end - start
    length_squared = jnp.sum(segment * segment, axis=-1)
    long_enough = length_squared > _TINY_SQUARED
    projection = jnp.sum((point - start) * segment, axis=-1) / jnp.where(long_enough, length_squared, 1.0)
    fraction = jnp.where(long_enough, jnp.clip(projection, 0.0, 1.0), 0.0)
    closest = start + fraction[..., None] * segment
    return safe_norm(point - closest)


def unit_vector(angle):
    """(cos a, sin a) stacked on a new last axis."""
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)
