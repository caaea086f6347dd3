"""gymnax's reset and auto-reset contract, 4,096 environments under one compilation, GAE against a plain loop, PPO
vmapped over seeds and reward settings, resuming from a checkpoint, the policy file, the adapters and the CLI."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chisquare

pytest.importorskip("gymnax")
gymnasium = pytest.importorskip("gymnasium")

from jaxavoid import SimConfig, random_road  # noqa: E402
from jaxavoid.core.devices import map_rows  # noqa: E402
from jaxavoid.core.validation import ValidationError  # noqa: E402
from jaxavoid.planners.policy import PolicyLayout  # noqa: E402
from jaxavoid.rl import AvoidEnv, AvoidVectorEnv, legacy, load_policy, save_policy  # noqa: E402
from jaxavoid.rl.ppo import (  # noqa: E402
    PPOConfig,
    device_grid,
    epoch_orders,
    gae,
    policy_weights,
    reward_grid,
    train_grid,
)
from jaxavoid.rl.training import TrainingSpec, run_training  # noqa: E402
from jaxavoid.sim.carry import initial_carry  # noqa: E402

TINY = PPOConfig(num_envs=8, num_steps=16, total_timesteps=8 * 16 * 2, update_epochs=1, num_minibatches=2,
                 bank_size=8, horizon=60, layout=PolicyLayout(obstacles=2, hidden=(8,)))


@pytest.fixture(scope="module")
def env():
    return AvoidEnv(random_road(jax.random.key(5), 6, road=True), SimConfig(), PolicyLayout(obstacles=3))


def _equal_trees(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_reset_starts_a_bank_scenario(env):
    obs, state = env.reset(jax.random.PRNGKey(1))
    assert obs.shape == env.observation_space(env.default_params).shape == (13 + 18,)
    bank = env.default_params.bank
    drawn = env.scenario_of(state, env.default_params)
    rows = [i for i in range(env.bank_size)
            if np.array_equal(np.asarray(bank.path.points[i]), np.asarray(drawn.path.points))]
    assert rows == [int(state.index)]
    scenario = jax.tree_util.tree_map(lambda leaf: leaf[rows[0]], bank)
    _equal_trees(state.loop, initial_carry(scenario).state)
    assert int(state.time) == 0
    keys = jax.random.split(jax.random.PRNGKey(2), 64)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, env.default_params)
    assert len(set(np.asarray(states.index).tolist())) > 1  # draws differ


def test_truncation_auto_resets_as_gymnax_documents(env):
    """At ``max_steps_in_episode`` the step is truncated, not terminated; the state and observation returned are the
    reset drawn from the step key's second half, and ``final_observation`` is the observation of the step."""
    params = env.default_params.replace(max_steps_in_episode=3)
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    for index in range(3):
        key = jax.random.PRNGKey(10 + index)
        raw_obs, raw_state, _, raw_terminated, _ = env.step_env(jax.random.split(key)[0], state, jnp.zeros(1), params)
        obs, new_state, reward, terminated, truncated, info = env.step(key, state, jnp.zeros(1), params)
        assert not bool(raw_terminated) and not bool(terminated)
        assert bool(truncated) == (index == 2)
        # jitted env.step against eager step_env: the same numbers up to XLA's fusion (~1e-9)
        np.testing.assert_allclose(np.asarray(info["final_observation"]), np.asarray(raw_obs), atol=1e-6)
        state = new_state
    reset_obs, reset_state = env.reset_env(jax.random.split(jax.random.PRNGKey(12))[1], params)
    np.testing.assert_allclose(np.asarray(obs), np.asarray(reset_obs), atol=1e-6)
    _equal_trees(state, reset_state)  # the reset state itself is a gather: exact


