"""``AvoidEnv``: the closed loop as a gymnax 1.x environment, one vehicle per environment.

Built on the loop's own step pieces (:func:`jaxavoid.sim.loop.sense` and :func:`jaxavoid.sim.loop.advance`): the
same sub-target (eq 3–6), bicycle model (eq 8–9, 11), obstacles (eq 10), road edges and reward (eq 12–17 with the
road penalty) as :func:`jaxavoid.sim.loop.step`; only the decision comes from the action
(:func:`jaxavoid.planners.policy.act`) instead of a planner (in the ``"free_direction"`` mode, the free-sector
planner's decision with the action's aim in place of eq 19–20's choice; in the ``"residual"`` mode, its decision
corrected by the action). The observation is
:func:`jaxavoid.planners.policy.observe` (D = 13 + 6·K), so a policy trained here is the ``"policy"`` planner of the
loop unchanged.

- ``reset_env`` draws one scenario of the bank (:class:`EnvParams`) uniformly and starts the loop's initial state;
  with a reset pool (:meth:`AvoidEnv.with_reset_pool`) it takes that row's initial state and observation from the
  pool instead of computing them.
- ``step_env`` returns ``(obs, state, reward, terminated, info)``: ``terminated`` is the loop's own end (goal,
  collision, and off the road under ``road_departure="terminate"``); gymnax's ``step`` adds ``truncated``
  (``time >= max_steps_in_episode``) and the auto-reset. ``info`` holds each reward term (``reward_goal``,
  ``reward_collision`` — eq 14 with the road penalty —, ``reward_time``, ``reward_distance``, ``reward_angle``) and
  the outcome flags ``reached``, ``collided``, ``off_road`` of this step.

Reward parameters live in ``EnvParams.params.reward``, a traced pytree: ``vmap`` over EnvParams trains several
reward settings in one call.

The state holds the *index* of its bank row, not the scenario: the scenario (3.6 kB for a random road with its
lane polylines) is read from the bank inside each step. Carried in the state, it was copied through every step of
a rollout and selected leaf by leaf at every auto-reset, which a prototype measured as costing more than the
step itself (the speed-up: docs/learning.md, ``python sweeps/rl_throughput.py``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from jaxavoid.core.validation import ValidationError
from jaxavoid.model.params import Params, SimConfig, validate_params
from jaxavoid.model.scenarios import Scenario, validate_scenario
from jaxavoid.model.scene_rules import scene_params
from jaxavoid.planners.policy import PolicyLayout, act, observe
from jaxavoid.sim.carry import LoopState, initial_carry
from jaxavoid.sim.loop import advance, context_of, sense

OBSERVATION_BOUND = 1e3  # the Box bound of the observation: every entry is scaled to O(1), none is unbounded


@struct.dataclass
class EnvState(environment.EnvState):
    """One environment's state: gymnax's ``time`` (steps of this episode), the loop's :class:`LoopState` and
    ``index``, the bank row being driven (int32 scalar; :meth:`AvoidEnv.scenario_of` reads it)."""

    loop: LoopState
    index: Any


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Traced environment parameters: ``params`` (:class:`~jaxavoid.model.params.Params`, one set: the reward's
    η, β, r_g, … among them), ``bank`` (a batch of S scenarios, leading axis S), ``max_steps_in_episode``, and
    ``reset_pool``: None, or (initial :class:`LoopState`, observation (S, D)) of every bank row, built by
    :meth:`AvoidEnv.with_reset_pool` from ``bank`` and ``params``: rebuild it after changing the bank or any
    parameter but the reward (neither the initial state nor the observation depends on the reward)."""

    params: Params = None
    bank: Scenario = None
    max_steps_in_episode: int = 400
    reset_pool: Any = None


