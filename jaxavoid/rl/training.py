"""A training run in resumable chunks: R reward settings × S seeds of :mod:`jaxavoid.rl.ppo` in one jitted, vmapped
call per chunk of updates, a checkpoint after every chunk, and a progress bar.

The whole training stays one compiled function (``train.chunk`` scans ``chunk`` updates); splitting it into
chunks costs one dispatch per chunk and gives progress and checkpoints. ``checkpoint.npz`` holds every leaf of the
(R, S) runners, the metrics so far and a description of the run; a run started again with the same description
resumes from it, a different one is refused.

The run's description comes from :class:`TrainingSpec`, or a TOML file (:func:`spec_from_toml`)::

    seeds = 4            # S, seeds 0..S−1
    chunk = 8            # updates per compiled chunk (progress, checkpoints)
    [ppo]                # any PPOConfig field
    total_timesteps = 41943040
    bank = ["random", "paper", "suite:narrow-v2:3"]   # the scenario bank (jaxavoid.rl.bank)
    [ppo.layout]         # any PolicyLayout field
    action = "direction"
    [[reward]]           # one table per reward setting (RewardParams fields); none: the defaults
    name = "guided"
    eta = -2.0
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import tomllib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.files import atomic_write
from jaxavoid.core.validation import ValidationError, check_int, is_finite_number
from jaxavoid.model.params import RewardParams
from jaxavoid.planners.policy import PolicyLayout
from jaxavoid.rl.ppo import PPOConfig, device_grid, grid, make_train, policy_weights, reward_grid

CHECKPOINT = "checkpoint.npz"
REWARD_FIELDS = {field.name for field in dataclasses.fields(RewardParams)}


@dataclasses.dataclass(frozen=True)
class TrainingSpec:
    """What one run trains: ``ppo`` (:class:`~jaxavoid.rl.ppo.PPOConfig`), ``seeds`` S, ``rewards`` (named reward
    settings: (name, {field: value}) pairs) and ``chunk`` (updates per compiled call)."""

    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    seeds: int = 2
    rewards: tuple = (("guided", ()),)
    chunk: int = 8

    def __post_init__(self):
        check_int("seeds", self.seeds, 1)
        check_int("chunk", self.chunk, 1)
        rewards = tuple((str(name), tuple(sorted(dict(values).items()))) for name, values in self.rewards)
        if not rewards:
            raise ValidationError("a training run needs at least one reward setting")
        for name, values in rewards:
            unknown = sorted(set(dict(values)) - REWARD_FIELDS)
            if unknown:
                raise ValidationError(f"reward setting {name!r}: unknown field {unknown[0]!r}; known: "
                                      f"{', '.join(sorted(REWARD_FIELDS))}")
            for field, value in values:
                if not is_finite_number(value):
                    raise ValidationError(f"reward setting {name!r}: {field} must be a finite number, got {value!r}")
        object.__setattr__(self, "rewards", rewards)

    @property
    def names(self) -> list[str]:
        return [name for name, _ in self.rewards]

    def describe(self) -> dict:
        """A JSON description: what a checkpoint must match to be resumed."""
        ppo = {f.name: getattr(self.ppo, f.name) for f in dataclasses.fields(PPOConfig) if f.name != "layout"}
        layout = dataclasses.asdict(self.ppo.layout)
        return json.loads(json.dumps({"ppo": ppo, "layout": layout, "seeds": self.seeds,
                                      "rewards": [[n, dict(v)] for n, v in self.rewards]}))


def spec_from_toml(path) -> TrainingSpec:
    """A :class:`TrainingSpec` from a TOML file (module docstring); unknown keys and bad values are refused."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise ValidationError(f"cannot read the training config {str(path)!r}: {error}") from None
    unknown = sorted(set(data) - {"seeds", "chunk", "ppo", "reward"})
    if unknown:
        raise ValidationError(f"training config: unknown key {unknown[0]!r}; known: chunk, ppo, reward, seeds")
    ppo = dict(data.get("ppo", {}))
    layout = ppo.pop("layout", {})
    try:
        layout = PolicyLayout(**layout)
        ppo = PPOConfig(**ppo, layout=layout)
    except TypeError as error:
        raise ValidationError(f"training config: {error}") from None
    rewards = []
    for index, table in enumerate(data.get("reward", [{"name": "guided"}])):
        table = dict(table)
        rewards.append((str(table.pop("name", f"reward{index}")), table))
    return TrainingSpec(ppo=ppo, seeds=data.get("seeds", 2), rewards=tuple(rewards), chunk=data.get("chunk", 8))


