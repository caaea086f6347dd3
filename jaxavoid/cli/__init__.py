"""The ``jaxavoid`` command line (also ``python -m jaxavoid``).

Subcommands:

``jaxavoid demo [--out DIR] [--scenarios N] [--horizon H] [--seed S]``
    Rolls out the paper's road (a parked car, a slower car and a crossing pedestrian, each 30, 20 and 10 m ahead)
    and N random roads (``random_road(jax.random.key(S), N)``) under the default ``Params()`` with H steps of
    ``SimConfig``'s default Δt; prints the metrics (means with 95 % confidence intervals for the random batch, one
    line per paper-road scenario) and the batch's wall time and throughput; writes ``DIR/metrics.csv`` (one row per
    random scenario) and ``DIR/trajectories.png`` (the paper's road and three random roads, recorded again with
    ``SimConfig(record=True)``).

``jaxavoid compare [--out DIR] [--scenarios N] [--seed S] [--horizon H] [--latency-calls C]``
    The paper's comparison (:mod:`jaxavoid.experiments.compare`): its method against APF, DWA and the direct
    baseline (which ignores the obstacles) on the response tests (30, 20 and 10 m), the three path tests and N
    random roads (default 4,096), with 95 % confidence intervals and paired differences; prints the tables and
    writes ``DIR/summary.csv``, ``per_scenario.parquet``, ``differences.csv``, ``response.csv``,
    ``path_tests.csv``, ``response.png`` and ``paths.png``. A progress bar shows the stages.

``jaxavoid sweep SPEC.toml [--out DIR] [--resume] [--quiet]``
    Runs the parameter sweep of a TOML spec (format: ``jaxavoid.sweep_spec``) in chunks into DIR (default:
    SPEC's name + ``-out``): ``manifest.json``, ``design.parquet``, ``parts/chunk-*.parquet``, then
    ``aggregate.parquet`` and ``aggregate.csv`` (per parameter set: rate or mean, std, 95 % interval of every
    metric); prints a summary, and for Sobol and Morris designs the indices (``*_indices.csv``, ``*_indices.png``);
    two-parameter grids get ``heatmaps.png``. ``--resume`` finishes a sweep that was interrupted. Errors in the
    spec or a DIR holding another sweep: one line naming the problem, exit 2.

``jaxavoid tune [--out DIR] [--train N] [--validation N] [--heldout N] [--steps N] [--batch N] [--objective NAME]
[--method M] [--params A,B,...] [--starts N] [--learning-rate LR] [--mode M] [--truncation K] [--seed S] ...``
    Gradient-based tuning (:mod:`jaxavoid.experiments.tuning`): optax through the relaxed rollout on N training roads
    (key S), the best parameters picked by the hard planner on validation roads (key S + 1), a before/after table
    of hard metrics with 95 % intervals and paired differences on held-out roads (key S + 2); writes
    ``DIR/tuned_params.json`` (``Params.from_json``), ``learning_curves.png``, ``before_after.csv`` and
    ``history.csv``. A progress bar shows the step, the loss and the best validation score.

``jaxavoid train --out DIR [--config FILE.toml] [--seeds N] [--timesteps N] [--heldout N] [--heldout-seed S]``
    PPO on the paper's reward (:mod:`jaxavoid.rl.training`, needs the ``rl`` extra): R reward settings × S seeds in
    one vmapped call per chunk of updates, behind a progress bar, resuming from ``DIR/checkpoint.npz``; writes
    ``DIR/policy.npz`` (``jaxavoid.load_policy``), ``learning_curves.png``, ``metrics.csv`` (per setting, seed and
    update) and ``heldout.csv`` (the policy on held-out random roads with edges), and prints the held-out outcome
    shares with 95 % intervals. ``jaxavoid compare --policy FILE`` adds the policy to the comparison.

Bad options or values are refused by argparse before anything runs: a one-line error naming the option, exit 2.

One module per subcommand (:mod:`~jaxavoid.cli.demo`, :mod:`~jaxavoid.cli.compare`, :mod:`~jaxavoid.cli.sweep`,
:mod:`~jaxavoid.cli.tune`, :mod:`~jaxavoid.cli.train`), their shared options in :mod:`jaxavoid.cli.options`. This
is the only layer that imports argparse; the commands call the experiments for their tables and :mod:`jaxavoid.viz`
for their figures.
"""

from __future__ import annotations

import argparse

from jaxavoid.cli.compare import add_compare_command
from jaxavoid.cli.demo import add_demo_command
from jaxavoid.cli.sweep import add_sweep_command
from jaxavoid.cli.train import add_train_command
from jaxavoid.cli.tune import add_tune_command
from jaxavoid.core.config import configure_cpu


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxavoid`` parser with its five subcommands; each sets ``handler`` and ``command_parser``."""
    parser = argparse.ArgumentParser(prog="jaxavoid", description="Dynamic obstacle avoidance with moving "
                                     "sub-targets, as a JAX-vectorised batch evaluator.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_demo_command(commands)
    add_compare_command(commands)
    add_sweep_command(commands)
    add_tune_command(commands)
    add_train_command(commands)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``jaxavoid`` console script; returns the exit status (argparse exits 2 on bad input).

    Configures JAX for the CPU first (:func:`jaxavoid.core.config.configure_cpu`): ``import jaxavoid`` has done so
    already unless ``JAXAVOID_NO_CONFIGURE=1``, and a second call changes nothing once JAX has started."""
    configure_cpu()
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.handler(args, args.command_parser)


__all__ = ["build_parser", "main"]
