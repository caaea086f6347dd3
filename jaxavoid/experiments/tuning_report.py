"""The before/after table of a tuning run: hard metrics of two parameter sets on the same held-out scenarios, with
95 % intervals and paired differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.experiments.objectives import as_objective, hard_scores
from jaxavoid.experiments.stats import mean_interval
from jaxavoid.model.params import Params, SimConfig
from jaxavoid.model.scenarios import Scenario

REPORT_METRICS = ("objective", "success", "collision", "timeout", "time_to_goal", "path_length", "min_clearance",
                  "steering_reversals", "maneuvers_without_threat", "rms_jerk", "max_lateral_deviation",
                  "episode_return")


def before_after(scenarios: Scenario, before: Params, after: Params, config: SimConfig, objective) -> list[dict]:
    """Hard metrics of two parameter sets on the same scenarios: for each metric of :data:`REPORT_METRICS`
    (``objective`` is the tuned objective's hard value) the mean and 95 % interval before and after, and the
    paired difference after − before with its interval (:func:`jaxavoid.stats.mean_interval`; NaN and inf,
    "did not happen" and "no obstacle", are left out, pairwise for the difference)."""
    objective = as_objective(objective)
    scores, metrics = hard_scores(scenarios, jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), before, after),
                                  config, objective)
    columns = {"objective": scores}
    columns.update({name: np.asarray(getattr(metrics, name), dtype=float) for name in REPORT_METRICS[1:]})
    rows = []
    for name in REPORT_METRICS:
        values = columns[name]
        difference = values[1] - values[0]
        row = {"metric": name}
        for label, sample in (("before", values[0]), ("after", values[1]), ("difference", difference)):
            n, mean, low, high = mean_interval(sample)
            row.update({f"{label}_n": n, f"{label}_mean": mean, f"{label}_low": low, f"{label}_high": high})
        rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    """The before/after rows as aligned text."""
    lines = [f"  {'metric':26s} {'before':>28s} {'after':>28s} {'after - before (paired)':>30s}"]

    def cell(row, label):
        mean, low, high = row[f"{label}_mean"], row[f"{label}_low"], row[f"{label}_high"]
        return f"{mean:.4g} [{low:.4g}, {high:.4g}]"

    for row in rows:
        lines.append(f"  {row['metric']:26s} {cell(row, 'before'):>28s} {cell(row, 'after'):>28s} "
                     f"{cell(row, 'difference'):>30s}")
    return "\n".join(lines)

