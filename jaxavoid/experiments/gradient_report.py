"""The gradient-quality report of ``jaxavoid tune --diagnose``: does each estimator point where the hard objective
goes?

For the tuned names at ``params`` and every estimator of :mod:`jaxavoid.experiments.estimators`:

- each estimator's gradient on M disjoint minibatches of B training roads (default 20 × 256), all three from the
  same minibatch and perturbations (the blended one is the blend of the other two), mean and 95 % interval over
  the minibatches (t-interval, M − 1 degrees of freedom);
- central differences of the hard objective at ±``fd_step`` (10 %) of each parameter's value,
  (J(x_i(1 + h)) − J(x_i(1 − h))) / 2h, on F other roads (default 1,024), with the 95 % interval of the paired
  per-road differences; the 2D parameter sets × F roads are one ``evaluate`` call;
- the sign agreement: the share of minibatches on which an estimator's sign equals the finite difference's;
- the cosine between the estimator's mean and the finite-difference vector, and its mean over the minibatches.

Everything is compared in relative units, x_i·∂J/∂x_i (the change of J per unit relative change of x_i, what a
±10 % difference measures): an estimate g_u in raw units becomes g_x = (∂x/∂u)⁻ᵀ g_u (the reparametrisation's
Jacobian at the start; θ_mid's map depends on θ_min, so it is not diagonal), then x ⊙ g_x.

An estimator *passes* when, for every parameter whose finite-difference interval excludes 0, its sign agrees on at
least ``required_agreement`` (90 %) of the minibatches.
"""

from __future__ import annotations

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.validation import POSITIVE, ValidationError, check_float, check_int
from jaxavoid.experiments.estimators import ESTIMATORS, EstimatorSettings, make_estimates
from jaxavoid.experiments.objectives import as_objective, hard_scores
from jaxavoid.experiments.reparametrisation import Reparametrisation
from jaxavoid.experiments.stats import mean_interval
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.scenarios import Scenario, validate_scenario

# Roads per minibatch of the report: its sign agreement is judged per minibatch of this many roads.
DIAGNOSE_BATCH = 256

REQUIRED_AGREEMENT = 0.9


@dataclasses.dataclass
class GradientReport:
    """Per name (D) and estimator (E): ``estimates`` (E, M, D) in relative units, the finite differences
    ``fd_mean``, ``fd_low``, ``fd_high`` (D,), and the summary rows (:meth:`rows`)."""

    names: tuple
    estimators: tuple
    estimates: np.ndarray
    fd_mean: np.ndarray
    fd_low: np.ndarray
    fd_high: np.ndarray
    pathwise_share: np.ndarray
    seconds: float
    required_agreement: float = REQUIRED_AGREEMENT

    @property
    def fd_significant(self) -> np.ndarray:
        return (self.fd_low > 0.0) | (self.fd_high < 0.0)

    def agreement(self) -> np.ndarray:
        """(E, D): share of minibatches on which the estimate's sign is the finite difference's."""
        return np.mean(np.sign(self.estimates) == np.sign(self.fd_mean)[None, None, :], axis=1)

    def cosines(self) -> tuple[np.ndarray, np.ndarray]:
        """(E,) cosine of each estimator's mean with the finite differences, and (E,) its mean over minibatches."""
        def cosine(a, b):
            norm = np.linalg.norm(a, axis=-1) * np.linalg.norm(b)
            return np.where(norm > 0, (a @ b) / np.where(norm > 0, norm, 1.0), np.nan)

        return cosine(self.estimates.mean(axis=1), self.fd_mean), cosine(self.estimates, self.fd_mean).mean(axis=1)

    def passes(self) -> dict[str, bool]:
        """Per estimator: the sign agreement reaches ``required_agreement`` on every significant parameter."""
        agreement = self.agreement()
        significant = self.fd_significant
        return {name: bool(np.all(agreement[e][significant] >= self.required_agreement))
                for e, name in enumerate(self.estimators)}

    def rows(self) -> list[dict]:
        """One row per (parameter, estimator): the finite difference with its interval, the estimator's mean and
        95 % interval over the minibatches, the sign agreement, the cosines (estimator-wide) and the pass flag."""
        agreement, (cos_mean, cos_each), passes = self.agreement(), self.cosines(), self.passes()
        from scipy import stats as scipy_stats  # the t quantile; scipy comes with jax

        count = self.estimates.shape[1]
        t = float(scipy_stats.t.ppf(0.975, count - 1)) if count > 1 else np.nan
        rows = []
        for i, name in enumerate(self.names):
            for e, estimator in enumerate(self.estimators):
                values = self.estimates[e, :, i]
                half = t * values.std(ddof=1) / np.sqrt(count) if count > 1 else np.nan
                rows.append({"parameter": name, "estimator": estimator, "fd_mean": self.fd_mean[i],
                             "fd_low": self.fd_low[i], "fd_high": self.fd_high[i],
                             "fd_significant": bool(self.fd_significant[i]), "mean": values.mean(),
                             "low": values.mean() - half, "high": values.mean() + half,
                             "sign_agreement": agreement[e, i], "cosine_of_mean": cos_mean[e],
                             "mean_cosine": cos_each[e], "pathwise_share": self.pathwise_share[e, i],
                             "estimator_passes": passes[estimator]})
        return rows

    def table(self) -> str:
        """The report as aligned text: per parameter the finite difference and each estimator's sign agreement."""
        agreement, (cos_mean, cos_each), passes = self.agreement(), self.cosines(), self.passes()
        header = f"{'parameter':24s} {'hard central difference':>30s} " + " ".join(
            f"{name + ' agree':>16s}" for name in self.estimators)
        lines = [header]
        for i, name in enumerate(self.names):
            fd = f"{self.fd_mean[i]:+.4f} [{self.fd_low[i]:+.4f}, {self.fd_high[i]:+.4f}]"
            mark = "*" if self.fd_significant[i] else " "
            cells = " ".join(f"{100 * agreement[e, i]:15.0f}%" for e in range(len(self.estimators)))
            lines.append(f"{name:24s} {fd:>29s}{mark} {cells}")
        for e, estimator in enumerate(self.estimators):
            lines.append(f"{estimator}: cosine of the mean with the finite differences {cos_mean[e]:+.3f}, mean "
                         f"cosine per minibatch {cos_each[e]:+.3f}; {'passes' if passes[estimator] else 'fails'}")
        lines.append("* the finite difference's 95 % interval excludes 0 (the parameters the pass rule judges)")
        return "\n".join(lines)


