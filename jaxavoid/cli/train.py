"""``jaxavoid train``: PPO on the paper's reward (:mod:`jaxavoid.rl.training`), with a progress bar; writes the
policy, the learning curves and the per-update metrics into one folder, and measures the policy on held-out
roads."""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from jaxavoid.cli.options import integer_option, prepare_out, refuse
from jaxavoid.core.validation import MAX_SEED, ValidationError


def add_train_command(commands) -> None:
    """Register ``jaxavoid train --out DIR [--config FILE.toml] [--seeds N] [--timesteps N] ...``."""
    parser = commands.add_parser(
        "train", help="PPO on the paper's reward (eq 12-17): a policy for SimConfig(method='policy')",
        description="Train PPO policies (R reward settings x S seeds in one vmapped call) on a scenario bank "
                    "(random roads with edges by default; --bank); resumes from DIR/checkpoint.npz. Writes "
                    "DIR/policy.npz (the first setting's best seed), learning_curves.png, metrics.csv (one row "
                    "per setting x seed x update) and heldout.csv.")
    parser.add_argument("--out", metavar="DIR", required=True, help="folder for the outputs and the checkpoint")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="TOML file: seeds, chunk, [ppo], [ppo.layout], [[reward]] (see jaxavoid.rl.training)")
    parser.add_argument("--seeds", metavar="N", type=integer_option(1), default=None,
                        help="seeds per reward setting (default: the config's, else 2)")
    parser.add_argument("--timesteps", metavar="N", type=integer_option(1), default=None,
                        help="environment steps per run (default: the config's, else 41943040)")
    parser.add_argument("--bank", metavar="SOURCES", default=None,
                        help="the training scenario bank, comma-separated sources: random[:N], paper[:KIND], "
                             "suite:NAME:LEVEL[:COUNT] (default: the config's, else random, the bank_size random "
                             "roads; see jaxavoid.rl.bank)")
    parser.add_argument("--heldout", metavar="N", type=integer_option(1), default=1024,
                        help="held-out random roads the policy is measured on (default: 1024)")
    parser.add_argument("--heldout-seed", metavar="S", type=integer_option(0, MAX_SEED), default=1,
                        help="their PRNG seed; must differ from the training bank's (default: 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=run_train, command_parser=parser)


def _spec(args):
    from jaxavoid.rl.training import TrainingSpec, spec_from_toml

    spec = TrainingSpec() if args.config is None else spec_from_toml(args.config)
    if args.seeds is not None:
        spec = dataclasses.replace(spec, seeds=args.seeds)
    if args.timesteps is not None:
        spec = dataclasses.replace(spec, ppo=spec.ppo.replace(total_timesteps=args.timesteps))
    if args.bank is not None:
        spec = dataclasses.replace(spec, ppo=spec.ppo.replace(bank=tuple(args.bank.split(","))))
    return spec


def _outcome_line(metrics) -> str:
    from jaxavoid.experiments.stats import format_interval, mean_interval

    parts = []
    for name in ("success", "collision", "off_road", "timeout"):
        n, mean, low, high = mean_interval(np.asarray(metrics[name], float))
        parts.append(f"{name} {100 * mean:.1f} % {format_interval(low, high, 1, 100.0)}")
    return ", ".join(parts) + f" (n = {n})"


def run_train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jaxavoid train``; ``parser`` is its subparser. Bad input: one line, exit 2."""
    try:
        from jaxavoid.rl.training import heldout_metrics, metrics_rows, run_training
    except ImportError as error:  # gymnax missing: the rl extra is not installed
        return refuse(parser, ValidationError(f"jaxavoid train needs the rl extra (pip install 'jaxavoid[rl]'): "
                                              f"{error}"))
    from jaxavoid.experiments.storage import atomic_csv
    from jaxavoid.rl.policy_file import save_policy
    from jaxavoid.viz.learning_plots import learning_curves

    folder = prepare_out(parser, args.out)
    start = time.perf_counter()
    try:
        spec = _spec(args)
        if args.heldout_seed == spec.ppo.bank_seed:
            raise ValidationError(f"--heldout-seed {args.heldout_seed} is the training bank's seed; choose another")
        result = run_training(spec, folder, progress=not args.no_progress)
    except ValidationError as error:
        return refuse(parser, error)
    trained = time.perf_counter() - start
    weights, seed = result.policy(0)
    written = [save_policy(weights, folder / "policy.npz",
                           {"setting": spec.names[0], "seed": seed, "reward": dict(spec.rewards[0][1])}),
               atomic_csv(metrics_rows(result), folder / "metrics.csv"),
               learning_curves(result.metrics, spec.names, spec.ppo.batch_size, folder / "learning_curves.png")]
    heldout = heldout_metrics(weights, args.heldout, args.heldout_seed, spec)
    written.append(atomic_csv([{name: float(values[i]) for name, values in heldout.items()}
                               for i in range(args.heldout)], folder / "heldout.csv"))
    print(f"trained {spec.seeds} seed(s) x {len(spec.rewards)} reward setting(s), "
          f"{spec.ppo.num_updates * spec.ppo.batch_size:,} environment steps each, in {trained:.0f} s")
    print(f"policy (setting {spec.names[0]!r}, seed {seed}) on {args.heldout} held-out roads "
          f"(seed {args.heldout_seed}): {_outcome_line(heldout)}")
    for path in written:
        print(f"wrote {path}")
    return 0