@dataclasses.dataclass
class TrainingResult:
    """A finished (or resumed-and-finished) run: ``metrics`` {name: (R, S, U) array}, the (R, S) ``runner``s."""

    spec: TrainingSpec
    metrics: dict[str, np.ndarray]
    runner: Any

    def policy(self, setting: int = 0, seed: int | None = None):
        """The planner weights of one run; ``seed`` None: the seed of the setting with the best success over the
        last tenth of the updates."""
        if seed is None:
            seed = int(np.argmax(np.nan_to_num(final_value(self.metrics["success"][setting]), nan=-1.0)))
        network = jax.tree_util.tree_map(lambda x: x[setting, seed], self.runner.network)
        return policy_weights(network, self.spec.ppo.layout), seed


def final_value(curves, share: float = 0.1):
    """The NaN-ignoring mean of the last ``share`` of each curve (last axis)."""
    curves = np.asarray(curves, float)
    tail = curves[..., -max(1, int(round(curves.shape[-1] * share))):]
    with np.errstate(invalid="ignore"):
        counts = np.sum(np.isfinite(tail), axis=-1)
        return np.where(counts > 0, np.nansum(tail, axis=-1) / np.maximum(counts, 1), np.nan)


def _save_checkpoint(folder: Path, spec: TrainingSpec, runner, metrics: dict[str, np.ndarray]) -> None:
    leaves = jax.tree_util.tree_leaves(runner)
    arrays = {f"leaf{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)}
    arrays |= {f"metric.{name}": values for name, values in metrics.items()}
    arrays["spec"] = np.array(json.dumps(spec.describe()))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write(folder / CHECKPOINT, buffer.getvalue())


def _load_checkpoint(folder: Path, spec: TrainingSpec, template):
    """(runner, metrics) of the checkpoint in ``folder``, or None without one; another run's is refused."""
    path = folder / CHECKPOINT
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as data:
        if json.loads(str(data["spec"])) != spec.describe():
            raise ValidationError(f"{path} belongs to another training run (other config, seeds or rewards); "
                                  "use another --out or delete it")
        leaves, treedef = jax.tree_util.tree_flatten(template)
        restored = [jnp.asarray(data[f"leaf{i}"], leaf.dtype) for i, leaf in enumerate(leaves)]
        metrics = {name[len("metric."):]: data[name] for name in data.files if name.startswith("metric.")}
    return jax.tree_util.tree_unflatten(treedef, restored), metrics


def grid_steps(train):
    """The two compiled calls of a training run of R settings × S seeds, as :func:`run_training` makes them:
    ``init(keys (S, 2), rewards (R,), env_params)`` → the (R, S) runners (traceable: ``jax.eval_shape`` gives the
    checkpoint's template), and ``chunk(runner, rewards, env_params, count)`` → (runner, metrics (R, S, count)),
    ``count`` updates of every run laid over the devices (:func:`jaxavoid.rl.ppo.device_grid`), taking and giving
    host arrays."""
    init = jax.jit(lambda k, r, p: grid(lambda key, reward: train.init(key, reward, p), k, r))

    @functools.partial(jax.jit, static_argnames="count")
    def compiled(runner, rewards, env_params, count):
        return device_grid(lambda r, w, p: train.chunk(r, w, count, p), runner, rewards, env_params)

    def chunk(runner, rewards, env_params, count):
        # In and out through the host: a chunk's output is laid over the devices, and fed back as it came out, its
        # other placement (or the initial runner's, on one device) would compile the chunk a second time.
        return jax.device_get(compiled(jax.device_get(runner), rewards, env_params, count))

    return init, chunk


def run_training(spec: TrainingSpec, folder=None, *, progress: bool = True, stop_after: int | None = None
                 ) -> TrainingResult:
    """Train ``spec`` (R settings × S seeds, one vmapped call per chunk), checkpointing into ``folder`` after every
    chunk and resuming from its checkpoint; a tqdm bar counts updates when ``progress``. ``stop_after`` ends this
    call after that many updates (whole chunks; the run resumes later from the checkpoint)."""
    train = make_train(spec.ppo)
    rewards = reward_grid([dict(values) for _, values in spec.rewards])
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(spec.seeds, dtype=jnp.uint32))
    env_params = train.env.default_params  # an argument, not a constant of the compiled program (make_train)
    init, chunk = grid_steps(train)
    folder = None if folder is None else Path(folder)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    restored = None if folder is None else _load_checkpoint(folder, spec, jax.eval_shape(init, keys, rewards,
                                                                                         env_params))
    runner, metrics = (init(keys, rewards, env_params), {}) if restored is None else restored
    runner = jax.device_get(runner)  # the result's runner is on the host, whether or not a chunk runs
    done = 0 if not metrics else next(iter(metrics.values())).shape[-1]
    total = spec.ppo.num_updates
    bar = _progress(total, done, progress)
    stop = total if stop_after is None else min(total, done + stop_after)
    while done < stop:
        count = min(spec.chunk, total - done)
        runner, new = chunk(runner, rewards, env_params, count)
        new = {name: np.asarray(values) for name, values in new.items()}  # (R, S, count)
        metrics = new if not metrics else {n: np.concatenate([metrics[n], new[n]], axis=-1) for n in new}
        done += count
        if folder is not None:
            _save_checkpoint(folder, spec, runner, metrics)
        if bar is not None:
            bar.update(count)
            bar.set_postfix(success=f"{float(final_value(new['success'].reshape(1, -1), 1.0)[0]):.2f}")
    if bar is not None:
        bar.close()
    return TrainingResult(spec=spec, metrics=metrics, runner=runner)


