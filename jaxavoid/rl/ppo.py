"""PPO in JAX, PureJaxRL-style: ``train = make_train(config)``, ``train(key, reward)`` is the whole training, one
pure function to ``jit`` and ``vmap`` (over seeds and over reward parameter sets at once: :func:`train_grid`).

One update (Schulman et al., 2017): ``num_steps`` steps of ``num_envs`` environments (``AvoidEnv`` under ``vmap``,
auto-reset), generalised advantage estimation (GAE, Schulman et al., 2016),

    δ_t = r_t + γ·V(o_{t+1})·(1 − d_t) − V(o_t),    A_t = δ_t + γ·λ·(1 − d_t)·A_{t+1},

with d_t = terminated or truncated; a *truncated* step adds γ·V(final observation) to r_t, so the time limit is not
mistaken for an end of the task. Then ``update_epochs`` epochs over ``num_minibatches`` shuffled minibatches of the
clipped surrogate,

    L = −E[min(ρ_t·Â_t, clip(ρ_t, 1 − ε, 1 + ε)·Â_t)] + c_v·E[(V − (A + V_old))²] − c_e·H[π],

Â normalised per minibatch; optax adam with global-norm clipping and a linear learning-rate schedule. The policy
is a diagonal Gaussian whose mean is :func:`jaxavoid.planners.policy.mlp` (the planner acts on the mean) and whose
log standard deviation is a free vector. The critic is a linear head on the actor's last hidden layer
(``shared_torso``, the default), or a separate MLP of the same widths: sharing halves the learning phase's matrix
products, the compute-bound part of an update on a CPU (docs/learning.md).

Why not rejax: it installs with this JAX (0.1.3, through distrax and a nightly TensorFlow Probability) and its
``env_params`` are traced, but its ``train`` runs the whole training with no resumable state between chunks, and its
flax networks are not the planner's plain-JAX forward pass; this module is the ~300 lines that give both.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax

from jaxavoid.core.devices import device_list, map_rows, pad_to_devices
from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.core.validation import NON_NEGATIVE, POSITIVE, Interval, ValidationError, check_float, check_int
from jaxavoid.model.padding import scene_sizes
from jaxavoid.model.params import Params, RewardParams, SimConfig
from jaxavoid.planners.policy import PolicyLayout, PolicyWeights, hidden_layers, linear, mlp
from jaxavoid.rl.bank import DEFAULT_BANK, build_bank, parse_bank
from jaxavoid.rl.env import AvoidEnv

UNIT = Interval(0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static training configuration (hashable). Defaults: the ``jaxavoid train`` run.

    Attributes:
        num_envs, num_steps: environments and steps per update (batch num_envs·num_steps).
        total_timesteps: environment steps per run; updates = total_timesteps // (num_envs·num_steps).
        update_epochs, num_minibatches: passes over each batch and minibatches per pass.
        gamma, gae_lambda: γ and λ of GAE.  clip_eps: ε.  vf_coef, ent_coef: c_v, c_e.
        learning_rate, anneal_lr: adam's rate, decayed linearly to 0 when ``anneal_lr``.  max_grad_norm: global norm.
        shared_torso: the critic is a linear head on the actor's hidden layers (True) or an MLP of its own (False).
        reward_scale: rewards are multiplied by this before GAE (the guided return is O(100)).
        init_log_std: the policy's initial log σ.  layout: :class:`~jaxavoid.planners.policy.PolicyLayout`.
        bank: the training scenario bank, a tuple of sources (:mod:`jaxavoid.rl.bank`: ``"random[:N]"``,
            ``"paper[:KIND]"``, ``"suite:NAME:LEVEL[:COUNT]"``; a list is taken as a tuple), padded to one size and
            drawn row by row. Default ``("random",)``: ``random_road(key(bank_seed), bank_size, road=True)``.
        bank_size, bank_seed: the random roads' count (for ``"random"``) and key (every random source).
        horizon: steps before truncation (``SimConfig.horizon``).
    """

    num_envs: int = 256
    num_steps: int = 64
    # 10 × 2²²: 300–400 s of training for the default 2 seeds over both cores of a 2-core machine, inside the 15
    # minutes the defaults may take; a tenth of it stopped at 22.5 % held-out success, this reached 39–52 %
    total_timesteps: int = 41_943_040
    update_epochs: int = 4
    num_minibatches: int = 8
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    max_grad_norm: float = 0.5
    shared_torso: bool = True
    reward_scale: float = 0.1
    init_log_std: float = -1.0
    layout: PolicyLayout = dataclasses.field(default_factory=PolicyLayout)
    bank: tuple = DEFAULT_BANK
    bank_size: int = 2048
    bank_seed: int = 0
    horizon: int = 400

    def __post_init__(self):
        parse_bank(self.bank, "ppo.bank")
        object.__setattr__(self, "bank", tuple(self.bank))
        for name in ("num_envs", "num_steps", "update_epochs", "num_minibatches", "bank_size", "horizon"):
            check_int(f"ppo.{name}", getattr(self, name), 1)
        check_int("ppo.bank_seed", self.bank_seed, 0)
        check_int("ppo.total_timesteps", self.total_timesteps, self.num_envs * self.num_steps)
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValidationError(f"ppo.num_minibatches ({self.num_minibatches}) must divide num_envs·num_steps "
                                  f"({self.num_envs * self.num_steps})")
        for name in ("gamma", "gae_lambda"):
            check_float(f"ppo.{name}", getattr(self, name), UNIT)
        for name in ("clip_eps", "learning_rate", "max_grad_norm", "reward_scale"):
            check_float(f"ppo.{name}", getattr(self, name), POSITIVE)
        for name in ("vf_coef", "ent_coef"):
            check_float(f"ppo.{name}", getattr(self, name), NON_NEGATIVE)
        check_float("ppo.init_log_std", self.init_log_std, Interval(-5.0, 2.0))
        for name in ("anneal_lr", "shared_torso"):
            if not isinstance(getattr(self, name), bool):
                raise ValidationError(f"ppo.{name} must be true or false, got {getattr(self, name)!r}")
        if not isinstance(self.layout, PolicyLayout):
            raise ValidationError(f"ppo.layout must be a PolicyLayout, got {type(self.layout).__name__}")

    @property
    def num_updates(self) -> int:
        return self.total_timesteps // (self.num_envs * self.num_steps)

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    def replace(self, **changes) -> PPOConfig:
        return dataclasses.replace(self, **changes)


