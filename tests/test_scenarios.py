"""Scenario builders: shapes, ranges and the placement of obstacles, against their documented definitions."""

import math

import jax
import numpy as np
import pytest

import jaxavoid
from jaxavoid import ValidationError


def test_random_road_shapes_counts_and_determinism():
    key = jax.random.key(7)
    scenarios = jaxavoid.random_road(key, 64, num_obstacles=(2, 5), capacity=6)
    assert scenarios.count == 64
    assert scenarios.obstacles.position.shape == (64, 6, 2)
    assert scenarios.path.points.shape == (64, 16, 2)
    counts = np.asarray(scenarios.obstacles.valid).sum(axis=1)
    assert counts.min() >= 2 and counts.max() <= 5 and len(set(counts.tolist())) > 1
    # valid rows come first, padding rows are zero
    valid = np.asarray(scenarios.obstacles.valid)
    assert np.all(np.sort(~valid, axis=1) == ~valid)
    assert np.all(np.asarray(scenarios.obstacles.radius)[~valid] == 0.0)
    again = jaxavoid.random_road(key, 64, num_obstacles=(2, 5), capacity=6)
    np.testing.assert_array_equal(np.asarray(again.obstacles.position), np.asarray(scenarios.obstacles.position))
    other = jaxavoid.random_road(jax.random.key(8), 64, num_obstacles=(2, 5), capacity=6)
    assert not np.allclose(np.asarray(other.obstacles.position), np.asarray(scenarios.obstacles.position))


def test_random_road_paths_start_at_the_vehicle_and_have_the_road_length():
    scenarios = jaxavoid.random_road(jax.random.key(1), 32, road_length=120.0, curvature_amplitude=3.0)
    points = np.asarray(scenarios.path.points)
    np.testing.assert_allclose(points[:, 0], 0.0, atol=1e-6)  # y(0) = A·(sin φ − sin φ) = 0
    np.testing.assert_allclose(points[:, -1, 0], 120.0, rtol=1e-6)
    assert np.all(np.abs(points[..., 1]) <= 2 * 3.0 + 1e-5)  # |A·(sin(·) − sin φ)| ≤ 2A
    np.testing.assert_allclose(np.asarray(scenarios.vehicle.x), 0.0, atol=1e-6)
    heading = np.arctan2(points[:, 1, 1] - points[:, 0, 1], points[:, 1, 0] - points[:, 0, 0])
    np.testing.assert_allclose(np.asarray(scenarios.vehicle.heading), heading, atol=1e-5)
    speed = np.asarray(scenarios.vehicle.speed)
    assert speed.min() >= 8.0 and speed.max() <= 12.0


@pytest.mark.parametrize("kind, speed_range", [(1, (1.0, 2.0)), (2, (4.0, 5.0)), (3, (2.0, 3.0))])
def test_random_road_kinds_move_as_documented(kind, speed_range):
    weights = [0.0, 0.0, 0.0, 0.0]
    weights[kind] = 1.0
    names = {1: "crossing_speed", 2: "oncoming_speed", 3: "same_direction_speed"}
    scenarios = jaxavoid.random_road(jax.random.key(kind), 16, kind_weights=tuple(weights), num_obstacles=3,
                                     **{names[kind]: speed_range})
    valid = np.asarray(scenarios.obstacles.valid)
    velocity = np.asarray(scenarios.obstacles.velocity)[valid]
    speed = np.linalg.norm(velocity, axis=1)
    assert speed.min() >= speed_range[0] - 1e-5 and speed.max() <= speed_range[1] + 1e-5
    # direction relative to the path tangent at the obstacle: crossing ⟂, oncoming antiparallel, same parallel
    for i in range(16):
        path = scenarios.path.points[i]
        tangent = np.asarray(scenarios[i].path.tangent)
        for row in np.flatnonzero(np.asarray(scenarios.obstacles.valid[i])):
            position = np.asarray(scenarios.obstacles.position[i, row])
            segment = int(np.clip(np.searchsorted(np.asarray(path[:, 0]), position[0]) - 1, 0, tangent.shape[0] - 1))
            unit = np.asarray(scenarios.obstacles.velocity[i, row]) / speed.max()
            cosine = float(unit @ tangent[segment]) / max(float(np.linalg.norm(unit)), 1e-9)
            if kind == 1:
                assert abs(cosine) < 0.2
            elif kind == 2:
                assert cosine < -0.95
            else:
                assert cosine > 0.95


