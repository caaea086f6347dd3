"""The JAX closed loop against the independent NumPy reference (tests/numpy_reference.py), one scenario at a time.

Both follow tests/closed_loop_spec.md. They are compared in float64, so that a near-tie of the planner's argmin
cannot flip on float32 rounding and make the two diverge for reasons that have nothing to do with correctness; the
agreement asked is far tighter than float32 resolution.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.planners.free_sectors import analyse_sectors, blocked_intervals, free_gaps
from tests import numpy_reference

HORIZON = 400
COUNT = 50


def _reference_run(scenario, params_dict, config):
    return numpy_reference.simulate(
        np.asarray(scenario.path.points), np.asarray(scenario.obstacles.position),
        np.asarray(scenario.obstacles.velocity), np.asarray(scenario.obstacles.radius),
        np.asarray(scenario.obstacles.valid),
        {name: float(getattr(scenario.vehicle, name)) for name in ("x", "y", "heading", "speed", "steer")},
        float(scenario.subtarget_s), params_dict, dt=config.dt, horizon=config.horizon,
        candidates=config.candidates, avoid_tolerance=config.avoid_tolerance,
        reversal_deadband=config.reversal_deadband,
    )


def _params_dict(params):
    grouped = {}
    for dotted, value in params.flat().items():
        group, field = dotted.split(".")
        if group in numpy_reference.DEFAULT_PARAMS:  # the reference implements the paper's method only
            grouped.setdefault(group, {})[field] = float(value)
    return grouped


CASES = {
    "defaults": ({}, "nearest", 0),
    "all-sectors-wide-view": ({"planner.fov": 2 * math.pi, "planner.k3": 0.5, "planner.theta_mid": 0.3}, "all", 1),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_rollout_matches_numpy_reference(case):
    changes, candidates, seed = CASES[case]
    count = COUNT if case == "defaults" else 12
    with jax.enable_x64(True):
        scenarios = jaxavoid.random_road(jax.random.key(seed), count)
        params = jaxavoid.Params().replace(**changes)
        config = jaxavoid.SimConfig(horizon=HORIZON, record=True, candidates=candidates)
        episode = jaxavoid.evaluate(scenarios, params, config)
        assert episode.trajectory.vehicle.x.dtype == np.float64
        outcomes = []
        for i in range(count):
            trajectory, metrics = _reference_run(scenarios[i], _params_dict(params), config)
            for field in ("x", "y", "heading", "speed", "steer"):
                np.testing.assert_allclose(np.asarray(getattr(episode.trajectory.vehicle, field)[i]),
                                           trajectory[field], rtol=1e-6, atol=1e-6,
                                           err_msg=f"scenario {i}, vehicle.{field}")
            np.testing.assert_allclose(np.asarray(episode.trajectory.subtarget_s[i]), trajectory["subtarget_s"],
                                       rtol=1e-6, atol=1e-6, err_msg=f"scenario {i}, subtarget_s")
            np.testing.assert_allclose(np.asarray(episode.trajectory.reward[i]), trajectory["reward"],
                                       rtol=1e-6, atol=1e-6, err_msg=f"scenario {i}, reward")
            for key, expected in metrics.items():
                name = "episode_return" if key == "return" else key
                got = float(np.asarray(getattr(episode.metrics, name)[i]))
                assert np.isclose(got, float(expected), rtol=1e-6, atol=1e-6, equal_nan=True), (
                    f"scenario {i}, metric {name}: jax {got} vs numpy {expected}")
            outcomes.append((metrics["success"], metrics["collision"]))
    # The comparison is only worth something if the set exercises both outcomes and real avoidance.
    assert any(s for s, _ in outcomes) and any(c for _, c in outcomes) or case != "defaults"
    assert np.asarray(episode.metrics.first_threat_time).size == count
    assert np.sum(np.isfinite(np.asarray(episode.metrics.reaction_time))) >= count // 4


def test_float32_rollout_tracks_reference_on_a_parked_car():
    """In the default float32, one clear avoidance manoeuvre agrees with the float64 reference to float32 scale."""
    scenario = jaxavoid.paper_road((25.0,), kind="static")[0]
    config = jaxavoid.SimConfig(horizon=300, record=True)
    episode = jaxavoid.rollout(scenario, jaxavoid.Params(), config)
    trajectory, metrics = _reference_run(scenario, _params_dict(jaxavoid.Params()), config)
    assert metrics["success"] and bool(episode.metrics.success)
    np.testing.assert_allclose(np.asarray(episode.trajectory.vehicle.x), trajectory["x"], atol=2e-3)
    np.testing.assert_allclose(np.asarray(episode.trajectory.vehicle.y), trajectory["y"], atol=2e-3)
    assert abs(float(episode.metrics.min_clearance) - metrics["min_clearance"]) < 2e-3


@pytest.mark.parametrize("fov", [math.pi, 2 * math.pi])
def test_planner_matches_numpy_reference_on_crowded_scenes(fov):
    """The free-gap search and the candidate choice (eq 18-20) on their own, against the reference's sort-and-merge
    gaps: crowded random scenes with overlapping discs, discs on top of the vehicle, duplicated rows, padding rows and
    intervals wrapping past ±π, in float64. Same direction and candidate flag, and the same gaps."""
    rng = np.random.default_rng(7)
    params = jaxavoid.Params().replace(**{"planner.fov": fov, "planner.theta_min": 0.05, "planner.theta_mid": 0.4})
    params_dict = _params_dict(params)
    capacity, scenes = 12, 300
    with jax.enable_x64(True):
        position = rng.uniform(-5, 5, (scenes, capacity, 2))
        position[::7, 0] = position[::7, 1]  # a duplicated row
        position[::11, 2] = 0.0  # a disc on top of the vehicle
        velocity = rng.uniform(-3, 3, (scenes, capacity, 2))
        radius = rng.uniform(0.1, 1.5, (scenes, capacity))
        valid = rng.uniform(size=(scenes, capacity)) < 0.7
        heading = rng.uniform(-4, 4, scenes)
        speed = rng.uniform(0, 8, scenes)
        target = rng.uniform(-math.pi, math.pi, scenes)
        previous = rng.uniform(-math.pi, math.pi, scenes)
        obstacles = jaxavoid.Obstacles(position=jnp.asarray(position), velocity=jnp.asarray(velocity),
                                       radius=jnp.asarray(radius), valid=jnp.asarray(valid))
        analysis = jax.jit(jax.vmap(lambda o, h, v, t, q: analyse_sectors(
            jnp.zeros(2), h, v, o, t, q, params)))(obstacles, heading, speed, target, previous)
        # The unrolled gap search (hard planner) and its matrix form (relaxed planner) are the same arithmetic.
        blocked = jax.vmap(lambda o, h, v: blocked_intervals(jnp.zeros(2), h, v, o, params))(obstacles, heading, speed)
        unrolled, matrix = (jax.vmap(lambda b, u=unroll: free_gaps(b, 0.5 * fov, unroll=u))(blocked)
                            for unroll in (True, False))
        for one, other in zip(unrolled, matrix, strict=True):
            np.testing.assert_array_equal(np.asarray(one), np.asarray(other))
        for i in range(scenes):
            expected = numpy_reference.free_sectors(np.zeros(2), heading[i], speed[i], position[i], velocity[i],
                                                    radius[i], valid[i], target[i], previous[i], params_dict)
            assert bool(analysis.has_candidate[i]) == expected["has_candidate"], i
            assert abs(float(analysis.direction[i]) - expected["direction"]) < 1e-9, i
            # Distinct gaps: identical rows open the same gap twice here (the same candidates, the same choice).
            right, left = np.asarray(analysis.gap_right[i]), np.asarray(analysis.gap_left[i])
            gaps = np.unique(np.round(np.stack([right, left], 1)[left - right > 1e-12], 9), axis=0)
            a, b = expected["gaps"]
            reference_gaps = np.unique(np.round(np.stack([a, b], 1)[b - a > 1e-12], 9), axis=0)
            np.testing.assert_allclose(gaps, reference_gaps, atol=2e-9)