@pytree_dataclass
class Runner:
    """Everything one training run carries between updates (checkpointed as it is).

    Attributes:
        network: {"actor": (kernels, biases), "log_std": (A,), "critic": (kernels, biases)}.
        opt_state: optax state.  env_state: the E environments' states.  obs: (E, D).  returns: (E,) the running
        episode returns.  key: a raw uint32 PRNG key (2,).  update: int32, updates done.
    """

    network: Any
    opt_state: Any
    env_state: Any
    obs: Any
    returns: Any
    key: Any
    update: Any


def build_env(config: PPOConfig, params: Params | None = None) -> AvoidEnv:
    """The training environment on ``config.bank`` (:func:`jaxavoid.rl.bank.build_bank`; by default
    ``bank_size`` random roads with edges, key ``bank_seed``), its obstacle capacity the bank's."""
    bank, _ = build_bank(config.bank, config.bank_seed, config.bank_size)
    sim = SimConfig(horizon=config.horizon, obstacle_capacity=scene_sizes(bank)[1])
    return AvoidEnv(bank, sim, config.layout, params)


def _dense(key, fan_in, fan_out, scale):
    # Gaussian, not orthogonal (PureJaxRL's choice): the QR decomposition behind jax.nn.initializers.orthogonal,
    # batched under vmap over seeds and reward settings, did not finish in minutes on this CPU (jax 0.10.2)
    return scale * jax.random.normal(key, (fan_in, fan_out)) / math.sqrt(fan_in), jnp.zeros((fan_out,))


