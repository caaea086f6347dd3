"""What every subcommand shares: option types that name their allowed range, the --out folder, the random-road
options, and the one-line refusal of input that the library rejects."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from jaxavoid.core.validation import MAX_SEED
from jaxavoid.model.params import SimConfig


def integer_option(low: int, high: int | None = None):
    """An argparse ``type`` accepting integers in [low, high]; the error names the allowed range."""
    allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return value

    return parse


def positive_float(text: str) -> float:
    """An argparse ``type`` accepting finite numbers > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def add_random_road_options(parser: argparse.ArgumentParser, default_scenarios: int) -> None:
    """--scenarios, --horizon and --seed of a command that rolls out ``random_road(key(seed), scenarios)``."""
    default_horizon = SimConfig().horizon
    parser.add_argument("--scenarios", metavar="N", type=integer_option(1), default=default_scenarios,
                        help=f"number of random roads, >= 1 (default: {default_scenarios})")
    parser.add_argument("--horizon", metavar="H", type=integer_option(1), default=default_horizon,
                        help=f"steps per episode, >= 1, of {SimConfig().dt:g} s each (default: {default_horizon})")
    parser.add_argument("--seed", metavar="S", type=integer_option(0, MAX_SEED), default=0,
                        help=f"PRNG seed of the random roads, in [0, {MAX_SEED}] (default: 0)")


def prepare_out(parser: argparse.ArgumentParser, out: str) -> Path:
    """The --out folder, created if missing; a path that is a file, or cannot be created, is refused (exit 2)."""
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        parser.error(f"argument --out: {out!r} exists and is not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        parser.error(f"argument --out: cannot create directory {out!r}: {error.strerror or error}")
    return folder


def refuse(parser: argparse.ArgumentParser, error: Exception) -> int:
    """Print what the library refused as one line naming the command, and return the exit status 2."""
    print(f"{parser.prog}: error: {error}", file=sys.stderr)
    return 2
