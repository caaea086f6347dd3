"""Figures of recorded episodes: roads, vehicle and obstacle tracks, the sub-target and the chosen directions.

Figures are drawn on the Agg canvas of :mod:`jaxavoid.viz.canvas`, without pyplot: no window opens, and the
caller's pyplot backend (a notebook's, say) is left alone. Nothing here calls ``plt.show``; save with
:func:`jaxavoid.viz.canvas.save` or let a notebook display the returned figure.

Both functions take a batched :class:`~jaxavoid.model.scenarios.Scenario` (leading axis S) and the
:class:`~jaxavoid.rollout.Episode` that :func:`~jaxavoid.rollout.evaluate` returned for it under
``SimConfig(record=True)``: metrics of shape (S,) and trajectory leaves of shape (S, H, ...).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from jaxavoid.model.scenarios import LANE_WIDTH
from jaxavoid.planners import PLANNERS
from jaxavoid.viz.canvas import DPI, new_figure, save
from jaxavoid.viz.road_lines import edge_polylines, vertex_normals

ARROW_EVERY = 10  # steps between two drawn direction arrows (and sub-target marks)
ARROW_LENGTH = 3.0  # m
PANEL_WIDTH = 14.0  # in, width of one panel of demo_figure
DEMO_DPI = DPI

_STYLE = {
    "road": {"color": "0.35", "lw": 0.9},
    "path": {"color": "0.55", "lw": 0.8, "ls": "--"},
    "goal": {"marker": "o", "ms": 9, "mfc": "none", "mec": "black", "mew": 1.2},
    "vehicle": {"color": "tab:blue", "lw": 1.8},
    "subtarget": {"color": "tab:orange", "marker": "o", "ms": 2.8, "ls": "none"},
    "arrow": {"color": "tab:green"},
    "obstacle": {"facecolor": (0.84, 0.15, 0.16, 0.35), "edgecolor": "tab:red", "lw": 1.0},
    "obstacle_end": {"facecolor": "none", "edgecolor": "tab:red", "lw": 0.9, "ls": (0, (2, 1.5))},
    "track": {"color": "tab:red", "lw": 0.9, "ls": ":"},
}
_ROAD_FILL = "0.94"
_OUTCOMES = {
    "goal": ("end: goal reached", {"marker": "*", "color": "tab:green", "ms": 13, "mec": "black", "mew": 0.6}),
    "collision": ("end: collision", {"marker": "X", "color": "tab:red", "ms": 11, "mec": "black", "mew": 0.6}),
    "off road": ("end: off the road", {"marker": "v", "color": "tab:orange", "ms": 10, "mec": "black", "mew": 0.6}),
    "timeout": ("end: timeout", {"marker": "s", "color": "0.2", "ms": 8, "mec": "black", "mew": 0.6}),
}


class _Recorded:
    """Host (NumPy) copies of what the plots need from a batch; S scenarios, H steps, N obstacle rows."""

    def __init__(self, scenarios, episode):
        trajectory = getattr(episode, "trajectory", None)
        if trajectory is None:
            raise ValueError("episode has no trajectory: evaluate the scenarios with SimConfig(record=True)")
        self.points = np.asarray(scenarios.path.points, dtype=float)  # (S, M, 2)
        if self.points.ndim != 3:
            raise ValueError(f"scenarios must be a batch (path.points of shape (S, M, 2)), got {self.points.shape}")
        count = self.points.shape[0]
        self.start = np.stack([np.asarray(scenarios.vehicle.x), np.asarray(scenarios.vehicle.y)], -1).astype(float)
        self.obstacle_start = np.asarray(scenarios.obstacles.position, dtype=float)  # (S, N, 2)
        self.radius = np.asarray(scenarios.obstacles.radius, dtype=float)  # (S, N)
        self.valid = np.asarray(scenarios.obstacles.valid, dtype=bool)  # (S, N)
        vehicle = trajectory.vehicle
        self.position = np.stack([np.asarray(vehicle.x), np.asarray(vehicle.y)], -1).astype(float)  # (S, H, 2)
        if self.position.ndim != 3 or self.position.shape[0] != count:
            raise ValueError(f"trajectory must have shape (S, H, ...) with S = {count} (one parameter set, "
                             f"scenarios as given), got vehicle positions of shape {self.position.shape}")
        self.subtarget = np.asarray(trajectory.subtarget, dtype=float)  # (S, H, 2)
        self.direction = np.asarray(trajectory.direction, dtype=float)  # (S, H)
        self.obstacle_track = np.asarray(trajectory.obstacle_position, dtype=float)  # (S, H, N, 2)
        metrics = episode.metrics
        self.steps = np.asarray(metrics.steps, dtype=int)  # (S,) active steps: trajectory rows [0, steps)
        self.success = np.asarray(metrics.success, dtype=bool)
        self.collision = np.asarray(metrics.collision, dtype=bool)
        self.time_to_goal = np.asarray(metrics.time_to_goal, dtype=float)
        self.min_clearance = np.asarray(metrics.min_clearance, dtype=float)
        self.off_road = np.asarray(metrics.off_road, dtype=bool) & ~self.success & ~self.collision
        edges = scenarios.edges
        self.edges = None if edges is None else [edge_polylines(*(np.asarray(x)[i] for x in (
            edges.start, edges.end, edges.valid))) for i in range(count)]
        self.count = count

    def outcome(self, i: int) -> str:
        if self.success[i] or self.collision[i]:
            return "goal" if self.success[i] else "collision"
        return "off road" if self.off_road[i] else "timeout"

    def road(self, i: int):
        """Scenario i's (left, right) edge polylines, or None for an open area."""
        return None if self.edges is None else self.edges[i]

    def outcome_text(self, i: int) -> str:
        steps = int(self.steps[i])
        if self.success[i]:
            text = f"goal reached in {self.time_to_goal[i]:.2f} s"
        elif self.collision[i]:
            text = f"COLLISION at step {steps}"
        elif self.off_road[i]:
            text = f"OFF THE ROAD at step {steps}"
        else:
            text = f"timeout after {steps} steps"
        if math.isfinite(self.min_clearance[i]):
            text += f", min clearance {self.min_clearance[i]:.2f} m"
        return text

    def vehicle_positions(self, i: int) -> np.ndarray:
        """(n + 1, 2): the start and the position after each of the n active steps."""
        return np.concatenate([self.start[i][None], self.position[i, : self.steps[i]]])

    def limits(self, indices) -> tuple[tuple[float, float], tuple[float, float]]:
        """x and y limits showing the roads, the vehicle tracks and the obstacles' starting discs."""
        xs, ys = [], []
        for i in indices:
            points = self.points[i]
            edges = self.road(i) or [points + side * LANE_WIDTH * vertex_normals(points) for side in (-1.0, 1.0)]
            vehicle = self.vehicle_positions(i)
            valid = self.valid[i]
            centres, radii = self.obstacle_start[i, valid], self.radius[i, valid]
            xs += [points[:, 0], vehicle[:, 0], centres[:, 0] - radii, centres[:, 0] + radii]
            ys += [edge[:, 1] for edge in edges] + [vehicle[:, 1], centres[:, 1] - radii, centres[:, 1] + radii]
        x, y = np.concatenate(xs), np.concatenate(ys)
        return (float(x.min()) - 4.0, float(x.max()) + 4.0), (float(y.min()) - 1.5, float(y.max()) + 1.5)