def _init_mlp(key, sizes, last_scale):
    """Gaussian weights of standard deviation gain/√fan_in (gain √2 for the tanh layers, ``last_scale`` for the
    output), zero biases."""
    keys = jax.random.split(key, len(sizes) - 1)
    scales = [math.sqrt(2.0)] * (len(sizes) - 2) + [last_scale]
    layers = [_dense(k, a, b, s) for k, a, b, s in zip(keys, sizes[:-1], sizes[1:], scales, strict=True)]
    return tuple(w for w, _ in layers), tuple(b for _, b in layers)


def init_network(key, config: PPOConfig):
    """The actor-critic: actor D → hidden → A (output scale 0.01: a ≈ 0 at first, the direct planner in the
    ``"direction"`` mode), log σ = ``init_log_std``; the critic a head hidden[−1] → 1 on the actor's hidden layers
    (``shared_torso``) or its own MLP D → hidden → 1."""
    layout = config.layout
    actor_key, critic_key = jax.random.split(key)
    sizes = (layout.observation_size, *layout.hidden)
    critic_sizes = (layout.hidden[-1], 1) if config.shared_torso else (*sizes, 1)
    return {"actor": _init_mlp(actor_key, (*sizes, layout.action_size), 0.01),
            "log_std": jnp.full((layout.action_size,), config.init_log_std, jnp.float32),
            "critic": _init_mlp(critic_key, critic_sizes, 1.0)}


def policy_weights(network, layout: PolicyLayout) -> PolicyWeights:
    """The planner's parameter pytree (``Params.policy``) of a network: the actor."""
    kernels, biases = network["actor"]
    return PolicyWeights(kernels=tuple(kernels), biases=tuple(biases), layout=layout)


def _log_prob(mean, log_std, action):
    """log N(action; mean, σ²) of the diagonal Gaussian, summed over the action axis."""
    log_std = jnp.broadcast_to(log_std, mean.shape)
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)


def _evaluate(network, obs, config: PPOConfig):
    """(the policy's mean (..., A), the value (...)) of observations (..., D)."""
    if not config.shared_torso:
        return mlp(*network["actor"], obs), mlp(*network["critic"], obs)[..., 0]
    kernels, biases = network["actor"]
    # the same operations as mlp, so that the planner's mean is the one trained here
    hidden = hidden_layers(kernels[:-1], biases[:-1], obs)
    return linear(kernels[-1], biases[-1], hidden), mlp(*network["critic"], hidden)[..., 0]


def _optimizer(config: PPOConfig):
    steps_per_update = config.update_epochs * config.num_minibatches
    if config.anneal_lr:
        rate = optax.linear_schedule(config.learning_rate, 0.0, config.num_updates * steps_per_update)
    else:
        rate = config.learning_rate
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(rate, eps=1e-5))


@pytree_dataclass
class Transition:
    """One step of E environments (leading axis E; a rollout stacks T of them)."""

    obs: Any
    action: Any
    log_prob: Any
    value: Any
    reward: Any
    done: Any
    outcome: Any


def _rollout(env: AvoidEnv, env_params, network, runner: Runner, config: PPOConfig):
    """``num_steps`` steps of the E environments under the current policy: (runner, Transition (T, E, …))."""
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def body(carry, _):
        env_state, obs, returns, key = carry
        key, action_key, step_key = jax.random.split(key, 3)
        mean, value = _evaluate(network, obs, config)
        std = jnp.broadcast_to(jnp.exp(network["log_std"]), mean.shape)
        action = mean + std * jax.random.normal(action_key, mean.shape)
        new_obs, env_state, reward, terminated, truncated, info = step(
            jax.random.split(step_key, config.num_envs), env_state, action, env_params)
        done = terminated | truncated
        # the time limit is not the task's end: bootstrap a truncated step from its final observation
        _, final_value = _evaluate(network, info["final_observation"], config)
        bootstrap = jnp.where(truncated & ~terminated, config.gamma * final_value, 0.0)
        returns = returns + reward
        outcome = {"done": done, "success": done & info["reached"] & ~info["collided"] & ~info["off_road"],
                   "collision": done & info["collided"], "off_road": done & info["off_road"] & ~info["collided"],
                   "timeout": truncated & ~terminated, "return": jnp.where(done, returns, 0.0)}
        returns = jnp.where(done, 0.0, returns)
        transition = Transition(obs=obs, action=action, log_prob=_log_prob(mean, network["log_std"], action),
                                value=value, reward=reward * config.reward_scale + bootstrap, done=done,
                                outcome=outcome)
        return (env_state, new_obs, returns, key), transition

    carry = (runner.env_state, runner.obs, runner.returns, runner.key)
    (env_state, obs, returns, key), transitions = jax.lax.scan(body, carry, None, length=config.num_steps)
    return dataclasses.replace(runner, env_state=env_state, obs=obs, returns=returns, key=key), transitions


