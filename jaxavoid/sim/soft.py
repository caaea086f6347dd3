"""The relaxed closed loop's reward, soft termination and surrogates (``SimConfig(planner_mode="relaxed")``).

The hard loop (``planner_mode="hard"``, the default) is the truth every evaluation is judged by; its decisions
(argmin over candidates, θ_min/θ_mid thresholds, collision and goal tests, termination) are piecewise constant in
the parameters, so their gradients are zero almost everywhere. The relaxed mode replaces each hard decision by a
smooth one whose width is a traced temperature of :class:`~jaxavoid.model.params.RelaxationParams`
(``params.relaxation``); as every temperature goes to 0 the relaxed loop tends to the hard one. The planners'
relaxed decisions live beside their hard ones in :mod:`jaxavoid.planners`; this module holds what the loop itself
relaxes.

**Reward and termination (eq 12–17).** With σ_c = ``clearance_softness`` and σ_g = ``goal_softness``, per step

    p_coll = σ(−c/σ_c),   p_risk = σ((m_c − c)/σ_c)        (c the clearance after the step, m_c eq 14's margin)
    p_goal = 1 − (1 − σ((r_g − ‖g − segment‖)/σ_g))·(1 − σ(−a/σ_g)·σ(a'/σ_g)·σ((h_f − lateral)/σ_g))

(the swept-segment goal test and the finish-line crossing a < 0 ≤ a'), and the soft reward
r̃ = r^g·p_goal + r^c·p_risk + (1 − p_goal)·(r^t + η·Δd + β·|Δ∠|·σ((|Δ∠| − threshold)/w)).

*Soft termination (decision).* The hard loop freezes a finished episode with ``where(active, new, old)``: the
select itself passes gradients, but the moment of the freeze is a step function of the parameters, so nothing
in the gradient says that avoiding a collision would have let the episode run on, or that reaching the goal one
step earlier saves the time terms. In relaxed mode the physical state is never frozen; instead a survival weight

    A_0 = 1,   A_{n+1} = A_n·(1 − p_goal,n)·(1 − p_coll,n)

multiplies every accumulated quantity (r̃, path length, time, …): a smooth "probability the episode is still
running". With hard indicators A_n is exactly the hard loop's ``active``, and the sums equal the hard masked sums
(the state that runs on after the end is weighted by 0). The hard metrics of a relaxed rollout stay frozen at
the first hard end; they describe the relaxed trajectory, not the hard planner. In straight-through mode the
forward pass is the hard rollout, so the state and the surrogates freeze at the hard end as usual.

**Surrogates** (:class:`SoftStats`, accumulated inside the scan, O(1) memory in the horizon): the soft return,
the expected collision and success, the expected time to goal with a failure counted as the whole horizon
T = H·Δt (Σ_n A_n·Δt + Σ_n A_n·p_coll,n·(H − n − 1)·Δt), the weighted path length, a soft minimum clearance
−σ_c·log Σ_n A_n·e^(−c_n/σ_c), and soft steering reversals ½·Σ_n A_n·|s_n − s_{n−1}| with
s = tanh(δ/deadband) (a sign change of δ outside the deadband counts ≈ 1, as in the hard metric).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import safe_norm, wrap_angle
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.reward import goal_angle, soft_goal
from jaxavoid.planners.base import CLEARANCE_CAP, TINY_WEIGHT


@pytree_dataclass
class SoftStats:
    """Smooth surrogates of one episode, accumulated in the scan (module docstring); scalars per episode.

    Attributes:
        alive: A_H, the survival weight after the last step (≈ timeout).
        episode_return: Σ A_n·r̃_n, the soft eq 12 return.
        collision: Σ A_n·p_coll,n, the expected collision.  success: Σ A_n·p_goal,n·(1 − p_coll,n).
        time: s, expected time to goal, a failure counted as the whole horizon.
        path_length: m, Σ A_n·‖p_{n+1} − p_n‖.
        clearance_logsumexp: log Σ_n A_n·e^(−c_n/σ_c); the soft minimum clearance is −σ_c times it.
        steering_reversals: ½·Σ A_n·|s_n − s_{n−1}|, s = tanh(δ/deadband).
        steer_side: s of the last step.  step: the step index n.
    """

    alive: Any
    episode_return: Any
    collision: Any
    success: Any
    time: Any
    path_length: Any
    clearance_logsumexp: Any
    steering_reversals: Any
    steer_side: Any
    step: Any


def initial_soft_stats(scenario) -> SoftStats:
    """Zero sums and A_0 = 1, in the scenario's float type."""
    dtype = jnp.result_type(scenario.vehicle.x)
    zero = jnp.zeros((), dtype)
    return SoftStats(alive=jnp.ones((), dtype), episode_return=zero, collision=zero, success=zero, time=zero,
                     path_length=zero, clearance_logsumexp=jnp.full((), -jnp.inf, dtype), steering_reversals=zero,
                     steer_side=zero, step=jnp.zeros((), jnp.int32))


