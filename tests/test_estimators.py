"""Gradient estimators (jaxavoid.experiments.estimators) and the gradient-quality report: the orthogonal
directions are N(0, I) in second moment and orthogonal in blocks, the antithetic estimate is the formula's (NumPy
reference) and unbiased for a smoothed step, the blend follows its rule on hand-computed cases, the smoothed
estimate inside the tuning step equals the one built from ``evaluate`` with stacked parameters, tuning with it
compiles once, and the report's pass rule and relative units are right."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid import cli
from jaxavoid.experiments.estimators import (
    EstimatorSettings,
    GradientEstimate,
    antithetic_estimate,
    blend,
    make_estimates,
    orthogonal_directions,
    smoothed_gradient,
)
from jaxavoid.experiments.gradient_report import GradientReport, relative_jacobian
from jaxavoid.experiments.objectives import Objective, hard_loss
from jaxavoid.experiments.reparametrisation import Reparametrisation
from jaxavoid.experiments.tuning import make_train_step, tune

NAMES = ("planner.k1", "planner.theta_min", "planner.theta_mid", "planner.safety_margin", "tracking.alpha")
CONFIG = ja.SimConfig(horizon=20)


def test_orthogonal_directions_second_moment_and_blocks():
    directions = jax.vmap(lambda k: orthogonal_directions(k, 8, 4))(jax.random.split(jax.random.key(0), 4000))
    for block in (directions[0, :4], directions[0, 4:]):
        gram = np.asarray(block @ block.T)
        np.testing.assert_allclose(gram - np.diag(np.diag(gram)), 0.0, atol=1e-5)  # orthogonal rows
    second = np.einsum("nkd,nke->de", np.asarray(directions, np.float64), np.asarray(directions, np.float64))
    second /= directions.shape[0] * directions.shape[1]
    # E[εεᵀ] = I: 32,000 draws, each entry's standard error is about 1/√32000 ≈ 0.006 (0.008 on the diagonal)
    np.testing.assert_allclose(second, np.eye(4), atol=0.04)
    assert orthogonal_directions(jax.random.key(1), 3, 5).shape == (3, 5)  # a partial block


def test_antithetic_estimate_is_the_formula():
    rng = np.random.default_rng(0)
    plus, minus, eps = rng.normal(size=(6, 5)), rng.normal(size=(6, 5)), rng.normal(size=(6, 3))
    sigma = 0.2
    found = antithetic_estimate(jnp.asarray(plus), jnp.asarray(minus), jnp.asarray(eps), sigma)
    d = (plus - minus) / (2 * sigma)
    expected = np.zeros(3)
    for k in range(6):
        for s in range(5):
            expected += d[k, s] * eps[k] / 30
    per_road = np.stack([sum(d[k, s] * eps[k] for k in range(6)) / 6 for s in range(5)])
    per_pair = np.stack([d[k].mean() * eps[k] for k in range(6)])
    variance = per_road.var(axis=0, ddof=1) / 5 + per_pair.var(axis=0, ddof=1) / 6
    np.testing.assert_allclose(np.asarray(found.mean), expected, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(found.error), np.sqrt(variance), rtol=1e-5)
    assert float(found.loss) == pytest.approx(0.5 * (plus.mean() + minus.mean()), rel=1e-6)


def test_smoothed_step_gradient_is_unbiased():
    """A step J(u) = 1[u₀ > 0] (a collision that happens or not) has no pathwise gradient; its Gaussian
    smoothing J_σ(u) = Φ(u₀/σ) has ∂J_σ/∂u₀ = φ(u₀/σ)/σ and ∂/∂u₁ = 0, which the estimate must hit."""
    sigma, u0 = 0.15, 0.1
    settings = EstimatorSettings("smoothed", sigma=sigma, pairs=64)

    def one(key):
        return smoothed_gradient(lambda raws: (raws[:, :1] > 0.0).astype(jnp.float32),
                                 jnp.asarray([u0, 0.3]), key, settings).mean

    estimates = np.asarray(jax.vmap(one)(jax.random.split(jax.random.key(3), 400)), np.float64)
    mean, error = estimates.mean(axis=0), estimates.std(axis=0, ddof=1) / math.sqrt(len(estimates))
    expected = math.exp(-0.5 * (u0 / sigma) ** 2) / math.sqrt(2 * math.pi) / sigma
    assert abs(mean[0] - expected) < 4 * error[0] and error[0] < 0.05 * expected
    assert abs(mean[1]) < 4 * error[1]


def _estimate(mean, error):
    mean, error = jnp.asarray(mean, jnp.float32), jnp.asarray(error, jnp.float32)
    return GradientEstimate(mean, error, jnp.float32(0.0), jnp.zeros_like(mean))


def test_blend_rule_hand_computed():
    pathwise = _estimate([1.0, 1.0, jnp.nan, 2.0], [1.0, 0.1, 1.0, 0.0])
    smoothed = _estimate([1.5, 5.0, -1.0, 2.0], [1.0, 0.1, 1.0, 1.0])
    found = blend(pathwise, smoothed, 1.96)
    # 0: agree within √2·1.96, equal variances → α = ½; 1: differ by 4 ≫ 1.96·√0.02 → guard, α = 0;
    # 2: a NaN pathwise term → α = 0, finite; 3: an exact pathwise term (variance 0) → α = 1
    np.testing.assert_allclose(np.asarray(found.weight), [0.5, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.asarray(found.mean), [1.25, 5.0, -1.0, 2.0])
    np.testing.assert_allclose(np.asarray(found.error), [math.sqrt(0.5), 0.1, 1.0, 0.0], rtol=1e-6)


@pytest.fixture(scope="module")
def roads():
    return ja.random_road(jax.random.key(31), 8, road=True), ja.random_road(jax.random.key(32), 4, road=True)


def test_smoothed_estimate_equals_one_built_from_evaluate(roads):
    """The P × S call inside the estimator against an independent path: the same perturbed parameter sets,
    stacked, through the public ``evaluate``, and the antithetic formula in NumPy."""
    train, _ = roads
    params = ja.Params()
    reparam = Reparametrisation.around(NAMES, params)
    # 5 pairs: the 2 × 5 stacked parameter sets on 4 roads are the program of the central differences of
    # test_cli_diagnose_end_to_end (2 × 5 names on its 4 --fd-roads, horizon 20), compiled once for both
    pairs = len(NAMES)
    settings = EstimatorSettings("smoothed", sigma=0.2, pairs=pairs)
    raw = jnp.asarray(reparam.to_raw(params), jnp.float32)
    base = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), params)
    key = jax.random.key(5)
    estimates = jax.jit(make_estimates(reparam, CONFIG, Objective("safety"), 0, settings))
    found = estimates(raw, base, train[jnp.arange(4)], key)["smoothed"]
    eps = np.asarray(orthogonal_directions(key, pairs, len(NAMES)))
    shifted = np.concatenate([np.asarray(raw) + 0.2 * eps, np.asarray(raw) - 0.2 * eps])
    # the sets as Params of Python floats (the perturbed names' float32 values, exactly), stacked leaf by leaf as
    # hard_central_differences stacks its sets: the same argument types, so the same compiled evaluate
    perturbed = [reparam.to_params(jnp.asarray(row, jnp.float32), base).flat() for row in shifted]
    sets = [params.replace(**{name: float(flat[name]) for name in NAMES}) for flat in perturbed]
    stacked = jax.tree_util.tree_map(lambda *v: jnp.stack([jnp.asarray(x) for x in v]), *sets)
    metrics = ja.evaluate(train[jnp.arange(4)], stacked, CONFIG).metrics
    losses = np.asarray(hard_loss(metrics, Objective("safety"), CONFIG), np.float64)  # (2 · pairs, 4)
    assert losses.shape == (2 * pairs, 4)
    d = (losses[:pairs] - losses[pairs:]) / 0.4
    expected = np.einsum("ks,kd->d", d, eps) / (pairs * 4)
    np.testing.assert_allclose(np.asarray(found.mean), expected, rtol=1e-4, atol=1e-6)


def test_tune_with_zeroth_order_estimators_compiles_once(roads):
    train, heldout = roads
    common = dict(names=NAMES, config=CONFIG, steps=2, batch_size=4, eval_every=2, pairs=2, progress=False)
    first = tune(train, heldout, estimator="smoothed", **common)
    settings = EstimatorSettings("smoothed", 0.15, 2, 10.0)
    from jaxavoid.experiments.tuning import OptimiserSettings

    step, _ = make_train_step(Reparametrisation.around(NAMES, ja.Params()), CONFIG.replace(planner_mode="relaxed"),
                              Objective("safety"), 0, OptimiserSettings(0.05, 2), settings)
    compiled = step._cache_size()
    again = tune(train, heldout, estimator="smoothed", seed=4, **common)
    assert compiled >= 1 and step._cache_size() == compiled  # a second run, new perturbations: no recompile
    frame = first.frame()
    assert np.all(frame.pathwise_share[frame.step > 0] == 0.0)
    moved = [abs(float(first.final_params[0].flat()[n]) - float(ja.Params().flat()[n])) > 0 for n in NAMES]
    assert all(moved) and again.history[-1]["step"] == 2
    with pytest.raises(ja.ValidationError, match="estimator must be one of"):
        tune(train, heldout, estimator="reinforce", **common)
    with pytest.raises(ja.ValidationError, match="pairs"):
        tune(train, heldout, estimator="smoothed", **{**common, "pairs": 0})


def test_relative_jacobian_hand_computed():
    params = ja.Params()
    reparam = Reparametrisation.around(("planner.k1", "tracking.alpha"), params)
    jacobian, values = relative_jacobian(reparam, params)
    # softplus maps x = s·softplus(u), s = x₀/log 2, u₀ = 0: ∂x/∂u = s·σ(0) = x₀/(2 log 2)
    np.testing.assert_allclose(np.diag(jacobian), [5.0 / (2 * math.log(2)), 0.02 / (2 * math.log(2))], rtol=1e-5)
    np.testing.assert_allclose(values, [5.0, 0.02], rtol=1e-6)
    both = Reparametrisation.around(("planner.theta_min", "planner.theta_mid"), params)
    jacobian, _ = relative_jacobian(both, params)
    assert abs(jacobian[1, 0]) > 0 and jacobian[0, 1] == 0  # θ_mid's map depends on θ_min, not the reverse


def test_report_pass_rule_hand_built():
    estimates = np.ones((3, 10, 2))
    estimates[0, :2, 0] = -1.0  # pathwise: 80 % agreement on the first parameter
    estimates[1, :, 1] = -1.0  # smoothed: wrong on the second, whose difference includes 0: not judged
    report = GradientReport(names=("a", "b"), estimators=("pathwise", "smoothed", "blended"), estimates=estimates,
                            fd_mean=np.array([0.5, 0.1]), fd_low=np.array([0.2, -0.1]),
                            fd_high=np.array([0.8, 0.3]), pathwise_share=np.zeros((3, 2)), seconds=0.0)
    np.testing.assert_allclose(report.agreement()[:, 0], [0.8, 1.0, 1.0])
    assert report.passes() == {"pathwise": False, "smoothed": True, "blended": True}
    rows = report.rows()
    assert len(rows) == 6 and rows[0]["low"] < rows[0]["mean"] < rows[0]["high"]
    cosine_of_mean, _ = report.cosines()
    expected = (np.array([0.6, 1.0]) @ np.array([0.5, 0.1])) / np.linalg.norm([0.6, 1.0]) / np.linalg.norm([0.5, 0.1])
    assert cosine_of_mean[0] == pytest.approx(expected)


def test_cli_diagnose_end_to_end(tmp_path, capsys):
    out = tmp_path / "diagnose"
    status = cli.main(["tune", "--diagnose", "--out", str(out), "--minibatches", "2", "--batch", "2",
                       "--fd-roads", "4", "--pairs", "2", "--horizon", "20", "--params", ",".join(NAMES)])
    assert status == 0
    printed = capsys.readouterr().out
    assert "hard central difference" in printed and "smoothed: cosine" in printed
    lines = (out / "gradient_report.csv").read_text().splitlines()
    assert lines[0].startswith("parameter,estimator,fd_mean") and len(lines) == 1 + 3 * len(NAMES)
    assert (out / "gradient_report.png").stat().st_size > 1000


@pytest.mark.parametrize(("argv", "message"), [
    (["--estimator", "reinforce"], "argument --estimator"),
    (["--pairs", "0"], "argument --pairs"),
    (["--sigma", "0"], "argument --sigma"),
    (["--diagnose", "--fd-step", "1.5"], "argument --fd-step"),
    (["--diagnose", "--minibatches", "1"], "argument --minibatches"),
])
def test_cli_refuses_bad_estimator_options(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["tune", "--out", str(tmp_path / "out")] + argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
