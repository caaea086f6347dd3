"""Throughput of the learning environment and of PPO training, on this machine (issue 15's speed targets).

    python sweeps/rl_throughput.py           # 4,096 environments, road edges on; PPO at the train defaults
    python sweeps/rl_throughput.py --quick   # small sizes, a smoke run
    python sweeps/rl_throughput.py --profile # where one environment step goes, by function

1. ``AvoidEnv`` under ``vmap`` (gymnax's ``step``, auto-reset included, from the reset pool as in training), random
   actions in [−1, 1], road edges on: environment steps per second of a jitted ``lax.scan`` of ``--steps`` steps
   (compile time apart, median of ``--repeats`` runs), on one device, and split over every device (each device
   steps its share: ``env_*_devices_steps_per_s``). Target: 2 × 10⁶ steps/s at 4,096 environments.
2. PPO (:mod:`jaxavoid.rl.ppo`) at the ``jaxavoid train`` defaults: environment steps per second of whole updates
   (rollout, GAE, the epochs of minibatches), a jitted chunk of ``--updates`` updates: one seed on one device
   (``ppo_steps_per_s``), and the train defaults' seeds laid over the devices as ``jaxavoid train`` runs them
   (``ppo_train_defaults_steps_per_s``, all runs' steps). Target: 3 × 10⁵. The same seeds with the
   ``"free_direction"`` action (``ppo_free_direction_steps_per_s``), which runs a free-sector decision per step.
Prints a table and a last line with a JSON object of the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import statistics
import tempfile
import time

import jax
import jax.numpy as jnp
from throughput import attribute, kernel_stacks, kernel_times, print_profile, shares  # the sibling script

import jaxavoid
from jaxavoid.core.devices import map_rows
from jaxavoid.planners.policy import PolicyLayout
from jaxavoid.rl.env import AvoidEnv
from jaxavoid.rl.ppo import PPOConfig, make_train, reward_grid
from jaxavoid.rl.training import TrainingSpec, grid_steps


def env_rollout(envs: int, steps: int, action: str, devices: int = 1):
    """The jitted rollout that section 1 times: key -> (steps,) sums of reward and an observation entry, of
    ``envs`` environments × ``steps`` random-action steps; with ``devices`` > 1 the environments are split over
    the first ``devices`` devices (:func:`jaxavoid.core.devices.map_rows`), each stepping its own share from its
    own key (sums per device, (devices, steps))."""
    if devices > 1:
        if envs % devices:
            raise SystemExit(f"--envs ({envs}) must be a multiple of the device count ({devices})")
        local = env_rollout(envs // devices, steps, action)
        chosen = jax.devices()[:devices]
        return jax.jit(lambda key: map_rows(lambda keys, _: local(keys[0])[None], jax.random.split(key, devices),
                                            None, chosen))
    env = AvoidEnv(jaxavoid.random_road(jax.random.key(0), 1024, road=True), layout=PolicyLayout(action=action))
    params = jax.jit(env.with_reset_pool)(env.default_params)  # as PPO steps it: resets read the pool
    size = env.layout.action_size

    @jax.jit
    def run(key):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, envs), params)

        def body(state, key):
            action_key, step_key = jax.random.split(key)
            actions = jax.random.uniform(action_key, (envs, size), minval=-1.0, maxval=1.0)
            obs, state, reward, terminated, truncated, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(step_key, envs), state, actions, params)
            return state, jnp.sum(reward) + jnp.sum(obs[:, 0])

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    return run


def env_throughput(envs: int, steps: int, repeats: int, action: str, devices: int = 1) -> tuple[float, float]:
    """(compile s, steps/s) of ``envs`` environments × ``steps`` random-action steps (on ``devices`` devices)."""
    run = env_rollout(envs, steps, action, devices)
    start = time.perf_counter()
    jax.block_until_ready(run(jax.random.PRNGKey(0)))
    compile_s = time.perf_counter() - start
    times = []
    for repeat in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(jax.random.PRNGKey(repeat + 1)))
        times.append(time.perf_counter() - start)
    return compile_s, envs * steps / statistics.median(times)


def profile_env(envs: int, steps: int, action: str = "direction"):
    """Where one environment step goes: XLA's trace of the kernels of :func:`env_rollout` (one run after compiling),
    attributed to the jaxavoid functions of each kernel as ``throughput.py --profile`` does
    (:func:`throughput.kernel_stacks`). Returns (own, inclusive) rows of (function, µs per step, share)."""
    run = env_rollout(envs, steps, action)
    key = jax.random.PRNGKey(1)
    jax.block_until_ready(run(key))
    with tempfile.TemporaryDirectory() as directory:
        with jax.profiler.trace(directory):
            jax.block_until_ready(run(key))
        trace = glob.glob(os.path.join(directory, "**", "*.trace.json.gz"), recursive=True)
        if not trace:
            raise RuntimeError(f"no profile was written under {directory}")
        kernel_seconds = kernel_times(trace[0])
    own, inclusive = attribute(kernel_seconds, kernel_stacks(run.lower(key).compile().as_text()))
    total = sum(own.values())
    return shares(own, total, steps), shares(inclusive, total, steps)


def ppo_throughput(config: PPOConfig, updates: int, repeats: int, seeds: int = 1) -> tuple[float, float]:
    """(compile s, environment steps/s of all runs including the updates) of ``seeds`` seeds of the default
    reward, trained as ``jaxavoid train`` trains them (:func:`jaxavoid.rl.ppo.device_grid`: vmapped, laid over
    the devices; one seed takes one device)."""
    train = make_train(config)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds, dtype=jnp.uint32))
    rewards = reward_grid([{}])
    env_params = train.env.default_params  # an argument, as jaxavoid train passes it (make_train)
    init, chunk = grid_steps(train)  # jaxavoid train's own calls
    runner = init(keys, rewards, env_params)
    start = time.perf_counter()
    runner, _ = chunk(runner, rewards, env_params, updates)
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        runner, _ = chunk(runner, rewards, env_params, updates)
        times.append(time.perf_counter() - start)
    return compile_s, seeds * updates * config.batch_size / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes: a smoke run")
    parser.add_argument("--envs", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--updates", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true",
                        help="only where one environment step goes, by function (own and inclusive shares)")
    args = parser.parse_args()
    if args.profile:
        own, inclusive = profile_env(args.envs, args.steps)
        print(f"where one environment step goes: {args.envs} envs, random direction actions, road on, reset pool, "
              "XLA's kernel trace attributed to the jaxavoid functions of each kernel")
        print_profile(own, inclusive)
        return
    envs, steps, updates, repeats = (64, 10, 1, 1) if args.quick else (args.envs, args.steps, args.updates,
                                                                       args.repeats)
    quick = {"num_envs": 16, "num_steps": 16, "bank_size": 16} if args.quick else {}
    defaults = PPOConfig(**quick)
    free = dataclasses.replace(defaults, layout=PolicyLayout(action="free_direction"))
    figures = {"cpu_count": os.cpu_count(), "devices": len(jax.devices()), "envs": envs}
    layouts = [("", 1)] + ([("_devices", len(jax.devices()))] if len(jax.devices()) > 1 else [])
    for action in ("direction", "free_direction", "control"):
        for suffix, devices in layouts:
            compile_s, rate = env_throughput(envs, steps, repeats, action, devices)
            figures[f"env_{action}{suffix}_steps_per_s"], figures[f"env_{action}{suffix}_compile_s"] = rate, compile_s
            print(f"AvoidEnv ({action}), {envs} envs on {devices} device(s), random actions, road on: {rate:,.0f} "
                  f"steps/s (compile {compile_s:.1f} s; target 2,000,000: {'met' if rate >= 2e6 else 'missed'})")
    seeds = TrainingSpec().seeds
    for key, config, count in (("ppo", defaults, 1), ("ppo_train_defaults", defaults, seeds),
                               ("ppo_free_direction", free, seeds)):
        compile_s, rate = ppo_throughput(config, updates, repeats, count)
        figures[f"{key}_steps_per_s"], figures[f"{key}_compile_s"] = rate, compile_s
        print(f"PPO ({config.layout.action}), {count} seed(s) on {min(count, len(jax.devices()))} device(s) "
              f"({config.num_envs} envs x {config.num_steps} steps, {config.update_epochs} epochs x "
              f"{config.num_minibatches} minibatches): "
              f"{rate:,.0f} env steps/s incl. updates (compile {compile_s:.1f} s; target 300,000: "
              f"{'met' if rate >= 3e5 else 'missed'})")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
