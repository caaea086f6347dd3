"""Gradient checks (jaxavoid.gradcheck): autodiff of the relaxed objective against central finite differences in
float64 on a smooth short case, and the relaxed gradient against optax's perturbation estimator of the hard
objective where the hard rollout is smooth too."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.experiments.gradcheck import FD_RTOL, finite_difference_check, perturbation_check, smoothed_check

NAMES = ("planner.k1", "planner.k2", "planner.k3", "planner.theta_mid", "planner.safety_margin", "tracking.k",
         "tracking.alpha")


def _smooth_case():
    """A parked car 25 m ahead slightly right of a straight road, start at 10 m/s, 40 steps (2 s): the relaxed
    planner steers around it; nothing is reached or hit, no clip switches."""
    return ja.from_arrays([[0.0, 0.0], [80.0, 0.0]], [[25.0, -0.6]], [[0.0, 0.0]], [1.0], capacity=4,
                          start_speed=10.0)


# Warm enough that the soft argmin is not saturated (at the defaults the cheapest candidate takes e^(−ΔC/τ) ≈ all
# of the weight and d/dk1 is ~1e-9) and θ_mid's sigmoid reaches the gaps of this scene.
WARM = ja.Params().replace(**{"relaxation.cost_temperature": 1.0, "relaxation.threshold_width": 0.3})


@pytest.mark.parametrize("objective", ["reward"])
def test_autodiff_matches_central_differences_float64(objective):
    scenarios = ja.stack_scenarios([_smooth_case()])
    config = ja.SimConfig(horizon=40, obstacle_capacity=4, planner_mode="relaxed")
    report = finite_difference_check(scenarios, WARM, NAMES, config, objective)
    assert report.ok, "\n" + report.table()
    assert np.all(np.abs(report.finite_difference) > 1e-5), "every parameter should matter here\n" + report.table()
    relative = np.abs(report.autodiff - report.finite_difference) / np.abs(report.finite_difference)
    assert np.max(relative) < FD_RTOL, "\n" + report.table()


def test_finite_differences_catch_a_wrong_gradient():
    """The check is not vacuous: a straight-through rollout (hard forward pass, relaxed backward pass) has by
    design a gradient that is not the derivative of what its forward pass computes, and the check says so. (It
    also caught a real bug: a stop_gradient on the soft argmin's penalty made d/dk1 16 % wrong.)"""
    scenarios = ja.stack_scenarios([_smooth_case()])
    config = ja.SimConfig(horizon=40, obstacle_capacity=4, planner_mode="straight_through")
    report = finite_difference_check(scenarios, ja.Params(), ("planner.safety_margin", "tracking.alpha"), config)
    assert not report.passed.any(), "\n" + report.table()


def test_perturbation_estimator_agrees_where_the_hard_rollout_is_smooth():
    """An empty road and 40 steps: the hard and relaxed objectives are the same smooth function of the tracking
    gains, so optax's Gaussian-smoothing estimate of the hard gradient must point the same way as autodiff."""
    empty = ja.random_road(jax.random.key(5), 8, num_obstacles=0, capacity=2)
    config = ja.SimConfig(horizon=40, obstacle_capacity=2, planner_mode="relaxed")
    names = ("tracking.k", "tracking.alpha", "tracking.speed_gain", "tracking.accel_gain")
    report = perturbation_check(empty, ja.Params(), names, config, "reward", key=jax.random.key(0), sigma=0.02,
                                num_samples=256, repeats=4)
    assert np.all(np.isfinite(report.perturbed)) and np.all(np.isfinite(report.relaxed))
    assert report.cosine > 0.9, "\n" + report.table()
    clear = np.abs(report.relaxed) > 4 * report.perturbed_error
    assert clear.any() and np.all(report.sign_agreement[clear]), "\n" + report.table()


def test_checks_refuse_the_hard_mode_and_unknown_names():
    scenarios = ja.stack_scenarios([_smooth_case()])
    with pytest.raises(ja.ValidationError, match="planner_mode"):
        finite_difference_check(scenarios, ja.Params(), NAMES, ja.SimConfig(horizon=5, obstacle_capacity=4))
    with pytest.raises(ja.ValidationError, match="unknown parameter 'planner.k7'"):
        finite_difference_check(scenarios, ja.Params(), ("planner.k7",),
                                ja.SimConfig(horizon=5, obstacle_capacity=4, planner_mode="relaxed"))


def test_smoothed_estimator_agrees_with_autodiff_of_the_relaxed_objective():
    """The zeroth-order estimators, on the relaxed objective of the smooth case (the parked car in view all along),
    agree with autodiff within their Monte Carlo error; and the error is small enough that the check has teeth:
    z standard errors are under a fifth of |∇J| (a gradient 20 % off in its largest component, or of the wrong
    sign in any component that matters, would fail)."""
    scenarios = ja.stack_scenarios([_smooth_case()])
    config = ja.SimConfig(horizon=40, obstacle_capacity=4, planner_mode="relaxed")
    report = smoothed_check(scenarios, WARM, NAMES, config, "safety", key=jax.random.key(2), pairs=1024)
    assert report.ok, "\n" + report.table()
    norm = np.linalg.norm(report.autodiff)
    assert np.all(report.z * report.smoothed_error < 0.2 * norm), "\n" + report.table()
    flipped = np.abs(-report.autodiff - report.smoothed) <= report.z * report.smoothed_error
    big = np.abs(report.autodiff) > 0.2 * norm
    assert big.any() and not flipped[big].any(), "\n" + report.table()


def test_smoothed_check_fails_for_a_straight_through_gradient():
    """A straight-through rollout's autodiff gradient is not the derivative of its (hard) forward pass: the
    smoothed estimate of that forward pass says so."""
    scenarios = ja.stack_scenarios([_smooth_case()])
    config = ja.SimConfig(horizon=40, obstacle_capacity=4, planner_mode="straight_through")
    report = smoothed_check(scenarios, ja.Params(), ("planner.safety_margin", "tracking.alpha", "tracking.k"),
                            config, "safety", key=jax.random.key(2), pairs=1024)
    assert not report.ok, "\n" + report.table()