def _label(ax: Axes, key: str, text: str) -> str:
    """``text`` the first time ``key`` is drawn on ``ax``, else a label the legend skips."""
    seen = ax.__dict__.setdefault("_jaxavoid_labels", set())
    if key in seen:
        return "_nolegend_"
    seen.add(key)
    return text


def _draw_road(ax: Axes, points: np.ndarray, road=None) -> None:
    """The carriageway between the scenario's own edges, or, for an open area, the band of ± LANE_WIDTH around the
    path that the scenario builders place traffic in."""
    if road is None:
        normal = vertex_normals(points)
        left, right = points + LANE_WIDTH * normal, points - LANE_WIDTH * normal
        label = f"no road edges: path ± {LANE_WIDTH:g} m"
    else:
        left, right = road
        label = "road (the scenario's edges)"
    ax.fill(np.concatenate([left[:, 0], right[::-1, 0]]), np.concatenate([left[:, 1], right[::-1, 1]]),
            facecolor=_ROAD_FILL, edgecolor=_STYLE["road"]["color"], lw=_STYLE["road"]["lw"], zorder=0,
            label=_label(ax, "road", label))
    ax.plot(points[:, 0], points[:, 1], zorder=1, label=_label(ax, "path", "global path"), **_STYLE["path"])
    ax.plot(*points[-1], ls="none", zorder=6, label=_label(ax, "goal", "goal (end of the path)"), **_STYLE["goal"])


