"""The figures of ``jaxavoid compare``, written beside its tables: ``response.png`` (the response tests, like the
paper's Figure 3) and ``paths.png`` (the path tests, Figures 4–6), from a
:class:`~jaxavoid.experiments.compare.Comparison`."""

from __future__ import annotations

import os
from pathlib import Path

from jaxavoid.experiments.compare import PATH_TEST_SEEDS, Comparison
from jaxavoid.viz.canvas import save
from jaxavoid.viz.plotting import DEMO_DPI, paths_figure, response_figure

FIGURE_FILES = ("response.png", "paths.png")


def write_comparison_figures(comparison: Comparison, out: str | os.PathLike) -> dict[str, Path]:
    """Write ``response.png`` and ``paths.png`` into ``out`` (created if missing), atomically; returns the paths
    by name. The tables are :func:`jaxavoid.experiments.compare.write_comparison`."""
    folder = Path(out)
    figures = {
        "response.png": response_figure(comparison.response, comparison.latency_samples),
        "paths.png": paths_figure(comparison.path_scenarios, comparison.path_episodes,
                                  [f"seed {seed}" for seed in PATH_TEST_SEEDS]),
    }
    return {name: save(figure, folder / name, DEMO_DPI) for name, figure in figures.items()}
