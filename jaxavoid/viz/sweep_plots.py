"""Figures of sweeps: Sobol and Morris bar charts with their intervals, heatmaps of a two-parameter grid.

Drawn on the Agg canvas of :mod:`jaxavoid.viz.canvas`, without pyplot, like :mod:`jaxavoid.viz.plotting`: nothing
global changes, a notebook may display the returned figure. :func:`write_sweep_figures` writes the figures of
``jaxavoid sweep``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from jaxavoid.experiments.aggregates import output_column
from jaxavoid.viz.canvas import new_figure, save

PANEL_SIZE = (6.4, 3.6)  # in


def sobol_bars(indices: pd.DataFrame, outputs=None, *, columns: int = 2) -> Figure:
    """One panel per output: S1 and ST per parameter as bars, the error bars their confidence half-widths.

    ``indices`` is :func:`jaxavoid.sensitivity.sobol_indices`'s table; outputs without indices (NaN) are shown
    with their note.
    """
    lows = (indices[["S1", "ST"]].to_numpy(float) - indices[["S1_conf", "ST_conf"]].to_numpy(float)).ravel()
    highs = (indices[["S1", "ST"]].to_numpy(float) + indices[["S1_conf", "ST_conf"]].to_numpy(float)).ravel()
    ylim = (min(0.0, float(np.nanmin(lows, initial=0.0))) - 0.02, max(1.0, float(np.nanmax(highs, initial=1.0))) + 0.05)
    return _bar_panels(indices, outputs, (("S1", "S1_conf", "first order S1"), ("ST", "ST_conf", "total ST")),
                       columns, ylabel="Sobol index", ylim=ylim)


def morris_bars(indices: pd.DataFrame, outputs=None, *, columns: int = 2) -> Figure:
    """One panel per output: μ* with its confidence half-width and σ per parameter (units of the output)."""
    return _bar_panels(indices, outputs, (("mu_star", "mu_star_conf", "μ*"), ("sigma", None, "σ")), columns,
                       ylabel="elementary effect", ylim=None)


def grid_heatmaps(aggregate: pd.DataFrame, x: str, y: str, values, *, titles=None, columns: int = 2,
                  formats=None) -> Figure:
    """Heatmaps of aggregate columns over a two-parameter grid (x across, y up), one panel per column."""
    values = list(values)
    titles = list(titles) if titles is not None else values
    formats = list(formats) if formats is not None else ["{:.3g}"] * len(values)
    figure, axes = panels(len(values), columns, scale=(1.0, 1.2))
    for axis, column, title, fmt in zip(axes, values, titles, formats, strict=True):
        heatmap(axis, aggregate, x, y, column, title=title, fmt=fmt)
    return figure


def heatmap(axis, aggregate: pd.DataFrame, x: str, y: str, column: str, *, title: str | None = None,
            fmt: str = "{:.3g}", cmap: str = "viridis", vmin=None, vmax=None):
    """One heatmap on ``axis``: ``column`` averaged per (x, y) cell of the grid, each cell annotated."""
    xs, ys = np.unique(aggregate[x].to_numpy()), np.unique(aggregate[y].to_numpy())
    table = aggregate.pivot_table(index=y, columns=x, values=column, aggfunc="mean").reindex(index=ys, columns=xs)
    cells = table.to_numpy(float)
    image = axis.imshow(cells, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax)
    axis.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
    axis.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
    axis.set_xlabel(x)
    axis.set_ylabel(y)
    axis.set_title(column if title is None else title, fontsize=10)
    for row, col in np.ndindex(cells.shape):
        cell = cells[row, col]
        if math.isfinite(cell):
            red, green, blue, _ = image.cmap(image.norm(cell))
            dark = 0.299 * red + 0.587 * green + 0.114 * blue < 0.5  # luma of the cell's colour
            axis.text(col, row, fmt.format(cell), ha="center", va="center", fontsize=7,
                      color="white" if dark else "black")
    axis.figure.colorbar(image, ax=axis, shrink=0.85)
    return image


def _bar_panels(indices, outputs, series, columns, *, ylabel, ylim) -> Figure:
    outputs = list(dict.fromkeys(indices["output"])) if outputs is None else list(outputs)
    figure, axes = panels(len(outputs), columns)
    width = 0.8 / len(series)
    for axis, output in zip(axes, outputs, strict=True):
        rows = indices[indices["output"] == output]
        names = rows["parameter"].tolist()
        positions = np.arange(len(names))
        for offset, (value, conf, label) in enumerate(series):
            errors = None if conf is None else rows[conf].to_numpy(float)
            axis.bar(positions + (offset - (len(series) - 1) / 2) * width, rows[value].to_numpy(float), width,
                     yerr=errors, capsize=2, label=label)
        axis.set_xticks(positions, [name.split(".", 1)[-1] for name in names], rotation=45, ha="right",
                        fontsize=8)
        axis.axhline(0.0, color="0.3", lw=0.6)
        axis.set_title(output, fontsize=10)
        axis.set_ylabel(ylabel, fontsize=9)
        if ylim is not None:
            axis.set_ylim(*ylim)
        notes = [note for note in rows["note"] if note]
        if notes:
            axis.text(0.5, 0.5, notes[0], transform=axis.transAxes, ha="center", va="center", fontsize=8,
                      color="0.3", wrap=True)
        axis.legend(fontsize=8, loc="best")
    return figure


def panels(count: int, columns: int, *, scale=(1.0, 1.0)) -> tuple[Figure, list]:
    """A figure with ``count`` axes on a grid of ``columns`` columns (unused cells hidden): (figure, axes)."""
    columns = max(1, min(columns, count))
    rows = -(-count // columns)
    figure = new_figure(PANEL_SIZE[0] * columns * scale[0], PANEL_SIZE[1] * rows * scale[1])
    grid = figure.subplots(rows, columns, squeeze=False)
    axes = list(grid.ravel())
    for axis in axes[count:]:
        axis.set_visible(False)
    return figure, axes[:count]


def write_sweep_figures(design, aggregate: pd.DataFrame, outputs, out, indices: pd.DataFrame | None = None
                        ) -> list[Path]:
    """The figures of ``jaxavoid sweep`` in ``out``: ``{sampler}_indices.png`` for a Sobol or Morris design (from its
    ``indices``), ``heatmaps.png`` of the ``outputs`` for a two-parameter grid, nothing otherwise; returns the paths."""
    out = Path(out)
    if design.sampler in ("sobol", "morris"):
        figure = (sobol_bars if design.sampler == "sobol" else morris_bars)(indices)
        return [save(figure, out / f"{design.sampler}_indices.png")]
    if design.sampler == "grid" and len(design.names) == 2:
        columns = [output_column(name) for name in outputs]
        figure = grid_heatmaps(aggregate, design.names[0], design.names[1], columns, titles=list(outputs))
        return [save(figure, out / "heatmaps.png")]
    return []
