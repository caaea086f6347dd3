"""Tuning objectives: one definition, two evaluations — smooth on the relaxed rollout (for gradients) and exact on
the hard rollout's :class:`~jaxavoid.sim.loop.Metrics` (for judging). Every objective is a *loss*: lower is better.

``"reward"`` — the paper's gradient-guided reward (eq 12–17): loss = −(episode return), hard Σ r_t against the
soft return Σ A_n·r̃_n of :mod:`jaxavoid.relaxed`.

``"safety"`` — safety and efficiency, with weights :class:`SafetyWeights` (w):

    J = w_c·collision + w_m·relu(m − min clearance) + w_t·T + w_p·path length + w_r·steering reversals

with m = ``clearance_margin``, T the time to goal (the whole horizon H·Δt when the goal is not reached), and the
relaxed surrogates in the same places: the expected collision Σ A_n·p_coll,n, σ_c·softplus((m − c̃)/σ_c) of the
soft minimum clearance c̃ = −σ_c·log Σ_n A_n e^(−c_n/σ_c), the expected time to goal, the survival-weighted path
length and the soft reversal count (definitions in :mod:`jaxavoid.relaxed`). A timeout costs w_t·H·Δt, a
collision w_c plus that. Leaving the road counts as a collision, in the hard loss (``off_road``) and in the relaxed
one (the soft failure probability of :mod:`jaxavoid.sim.soft` joins the edge's to the obstacles'). The defaults
make one collision cost as much as 20 s of driving and keep 0.5 m free.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.validation import NON_NEGATIVE, ValidationError, check_float, check_int
from jaxavoid.model.metrics import Metrics
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.scenarios import Scenario
from jaxavoid.sim.loop import Backprop, evaluate, rollout_unchecked
from jaxavoid.sim.soft import SoftStats

OBJECTIVE_NAMES = ("reward", "safety")


@dataclasses.dataclass(frozen=True)
class SafetyWeights:
    """Weights of the ``"safety"`` objective (hashable: a static argument of the tuning step).

    Attributes:
        collision: per collision (episode).  clearance: per metre of minimum clearance below ``clearance_margin``.
        clearance_margin: m.  time: per second to the goal.  path_length: per metre driven.
        reversals: per steering reversal.
    """

    collision: float = 1.0
    clearance: float = 1.0
    clearance_margin: float = 0.5
    time: float = 0.05
    path_length: float = 0.002
    reversals: float = 0.01

    def __post_init__(self):
        for field in dataclasses.fields(self):
            check_float(f"SafetyWeights.{field.name}", getattr(self, field.name), NON_NEGATIVE)


@dataclasses.dataclass(frozen=True)
class Objective:
    """A named objective: ``"reward"`` or ``"safety"`` (with its weights)."""

    name: str = "safety"
    weights: SafetyWeights = dataclasses.field(default_factory=SafetyWeights)

    def __post_init__(self):
        if self.name not in OBJECTIVE_NAMES:
            raise ValidationError(f"objective must be one of {list(OBJECTIVE_NAMES)}, got {self.name!r}")


def as_objective(objective) -> Objective:
    """An :class:`Objective` from itself or from its name."""
    return objective if isinstance(objective, Objective) else Objective(objective)


def differentiable_rollout(scenario: Scenario, params: Params, config: SimConfig, *, truncation: int = 0):
    """The closed loop of one scenario for gradients: ``config.planner_mode`` "relaxed" or "straight_through".

    :func:`jaxavoid.sim.loop.rollout_unchecked` with :class:`~jaxavoid.sim.loop.Backprop`: each step rematerialised,
    the hard statistics' gradients cut, and with ``truncation`` = K > 0 truncated BPTT every K steps. Returns
    (Metrics, SoftStats).
    """
    if config.planner_mode == "hard":
        raise ValidationError("differentiable_rollout needs config.planner_mode 'relaxed' or 'straight_through'")
    episode = rollout_unchecked(scenario, params, config, Backprop(truncation=truncation))
    return episode.metrics, episode.soft


def soft_loss(soft: SoftStats, params: Params, objective: Objective):
    """The relaxed objective of one episode (or a batch, elementwise) from its :class:`SoftStats`."""
    if objective.name == "reward":
        return -soft.episode_return
    w = objective.weights
    softness = params.relaxation.clearance_softness
    soft_min_clearance = -softness * soft.clearance_logsumexp
    shortfall = softness * jax.nn.softplus((w.clearance_margin - soft_min_clearance) / softness)
    return (w.collision * soft.collision + w.clearance * shortfall + w.time * soft.time
            + w.path_length * soft.path_length + w.reversals * soft.steering_reversals)


def hard_loss(metrics: Metrics, objective: Objective, config: SimConfig):
    """The same objective from hard metrics, per episode (any batch shape): what tuning is judged by."""
    if objective.name == "reward":
        return -metrics.episode_return
    w = objective.weights
    horizon_time = config.horizon * config.dt
    time = jnp.where(metrics.success, metrics.time_to_goal, horizon_time)
    shortfall = jnp.maximum(w.clearance_margin - jnp.minimum(metrics.min_clearance, 1e3), 0.0)
    failed = metrics.collision | metrics.off_road  # leaving the road counts like a collision
    return (w.collision * failed + w.clearance * shortfall + w.time * time
            + w.path_length * metrics.path_length + w.reversals * metrics.steering_reversals)


def relaxed_objective(scenarios: Scenario, params: Params, config: SimConfig, objective: Objective, *,
                      truncation: int = 0):
    """Mean relaxed loss over a batch of scenarios (leading axis S); traceable, differentiable in ``params``."""
    def one(scenario):
        _, soft = differentiable_rollout(scenario, params, config, truncation=truncation)
        return soft_loss(soft, params, objective)

    return jnp.mean(jax.vmap(one)(scenarios))


def hard_scores(scenarios: Scenario, params: Params, config: SimConfig, objective) -> tuple[np.ndarray, Metrics]:
    """The hard objective per scenario, (S,) or (P, S) for stacked parameters, on the host, and the metrics;
    ``config`` is forced to the hard planner (``evaluate`` validates everything first)."""
    objective = as_objective(objective)
    check_int("config.horizon", config.horizon, 1)
    hard = config.replace(planner_mode="hard", record=False)
    metrics = evaluate(scenarios, params, hard).metrics
    return np.asarray(hard_loss(metrics, objective, hard)), metrics
