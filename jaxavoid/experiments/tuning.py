"""Gradient-based tuning with optax: pathwise gradients through the relaxed rollout, zeroth-order gradients of the
smoothed hard objective, or their blend.

:func:`tune` minimises an objective (:mod:`jaxavoid.experiments.objectives`) over a chosen subset of dotted
parameter names, on minibatches of training scenarios, with several starts in parallel (``vmap``), and every few
steps judges the *hard* planner on held-out scenarios; it returns the best parameters by that held-out score, with
the whole history. ``jaxavoid tune`` (:mod:`jaxavoid.cli.tune`) and ``sweeps/tune.py`` wrap it with a before/after
table (:mod:`jaxavoid.experiments.tuning_report`).

**Estimator.** ``estimator=`` "pathwise" (autodiff of the relaxed objective), "smoothed" (antithetic Gaussian
perturbations of the raw values, the hard objective rolled out for 2K parameter sets × S roads in one call) or
"blended" (the α-order blend of both with a bias guard): :mod:`jaxavoid.experiments.estimators`.

**Reparametrisation.** Adam works on unconstrained raw values, mapped into each field's allowed range so that every
iterate is valid by construction (:mod:`jaxavoid.experiments.reparametrisation`).

**Optimiser.** ``optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(c), optax.adam(schedule)))``: the
schedule is a linear warm-up then cosine decay to a tenth; a step whose gradient has a NaN or inf (a bad scenario
in the minibatch) leaves the parameters and Adam's moments unchanged and is counted (``skipped`` in the history).

**Starts.** P starts (start 0 the given parameters, the others perturbed by ``start_spread`` in raw space, or an
explicit list ``init``) run under one ``vmap`` on the same minibatches (common random numbers); a multi-start
run equals the separate runs.

**Which parameters.** ``planner.*`` free-sector fields (k1–k3, θ_min, θ_mid, the safety margin, …) need
``method="paper"``, ``apf.*`` needs ``"apf"`` and ``dwa.*`` ``"dwa"``. APF is smooth already (its relaxed mode
only softens the reward and the termination); DWA's argmax becomes a soft argmax in relaxed mode, so its weights
get gradients too (the hard argmax alone gives none: it is piecewise constant in them). ``relaxation.*``
(the temperatures) and ``reward.*`` (which defines the paper's objective) are refused.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxavoid.core.devices import replicate, shard_leading
from jaxavoid.core.validation import NON_NEGATIVE, POSITIVE, ValidationError, check_choice, check_float, check_int
from jaxavoid.experiments.estimators import ESTIMATORS, EstimatorSettings, make_estimates
from jaxavoid.experiments.objectives import Objective, as_objective, hard_scores, relaxed_objective
from jaxavoid.experiments.reparametrisation import Reparametrisation
from jaxavoid.experiments.stats import timed_calls
from jaxavoid.model.params import Params, SimConfig, param_batch_size, split_name
from jaxavoid.model.scenarios import Scenario, validate_scenario

TUNED_MODES = ("relaxed", "straight_through")

# What tune() tunes when no names are given. For the paper's planner: the eight fields of its cost, thresholds,
# margin and tracking law, with DEFAULT_ESTIMATOR, the estimator with the best gradient-quality report
# (``jaxavoid tune --diagnose``, docs/tuning.md; edges on, 20 minibatches of 32 roads: cosine with the hard central
# differences +0.92 against the pathwise −0.54, the margin's sign right on 90 % of the minibatches, θ_min's on 70 %:
# none of the three passed the 90 % rule there). The pathwise gradient alone fails for k1–k3, θ_min/θ_mid and α.
DEFAULT_NAMES = {
    "paper": ("planner.k1", "planner.k2", "planner.k3", "planner.theta_min", "planner.theta_mid",
              "planner.safety_margin", "tracking.k", "tracking.alpha"),
    "apf": ("apf.attraction_gain", "apf.repulsion_gain", "apf.influence_distance", "apf.vortex_gain",
            "apf.smoothing", "tracking.k", "tracking.alpha"),
    "dwa": ("dwa.heading_weight", "dwa.clearance_weight", "dwa.speed_weight", "dwa.clearance_cap",
            "dwa.prediction_time", "dwa.safety_margin"),
}
DEFAULT_ESTIMATOR = "smoothed"
# The default run: 15 steps of 128 roads (with the default 16 antithetic pairs, 4,096 rollouts a step) tune all
# eight names with edges on in 3–5 minutes on a 2-core machine (docs/tuning.md); 30 steps of 256 take 4 times
# as long.
TUNE_STEPS = 15
TUNE_BATCH = 128
# planner fields that only the paper's free-sector method reads (APF and DWA use sensing range and prediction)
_PAPER_ONLY = frozenset({"planner.k1", "planner.k2", "planner.k3", "planner.theta_min", "planner.theta_mid",
                         "planner.safety_margin", "planner.fov", "planner.side_bias"})


def check_names(names, method: str = "paper") -> tuple[str, ...]:
    """The tuned names as a tuple, refusing unknown, duplicated and untunable names (naming them)."""
    names = tuple(names)
    if not names:
        raise ValidationError("tune needs at least one parameter name to tune")
    for name in names:
        group, _ = split_name(name)
        if group in ("relaxation", "reward"):
            raise ValidationError(f"{name} cannot be tuned: relaxation.* are the relaxation's own temperatures and "
                                  "reward.* define the paper's objective")
        if group in ("apf", "dwa") and method != group:
            raise ValidationError(f"{name} is a parameter of method {group!r}; tuning it needs method={group!r}, "
                                  f"got {method!r}")
        if name in _PAPER_ONLY and method != "paper":
            raise ValidationError(f"{name} is only read by the paper's planner; tuning it needs method='paper', got "
                                  f"{method!r}")
    duplicated = sorted({name for name in names if names.count(name) > 1})
    if duplicated:
        raise ValidationError(f"parameter names must be distinct, got {duplicated[0]!r} twice")
    return names


@dataclasses.dataclass(frozen=True)
class OptimiserSettings:
    """Hyperparameters of the optimiser (hashable)."""

    learning_rate: float = 0.05
    steps: int = 100
    warmup: int = 5
    max_grad_norm: float = 1.0
    max_consecutive_errors: int = 1000


def learning_rate_schedule(settings: OptimiserSettings):
    """Linear warm-up from a tenth of the learning rate, then cosine decay to a tenth over ``steps``."""
    warmup = min(settings.warmup, max(settings.steps - 1, 0))
    return optax.warmup_cosine_decay_schedule(
        init_value=0.1 * settings.learning_rate, peak_value=settings.learning_rate, warmup_steps=max(warmup, 1),
        decay_steps=max(settings.steps, warmup + 1), end_value=0.1 * settings.learning_rate)


def make_optimizer(settings: OptimiserSettings) -> optax.GradientTransformation:
    """``apply_if_finite(chain(clip_by_global_norm, adam(warm-up + cosine schedule)))``."""
    inner = optax.chain(optax.clip_by_global_norm(settings.max_grad_norm),
                        optax.adam(learning_rate_schedule(settings)))
    return optax.apply_if_finite(inner, settings.max_consecutive_errors)


@functools.lru_cache(maxsize=16)
def make_train_step(reparam: Reparametrisation, config: SimConfig, objective: Objective, truncation: int,
                    settings: OptimiserSettings, estimator: EstimatorSettings | None = None):
    """The jitted step for P starts: (raw (P, D), optimiser state, base Params, batch, key) → (raw, state, loss
    (P,), gradient norm (P,), finite (P,), pathwise share (P,)). Cached on its static settings, so repeated
    :func:`tune` calls reuse it.

    The gradient is the ``estimator``'s (:mod:`jaxavoid.experiments.estimators`); every start draws the same
    perturbations from ``key`` (common random numbers). ``config`` is the simulation in the mode of the pathwise
    term ("relaxed" or "straight_through"); the smoothed term always rolls out the hard planner."""
    optimizer = make_optimizer(settings)
    estimator = EstimatorSettings() if estimator is None else estimator
    estimates = make_estimates(reparam, config, objective, truncation, estimator)

    def one_start(raw, base, batch, key):
        estimate = estimates(raw, base, batch, key)[estimator.name]
        return estimate.loss, estimate.mean, jnp.mean(estimate.weight)

    def step(raw, state, base, batch, key):
        value, grads, share = jax.vmap(one_start, in_axes=(0, None, None, None))(raw, base, batch, key)
        updates, state = jax.vmap(optimizer.update)(grads, state, raw)
        finite = jnp.isfinite(value) & jnp.all(jnp.isfinite(grads), axis=1)
        return (optax.apply_updates(raw, updates), state, value, jnp.sqrt(jnp.sum(grads * grads, axis=1)), finite,
                share)

    return jax.jit(step), optimizer


@dataclasses.dataclass
class TuneResult:
    """What :func:`tune` returns.

    Attributes:
        params: the best parameters by the held-out hard score (possibly the starting ones).
        score: their held-out hard objective (mean over the held-out scenarios; lower is better).
        step, start: where they were found (step 0: before any update).
        initial_scores: (P,) held-out scores of the starting points.
        final_params: the parameters of each start after the last step.
        history: one dict per (step, start): step, start, loss (relaxed, minibatch), grad_norm, skipped,
            learning rate, heldout (NaN between evaluations) and the tuned values.
        names: the tuned names.  objective: the :class:`Objective`.  seconds: wall time of the run.
    """

    params: Params
    score: float
    step: int
    start: int
    initial_scores: np.ndarray
    final_params: list
    history: list
    names: tuple
    objective: Objective
    seconds: float

    def frame(self):
        """The history as a pandas DataFrame."""
        import pandas

        return pandas.DataFrame(self.history)


def _host_params(params: Params, index: int | None = None) -> Params:
    values = {name: float(np.asarray(value if index is None else value[index]))
              for name, value in params.flat().items()}
    return Params.from_flat(values)


def place_replicated(tree, devices):
    """Put the starts' raw values, optimiser state and base parameters on every device: the step's outputs come
    back replicated, and inputs placed otherwise would make the second step compile again."""
    return replicate(tree, devices)


def shard_batch(batch, devices):
    """Split a minibatch's scenario axis over the devices (when it divides evenly)."""
    return shard_leading(batch, devices) if batch.count % len(devices) == 0 else batch