def relative_jacobian(reparam: Reparametrisation, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """(∂x/∂u (D, D) at the raw values of ``params``, x (D,)): the map from raw to relative gradients is
    g ↦ x ⊙ (∂x/∂u)⁻ᵀ g."""
    raw = jnp.asarray(reparam.to_raw(params), jnp.float32)
    base = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float32), params)

    def values(u):
        flat = reparam.to_params(u, base).flat()
        return jnp.stack([flat[name] for name in reparam.names])

    return np.asarray(jax.jacfwd(values)(raw), np.float64), np.asarray(values(raw), np.float64)


def hard_central_differences(scenarios: Scenario, params: Params, names, config: SimConfig, objective,
                             step: float = 0.1):
    """Mean and 95 % interval (D,) of (J(x_i(1 + h)) − J(x_i(1 − h))) / 2h over the scenarios (paired per road);
    one ``evaluate`` call for the 2D parameter sets."""
    flat = params.flat()
    sets = []
    for sign in (1.0, -1.0):
        for name in names:
            sets.append(params.replace(**{name: float(flat[name]) * (1.0 + sign * step)}))
    stacked = jax.tree_util.tree_map(lambda *leaves: jnp.stack([jnp.asarray(v) for v in leaves]), *sets)
    scores, _ = hard_scores(scenarios, stacked, config, objective)
    count = len(names)
    differences = (scores[:count] - scores[count:]) / (2.0 * step)
    summary = np.asarray([mean_interval(row)[1:] for row in differences])
    return summary[:, 0], summary[:, 1], summary[:, 2]


def diagnose(train: Scenario, fd_roads: Scenario, names, *, params: Params | None = None,
             config: SimConfig | None = None, objective="safety", settings: EstimatorSettings | None = None,
             minibatches: int = 20, batch_size: int = DIAGNOSE_BATCH, fd_step: float = 0.1, seed: int = 0,
             progress: bool = False) -> GradientReport:
    """The report (module docstring): ``train`` holds at least ``minibatches`` × ``batch_size`` roads (disjoint
    minibatches, in order), ``fd_roads`` the finite differences' roads. ``progress``: a tqdm bar on stderr, one
    stage for the finite differences and one per minibatch."""
    import time

    from tqdm import tqdm

    started = time.perf_counter()
    params = Params() if params is None else params
    config = SimConfig() if config is None else config
    settings = EstimatorSettings("blended") if settings is None else settings
    objective = as_objective(objective)
    names = tuple(names)
    check_int("minibatches", minibatches, 2)
    check_int("batch_size", batch_size, 2)
    check_float("fd_step", fd_step, POSITIVE)
    if fd_step >= 1.0:
        raise ValidationError(f"fd_step must be < 1 (a relative step), got {fd_step}")
    count = validate_scenario(train, config, batched=True)
    validate_scenario(fd_roads, config, batched=True)
    if count < minibatches * batch_size:
        raise ValidationError(f"diagnose needs minibatches × batch_size = {minibatches * batch_size} training "
                              f"scenarios, got {count}")
    bar = tqdm(total=1 + minibatches, desc="diagnose", unit="stage", disable=not progress, file=sys.stderr)
    bar.set_postfix_str("central differences")
    fd_mean, fd_low, fd_high = hard_central_differences(fd_roads, params, names, config, objective, fd_step)
    bar.update()
    reparam = Reparametrisation.around(names, params)
    jacobian, values = relative_jacobian(reparam, params)
    to_relative = values[:, None] * np.linalg.inv(jacobian.T)  # g_rel = x ⊙ J⁻ᵀ g_u
    estimates = jax.jit(make_estimates(reparam, config.replace(planner_mode="relaxed"), objective, 0, settings,
                                       which=ESTIMATORS))
    raw = jnp.asarray(reparam.to_raw(params), jnp.result_type(train.vehicle.x))
    base = jax.tree_util.tree_map(lambda v: jnp.asarray(v, raw.dtype), params)
    found = np.zeros((len(ESTIMATORS), minibatches, len(names)))
    shares = np.zeros((len(ESTIMATORS), minibatches, len(names)))
    key = jax.random.key(seed)
    for m in range(minibatches):
        batch = train[jnp.arange(m * batch_size, (m + 1) * batch_size)]
        result = estimates(raw, base, batch, jax.random.fold_in(key, m))
        for e, name in enumerate(ESTIMATORS):
            found[e, m] = to_relative @ np.asarray(result[name].mean, np.float64)
            shares[e, m] = np.asarray(result[name].weight)
        bar.set_postfix_str(f"minibatch {m + 1}/{minibatches}")
        bar.update()
    bar.close()
    return GradientReport(names=names, estimators=ESTIMATORS, estimates=found, fd_mean=fd_mean, fd_low=fd_low,
                          fd_high=fd_high, pathwise_share=shares.mean(axis=1),
                          seconds=time.perf_counter() - started)
