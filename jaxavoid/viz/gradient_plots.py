"""The figure of the gradient-quality report (``jaxavoid tune --diagnose``): per parameter, each estimator's mean
and 95 % interval over the minibatches beside the hard central difference and its interval, and the sign agreement."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from jaxavoid.viz.canvas import new_figure, save


def gradient_report_figure(report) -> Figure:
    """Left: d J / d(relative change) per parameter, the finite difference (black) and each estimator (colours),
    each divided by the largest magnitude in its row so that all parameters share one axis. Right: the sign
    agreement per parameter and estimator, with the 90 % line. ``report`` a
    :class:`~jaxavoid.experiments.gradient_report.GradientReport`."""
    rows = report.rows()
    names, estimators = report.names, report.estimators
    figure = new_figure(12, 0.5 * len(names) + 2.0)
    left, right = figure.subplots(1, 2, gridspec_kw={"width_ratios": [2, 1]})
    offsets = np.linspace(-0.3, 0.3, len(estimators) + 1)
    agreement = report.agreement()
    for i, name in enumerate(names):
        mine = [row for row in rows if row["parameter"] == name]
        scale = max([abs(mine[0]["fd_low"]), abs(mine[0]["fd_high"])]
                    + [max(abs(row["low"]), abs(row["high"])) for row in mine]) or 1.0
        fd = mine[0]
        left.errorbar([fd["fd_mean"] / scale], [i + offsets[0]], xerr=[[(fd["fd_mean"] - fd["fd_low"]) / scale],
                      [(fd["fd_high"] - fd["fd_mean"]) / scale]], fmt="ks", ms=4,
                      label="hard central difference" if i == 0 else None)
        for e, row in enumerate(mine):
            left.errorbar([row["mean"] / scale], [i + offsets[e + 1]],
                          xerr=[[(row["mean"] - row["low"]) / scale], [(row["high"] - row["mean"]) / scale]],
                          fmt="o", ms=4, color=f"C{e}", label=row["estimator"] if i == 0 else None)
    for e, estimator in enumerate(estimators):
        right.barh(np.arange(len(names)) + offsets[e + 1], 100 * agreement[e], height=0.18, color=f"C{e}",
                   label=estimator)
    right.axvline(100 * report.required_agreement, color="grey", ls="--", lw=0.8)
    left.axvline(0.0, color="grey", lw=0.8)
    for axes in (left, right):
        axes.set_yticks(np.arange(len(names)))
        axes.set_yticklabels([name + (" *" if significant else "")
                              for name, significant in zip(names, report.fd_significant, strict=True)])
        axes.invert_yaxis()
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    left.set(xlabel="dJ / d(relative change), scaled per parameter (95 % intervals)",
             title="estimates against hard central differences (* interval excludes 0)")
    right.set(xlabel="sign agreement, % of minibatches", xlim=(0, 100), title="sign as the central difference")
    return figure


def gradient_report_plot(report, path):
    """:func:`gradient_report_figure` saved as a PNG at ``path``; returns the path."""
    return save(gradient_report_figure(report), path)