def tune(train: Scenario, heldout: Scenario, *, names=None, params: Params | None = None,
         config: SimConfig | None = None, objective="safety", mode: str = "relaxed", estimator: str | None = None,
         sigma: float = 0.15, pairs: int = 16, steps: int = TUNE_STEPS, batch_size: int = TUNE_BATCH,
         learning_rate: float = 0.05,
         warmup: int = 5, max_grad_norm: float = 1.0, truncation: int = 0, starts: int = 1,
         start_spread: float = 0.3, init=None, eval_every: int = 3, scenario_clip: float = 10.0, seed: int = 0,
         progress: bool = True) -> TuneResult:
    """Tune ``names`` (default: :data:`DEFAULT_NAMES` of ``config.method``) from ``params`` (default ``Params()``).

    Args:
        train, heldout: batched scenarios; minibatches of ``batch_size`` are drawn from ``train`` without
            replacement within each pass, the hard planner is judged on all of ``heldout``.
        config: the simulation (horizon, method, …); the gradient uses ``planner_mode=mode`` ("relaxed" or
            "straight_through"), the judging the hard planner.
        objective: "safety", "reward" or an :class:`~jaxavoid.experiments.objectives.Objective`.
        estimator: "pathwise", "smoothed" or "blended" (:mod:`jaxavoid.experiments.estimators`); default
            :data:`DEFAULT_ESTIMATOR` for the paper's planner with its default names, "pathwise" otherwise.
        sigma, pairs: the smoothed term's perturbation (raw units) and number of antithetic pairs.
        steps, learning_rate, warmup, max_grad_norm: the optimiser (module docstring).
        scenario_clip: per-scenario gradients are clipped to this many times their median norm (0: off).
        truncation: K > 0 cuts the gradient every K steps of the rollout (truncated BPTT), 0 keeps all of it.
        starts, start_spread, init: P parallel starts; ``init`` a list of Params overrides both.
        eval_every: held-out evaluations every this many steps (and after the last one).
        seed: the minibatch order, the perturbed starts and the smoothed estimator's perturbations.
        progress: a tqdm bar with the step, the loss and the best held-out score.
    """
    started = time.perf_counter()
    config = SimConfig() if config is None else config
    params = Params() if params is None else params
    objective = as_objective(objective)
    estimator = _estimator_for(estimator, names, config)
    names = _names_to_tune(names, mode, config)
    _check_numbers(pairs=pairs, sigma=sigma, steps=steps, batch_size=batch_size, truncation=truncation,
                   starts=starts, eval_every=eval_every, warmup=warmup, seed=seed, learning_rate=learning_rate,
                   max_grad_norm=max_grad_norm, start_spread=start_spread, scenario_clip=scenario_clip)
    train_count = _check_data(train, heldout, params, config, batch_size)
    rng = np.random.default_rng(seed)
    reparam = Reparametrisation.around(names, params)
    raw = _starting_raw(reparam, params, init, starts, start_spread, rng)
    dtype = jnp.result_type(train.vehicle.x)  # raw values and parameters in the scenarios' float type
    raw, base = jnp.asarray(raw, dtype), jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
    settings = OptimiserSettings(float(learning_rate), int(steps), int(warmup), float(max_grad_norm))
    estimator = EstimatorSettings(estimator, float(sigma), int(pairs), float(scenario_clip))
    step_fn, optimizer = make_train_step(reparam, config.replace(planner_mode=mode, record=False), objective,
                                         int(truncation), settings, estimator)
    devices = jax.devices()
    raw, state, base = place_replicated((raw, jax.vmap(optimizer.init)(raw), base), devices)
    to_params = jax.jit(jax.vmap(reparam.to_params, in_axes=(0, None)))

    def judge(raw_now):
        stacked = to_params(raw_now, base)
        scores, _ = hard_scores(heldout, stacked, config, objective)
        return scores.mean(axis=1), stacked

    def step_on(raw_now, state_now, indices, key):
        return step_fn(raw_now, state_now, base, shard_batch(train[jnp.asarray(indices)], devices), key)

    history, initial_scores, best, raw = _optimise(
        step_on, raw, state, judge, lambda raw_now: to_params(raw_now, base),
        _minibatches(rng, train_count, batch_size), names, settings, eval_every, jax.random.key(seed), progress)
    final = to_params(raw, base)
    return TuneResult(params=best[3], score=best[0], step=best[1], start=best[2], initial_scores=initial_scores,
                      final_params=[_host_params(final, i) for i in range(raw.shape[0])], history=history,
                      names=names, objective=objective, seconds=time.perf_counter() - started)


