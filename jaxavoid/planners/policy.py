"""A learned policy as a planner (``SimConfig(method="policy")``): an MLP from a fixed-length observation to an action.

The same three functions serve the learning environment (:mod:`jaxavoid.rl.env`) and this planner, so a policy
trained there drives here unchanged:

- :func:`observe`, the observation (D,) = (13 + 6·K,) of one vehicle from its
  :class:`~jaxavoid.planners.base.Situation` and :class:`~jaxavoid.planners.base.Context`
  (layout in :func:`observation_names`), every entry scaled to O(1):

  - ego state in the path frame (5): signed lateral offset from the path / 3 m, sin and cos of the heading error
    against the nearest segment's tangent, v / v_max, δ / δ_max;
  - the sub-target P(s) relative to the car (6): its position in the car frame / 20 m, ρ / 20 m, sin and cos of
    φ_T − θ, φ̇_d / 2 rad/s clipped to ±1;
  - the K nearest sensed obstacles (6·K), nearest first by surface distance: position and velocity relative to the
    car in the car frame (/ 30 m, / 15 m/s), radius (m), valid (1.0, or 0.0 with the row zeroed);
  - the signed distances to the left and the right road edge minus r_v (2), clipped to [−1, 10] m, / 5 m
    (2.0 for an open area without edges).

- :func:`act`, the :class:`~jaxavoid.planners.base.Decision` of an action a ∈ [−1, 1]^A (clipped):

  - ``"direction"`` (A = 1): the paper's own decision, φ_s = φ_T + a·``direction_range``, which the tracking law
    (eq 6–7) follows exactly as it follows the free-sector planner's choice; a = 0 is the direct planner.
  - ``"free_direction"`` (A = 1): the learner's aim φ_T + a·``direction_range`` takes the place of eq 19–20's
    candidate choice in the free-sector planner, everything else of that planner kept
    (:func:`jaxavoid.planners.free_sectors.hard_decision` with ``choose``): the aim is moved to the nearest
    direction inside a free sector (eq 18's gaps, :func:`nearest_free_direction`),
    the car brakes when no sector is free, and on a road its rules keep their say (gap acceptance, car following
    and the closed-road caps hold the speed; squeezing's pass line steers past a parked car). The learner steers;
    it cannot aim into an obstacle's blocked interval nor outrun the road's caps, and waiting comes from the rules.
  - ``"control"`` (A = 2): the normalised command (a_1·a_max, a_2·Ω_max), clipped by eq 9; φ_s is reported as the
    heading θ.
  - ``"residual"`` (A = 2): the free-sector planner's command (eq 18–20 and the tracking law, with its road rules)
    corrected, (a_p + a_1·r·a_max, ω_p + a_2·r·Ω_max) with r = ``residual_scale``, clipped by eq 9; φ_s is the
    planner's. a = 0 is the paper's planner exactly, so learning starts from it: the paper's "correction" of the
    avoidance mapping (§1.3) read as a learned correction on top of the rule.

- :func:`mlp`, the network: tanh hidden layers, a linear output (the Gaussian policy's mean; the planner acts on
  the mean, clipped).

The network is plain JAX rather than flax or equinox on purpose: the planner layer has to run a trained policy with
no optional extra installed (``import jaxavoid`` loads no network library), and one definition of the forward pass
serves training and planning.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp

from jaxavoid.core.geometry import offset_from_segment, safe_atan2, wrap_angle
from jaxavoid.core.validation import Interval, ValidationError, check_choice, check_float, check_int
from jaxavoid.model.dynamics import Control, clip_control
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.road import side_edge_distances
from jaxavoid.planners import free_sectors
from jaxavoid.planners.base import Context, Decision, Planner, Situation, follow_direction

ACTION_MODES = ("direction", "free_direction", "control", "residual")
EGO_FEATURES = ("lateral_offset", "sin_heading_error", "cos_heading_error", "speed", "steer")
TARGET_FEATURES = ("target_x", "target_y", "rho", "sin_target_bearing", "cos_target_bearing", "target_rate")
OBSTACLE_FEATURES = ("x", "y", "vx", "vy", "radius", "valid")
EDGE_FEATURES = ("left_edge", "right_edge")
# Scales (why these: the lane is 3.5 m wide, ρ settles near 7 m, sensing reaches 30 m, speeds stay below 15 m/s)
LATERAL_SCALE, TARGET_SCALE, OBSTACLE_SCALE, VELOCITY_SCALE, RATE_SCALE, EDGE_SCALE = 3.0, 20.0, 30.0, 15.0, 2.0, 5.0
EDGE_CAP = 10.0  # m: an edge farther than this is as good as none; also the value for an open area
_RANGE = Interval(0.0, math.pi, low_open=True)
_SCALE = Interval(0.0, 2.0, low_open=True)


@dataclasses.dataclass(frozen=True)
class PolicyLayout:
    """What a policy's numbers mean (static: hashable, not traced).

    Attributes:
        action: ``"direction"``, ``"free_direction"``, ``"control"`` or ``"residual"`` (module docstring).
        obstacles: K, obstacle rows observed.  direction_range: rad, the aim's offset from φ_T at a = ±1
        (``"direction"`` and ``"free_direction"``).  residual_scale: r, the
        correction at a = ±1 as a share of a_max and Ω_max (``"residual"`` only).  hidden: the hidden layer widths.
    """

    action: str = "direction"
    obstacles: int = 6
    direction_range: float = 1.2
    hidden: tuple[int, ...] = (64, 64)
    residual_scale: float = 0.25

    def __post_init__(self):
        check_choice("policy.action", self.action, ACTION_MODES)
        check_int("policy.obstacles", self.obstacles, 1)
        check_float("policy.direction_range", self.direction_range, _RANGE, unit="rad")
        check_float("policy.residual_scale", self.residual_scale, _SCALE)
        object.__setattr__(self, "hidden", tuple(self.hidden))
        if not self.hidden:
            raise ValidationError("policy.hidden must name at least one hidden layer width")
        for width in self.hidden:
            check_int("policy.hidden width", width, 1)

    @property
    def observation_size(self) -> int:
        """D = 13 + 6·K."""
        return len(EGO_FEATURES) + len(TARGET_FEATURES) + len(OBSTACLE_FEATURES) * self.obstacles + len(EDGE_FEATURES)

    @property
    def action_size(self) -> int:
        """A: 1 for ``"direction"`` and ``"free_direction"``, 2 for ``"control"`` and ``"residual"``."""
        return 1 if self.action in ("direction", "free_direction") else 2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PolicyWeights:
    """A policy planner's parameter pytree (``Params.policy``): the actor's layers and, static, its layout.

    Attributes:
        kernels: tuple of (in, out) matrices, D → hidden… → A.  biases: tuple of (out,) vectors.
        layout: :class:`PolicyLayout` (pytree metadata: not traced, part of the compiled shape).
    """

    kernels: tuple
    biases: tuple
    layout: PolicyLayout = dataclasses.field(default_factory=PolicyLayout, metadata={"static": True})


def observation_names(layout: PolicyLayout) -> list[str]:
    """The name of every observation entry, in order (D names)."""
    obstacles = [f"obstacle{k}.{name}" for k in range(layout.obstacles) for name in OBSTACLE_FEATURES]
    return [*EGO_FEATURES, *TARGET_FEATURES, *obstacles, *EDGE_FEATURES]


def hidden_layers(kernels, biases, x):
    """x (..., D) through tanh layers h ← tanh(h·W + b), one per (W, b): the features (..., width of the last)."""
    lead = (None,) * (jnp.ndim(x) - 1)  # explicit broadcasting of the biases over a batch of observations
    for kernel, bias in zip(kernels, biases, strict=True):
        x = jnp.tanh(x @ kernel + bias[lead])
    return x


def linear(kernel, bias, x):
    """x (..., F) · W + b (..., out)."""
    return x @ kernel + bias[(None,) * (jnp.ndim(x) - 1)]


def mlp(kernels, biases, x):
    """The network: x (..., D) → tanh hidden layers → linear output (..., out)."""
    return linear(kernels[-1], biases[-1], hidden_layers(kernels[:-1], biases[:-1], x))


def path_frame(path, position, heading):
    """(signed lateral offset, heading error) of the vehicle against the nearest path segment: positive offset to
    the left of the path; the heading error θ − atan2(t) wrapped to [−π, π]."""
    start, vector = path.points[:-1], path.points[1:] - path.points[:-1]
    gx, gy = offset_from_segment(position[0] - start[:, 0], position[1] - start[:, 1], vector[:, 0], vector[:, 1])
    # One index, the first of exact ties (as road.first_nearest's mask), read by a gather: the mask's sums over
    # the segments were most of the observation's time (sweeps/rl_throughput.py --profile).
    nearest = jnp.argmin(gx * gx + gy * gy)
    tangent = path.tangent[nearest]
    lateral = tangent[0] * gy[nearest] - tangent[1] * gx[nearest]
    return lateral, wrap_angle(heading - safe_atan2(tangent[1], tangent[0]))


def _car_frame(vectors, heading):
    """Rows of world vectors (..., 2) in the car frame (x forward, y left)."""
    cos, sin = jnp.cos(heading), jnp.sin(heading)
    return jnp.stack([cos * vectors[..., 0] + sin * vectors[..., 1], -sin * vectors[..., 0] + cos * vectors[..., 1]],
                     axis=-1)


def _obstacle_rows(obstacles: Obstacles, state, params: Params, count: int):
    """(K, 6): the K nearest sensed obstacles (surface distance below the sensing range), nearest first."""
    position = jnp.stack([state.x, state.y])
    relative = obstacles.position - position[None, :]
    surface = jnp.sqrt(jnp.sum(relative * relative, axis=-1)) - obstacles.radius - params.vehicle.radius
    sensed = obstacles.valid & (surface < params.planner.sensing_range)
    own_velocity = state.speed * jnp.stack([jnp.cos(state.heading), jnp.sin(state.heading)])
    rows = jnp.concatenate([_car_frame(relative, state.heading) / OBSTACLE_SCALE,
                            _car_frame(obstacles.velocity - own_velocity[None, :], state.heading) / VELOCITY_SCALE,
                            obstacles.radius[:, None], jnp.ones_like(obstacles.radius)[:, None]], axis=-1)
    rows = jnp.where(sensed[:, None], rows, 0.0)
    count = min(count, obstacles.radius.shape[-1])
    _, order = jax.lax.top_k(-jnp.where(sensed, surface, jnp.inf), count)
    return rows[order]


def observe(situation: Situation, context: Context, params: Params, layout: PolicyLayout):
    """The observation (D,) of one vehicle (module docstring); K larger than the obstacle capacity N pads zeros."""
    state = situation.state
    position = jnp.stack([state.x, state.y])
    lateral, heading_error = path_frame(context.path, position, state.heading)
    ego = jnp.stack([lateral / LATERAL_SCALE, jnp.sin(heading_error), jnp.cos(heading_error),
                     state.speed / params.vehicle.max_speed, state.steer / params.vehicle.max_steer])
    bearing_error = situation.target_direction - state.heading
    target = _car_frame(situation.target - position, state.heading) / TARGET_SCALE
    target = jnp.concatenate([target, jnp.stack([situation.rho / TARGET_SCALE, jnp.sin(bearing_error),
                                                 jnp.cos(bearing_error),
                                                 jnp.clip(situation.target_rate / RATE_SCALE, -1.0, 1.0)])])
    rows = _obstacle_rows(situation.obstacles, state, params, layout.obstacles)
    padding = layout.obstacles - rows.shape[0]
    rows = jnp.pad(rows, ((0, padding), (0, 0))).reshape(-1)
    if context.edges is None:
        edges = jnp.full((2,), EDGE_CAP, position.dtype)
    else:
        edges = jnp.clip(side_edge_distances(context.edges, position) - params.vehicle.radius, -1.0, EDGE_CAP)
    return jnp.concatenate([ego, target, rows, edges / EDGE_SCALE]).astype(position.dtype)


def act(action, situation: Situation, params: Params, layout: PolicyLayout, context: Context,
        config: SimConfig) -> Decision:
    """The :class:`~jaxavoid.planners.base.Decision` of ``action`` (A,) (module docstring), clipped to [−1, 1].
    ``context`` and ``config`` serve the free-sector decision of the ``"free_direction"`` and ``"residual"``
    modes."""
    action = jnp.clip(action, -1.0, 1.0)
    always = jnp.ones((), bool)
    vehicle = params.vehicle
    if layout.action == "direction":
        direction = situation.target_direction + layout.direction_range * action[0]
        control = follow_direction(situation, direction, always, params)
    elif layout.action == "free_direction":
        aim = situation.target_direction + layout.direction_range * action[0]
        choose = functools.partial(nearest_free_direction, direction=aim, heading=situation.state.heading)
        return free_sectors.hard_decision(situation, params.planner, params, context, config, choose=choose)
    elif layout.action == "control":
        control = clip_control(Control(accel=action[0] * vehicle.max_accel,
                                       steer_rate=action[1] * vehicle.max_steer_rate), vehicle)
        direction = situation.state.heading
    else:
        rule = free_sectors.hard_decision(situation, params.planner, params, context, config)
        scale = layout.residual_scale
        control = clip_control(Control(accel=rule.control.accel + scale * action[0] * vehicle.max_accel,
                                       steer_rate=rule.control.steer_rate
                                       + scale * action[1] * vehicle.max_steer_rate), vehicle)
        return Decision(control=control, direction=rule.direction, has_candidate=rule.has_candidate,
                        deviates=rule.deviates)
    return Decision(control=control, direction=direction, has_candidate=always, deviates=~always)


def nearest_free_direction(sectors: free_sectors.SectorAnalysis, direction, heading):
    """The free direction nearest ``direction`` (world angle): its angle in the vehicle frame clipped into each free
    gap [θ_r, θ_l] (eq 18's gaps), the nearest of the clips (the leftmost of exact ties); the planner's own φ_s
    (its fallback) when no gap is free. A direction inside a free gap is kept (up to the wrap's rounding)."""
    wanted = wrap_angle(direction - heading)
    clipped = jnp.clip(wanted, sectors.gap_right, sectors.gap_left)
    distance = jnp.where(sectors.free, jnp.abs(clipped - wanted), jnp.inf)
    nearest = jnp.max(jnp.where(distance == jnp.min(distance), clipped, -jnp.inf))
    return jnp.where(jnp.any(sectors.free), wrap_angle(heading + nearest), sectors.direction)


def policy_action(weights: PolicyWeights, observation):
    """The deterministic action: the network's mean, clipped to [−1, 1]."""
    return jnp.clip(mlp(weights.kernels, weights.biases, observation), -1.0, 1.0)


def _own(params: Params) -> PolicyWeights:
    if not isinstance(params.policy, PolicyWeights):
        raise ValidationError('SimConfig(method="policy") needs trained weights in Params(policy=...): '
                              "jaxavoid.load_policy(FILE) gives them")
    return params.policy


def hard_decision(situation: Situation, own: Any, params: Params, context: Context, config: SimConfig) -> Decision:
    """The policy's decision; ``deviates`` compares it with the policy's own decision on the same situation with no
    obstacle in view (the protocol's definition), within ``config.avoid_tolerance`` (rad for the direction,
    a share of a_max and Ω_max for the control). In the ``"residual"`` mode it is the free-sector planner's own
    ``deviates``, or the correction's reaction to the obstacles (the corrections with and without them, beyond the
    same tolerance): with a = 0, the paper's definition exactly."""
    layout = own.layout
    action = policy_action(own, observe(situation, context, params, layout))
    decision = act(action, situation, params, layout, context, config)
    empty = dataclasses.replace(situation.obstacles, valid=jnp.zeros_like(situation.obstacles.valid))
    free_situation = dataclasses.replace(situation, obstacles=empty)
    free_action = policy_action(own, observe(free_situation, context, params, layout))
    if layout.action == "residual":
        reacts = jnp.any(layout.residual_scale * jnp.abs(action - free_action) > config.avoid_tolerance)
        return dataclasses.replace(decision, deviates=decision.deviates | reacts)
    free = act(free_action, free_situation, params, layout, context, config)
    if layout.action in ("direction", "free_direction"):
        deviates = jnp.abs(wrap_angle(decision.direction - free.direction)) > config.avoid_tolerance
    else:
        vehicle = params.vehicle
        deviates = ((jnp.abs(decision.control.accel - free.control.accel) > config.avoid_tolerance * vehicle.max_accel)
                    | (jnp.abs(decision.control.steer_rate - free.control.steer_rate)
                       > config.avoid_tolerance * vehicle.max_steer_rate))
    return dataclasses.replace(decision, deviates=deviates)


PLANNER = Planner(name="policy", description="learned policy (PPO)", parameters=_own, hard=hard_decision,
                  learned=True)
