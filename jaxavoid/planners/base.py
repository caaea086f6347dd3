"""The planner protocol: what every planner receives, what it returns, and how its modes combine.

A planner is a :class:`Planner`: a name, the parameter pytree it owns (``parameters(params)``, today one group of
:class:`~jaxavoid.model.params.Params`; a learned policy's weights are just another pytree), a *hard* decision and,
when the hard one is not smooth, a *relaxed* decision. Both decisions have one signature,

    decision(situation: Situation, own, params: Params, context: Context, config: SimConfig) -> Decision

for one vehicle (the loop vmaps). ``situation`` is what the vehicle sees at this step, ``own`` the planner's own
parameters, ``params`` the shared ones (vehicle, tracking), ``context`` the scenario's static context (the path;
road edges and per-scene limits join it without changing any signature), ``config`` the static configuration.

The three modes of ``SimConfig.planner_mode`` are one function, :func:`decide`: ``"hard"`` the hard decision,
``"relaxed"`` the relaxed one, ``"straight_through"`` the generic combinator :func:`straight_through` of both:
every value of the hard decision in the forward pass, the relaxed decision's gradient in the backward pass,

    x_st = x_hard + x_soft − stop_gradient(x_soft).

A planner without a relaxed decision (smooth already, or nothing to relax) plans the same in every mode.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import wrap_angle
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.dynamics import Control, VehicleState, clip_control, low_level_control
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.path import Path, tracking_law
from jaxavoid.model.road import RoadEdges

# Clearances are capped here (m) before entering a sigmoid or an exponential: +inf means "no obstacle", and an
# inf inside exp/sigmoid would give 0·inf = NaN in the backward pass.
CLEARANCE_CAP = 1e3
# Factors are floored here before a logarithm, so that a zero factor gives a finite, negligible term whose gradient
# is zero.
TINY_WEIGHT = 1e-30


@pytree_dataclass
class Situation:
    """What one vehicle sees at one step (all world frame; scalars unless a shape is given).

    Attributes:
        state: the vehicle's :class:`~jaxavoid.model.dynamics.VehicleState`.
        obstacles: the obstacles now, N rows (padding rows have ``valid`` False).
        target: (2,) the sub-target P(s).  rho: ρ, its distance.  target_direction: φ_T = φ_d, its bearing.
        target_rate: φ̇_d (eq 6).  previous_direction: φ_{s−1}, the previous step's chosen direction.
    """

    state: VehicleState
    obstacles: Obstacles
    target: Any
    rho: Any
    target_direction: Any
    target_rate: Any
    previous_direction: Any


@pytree_dataclass
class Context:
    """The scenario's static context for planning: what does not change during an episode.

    Attributes:
        path: the global :class:`~jaxavoid.model.path.Path`.
        edges: the road's :class:`~jaxavoid.model.road.RoadEdges`, or None in an open area.
    """

    path: Path
    edges: RoadEdges | None = None


@pytree_dataclass
class Decision:
    """One decision of one vehicle, the same type for every planner and mode.

    Attributes:
        control: the clipped :class:`~jaxavoid.model.dynamics.Control` (a, ω) to apply now.
        direction: φ_s, the chosen world direction (reported, and φ_{s−1} of the next step).
        has_candidate: bool, some free direction exists (False: the planner brakes).
        deviates: bool, the command differs from the one the same planner would give with no obstacle in view.
            A command is *avoiding* when it brakes for want of a free direction or deviates: the reaction time and
            the manoeuvre counts rest on this, one definition for every planner.
        diagnostics: the planner's own pytree of intermediate results (None when it keeps none).
    """

    control: Control
    direction: Any
    has_candidate: Any
    deviates: Any
    diagnostics: Any = None


DecisionFunction = Callable[[Situation, Any, Params, Context, SimConfig], Decision]


@dataclasses.dataclass(frozen=True)
class Planner:
    """A planner: its name (``SimConfig.method``), a one-line description, the parameter pytree it owns, its hard
    decision and, when that is not smooth, its relaxed one (None: the hard decision serves every mode)."""

    name: str
    description: str
    parameters: Callable[[Params], Any]
    hard: DecisionFunction
    relaxed: DecisionFunction | None = None
    learned: bool = False  # its parameters are trained weights (Params.policy), not defaults of Params


def follow_direction(situation: Situation, direction, has_candidate, params: Params, *, speed_weight=None,
                     speed_limit=None) -> Control:
    """The tracking law toward ``direction`` (eq 6–7: V_ref = 0 without a candidate), V_ref times ``speed_weight``
    when given (the relaxed planners' soft "has a candidate") and at most ``speed_limit`` when given, the low-level
    mapping to (a, ω) and eq 9's bounds."""
    vehicle, tracking, state = params.vehicle, params.tracking, situation.state
    v_ref, omega_ref = tracking_law(direction, state.heading, situation.rho, situation.target_rate, has_candidate,
                                    tracking, vehicle.max_speed)
    if speed_weight is not None:
        v_ref = v_ref * speed_weight
    if speed_limit is not None:
        v_ref = jnp.minimum(v_ref, speed_limit)
    return clip_control(low_level_control(state, v_ref, omega_ref, vehicle, tracking), vehicle)


def through(soft):
    """``soft − stop_gradient(soft)``: exactly 0 in the forward pass, the gradient of ``soft`` in the backward one.
    Added to a hard value it gives the straight-through estimator."""
    return soft - jax.lax.stop_gradient(soft)


def straight_through(hard: Decision, soft: Decision) -> Decision:
    """The hard decision's values with the soft decision's gradients: the control and the direction
    (the direction through the wrapped difference, so that the two never differ by 2π); the booleans and the
    diagnostics are the hard ones."""
    control = jax.tree_util.tree_map(lambda h, s: h + through(s), hard.control, soft.control)
    direction = hard.direction + through(wrap_angle(soft.direction - hard.direction))
    return dataclasses.replace(hard, control=control, direction=direction)


def decide(planner: Planner, situation: Situation, params: Params, context: Context, config: SimConfig) -> Decision:
    """``planner``'s decision in ``config.planner_mode`` (module docstring)."""
    own = planner.parameters(params)
    if config.planner_mode == "hard" or planner.relaxed is None:
        return planner.hard(situation, own, params, context, config)
    soft = planner.relaxed(situation, own, params, context, config)
    if config.planner_mode == "relaxed":
        return soft
    return straight_through(planner.hard(situation, own, params, context, config), soft)


def product(factors, axis=None):
    """Π of ``factors`` in [0, 1] along ``axis`` as exp(Σ log max(x, 10⁻³⁰)): the same value (a product with a
    zero factor comes out ≤ 10⁻³⁰), but XLA's CPU gradient of a product reduction (the all-but-one products) made
    value_and_grad of the relaxed loop about 35 % slower (measured on 256 roads: 2.27 s against 1.65 s)."""
    return jnp.exp(jnp.sum(jnp.log(jnp.maximum(factors, TINY_WEIGHT)), axis=axis))


def stopping_speed(room, decel):
    """√(2·b·room), the speed from which braking at b stops within ``room`` m; 0 when room ≤ 10⁻⁹ (√ has an
    infinite slope at 0: its gradient would be NaN there)."""
    positive = room > 1e-9
    return jnp.where(positive, jnp.sqrt(2.0 * decel * jnp.where(positive, room, 1.0)), 0.0)


def soft_argmin(cost, weight, temperature):
    """Soft argmin over K candidates of ``cost`` (K,) that exist with weights ``weight`` (K,) in [0, 1]:

        p_c ∝ exp(−(C_c + Λ·(1 − v_c))/τ),    Λ = max C − min C + 1

    A candidate of validity v pays Λ·(1 − v) in cost units: with v ∈ {0, 1} every missing candidate costs more
    than every existing one, so as τ → 0 this is the hard argmin among the existing candidates (exact ties
    share), and it is smooth in the costs and the weights. The textbook p_c ∝ v_c·exp(−C_c/τ) is not: a barely
    existing candidate (v = e⁻⁵) that is much cheaper (ΔC/τ = 40) wins it, and the relaxed vehicle drove into
    obstacles whose edge left the sub-target direction almost free (77 % collisions on 256 random roads). The
    pairwise form v_c·Π_{j≠c}(1 − v_j·σ((C_c − C_j)/τ)) also converges but is O(K²): it tripled the relaxed
    step's cost (measured). Returns p (K,).
    """
    penalty = jnp.max(cost) - jnp.min(cost) + 1.0
    return jax.nn.softmax(-(cost + penalty * (1.0 - weight)) / temperature)
