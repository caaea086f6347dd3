"""The paper's reward-shaping claim (§1.3), measured: sparse (η = β = 0) against guided (the defaults, η = −2,
β = −0.2) against stronger guidance (η = −4, β = −0.4), S seeds each, trained in one vmapped call
(:func:`jaxavoid.rl.training.run_training`); then the policies and the rule-based planners on held-out roads.

    python sweeps/learning_study.py --out docs/learning            # the study's default size
    python sweeps/learning_study.py --quick --out /tmp/study       # a smoke run
    python sweeps/learning_study.py --quick --suite narrow-v2 --level 3 --out /tmp/narrow   # on a suite
    python sweeps/learning_study.py --bank random:1024,paper,suite:dense-v1:2 --out /tmp/mixed  # any bank
    python sweeps/learning_study.py --action free_direction --updates 100 --threshold 0.6 --out /tmp/free

Reports per setting, with 95 % intervals over seeds (mean ± 1.96·s/√S):

- environment steps until the training success share (ended episodes, 5-update moving average) first reaches
  ``--threshold`` (default 0.8), and how many seeds reach it at all;
- the final training success (last tenth of the updates);
- each seed's deterministic policy on ``--heldout`` held-out random roads with edges (key ``--heldout-seed``, not
  the training bank's): success, collision, off-road;

and the best guided policy against the free-sector planner, APF, DWA and direct on the same held-out roads.

``--suite NAME --level L`` trains on the suite's scenes ``suite:NAME:L:COUNT`` (keys 0 … COUNT − 1, ``--bank-count``,
default 512) at the suite's horizon and holds out its keys from COUNT on, evaluated under
:func:`jaxavoid.suites.suite_config` (road edges, 300 steps); ``--bank`` trains on any bank of
:mod:`jaxavoid.rl.bank` and holds out random roads as above.
Writes ``settings.csv``, ``seeds.csv``, ``methods.csv``, ``metrics.csv`` (per update) and ``learning_curves.png``
into ``--out``; prints the tables as Markdown.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import jaxavoid
from jaxavoid.experiments.stats import mean_interval
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.planners.policy import ACTION_MODES, PolicyLayout
from jaxavoid.rl.bank import DEFAULT_BANK, SUITE_BANK_COUNT, build_bank
from jaxavoid.rl.ppo import PPOConfig
from jaxavoid.rl.training import TrainingSpec, final_value, metrics_rows, policy_metrics, run_training
from jaxavoid.suites.registry import KEYS_PER_LEVEL, SUITE_HORIZON, suite_config
from jaxavoid.viz.learning_plots import _smooth, learning_curves

SETTINGS = (("sparse", {"eta": 0.0, "beta": 0.0}), ("guided", {}), ("stronger", {"eta": -4.0, "beta": -0.4}))
OUTCOMES = ("success", "collision", "off_road")


def steps_to(curve, threshold: float, per_update: int) -> float:
    """Environment steps at the first update whose smoothed success reaches ``threshold``; NaN if none does."""
    reached = np.flatnonzero(_smooth(curve, 5) >= threshold)
    return float((reached[0] + 1) * per_update) if reached.size else float("nan")


def interval(values) -> str:
    n, mean, low, high = mean_interval(values)
    return "n/a" if n == 0 else f"{mean:.3g} [{low:.3g}, {high:.3g}] (n={n})"


def heldout(args):
    """The held-out scenes and a ``config(method=...)`` to run them under: the suite's keys after the trained ones,
    or random roads of ``--heldout-seed`` (not the training bank's seed 0)."""
    if args.suite is not None:
        scenes = jaxavoid.suite(args.suite, args.level, args.heldout, start=args.bank_count)
        return scenes, lambda method: suite_config(method=method)
    if args.heldout_seed == PPOConfig().bank_seed:
        raise SystemExit(f"--heldout-seed {args.heldout_seed} is the training bank's seed")
    roads = jaxavoid.random_road(jax.random.key(args.heldout_seed), args.heldout, road=True)
    return roads, lambda method: jaxavoid.SimConfig(method=method)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="learning-study-out")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=8)
    # the defaults: 8.2 × 10⁶ steps per run, 24 runs in about 17 minutes on 2 cores (docs/learning.md)
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--action", default="direction", choices=ACTION_MODES,
                        help="the policy's action mode (default: direction, the learner of the runs in docs)")
    parser.add_argument("--threshold", type=float, default=0.8)
    parser.add_argument("--heldout", type=int, default=512)
    parser.add_argument("--heldout-seed", type=int, default=1)
    parser.add_argument("--bank", default=None, help="comma-separated bank sources (jaxavoid.rl.bank)")
    parser.add_argument("--suite", default=None, help="train and hold out on this suite (with --level)")
    parser.add_argument("--level", type=int, default=3)
    parser.add_argument("--bank-count", type=int, default=SUITE_BANK_COUNT, help="suite scenes trained on")
    args = parser.parse_args()
    if args.quick:
        args.seeds, args.envs, args.steps, args.updates, args.heldout = 2, 8, 16, 2, 16
    if args.suite is not None and args.bank is not None:
        parser.error("--suite and --bank exclude each other")
    if args.suite is not None and args.bank_count + args.heldout > KEYS_PER_LEVEL:
        parser.error(f"--bank-count + --heldout must be at most {KEYS_PER_LEVEL}, the suite's keys per level")
    if args.suite is not None:
        bank, horizon = (f"suite:{args.suite}:{args.level}:{args.bank_count}",), SUITE_HORIZON
    else:
        bank, horizon = DEFAULT_BANK if args.bank is None else tuple(args.bank.split(",")), 400
    ppo = PPOConfig(num_envs=args.envs, num_steps=args.steps, total_timesteps=args.envs * args.steps * args.updates,
                    num_minibatches=4, bank=bank, horizon=horizon, layout=PolicyLayout(action=args.action))
    spec = TrainingSpec(ppo=ppo, seeds=args.seeds, rewards=SETTINGS, chunk=max(1, args.updates // 10))
    out = Path(args.out)
    start = time.perf_counter()
    result = run_training(spec, out / "run")
    trained = time.perf_counter() - start
    per_update = ppo.batch_size
    scenes, config = heldout(args)
    seeds, settings = [], []
    for index, (name, _) in enumerate(SETTINGS):
        success = result.metrics["success"][index]
        reach = [steps_to(curve, args.threshold, per_update) for curve in success]
        finals = final_value(success)
        held = [policy_metrics(result.policy(index, seed)[0], scenes, config(method="policy"))
                for seed in range(args.seeds)]
        for seed in range(args.seeds):
            seeds.append({"setting": name, "seed": seed, "steps_to_threshold": reach[seed],
                          "final_training_success": finals[seed],
                          **{f"heldout_{o}": float(np.mean(held[seed][o])) for o in OUTCOMES}})
        settings.append({"setting": name, "seeds_reaching": int(np.sum(np.isfinite(reach))),
                         "steps_to_threshold": interval(reach), "final_training_success": interval(finals),
                         **{f"heldout_{o}": interval([np.mean(h[o]) for h in held]) for o in OUTCOMES}})
    best = max(range(args.seeds), key=lambda s: seeds[args.seeds + s]["heldout_success"])  # guided rows follow sparse
    weights = result.policy(1, best)[0]
    methods = []
    for method in ("policy", "paper", "apf", "dwa", "direct"):
        params = jaxavoid.Params(policy=weights) if method == "policy" else jaxavoid.Params()
        metrics = jaxavoid.evaluate(scenes, params, config(method=method)).metrics
        methods.append({"method": method, **{o: interval(np.asarray(getattr(metrics, o), float)) for o in OUTCOMES}})
    train_rows = build_bank(ppo.bank, ppo.bank_seed, ppo.bank_size)[1][-1][1]
    held_text = (f"{args.suite} level {args.level} keys {args.bank_count}-{args.bank_count + args.heldout - 1}"
                 if args.suite is not None else f"{args.heldout} random roads, seed {args.heldout_seed}")
    atomic_csv(seeds, out / "seeds.csv")
    atomic_csv(settings, out / "settings.csv")
    atomic_csv(methods, out / "methods.csv")
    atomic_csv(metrics_rows(result), out / "metrics.csv")
    learning_curves(result.metrics, [n for n, _ in SETTINGS], per_update, out / "learning_curves.png")
    print(f"bank {', '.join(bank)} ({train_rows} scenes), horizon {horizon}; held out: {held_text}")
    print(f"trained {len(SETTINGS)} settings x {args.seeds} seeds x {ppo.num_updates * per_update:,} env steps in "
          f"{trained:.0f} s (one vmapped call per chunk)")
    for table in (settings, methods):
        print("| " + " | ".join(table[0]) + " |")
        print("|" + "---|" * len(table[0]))
        for row in table:
            print("| " + " | ".join(str(v) for v in row.values()) + " |")


if __name__ == "__main__":
    main()
