"""Learning curves of a PPO run (:mod:`jaxavoid.rl.training`): per reward setting, the mean over seeds and its
95 % interval (mean ± 1.96·s/√S, S seeds) against the environment steps."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from jaxavoid.experiments.stats import Z_95
from jaxavoid.viz.canvas import new_figure, save

PANELS = (("success", "success share of ended episodes"), ("collision", "collision share"),
          ("off_road", "off-road share"), ("return", "episode return"))


def _smooth(curves, width: int):
    """A trailing moving average over the last axis ignoring NaN (updates in which no episode ended)."""
    curves = np.asarray(curves, float)
    if width <= 1:
        return curves
    finite = np.isfinite(curves)
    kernel = np.ones(width)
    sums = np.apply_along_axis(lambda x: np.convolve(x, kernel)[: x.size], -1, np.where(finite, curves, 0.0))
    counts = np.apply_along_axis(lambda x: np.convolve(x, kernel)[: x.size], -1, finite.astype(float))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / counts, np.nan)


def _mean_interval(runs):
    """Per update: the mean over the seeds (axis 0) that have a value, and 1.96·s/√n (0 with fewer than 2)."""
    finite = np.isfinite(runs)
    count = np.sum(finite, axis=0)
    values = np.where(finite, runs, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, np.sum(values, axis=0) / np.maximum(count, 1), np.nan)
        squares = np.sum(np.where(finite, (runs - mean) ** 2, 0.0), axis=0)
        spread = np.where(count > 1, Z_95 * np.sqrt(squares / np.maximum(count - 1, 1) / np.maximum(count, 1)), 0.0)
    return mean, spread


def learning_curves_figure(metrics: dict, names, steps_per_update: int, smooth: int = 5) -> Figure:
    """Four panels (success, collision, off-road, return) of ``metrics`` {name: (R, S, U)}; one line per setting
    (``names``), its band the 95 % interval over the S seeds."""
    figure = new_figure(12, 3.4, layout=None)
    axes_row = figure.subplots(1, len(PANELS))
    for axes, (metric, label) in zip(axes_row, PANELS, strict=True):
        curves = _smooth(metrics[metric], smooth)
        steps = np.arange(1, curves.shape[-1] + 1) * steps_per_update
        for index, name in enumerate(names):
            runs = curves[index]
            mean, spread = _mean_interval(runs)
            line, = axes.plot(steps, mean, lw=1.2, label=f"{name} ({runs.shape[0]} seeds)")
            axes.fill_between(steps, mean - spread, mean + spread, color=line.get_color(), alpha=0.2, lw=0)
        axes.set(xlabel="environment steps", title=label)
        axes.grid(alpha=0.3)
    axes_row[0].legend(fontsize=7)
    figure.tight_layout()
    return figure


def learning_curves(metrics: dict, names, steps_per_update: int, path, smooth: int = 5):
    """:func:`learning_curves_figure` saved as a PNG at ``path``; returns the path."""
    return save(learning_curves_figure(metrics, names, steps_per_update, smooth), path)