def _draw_obstacles(ax: Axes, data: _Recorded, i: int, steps: int) -> None:
    """Scenario i's valid obstacles: their discs at t = 0, and for those that move their tracks over ``steps``
    steps and their discs at the end."""
    for j in np.flatnonzero(data.valid[i]):
        start, radius = data.obstacle_start[i, j], data.radius[i, j]
        track = np.concatenate([start[None], data.obstacle_track[i, :steps, j]])
        ax.add_patch(Circle(start, radius, zorder=3, label=_label(ax, "obstacle", "obstacle at t = 0"),
                            **_STYLE["obstacle"]))
        if np.linalg.norm(track[-1] - start) > 0.05:
            ax.plot(track[:, 0], track[:, 1], zorder=2, label=_label(ax, "track", "obstacle track"),
                    **_STYLE["track"])
            ax.add_patch(Circle(track[-1], radius, zorder=3, label=_label(ax, "obstacle_end", "obstacle at the end"),
                                **_STYLE["obstacle_end"]))


def _draw_scenario(ax: Axes, data: _Recorded, i: int) -> None:
    steps = int(data.steps[i])
    _draw_road(ax, data.points[i], data.road(i))

    _draw_obstacles(ax, data, i, steps)

    vehicle = data.vehicle_positions(i)
    ax.plot(vehicle[:, 0], vehicle[:, 1], zorder=4, label=_label(ax, "vehicle", "vehicle"), **_STYLE["vehicle"])

    marks = np.arange(0, steps, ARROW_EVERY)
    if marks.size:
        subtarget = data.subtarget[i, marks]
        ax.plot(subtarget[:, 0], subtarget[:, 1], zorder=5,
                label=_label(ax, "subtarget", f"sub-target (every {ARROW_EVERY} steps)"), **_STYLE["subtarget"])
        origin, angle = vehicle[marks], data.direction[i, marks]  # the position from which each φ_s was chosen
        ax.quiver(origin[:, 0], origin[:, 1], ARROW_LENGTH * np.cos(angle), ARROW_LENGTH * np.sin(angle),
                  angles="xy", scale_units="xy", scale=1.0, width=0.0016, headwidth=4.0, headlength=4.5,
                  headaxislength=4.0, zorder=6, **_STYLE["arrow"])
        # quivers have no legend handle: an empty line with an arrow marker carries the entry
        ax.plot([], [], ls="none", marker=r"$\rightarrow$", ms=12, color=_STYLE["arrow"]["color"],
                label=_label(ax, "arrow", f"chosen direction φ_s (every {ARROW_EVERY} steps)"))

    outcome = data.outcome(i)
    label, style = _OUTCOMES[outcome]
    ax.plot(*vehicle[-1], ls="none", zorder=7, label=_label(ax, f"end:{outcome}", label), **style)


def _finish_axes(ax: Axes, limits) -> None:
    (x0, x1), (y0, y1) = limits
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]", fontsize=8, labelpad=1)
    ax.set_ylabel("y [m]", fontsize=8, labelpad=1)
    ax.tick_params(labelsize=7, pad=1.5)
    ax.grid(True, lw=0.3, color="0.8", zorder=0)


def _legend_entries(axes: Sequence[Axes]):
    """Handles and labels of all axes, each label once, in a fixed reading order."""
    entries = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    order = ["global path", "goal", "road", "vehicle", "sub-target", "chosen", "obstacle at t =", "obstacle track",
             "obstacle at the end", "end: goal", "end: collision", "end: timeout"]
    labels = sorted(entries, key=lambda label: next((k for k, prefix in enumerate(order) if label.startswith(prefix)),
                                                     len(order)))
    return [entries[label] for label in labels], labels


