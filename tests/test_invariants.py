"""Invariants of the closed loop: rigid motions, obstacle row order and padding, jit/vmap/sharding, recompilation.

Every expectation here is a symmetry of the problem (the same scene seen from elsewhere, stored differently, or
evaluated differently), so each test compares two runs of the library and can fail if the library breaks the
symmetry. Compilation dominates the cost: most tests share one static configuration and batch shape.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja

CAPACITY = 4
SCENES = 3  # odd, so that two devices need padding
CONFIG = ja.SimConfig(horizon=180, obstacle_capacity=CAPACITY, record=True)
ROAD = {"num_obstacles": (2, 4), "capacity": CAPACITY, "road_length": 60.0}

METRIC_NAMES = [f.name for f in dataclasses.fields(ja.Metrics)]
ROW_FREE_METRICS = [name for name in METRIC_NAMES if name != "collision_obstacle"]  # the one that names a row
OUTCOME_NAMES = ["success", "collision", "timeout", "steps"]


# ----------------------------------------------------------------------------------------------------- helpers
def single_device():
    return jax.devices()[:1]


def numpy_tree(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def assert_metrics_close(a, b, *, rtol, atol, names=METRIC_NAMES, context=""):
    """Bool/int metrics exactly equal, float metrics within tolerance (NaN and inf must match)."""
    for name in names:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape, f"{context}{name}: shape {x.shape} vs {y.shape}"
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y, err_msg=f"{context}{name}")
        else:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, equal_nan=True, err_msg=f"{context}{name}")


def assert_trees_close(a, b, *, rtol, atol, context=""):
    leaves_a, tree_a = jax.tree_util.tree_flatten_with_path(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    assert jax.tree_util.tree_structure(a) == tree_b, f"{context}: different pytree structures"
    for (key, x), y in zip(leaves_a, leaves_b, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        name = f"{context}{jax.tree_util.keystr(key)}"
        assert x.shape == y.shape, f"{name}: shape {x.shape} vs {y.shape}"
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, equal_nan=True, err_msg=name)


def rotation_matrices(angles):
    angles = np.asarray(angles, np.float64)
    c, s = np.cos(angles), np.sin(angles)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)  # (S, 2, 2)


def rigid_motion(scenarios, angles, shifts):
    """Rotate every scenario of a batch about the origin by ``angles[s]``, then translate it by ``shifts[s]``.

    Positions (path points, obstacles, vehicle) are rotated and shifted, velocities rotated, the heading turned;
    computed in float64 NumPy and cast back to the scenario's dtype. The path is rebuilt with ``make_path``.
    """
    count = scenarios.count
    dtype = scenarios.vehicle.x.dtype
    rot = rotation_matrices(np.broadcast_to(np.asarray(angles, np.float64), (count,)))
    shift = np.broadcast_to(np.asarray(shifts, np.float64), (count, 2))
    angle = np.broadcast_to(np.asarray(angles, np.float64), (count,))

    def move(points):  # (S, K, 2)
        return np.einsum("sij,skj->ski", rot, np.asarray(points, np.float64)) + shift[:, None, :]

    def turn(vectors):
        return np.einsum("sij,skj->ski", rot, np.asarray(vectors, np.float64))

    path = jax.vmap(ja.make_path)(jnp.asarray(move(scenarios.path.points), dtype))
    obstacles = dataclasses.replace(
        scenarios.obstacles,
        position=jnp.asarray(move(scenarios.obstacles.position), dtype),
        velocity=jnp.asarray(turn(scenarios.obstacles.velocity), dtype),
    )
    start = move(np.asarray(scenarios.vehicle.position)[:, None, :])[:, 0, :]
    vehicle = dataclasses.replace(
        scenarios.vehicle,
        x=jnp.asarray(start[:, 0], dtype), y=jnp.asarray(start[:, 1], dtype),
        heading=jnp.asarray(np.asarray(scenarios.vehicle.heading, np.float64) + angle, dtype),
    )
    return dataclasses.replace(scenarios, path=path, obstacles=obstacles, vehicle=vehicle)


def moved_positions(trajectory, angles, shifts):
    """The vehicle and obstacle positions of ``trajectory`` (batched, (S, H)) under the same rigid motion."""
    count = np.shape(trajectory.vehicle.x)[0]
    rot = rotation_matrices(np.broadcast_to(np.asarray(angles, np.float64), (count,)))
    shift = np.broadcast_to(np.asarray(shifts, np.float64), (count, 2))
    vehicle = np.stack([np.asarray(trajectory.vehicle.x, np.float64), np.asarray(trajectory.vehicle.y, np.float64)],
                       axis=-1)
    vehicle = np.einsum("sij,shj->shi", rot, vehicle) + shift[:, None, :]
    obstacles = np.einsum("sij,shnj->shni", rot, np.asarray(trajectory.obstacle_position, np.float64))
    return vehicle, obstacles + shift[:, None, None, :]


def wrapped(angle):
    return (np.asarray(angle, np.float64) + np.pi) % (2 * np.pi) - np.pi


def check_rigid_motion(original, moved, angles, shifts, *, position_atol, heading_atol, metric_rtol, metric_atol,
                       metric_names=METRIC_NAMES):
    expected_vehicle, expected_obstacles = moved_positions(original.trajectory, angles, shifts)
    got_vehicle = np.stack([np.asarray(moved.trajectory.vehicle.x), np.asarray(moved.trajectory.vehicle.y)], axis=-1)
    np.testing.assert_allclose(got_vehicle, expected_vehicle, rtol=0, atol=position_atol, err_msg="vehicle path")
    np.testing.assert_allclose(np.asarray(moved.trajectory.obstacle_position), expected_obstacles, rtol=0,
                               atol=position_atol, err_msg="obstacle positions")
    count = np.shape(original.trajectory.vehicle.heading)[0]
    angle = np.broadcast_to(np.asarray(angles, np.float64), (count,))[:, None]
    delta = wrapped(np.asarray(moved.trajectory.vehicle.heading, np.float64)
                    - np.asarray(original.trajectory.vehicle.heading, np.float64) - angle)
    np.testing.assert_allclose(delta, 0.0, rtol=0, atol=heading_atol, err_msg="heading - original heading - angle")
    np.testing.assert_allclose(wrapped(np.asarray(moved.trajectory.direction, np.float64)
                                       - np.asarray(original.trajectory.direction, np.float64) - angle),
                               0.0, rtol=0, atol=heading_atol, err_msg="chosen direction")
    for name in ("speed", "steer"):
        np.testing.assert_allclose(np.asarray(getattr(moved.trajectory.vehicle, name)),
                                   np.asarray(getattr(original.trajectory.vehicle, name)), rtol=0, atol=heading_atol,
                                   err_msg=name)
    assert_metrics_close(original.metrics, moved.metrics, rtol=metric_rtol, atol=metric_atol, names=metric_names)


def parked_scene(distance=20.0, offset=0.4):
    """A straight 60 m road (16 points, like random_road's) with one parked car slightly off the lane centre."""
    x = np.linspace(0.0, 60.0, 16)
    points = np.stack([x, np.zeros_like(x)], axis=-1)
    return ja.from_arrays(points, [[distance, offset]], [[0.0, 0.0]], [1.0], capacity=CAPACITY, start_speed=10.0)


# ----------------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scenes():
    return ja.random_road(jax.random.key(3), SCENES, **ROAD)


@pytest.fixture(scope="module")
def base_episode(scenes):
    return numpy_tree(ja.evaluate(scenes, config=CONFIG, devices=single_device()))


@pytest.fixture(scope="module")
def scenes64():
    """Four random scenes and their episodes in float64 (returned as NumPy; rebuild inside enable_x64)."""
    with jax.enable_x64(True):
        scenarios = ja.random_road(jax.random.key(3), 4, **ROAD)
        assert scenarios.vehicle.x.dtype == jnp.float64
        episode = numpy_tree(ja.evaluate(scenarios, config=CONFIG, devices=single_device()))
    return scenarios, episode


def test_base_scenes_exercise_the_planner(base_episode):
    """Preconditions for the invariance tests below: the scenes are not trivial."""
    trajectory = base_episode.trajectory
    assert np.any(trajectory.avoiding), "no avoiding command in the random scenes"
    assert np.any(trajectory.threat), "no threat in the random scenes"
    assert np.all(np.isfinite(base_episode.metrics.min_clearance))


# ----------------------------------------------------------------------------------------------------- rigid motions
@pytest.mark.parametrize(
    ("angle", "shift"),
    [(0.0, (123.25, -77.5)), (2.4, (0.0, 0.0)), (-1.1, (0.0, 0.0)), (4.0, (-31.5, 12.75))],
    ids=["translate", "rotate+2.4", "rotate-1.1", "rotate+translate"],
)
def test_rigid_motion_float64(scenes64, angle, shift):
    scenarios, original = scenes64
    assert np.any(original.metrics.success) and np.any(original.trajectory.avoiding)
    with jax.enable_x64(True):
        moved_scenarios = rigid_motion(scenarios, angle, shift)
        assert moved_scenarios.vehicle.x.dtype == jnp.float64
        moved = numpy_tree(ja.evaluate(moved_scenarios, config=CONFIG, devices=single_device()))
    check_rigid_motion(original, moved, angle, shift, position_atol=1e-7, heading_atol=1e-8, metric_rtol=1e-8,
                       metric_atol=1e-8)


def test_rigid_motion_float32_parked_car():
    """Float32, one parked car: translation, rotation, both; loose tolerance (rounding differs)."""
    scene = parked_scene()
    batch = ja.stack_scenarios([scene] * SCENES)
    angles = np.array([0.0, 0.0, 2.0])
    shifts = np.array([[0.0, 0.0], [250.5, -130.25], [10.0, 5.0]])
    moved = numpy_tree(ja.evaluate(rigid_motion(batch, angles, shifts), config=CONFIG, devices=single_device()))
    original = numpy_tree(ja.evaluate(batch, config=CONFIG, devices=single_device()))
    metrics = original.metrics
    assert np.all(metrics.success) and not np.any(metrics.collision), "the parked-car scene should be passed"
    assert np.any(original.trajectory.avoiding), "the parked car should make the vehicle avoid"
    check_rigid_motion(original, moved, angles, shifts, position_atol=0.05, heading_atol=5e-3, metric_rtol=2e-3,
                       metric_atol=2e-2, metric_names=["success", "collision", "steps", "path_length", "min_clearance",
                                                       "time_to_goal", "max_lateral_deviation"])


# ----------------------------------------------------------------------------------------------------- obstacle rows
def test_permuting_obstacle_rows_changes_nothing(scenes, base_episode):
    perms = np.array([[3, 1, 0, 2], [2, 3, 1, 0], [1, 0, 3, 2]])[:SCENES]
    obstacles = scenes.obstacles

    def take(x):
        x = np.asarray(x)
        index = perms.reshape(perms.shape + (1,) * (x.ndim - 2))
        return jnp.asarray(np.take_along_axis(x, index, axis=1))

    permuted = dataclasses.replace(scenes, obstacles=ja.Obstacles(take(obstacles.position), take(obstacles.velocity),
                                                                  take(obstacles.radius), take(obstacles.valid)))
    assert not np.array_equal(np.asarray(permuted.obstacles.valid), np.asarray(obstacles.valid)) or \
        not np.array_equal(np.asarray(permuted.obstacles.position), np.asarray(obstacles.position))
    episode = numpy_tree(ja.evaluate(permuted, config=CONFIG, devices=single_device()))
    assert_metrics_close(base_episode.metrics, episode.metrics, rtol=1e-6, atol=1e-6, names=ROW_FREE_METRICS)
    # collision_obstacle names a row: new row j holds the old row perms[j]
    hit = np.asarray(episode.metrics.collision_obstacle)
    mapped = np.where(hit >= 0, perms[np.arange(SCENES), np.maximum(hit, 0)], -1)
    np.testing.assert_array_equal(mapped, np.asarray(base_episode.metrics.collision_obstacle))
    expected = dataclasses.replace(
        base_episode.trajectory,
        obstacle_position=np.take_along_axis(base_episode.trajectory.obstacle_position, perms[:, None, :, None],
                                             axis=2))
    assert_trees_close(expected, episode.trajectory, rtol=1e-6, atol=1e-5, context="trajectory")


def test_invalid_padding_rows_change_nothing(scenes, base_episode):
    """Three junk rows (valid=False) in front of the real ones: one on top of the vehicle, one in the lane just
    ahead, one far away, all moving and large."""
    extra = 3
    capacity = CAPACITY + extra
    start = np.asarray(scenes.vehicle.position)
    junk_position = np.stack([start, start + np.array([8.0, 0.0]), start + np.array([-500.0, 1e4])], axis=1)
    junk_velocity = np.broadcast_to(np.array([[-3.0, 1.0], [-10.0, 0.0], [40.0, -7.0]]), (SCENES, extra, 2))
    junk_radius = np.broadcast_to(np.array([5.0, 2.0, 50.0]), (SCENES, extra))
    obstacles = scenes.obstacles
    dtype = obstacles.position.dtype
    padded = dataclasses.replace(scenes, obstacles=ja.Obstacles(
        position=jnp.asarray(np.concatenate([junk_position, np.asarray(obstacles.position)], axis=1), dtype),
        velocity=jnp.asarray(np.concatenate([junk_velocity, np.asarray(obstacles.velocity)], axis=1), dtype),
        radius=jnp.asarray(np.concatenate([junk_radius, np.asarray(obstacles.radius)], axis=1), dtype),
        valid=jnp.asarray(np.concatenate([np.zeros((SCENES, extra), bool), np.asarray(obstacles.valid)], axis=1)),
    ))
    config = CONFIG.replace(obstacle_capacity=capacity)
    episode = numpy_tree(ja.evaluate(padded, config=config, devices=single_device()))
    assert_metrics_close(base_episode.metrics, episode.metrics, rtol=1e-6, atol=1e-6, names=ROW_FREE_METRICS)
    hit, base_hit = np.asarray(episode.metrics.collision_obstacle), np.asarray(base_episode.metrics.collision_obstacle)
    np.testing.assert_array_equal(np.where(hit >= 0, hit - extra, -1), base_hit)  # the rows moved down by 3
    assert episode.trajectory.obstacle_position.shape == (SCENES, CONFIG.horizon, capacity, 2)
    trimmed = dataclasses.replace(episode.trajectory,
                                  obstacle_position=episode.trajectory.obstacle_position[:, :, extra:])
    assert_trees_close(base_episode.trajectory, trimmed, rtol=1e-6, atol=1e-5, context="trajectory")


# ----------------------------------------------------------------------------------------------------- transformations
def test_jit_matches_no_jit():
    scene = parked_scene(distance=12.0)
    config = ja.SimConfig(horizon=40, obstacle_capacity=CAPACITY, record=True)
    params = ja.Params()
    jitted = numpy_tree(ja.rollout(scene, params, config))
    with jax.disable_jit():
        eager = numpy_tree(ja.loop.rollout_unchecked(scene, params, config))
    assert np.any(jitted.trajectory.threat) and np.any(jitted.trajectory.avoiding), "the window should hold avoidance"
    assert np.ptp(jitted.trajectory.vehicle.y) > 0.05, "the vehicle should swerve inside the window"
    assert_trees_close(jitted, eager, rtol=1e-5, atol=1e-4, context="jit vs eager")


def test_vmap_equals_loop(scenes, base_episode):
    for index in range(SCENES):
        single = numpy_tree(ja.rollout(scenes[index], ja.Params(), CONFIG))
        expected = jax.tree_util.tree_map(lambda x, i=index: x[i], base_episode)
        assert_trees_close(expected, single, rtol=1e-5, atol=1e-4, context=f"scenario {index}")


def test_parameter_axis_equals_separate_evaluations(scenes, base_episode):
    p1 = ja.Params()
    p2 = ja.Params().replace(**{"planner.safety_margin": 0.5, "planner.k1": 6.0, "reward.eta": -1.0,
                                "tracking.k": 3.0})
    both = numpy_tree(ja.evaluate(scenes, ja.stack_params([p1, p2]), CONFIG, devices=single_device()))
    second = numpy_tree(ja.evaluate(scenes, p2, CONFIG, devices=single_device()))
    for name in METRIC_NAMES:
        assert np.shape(getattr(both.metrics, name)) == (2, SCENES), name
    assert np.shape(both.trajectory.vehicle.x) == (2, SCENES, CONFIG.horizon)
    for row, separate in ((0, base_episode), (1, second)):
        got = jax.tree_util.tree_map(lambda x, r=row: x[r], both)
        assert_trees_close(separate, got, rtol=1e-5, atol=1e-4, context=f"parameter set {row}")
    assert not np.allclose(both.metrics.episode_return[0], both.metrics.episode_return[1]), \
        "the two parameter sets should give different returns"


def test_same_shapes_do_not_recompile(scenes):
    evaluate_cache = ja.loop._evaluate_jit._cache_size
    rollout_cache = ja.loop._rollout_jit._cache_size
    params = ja.Params()
    ja.evaluate(scenes, params, CONFIG, devices=single_device())
    ja.rollout(scenes[0], params, CONFIG)
    evaluate_size, rollout_size = evaluate_cache(), rollout_cache()
    assert evaluate_size >= 1 and rollout_size >= 1

    other_values = rigid_motion(scenes, 0.3, (5.0, -2.0))
    other_params = ja.Params().replace(**{"planner.k1": 4.5, "reward.beta": -0.3})
    episode = ja.evaluate(other_values, other_params, CONFIG, devices=single_device())
    single = ja.rollout(other_values[1], other_params, CONFIG)
    jax.block_until_ready((episode, single))
    assert evaluate_cache() == evaluate_size, "evaluate recompiled for new values of the same shapes"
    assert rollout_cache() == rollout_size, "rollout recompiled for new values of the same shapes"

    new_config = CONFIG.replace(horizon=11, record=False, avoid_tolerance=0.0301)
    ja.evaluate(scenes, params, new_config, devices=single_device())
    ja.rollout(scenes[0], params, new_config)
    assert evaluate_cache() == evaluate_size + 1, "a new static config should compile evaluate once"
    assert rollout_cache() == rollout_size + 1, "a new static config should compile rollout once"
    ja.evaluate(other_values, other_params, new_config, devices=single_device())
    assert evaluate_cache() == evaluate_size + 1


# ----------------------------------------------------------------------------------------------------- devices
_TWO_DEVICE_SCRIPT = """
import dataclasses, json, sys
import jax
import numpy as np
import jaxavoid as ja

jax.config.update("jax_numpy_rank_promotion", "raise")
assert len(jax.devices()) == 2, f"expected 2 host devices, got {jax.devices()}"
data = np.load(sys.argv[1])
scenarios = ja.Scenario(
    path=ja.Path(points=data["points"], arc_length=data["arc_length"], tangent=data["tangent"]),
    obstacles=ja.Obstacles(data["position"], data["velocity"], data["radius"], data["valid"]),
    vehicle=ja.VehicleState(*(data[k] for k in ("x", "y", "heading", "speed", "steer"))),
    subtarget_s=data["subtarget_s"],
)
config = ja.SimConfig(**json.loads(sys.argv[2]))
episode = ja.evaluate(scenarios, config=config)
metrics = {f.name: np.asarray(getattr(episode.metrics, f.name)) for f in dataclasses.fields(ja.Metrics)}
np.savez(sys.argv[3], **metrics)
print("devices", len(jax.devices()), "jaxavoid", ja.__file__)
"""


def test_two_devices_give_the_same_metrics(scenes, base_episode, tmp_path):
    assert scenes.count % 2 == 1, "an odd batch exercises the padding"
    inputs = tmp_path / "scenes.npz"
    outputs = tmp_path / "metrics.npz"
    script = tmp_path / "two_devices.py"
    script.write_text(_TWO_DEVICE_SCRIPT)
    np.savez(inputs, points=scenes.path.points, arc_length=scenes.path.arc_length, tangent=scenes.path.tangent,
             position=scenes.obstacles.position, velocity=scenes.obstacles.velocity, radius=scenes.obstacles.radius,
             valid=scenes.obstacles.valid, x=scenes.vehicle.x, y=scenes.vehicle.y, heading=scenes.vehicle.heading,
             speed=scenes.vehicle.speed, steer=scenes.vehicle.steer, subtarget_s=scenes.subtarget_s)
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
    env["XLA_FLAGS"] = " ".join(flags + ["--xla_force_host_platform_device_count=2"])
    env["JAX_PLATFORMS"] = "cpu"
    # the subprocess must import the same jaxavoid as this process (not whatever is installed)
    package_root = os.path.dirname(os.path.dirname(os.path.abspath(ja.__file__)))
    env["PYTHONPATH"] = os.pathsep.join([package_root] + [p for p in [env.get("PYTHONPATH")] if p])
    result = subprocess.run([sys.executable, str(script), str(inputs), json.dumps(dataclasses.asdict(CONFIG)),
                             str(outputs)], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, f"subprocess failed:\n{result.stdout}\n{result.stderr}"
    assert "devices 2" in result.stdout
    assert os.path.abspath(ja.__file__) in result.stdout, f"the subprocess imported another jaxavoid: {result.stdout}"
    with np.load(outputs) as data:
        sharded = ja.Metrics(**{name: data[name] for name in METRIC_NAMES})
    for name in METRIC_NAMES:
        assert np.shape(getattr(sharded, name)) == (SCENES,), name
    assert_metrics_close(base_episode.metrics, sharded, rtol=1e-5, atol=1e-5, context="2 devices vs 1: ")

