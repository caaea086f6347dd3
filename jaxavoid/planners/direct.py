"""The direct planner (``SimConfig(method="direct")``): drive at the sub-target and ignore the obstacles.

φ_s = φ_T, the bearing of the sub-target P(s), always; the tracking law (eq 6–7) follows it. It never brakes for
want of a free direction and never deviates, so it never avoids: the lower baseline of ``jaxavoid compare``, the
collisions that the obstacles cause when nobody plans around them. It owns no parameters and is its own relaxed
decision (smooth already).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxavoid.model.params import Params, SimConfig
from jaxavoid.planners.base import Context, Decision, Planner, Situation, follow_direction


def hard_decision(situation: Situation, own, params: Params, context: Context, config: SimConfig) -> Decision:
    """φ_s = φ_T, with a candidate always."""
    always = jnp.ones((), bool)
    control = follow_direction(situation, situation.target_direction, always, params)
    return Decision(control=control, direction=situation.target_direction, has_candidate=always, deviates=~always)


PLANNER = Planner(name="direct", description="direct (ignores obstacles)", parameters=lambda params: None,
                  hard=hard_decision)