def _progress(total: int, done: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, unit="update", desc="jaxavoid train")


def metrics_rows(result: TrainingResult) -> list[dict]:
    """The per-update metrics table: one row per setting × seed × update, with the environment steps so far."""
    names = result.spec.names
    per_update = result.spec.ppo.batch_size
    rows = []
    shape = next(iter(result.metrics.values())).shape
    for r, s, u in np.ndindex(*shape):
        row = {"setting": names[r], "seed": s, "update": u + 1, "env_steps": (u + 1) * per_update}
        rows.append(row | {name: float(values[r, s, u]) for name, values in result.metrics.items()})
    return rows


def heldout_metrics(weights, count: int, seed: int, spec: TrainingSpec) -> dict[str, np.ndarray]:
    """The deterministic policy (``weights``) on ``count`` held-out random roads with edges,
    ``random_road(key(seed), count, road=True)``, through :func:`jaxavoid.sim.loop.evaluate` as the ``"policy"``
    planner: host metrics (S,). ``seed`` must differ from the training bank's."""
    from jaxavoid.model.params import SimConfig
    from jaxavoid.model.scenarios import random_road

    check_int("held-out roads", count, 1)
    check_int("held-out seed", seed, 0)
    if seed == spec.ppo.bank_seed:
        raise ValidationError(f"the held-out seed ({seed}) is the training bank's: choose another")
    roads = random_road(jax.random.key(seed), count, road=True)
    return policy_metrics(weights, roads, SimConfig(method="policy", horizon=spec.ppo.horizon))


def policy_metrics(weights, scenes, config) -> dict[str, np.ndarray]:
    """The deterministic policy (``weights``) on the batched ``scenes`` under ``config`` (``method="policy"``),
    through :func:`jaxavoid.sim.loop.evaluate`: host metrics (S,)."""
    from jaxavoid.model.params import Params
    from jaxavoid.sim.loop import evaluate

    episode = evaluate(scenes, Params(policy=weights), config)
    return {field.name: np.asarray(getattr(episode.metrics, field.name))
            for field in dataclasses.fields(episode.metrics)}
