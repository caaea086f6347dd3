"""``jaxavoid tune`` (and ``sweeps/tune.py``): gradient-based tuning (pathwise, smoothed or blended gradients),
the best parameters picked by the hard planner on validation roads, a before/after table on held-out roads, and the
files ``tuned_params.json``, ``before_after.csv``, ``history.csv`` and ``learning_curves.png``; with
``--diagnose``, the gradient-quality report instead (``gradient_report.csv``, ``gradient_report.png``)."""

from __future__ import annotations

import argparse
import time

import jax

from jaxavoid.cli.options import integer_option, positive_float, prepare_out
from jaxavoid.core.validation import MAX_SEED, ValidationError
from jaxavoid.experiments.estimators import ESTIMATORS
from jaxavoid.experiments.gradient_report import DIAGNOSE_BATCH
from jaxavoid.experiments.objectives import OBJECTIVE_NAMES
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.experiments.tuning import (
    DEFAULT_ESTIMATOR,
    DEFAULT_NAMES,
    TUNE_BATCH,
    TUNE_STEPS,
    TUNED_MODES,
    check_names,
    tune,
)
from jaxavoid.experiments.tuning_report import before_after, format_table
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.scenarios import random_road


def add_tune_command(commands) -> None:
    """Register ``jaxavoid tune [options]`` on the CLI's subparsers."""
    parser = commands.add_parser(
        "tune", help="tune parameters by gradient descent through the relaxed planner; report before/after",
        description="Tune parameters with optax through the relaxed, differentiable rollout on random training "
                    "roads, keep the best by the hard planner on validation roads, and report hard metrics before "
                    "and after on held-out roads (jaxavoid.experiments.tuning).")
    configure_parser(parser)
    parser.set_defaults(handler=run_command, command_parser=parser)


