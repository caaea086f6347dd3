"""Gradient checks for tuning: is the relaxed rollout's autodiff gradient the gradient of what it computes, and
does it point where the hard planner's objective goes?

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