def _optimise(step_fn, raw, state, judge, parameters, batches, names, settings: OptimiserSettings,
              eval_every: int, noise, progress: bool):
    """The optimisation loop of :func:`tune`: ``settings.steps`` steps, the held-out judge every ``eval_every``;
    returns (history, initial scores, best (score, step, start, Params), final raw values)."""
    starts, steps = raw.shape[0], settings.steps
    schedule_values = _schedule_values(settings)
    history = []
    scores, stacked = judge(raw)
    initial_scores = scores.copy()
    best = (float(scores.min()), 0, int(scores.argmin()), _host_params(stacked, int(scores.argmin())))
    _record(history, 0, stacked, names, np.full(starts, np.nan), np.full(starts, np.nan), np.zeros(starts, bool),
            math.nan, scores, np.full(starts, np.nan))
    bar = _progress_bar(steps, progress)
    skipped = 0
    try:
        for step in range(1, steps + 1):
            raw, state, loss, grad_norm, finite, share = step_fn(raw, state, next(batches),
                                                                 jax.random.fold_in(noise, step))
            loss, grad_norm, finite = np.asarray(loss), np.asarray(grad_norm), np.asarray(finite)
            skipped += int(np.sum(~finite))
            scores, stacked = np.full(starts, np.nan), parameters(raw)
            if step % eval_every == 0 or step == steps:
                scores, stacked = judge(raw)
                best = _better(best, scores, stacked, step)
            _record(history, step, stacked, names, loss, grad_norm, ~finite, schedule_values[step - 1], scores,
                    np.asarray(share))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{np.nanmin(loss):.4g}", heldout=f"{best[0]:.4g}", skipped=skipped)
    finally:
        if bar is not None:
            bar.close()
    return history, initial_scores, best, raw