def test_termination_at_the_goal_is_not_truncation(env):
    """A car 0.5 m before the goal, heading along the last segment, reaches it in one step: terminated, r_g paid,
    eq 15–16 off, and the next state is a fresh episode."""
    params = env.default_params
    _, state = env.reset(jax.random.PRNGKey(3), params)
    path = env.scenario_of(state, params).path
    position = path.goal - 0.5 * path.goal_direction
    vehicle = dataclasses.replace(state.loop.vehicle, x=position[0], y=position[1],
                                  heading=jnp.arctan2(path.goal_direction[1], path.goal_direction[0]))
    far = jnp.full_like(state.loop.obstacle_position, 1e4)
    state = state.replace(loop=dataclasses.replace(state.loop, vehicle=vehicle, obstacle_position=far,
                                                   subtarget_s=path.length))
    _, new_state, reward, terminated, truncated, info = env.step(jax.random.PRNGKey(4), state, jnp.zeros(1), params)
    assert bool(terminated) and not bool(truncated) and bool(info["reached"])
    assert float(info["reward_goal"]) == 15.0 and float(info["reward_time"]) == 0.0
    assert float(reward) == pytest.approx(15.0 + float(info["reward_angle"]) + float(info["reward_collision"]))
    assert int(new_state.time) == 0 and not bool(new_state.loop.done)


def test_4096_environments_compile_once(env):
    count = 4096
    params = env.default_params
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    obs, state = reset(jax.random.split(jax.random.PRNGKey(0), count), params)
    for index in range(3):
        key = jax.random.PRNGKey(index)
        actions = jax.random.uniform(key, (count, 1), minval=-1.0, maxval=1.0)
        obs, state, reward, terminated, truncated, info = step(jax.random.split(key, count), state, actions, params)
    assert step._cache_size() == 1 and reset._cache_size() == 1
    assert obs.shape == (count, env.layout.observation_size) and np.all(np.isfinite(np.asarray(obs)))
    assert np.all(np.isfinite(np.asarray(reward)))


def test_gae_matches_a_plain_loop():
    rng = np.random.default_rng(0)
    steps, envs, gamma, lam = 7, 3, 0.9, 0.8
    reward, value = rng.normal(size=(steps, envs)), rng.normal(size=(steps, envs))
    done = rng.random((steps, envs)) < 0.3
    last = rng.normal(size=envs)
    expected = np.zeros((steps, envs))
    running = np.zeros(envs)
    for t in reversed(range(steps)):
        following = last if t == steps - 1 else value[t + 1]
        delta = reward[t] + gamma * following * (1 - done[t]) - value[t]
        running = delta + gamma * lam * (1 - done[t]) * running
        expected[t] = running

    @dataclasses.dataclass
    class Rows:
        reward: np.ndarray
        value: np.ndarray
        done: np.ndarray

    jax.tree_util.register_dataclass(Rows, data_fields=["reward", "value", "done"], meta_fields=[])
    advantages, targets = gae(Rows(jnp.asarray(reward), jnp.asarray(value), jnp.asarray(done, jnp.float32)),
                              jnp.asarray(last), gamma, lam)
    np.testing.assert_allclose(np.asarray(advantages), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(targets), expected + value, rtol=1e-5, atol=1e-6)


def test_the_shared_critic_is_a_head_on_the_actors_hidden_layers():
    """shared_torso: the value is w_c·h + b_c on the actor's last hidden layer h (NumPy, float64), the value loss
    moves the actor's hidden layers but not its output layer; without it the critic is an MLP of its own, and the
    policy loss cannot reach it."""
    from jaxavoid.rl.ppo import _evaluate, init_network

    wide = dataclasses.replace(TINY.layout, hidden=(8, 5))
    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(1), (4, wide.observation_size)))
    for shared in (True, False):
        config = TINY.replace(layout=wide, shared_torso=shared)
        network = init_network(jax.random.PRNGKey(0), config)
        mean, value = _evaluate(network, jnp.asarray(obs, jnp.float32), config)
        (w0, w1, w2), (b0, b1, b2) = (tuple(np.asarray(x, np.float64) for x in part) for part in network["actor"])
        hidden = np.tanh(np.tanh(obs @ w0 + b0) @ w1 + b1)
        np.testing.assert_allclose(np.asarray(mean), hidden @ w2 + b2, rtol=1e-5, atol=1e-6)
        critic = [tuple(np.asarray(x, np.float64) for x in part) for part in network["critic"]]
        if shared:
            assert [k.shape for k in critic[0]] == [(5, 1)]
            expected = hidden @ critic[0][0] + critic[1][0]
        else:
            assert [k.shape for k in critic[0]] == [(wide.observation_size, 8), (8, 5), (5, 1)]
            (c0, c1, c2), (d0, d1, d2) = critic
            expected = np.tanh(np.tanh(obs @ c0 + d0) @ c1 + d1) @ c2 + d2
        np.testing.assert_allclose(np.asarray(value), expected[:, 0], rtol=1e-5, atol=1e-6)
        def summed(network, part, config=config):
            return jnp.sum(_evaluate(network, jnp.asarray(obs, jnp.float32), config)[part])

        value_grad = jax.grad(summed)(network, 1)
        hidden_moved = [float(np.abs(np.asarray(g)).max()) for g in value_grad["actor"][0][:-1]]
        assert (min(hidden_moved) > 0.0) == shared, hidden_moved
        assert float(np.abs(np.asarray(value_grad["actor"][0][-1])).max()) == 0.0
        policy_grad = jax.grad(summed)(network, 0)
        assert all(float(np.abs(np.asarray(g)).max()) == 0.0 for g in jax.tree_util.tree_leaves(policy_grad["critic"]))


