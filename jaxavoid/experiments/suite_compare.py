"""Every method on the named suites: outcome rates against difficulty level, the knob check and the leaderboard.

For a suite, level and method, the scenes :func:`jaxavoid.suite` (keys ``0 … count − 1`` of the level's 1,024)
are rolled out under :func:`jaxavoid.suites.suite_config` (road edges on: leaving the road ends the episode), and
each outcome's rate p̂ = k/n gets the Wald interval p̂ ± 1.96·√(p̂(1 − p̂)/n) (:func:`jaxavoid.experiments.stats.
mean_interval`). One ``evaluate`` call per method and chunk: every suite and level share the scenes' shapes, so a
method compiles once whatever the suites.

The *knob check* (:func:`knob_check`) asks of each suite whether a method's success at the hardest level lies below
its success at the easiest, with a one-sided 95 % interval: the levels use different keys, so the two rates are
independent and the difference d = p̂_low − p̂_high has the standard error √(p̂_l(1 − p̂_l)/n_l + p̂_h(1 − p̂_h)/n_h);
the knob works when the lower bound d − 1.645·SE is above 0.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path as FilePath

import jax
import numpy as np
import pandas as pd

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments.stats import host_metrics, mean_interval
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.model.params import Params, validate_params
from jaxavoid.model.scenarios import concatenate_scenarios
from jaxavoid.planners import METHODS, PLANNERS
from jaxavoid.sim.loop import evaluate
from jaxavoid.suites import KEYS_PER_LEVEL, LEVEL_COUNT, SUITES, get_suite, suite, suite_config

OUTCOMES = {"success_rate": "success", "collision_rate": "collision", "off_road_rate": "off_road",
            "timeout_rate": "timeout"}
"""Summary rate → the per-episode outcome it averages (with road departure ending the episode, exactly one holds)."""
Z_ONE_SIDED_95 = 1.6449  # the standard normal's 95 % quantile
LEADERBOARD_ROADS = 128  # scenes per suite in the leaderboard (the first keys of the level)
CHUNK = 1024  # scenes per evaluate call


def parse_levels(text: str) -> tuple[int, ...]:
    """``"1,3,5"`` → (1, 3, 5); each level an integer in [1, 5], no repeats."""
    try:
        levels = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise ValidationError(f"levels must be comma-separated integers in [1, {LEVEL_COUNT}], got {text!r}") from None
    if not levels or any(not 1 <= level <= LEVEL_COUNT for level in levels) or len(set(levels)) != len(levels):
        raise ValidationError(f"levels must be distinct integers in [1, {LEVEL_COUNT}], got {text!r}")
    return levels


def _check(names, levels, methods, count, params) -> None:
    for name in names:
        get_suite(name)
    if not names:
        raise ValidationError(f"suites must name at least one of {list(SUITES)}")
    for level in levels:
        if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or not 1 <= level <= LEVEL_COUNT:
            raise ValidationError(f"levels must be integers in [1, {LEVEL_COUNT}], got {level!r}")
    unknown = [m for m in methods if m not in PLANNERS]
    if unknown or not methods:
        raise ValidationError(f"methods must be a non-empty subset of {list(PLANNERS)}, got {list(methods)}")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 1 <= count <= KEYS_PER_LEVEL:
        raise ValidationError(f"count must be an integer in [1, {KEYS_PER_LEVEL}], got {count!r}")
    validate_params(params)
    if any(PLANNERS[m].learned for m in methods) and params.policy is None:
        raise ValidationError("the 'policy' method needs trained weights: Params(policy=jaxavoid.load_policy(FILE))")


def evaluate_suites(names, levels, methods=METHODS, *, count: int = KEYS_PER_LEVEL, params: Params | None = None,
                    timings: dict | None = None) -> pd.DataFrame:
    """Per-episode outcomes of every method on every (suite, level): one row per method × suite × level × scene,
    columns ``method, suite, family, level, scene, success, collision, off_road, timeout, min_clearance,
    time_to_goal``. ``timings`` (if given) receives each method's wall seconds."""
    params = Params() if params is None else params
    names, levels, methods = tuple(names), tuple(levels), tuple(methods)
    _check(names, levels, methods, count, params)
    blocks = [(name, level) for name in names for level in levels]
    scenes = concatenate_scenarios([suite(name, level, count) for name, level in blocks])
    total = len(blocks) * count
    chunk = min(CHUNK, total)
    padded = -(-total // chunk) * chunk  # the last chunk repeats scenes so that every call has one shape
    index = np.arange(padded) % total
    frames = []
    for method in methods:
        config = suite_config(method=method)
        start = time.perf_counter()
        parts = [host_metrics(jax.block_until_ready(evaluate(scenes[index[i:i + chunk]], params, config)).metrics)
                 for i in range(0, padded, chunk)]
        metrics = {key: np.concatenate([p[key] for p in parts])[:total] for key in parts[0]}
        if timings is not None:
            timings[method] = time.perf_counter() - start
        frames.append(pd.DataFrame({
            "method": method, "suite": np.repeat([b[0] for b in blocks], count),
            "family": np.repeat([get_suite(b[0]).family for b in blocks], count),
            "level": np.repeat([b[1] for b in blocks], count), "scene": np.tile(np.arange(count), len(blocks)),
            "success": metrics["success"], "collision": metrics["collision"], "off_road": metrics["off_road"],
            "timeout": metrics["timeout"],
            "min_clearance": metrics["min_clearance"], "time_to_goal": metrics["time_to_goal"]}))
    return pd.concat(frames, ignore_index=True)


def summarise(episodes: pd.DataFrame) -> pd.DataFrame:
    """Rates with 95 % Wald intervals: one row per method × suite × level × outcome rate, columns ``method, suite,
    family, level, metric, mean, ci_low, ci_high, n``."""
    rows = []
    for (method, name, family, level), group in episodes.groupby(["method", "suite", "family", "level"], sort=False):
        for metric, column in OUTCOMES.items():
            n, mean, low, high = mean_interval(group[column].astype(float))
            rows.append({"method": method, "suite": name, "family": family, "level": int(level), "metric": metric,
                         "mean": mean, "ci_low": low, "ci_high": high, "n": n})
    return pd.DataFrame(rows)


def knob_check(summary: pd.DataFrame, method: str = "paper", metric: str = "success_rate") -> pd.DataFrame:
    """Per suite: the method's rate at its easiest and hardest level in ``summary``, their difference
    d = p̂_low − p̂_high, the one-sided 95 % lower bound d − 1.645·SE and whether it is above 0 (module docstring)."""
    rows = []
    table = summary[(summary["method"] == method) & (summary["metric"] == metric)]
    for name, group in table.groupby("suite", sort=False):
        easy, hard = group.loc[group["level"].idxmin()], group.loc[group["level"].idxmax()]
        if easy["level"] == hard["level"]:
            raise ValidationError(f"the knob check needs two levels of suite {name!r}, got only {easy['level']}")
        p_l, p_h, n_l, n_h = easy["mean"], hard["mean"], easy["n"], hard["n"]
        error = math.sqrt(p_l * (1 - p_l) / n_l + p_h * (1 - p_h) / n_h)
        difference = p_l - p_h
        bound = difference - Z_ONE_SIDED_95 * error
        rows.append({"suite": name, "method": method, "metric": metric, "level_low": int(easy["level"]),
                     "rate_low": p_l, "n_low": int(n_l), "level_high": int(hard["level"]), "rate_high": p_h,
                     "n_high": int(n_h), "difference": difference, "lower_bound_95": bound, "holds": bound > 0.0})
    return pd.DataFrame(rows)


def leaderboard(summary: pd.DataFrame, metric: str = "success_rate") -> pd.DataFrame:
    """``metric`` as a method × suite table (one level), with a ``mean`` column over the suites, best first."""
    table = summary[summary["metric"] == metric].pivot_table(index="method", columns="suite", values="mean",
                                                              sort=False)
    table["mean"] = table.mean(axis=1)
    return table.sort_values("mean", ascending=False)


def write_suite_results(episodes: pd.DataFrame, summary: pd.DataFrame, out: str | os.PathLike,
                        prefix: str = "suite") -> dict[str, FilePath]:
    """``<prefix>_summary.csv`` and ``<prefix>_episodes.csv`` in ``out`` (created if missing), atomically."""
    folder = FilePath(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {"summary": folder / f"{prefix}_summary.csv", "episodes": folder / f"{prefix}_episodes.csv"}
    atomic_csv(summary, paths["summary"])
    atomic_csv(episodes, paths["episodes"])
    return paths


def summary_lines(summary: pd.DataFrame) -> list[str]:
    """The summary as text: one line per suite × level × method, success / collision / off road with intervals."""
    lines = [f"{'suite':<12} {'level':>5} {'method':<7} {'success':>22} {'collisions':>22} {'off road':>22}"]
    wide = summary.set_index(["suite", "level", "method", "metric"])
    for (name, level, method), _ in summary.groupby(["suite", "level", "method"], sort=False):
        cells = []
        for metric in ("success_rate", "collision_rate", "off_road_rate"):
            row = wide.loc[(name, level, method, metric)]
            cells.append(f"{row['mean']:.3f} [{row['ci_low']:.3f}, {row['ci_high']:.3f}]")
        lines.append(f"{name:<12} {level:>5} {method:<7} " + " ".join(f"{c:>22}" for c in cells))
    return lines
