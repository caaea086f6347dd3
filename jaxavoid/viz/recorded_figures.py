"""Figures of ``jaxavoid compare --commonroad``: one per recorded scenario, ``recorded_<scenario id>.png``.

Each shows the lanelets (grey outlines), the road edges that the run used (black), the global path (dashed), the
recorded obstacles (their discs at t = 0 and the track of each obstacle's centre while it is recorded) and every
method's ego path, ending in a marker of its outcome.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.patches import Circle, Polygon

from jaxavoid.experiments.recorded_compare import RecordedComparison, outcome
from jaxavoid.experiments.stats import host_metrics
from jaxavoid.viz.canvas import new_figure, save
from jaxavoid.viz.plotting import METHOD_COLORS

_MARKERS = {"goal": "*", "collision": "X", "off road": "s", "timeout": "o"}
_MARGIN = 15.0  # m around the ego paths and the route's start and end


def _limits(points: list[np.ndarray]) -> tuple[tuple[float, float], tuple[float, float]]:
    stacked = np.concatenate(points)
    low, high = stacked.min(axis=0) - _MARGIN, stacked.max(axis=0) + _MARGIN
    return (low[0], high[0]), (low[1], high[1])


def _draw_obstacles(ax, comparison: RecordedComparison, row: int) -> None:
    scenarios = comparison.scenarios
    recording = scenarios.recording
    position = np.asarray(recording.position[row])  # (T, N, 2)
    valid = np.asarray(recording.valid[row])
    radius = np.asarray(scenarios.obstacles.radius[row])
    ids = comparison.infos[row].obstacle_ids
    for obstacle in sorted(set(ids.tolist()) - {-1}):
        rows = np.flatnonzero(ids == obstacle)
        seen = valid[:, rows[0]]
        centre = position[seen][:, rows].mean(axis=1)
        if centre.shape[0] > 1:
            ax.plot(centre[:, 0], centre[:, 1], color="tab:red", lw=0.6, alpha=0.6, zorder=2)
        first = int(np.argmax(seen))
        for j in rows:
            ax.add_patch(Circle(position[first, j], radius[j], facecolor="tab:red", alpha=0.25, lw=0, zorder=3))


def recorded_figure(comparison: RecordedComparison, row: int):
    """The figure of scenario ``row`` (module docstring)."""
    info = comparison.infos[row]
    figure = new_figure(9.0, 6.0)
    ax = figure.add_subplot()
    for outline in info.lanelets:
        ax.add_patch(Polygon(outline, closed=True, facecolor="0.93", edgecolor="0.6", lw=0.4, zorder=0))
    edges = comparison.scenarios.edges
    start, end, valid = (np.asarray(x[row]) for x in (edges.start, edges.end, edges.valid))
    for side in range(2):
        for a, b in zip(start[side][valid[side]], end[side][valid[side]], strict=True):
            ax.plot([a[0], b[0]], [a[1], b[1]], color="black", lw=1.0, zorder=1)
    path = np.asarray(comparison.scenarios.path.points[row])
    ax.plot(path[:, 0], path[:, 1], ls="--", color="0.35", lw=0.9, zorder=1, label="global path")
    _draw_obstacles(ax, comparison, row)
    shown = [path]
    for method, episode in comparison.episodes.items():
        metrics = host_metrics(episode.metrics)
        steps = int(metrics["steps"][row])
        vehicle = episode.trajectory.vehicle
        xy = np.stack([np.asarray(vehicle.x)[row, :steps], np.asarray(vehicle.y)[row, :steps]], axis=-1)
        xy = np.concatenate([[[float(comparison.scenarios.vehicle.x[row]),
                               float(comparison.scenarios.vehicle.y[row])]], xy])
        result = outcome(metrics, row)
        color = METHOD_COLORS.get(method, "0.3")
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.4, zorder=4, label=f"{method}: {result}")
        ax.plot(*xy[-1], marker=_MARKERS[result], color=color, ms=8, zorder=5)
        shown.append(xy)
    (x0, x1), (y0, y1) = _limits(shown)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{info.scenario_id} ({info.goal} goal): recorded obstacles in red", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    return figure


def write_recorded_figures(comparison: RecordedComparison, out: str | os.PathLike) -> dict[str, Path]:
    """``recorded_<scenario id>.png`` for every scenario into ``out``, atomically; returns the paths by name."""
    folder = Path(out)
    written = {}
    for row, info in enumerate(comparison.infos):
        name = f"recorded_{info.scenario_id}.png"
        written[name] = save(recorded_figure(comparison, row), folder / name)
    return written