def test_random_road_never_starts_in_collision():
    scenarios = jaxavoid.random_road(jax.random.key(3), 256)
    start = np.stack([np.asarray(scenarios.vehicle.x), np.asarray(scenarios.vehicle.y)], axis=-1)
    gap = (np.linalg.norm(np.asarray(scenarios.obstacles.position) - start[:, None], axis=-1)
           - np.asarray(scenarios.obstacles.radius) - jaxavoid.Params().vehicle.radius)
    assert np.all(gap[np.asarray(scenarios.obstacles.valid)] > 10.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"oncoming_speed": (5.0, 2.0)}, r"oncoming_speed must be a \(low, high\) range with low <= high"),
    ({"crossing_speed": (-1.0, 2.0)}, r"crossing_speed must lie in \[0, inf\) m/s"),
    ({"kind_weights": (0.0, 0.0, 0.0, 0.0)}, r"kind_weights must have a positive sum"),
    ({"kind_weights": (1.0, 1.0)}, r"kind_weights must have shape \(4,\)"),
    ({"num_obstacles": (2, 9), "capacity": 8}, r"num_obstacles must be <= capacity \(8\)"),
    ({"count": 0}, r"count must be an integer >= 1"),
])
def test_random_road_refuses_bad_options(kwargs, message):
    count = kwargs.pop("count", 4)
    with pytest.raises(ValidationError, match=message):
        jaxavoid.random_road(jax.random.key(0), count, **kwargs)


@pytest.mark.parametrize("kind", ["static", "vehicle", "pedestrian"])
def test_paper_road_places_one_obstacle_each_distance_ahead(kind):
    distances = (30.0, 20.0, 10.0)
    scenarios = jaxavoid.paper_road(distances, kind=kind, capacity=4)
    assert scenarios.count == 3
    np.testing.assert_allclose(np.asarray(scenarios.path.points[:, -1]), [[150.0, 0.0]] * 3)
    np.testing.assert_array_equal(np.asarray(scenarios.obstacles.valid).sum(axis=1), [1, 1, 1])
    position = np.asarray(scenarios.obstacles.position[:, 0])
    velocity = np.asarray(scenarios.obstacles.velocity[:, 0])
    np.testing.assert_allclose(position[:, 0], distances)
    expected = {"static": ([0.0, 0.0], 0.0), "vehicle": ([5.0, 0.0], 0.0), "pedestrian": ([0.0, 1.5], -4.0)}[kind]
    np.testing.assert_allclose(velocity, [expected[0]] * 3)
    np.testing.assert_allclose(position[:, 1], expected[1])
    np.testing.assert_allclose(np.asarray(scenarios.vehicle.speed), 10.0)


def test_from_arrays_pads_to_capacity_and_defaults_the_heading():
    scenario = jaxavoid.from_arrays([[0.0, 0.0], [3.0, 4.0]], [[1.0, 1.0]], [[0.5, 0.0]], 0.7, capacity=3)
    np.testing.assert_array_equal(np.asarray(scenario.obstacles.valid), [True, False, False])
    np.testing.assert_allclose(np.asarray(scenario.obstacles.radius), [0.7, 0.0, 0.0])
    assert math.isclose(float(scenario.vehicle.heading), math.atan2(4.0, 3.0), rel_tol=1e-6)
    with pytest.raises(ValidationError, match=r"obstacle count must be <= capacity \(1\)"):
        jaxavoid.from_arrays([[0.0, 0.0], [3.0, 4.0]], [[1.0, 1.0], [2.0, 2.0]], capacity=1)
    with pytest.raises(ValidationError, match=r"start_steer must lie in \(-1.5708, 1.5708\) rad"):
        jaxavoid.from_arrays([[0.0, 0.0], [3.0, 4.0]], start_steer=1.6)