def _name_list(text: str) -> tuple[str, ...]:
    names = tuple(part.strip() for part in text.split(",") if part.strip())
    try:
        return check_names(names, method="any")
    except ValidationError as error:
        if "needs method" in str(error) or "only read by" in str(error):  # checked against --method later
            return names
        raise argparse.ArgumentTypeError(str(error)) from None


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """The options of ``jaxavoid tune`` (and of ``sweeps/tune.py``)."""
    parser.add_argument("--out", metavar="DIR", default="tune-out",
                        help="folder for tuned_params.json, learning_curves.png, before_after.csv and history.csv "
                             "(default: tune-out)")
    parser.add_argument("--train", metavar="N", type=integer_option(1), default=1024,
                        help="training scenarios, random_road(key(S), N) (default: 1024)")
    parser.add_argument("--validation", metavar="N", type=integer_option(1), default=1024,
                        help="scenarios that pick the best parameters, random_road(key(S + 1), N) (default: 1024)")
    parser.add_argument("--heldout", metavar="N", type=integer_option(2), default=1024,
                        help="held-out scenarios of the before/after table, random_road(key(S + 2), N), used for "
                             "nothing else (default: 1024)")
    parser.add_argument("--steps", metavar="N", type=integer_option(1), default=TUNE_STEPS,
                        help=f"optimisation steps (default: {TUNE_STEPS})")
    parser.add_argument("--batch", metavar="N", type=integer_option(1), default=None,
                        help=f"training scenarios per step, <= --train (default: {TUNE_BATCH}; --diagnose: roads "
                             f"per minibatch, default {DIAGNOSE_BATCH})")
    parser.add_argument("--objective", choices=OBJECTIVE_NAMES, default="safety",
                        help="what to minimise: 'safety' (collisions, clearance, time, path, reversals) or 'reward' "
                             "(minus the paper's return) (default: safety)")
    parser.add_argument("--method", choices=("paper", "apf", "dwa"), default="paper",
                        help="planner to tune (default: paper)")
    parser.add_argument("--params", metavar="A,B,...", type=_name_list, default=None,
                        help="comma-separated dotted names to tune (default for the paper's method: "
                             f"{','.join(DEFAULT_NAMES['paper'])})")
    parser.add_argument("--starts", metavar="N", type=integer_option(1, 64), default=1,
                        help="parallel starts (start 0 the defaults), in [1, 64] (default: 1)")
    parser.add_argument("--learning-rate", metavar="LR", type=positive_float, default=0.05,
                        help="peak Adam learning rate in raw (reparametrised) units (default: 0.05)")
    parser.add_argument("--eval-every", metavar="N", type=integer_option(1), default=3,
                        help="judge the hard planner on the validation scenarios every N steps (default: 3)")
    parser.add_argument("--mode", choices=TUNED_MODES, default="relaxed",
                        help="gradient through the relaxed rollout or straight-through (default: relaxed)")
    parser.add_argument("--truncation", metavar="K", type=integer_option(0), default=0,
                        help="truncated BPTT: cut the state's gradient every K steps, 0 = off (default: 0)")
    parser.add_argument("--horizon", metavar="H", type=integer_option(1), default=SimConfig().horizon,
                        help=f"steps per episode (default: {SimConfig().horizon})")
    parser.add_argument("--seed", metavar="S", type=integer_option(0, MAX_SEED - 3), default=0,
                        help="scenario keys S, S + 1, S + 2 (S + 3: --diagnose) and the minibatch order (default: 0)")
    parser.add_argument("--estimator", choices=ESTIMATORS, default=None,
                        help="gradient estimator (default: {DEFAULT_ESTIMATOR} for the paper's planner on its default "
                             "parameters, pathwise otherwise)".replace("{DEFAULT_ESTIMATOR}", DEFAULT_ESTIMATOR))
    parser.add_argument("--sigma", metavar="S", type=positive_float, default=0.15,
                        help="smoothed estimator: perturbation standard deviation in raw units (default: 0.15)")
    parser.add_argument("--pairs", metavar="K", type=integer_option(1, 4096), default=16,
                        help="smoothed estimator: antithetic pairs per step, 2K parameter sets (default: 16)")
    parser.add_argument("--no-road", dest="road", action="store_false",
                        help="roads without edges (default: edges on, leaving the road counts as a failure)")
    parser.add_argument("--diagnose", action="store_true",
                        help="only the gradient-quality report: every estimator on --minibatches minibatches of "
                             "--batch roads against hard central differences on --fd-roads other roads")
    parser.add_argument("--minibatches", metavar="M", type=integer_option(2), default=20,
                        help="--diagnose: minibatches (default: 20)")
    parser.add_argument("--fd-roads", metavar="N", type=integer_option(2), default=1024,
                        help="--diagnose: roads of the central differences, random_road(key(S + 3), N) (default: "
                             "1024)")
    parser.add_argument("--fd-step", metavar="H", type=positive_float, default=0.1,
                        help="--diagnose: relative step of the central differences, < 1 (default: 0.1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def resolve_batch(args: argparse.Namespace) -> int:
    """``--batch`` as given, else its default: ``TUNE_BATCH`` roads per step, ``DIAGNOSE_BATCH`` per minibatch of
    ``--diagnose`` (the report's minibatch size does not follow the tuning default)."""
    if args.batch is None:
        args.batch = DIAGNOSE_BATCH if args.diagnose else TUNE_BATCH
    return args.batch


def run_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jaxavoid tune``: train, pick by validation, report before/after on the held-out scenarios, write files."""
    resolve_batch(args)
    if args.batch > args.train:
        parser.error(f"argument --batch: must be <= --train ({args.train}), got {args.batch}")
    names = DEFAULT_NAMES[args.method] if args.params is None else args.params
    try:
        names = check_names(names, args.method)
    except ValidationError as error:
        parser.error(f"argument --params: {error}")
    folder = prepare_out(parser, args.out)
    if args.diagnose:
        return run_diagnose(args, parser, names, folder)
    started = time.perf_counter()
    config = SimConfig(horizon=args.horizon, method=args.method)
    train = random_road(jax.random.key(args.seed), args.train, road=args.road)
    validation = random_road(jax.random.key(args.seed + 1), args.validation, road=args.road)
    heldout = random_road(jax.random.key(args.seed + 2), args.heldout, road=args.road)
    print(f"jaxavoid tune: {args.method} planner, objective {args.objective!r}, {len(names)} parameters "
          f"({', '.join(names)}); {args.train} training roads (key {args.seed}), {args.validation} validation "
          f"(key {args.seed + 1}), {args.heldout} held-out (key {args.seed + 2}); {args.steps} steps of "
          f"{args.batch}, {args.starts} start(s), {args.estimator or 'default'} estimator ({args.mode} pathwise "
          f"term), horizon {args.horizon}, road edges {'on' if args.road else 'off'}")
    try:
        result = tune(train, validation, names=names, config=config, objective=args.objective, mode=args.mode,
                      estimator=args.estimator, sigma=args.sigma, pairs=args.pairs, steps=args.steps,
                      batch_size=args.batch, learning_rate=args.learning_rate, truncation=args.truncation,
                      starts=args.starts, eval_every=args.eval_every, seed=args.seed, progress=not args.quiet)
    except ValidationError as error:
        parser.error(str(error))
    rows = before_after(heldout, Params(), result.params, config, args.objective)
    wall = time.perf_counter() - started
    report_tuning(args, names, result, rows, wall, folder)
    return 0


def report_tuning(args, names, result, rows, wall, folder) -> None:
    """Print the tuned values and the before/after table, and write the four files."""
    from jaxavoid.viz.tuning_plots import learning_curves  # matplotlib only when the figure is drawn

    before = Params()
    print(f"\nbest by validation: step {result.step}, start {result.start}: hard objective "
          f"{result.score:.4f} (before: {result.initial_scores[0]:.4f})")
    print("  parameter                  before        tuned")
    for name in names:
        print(f"  {name:26s} {float(before.flat()[name]):10.5g} {float(result.params.flat()[name]):12.5g}")
    print(f"\nheld-out roads ({args.heldout}, key {args.seed + 2}), hard planner, mean [95% CI]:")
    print(format_table(rows))
    objective_row = rows[0]
    significant = objective_row["difference_high"] < 0.0
    print(f"\nobjective change after − before: {objective_row['difference_mean']:+.4f} "
          f"[{objective_row['difference_low']:+.4f}, {objective_row['difference_high']:+.4f}] (paired, 95%): "
          f"{'an improvement larger than its confidence interval' if significant else 'not a significant improvement'}")
    print(f"wall time {wall:.1f} s (tuning {result.seconds:.1f} s)")

    result.params.to_json(folder / "tuned_params.json")
    atomic_csv(rows, folder / "before_after.csv")
    atomic_csv(result.history, folder / "history.csv")
    learning_curves(result, folder / "learning_curves.png")
    print(f"wrote {folder / 'tuned_params.json'}, {folder / 'before_after.csv'}, {folder / 'history.csv'}, "
          f"{folder / 'learning_curves.png'}")


def run_diagnose(args, parser, names, folder) -> int:
    """``jaxavoid tune --diagnose``: the gradient-quality report on ``random_road(key(S), M·B)`` (the minibatches)
    against central differences on ``random_road(key(S + 3), --fd-roads)``; writes gradient_report.csv/png."""
    from jaxavoid.experiments.estimators import EstimatorSettings
    from jaxavoid.experiments.gradient_report import diagnose
    from jaxavoid.viz.gradient_plots import gradient_report_plot

    if args.fd_step >= 1.0:
        parser.error(f"argument --fd-step: must be < 1, got {args.fd_step}")
    config = SimConfig(horizon=args.horizon, method=args.method)
    train = random_road(jax.random.key(args.seed), args.minibatches * args.batch, road=args.road)
    fd_roads = random_road(jax.random.key(args.seed + 3), args.fd_roads, road=args.road)
    print(f"jaxavoid tune --diagnose: {len(names)} parameters; {args.minibatches} minibatches of {args.batch} roads "
          f"(key {args.seed}), central differences at ±{100 * args.fd_step:g} % on {args.fd_roads} roads (key "
          f"{args.seed + 3}), {args.pairs} antithetic pairs, sigma {args.sigma:g}, horizon {args.horizon}, road "
          f"edges {'on' if args.road else 'off'}")
    settings = EstimatorSettings("blended", args.sigma, args.pairs)
    try:
        report = diagnose(train, fd_roads, names, config=config, objective=args.objective, settings=settings,
                          minibatches=args.minibatches, batch_size=args.batch, fd_step=args.fd_step, seed=args.seed,
                          progress=not args.quiet)
    except ValidationError as error:
        parser.error(str(error))
    print(report.table())
    print(f"wall time {report.seconds:.1f} s")
    atomic_csv(report.rows(), folder / "gradient_report.csv")
    gradient_report_plot(report, folder / "gradient_report.png")
    print(f"wrote {folder / 'gradient_report.csv'}, {folder / 'gradient_report.png'}")
    return 0
