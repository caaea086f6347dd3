"""How much success a road allows: the earliest arrival of an idealised car, by space-time reachability.

The idealised car drives along the path's arc length s, never backwards, at a speed v ∈ [0, V] that changes by
at most a·Δt per step (a = a_max, accelerating or braking), and moves across the road at up to w while it moves
along it (no turning radius, no heading: a lane change is a sideways slide). It has to keep its disc (radius r_v)
inside the road's edges and keep ``margin`` (``static_margin`` for obstacles at rest) clear of every obstacle's
disc at every sampled time. A car whose trajectory meets these limits is one this car can follow, so the share of
roads it reaches by the horizon bounds from above the success of every planner that keeps those margins (up to
the sampling below), and a road it does not reach is one no such planner finishes in time.

**Cells.** s_k = k·Δs, d_m = d_min + m·Δd (d to the left of the path), speed levels v_u = u·Δv, u = 0 … U with
U = max(1, round(V/(a·Δt))), Δv = V/U, Δs = Δv·Δt (level u advances u cells a step), Δd = w·Δt/B. The centre
P(s_k) + d_m·n(s_k) (n the path's left normal) is *legal* when d_lo ≤ d_m ≤ d_hi = [r_v − e_R(P), e_L(P) − r_v]
(the edges' signed distances at the path point, :func:`~jaxavoid.model.road.side_edge_distances`: exact for edges
parallel to the path, as :func:`~jaxavoid.model.scenarios.random_road` builds them), and *free* at t_j when it is
legal and ‖centre − q_i(t_j)‖ ≥ r_i + r_v + margin_i for every valid obstacle, q_i(t) by the closed loop's own
:func:`~jaxavoid.sim.loop.obstacles_at`.

**Reachability.** R_j(k, m, u) holds when the car can be in cell (k, m) at level u at t_j = j·Δt. It starts at
(0, the offset nearest 0, ⌈v_0/Δv⌉ capped at U). One step of ``lax.scan``:

    R_{j+1}(k, m, u') = free_{j+1}(k, m) ∧ ⋁_{|u − u'| ≤ 1} ⋁_{|m − m'| ≤ B·[u' ≥ 1]} R_j(k − u', m', u),

the step's advance taken at its end speed, and no sideways move at rest. The arrival is the first t_j at which
the goal cell (the first s_k ≥ L) holds a level with |d_m| ≤ ``finish_half_width`` (the finish line's reach).

**What the sampling allows.** Free cells are tested at the grid points and sampled times alone. In one step the
car advances at most V·Δt and an obstacle moves by its speed times Δt; a disc can be jumped whole only if the two
together exceed its blocked span 2·(r_i + r_v + margin_i): 4.1 m against ≥ 4.3 m for two cars at 10 m/s with
Δt = 0.2 s and a 0.15 m margin, 2.6 m against ≥ 2.9 m for a pedestrian. The grid's spacing (0.16 m along, 0.2 m
across at the defaults) shifts each clearance by at most half a cell's diagonal.

Shapes: one scenario (vmap for a batch), obstacles N rows; the grid is static: S cells along, D across, U + 1
levels, T steps.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.validation import NON_NEGATIVE, POSITIVE, ValidationError, check_float, check_int
from jaxavoid.model.params import SimConfig
from jaxavoid.model.path import extended_point
from jaxavoid.model.road import side_edge_distances
from jaxavoid.model.scenarios import Scenario
from jaxavoid.sim.loop import obstacles_at


def cruise_speed(tracking) -> float:
    """The paper's cruise speed k_v·ρ*, where ρ* solves k_v·ρ* = v_n·e^(−α·ρ*) (eq 3 and 7 in equilibrium: the
    sub-target's speed equals the tracking law's), m/s. Bisection on the host: the left side rises from 0 and the
    right one falls, so the root is unique."""
    gain, nominal, alpha = float(tracking.speed_gain), float(tracking.nominal_speed), float(tracking.alpha)
    low, high = 0.0, nominal / gain
    for _ in range(80):
        middle = 0.5 * (low + high)
        if gain * middle < nominal * math.exp(-alpha * middle):
            low = middle
        else:
            high = middle
    return gain * 0.5 * (low + high)


@dataclasses.dataclass(frozen=True)
class Grid:
    """The idealised car and its sampling (module docstring).

    Attributes:
        speed: V, m/s.  accel: a, m/s² (both ways).  lateral_speed: w, m/s.
        margin: clearance kept to moving obstacles beyond touching, m.  static_margin: the same for obstacles at
            rest (a squeeze past a parked car keeps less).
        dt: Δt, s.  lateral_cells_per_step: B.  lateral_range: (d_min, d_max), the offsets sampled, m.
        steps: T (the latest time is T·Δt).  cells: S along s (past the longest path).
    """

    speed: float
    accel: float
    lateral_speed: float
    margin: float
    static_margin: float
    dt: float
    lateral_cells_per_step: int
    lateral_range: tuple[float, float]
    steps: int
    cells: int

    @property
    def levels(self) -> int:
        """U: the top speed level."""
        return max(1, round(self.speed / (self.accel * self.dt)))

    @property
    def spacing(self) -> float:
        """Δs = Δv·Δt, m."""
        return self.speed / self.levels * self.dt

    @property
    def lateral_spacing(self) -> float:
        """Δd = w·Δt/B, m."""
        return self.lateral_speed * self.dt / self.lateral_cells_per_step

    @property
    def offsets(self) -> np.ndarray:
        """(D,) the sampled offsets d_m, m: a multiple of Δd, so that 0 is one of them."""
        low, high = self.lateral_range
        step = self.lateral_spacing
        return (np.arange(math.ceil(low / step - 1e-9), math.floor(high / step + 1e-9) + 1) * step).astype(
            np.float32)


def make_grid(path_length: float, speed: float, duration: float, *, accel: float = 4.0,
              lateral_speed: float = 1.0, margin: float = 0.5, static_margin: float | None = None,
              dt: float = 0.2, lateral_cells_per_step: int = 1,
              lateral_range: tuple[float, float] = (-1.0, 4.5)) -> Grid:
    """A :class:`Grid` for paths up to ``path_length`` m over ``duration`` s (``static_margin`` defaults to
    ``margin``). Refused on the host (:class:`~jaxavoid.core.validation.ValidationError`, naming the field) when a
    value is out of range."""
    static_margin = margin if static_margin is None else static_margin
    for name, value, unit in (("path_length", path_length, "m"), ("speed", speed, "m/s"), ("duration", duration, "s"),
                              ("accel", accel, "m/s²"), ("lateral_speed", lateral_speed, "m/s"), ("dt", dt, "s")):
        check_float(name, value, POSITIVE, unit=unit)
    for name, value in (("margin", margin), ("static_margin", static_margin)):
        check_float(name, value, NON_NEGATIVE, unit="m")
    check_int("lateral_cells_per_step", lateral_cells_per_step, 1)
    if not (len(lateral_range) == 2 and lateral_range[0] <= 0.0 <= lateral_range[1]):
        raise ValidationError(f"lateral_range must be (low, high) with low <= 0 <= high, got {lateral_range!r}")
    grid = Grid(speed=float(speed), accel=float(accel), lateral_speed=float(lateral_speed), margin=float(margin),
                static_margin=float(static_margin), dt=float(dt), lateral_cells_per_step=lateral_cells_per_step,
                lateral_range=(float(lateral_range[0]), float(lateral_range[1])),
                steps=int(math.ceil(duration / dt - 1e-9)), cells=0)
    return dataclasses.replace(grid, cells=int(math.ceil(path_length / grid.spacing)) + 2)


def cross_sections(scenario: Scenario, grid: Grid, vehicle_radius):
    """Cell centres P(s_k) + d_m·n(s_k) (S, D, 2) and whether each is legal (S, D) between the edges (every cell
    without edges)."""
    s = jnp.arange(grid.cells, dtype=jnp.float32) * grid.spacing
    points, tangents = jax.vmap(lambda si: extended_point(scenario.path, si))(s)
    normals = jnp.stack([-tangents[:, 1], tangents[:, 0]], axis=-1)
    offsets = jnp.asarray(grid.offsets)
    centres = points[:, None, :] + offsets[None, :, None] * normals[:, None, :]
    if scenario.edges is None:
        return centres, jnp.ones(centres.shape[:2], bool)
    rooms = jax.vmap(lambda point: side_edge_distances(scenario.edges, point))(points)  # (S, 2): left, right
    legal = (offsets[None, :] >= vehicle_radius - rooms[:, 1:2]) & (offsets[None, :] <= rooms[:, 0:1] - vehicle_radius)
    return centres, legal


def free_cells(centres, legal, obstacles, reach):
    """(S, D) bool: the legal cells whose centres (S, D, 2) keep at least ``reach`` (N,) (r_i + r_v + margin_i)
    from every valid obstacle centre."""
    dx = centres[:, :, None, 0] - obstacles.position[None, None, :, 0]
    dy = centres[:, :, None, 1] - obstacles.position[None, None, :, 1]
    near = obstacles.valid[None, None, :] & (dx * dx + dy * dy < (reach * reach)[None, None, :])
    return legal & ~jnp.any(near, axis=-1)


def _shifted(array, shift, axis):
    """``array`` moved ``shift`` cells toward higher indices along ``axis`` (negative: lower), zeros shifted in."""
    size = array.shape[axis]
    if shift == 0:
        return array
    if abs(shift) >= size:
        return jnp.zeros_like(array)
    pad = [(0, 0)] * array.ndim
    if shift > 0:
        pad[axis] = (shift, 0)
        return jnp.pad(jax.lax.slice_in_dim(array, 0, size - shift, axis=axis), pad)
    pad[axis] = (0, -shift)
    return jnp.pad(jax.lax.slice_in_dim(array, -shift, size, axis=axis), pad)


def reach_step(reach, free, lateral_cells: int):
    """One step of the recursion (module docstring): ``reach`` (U + 1, S, D) → (U + 1, S, D), ``free`` (S, D)."""
    levels = reach.shape[0]
    from_below = jnp.concatenate([jnp.zeros_like(reach[:1]), reach[:-1]])
    from_above = jnp.concatenate([reach[1:], jnp.zeros_like(reach[:1])])
    entering = reach | from_below | from_above  # (U + 1, S, D): levels u' reachable from |u − u'| ≤ 1
    rows = []
    for level in range(levels):
        moved = _shifted(entering[level], level, 0)
        if level > 0:
            spread = moved
            for shift in range(1, lateral_cells + 1):
                spread = spread | _shifted(moved, shift, 1) | _shifted(moved, -shift, 1)
            moved = spread
        rows.append(moved & free)
    return jnp.stack(rows)


def arrival_time(scenario: Scenario, grid: Grid, vehicle_radius, finish_half_width, sim_dt: float = SimConfig.dt):
    """The idealised car's earliest arrival at the path's end, s (+inf when it does not arrive within
    ``grid.steps``·Δt): one scenario, traceable (vmap over a batch). ``sim_dt``: the closed loop's Δt, by which
    lane cars' positions are indexed (``grid.dt`` is a whole number of them)."""
    ratio = round(grid.dt / sim_dt)
    centres, legal = cross_sections(scenario, grid, vehicle_radius)
    offsets = jnp.asarray(grid.offsets)
    goal = jnp.minimum(jnp.ceil(scenario.path.arc_length[-1] / grid.spacing).astype(jnp.int32), grid.cells - 1)
    finishing = jnp.abs(offsets) <= finish_half_width
    initial = scenario.obstacles
    at_rest = jnp.all(initial.velocity == 0.0, axis=-1)
    if scenario.lanes is not None:
        at_rest = at_rest & ~scenario.lanes.follows
    reach_distance = initial.radius + vehicle_radius + jnp.where(at_rest, grid.static_margin, grid.margin)

    def step(reach, j):
        time = j.astype(jnp.float32) * grid.dt
        obstacles = obstacles_at(scenario, initial.position + initial.velocity * time, j * ratio, sim_dt)
        reach = reach_step(reach, free_cells(centres, legal, obstacles, reach_distance), grid.lateral_cells_per_step)
        return reach, jnp.any(reach[:, goal] & finishing[None, :])

    level = jnp.minimum(jnp.ceil(scenario.vehicle.speed / (grid.speed / grid.levels) - 1e-4), grid.levels)
    start = ((jnp.arange(grid.levels + 1)[:, None, None] == level.astype(jnp.int32))
             & (jnp.arange(grid.cells)[None, :, None] == 0)
             & (jnp.abs(offsets) == jnp.min(jnp.abs(offsets)))[None, None, :])
    _, arrived = jax.lax.scan(step, start, jnp.arange(1, grid.steps + 1))
    return jnp.where(jnp.any(arrived), (jnp.argmax(arrived) + 1).astype(jnp.float32) * grid.dt, jnp.inf)


