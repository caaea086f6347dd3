"""Gradient estimators for tuning: pathwise, smoothed (zeroth-order) and blended (α-order).

All three estimate, in the raw (reparametrised, unconstrained, scale-normalised) coordinates u of
:mod:`jaxavoid.experiments.reparametrisation`, the gradient of a tuning loss J(u) averaged over a minibatch of S
scenarios; each returns a :class:`GradientEstimate` (mean (D,), standard error (D,), loss).

``"pathwise"`` — autodiff of the *relaxed* objective through the relaxed closed loop (first order): per-scenario
gradients g_s = ∇_u J̃_s, each clipped to ``scenario_clip`` × their median norm, averaged. It is exact for the
relaxed objective, but biased for the hard one wherever the relaxation misplaces a discontinuity, and its
variance explodes through long stiff rollouts (Suh, Simchowitz, Zhang & Tedrake, ICML 2022).

``"smoothed"`` — a zeroth-order estimate of the gradient of the Gaussian-smoothed *hard* objective
J_σ(u) = E_ε J(u + σε), ε ~ N(0, I), with K antithetic pairs and common random roads (every perturbed parameter
set is rolled out on the same S roads):

    ĝ = (1/(K·S)) Σ_k Σ_s d_ks ε_k,    d_ks = (J_s(u + σε_k) − J_s(u − σε_k)) / (2σ)

(∇J_σ(u) = E[ε (J(u + σε) − J(u − σε))] / (2σ), Nesterov & Spokoiny 2017). The 2K parameter sets × S roads are one
vmapped call of the hard closed loop. The directions are drawn in orthogonal blocks of D (a Haar-random rotation
of the axes, each row scaled to the norm of an independent N(0, I) draw): E[εεᵀ] = I still holds, so the estimate is
unbiased for ∇J_σ, and on a locally linear J the cross terms ε_k ε_kᵀ that make plain Gaussian directions noisy
cancel within a block (orthogonal ensembles, Choromanski et al. 2018). Its variance is estimated as
var_s(ĝ_s)/S + var_k(ĝ_k)/K, with ĝ_s = (1/K) Σ_k d_ks ε_k and ĝ_k = (1/S) Σ_s d_ks ε_k: the roads' share plus the
directions' share (the latter over-counts within an orthogonal block, so the estimate is conservative).

``"blended"`` — the α-order estimator of Suh et al.: ĝ_α = α ĝ_pathwise + (1 − α) ĝ_smoothed, per coordinate i with
α_i = v_smoothed,i / (v_pathwise,i + v_smoothed,i) (the weight that minimises the variance of the blend of two
independent unbiased estimates, v the squared standard errors of this minibatch), and a bias guard: α_i = 0 when
|ĝ_pathwise,i − ĝ_smoothed,i| > z·√(v_pathwise,i + v_smoothed,i), i.e. where the two disagree by more than their
confidence widths the pathwise term is taken to be biased and the zeroth-order one is used alone. (The paper checks
the norm of the difference against a tolerance ε with one scalar α; *decision:* here the guard and the weight are
per coordinate, because the relaxed gradient is right for some parameters, the safety margin, and wrong for others,
k1–k3 and α, on the same minibatch.)
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxavoid.core.validation import NON_NEGATIVE, POSITIVE, check_choice, check_float, check_int
from jaxavoid.experiments.objectives import Objective, hard_loss, relaxed_objective
from jaxavoid.model.params import SimConfig
from jaxavoid.sim.loop import rollout_unchecked

ESTIMATORS = ("pathwise", "smoothed", "blended")


@dataclasses.dataclass(frozen=True)
class EstimatorSettings:
    """Settings of the gradient estimator (hashable: part of the compiled tuning step).

    Attributes:
        name: ``"pathwise"``, ``"smoothed"`` or ``"blended"`` (module docstring).
        sigma: σ, the standard deviation of the perturbations in raw units (a raw unit is about 0.7–0.9 of a
            relative change for the paper's parameters at their defaults, so 0.15 perturbs them by about ±12 %).
        pairs: K antithetic pairs (2K perturbed parameter sets per estimate).
        scenario_clip: the pathwise per-scenario clip, in multiples of the median norm (0: plain mean).
        guard: z of the blended estimator's bias guard.
    """

    name: str = "pathwise"
    sigma: float = 0.15
    pairs: int = 16
    scenario_clip: float = 10.0
    guard: float = 1.96

    def __post_init__(self):
        check_choice("estimator", self.name, ESTIMATORS)
        check_float("sigma", self.sigma, POSITIVE)
        check_int("pairs", self.pairs, 1)
        check_float("scenario_clip", self.scenario_clip, NON_NEGATIVE)
        check_float("guard", self.guard, NON_NEGATIVE)


@dataclasses.dataclass(frozen=True)
class GradientEstimate:
    """One estimate on one minibatch: ``mean`` (D,) the gradient in raw units, ``error`` (D,) its standard error,
    ``loss`` the minibatch loss (relaxed for pathwise, the mean over the perturbed sets of the hard loss for
    smoothed), ``weight`` (D,) the pathwise share α (1 pathwise, 0 smoothed)."""

    mean: jax.Array
    error: jax.Array
    loss: jax.Array
    weight: jax.Array


jax.tree_util.register_dataclass(GradientEstimate, data_fields=["mean", "error", "loss", "weight"], meta_fields=[])


def orthogonal_directions(key, pairs: int, dim: int, dtype=jnp.float32):
    """K = ``pairs`` directions (K, D), N(0, I) in distribution, orthogonal within each block of D rows.

    Each block is Q·diag(sign(diag R)) of the QR decomposition of a D × D standard normal matrix (Haar-distributed
    rotation), its rows scaled to the norms of independent N(0, I_D) vectors."""
    blocks = -(-pairs // dim)
    rotation_key, norm_key = jax.random.split(key)
    gaussian = jax.random.normal(rotation_key, (blocks, dim, dim), dtype)
    q, r = jnp.linalg.qr(gaussian)
    q = q * jnp.sign(jnp.diagonal(r, axis1=1, axis2=2))[:, None, :]
    rows = jnp.swapaxes(q, 1, 2).reshape(blocks * dim, dim)[:pairs]
    norms = jnp.linalg.norm(jax.random.normal(norm_key, (pairs, dim), dtype), axis=1)
    return rows * norms[:, None]


def antithetic_estimate(losses_plus, losses_minus, directions, sigma: float) -> GradientEstimate:
    """The antithetic zeroth-order estimate (module docstring) from per-road losses (K, S) at u ± σε_k and the
    directions ε (K, D)."""
    differences = (losses_plus - losses_minus) / (2.0 * sigma)  # (K, S)
    pairs, roads = differences.shape
    per_road = jnp.einsum("ks,kd->sd", differences, directions) / pairs  # ĝ_s
    per_pair = jnp.mean(differences, axis=1)[:, None] * directions  # ĝ_k
    mean = jnp.mean(per_road, axis=0)
    variance = (jnp.var(per_road, axis=0, ddof=1) / roads if roads > 1 else 0.0) + (
        jnp.var(per_pair, axis=0, ddof=1) / pairs if pairs > 1 else 0.0)
    loss = 0.5 * (jnp.mean(losses_plus) + jnp.mean(losses_minus))
    return GradientEstimate(mean, jnp.sqrt(variance), loss, jnp.zeros_like(mean))


def smoothed_gradient(per_road_losses, raw, key, settings: EstimatorSettings) -> GradientEstimate:
    """Zeroth-order estimate at ``raw`` (D,) of the smoothed loss; ``per_road_losses`` maps raw values (2K, D) to
    per-road losses (2K, S) in one batched call."""
    directions = orthogonal_directions(key, settings.pairs, raw.shape[0], raw.dtype)
    shifted = jnp.concatenate([raw[None, :] + settings.sigma * directions, raw[None, :] - settings.sigma * directions])
    losses = per_road_losses(shifted)
    return antithetic_estimate(losses[:settings.pairs], losses[settings.pairs:], directions, settings.sigma)


def clipped_mean(values, grads, scenario_clip: float) -> GradientEstimate:
    """Pathwise estimate from per-scenario losses (S,) and gradients (S, D): each gradient clipped to
    ``scenario_clip`` × the median norm (0: none), averaged, with the standard error over the scenarios."""
    if scenario_clip > 0.0:
        norms = jnp.sqrt(jnp.sum(grads * grads, axis=1))
        limit = scenario_clip * jnp.median(norms)
        grads = grads * jnp.minimum(1.0, limit / jnp.maximum(norms, 1e-30))[:, None]
    count = grads.shape[0]
    error = jnp.std(grads, axis=0, ddof=1) / jnp.sqrt(count) if count > 1 else jnp.zeros(grads.shape[1:])
    mean = jnp.mean(grads, axis=0)
    return GradientEstimate(mean, error, jnp.mean(values), jnp.ones_like(mean))


def blend(pathwise: GradientEstimate, smoothed: GradientEstimate, guard: float) -> GradientEstimate:
    """The α-order blend with the bias guard (module docstring), per coordinate."""
    v1, v0 = pathwise.error ** 2, smoothed.error ** 2
    total = v1 + v0
    alpha = jnp.where(total > 0.0, v0 / jnp.where(total > 0.0, total, 1.0), 0.5)
    biased = jnp.abs(pathwise.mean - smoothed.mean) > guard * jnp.sqrt(total)
    alpha = jnp.where(biased | ~jnp.isfinite(pathwise.mean), 0.0, alpha)
    pathwise_mean = jnp.where(alpha > 0.0, pathwise.mean, 0.0)  # a non-finite pathwise term must not leak in
    mean = alpha * pathwise_mean + (1.0 - alpha) * smoothed.mean
    error = jnp.sqrt(alpha ** 2 * jnp.where(alpha > 0.0, v1, 0.0) + (1.0 - alpha) ** 2 * v0)
    return GradientEstimate(mean, error, smoothed.loss, alpha)


def make_estimates(reparam, config: SimConfig, objective: Objective, truncation: int, settings: EstimatorSettings,
                   which: tuple[str, ...] | None = None):
    """``estimates(raw (D,), base, batch, key) → {name: GradientEstimate}`` for the estimators ``which`` (default
    the one of ``settings``, with what it needs: blended computes all three); traceable, not jitted.

    ``config`` is the simulation; the pathwise term rolls out ``planner_mode="relaxed"`` (or the given
    straight-through mode), the smoothed term the hard planner."""
    which = (settings.name,) if which is None else tuple(which)
    need_pathwise = any(name in ("pathwise", "blended") for name in which)
    need_smoothed = any(name in ("smoothed", "blended") for name in which)
    relaxed = config if config.planner_mode != "hard" else config.replace(planner_mode="relaxed")
    relaxed = relaxed.replace(record=False)
    hard = config.replace(planner_mode="hard", record=False)

    def scenario_loss(raw, base, scenario):
        params = reparam.to_params(raw, base)
        return relaxed_objective(jax.tree_util.tree_map(lambda x: x[None], scenario), params, relaxed, objective,
                                 truncation=truncation)

    def hard_losses(raws, base, batch):
        def one_set(raw):
            params = reparam.to_params(raw, base)
            metrics = jax.vmap(rollout_unchecked, in_axes=(0, None, None))(batch, params, hard).metrics
            return hard_loss(metrics, objective, hard)

        return jax.vmap(one_set)(raws)

    def estimates(raw, base, batch, key):
        found = {}
        if need_pathwise:
            values, grads = jax.vmap(jax.value_and_grad(scenario_loss), in_axes=(None, None, 0))(raw, base, batch)
            found["pathwise"] = clipped_mean(values, grads, settings.scenario_clip)
        if need_smoothed:
            found["smoothed"] = smoothed_gradient(lambda raws: hard_losses(raws, base, batch), raw, key, settings)
        if "blended" in which:
            found["blended"] = blend(found["pathwise"], found["smoothed"], settings.guard)
        return {name: found[name] for name in which}

    return estimates
