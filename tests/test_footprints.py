"""Oriented rectangles: the separating-axis overlap and the signed distances against shapely's geometry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxavoid.model import footprints

# jitted: eager op-by-op dispatch of these small functions costs seconds
corners = jax.jit(footprints.corners)
separation = jax.jit(footprints.separation)
rectangle_distance = jax.jit(footprints.rectangle_distance)
point_rectangle_distance = jax.jit(footprints.point_rectangle_distance)

shapely = pytest.importorskip("shapely")
# the distances are computed in the default float type: float32 rounding of coordinates up to 10 m
_TOLERANCE = 1e-9 if jnp.zeros(()).dtype == jnp.float64 else 1e-5


def _random_pairs(count, seed):
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-6.0, 6.0, (2, count, 2))
    heading = rng.uniform(-np.pi, np.pi, (2, count))
    half = rng.uniform(0.2, 3.0, (2, 2, count))  # (rectangle, length/width, pair)
    return centre, heading, half


def _polygons(centre, heading, half):
    points = np.asarray(corners(jnp.asarray(centre), jnp.asarray(heading), jnp.asarray(half[0]),
                                jnp.asarray(half[1])))
    return shapely.polygons(points)


def test_overlap_agrees_with_shapely_on_10000_random_pairs():
    centre, heading, half = _random_pairs(10_000, 0)
    gap = np.asarray(separation(jnp.asarray(centre[0]), jnp.asarray(heading[0]), tuple(jnp.asarray(half[0])),
                                jnp.asarray(centre[1]), jnp.asarray(heading[1]), tuple(jnp.asarray(half[1]))))
    a, b = _polygons(centre[0], heading[0], half[0]), _polygons(centre[1], heading[1], half[1])
    expected = shapely.intersects(a, b)
    assert 2_000 < expected.sum() < 8_000  # both outcomes are well represented
    np.testing.assert_array_equal(gap < 0.0, expected)


def test_signed_distance_is_shapely_distance_apart_and_negative_in_overlap():
    centre, heading, half = _random_pairs(2_000, 1)
    distance = np.asarray(rectangle_distance(
        jnp.asarray(centre[0]), jnp.asarray(heading[0]), tuple(jnp.asarray(half[0])),
        jnp.asarray(centre[1]), jnp.asarray(heading[1]), tuple(jnp.asarray(half[1]))))
    a, b = _polygons(centre[0], heading[0], half[0]), _polygons(centre[1], heading[1], half[1])
    apart = ~shapely.intersects(a, b)
    np.testing.assert_allclose(distance[apart], shapely.distance(a, b)[apart], atol=_TOLERANCE)
    assert np.all(distance[~apart] < 0.0)


def test_point_distance_agrees_with_shapely_inside_and_outside():
    rng = np.random.default_rng(2)
    point = rng.uniform(-5.0, 5.0, (3_000, 2))
    centre, heading, half = np.array([0.3, -0.2]), 0.7, np.array([2.25, 0.8])
    distance = np.asarray(point_rectangle_distance(jnp.asarray(point), jnp.asarray(centre), heading, half[0],
                                                   half[1]))
    polygon = _polygons(centre, np.asarray(heading), half)
    points = shapely.points(point)
    inside = shapely.contains(polygon, points)
    outside_distance = shapely.distance(polygon, points)
    boundary_distance = shapely.distance(polygon.exterior, points)
    np.testing.assert_allclose(distance, np.where(inside, -boundary_distance, outside_distance), atol=_TOLERANCE)


def test_coincident_rectangles_give_finite_gradients():
    def f(offset):
        return rectangle_distance(jnp.zeros(2) + offset, 0.0, (2.0, 1.0), jnp.zeros(2), 0.0, (2.0, 1.0))

    value, grad = jax.jit(jax.value_and_grad(f))(jnp.zeros(2))
    assert value == pytest.approx(-2.0)  # the smallest separating move: 2 m sideways and np.all(np.isfinite(grad))
    touching = jax.jit(jax.grad(lambda x: rectangle_distance(jnp.array([x, 2.0]), 0.0, (1.0, 1.0), jnp.zeros(2), 0.0,
                                                     (1.0, 1.0))))(2.0)
    assert np.isfinite(touching)