def test_ppo_options_that_are_switches_refuse_other_values():
    for name in ("shared_torso", "anneal_lr"):
        with pytest.raises(ValidationError, match=f"ppo.{name} must be true or false"):
            PPOConfig(**{name: 1})


def test_every_epoch_shuffles_the_whole_batch_and_the_shuffles_differ():
    """Each epoch's order is a permutation of the batch (no sample dropped or repeated), the epochs' orders differ
    from each other and from the unshuffled order, the same key gives the same orders, and over many keys every
    sample is equally likely at the first position (a chi-squared bound, one-sided at p = 10⁻⁶)."""
    orders = np.asarray(epoch_orders(jax.random.PRNGKey(3), 4, 1000))
    assert orders.shape == (4, 1000) and orders.dtype == np.int32
    for order in orders:
        np.testing.assert_array_equal(np.sort(order), np.arange(1000))
    assert len({tuple(order) for order in orders}) == 4 and not (orders == np.arange(1000)).all(axis=1).any()
    np.testing.assert_array_equal(orders, np.asarray(epoch_orders(jax.random.PRNGKey(3), 4, 1000)))
    size, draws = 10, 20_000
    first = np.asarray(jax.vmap(lambda key: epoch_orders(key, 1, size)[0, 0])(
        jax.random.split(jax.random.PRNGKey(4), draws)))
    counts = np.bincount(first, minlength=size)
    assert chisquare(counts).statistic < 44.8, counts  # the 1 − 10⁻⁶ quantile of chi-squared with 9 degrees of freedom


def test_the_shuffle_draws_every_permutation_and_every_pair_equally_often():
    """Uniformity beyond one position, which a shuffle of too few rounds fails: over 24,000 keys each of the 24
    orders of 4 samples comes up equally often, and over 20,000 keys each of the 90 ordered pairs of samples at
    the first two positions of 10 does (chi-squared bounds at the one-sided 1 − 10⁻⁶ quantile). Sizes 1 and 2
    are the shuffle's edge cases: the one order, and both orders of two."""
    orders = np.asarray(jax.vmap(lambda key: epoch_orders(key, 1, 4)[0])(
        jax.random.split(jax.random.PRNGKey(5), 24_000)))
    codes = orders @ np.array([64, 16, 4, 1])
    counts = np.bincount(codes, minlength=256)[np.unique(codes)]
    assert counts.size == 24 and chisquare(counts).statistic < 70.5, counts  # 23 degrees of freedom
    firsts = np.asarray(jax.vmap(lambda key: epoch_orders(key, 1, 10)[0, :2])(
        jax.random.split(jax.random.PRNGKey(6), 20_000)))
    pairs = np.bincount(firsts[:, 0] * 10 + firsts[:, 1], minlength=100).reshape(10, 10)
    assert np.all(np.diag(pairs) == 0)
    assert chisquare(pairs[~np.eye(10, dtype=bool)]).statistic < 167.3, pairs  # 89 degrees of freedom
    np.testing.assert_array_equal(np.asarray(epoch_orders(jax.random.PRNGKey(7), 3, 1)), np.zeros((3, 1)))
    two = np.asarray(jax.vmap(lambda key: epoch_orders(key, 1, 2)[0, 0])(
        jax.random.split(jax.random.PRNGKey(8), 2_000)))
    assert 891 <= np.count_nonzero(two) <= 1109  # the two-sided 10⁻⁶ binomial interval