class AvoidEnv(environment.Environment[EnvState, EnvParams]):
    """The closed loop as a gymnax environment (module docstring).

    Args:
        bank: the scenario bank, a batch of S scenarios (``random_road(key, S, road=True)``, ``paper_road(...)``,
            or both through :func:`jaxavoid.model.scenarios.concatenate_scenarios`); validated on the host.
        config: the loop's static :class:`~jaxavoid.model.params.SimConfig` (Δt, ``road_departure``; its horizon
            is the default truncation).
        layout: :class:`~jaxavoid.planners.policy.PolicyLayout`: the action mode and K.
        params: the default :class:`~jaxavoid.model.params.Params`.
    """

    def __init__(self, bank: Scenario, config: SimConfig | None = None, layout: PolicyLayout | None = None,
                 params: Params | None = None):
        super().__init__()
        self.config = SimConfig() if config is None else config
        self.layout = PolicyLayout() if layout is None else layout
        if not isinstance(self.layout, PolicyLayout):
            raise ValidationError(f"layout must be a PolicyLayout, got {type(self.layout).__name__}")
        self.bank_size = validate_scenario(bank, self.config, batched=True)
        params = Params() if params is None else params
        validate_params(params)
        self._default = EnvParams(params=params, bank=bank, max_steps_in_episode=self.config.horizon)

    @property
    def default_params(self) -> EnvParams:
        return self._default

    def with_reward(self, env_params: EnvParams, reward) -> EnvParams:
        """``env_params`` with another :class:`~jaxavoid.model.params.RewardParams` (traceable: vmap over it)."""
        return env_params.replace(params=dataclasses.replace(env_params.params, reward=reward))

    def reset_env(self, key, params: EnvParams):
        """A uniformly drawn scenario of the bank and the loop's initial state: (obs (D,), state)."""
        index = jax.random.randint(key, (), 0, jax.tree_util.tree_leaves(params.bank)[0].shape[0])
        if params.reset_pool is None:
            loop, obs = self._start(params.bank[index], params)
        else:
            loop, obs = jax.tree_util.tree_map(lambda leaf: leaf[index], params.reset_pool)
        return obs, EnvState(time=jnp.zeros((), jnp.int32), loop=loop, index=index)

    def with_reset_pool(self, params: EnvParams) -> EnvParams:
        """``params`` with the initial state and observation of every bank row precomputed (traceable): a reset then
        reads one row of the pool instead of computing an observation, which gymnax's auto-reset does at every step
        of every environment. The same states as without the pool, bit for bit; the observations to float32
        rounding (computed in another program)."""
        return params.replace(reset_pool=jax.vmap(lambda scenario: self._start(scenario, params))(params.bank))

    def _start(self, scenario: Scenario, params: EnvParams):
        """(the loop's initial state, its observation) for one scenario: a reset's, or one row of the pool."""
        loop = initial_carry(scenario).state
        return loop, self._observe(loop, scenario, params)

    def step_env(self, key, state: EnvState, action, params: EnvParams):
        """One step of the loop with the decision of ``action`` (A,): (obs, state, reward, terminated, info)."""
        del key  # the dynamics are deterministic
        scenario = self.scenario_of(state, params)
        sim = scene_params(params.params, scenario.limits, scenario.vehicle.speed)
        situation, s_dot, obstacles = sense(state.loop, scenario, sim, self.config)
        decision = act(action, situation, sim, self.layout, context_of(scenario), self.config)
        loop, seen = advance(state.loop, situation, s_dot, decision, obstacles, scenario, sim, self.config)
        new_state = EnvState(time=state.time + 1, loop=loop, index=state.index)
        terms = seen.reward
        info = {"reward_goal": terms.goal, "reward_collision": terms.collision, "reward_time": terms.time,
                "reward_distance": terms.distance, "reward_angle": terms.angle, "reached": seen.reached,
                "collided": seen.collided, "off_road": seen.off_road}
        return self._observe(loop, scenario, params), new_state, terms.total, loop.done, info

    def get_obs(self, state: EnvState, params: EnvParams = None, key=None):
        """:func:`jaxavoid.planners.policy.observe` at ``state`` (D,)."""
        params = self.default_params if params is None else params
        return self._observe(state.loop, self.scenario_of(state, params), params)

    def _observe(self, loop: LoopState, scenario: Scenario, params: EnvParams):
        sim = scene_params(params.params, scenario.limits, scenario.vehicle.speed)
        situation, _, _ = sense(loop, scenario, sim, self.config)
        return observe(situation, context_of(scenario), sim, self.layout)

    @staticmethod
    def scenario_of(state: EnvState, params: EnvParams) -> Scenario:
        """The scenario ``state`` drives: row ``state.index`` of the bank."""
        return params.bank[state.index]

    def is_terminated(self, state: EnvState, params: EnvParams):
        return state.loop.done

    @property
    def name(self) -> str:
        return "AvoidEnv"

    @property
    def num_actions(self) -> int:
        return self.layout.action_size

    def action_space(self, params: EnvParams | None = None):
        return spaces.Box(-1.0, 1.0, (self.layout.action_size,), jnp.float32)

    def observation_space(self, params: EnvParams | None = None):
        return spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, (self.layout.observation_size,), jnp.float32)

    def state_space(self, params: EnvParams | None = None) -> Any:
        raise NotImplementedError("AvoidEnv's state is the loop's pytree; it has no gymnax space")