def gae(transitions: Transition, last_value, gamma, lam):
    """Advantages and value targets (T, E) by the GAE recursion (module docstring), backwards in one scan."""
    def body(carry, transition):
        advantage, next_value = carry
        mask = 1.0 - transition.done
        delta = transition.reward + gamma * next_value * mask - transition.value
        advantage = delta + gamma * lam * mask * advantage
        return (advantage, transition.value), advantage

    _, advantages = jax.lax.scan(body, (jnp.zeros_like(last_value), last_value), transitions, reverse=True)
    return advantages, advantages + transitions.value


def _loss(network, batch, config: PPOConfig):
    """The clipped surrogate, value and entropy terms (module docstring) of one minibatch."""
    obs, action, old_log_prob, advantage, target = batch
    mean, value = _evaluate(network, obs, config)
    log_std = network["log_std"]
    ratio = jnp.exp(_log_prob(mean, log_std, action) - old_log_prob)
    advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
    surrogate = jnp.minimum(ratio * advantage, jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps)
                            * advantage)
    value_loss = 0.5 * jnp.mean((value - target) ** 2)
    entropy = jnp.sum(log_std + 0.5 * math.log(2.0 * math.pi * math.e))
    total = -surrogate.mean() + config.vf_coef * value_loss - config.ent_coef * entropy
    return total, {"value_loss": value_loss, "entropy": entropy, "approx_kl": jnp.mean((ratio - 1.0) - jnp.log(ratio))}