def plot_trajectories(scenarios, episode, *, indices=None, ax=None, title=None) -> list[Axes]:
    """Draw recorded episodes: road, vehicle track, obstacles and their tracks, sub-target and chosen directions.

    For each chosen scenario: the global path (dashed) and the road edges at ± 3.5 m along the path's normal; the
    vehicle's track from its start, with its end state marked (goal reached ★, collision ✖, timeout ■, also in
    the title); the obstacles at t = 0 as discs, with their tracks and their discs at the episode's end (valid rows
    only, steps until done only); the sub-target every 10 steps; and the chosen direction φ_s as a 3 m arrow from
    the vehicle's position every 10 steps.

    Args:
        scenarios: a batched Scenario, leaves (S, ...) (path.points (S, M, 2), obstacles (S, N, ...)).
        episode: the Episode of ``evaluate(scenarios, params, SimConfig(record=True))``: metrics (S,) and a
            Trajectory with leaves (S, H, ...) (obstacle_position (S, H, N, 2)).
        indices: the scenarios to draw (ints into the batch); default all S.
        ax: None for a new figure with one panel per chosen scenario, stacked, and a legend; one Axes to overlay
            all chosen scenarios on it; or a sequence of Axes, one per chosen scenario. On axes you pass, artists
            carry labels (each once per Axes) but no legend is added: call ``ax.legend()`` or ``fig.legend()``.
        title: a str for every panel (", scenario i" is appended when several share it), or a sequence of str,
            one per chosen scenario; the end state is appended. Default "scenario i".

    Returns:
        The list of Axes drawn on (``axes[0].figure`` is the figure).
    """
    data = _Recorded(scenarios, episode)
    chosen = list(range(data.count)) if indices is None else [int(i) for i in np.atleast_1d(indices)]
    if not chosen:
        raise ValueError("indices must select at least one scenario")
    for i in chosen:
        if not -data.count <= i < data.count:
            raise IndexError(f"scenario index {i} is out of range for a batch of S = {data.count}")
    chosen = [i % data.count for i in chosen]
    if isinstance(title, str) or title is None:
        titles = [title] * len(chosen)
        suffix = len(chosen) > 1 and title is not None
        titles = [f"{t}, scenario {i}" if suffix else (t or f"scenario {i}") for t, i in zip(titles, chosen,
                                                                                          strict=True)]
    else:
        titles = list(title)
        if len(titles) != len(chosen):
            raise ValueError(f"title must be a str or one str per chosen scenario ({len(chosen)}), got {len(titles)}")

    own_figure = ax is None
    if own_figure:
        limits = [data.limits([i]) for i in chosen]
        heights = [(PANEL_WIDTH - 0.6) * (y1 - y0) / (x1 - x0) + 0.65 for (x0, x1), (y0, y1) in limits]
        figure = new_figure(PANEL_WIDTH, sum(heights) + 0.7)
        axes = list(figure.subplots(len(chosen), 1, squeeze=False, gridspec_kw={"height_ratios": heights})[:, 0])
    elif isinstance(ax, Axes):
        axes = [ax] * len(chosen)
    else:
        axes = list(ax)
        if len(axes) != len(chosen):
            raise ValueError(f"ax must be one Axes or one per chosen scenario ({len(chosen)}), got {len(axes)}")

    for axis, i in zip(axes, chosen, strict=True):
        _draw_scenario(axis, data, i)
    distinct = list(dict.fromkeys(axes))
    for axis in distinct:
        mine = [i for a, i in zip(axes, chosen, strict=True) if a is axis]
        _finish_axes(axis, data.limits(mine))
        text = [f"{t}: {data.outcome_text(i)}" for a, t, i in zip(axes, titles, chosen, strict=True) if a is axis]
        axis.set_title("\n".join(text) if len(text) <= 3 else f"{len(text)} scenarios", fontsize=9, loc="left")
    if own_figure:
        handles, labels = _legend_entries(distinct)
        figure.legend(handles, labels, loc="outside upper center", ncol=min(6, len(labels)), fontsize=8,
                      frameon=False)
    return distinct


