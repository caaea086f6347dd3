"""The relaxed planners (their relaxed decisions in jaxavoid.planners): they tend to the hard ones as the
temperatures go to 0, per decision and over a trajectory; the straight-through forward pass is the hard rollout
exactly; gradients reach every tuned parameter."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.core.geometry import wrap_angle
from jaxavoid.experiments.objectives import Objective, differentiable_rollout, relaxed_objective
from jaxavoid.experiments.tuning import DEFAULT_NAMES
from jaxavoid.planners.base import soft_argmin
from jaxavoid.planners.free_sectors import analyse_sectors, soft_sector_choice

COLD = {"relaxation.cost_temperature": 1e-5, "relaxation.threshold_width": 1e-6,
        "relaxation.clearance_softness": 1e-6, "relaxation.goal_softness": 1e-6}
CAPACITY = 8
# the paper's parameters that tuning must reach, more than tune() tunes by default
PAPER_NAMES = ("planner.k1", "planner.k2", "planner.k3", "planner.theta_min", "planner.theta_mid",
               "planner.safety_margin", "tracking.k", "tracking.alpha")


def _random_decision(key):
    """A random vehicle-frame scene: up to 8 obstacles ahead and around, random sub-target and previous directions."""
    k_position, k_velocity, k_radius, k_valid, k_angles, k_speed = jax.random.split(key, 6)
    position = jax.random.uniform(k_position, (CAPACITY, 2), minval=jnp.array([-8.0, -15.0]),
                                  maxval=jnp.array([30.0, 15.0]))
    velocity = 2.0 * jax.random.normal(k_velocity, (CAPACITY, 2))
    radius = jax.random.uniform(k_radius, (CAPACITY,), minval=0.3, maxval=1.5)
    valid = jax.random.uniform(k_valid, (CAPACITY,)) < 0.7
    target, previous = jax.random.uniform(k_angles, (2,), minval=-1.5, maxval=1.5)
    speed = jax.random.uniform(k_speed, (), minval=0.0, maxval=15.0)
    return ja.Obstacles(position, velocity, radius, valid), target, previous, speed


@pytest.mark.parametrize("candidates", ["nearest", "all"])
def test_relaxed_choice_tends_to_the_hard_argmin(candidates):
    """On 3,000 random scenes, with every temperature near 0, the relaxed choice equals the hard one wherever the
    hard decision is not within 1e-3 of one of its own discontinuities (a gap width at θ_min or θ_mid, the
    sub-target on a gap boundary, two candidates of equal cost)."""
    params = ja.Params().replace(**COLD)
    heading = 0.4  # a world heading away from 0, so frames matter

    @jax.jit
    def decide(key):
        obstacles, target, previous, speed = _random_decision(key)
        args = (jnp.array([3.0, -2.0]), jnp.float32(heading), speed, obstacles, heading + target, heading + previous,
                params)
        hard = analyse_sectors(*args, candidates=candidates)
        soft = soft_sector_choice(*args, candidates=candidates)
        return hard, soft

    hard, soft = jax.vmap(decide)(jax.random.split(jax.random.key(7), 3000))
    width = np.asarray(hard.gap_left - hard.gap_right)
    exists = width > 0
    planner = params.planner
    near_threshold = np.any(exists & ((np.abs(width - float(planner.theta_min)) < 1e-3)
                                      | (np.abs(width - float(planner.theta_mid)) < 1e-3)), axis=1)
    target = np.asarray(hard.candidate_angle[:, -1])[:, None]
    near_boundary = np.any(exists & ((np.abs(target - np.asarray(hard.gap_left)) < 1e-3)
                                     | (np.abs(target - np.asarray(hard.gap_right)) < 1e-3)), axis=1)
    valid_costs = np.where(np.asarray(hard.candidate_valid), np.asarray(hard.cost), 1e9)  # 1e9: no candidate
    costs = np.sort(valid_costs, axis=1)
    angles_sorted = np.take_along_axis(np.asarray(hard.candidate_angle), np.argsort(valid_costs, axis=1), axis=1)
    # a cost tie between different angles (duplicates, e.g. a midline equal to the target, are no tie)
    tie = (costs[:, 1] - costs[:, 0] < 1e-3) & (np.abs(angles_sorted[:, 1] - angles_sorted[:, 0]) > 1e-4)
    regular = ~(near_threshold | near_boundary | tie)
    assert regular.sum() > 2500, "the random scenes should mostly be regular"
    has = np.asarray(hard.has_candidate)
    assert has.mean() > 0.5 and (~has).sum() > 0, "both outcomes should occur"
    np.testing.assert_array_equal(np.asarray(soft.has_weight)[regular] > 0.5, has[regular])
    np.testing.assert_allclose(np.asarray(soft.has_weight)[regular], has[regular].astype(float), atol=1e-4)
    error = np.abs(np.asarray(wrap_angle(soft.direction - hard.direction)))
    assert np.max(error[regular]) < 1e-3, f"worst regular disagreement {np.max(error[regular]):.3g} rad"
    # the validities themselves agree with the hard masks
    np.testing.assert_allclose(np.asarray(soft.candidate_weight)[regular],
                               np.asarray(hard.candidate_valid)[regular].astype(float), atol=1e-4)


def test_soft_argmin_limits():
    cost = jnp.array([3.0, 1.0, 2.0, 0.5])
    weight = jnp.array([1.0, 1.0, 1.0, 0.0])  # the cheapest is missing
    np.testing.assert_allclose(soft_argmin(cost, weight, 1e-4), [0.0, 1.0, 0.0, 0.0], atol=1e-6)
    # a barely existing, much cheaper candidate does not win (the failure of a plain v·exp(−C/τ) softmax)
    barely = jnp.array([1.0, 1.0, 1.0, float(np.exp(-5.0))])
    assert float(soft_argmin(cost, barely, 0.05)[3]) < 1e-6
    # at a finite temperature cheaper existing candidates weigh more, and the missing one least of all
    p = np.asarray(soft_argmin(cost, weight, 1.0))
    assert p[1] > p[2] > p[0] > p[3] > 0.0
    np.testing.assert_allclose(p.sum(), 1.0, rtol=1e-6)


def _short_roads(count=12, seed=3):
    return ja.random_road(jax.random.key(seed), count, road_length=35.0)


@pytest.mark.parametrize("method", ["paper", "dwa"])
def test_straight_through_forward_is_the_hard_rollout(method):
    scenarios = _short_roads(4 if method == "dwa" else 12)
    config = ja.SimConfig(horizon=80 if method == "dwa" else 90, method=method, record=True)
    hard = ja.evaluate(scenarios, ja.Params(), config)
    straight = ja.evaluate(scenarios, ja.Params(), config.replace(planner_mode="straight_through"))
    assert hard.soft is None and straight.soft is not None  # the surrogates come with the relaxed modes only
    compared = (hard.metrics, hard.trajectory), (straight.metrics, straight.trajectory)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(compared[0]), jax.tree_util.tree_leaves(compared[1]),
                            strict=True):
        name = jax.tree_util.keystr(path)
        if method == "dwa" and name == "[0].rms_jerk":
            # every trajectory value is identical, but XLA fuses the jerk sum of the two programs differently:
            # 1 ulp apart in one of six episodes (measured with six)
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, err_msg=name)
        else:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    ended = np.asarray(hard.metrics.success) | np.asarray(hard.metrics.collision)
    assert ended.any() and (np.asarray(hard.metrics.steps) < config.horizon).any(), "some episode should end"


def test_relaxed_trajectory_tends_to_the_hard_one():
    """80 steps of short roads with near-zero temperatures: the same trajectories and metrics as the hard loop,
    and the survival-weighted surrogates equal the hard masked sums (soft termination in the limit)."""
    scenarios = _short_roads()
    config = ja.SimConfig(horizon=80, record=True)
    cold = ja.Params().replace(**COLD)
    hard = ja.evaluate(scenarios, cold, config)
    relaxed = ja.evaluate(scenarios, cold, config.replace(planner_mode="relaxed"))
    done = np.asarray(hard.trajectory.done)
    running = ~np.concatenate([np.zeros((done.shape[0], 1), bool), done[:, :-1]], axis=1)
    hx, rx = np.asarray(hard.trajectory.vehicle.x), np.asarray(relaxed.trajectory.vehicle.x)
    hy, ry = np.asarray(hard.trajectory.vehicle.y), np.asarray(relaxed.trajectory.vehicle.y)
    np.testing.assert_allclose(rx[running], hx[running], atol=2e-3)  # until each hard episode ends
    np.testing.assert_allclose(ry[running], hy[running], atol=2e-3)
    for name in ("success", "collision", "steps"):
        np.testing.assert_array_equal(getattr(relaxed.metrics, name), getattr(hard.metrics, name), err_msg=name)
    for name in ("episode_return", "path_length"):
        np.testing.assert_allclose(getattr(relaxed.metrics, name), getattr(hard.metrics, name), rtol=1e-4,
                                   atol=2e-3, err_msg=name)
    outcomes = np.asarray(hard.metrics.success).sum(), np.asarray(hard.metrics.collision).sum()
    assert outcomes[0] > 0 and outcomes[0] < len(done), "a mix of finished and running episodes"

    relaxed_config = config.replace(planner_mode="relaxed", record=False)
    _, soft = jax.jit(jax.vmap(lambda s: differentiable_rollout(s, cold, relaxed_config)))(scenarios)
    metrics = hard.metrics
    np.testing.assert_allclose(soft.episode_return, metrics.episode_return, rtol=1e-4, atol=2e-3)
    np.testing.assert_allclose(soft.path_length, metrics.path_length, rtol=1e-4, atol=2e-3)
    np.testing.assert_allclose(soft.success, np.asarray(metrics.success, float), atol=1e-4)
    np.testing.assert_allclose(soft.collision, np.asarray(metrics.collision, float), atol=1e-4)
    np.testing.assert_allclose(soft.alive, np.asarray(metrics.timeout, float), atol=1e-4)
    horizon_time = config.horizon * config.dt
    expected_time = np.where(metrics.success, metrics.time_to_goal, horizon_time)
    np.testing.assert_allclose(soft.time, expected_time, atol=1e-3)
    finite = np.isfinite(np.asarray(metrics.min_clearance))
    soft_min = -float(cold.relaxation.clearance_softness) * np.asarray(soft.clearance_logsumexp)
    np.testing.assert_allclose(soft_min[finite], np.asarray(metrics.min_clearance)[finite], atol=1e-3)


@pytest.mark.parametrize("method", ["paper", "apf", "dwa"])
def test_gradients_reach_every_tuned_parameter(method):
    """d(relaxed objective)/d(parameter) finite and nonzero for every default tuned name of each method."""
    names = PAPER_NAMES if method == "paper" else DEFAULT_NAMES[method]
    scenarios = ja.random_road(jax.random.key(11), 3 if method == "dwa" else 6)
    horizon = 30 if method == "dwa" else 60
    if method == "paper":  # θ_min matters only near a gap of its width: two parked cars 0.04 rad apart, 20 m ahead
        road = np.stack([np.linspace(0.0, 150.0, 16), np.zeros(16)], axis=1)  # 16 points, as random_road's
        narrow = ja.from_arrays(road, [[20.0, 3.4], [20.0, -3.4]], np.zeros((2, 2)),
                                [1.0, 1.0], capacity=8)
        scenarios = ja.concatenate_scenarios([scenarios, ja.stack_scenarios([narrow])])
    config = ja.SimConfig(horizon=horizon, method=method, planner_mode="relaxed")
    params = ja.Params()
    values = jnp.asarray([float(params.flat()[name]) for name in names])

    def loss(x):
        return relaxed_objective(scenarios, params.replace(**dict(zip(names, x, strict=True))), config,
                                 Objective("safety"))

    grad = np.asarray(jax.jit(jax.grad(loss))(values))
    assert np.all(np.isfinite(grad)), dict(zip(names, grad, strict=True))
    zero = [name for name, g in zip(names, grad, strict=True) if g == 0.0]
    assert not zero, f"gradient identically zero for {zero}"


def test_relaxed_gradients_finite_at_singular_points():
    """Vehicle at rest, surrounded (no free sector), an obstacle on top: finite relaxed values and gradients."""
    path = [[0.0, 0.0], [60.0, 0.0]]
    cases = {
        "at-rest": ja.from_arrays(path, [[12.0, 0.4]], [[0.0, 0.0]], [1.0], capacity=4, start_speed=0.0),
        "on-top": ja.from_arrays(path, [[0.0, 0.0]], [[0.0, 0.0]], [1.0], capacity=4, start_speed=5.0),
        "surrounded": ja.from_arrays(path, [[3.5, 0.0], [0.0, 3.5], [0.0, -3.5], [-3.5, 0.0]],
                                     np.zeros((4, 2)), [1.2] * 4, capacity=4, start_speed=0.0),
        "empty": ja.from_arrays(path, capacity=4, start_speed=0.0),
    }
    scenarios = ja.stack_scenarios(list(cases.values()))
    config = ja.SimConfig(horizon=10, obstacle_capacity=4, planner_mode="relaxed")
    value, grads = jax.jit(jax.value_and_grad(lambda p: relaxed_objective(scenarios, p, config,
                                                                          Objective("reward"))))(ja.Params())
    assert np.isfinite(float(value))
    bad = [name for name, g in grads.flat().items() if not np.isfinite(float(g))]
    assert not bad, bad


def test_relaxed_params_are_traced_not_static():
    """Changing a temperature changes the result without recompiling (it is a traced leaf)."""
    scenarios = _short_roads(4)
    config = ja.SimConfig(horizon=30, planner_mode="relaxed")
    f = jax.jit(lambda p: relaxed_objective(scenarios, p, config, Objective("safety")))
    first = float(f(ja.Params()))
    second = float(f(ja.Params().replace(**{"relaxation.clearance_softness": 0.5})))
    assert first != second
    assert f._cache_size() == 1
    assert dataclasses.is_dataclass(ja.Params().relaxation)


def test_truncated_bptt_keeps_values_and_cuts_gradients():
    scenarios = _short_roads(2)
    config = ja.SimConfig(horizon=16, planner_mode="relaxed")

    def loss(alpha, truncation):
        params = ja.Params().replace(**{"tracking.alpha": alpha})
        return relaxed_objective(scenarios, params, config, Objective("reward"), truncation=truncation)

    grads = {k: jax.jit(jax.value_and_grad(lambda a, k=k: loss(a, k)))(jnp.float32(0.02)) for k in (0, 4)}
    assert float(grads[4][0]) == float(grads[0][0])  # the forward pass is unchanged
    assert np.isfinite(float(grads[4][1])) and float(grads[4][1]) != float(grads[0][1])
