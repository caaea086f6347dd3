"""Angles and distances that stay finite, with finite gradients, at their singular points.

Every helper here is branch-free and differentiable. The "double where" pattern (jax-md's ``safe_mask``) keeps
gradients finite where the plain formula is singular: the singular input is swapped for a harmless one *before*
the singular operation, and the result is swapped back afterwards.
"""

from __future__ import annotations

import jax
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


def small_min(values):
    """``jnp.min(values, axis=-1)`` over a small static last axis, as a pairwise tree of elementwise minima unrolled
    at trace time.

    Under ``vmap`` a ``jnp.min`` over such an axis becomes a narrow row reduction of a (batch, k) array, which XLA:CPU
    can run slower than k − 1 elementwise minima of (batch,) columns fused with their producer. Not a general rule:
    where the producer has several consumers the columns can make XLA duplicate it, so use it where measured to help
    (``sweeps/throughput.py`` before and after).
    """
    values = jnp.asarray(values)
    columns = [values[..., i] for i in range(values.shape[-1])]
    while len(columns) > 1:
        paired = [jnp.minimum(columns[i], columns[i + 1]) for i in range(0, len(columns) - 1, 2)]
        columns = paired + columns[len(paired) * 2:]
    return columns[0]


def safe_norm(vector, axis=-1):
    """Euclidean norm over ``axis`` whose gradient at the zero vector is 0 instead of NaN."""
    squared = jnp.sum(vector * vector, axis=axis)
    nonzero = squared > _TINY_SQUARED
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, squared, 1.0)), 0.0)


# Minimax coefficients of atan(t) = t + t·z·P(z), z = t², on |t| ≤ tan(π/8) (the classic single-precision
# rational-free form): with the range reduction below the error is about 1e-7 rad, float32 resolution.
_ATAN_COEFFICIENTS = (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1)
_TAN_PI_8 = 0.41421356237309503


@jax.custom_jvp
def _atan2_float32(y, x):
    """atan2 from multiplies, one division and selects: XLA's CPU atan2 is a scalar library call, about 30× slower
    per element, and dominated the planner's run time."""
    abs_x, abs_y = jnp.abs(x), jnp.abs(y)
    small, large = jnp.minimum(abs_x, abs_y), jnp.maximum(abs_x, abs_y)
    t = small / jnp.where(large > 0.0, large, 1.0)  # in [0, 1]
    reduced = t > _TAN_PI_8
    t = jnp.where(reduced, (t - 1.0) / (t + 1.0), t)
    z = t * t
    poly = _ATAN_COEFFICIENTS[0]
    for coefficient in _ATAN_COEFFICIENTS[1:]:
        poly = poly * z + coefficient
    angle = t + t * z * poly + jnp.where(reduced, 0.25 * jnp.pi, 0.0)
    angle = jnp.where(abs_y > abs_x, 0.5 * jnp.pi - angle, angle)
    angle = jnp.where(x < 0.0, jnp.pi - angle, angle)
    return jnp.where(jnp.signbit(y), -angle, angle)


@_atan2_float32.defjvp
def _atan2_float32_jvp(primals, tangents):
    """The exact derivative, d atan2(y, x) = (x·dy − y·dx) / (x² + y²) (0 at the origin), not the polynomial's:
    differentiating the range reduction and the selects made the backward pass of a relaxed rollout with road
    edges about 3× the HLO and half again its compile time (45 → 26 s for one rollout's gradient)."""
    y, x = primals
    dy, dx = tangents
    squared = x * x + y * y
    nonzero = squared > 0.0
    rate = (x * dy - y * dx) / jnp.where(nonzero, squared, 1.0)
    return _atan2_float32(y, x), jnp.where(nonzero, rate, 0.0)


def arctan2(y, x):
    """atan2(y, x) in [−π, π]: the fast kernel in float32, ``jnp.arctan2`` (exact to float64) otherwise."""
    y, x = jnp.asarray(y), jnp.asarray(x)
    if jnp.result_type(y, x) == jnp.float32:
        return _atan2_float32(y, x)
    return jnp.arctan2(y, x)


def safe_sqrt(value):
    """√value for value ≥ 0, with value 0 and gradient 0 (instead of inf) below 1e-18."""
    positive = value > 1e-18
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, value, 1.0)), 0.0)


def safe_hypot(x, y):
    """√(x² + y²) from separate components (which vectorise better than (…, 2) rows); gradient 0 at the origin."""
    return safe_sqrt(x * x + y * y)


def safe_atan2(y, x, fallback=0.0):
    """``atan2(y, x)``, or ``fallback`` where (x, y) is (numerically) the zero vector; gradients stay finite."""
    nonzero = x * x + y * y > _TINY_SQUARED
    angle = arctan2(jnp.where(nonzero, y, 0.0), jnp.where(nonzero, x, 1.0))
    return jnp.where(nonzero, angle, fallback)


def offset_from_segment(px, py, vx, vy):
    """Components of p − c, c the point of the segment 0→v closest to p (p, v given relative to the segment's
    start, x and y separately, any common shape); a zero-length segment is its start point."""
    length_squared = vx * vx + vy * vy
    long_enough = length_squared > _TINY_SQUARED
    projection = (px * vx + py * vy) / jnp.where(long_enough, length_squared, 1.0)
    fraction = jnp.where(long_enough, jnp.clip(projection, 0.0, 1.0), 0.0)
    return px - fraction * vx, py - fraction * vy


def point_segment_distance(point, start, end):
    """Distance from ``point`` (..., 2) to the segment ``start``→``end`` (..., 2); a zero-length segment is a point."""
    segment, relative = end - start, point - start
    gx, gy = offset_from_segment(relative[..., 0], relative[..., 1], segment[..., 0], segment[..., 1])
    return safe_norm(jnp.stack([gx, gy], axis=-1))


@jax.custom_jvp
def pseudo_angle(x, y):
    """A monotone stand-in for atan2(y, x) on (−π, π], in (−2, 2]: the position of (x, y)'s direction along the
    unit diamond |x| + |y| = 1, counter-clockwise from (1, 0). One division, no transcendental; (0, 0) gives 0.

    Its derivative is one expression in every quadrant, dp = (x·dy − y·dx) / (|x| + |y|)² (0 at the origin), given
    as the JVP: differentiating the quadrant selects repeated each branch in the backward pass, and the sign of
    |x| at x = 0 gave a wrong slope on the axes."""
    norm = jnp.abs(x) + jnp.abs(y)
    a = y / jnp.where(norm > 0.0, norm, 1.0)
    return jnp.where(x >= 0.0, a, jnp.where(y >= 0.0, 2.0 - a, -2.0 - a))


@pseudo_angle.defjvp
def _pseudo_angle_jvp(primals, tangents):
    x, y = primals
    dx, dy = tangents
    norm = jnp.abs(x) + jnp.abs(y)
    nonzero = norm > 0.0
    safe = jnp.where(nonzero, norm, 1.0)
    return pseudo_angle(x, y), jnp.where(nonzero, (x * dy - y * dx) / (safe * safe), 0.0)


def from_pseudo_angle(p):
    """The angle of :func:`pseudo_angle` value ``p`` (any real: taken modulo 4), rad: atan2 of the diamond point it
    names."""
    p = p - 4.0 * jnp.round(p / 4.0)
    a = jnp.where(p > 1.0, 2.0 - p, jnp.where(p < -1.0, -2.0 - p, p))
    x = jnp.where(jnp.abs(p) > 1.0, jnp.abs(a) - 1.0, 1.0 - jnp.abs(a))
    return arctan2(a, x)
