"""The per-set aggregate table of a sweep, and the output names that denote its columns.

Aggregates of the S scenarios of each parameter set are computed on the host with
:func:`jaxavoid.experiments.stats.mean_interval` over the finite values (NaN: "did not happen", inf: no obstacle):
``scenarios`` (S); for the outcomes success, collision, timeout ``{m}_rate``, ``{m}_std``, ``{m}_ci_low``,
``{m}_ci_high``; for every other metric ``{m}_n`` (finite values), ``{m}_mean``, ``{m}_std`` (ddof 1),
``{m}_ci_low``, ``{m}_ci_high`` (mean ± 1.96·std/√n).

The sweep's outputs for sensitivity analysis are columns of that table, named by :data:`OUTPUTS`. The sweep runner,
its spec and the sensitivity analysis all read them from here.
"""

from __future__ import annotations

import math

import numpy as np

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments.stats import mean_interval
from jaxavoid.model.metrics import METRIC_NAMES, OUTCOMES

# Output names accepted for analysis → the aggregate column they denote.
OUTPUTS = {"success_rate": "success_rate", "collision_rate": "collision_rate", "timeout_rate": "timeout_rate",
           "off_road_rate": "off_road_rate",
           "mean_return": "episode_return_mean",
           **{name: f"{name}_mean" for name in METRIC_NAMES if name not in OUTCOMES}}
DEFAULT_OUTPUTS = ("success_rate", "collision_rate", "mean_return", "path_length", "min_clearance", "time_to_goal")


def aggregate_metrics(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-set aggregates of metrics of shape (P, S): the columns of the module docstring, each of shape (P,)."""
    first = np.asarray(metrics["success"])
    sets, scenario_count = first.shape
    columns: dict[str, np.ndarray] = {"scenarios": np.full(sets, scenario_count, dtype=np.int64)}
    for name in METRIC_NAMES:
        values = np.asarray(metrics[name], dtype=float)
        stats = np.empty((sets, 5))
        for row in range(sets):
            n, mean, low, high = mean_interval(values[row])
            finite = values[row][np.isfinite(values[row])]
            stats[row] = (n, mean, float(finite.std(ddof=1)) if n > 1 else math.nan, low, high)
        if name in OUTCOMES:
            columns |= {f"{name}_rate": stats[:, 1], f"{name}_std": stats[:, 2], f"{name}_ci_low": stats[:, 3],
                        f"{name}_ci_high": stats[:, 4]}
        else:
            columns |= {f"{name}_n": stats[:, 0].astype(np.int64), f"{name}_mean": stats[:, 1],
                        f"{name}_std": stats[:, 2], f"{name}_ci_low": stats[:, 3], f"{name}_ci_high": stats[:, 4]}
    return columns


def output_column(name: str) -> str:
    """The aggregate column of an output name (``"mean_return"`` → ``"episode_return_mean"``)."""
    if name not in OUTPUTS:
        raise ValidationError(f"unknown output {name!r}; known outputs: {', '.join(OUTPUTS)}")
    return OUTPUTS[name]