def test_ppo_trains_reward_settings_by_seeds_in_one_call():
    rewards = reward_grid([{}, {"eta": 0.0, "beta": 0.0}, {"eta": -4.0, "beta": -0.4}])
    runner, metrics = train_grid(TINY, [0, 1], rewards)
    assert metrics["success"].shape == (3, 2, TINY.num_updates)
    for name in ("value_loss", "entropy", "approx_kl", "episodes"):
        assert np.all(np.isfinite(np.asarray(metrics[name]))), name
    kernels = np.asarray(runner.network["actor"][0][0])
    assert kernels.shape == (3, 2, TINY.layout.observation_size, 8) and np.all(np.isfinite(kernels))
    assert not np.array_equal(kernels[0, 0], kernels[0, 1])  # seeds differ
    assert not np.array_equal(kernels[0, 0], kernels[1, 0])  # the reward setting changed what was learned


@pytest.mark.parametrize("share", ["one device", "every device"])
def test_the_device_grid_runs_every_setting_and_seed_once(share):
    """R = 3 settings × S = 1 seed over the devices (an odd count: one padded copy, dropped), against the sums by
    hand: run r·s's cumulative sum of (run + reward) over 4 steps, plus the shared offset."""
    devices = jax.devices()[:1] if share == "one device" else jax.devices()
    runs = jnp.arange(3.0).reshape(3, 1)
    rewards = jnp.asarray([10.0, 20.0, 30.0])

    def function(run, reward, shared):
        total, _ = jax.lax.scan(lambda carry, _: (carry + run + reward, None), 0.0, None, length=4)
        return total + shared

    out = jax.jit(lambda r, w, p: device_grid(function, r, w, p, devices))(runs, rewards, 0.5)
    np.testing.assert_array_equal(np.asarray(out), [[4 * 10.0 + 0.5], [4 * 21.0 + 0.5], [4 * 32.0 + 0.5]])
    # the rows are laid over the devices, each device holding its own share
    rows = map_rows(lambda rows, shared: rows * 2.0 + shared, jnp.arange(2.0 * len(devices)), 1.0, devices)
    np.testing.assert_array_equal(np.asarray(rows), np.arange(2.0 * len(devices)) * 2.0 + 1.0)
    assert rows.sharding.device_set == set(devices)


def _lowered(function):
    """How many programs JAX lowered to MLIR while ``function()`` ran."""
    durations = []

    def listen(event, duration, **_):
        if event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
            durations.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        function()
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    return len(durations)


def test_later_chunks_compile_nothing():
    """A warm process lowers the same programs (the initial state, the chunk) for three chunks as for one: a chunk's
    output, laid over the devices and fed back as it came out, would compile the next chunk again."""
    spec = TrainingSpec(ppo=TINY.replace(total_timesteps=8 * 16 * 3), seeds=2, rewards=(("guided", {}),), chunk=1)
    run_training(spec, None, progress=False, stop_after=1)  # warm: the bank, the environment, small eager programs
    three = _lowered(lambda: run_training(spec, None, progress=False))
    one = _lowered(lambda: run_training(spec, None, progress=False, stop_after=1))
    assert three == one


def test_a_run_resumes_from_its_checkpoint(tmp_path):
    spec = TrainingSpec(ppo=TINY.replace(total_timesteps=8 * 16 * 3), seeds=2, rewards=(("guided", {}),), chunk=1)
    whole = run_training(spec, tmp_path / "whole", progress=False)
    first = run_training(spec, tmp_path / "split", progress=False, stop_after=1)
    assert first.metrics["success"].shape[-1] == 1
    resumed = run_training(spec, tmp_path / "split", progress=False)
    for name, values in whole.metrics.items():
        np.testing.assert_array_equal(resumed.metrics[name], values, err_msg=name)
    _equal_trees(resumed.runner.network, whole.runner.network)
    other = dataclasses.replace(spec, seeds=3)
    with pytest.raises(ValidationError, match="another training run"):
        run_training(other, tmp_path / "split", progress=False)


