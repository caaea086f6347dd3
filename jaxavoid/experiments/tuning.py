"""Gradient-based tuning with optax through the relaxed, differentiable rollout.

:func:`tune` minimises a relaxed objective (:mod:`jaxavoid.experiments.objectives`) over a chosen subset of dotted
parameter
names, on minibatches of training scenarios, with several starts in parallel (``vmap``), and every few steps
judges the *hard* planner on held-out scenarios; it returns the best parameters by that held-out score, with the
whole history. ``jaxavoid tune`` (:func:`run_command`) and ``sweeps/tune.py`` wrap it with a before/after table.

**Reparametrisation.** Adam works on unconstrained raw values u, mapped into each field's allowed range
(``allowed`` metadata of :mod:`jaxavoid.model.params`) so that every iterate is valid by construction:

- bounded [a, b]: x = a + (b − a)·(ε + (1 − 2ε)·σ(u)), ε = 10⁻³ (strictly inside, also in float32);
- bounded below only: x = a + s·softplus(u) (+ 10⁻⁶·s if the bound is open), s = (x₀ − a)/log 2 so that u = 0
  is the starting value x₀ and a step in u is a relative step in x;
- θ_mid > θ_min by construction: θ_mid = θ_min + (2π − θ_min)·(ε + (1 − 2ε)·σ(u)); θ_min alone (θ_mid fixed)
  lies in [0, θ_mid) the same way.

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

import argparse
import csv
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
from jaxavoid.experiments.objectives import OBJECTIVE_NAMES, Objective, as_objective, hard_scores, relaxed_objective
from jaxavoid.experiments.stats import mean_interval, timed_calls
from jaxavoid.model.params import PARAM_GROUPS, Params, SimConfig, param_batch_size, split_name
from jaxavoid.model.scenarios import Scenario, validate_scenario

# ε of the bounded maps: values stay at least ε·(b − a) inside [a, b], which float32 resolves at road scales.
BOUND_MARGIN = 1e-3
# A start value on or beyond a bound is moved this far inside (relative) before inverting the map.
_INVERSE_CLIP = 1e-6
TUNED_MODES = ("relaxed", "straight_through")

# What tune() tunes when no names are given. Every name of the paper's planner and tracking law can be tuned
# (``names=``), but by default only those whose relaxed gradient agrees with the hard objective, measured on
# 1,024 training roads over 400 steps (per-scenario gradients in log-parameters, against ±20–25 % finite
# differences of the hard objective on 1,024 other roads):
# - safety_margin: the clipped mean gradient says "larger" on every one of 200 minibatches of 256, as the hard
#   objective does (optimum near 1.4 m);
# - k1, k2, k3: the plain mean flips sign between halves of the set (a handful of chaotic episodes carry it; the
#   largest per-scenario norm is ~6,000 times the median), and the clipped mean is consistently of the wrong sign
#   (increase k1, decrease k2, k3; the hard objective wants the opposite). Tuned with the others they drove the
#   validation score up (worse) in every run;
# - tracking.alpha: autodiff d(loss)/d(log α) = −7.4 while central differences of the relaxed objective itself at
#   ±10 % give +0.24 (exploding backpropagation through the closed loop); tracking.k sits at a minimum of the hard
#   objective that the relaxed one misplaces.
# - θ_min, θ_mid: small gradients; θ_mid drifts down (0.60 → 0.49) against the hard objective's slight preference
#   for larger values, and tuned with the margin it cost about a third of the held-out gain.
DEFAULT_NAMES = {
    "paper": ("planner.safety_margin",),
    "apf": ("apf.attraction_gain", "apf.repulsion_gain", "apf.influence_distance", "apf.vortex_gain",
            "apf.smoothing", "tracking.k", "tracking.alpha"),
    "dwa": ("dwa.heading_weight", "dwa.clearance_weight", "dwa.speed_weight", "dwa.clearance_cap",
            "dwa.prediction_time", "dwa.safety_margin"),
}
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


def _allowed(name: str):
    group, field = split_name(name)
    return next(f for f in dataclasses.fields(PARAM_GROUPS[group]) if f.name == field).metadata["allowed"]


def _softplus_inverse(y):
    return np.log(np.expm1(np.maximum(y, _INVERSE_CLIP)))


def _logit(u):
    u = np.clip(u, _INVERSE_CLIP, 1.0 - _INVERSE_CLIP)
    return np.log(u) - np.log1p(-u)


def _unit_interval(raw):
    """ε + (1 − 2ε)·σ(u), in [ε, 1 − ε] for every finite u (also in float32)."""
    return BOUND_MARGIN + (1.0 - 2.0 * BOUND_MARGIN) * jax.nn.sigmoid(raw)


def _from_unit(value, low, high):
    return _logit(((value - low) / (high - low) - BOUND_MARGIN) / (1.0 - 2.0 * BOUND_MARGIN))


@dataclasses.dataclass(frozen=True)
class Reparametrisation:
    """Raw ↔ parameter maps for the tuned ``names`` (module docstring); ``scales`` fix the softplus maps at the
    starting values. Hashable: a static part of the compiled tuning step."""

    names: tuple[str, ...]
    scales: tuple[float, ...]

    @classmethod
    def around(cls, names, params: Params) -> Reparametrisation:
        """Maps whose raw value 0 is ``params`` for the softplus-mapped names."""
        names = tuple(names)
        flat = params.flat()
        scales = []
        for name in names:
            allowed = _allowed(name)
            value = float(flat[name])
            if allowed.low is not None:
                scale = max(value - allowed.low, 1e-3) / math.log(2.0)
            elif allowed.high is not None:
                scale = max(allowed.high - value, 1e-3) / math.log(2.0)
            else:
                scale = max(abs(value), 1e-3)
            scales.append(float(scale))
        return cls(names, tuple(scales))

    def _kind(self, name):
        if name == "planner.theta_mid":
            return "above_theta_min"
        if name == "planner.theta_min" and "planner.theta_mid" not in self.names:
            return "below_theta_mid"
        allowed = _allowed(name)
        if allowed.low is not None and allowed.high is not None:
            return "bounded"
        if allowed.low is not None:
            return "lower"
        return "upper" if allowed.high is not None else "free"

    def to_params(self, raw, base: Params) -> Params:
        """Parameters for raw values ``raw`` (D,), the untuned fields from ``base``; traceable."""
        values = {}
        order = sorted(range(len(self.names)), key=lambda i: self.names[i] == "planner.theta_mid")
        for i in order:
            name, u, scale = self.names[i], raw[i], self.scales[i]
            allowed, kind = _allowed(name), self._kind(name)
            if kind == "above_theta_min":
                low = values.get("planner.theta_min", base.planner.theta_min)
                high = allowed.high
                value = low + (high - low) * _unit_interval(u)
            elif kind == "below_theta_mid":
                low = allowed.low
                value = low + (base.planner.theta_mid - low) * _unit_interval(u)
            elif kind == "bounded":
                value = allowed.low + (allowed.high - allowed.low) * _unit_interval(u)
            elif kind == "lower":
                value = allowed.low + scale * jax.nn.softplus(u) + (1e-6 * scale if allowed.low_open else 0.0)
            elif kind == "upper":
                value = allowed.high - scale * jax.nn.softplus(u) - (1e-6 * scale if allowed.high_open else 0.0)
            else:
                value = scale * u
            values[name] = value
        return base.replace(**values)

    def to_raw(self, params: Params) -> np.ndarray:
        """Raw values (D,) of one parameter set (host, float64): the inverse of :meth:`to_params`."""
        flat = {name: float(value) for name, value in params.flat().items()}
        raw = []
        for name, scale in zip(self.names, self.scales, strict=True):
            allowed, kind, value = _allowed(name), self._kind(name), flat[name]
            if kind == "above_theta_min":
                raw.append(_from_unit(value, flat["planner.theta_min"], allowed.high))
            elif kind == "below_theta_mid":
                raw.append(_from_unit(value, allowed.low, flat["planner.theta_mid"]))
            elif kind == "bounded":
                raw.append(_from_unit(value, allowed.low, allowed.high))
            elif kind == "lower":
                raw.append(_softplus_inverse((value - allowed.low) / scale))
            elif kind == "upper":
                raw.append(_softplus_inverse((allowed.high - value) / scale))
            else:
                raw.append(value / scale)
        return np.asarray(raw, dtype=np.float64)


@dataclasses.dataclass(frozen=True)
class OptimiserSettings:
    """Hyperparameters of the optimiser (hashable)."""

    learning_rate: float = 0.05
    steps: int = 100
    warmup: int = 5
    max_grad_norm: float = 1.0
    max_consecutive_errors: int = 1000
    scenario_clip: float = 10.0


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
                    settings: OptimiserSettings):
    """The jitted step for P starts: (raw (P, D), optimiser state, base Params, batch) → (raw, state, loss (P,),
    gradient norm (P,), finite (P,)). Cached on its static settings, so repeated :func:`tune` calls reuse it.

    The gradient is the mean of the per-scenario gradients, each clipped to ``scenario_clip`` times their median
    norm (0: plain mean). Pathwise gradients of a closed loop are heavy-tailed: on 1,024 random roads the largest
    per-scenario norm was about 6,000 times the median, the 99th percentile 130 times, and the plain mean of a
    minibatch of 256 had the safety margin's sign right in 84 % of 200 draws, the clipped mean (×10) in all of
    them."""
    optimizer = make_optimizer(settings)

    def scenario_loss(raw, base, scenario):
        params = reparam.to_params(raw, base)
        return relaxed_objective(jax.tree_util.tree_map(lambda x: x[None], scenario), params, config, objective,
                                 truncation=truncation)

    def value_and_robust_grad(raw, base, batch):
        values, grads = jax.vmap(jax.value_and_grad(scenario_loss), in_axes=(None, None, 0))(raw, base, batch)
        if settings.scenario_clip > 0.0:
            norms = jnp.sqrt(jnp.sum(grads * grads, axis=1))
            limit = settings.scenario_clip * jnp.median(norms)
            grads = grads * jnp.minimum(1.0, limit / jnp.maximum(norms, 1e-30))[:, None]
        return jnp.mean(values), jnp.mean(grads, axis=0)

    def step(raw, state, base, batch):
        value, grads = jax.vmap(value_and_robust_grad, in_axes=(0, None, None))(raw, base, batch)
        updates, state = jax.vmap(optimizer.update)(grads, state, raw)
        finite = jnp.isfinite(value) & jnp.all(jnp.isfinite(grads), axis=1)
        return optax.apply_updates(raw, updates), state, value, jnp.sqrt(jnp.sum(grads * grads, axis=1)), finite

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
         config: SimConfig | None = None, objective="safety", mode: str = "relaxed", steps: int = 30,
         batch_size: int = 256, learning_rate: float = 0.05, warmup: int = 5, max_grad_norm: float = 1.0,
         truncation: int = 0, starts: int = 1, start_spread: float = 0.3, init=None, eval_every: int = 3,
         scenario_clip: float = 10.0, seed: int = 0, progress: bool = True) -> TuneResult:
    """Tune ``names`` (default: :data:`DEFAULT_NAMES` of ``config.method``) from ``params`` (default ``Params()``).

    Args:
        train, heldout: batched scenarios; minibatches of ``batch_size`` are drawn from ``train`` without
            replacement within each pass, the hard planner is judged on all of ``heldout``.
        config: the simulation (horizon, method, …); the gradient uses ``planner_mode=mode`` ("relaxed" or
            "straight_through"), the judging the hard planner.
        objective: "safety", "reward" or an :class:`~jaxavoid.experiments.objectives.Objective`.
        steps, learning_rate, warmup, max_grad_norm: the optimiser (module docstring).
        scenario_clip: per-scenario gradients are clipped to this many times their median norm (0: off).
        truncation: K > 0 cuts the gradient every K steps of the rollout (truncated BPTT), 0 keeps all of it.
        starts, start_spread, init: P parallel starts; ``init`` a list of Params overrides both.
        eval_every: held-out evaluations every this many steps (and after the last one).
        seed: the minibatch order and the perturbed starts.
        progress: a tqdm bar with the step, the loss and the best held-out score.
    """
    started = time.perf_counter()
    config = SimConfig() if config is None else config
    params = Params() if params is None else params
    objective = as_objective(objective)
    check_choice("mode", mode, TUNED_MODES)
    names = check_names(DEFAULT_NAMES[config.method] if names is None else names, config.method)
    for label, value, low in (("steps", steps, 1), ("batch_size", batch_size, 1), ("truncation", truncation, 0),
                              ("starts", starts, 1), ("eval_every", eval_every, 1), ("warmup", warmup, 0),
                              ("seed", seed, 0)):
        check_int(label, value, low)
    check_float("learning_rate", learning_rate, POSITIVE)
    check_float("max_grad_norm", max_grad_norm, POSITIVE)
    check_float("start_spread", start_spread, POSITIVE)
    check_float("scenario_clip", scenario_clip, NON_NEGATIVE)
    if param_batch_size(params) is not None:
        raise ValidationError("tune starts from one parameter set (scalar leaves); use init=[...] for several")
    train_count = validate_scenario(train, config, batched=True)
    validate_scenario(heldout, config, batched=True)
    if batch_size > train_count:
        raise ValidationError(f"batch_size must be <= the number of training scenarios ({train_count}), "
                              f"got {batch_size}")
    rng = np.random.default_rng(seed)
    reparam = Reparametrisation.around(names, params)
    if init is not None:
        init = list(init)
        if not init or not all(isinstance(p, Params) for p in init):
            raise ValidationError("init must be a non-empty list of jaxavoid.Params")
        raw = np.stack([reparam.to_raw(p) for p in init])
        starts = len(init)
    else:
        base_raw = reparam.to_raw(params)
        raw = base_raw[None, :] + start_spread * rng.standard_normal((starts, len(names)))
        raw[0] = base_raw
    dtype = jnp.result_type(train.vehicle.x)
    raw = jnp.asarray(raw, dtype)
    base = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
    settings = OptimiserSettings(float(learning_rate), int(steps), int(warmup), float(max_grad_norm),
                                 scenario_clip=float(scenario_clip))
    step_fn, optimizer = make_train_step(reparam, config.replace(planner_mode=mode, record=False), objective,
                                         int(truncation), settings)
    devices = jax.devices()
    raw, state, base = place_replicated((raw, jax.vmap(optimizer.init)(raw), base), devices)
    schedule_values = _schedule_values(settings)
    to_params = jax.jit(jax.vmap(reparam.to_params, in_axes=(0, None)))

    def judge(raw_now):
        stacked = to_params(raw_now, base)
        scores, _ = hard_scores(heldout, stacked, config, objective)
        return scores.mean(axis=1), stacked

    history = []
    scores, stacked = judge(raw)
    initial_scores = scores.copy()
    best = (float(scores.min()), 0, int(scores.argmin()), _host_params(stacked, int(scores.argmin())))
    _record(history, 0, stacked, names, np.full(starts, np.nan), np.full(starts, np.nan), np.zeros(starts, bool),
            math.nan, scores)
    order, cursor = rng.permutation(train_count), 0
    bar = _progress_bar(steps, progress)
    skipped = 0
    try:
        for step in range(1, steps + 1):
            if cursor + batch_size > train_count:
                order, cursor = rng.permutation(train_count), 0
            batch = shard_batch(train[jnp.asarray(order[cursor:cursor + batch_size])], devices)
            cursor += batch_size
            raw, state, loss, grad_norm, finite = step_fn(raw, state, base, batch)
            loss, grad_norm, finite = np.asarray(loss), np.asarray(grad_norm), np.asarray(finite)
            skipped += int(np.sum(~finite))
            evaluated = step % eval_every == 0 or step == steps
            scores = np.full(starts, np.nan)
            stacked = to_params(raw, base)
            if evaluated:
                scores, stacked = judge(raw)
                if float(scores.min()) < best[0]:
                    index = int(scores.argmin())
                    best = (float(scores.min()), step, index, _host_params(stacked, index))
            _record(history, step, stacked, names, loss, grad_norm, ~finite, schedule_values[step - 1], scores)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{np.nanmin(loss):.4g}", heldout=f"{best[0]:.4g}", skipped=skipped)
    finally:
        if bar is not None:
            bar.close()
    final = to_params(raw, base)
    return TuneResult(params=best[3], score=best[0], step=best[1], start=best[2], initial_scores=initial_scores,
                      final_params=[_host_params(final, i) for i in range(starts)], history=history, names=names,
                      objective=objective, seconds=time.perf_counter() - started)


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


def _record(history, step, stacked, names, loss, grad_norm, skipped, learning_rate, scores):
    flat = stacked.flat()
    for start in range(len(loss)):
        row = {"step": step, "start": start, "loss": float(loss[start]), "grad_norm": float(grad_norm[start]),
               "skipped": bool(skipped[start]), "learning_rate": float(learning_rate),
               "heldout": float(scores[start])}
        row.update({name: float(np.asarray(flat[name])[start]) for name in names})
        history.append(row)


def _progress_bar(total, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="tune", unit="step", file=sys.stderr)


# ------------------------------------------------------------------------------------- report, figure, command

REPORT_METRICS = ("objective", "success", "collision", "timeout", "time_to_goal", "path_length", "min_clearance",
                  "steering_reversals", "maneuvers_without_threat", "rms_jerk", "max_lateral_deviation",
                  "episode_return")


def before_after(scenarios: Scenario, before: Params, after: Params, config: SimConfig, objective) -> list[dict]:
    """Hard metrics of two parameter sets on the same scenarios: for each metric of :data:`REPORT_METRICS`
    (``objective`` is the tuned objective's hard value) the mean and 95 % interval before and after, and the
    paired difference after − before with its interval (:func:`jaxavoid.stats.mean_interval`; NaN and inf,
    "did not happen" and "no obstacle", are left out, pairwise for the difference)."""
    objective = as_objective(objective)
    scores, metrics = hard_scores(scenarios, jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), before, after),
                                  config, objective)
    columns = {"objective": scores}
    columns.update({name: np.asarray(getattr(metrics, name), dtype=float) for name in REPORT_METRICS[1:]})
    rows = []
    for name in REPORT_METRICS:
        values = columns[name]
        difference = values[1] - values[0]
        row = {"metric": name}
        for label, sample in (("before", values[0]), ("after", values[1]), ("difference", difference)):
            n, mean, low, high = mean_interval(sample)
            row.update({f"{label}_n": n, f"{label}_mean": mean, f"{label}_low": low, f"{label}_high": high})
        rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    """The before/after rows as aligned text."""
    lines = [f"  {'metric':26s} {'before':>28s} {'after':>28s} {'after - before (paired)':>30s}"]

    def cell(row, label):
        mean, low, high = row[f"{label}_mean"], row[f"{label}_low"], row[f"{label}_high"]
        return f"{mean:.4g} [{low:.4g}, {high:.4g}]"

    for row in rows:
        lines.append(f"  {row['metric']:26s} {cell(row, 'before'):>28s} {cell(row, 'after'):>28s} "
                     f"{cell(row, 'difference'):>30s}")
    return "\n".join(lines)


def write_rows(rows: list[dict], path) -> None:
    """Rows of dicts (same keys) as CSV."""
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def learning_curves(result: TuneResult, path) -> None:
    """Training loss (relaxed, per start) and held-out hard score against the step, as a PNG (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frame = result.frame()
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    for start, rows in frame.groupby("start"):
        trained = rows[rows.step > 0]
        left.plot(trained.step, trained.loss, lw=0.8, label=f"start {start}")
        judged = rows[np.isfinite(rows.heldout)]
        right.plot(judged.step, judged.heldout, marker="o", ms=3, label=f"start {start}")
    right.axhline(float(result.initial_scores[0]), color="grey", ls="--", lw=0.8, label="start 0 before tuning")
    right.plot([result.step], [result.score], "k*", ms=10, label="best")
    left.set(xlabel="step", ylabel="relaxed loss (minibatch)", title=f"training ({result.objective.name})")
    right.set(xlabel="step", ylabel="hard objective (held-out mean)", title="hard planner, held-out scenarios")
    for axes in (left, right):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _name_list(text: str) -> tuple[str, ...]:
    names = tuple(part.strip() for part in text.split(",") if part.strip())
    try:
        return check_names(names, method="any")
    except ValidationError as error:
        if "needs method" in str(error) or "only read by" in str(error):  # checked against --method later
            return names
        raise argparse.ArgumentTypeError(str(error)) from None


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """The options of ``jaxavoid tune`` (and of ``sweeps/tune.py``)."""
    from jaxavoid.cli import MAX_SEED, integer_option

    parser.add_argument("--out", metavar="DIR", default="tune-out",
                        help="folder for tuned_params.json, learning_curves.png, before_after.csv and history.csv "
                             "(default: tune-out)")
    parser.add_argument("--train", metavar="N", type=integer_option(1), default=1024,
                        help="training scenarios, random_road(key(S), N) (default: 1024)")
    parser.add_argument("--validation", metavar="N", type=integer_option(1), default=1024,
                        help="scenarios that pick the best parameters, random_road(key(S + 1), N) (default: 1024)")
    parser.add_argument("--heldout", metavar="N", type=integer_option(2), default=1024,
                        help="held-out scenarios of the before/after table, random_road(key(S + 2), N), used for "
                             "nothing else (default: 1024)")
    parser.add_argument("--steps", metavar="N", type=integer_option(1), default=30,
                        help="optimisation steps (default: 30)")
    parser.add_argument("--batch", metavar="N", type=integer_option(1), default=256,
                        help="training scenarios per step, <= --train (default: 256)")
    parser.add_argument("--objective", choices=OBJECTIVE_NAMES, default="safety",
                        help="what to minimise: 'safety' (collisions, clearance, time, path, reversals) or 'reward' "
                             "(minus the paper's return) (default: safety)")
    parser.add_argument("--method", choices=("paper", "apf", "dwa"), default="paper",
                        help="planner to tune (default: paper)")
    parser.add_argument("--params", metavar="A,B,...", type=_name_list, default=None,
                        help="comma-separated dotted names to tune (default for the paper's method: "
                             f"{','.join(DEFAULT_NAMES['paper'])})")
    parser.add_argument("--starts", metavar="N", type=integer_option(1, 64), default=1,
                        help="parallel starts (start 0 the defaults), in [1, 64] (default: 1)")
    parser.add_argument("--learning-rate", metavar="LR", type=_positive_float, default=0.05,
                        help="peak Adam learning rate in raw (reparametrised) units (default: 0.05)")
    parser.add_argument("--eval-every", metavar="N", type=integer_option(1), default=3,
                        help="judge the hard planner on the validation scenarios every N steps (default: 3)")
    parser.add_argument("--mode", choices=TUNED_MODES, default="relaxed",
                        help="gradient through the relaxed rollout or straight-through (default: relaxed)")
    parser.add_argument("--truncation", metavar="K", type=integer_option(0), default=0,
                        help="truncated BPTT: cut the state's gradient every K steps, 0 = off (default: 0)")
    parser.add_argument("--horizon", metavar="H", type=integer_option(1), default=SimConfig().horizon,
                        help=f"steps per episode (default: {SimConfig().horizon})")
    parser.add_argument("--seed", metavar="S", type=integer_option(0, MAX_SEED - 2), default=0,
                        help="scenario keys S, S + 1, S + 2 and the minibatch order (default: 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jaxavoid tune``: train, pick by validation, report before/after on the held-out scenarios, write files."""
    from jaxavoid.cli import prepare_out
    from jaxavoid.model.scenarios import random_road

    if args.batch > args.train:
        parser.error(f"argument --batch: must be <= --train ({args.train}), got {args.batch}")
    names = DEFAULT_NAMES[args.method] if args.params is None else args.params
    try:
        names = check_names(names, args.method)
    except ValidationError as error:
        parser.error(f"argument --params: {error}")
    folder = prepare_out(parser, args.out)
    started = time.perf_counter()
    config = SimConfig(horizon=args.horizon, method=args.method)
    train = random_road(jax.random.key(args.seed), args.train)
    validation = random_road(jax.random.key(args.seed + 1), args.validation)
    heldout = random_road(jax.random.key(args.seed + 2), args.heldout)
    print(f"jaxavoid tune: {args.method} planner, objective {args.objective!r}, {len(names)} parameters "
          f"({', '.join(names)}); {args.train} training roads (key {args.seed}), {args.validation} validation "
          f"(key {args.seed + 1}), {args.heldout} held-out (key {args.seed + 2}); {args.steps} steps of "
          f"{args.batch}, {args.starts} start(s), {args.mode} gradient, horizon {args.horizon}")
    result = tune(train, validation, names=names, config=config, objective=args.objective, mode=args.mode,
                  steps=args.steps, batch_size=args.batch, learning_rate=args.learning_rate,
                  truncation=args.truncation, starts=args.starts, eval_every=args.eval_every, seed=args.seed,
                  progress=not args.quiet)
    before = Params()
    rows = before_after(heldout, before, result.params, config, args.objective)
    wall = time.perf_counter() - started

    print(f"\nbest by validation: step {result.step}, start {result.start}: hard objective "
          f"{result.score:.4f} (before: {result.initial_scores[0]:.4f})")
    print("  parameter                  before        tuned")
    for name in names:
        print(f"  {name:26s} {float(before.flat()[name]):10.5g} {float(result.params.flat()[name]):12.5g}")
    print(f"\nheld-out roads ({args.heldout}, key {args.seed + 2}), hard planner, mean [95% CI]:")
    print(format_table(rows))
    objective_row = rows[0]
    significant = objective_row["difference_high"] < 0.0
    print(f"\nobjective change after − before: {objective_row['difference_mean']:+.4f} "
          f"[{objective_row['difference_low']:+.4f}, {objective_row['difference_high']:+.4f}] (paired, 95%): "
          f"{'an improvement larger than its confidence interval' if significant else 'not a significant improvement'}")
    print(f"wall time {wall:.1f} s (tuning {result.seconds:.1f} s)")

    result.params.to_json(folder / "tuned_params.json")
    write_rows(rows, folder / "before_after.csv")
    write_rows(result.history, folder / "history.csv")
    learning_curves(result, folder / "learning_curves.png")
    print(f"wrote {folder / 'tuned_params.json'}, {folder / 'before_after.csv'}, {folder / 'history.csv'}, "
          f"{folder / 'learning_curves.png'}")
    return 0