def epoch_orders(key, epochs: int, size: int):
    """Every epoch's shuffle of a batch of ``size`` samples, (epochs, size) int32, each row a permutation of
    0 … size − 1, by the swap-or-not shuffle (Hoang, Morris & Rogaway, 2012). Round r draws a pivot K_r and a
    random bit F_r(z) for every z in 0 … size − 1, and maps every position x to

        x' = K_r − x (mod size)  if F_r(max(x, x')) = 1,   else x.

    Positions x and K_r − x decide by the same bit, so they swap together and each round is a permutation. It runs
    6 passes of ⌈lg size⌉ rounds (84 at the default 16,384; the authors chart 8 and 10 passes for a cipher's
    strength against an adversary, which a minibatch shuffle does not face; the tests check uniformity, and 1 pass
    fails them). Pivots and bits come from JAX's PRNG, and every round is elementwise over the batch: 2.4–3.0 ms for
    four epochs on this CPU, where a batched argsort of random keys took 13 ms, and ``jax.random.permutation`` (two
    sorts per epoch) about half of PPO's learning phase (XLA's CPU sort is slow; measured in docs/learning.md)."""
    rounds = 6 * math.ceil(math.log2(size)) if size > 1 else 0
    pivot_key, bit_key = jax.random.split(key)
    pivots = jax.random.randint(pivot_key, (rounds, epochs, 1), 0, size, dtype=jnp.int32)
    bits = jax.random.bits(bit_key, (rounds, epochs, -(-size // 32)), jnp.uint32)  # F_r, 32 values a word

    def swap_or_not(position, round_draws):
        pivot, words = round_draws
        partner = pivot - position
        partner = jnp.where(partner < 0, partner + size, partner)
        deciding = jnp.maximum(position, partner)
        bit = jnp.take_along_axis(words, deciding >> 5, axis=-1) >> (deciding & 31).astype(jnp.uint32)
        return jnp.where((bit & 1) == 1, partner, position), None

    start = jnp.broadcast_to(jnp.arange(size, dtype=jnp.int32), (epochs, size))
    return jax.lax.scan(swap_or_not, start, (pivots, bits))[0]


def _learn(network, opt_state, batch, key, optimizer, config: PPOConfig):
    """``update_epochs`` epochs of shuffled minibatches; returns (network, opt_state, mean loss diagnostics)."""
    grad = jax.value_and_grad(_loss, has_aux=True)

    def minibatch_step(state, minibatch):
        network, opt_state = state
        (_, aux), grads = grad(network, minibatch, config)
        updates, opt_state = optimizer.update(grads, opt_state, network)
        return (optax.apply_updates(network, updates), opt_state), aux

    def epoch(state, order):
        shuffled = jax.tree_util.tree_map(
            lambda x: x[order].reshape((config.num_minibatches, -1, *x.shape[1:])), batch)
        return jax.lax.scan(minibatch_step, state, shuffled)

    orders = epoch_orders(key, config.update_epochs, config.batch_size)
    (network, opt_state), aux = jax.lax.scan(epoch, (network, opt_state), orders)
    return network, opt_state, jax.tree_util.tree_map(jnp.mean, aux)


def _update_metrics(transitions: Transition, aux, config: PPOConfig):
    """Per update: the outcome shares of the episodes that ended in it (NaN when none did), their mean return, and
    the learner's diagnostics."""
    outcome = transitions.outcome
    ended = jnp.sum(outcome["done"])
    share = {name: jnp.where(ended > 0, jnp.sum(outcome[name]) / jnp.maximum(ended, 1), jnp.nan)
             for name in ("success", "collision", "off_road", "timeout", "return")}
    return {**share, "episodes": ended, **aux}


def make_train(config: PPOConfig, env: AvoidEnv | None = None):
    """``train(key, reward=None, env_params=None) -> (Runner, metrics)``: the whole training
    (``config.num_updates`` updates) as one pure function; ``key`` a raw PRNG key (2,) uint32, ``reward`` a
    :class:`~jaxavoid.model.params.RewardParams` (traced: vmap over it) or None for the environment's own.
    Metrics have a leading axis U (updates). Pass ``env_params`` (``train.env.default_params``) as an argument of
    the jitted function: closed over, the scenario bank becomes a constant of the compiled program, and XLA's
    constant folding of a 2,048-road bank took minutes. Given so, each chunk's resets read a reset pool
    (:meth:`~jaxavoid.rl.env.AvoidEnv.with_reset_pool`) built once per chunk.

    The returned function also has ``train.init(key, reward) -> Runner``, ``train.update(runner, reward)`` (one
    update, and its metrics) and ``train.chunk(runner, reward, count)`` (``count`` updates, static), for a run that
    is split into chunks to show progress and save checkpoints; and ``train.env``, ``train.config``.
    """
    env = build_env(config) if env is None else env
    optimizer = _optimizer(config)

    def env_params_of(reward, env_params):
        base = env.default_params if env_params is None else env_params
        return base if reward is None else env.with_reward(base, reward)

    def init(key, reward=None, env_params=None) -> Runner:
        network_key, reset_key, key = jax.random.split(key, 3)
        network = init_network(network_key, config)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(reset_key, config.num_envs),
                                                                env_params_of(reward, env_params))
        return Runner(network=network, opt_state=optimizer.init(network), env_state=env_state, obs=obs,
                      returns=jnp.zeros((config.num_envs,)), key=key, update=jnp.zeros((), jnp.int32))

    def update(runner: Runner, reward=None, env_params=None):
        runner, transitions = _rollout(env, env_params_of(reward, env_params), runner.network, runner, config)
        _, last_value = _evaluate(runner.network, runner.obs, config)
        advantages, targets = gae(transitions, last_value, config.gamma, config.gae_lambda)
        flat = jax.tree_util.tree_map(lambda x: x.reshape((config.batch_size, *x.shape[2:])),
                                      (transitions.obs, transitions.action, transitions.log_prob, advantages,
                                       targets))
        key, learn_key = jax.random.split(runner.key)
        network, opt_state, aux = _learn(runner.network, runner.opt_state, flat, learn_key, optimizer, config)
        runner = dataclasses.replace(runner, network=network, opt_state=opt_state, key=key, update=runner.update + 1)
        return runner, _update_metrics(transitions, aux, config)

    def chunk(runner: Runner, reward=None, count: int = 1, env_params=None):
        # The reset pool depends on neither the reward nor the seed, so under their vmaps it is built once per chunk;
        # only from traced env_params: from the closed-over bank XLA would constant-fold it.
        pooled = None if env_params is None else env.with_reset_pool(env_params)
        return jax.lax.scan(lambda r, _: update(r, reward, pooled), runner, None, length=count)

    def train(key, reward=None, env_params=None):
        return chunk(init(key, reward, env_params), reward, config.num_updates, env_params)

    train.init, train.update, train.chunk, train.env, train.config = init, update, chunk, env, config
    return train


def reward_grid(settings) -> RewardParams:
    """Stack R reward settings (dicts of RewardParams fields, e.g. ``{"eta": 0.0, "beta": 0.0}``) into one
    RewardParams with leading axis R."""
    rewards = [dataclasses.replace(RewardParams(), **dict(setting)) for setting in settings]
    if not rewards:
        raise ValidationError("reward_grid needs at least one reward setting")
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack([jnp.asarray(x, jnp.float32) for x in leaves]),
                                  *rewards)


def grid(function, keys, rewards):
    """``function(key, reward, ...)`` vmapped over seeds (``keys`` (S, 2)) inside reward settings (``rewards``,
    leading axis R): results with leading axes (R, S)."""
    return jax.vmap(jax.vmap(function, in_axes=(0, None)), in_axes=(None, 0))(keys, rewards)


def device_grid(function, runs, rewards, shared, devices=None):
    """``function(run, reward, shared)`` for every reward setting r and seed s: ``runs`` with leading axes (R, S)
    (runners, or keys), ``rewards`` with leading axis R, ``shared`` the same for all (the environment's
    parameters). The R·S runs are vmapped and laid over ``devices`` (default: every device;
    :func:`jaxavoid.core.devices.map_rows`), padded to a multiple of their count with copies of the last run,
    which are dropped again; fewer runs than devices take one device each. Results have leading axes (R, S).
    Traceable.

    Each device vmaps its own share of the runs, so the last bits of a run can depend on how many runs share a
    device (XLA vectorises a batch of 1 and of 2 differently); a run on the same devices is the same run."""
    settings, seeds = jax.tree_util.tree_leaves(runs)[0].shape[:2]
    count = settings * seeds
    flat_runs = jax.tree_util.tree_map(lambda x: x.reshape((count, *x.shape[2:])), runs)
    flat_rewards = jax.tree_util.tree_map(lambda x: jnp.repeat(x, seeds, axis=0), rewards)
    devices = device_list(devices)[:count]  # a padded copy of the only run would take a core from it
    rows, _ = pad_to_devices((flat_runs, flat_rewards), count, devices)
    out = map_rows(lambda rows, shared: jax.vmap(function, in_axes=(0, 0, None))(*rows, shared), rows, shared,
                   devices)
    return jax.tree_util.tree_map(lambda x: x[:count].reshape((settings, seeds, *x.shape[1:])), out)


def train_grid(config: PPOConfig, seeds, rewards: RewardParams):
    """R reward settings × S seeds trained in one jitted, vmapped call over the devices (:func:`device_grid`):
    (Runner, metrics) with axes (R, S, …)."""
    train = make_train(config)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))
    settings = jax.tree_util.tree_leaves(rewards)[0].shape[0]
    run = jax.jit(lambda k, r, p: device_grid(train, jnp.broadcast_to(k, (settings, *k.shape)), r, p))
    return run(keys, rewards, train.env.default_params)