def test_the_policy_file_round_trips(tmp_path):
    from jaxavoid.rl.ppo import init_network

    weights = policy_weights(init_network(jax.random.PRNGKey(0), TINY), TINY.layout)
    path = save_policy(weights, tmp_path / "policy.npz")
    loaded = load_policy(path)
    assert loaded.layout == weights.layout
    _equal_trees(loaded, weights)
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
    assert meta["layout"]["action"] == "direction" and len(meta["observation"]) == TINY.layout.observation_size
    (tmp_path / "junk.npz").write_bytes(b"not a policy")
    with pytest.raises(ValidationError, match="cannot read a policy"):
        load_policy(tmp_path / "junk.npz")
    np.savez(tmp_path / "wrong.npz", kernel0=np.zeros((3, 3)), bias0=np.zeros(3), kernel1=np.zeros((3, 1)),
             bias1=np.zeros(1), meta=np.array(json.dumps(meta)))
    with pytest.raises(ValidationError, match="layer 0 has shapes"):
        load_policy(tmp_path / "wrong.npz")
    arrays = {f"{kind}{i}": np.asarray(leaf) for kind, leaves in (("kernel", weights.kernels), ("bias", weights.biases))
              for i, leaf in enumerate(leaves)}
    for bad_layout in ({**meta["layout"], "colour": "red"}, {"action": "direction"}):
        np.savez(tmp_path / "layout.npz", **arrays, meta=np.array(json.dumps({**meta, "layout": bad_layout})))
        with pytest.raises(ValidationError, match="bad policy layout"):
            load_policy(tmp_path / "layout.npz")
    np.savez(tmp_path / "action.npz", **arrays,
             meta=np.array(json.dumps({**meta, "layout": {**meta["layout"], "action": "teleport"}})))
    with pytest.raises(ValidationError, match="policy.action"):
        load_policy(tmp_path / "action.npz")


def test_legacy_step_has_five_values(env):
    old = legacy(env)
    obs, state = old.reset(jax.random.PRNGKey(0))
    result = old.step(jax.random.PRNGKey(1), state, jnp.zeros(1))
    assert len(result) == 5
    _, _, _, done, info = result
    assert bool(done) == bool(info["terminated"] | info["truncated"]) and float(info["discount"]) == 1.0


def test_a_cleanrl_style_loop_runs_on_the_vector_env(env):
    """Reset, act from the observation with a linear policy, step, and read the same-step auto-reset."""
    vector = AvoidVectorEnv(env, 4, env.default_params.replace(max_steps_in_episode=5))
    assert vector.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    assert vector.action_space.shape == (4, 1) and vector.observation_space.shape == (4, 31)
    obs, _ = vector.reset(seed=0)
    weights = np.random.default_rng(0).normal(size=(31, 1)) * 0.1
    total, ended = np.zeros(4), 0
    for _ in range(12):
        actions = np.clip(obs @ weights, -1.0, 1.0)
        obs, rewards, terminations, truncations, infos = vector.step(actions)
        total += rewards
        finished = terminations | truncations
        ended += int(finished.sum())
        assert np.array_equal(infos["_final_obs"], finished)
        assert obs.shape == (4, 31) and np.all(np.isfinite(obs))
    assert ended >= 8  # every episode is truncated after 5 steps at the latest
    assert np.all(np.isfinite(total))


@pytest.mark.parametrize("name, action, timesteps", [("train_residual.toml", "residual", 4_194_304),
                                                     ("train_free_direction.toml", "free_direction", 4_194_304)])
def test_the_shipped_training_configs_parse_to_what_they_say(name, action, timesteps):
    """The configs under sweeps/ that docs/learning.md's runs name: the action and the length they were measured at,
    everything else the defaults."""
    from pathlib import Path

    from jaxavoid.rl.training import spec_from_toml

    spec = spec_from_toml(Path(__file__).resolve().parents[1] / "sweeps" / name)
    assert spec.ppo.layout.action == action and spec.ppo.total_timesteps == timesteps
    assert spec.ppo.num_envs == PPOConfig().num_envs and spec.seeds == TrainingSpec().seeds