def _describe_obstacle(data: _Recorded, i: int) -> str:
    """'obstacle 30 m ahead, at rest' and the like, from the geometry of a one-obstacle scenario."""
    valid = np.flatnonzero(data.valid[i])
    if valid.size != 1:
        return f"{valid.size} obstacles"
    j = valid[0]
    points = data.points[i]
    tangent = points[-1] - points[0]
    tangent = tangent / max(np.linalg.norm(tangent), 1e-12)
    offset = data.obstacle_start[i, j] - data.start[i]
    ahead = float(offset @ tangent)
    steps = max(int(data.steps[i]), 1)
    velocity = (data.obstacle_track[i, steps - 1, j] - data.obstacle_start[i, j])
    moved = float(np.linalg.norm(velocity))
    if moved < 1e-6:
        motion = "at rest"
    else:
        along = abs(float(velocity @ tangent)) / moved
        motion = "driving along the road" if along > 0.9 else ("crossing the road" if along < 0.1 else "moving")
    return f"obstacle {ahead:.0f} m ahead, {motion}, r = {data.radius[i, j]:.1f} m"


def demo_figure(paper_scenarios, paper_episode, random_scenarios, random_episode, path, *,
                random_indices=None) -> str:
    """The demo's figure: one panel per paper-road scenario, then one per random scenario; saved as a PNG.

    Args:
        paper_scenarios: batched Scenario of the paper's road (leaves (S_p, ...)); one panel each.
        paper_episode: its Episode under ``SimConfig(record=True)`` (trajectory leaves (S_p, H, ...)).
        random_scenarios: the few random scenarios to show (leaves (S_r, ...), a handful: each is one panel).
        random_episode: their Episode under ``SimConfig(record=True)`` (trajectory leaves (S_r, H, ...)).
        path: where to write the PNG (a missing folder is created).
        random_indices: optional (S_r,) indices of the random scenarios in the batch they came from, for titles.

    Returns:
        ``path`` as a str.
    """
    paper, rand = _Recorded(paper_scenarios, paper_episode), _Recorded(random_scenarios, random_episode)
    if random_indices is None:
        random_indices = list(range(rand.count))
    random_indices = [int(i) for i in random_indices]
    if len(random_indices) != rand.count:
        raise ValueError(f"random_indices must hold one index per random scenario ({rand.count}), "
                         f"got {len(random_indices)}")
    panels = [(paper, i, f"Paper road {i + 1}/{paper.count}: {_describe_obstacle(paper, i)}")
              for i in range(paper.count)]
    panels += [(rand, i, f"Random road #{index}: {int(rand.valid[i].sum())} obstacles")
               for i, index in enumerate(random_indices)]
    limits = [data.limits([i]) for data, i, _ in panels]
    heights = [(PANEL_WIDTH - 0.6) * (y1 - y0) / (x1 - x0) + 0.75 for (x0, x1), (y0, y1) in limits]
    figure = new_figure(PANEL_WIDTH, sum(heights) + 1.0)
    axes = figure.subplots(len(panels), 1, squeeze=False, gridspec_kw={"height_ratios": heights})[:, 0]
    for axis, (data, i, text) in zip(axes, panels, strict=True):
        scenarios, episode = (paper_scenarios, paper_episode) if data is paper else (random_scenarios, random_episode)
        plot_trajectories(scenarios, episode, indices=[i], ax=axis, title=text)
    handles, labels = _legend_entries(list(axes))
    figure.legend(handles, labels, loc="outside upper center", ncol=min(6, len(labels)), fontsize=9, frameon=False,
                  title="jaxavoid demo: obstacle avoidance with a moving sub-target (default parameters)",
                  title_fontsize=12)
    return str(save(figure, path, DEMO_DPI))


# ---------------------------------------------------------------------------------------------- the comparison

METHOD_COLORS = {"paper": "tab:blue", "apf": "tab:purple", "dwa": "tab:olive", "direct": "tab:gray"}
METHOD_LABELS = {name: planner.description for name, planner in PLANNERS.items()}
_END_MARKERS = {"goal": "*", "collision": "X", "off road": "v", "timeout": "s"}


