"""Figures of the suites: outcome rates against difficulty level (one row of panels per suite), the leaderboard
(every method on every suite at one level) and the sensitivity heatmap (parameter × suite and level, Sobol ST with
its interval), from the tables of :mod:`jaxavoid.experiments.suite_compare` and ``sweeps/sobol_sensitivity.py``."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from jaxavoid.viz.canvas import new_figure, save

RATES = (("success_rate", "success"), ("collision_rate", "collisions"), ("off_road_rate", "off road"))

__all__ = ["leaderboard_figure", "rates_by_level", "save", "sensitivity_heatmap"]


def rates_by_level(summary: pd.DataFrame) -> Figure:
    """Success, collisions and off road (columns) against level for each suite (rows), one line per method with
    its 95 % interval as error bars."""
    suites = list(dict.fromkeys(summary["suite"]))
    figure = new_figure(4.2 * len(RATES), 2.8 * len(suites))
    grid = figure.subplots(len(suites), len(RATES), squeeze=False, sharey=True)
    for row, name in enumerate(suites):
        for column, (metric, title) in enumerate(RATES):
            axis = grid[row, column]
            for method, rows in summary[(summary["suite"] == name) & (summary["metric"] == metric)].groupby(
                    "method", sort=False):
                rows = rows.sort_values("level")
                mean = rows["mean"].to_numpy(float)
                errors = np.stack([mean - rows["ci_low"].to_numpy(float), rows["ci_high"].to_numpy(float) - mean])
                axis.errorbar(rows["level"], mean, yerr=np.nan_to_num(errors), marker="o", capsize=3, label=method)
            axis.set_title(f"{name}: {title}", fontsize=10)
            axis.set_xlabel("difficulty level")
            axis.set_ylim(-0.03, 1.03)
            axis.set_xticks(range(1, 6))
        grid[row, 0].set_ylabel("rate")
    grid[0, 0].legend(fontsize=8)
    return figure


def leaderboard_figure(summary: pd.DataFrame) -> Figure:
    """Every method (bars) on every suite (groups) at one level: success, collisions and off road, with 95 %
    intervals."""
    suites = list(dict.fromkeys(summary["suite"]))
    methods = list(dict.fromkeys(summary["method"]))
    figure = new_figure(1.3 * len(suites) + 2.0, 2.6 * len(RATES))
    axes = figure.subplots(len(RATES), 1, squeeze=False)[:, 0]
    width = 0.8 / len(methods)
    for axis, (metric, title) in zip(axes, RATES, strict=True):
        rows = summary[summary["metric"] == metric].set_index(["suite", "method"])
        for offset, method in enumerate(methods):
            mean = np.array([rows.loc[(name, method), "mean"] for name in suites], float)
            low = np.array([rows.loc[(name, method), "ci_low"] for name in suites], float)
            high = np.array([rows.loc[(name, method), "ci_high"] for name in suites], float)
            axis.bar(np.arange(len(suites)) + (offset - (len(methods) - 1) / 2) * width, mean, width,
                     yerr=np.nan_to_num(np.stack([mean - low, high - mean])), capsize=2, label=method)
        axis.set_xticks(np.arange(len(suites)), suites, fontsize=8)
        axis.set_ylim(0.0, 1.05)
        axis.set_ylabel(title)
    levels = sorted(set(summary["level"]))
    axes[0].set_title(f"every method on every suite, level {', '.join(map(str, levels))}", fontsize=10)
    axes[0].legend(fontsize=8, ncols=len(methods))
    return figure


def sensitivity_heatmap(indices: pd.DataFrame, outputs=("success_rate", "collision_rate")) -> Figure:
    """Sobol ST per parameter (rows) and case (columns: ``suite`` and ``level`` of ``indices``), one panel per
    output; each cell shows ST ± its 95 % half-width, boxed when the interval excludes 0 and ST ≥ 0.1."""
    indices = indices.assign(case=indices["suite"] + " L" + indices["level"].astype(str))
    cases = list(dict.fromkeys(indices["case"]))
    parameters = list(dict.fromkeys(indices["parameter"]))
    figure = new_figure(1.25 * len(cases) * len(outputs) + 2.5, 0.42 * len(parameters) + 1.6)
    axes = figure.subplots(1, len(outputs), squeeze=False)[0]
    for axis, output in zip(axes, outputs, strict=True):
        rows = indices[indices["output"] == output].set_index(["parameter", "case"])
        values = np.array([[rows["ST"].get((p, c), np.nan) for c in cases] for p in parameters], float)
        conf = np.array([[rows["ST_conf"].get((p, c), np.nan) for c in cases] for p in parameters], float)
        image = axis.imshow(np.clip(values, 0.0, 1.0), cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
        for i in range(len(parameters)):
            for j in range(len(cases)):
                if not np.isfinite(values[i, j]):
                    axis.text(j, i, "n/a", ha="center", va="center", fontsize=7, color="0.5")
                    continue
                strong = values[i, j] >= 0.1 and values[i, j] - conf[i, j] > 0.0
                axis.text(j, i, f"{values[i, j]:.2f}±{conf[i, j]:.2f}", ha="center", va="center", fontsize=7,
                          color="black" if values[i, j] > 0.6 else "white", weight="bold" if strong else "normal",
                          bbox={"fc": "none", "ec": "red", "lw": 1.2} if strong else None)
        axis.set_xticks(range(len(cases)), cases, rotation=40, ha="right", fontsize=8)
        axis.set_yticks(range(len(parameters)), [p.split(".", 1)[-1] for p in parameters], fontsize=8)
        axis.set_title(f"ST on {output}", fontsize=10)
    figure.colorbar(image, ax=list(axes), shrink=0.8, label="total Sobol index ST")
    return figure
