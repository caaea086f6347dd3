"""The paper's reward-shaping claim (§1.3), measured: sparse (η = β = 0) against guided (the defaults, η = −2,
β = −0.2) against stronger guidance (η = −4, β = −0.4), S seeds each, trained in one vmapped call
(:func:`jaxavoid.rl.training.run_training`); then the policies and the rule-based planners on held-out roads.

    python sweeps/learning_study.py --out docs/learning            # the study's default size
    python sweeps/learning_study.py --quick --out /tmp/study       # a smoke run

Reports per setting, with 95 % intervals over seeds (mean ± 1.96·s/√S):

- environment steps until the training success share (ended episodes, 5-update moving average) first reaches
  ``--threshold`` (default 0.8), and how many seeds reach it at all;
- the final training success (last tenth of the updates);
- each seed's deterministic policy on ``--heldout`` held-out random roads with edges (key ``--heldout-seed``, not
  the training bank's): success, collision, off-road;

and the best guided policy against the free-sector planner, APF, DWA and direct on the same held-out roads.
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
from jaxavoid.rl.ppo import PPOConfig
from jaxavoid.rl.training import TrainingSpec, final_value, heldout_metrics, metrics_rows, run_training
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="learning-study-out")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--updates", type=int, default=150)
    parser.add_argument("--threshold", type=float, default=0.8)
    parser.add_argument("--heldout", type=int, default=512)
    parser.add_argument("--heldout-seed", type=int, default=1)
    args = parser.parse_args()
    if args.quick:
        args.seeds, args.envs, args.steps, args.updates, args.heldout = 2, 8, 16, 2, 16
    ppo = PPOConfig(num_envs=args.envs, num_steps=args.steps, total_timesteps=args.envs * args.steps * args.updates,
                    num_minibatches=4)
    spec = TrainingSpec(ppo=ppo, seeds=args.seeds, rewards=SETTINGS, chunk=max(1, args.updates // 10))
    out = Path(args.out)
    start = time.perf_counter()
    result = run_training(spec, out / "run")
    trained = time.perf_counter() - start
    per_update = ppo.batch_size
    seeds, settings = [], []
    for index, (name, _) in enumerate(SETTINGS):
        success = result.metrics["success"][index]
        reach = [steps_to(curve, args.threshold, per_update) for curve in success]
        finals = final_value(success)
        held = [heldout_metrics(result.policy(index, seed)[0], args.heldout, args.heldout_seed, spec)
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
    roads = jaxavoid.random_road(jax.random.key(args.heldout_seed), args.heldout, road=True)
    methods = []
    for method in ("policy", "paper", "apf", "dwa", "direct"):
        params = jaxavoid.Params(policy=weights) if method == "policy" else jaxavoid.Params()
        metrics = jaxavoid.evaluate(roads, params, jaxavoid.SimConfig(method=method)).metrics
        methods.append({"method": method, **{o: interval(np.asarray(getattr(metrics, o), float)) for o in OUTCOMES}})
    atomic_csv(seeds, out / "seeds.csv")
    atomic_csv(settings, out / "settings.csv")
    atomic_csv(methods, out / "methods.csv")
    atomic_csv(metrics_rows(result), out / "metrics.csv")
    learning_curves(result.metrics, [n for n, _ in SETTINGS], per_update, out / "learning_curves.png")
    print(f"trained {len(SETTINGS)} settings x {args.seeds} seeds x {ppo.num_updates * per_update:,} env steps in "
          f"{trained:.0f} s (one vmapped call per chunk)")
    for table in (settings, methods):
        print("| " + " | ".join(table[0]) + " |")
        print("|" + "---|" * len(table[0]))
        for row in table:
            print("| " + " | ".join(str(v) for v in row.values()) + " |")


if __name__ == "__main__":
    main()