def _smooth_abs(x, epsilon=1e-3):
    return jnp.sqrt(x * x + epsilon * epsilon) - epsilon


def soft_step(soft: SoftStats, prev_position, position, prev_heading, heading, new_steer, goal, goal_direction,
              clearance, params: Params, config: SimConfig, edge_clearance=None) -> SoftStats:
    """One step's update of :class:`SoftStats` (the soft eq 12–17 reward and termination, module docstring).
    ``clearance`` is the minimum surface distance after the step (+inf without obstacles)."""
    reward, relax = params.reward, params.relaxation
    dtype = soft.alive.dtype
    clearance = jnp.minimum(clearance, CLEARANCE_CAP)
    p_goal = soft_goal(prev_position, position, goal, goal_direction, reward, relax.goal_softness)
    p_collision = jax.nn.sigmoid(-clearance / relax.clearance_softness)
    p_risk = jax.nn.sigmoid((reward.collision_margin - clearance) / relax.clearance_softness)
    off_penalty = 0.0
    if edge_clearance is not None:  # leaving the road fails like a collision, and pays r_off_road
        p_off = jax.nn.sigmoid(-jnp.minimum(edge_clearance, CLEARANCE_CAP) / relax.clearance_softness)
        off_penalty = reward.r_off_road * p_off
        p_collision = 1.0 - (1.0 - p_collision) * (1.0 - p_off)
    distance_change = safe_norm(position - goal) - safe_norm(prev_position - goal)
    angle_change = jnp.abs(wrap_angle(goal_angle(position, heading, goal) - goal_angle(prev_position, prev_heading,
                                                                                         goal)))
    over_threshold = jax.nn.sigmoid((angle_change - reward.angle_threshold) / relax.threshold_width)
    running = reward.r_time + reward.eta * distance_change + reward.beta * angle_change * over_threshold
    step_reward = reward.r_goal * p_goal + reward.r_collision * p_risk + off_penalty + (1.0 - p_goal) * running
    alive = soft.alive
    remaining = (config.horizon - soft.step - 1).astype(dtype) * config.dt
    side = jnp.tanh(new_steer / jnp.maximum(config.reversal_deadband, 1e-6))
    reversal = jnp.where(soft.step > 0, 0.5 * _smooth_abs(side - soft.steer_side), 0.0)
    return SoftStats(
        alive=alive * (1.0 - p_goal) * (1.0 - p_collision),
        episode_return=soft.episode_return + alive * step_reward,
        collision=soft.collision + alive * p_collision,
        success=soft.success + alive * p_goal * (1.0 - p_collision),
        time=soft.time + alive * (config.dt + p_collision * remaining),
        path_length=soft.path_length + alive * safe_norm(position - prev_position),
        clearance_logsumexp=jnp.logaddexp(soft.clearance_logsumexp,
                                          jnp.log(jnp.maximum(alive, TINY_WEIGHT)) - clearance
                                          / relax.clearance_softness),
        steering_reversals=soft.steering_reversals + alive * reversal,
        steer_side=side, step=soft.step + 1,
    )