def _estimator_for(estimator, names, config: SimConfig) -> str:
    """The estimator's name: the given one (checked), else :data:`DEFAULT_ESTIMATOR` for the paper's planner on
    its default names and "pathwise" otherwise (APF and DWA were measured with it)."""
    if estimator is not None:
        check_choice("estimator", estimator, ESTIMATORS)
        return estimator
    default = names is None or tuple(names) == DEFAULT_NAMES["paper"]
    return DEFAULT_ESTIMATOR if config.method == "paper" and default else "pathwise"


def _names_to_tune(names, mode: str, config: SimConfig) -> tuple[str, ...]:
    """The checked names to tune (default: :data:`DEFAULT_NAMES` of the method; none for a method without
    parameters, which is refused), after refusing a mode that cannot be tuned."""
    check_choice("mode", mode, TUNED_MODES)
    return check_names(DEFAULT_NAMES.get(config.method, ()) if names is None else names, config.method)


_INTEGER_SETTINGS = (("pairs", 1), ("steps", 1), ("batch_size", 1), ("truncation", 0), ("starts", 1),
                     ("eval_every", 1), ("warmup", 0), ("seed", 0))
_FLOAT_SETTINGS = (("sigma", POSITIVE), ("learning_rate", POSITIVE), ("max_grad_norm", POSITIVE),
                   ("start_spread", POSITIVE), ("scenario_clip", NON_NEGATIVE))