# One compilation per grid and chunk shape, shared by every call: the grid is static (a frozen, hashable dataclass),
# the vehicle's radius and the finish line's reach are traced.
@functools.partial(jax.jit, static_argnums=1)
def _batched_arrivals(scenarios: Scenario, grid: Grid, vehicle_radius, finish_half_width):
    return jax.vmap(lambda scenario: arrival_time(scenario, grid, vehicle_radius, finish_half_width))(scenarios)


def arrival_times(scenarios: Scenario, grid: Grid, vehicle_radius: float, finish_half_width: float,
                  chunk: int = 128, progress=None) -> np.ndarray:
    """(S,) the earliest arrival of each scenario of a batch (:func:`arrival_time`), in chunks of ``chunk``
    scenarios under one compilation (the last chunk padded with its final scenario). ``progress``: called with
    the number of scenarios done after each chunk."""
    count = int(scenarios.path.points.shape[0])
    radius, reach = jnp.float32(vehicle_radius), jnp.float32(finish_half_width)
    out = np.empty(count, np.float32)
    for begin in range(0, count, chunk):
        index = np.minimum(np.arange(begin, begin + chunk), count - 1)
        part = jax.tree_util.tree_map(lambda leaf, rows=index: leaf[rows], scenarios)
        times = np.asarray(_batched_arrivals(part, grid, radius, reach))
        done = min(chunk, count - begin)
        out[begin:begin + done] = times[:done]
        if progress is not None:
            progress(done)
    return out
