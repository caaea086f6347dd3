"""Gradient checks for tuning: is the relaxed rollout's autodiff gradient the gradient of what it computes, and
does it point where the hard planner's objective goes? And do the zeroth-order estimators estimate it?

:func:`finite_difference_check` — autodiff of the relaxed objective
(:func:`jaxavoid.experiments.objectives.relaxed_objective`)
against central differences (f(x + h) − f(x − h))/2h, one parameter at a time, in float64 (inside
``jax.enable_x64(True)``; the scenarios and parameters are converted). With h = 10⁻⁶·max(|x|, 1) the truncation
error is O(h²) and the rounding error O(ε₆₄/h) ≈ 10⁻¹⁰ relative: on a smooth case (no clip, threshold or
step of the relaxed loop crossed within ±h) the two agree to far better than the stated tolerance,
|g_ad − g_fd| ≤ rtol·|g_fd| + atol·(1 + |f|), rtol = 10⁻⁴, atol = 10⁻⁸. A kink crossed inside ±h (a speed or
steering clip switching, a gap opening) shows up as a failure of that one parameter, which is the point.

:func:`perturbation_check` — the relaxed gradient against optax's randomised-smoothing estimator
(``optax.perturbations.make_perturbed_fun`` with Gaussian noise, the score-function estimator of
∇ E_z f(x + σz)) of the *hard* objective, which needs no derivative of the hard rollout at all. Both are taken
in relative coordinates x = x₀·(1 + u), so one σ fits every parameter. The two estimate different smoothings of
different functions, so they are compared by direction (cosine) and sign, with the Monte-Carlo standard error
of the perturbation estimate from independent repetitions; this is a diagnostic, not a pass/fail test.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxavoid.core.validation import POSITIVE, ValidationError, check_float, check_int
from jaxavoid.experiments.objectives import as_objective, hard_loss, relaxed_objective
from jaxavoid.model.params import Params, SimConfig, validate_params
from jaxavoid.model.scenarios import Scenario, validate_scenario
from jaxavoid.sim.loop import rollout_unchecked

FD_RTOL = 1e-4
FD_ATOL = 1e-8


@dataclasses.dataclass
class FiniteDifferenceReport:
    """Per tuned name: autodiff and central-difference gradients, the tolerance test, and the objective value."""

    names: tuple
    autodiff: np.ndarray
    finite_difference: np.ndarray
    steps: np.ndarray
    value: float
    passed: np.ndarray

    @property
    def ok(self) -> bool:
        return bool(np.all(self.passed))

    def table(self) -> str:
        lines = [f"{'parameter':26s} {'autodiff':>14s} {'central diff':>14s} {'rel. error':>10s}  ok"]
        for name, ad, fd, ok in zip(self.names, self.autodiff, self.finite_difference, self.passed, strict=True):
            error = abs(ad - fd) / max(abs(fd), 1e-300)
            lines.append(f"{name:26s} {ad:14.6e} {fd:14.6e} {error:10.2e}  {'yes' if ok else 'NO'}")
        return "\n".join(lines)


def _to_float64(tree):
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(jnp.result_type(x), jnp.floating) else x, tree)


def _check_inputs(scenarios, params, names, config):
    if config.planner_mode == "hard":
        raise ValidationError("the gradient checks differentiate config.planner_mode 'relaxed' or 'straight_through'")
    validate_params(params)
    validate_scenario(scenarios, config, batched=True)
    flat = params.flat()
    names = tuple(names)
    for name in names:
        if name not in flat:
            params.replace(**{name: 0.0})  # raises ValidationError naming the unknown parameter
    return names


def finite_difference_check(scenarios: Scenario, params: Params, names, config: SimConfig, objective="safety", *,
                            relative_step: float = 1e-6, rtol: float = FD_RTOL, atol: float = FD_ATOL,
                            truncation: int = 0) -> FiniteDifferenceReport:
    """Autodiff against central differences of the mean relaxed objective over ``scenarios``, in float64."""
    names = _check_inputs(scenarios, params, names, config)
    check_float("relative_step", relative_step, POSITIVE)
    objective = as_objective(objective)
    x0 = np.asarray([float(params.flat()[name]) for name in names])
    with jax.enable_x64(True):
        scenarios64, params64 = _to_float64(scenarios), _to_float64(params)

        def f(values):
            changed = params64.replace(**{name: values[i] for i, name in enumerate(names)})
            return relaxed_objective(scenarios64, changed, config, objective, truncation=truncation)

        value_and_grad = jax.jit(jax.value_and_grad(f))
        value, grad = value_and_grad(jnp.asarray(x0, jnp.float64))
        h = relative_step * np.maximum(np.abs(x0), 1.0)
        shifts = np.concatenate([np.diag(h), -np.diag(h)]) + x0[None, :]
        shifted = np.asarray(jax.jit(jax.vmap(f))(jnp.asarray(shifts, jnp.float64)))
        value, grad = float(value), np.asarray(grad, np.float64)
    count = len(names)
    fd = (shifted[:count] - shifted[count:]) / (2.0 * h)
    passed = np.abs(grad - fd) <= rtol * np.abs(fd) + atol * (1.0 + abs(value))
    return FiniteDifferenceReport(names=names, autodiff=grad, finite_difference=fd, steps=h, value=value,
                                  passed=passed)


@dataclasses.dataclass
class PerturbationReport:
    """Relative-coordinate gradients (d/du at x = x₀(1 + u), u = 0): the relaxed autodiff one and the
    perturbation estimate of the hard one (mean and standard error over ``repeats``), their cosine and signs."""

    names: tuple
    relaxed: np.ndarray
    perturbed: np.ndarray
    perturbed_error: np.ndarray
    cosine: float
    sign_agreement: np.ndarray

    def table(self) -> str:
        lines = [f"{'parameter':26s} {'relaxed autodiff':>16s} {'perturbed hard':>15s} {'± s.e.':>10s}  sign"]
        for name, g, p, e, s in zip(self.names, self.relaxed, self.perturbed, self.perturbed_error,
                                    self.sign_agreement, strict=True):
            lines.append(f"{name:26s} {g:16.4e} {p:15.4e} {e:10.2e}  {'same' if s else 'differs'}")
        lines.append(f"cosine(relaxed, perturbed) = {self.cosine:.3f}")
        return "\n".join(lines)


def perturbation_check(scenarios: Scenario, params: Params, names, config: SimConfig, objective="safety", *,
                       key, sigma: float = 0.05, num_samples: int = 256, repeats: int = 4) -> PerturbationReport:
    """The relaxed gradient against ``optax.perturbations.make_perturbed_fun`` on the hard objective."""
    names = _check_inputs(scenarios, params, names, config)
    check_float("sigma", sigma, POSITIVE)
    check_int("num_samples", num_samples, 2)
    check_int("repeats", repeats, 1)
    objective = as_objective(objective)
    x0 = jnp.asarray([float(params.flat()[name]) for name in names], jnp.result_type(scenarios.vehicle.x))
    hard_config = config.replace(planner_mode="hard", record=False)

    def at(u):
        return params.replace(**{name: x0[i] * (1.0 + u[i]) for i, name in enumerate(names)})

    def relaxed(u):
        return relaxed_objective(scenarios, at(u), config, objective)

    def hard(u):
        metrics = jax.vmap(rollout_unchecked, in_axes=(0, None, None))(scenarios, at(u), hard_config).metrics
        return jnp.mean(hard_loss(metrics, objective, hard_config))

    zero = jnp.zeros_like(x0)
    relaxed_grad = np.asarray(jax.jit(jax.grad(relaxed))(zero), np.float64)
    smoothed = optax.perturbations.make_perturbed_fun(hard, num_samples=num_samples, sigma=sigma,
                                                      noise=optax.perturbations.Normal())
    estimate = jax.jit(jax.grad(smoothed, argnums=1))
    keys = jax.random.split(key, repeats)
    estimates = np.stack([np.asarray(estimate(k, zero), np.float64) for k in keys])
    perturbed = estimates.mean(axis=0)
    error = estimates.std(axis=0, ddof=1) / np.sqrt(repeats) if repeats > 1 else np.full(len(names), np.nan)
    norm = np.linalg.norm(relaxed_grad) * np.linalg.norm(perturbed)
    cosine = float(relaxed_grad @ perturbed / norm) if norm > 0 else float("nan")
    return PerturbationReport(names=names, relaxed=relaxed_grad, perturbed=perturbed, perturbed_error=error,
                              cosine=cosine, sign_agreement=np.sign(relaxed_grad) == np.sign(perturbed))


@dataclasses.dataclass
class SmoothedReport:
    """Relative-coordinate gradients (d/du at x = x₀(1 + u), u = 0) of the relaxed objective: autodiff, the
    smoothed (zeroth-order) estimate with its Monte Carlo standard error, and the blended estimate with its error
    and pathwise share; ``passed`` per name: both estimates within ``z`` standard errors of autodiff."""

    names: tuple
    autodiff: np.ndarray
    smoothed: np.ndarray
    smoothed_error: np.ndarray
    blended: np.ndarray
    blended_error: np.ndarray
    blended_share: np.ndarray
    z: float
    passed: np.ndarray

    @property
    def ok(self) -> bool:
        return bool(np.all(self.passed))

    def table(self) -> str:
        lines = [f"{'parameter':26s} {'autodiff':>12s} {'smoothed':>12s} {'± s.e.':>9s} {'blended':>12s} "
                 f"{'± s.e.':>9s} {'share':>6s}  ok"]
        for i, name in enumerate(self.names):
            lines.append(f"{name:26s} {self.autodiff[i]:12.4e} {self.smoothed[i]:12.4e} {self.smoothed_error[i]:9.2e} "
                         f"{self.blended[i]:12.4e} {self.blended_error[i]:9.2e} {self.blended_share[i]:6.2f}  "
                         f"{'yes' if self.passed[i] else 'NO'}")
        return "\n".join(lines)


def smoothed_check(scenarios: Scenario, params: Params, names, config: SimConfig, objective="safety", *, key,
                   sigma: float = 0.01, pairs: int = 2048, z: float = 4.0) -> SmoothedReport:
    """The zeroth-order estimators of :mod:`jaxavoid.experiments.estimators` applied to the *relaxed* objective,
    against its autodiff gradient, in relative coordinates.

    On a smooth case both estimate the same thing: the smoothed estimator is unbiased for ∇J_σ = ∇J + O(σ²), so
    with plain Gaussian directions (K = ``pairs`` antithetic pairs) its error is Monte Carlo error, of standard
    deviation about |∇J|/√K per coordinate, and must lie within ``z`` of its estimated standard errors; the blend
    of the per-scenario autodiff gradients with it (α-order, bias guard ``z``) likewise. The 2K perturbed sets × S
    scenarios are one vmapped call."""
    from jaxavoid.experiments.estimators import antithetic_estimate, blend, clipped_mean

    names = _check_inputs(scenarios, params, names, config)
    check_float("sigma", sigma, POSITIVE)
    check_int("pairs", pairs, 2)
    check_float("z", z, POSITIVE)
    objective = as_objective(objective)
    x0 = jnp.asarray([float(params.flat()[name]) for name in names], jnp.result_type(scenarios.vehicle.x))

    def at(u):
        return params.replace(**{name: x0[i] * (1.0 + u[i]) for i, name in enumerate(names)})

    def one_loss(u, scenario):
        return relaxed_objective(jax.tree_util.tree_map(lambda x: x[None], scenario), at(u), config, objective)

    def per_road(u):
        return jax.vmap(one_loss, in_axes=(None, 0))(u, scenarios)

    @jax.jit
    def estimates(key):
        zero = jnp.zeros_like(x0)
        values, grads = jax.vmap(jax.value_and_grad(one_loss), in_axes=(None, 0))(zero, scenarios)
        directions = jax.random.normal(key, (pairs, len(names)), x0.dtype)
        losses = jax.vmap(per_road)(jnp.concatenate([sigma * directions, -sigma * directions]))
        smoothed = antithetic_estimate(losses[:pairs], losses[pairs:], directions, sigma)
        pathwise = clipped_mean(values, grads, 0.0)
        return pathwise.mean, smoothed, blend(pathwise, smoothed, z)

    autodiff, smoothed, blended = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), estimates(key))
    passed = ((np.abs(smoothed.mean - autodiff) <= z * smoothed.error)
              & (np.abs(blended.mean - autodiff) <= z * np.maximum(blended.error, smoothed.error)))
    return SmoothedReport(names=names, autodiff=autodiff, smoothed=smoothed.mean, smoothed_error=smoothed.error,
                          blended=blended.mean, blended_error=blended.error, blended_share=blended.weight, z=z,
                          passed=passed)
