"""The figure of a tuning run: training loss and held-out hard score against the step, per start."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from jaxavoid.viz.canvas import new_figure, save


def learning_curves_figure(result) -> Figure:
    """Training loss (relaxed, per start) and held-out hard score against the step, for a
    :class:`~jaxavoid.experiments.tuning.TuneResult`."""
    frame = result.frame()
    figure = new_figure(11, 4, layout=None)
    left, right = figure.subplots(1, 2)
    for start, rows in frame.groupby("start"):
        trained = rows[rows.step > 0]
        left.plot(trained.step, trained.loss, lw=0.8, label=f"start {start}")
        judged = rows[np.isfinite(rows.heldout)]
        right.plot(judged.step, judged.heldout, marker="o", ms=3, label=f"start {start}")
    right.axhline(float(result.initial_scores[0]), color="grey", ls="--", lw=0.8, label="start 0 before tuning")
    right.plot([result.step], [result.score], "k*", ms=10, label="best")
    left.set(xlabel="step", ylabel="relaxed loss (minibatch)", title=f"training ({result.objective.name})")
    right.set(xlabel="step", ylabel="hard objective (held-out mean)", title="hard planner, held-out scenarios")
    for axes in (left, right):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    figure.tight_layout()
    return figure


def learning_curves(result, path):
    """:func:`learning_curves_figure` saved as a PNG at ``path`` (120 dpi); returns the path."""
    return save(learning_curves_figure(result), path)