def paths_figure(scenarios, episodes: dict, titles: Sequence[str] | None = None) -> Figure:
    """Every method's track on each scenario (the path tests, like the paper's Figures 4–6), one panel each.

    Args:
        scenarios: a batched Scenario (S roads, one panel each).
        episodes: method name → its Episode on ``scenarios`` under ``SimConfig(record=True)``.
        titles: one str per scenario (default "scenario i").

    Each panel shows the road, the obstacles at t = 0 with their tracks (over the longest of the episodes) and
    their discs at that episode's end, and each method's vehicle track in its colour, its end marked by outcome
    (★ goal, ✖ collision, ■ timeout); the panel title gives each method's path length and minimum clearance.
    """
    recorded = {method: _Recorded(scenarios, episode) for method, episode in episodes.items()}
    first = next(iter(recorded.values()))
    titles = [f"scenario {i}" for i in range(first.count)] if titles is None else list(titles)
    if len(titles) != first.count:
        raise ValueError(f"titles must hold one str per scenario ({first.count}), got {len(titles)}")
    limits = []
    for i in range(first.count):
        each = [data.limits([i]) for data in recorded.values()]
        limits.append(((min(x[0] for x, _ in each), max(x[1] for x, _ in each)),
                       (min(y[0] for _, y in each), max(y[1] for _, y in each))))
    heights = [(PANEL_WIDTH - 0.6) * (y1 - y0) / (x1 - x0) + 0.9 for (x0, x1), (y0, y1) in limits]
    figure = new_figure(PANEL_WIDTH, sum(heights) + 1.0)
    axes = figure.subplots(first.count, 1, squeeze=False, gridspec_kw={"height_ratios": heights})[:, 0]
    for i, ax in enumerate(axes):
        _draw_road(ax, first.points[i], first.road(i))
        longest = max(recorded.values(), key=lambda data: int(data.steps[i]))
        _draw_obstacles(ax, longest, i, int(longest.steps[i]))
        summary = []
        for method, data in recorded.items():
            color = METHOD_COLORS.get(method, "0.3")
            vehicle = data.vehicle_positions(i)
            ax.plot(vehicle[:, 0], vehicle[:, 1], color=color, lw=1.6, zorder=4,
                    label=_label(ax, f"method:{method}", METHOD_LABELS.get(method, method)))
            outcome = data.outcome(i)
            ax.plot(*vehicle[-1], ls="none", marker=_END_MARKERS[outcome], ms=10, color=color, mec="black",
                    mew=0.6, zorder=7, label=_label(ax, f"end:{outcome}", _OUTCOMES[outcome][0]))
            path_length = float(np.sum(np.linalg.norm(np.diff(vehicle, axis=0), axis=1)))
            clearance = data.min_clearance[i]
            clearance_text = f", clearance {clearance:.2f} m" if math.isfinite(clearance) else ""
            summary.append(f"{METHOD_LABELS.get(method, method)}: {outcome}, {path_length:.1f} m{clearance_text}")
        _finish_axes(ax, limits[i])
        ax.set_title(f"{titles[i]} — " + "; ".join(summary), fontsize=9, loc="left")
    entries = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    figure.legend(list(entries.values()), list(entries), loc="outside upper center", ncol=min(6, len(entries)),
                  fontsize=9, frameon=False, title="Path tests: every method on the same obstacles",
                  title_fontsize=12)
    return figure