def _check_numbers(**settings) -> None:
    """Refuse a setting of :func:`tune` outside its range, naming it (integers first, in signature order)."""
    for label, low in _INTEGER_SETTINGS:
        check_int(label, settings[label], low)
    for label, allowed in _FLOAT_SETTINGS:
        check_float(label, settings[label], allowed)


def _check_data(train: Scenario, heldout: Scenario, params: Params, config: SimConfig, batch_size: int) -> int:
    """Refuse stacked starting parameters, malformed scenarios and a minibatch larger than the training set;
    returns the number of training scenarios."""
    if param_batch_size(params) is not None:
        raise ValidationError("tune starts from one parameter set (scalar leaves); use init=[...] for several")
    train_count = validate_scenario(train, config, batched=True)
    validate_scenario(heldout, config, batched=True)
    if batch_size > train_count:
        raise ValidationError(f"batch_size must be <= the number of training scenarios ({train_count}), "
                              f"got {batch_size}")
    return train_count


def _starting_raw(reparam: Reparametrisation, params: Params, init, starts: int, start_spread: float,
                  rng: np.random.Generator) -> np.ndarray:
    """Raw values (P, D) of the starts: ``init``'s parameter sets, or start 0 at ``params`` and P − 1 more
    perturbed by ``start_spread`` standard normals in raw space."""
    if init is not None:
        init = list(init)
        if not init or not all(isinstance(p, Params) for p in init):
            raise ValidationError("init must be a non-empty list of jaxavoid.Params")
        return np.stack([reparam.to_raw(p) for p in init])
    base_raw = reparam.to_raw(params)
    raw = base_raw[None, :] + start_spread * rng.standard_normal((starts, len(reparam.names)))
    raw[0] = base_raw
    return raw