def response_figure(response, latency_samples: dict | None = None) -> Figure:
    """The response tests like the paper's Figure 3: reaction time and decision latency per method and distance.

    Args:
        response: the ``Comparison.response`` table (pandas), one row per method × kind × distance with
            ``reaction_time`` (s), ``first_threat_time``, ``outcome``, ``decision_latency_ms`` (median) and
            ``decision_latency_amortised_ms``.
        latency_samples: optional, method → (K, calls) single-decision timings in seconds, rows in the order of
            the table's rows for that method; adds interquartile bars to the latency panel.

    Top row: reaction time (simulated s) for each obstacle kind, grouped bars per distance, one bar per method;
    "no threat" / "no reaction" are written where the time is undefined, and a collision is marked ✖. Bottom row:
    the median single-vehicle latency (ms, log scale) and the amortised latency per vehicle in a batch (µs).
    """
    methods = list(dict.fromkeys(response["method"]))
    kinds = list(dict.fromkeys(response["kind"]))
    distances = list(dict.fromkeys(response["distance"]))
    figure = new_figure(12.0, 7.5)
    axes = figure.subplots(2, max(2, len(kinds)), squeeze=False)
    width = 0.8 / len(methods)
    positions = np.arange(len(distances))
    for column, kind in enumerate(kinds):
        ax = axes[0, column]
        rows = response[response["kind"] == kind]
        top = max(0.1, float(np.nanmax(np.append(rows["reaction_time"].to_numpy(dtype=float), 0.0))))
        for k, method in enumerate(methods):
            mine = rows[rows["method"] == method].set_index("distance").loc[distances]
            values = mine["reaction_time"].to_numpy(dtype=float)
            x = positions + (k - (len(methods) - 1) / 2) * width
            ax.bar(x, np.nan_to_num(values), width, color=METHOD_COLORS.get(method, "0.3"),
                   label=METHOD_LABELS.get(method, method))
            for xi, value, (_, row) in zip(x, values, mine.iterrows(), strict=True):
                if not math.isfinite(value):
                    text = "no threat" if not math.isfinite(row["first_threat_time"]) else "no reaction"
                    ax.text(xi, 0.02 * top, text, rotation=90, ha="center", va="bottom", fontsize=7)
                elif value == 0.0:
                    ax.text(xi, 0.02 * top, "0 (same step)", rotation=90, ha="center", va="bottom", fontsize=7)
                if row["outcome"] == "collision":
                    ax.plot(xi, 0.9 * top, marker="X", color="tab:red", mec="black", ms=8)
        ax.set_xticks(positions, [f"{d:g} m" for d in distances])
        ax.set_ylim(0.0, 1.1 * top)
        ax.set_xlabel("obstacle ahead when it appears", fontsize=9)
        ax.set_ylabel("reaction time [s, simulated]", fontsize=9)
        ax.set_title(f"Reaction time: {kind} (✖ = collision)", fontsize=10, loc="left")
        ax.grid(True, axis="y", lw=0.3, color="0.8")
    latency_ax, batch_ax = axes[1, 0], axes[1, 1]
    for k, method in enumerate(methods):
        rows = response[response["method"] == method].reset_index(drop=True)
        color = METHOD_COLORS.get(method, "0.3")
        x = np.arange(len(rows)) + (k - (len(methods) - 1) / 2) * width
        medians = rows["decision_latency_ms"].to_numpy(dtype=float)
        if latency_samples is not None and method in latency_samples:
            samples = 1e3 * np.asarray(latency_samples[method])
            low, high = np.percentile(samples, 25, axis=1), np.percentile(samples, 75, axis=1)
            error = np.stack([medians - low, high - medians]).clip(0.0)
        else:
            error = None
        latency_ax.bar(x, medians, width, color=color, yerr=error, capsize=2, label=METHOD_LABELS.get(method, method))
        amortised = 1e3 * float(rows["decision_latency_amortised_ms"].iloc[0])
        batch_ax.bar(k, amortised, 0.6, color=color)
        batch_ax.text(k, amortised, f"{amortised:.2f} µs", ha="center", va="bottom", fontsize=8)
    labels = [f"{row['kind'][:4]}. {row['distance']:g} m" for _, row in
              response[response["method"] == methods[0]].iterrows()]
    latency_ax.set_xticks(np.arange(len(labels)), labels, fontsize=8)
    latency_ax.set_yscale("log")
    latency_ax.set_ylabel("one decision, one vehicle [ms]", fontsize=9)
    latency_ax.set_title("Decision latency under jit: median, interquartile bars", fontsize=10, loc="left")
    latency_ax.grid(True, axis="y", which="both", lw=0.3, color="0.8")
    batch_ax.set_xticks(np.arange(len(methods)), [METHOD_LABELS.get(m, m) for m in methods], fontsize=9)
    batch_ax.set_ylabel("per vehicle in a batch [µs]", fontsize=9)
    batch_ax.set_title("Amortised decision latency (one vmap-ed call)", fontsize=10, loc="left")
    batch_ax.grid(True, axis="y", lw=0.3, color="0.8")
    for extra in axes[0, len(kinds):]:
        extra.set_visible(False)
    handles, names = axes[0, 0].get_legend_handles_labels()
    figure.legend(handles, names, loc="outside upper center", ncol=len(methods), fontsize=9, frameon=False,
                  title="Response tests on the paper's road (obstacle in view from t = 0)", title_fontsize=12)
    return figure