def _minibatches(rng: np.random.Generator, count: int, size: int):
    """Endless minibatches of ``size`` indices into ``count`` scenarios: passes over a fresh permutation each,
    without replacement within a pass (a pass's remainder smaller than ``size`` is skipped)."""
    order, cursor = rng.permutation(count), 0
    while True:
        if cursor + size > count:
            order, cursor = rng.permutation(count), 0
        yield order[cursor:cursor + size]
        cursor += size


def _better(best: tuple, scores: np.ndarray, stacked: Params, step: int) -> tuple:
    """(score, step, start, parameters) of the best held-out score so far, updated with this step's scores."""
    if float(scores.min()) < best[0]:
        index = int(scores.argmin())
        return float(scores.min()), step, index, _host_params(stacked, index)
    return best


def gradient_cost(scenarios: Scenario, params: Params | None = None, config: SimConfig | None = None,
                  objective="safety", repeats: int = 3) -> dict[str, float]:
    """What a gradient costs against a forward pass: median wall seconds per vehicle-step of the hard closed loop
    (``evaluate``), the relaxed objective (``config.replace(planner_mode="relaxed")``, :func:`relaxed_objective`)
    and its ``value_and_grad`` with respect to every parameter, for the S scenarios sharded over the devices.

    Each function is compiled and run once before ``repeats`` timed runs. Returns the three figures under
    ``hard_forward``, ``relaxed_forward`` and ``relaxed_value_and_grad`` (seconds per vehicle-step), with
    ``vehicle_steps`` (S, padded to the device count, times the horizon).
    """
    from jaxavoid.sim.loop import evaluate, shard_scenarios

    params = Params() if params is None else params
    config = SimConfig() if config is None else config
    objective = as_objective(objective)
    check_int("repeats", repeats, 1)
    count = validate_scenario(scenarios, config, batched=True)
    sharded, replicated, padded = shard_scenarios(scenarios, params, count)
    relaxed = config.replace(planner_mode="relaxed", record=False)
    loss = functools.partial(relaxed_objective, sharded, config=relaxed, objective=objective)
    forward, both = jax.jit(loss), jax.jit(jax.value_and_grad(loss))
    calls = {"hard_forward": lambda: evaluate(sharded, replicated, config.replace(planner_mode="hard")),
             "relaxed_forward": lambda: forward(replicated),
             "relaxed_value_and_grad": lambda: both(replicated)}
    steps = padded * config.horizon
    result = {"vehicle_steps": float(steps)}
    for name, call in calls.items():
        result[name] = float(np.median(timed_calls(call, (), repeats).runs)) / steps
    return result


def _schedule_values(settings: OptimiserSettings) -> np.ndarray:
    schedule = learning_rate_schedule(settings)
    return np.asarray([float(schedule(i)) for i in range(settings.steps)])


def _record(history, step, stacked, names, loss, grad_norm, skipped, learning_rate, scores, share):
    flat = stacked.flat()
    for start in range(len(loss)):
        row = {"step": step, "start": start, "loss": float(loss[start]), "grad_norm": float(grad_norm[start]),
               "skipped": bool(skipped[start]), "learning_rate": float(learning_rate),
               "heldout": float(scores[start]), "pathwise_share": float(share[start])}
        row.update({name: float(np.asarray(flat[name])[start]) for name in names})
        history.append(row)


def _progress_bar(total, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="tune", unit="step", file=sys.stderr)

