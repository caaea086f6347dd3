"""Scenario families with a difficulty knob: batched, keyed generators of road scenes where free space is scarce.

Every family draws, per key, one scene on the same carriageway: a path of :data:`SUITE_ROAD_LENGTH` m along x with
a gentle lateral sine (amplitude ≤ :data:`CURVE_AMPLITUDE` m, wavelength 100–300 m, as in
:func:`jaxavoid.random_road`), :data:`PATH_POINTS` vertices, the ego lane (3.5 m) centred on the path and one lane
to its left (the passing / oncoming lane): edges 1.75 m right and 5.25 m left of the path
(:func:`jaxavoid.model.road.offset_edges`). Obstacles move at constant velocity (eq 10), :data:`CAPACITY` rows,
padding rows invalid; the vehicle starts on the path's first point at 9–11 m/s.

A family's difficulty is a table of five *levels* (:data:`LEVELS`), each row a few numbers (the *knob*, named in
:data:`KNOBS`); level 1 is the easiest. A suite may bring its own table for its family (``levels`` of
:func:`generate`; :data:`jaxavoid.suites.registry.SUITES`), so that a harder version of a family needs no new code.
Obstacles are placed in the road frame: at arc length s, lateral offset d (left positive) with P(s), P′(s) from
:func:`jaxavoid.model.path.point_at`, position P(s) + d·n(s) with n = (−P′_y, P′_x), velocity v_s·P′(s) + v_d·n(s).
Lateral offsets below use the lane frame: the ego lane's centre is d = 0, the passing lane's d = 3.5 m, the right
edge d = −1.75 m, the left edge d = 5.25 m.

Families (``family`` argument):

- ``dense``: traffic of every kind (parked, crossing, oncoming, same direction, as in ``random_road``); the knob is
  the obstacle count and the length of road they share (density);
- ``narrow``: parked cars alternating sides, a spacing Δs apart; the knob is the gap width w, the free width beside
  each car (a car on the right stands at d = 5.25 − w − r, one on the left at d = −1.75 + w + r), and Δs. The
  other side of each car is free too, 7 − w − 2r wide, so one car alone never leaves less than 3.5 − r ≈ 2.5 m for
  the vehicle's 2 m disc; what makes a passage hard is a short Δs, a slalom between cars on alternating sides;
- ``crossing``: several pedestrians crossing at random times: pedestrian i, at s_i, reaches the ego lane's centre
  at t_i = s_i / v_0 + u_i (u_i uniform in ±jitter; v_0 the start speed), from either side; the knob is their
  count, their speed and the jitter (a smaller jitter: timed closer to the vehicle's arrival);
- ``cutin``: same-direction cars in the passing lane, slower than the vehicle by Δv, each changing into the lane
  ahead: it reaches the ego lane's centre at t_c (2.5–4 s, staggered by 3 s per car) with a gap g to a vehicle that
  held v_0: s = g + Δv·t_c, v_d = −3.5 m / t_c (with eq 10 it keeps drifting right until it leaves the road); the
  knob is the number of cars, g and Δv;
- ``oncoming``: parked cars blocking the ego lane and oncoming cars in the passing lane, spaced along the road;
  the knob is the oncoming count, speed and spacing;
- ``urban``: each obstacle row of one of the four kinds parked (narrow), crossing, cut-in, oncoming, each drawn
  at that family's level; the knob is the count.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxavoid.core.validation import ValidationError, check_int, is_finite_number
from jaxavoid.model.dynamics import VehicleState
from jaxavoid.model.obstacles import Obstacles
from jaxavoid.model.path import make_path, point_at
from jaxavoid.model.road import offset_edges
from jaxavoid.model.scenarios import LANE_WIDTH, Scenario

SUITE_ROAD_LENGTH = 100.0  # m
PATH_POINTS = 9
CURVE_AMPLITUDE = 2.0  # m
CAPACITY = 8
LEFT_EDGE, RIGHT_EDGE = 1.5 * LANE_WIDTH, 0.5 * LANE_WIDTH  # m left / right of the path: the ego and passing lane
PASSING_LANE = LANE_WIDTH  # m, the passing lane's centre
START_SPEED = (9.0, 11.0)  # m/s

KNOBS = {
    "dense": ("count", "window"),
    "narrow": ("gap", "spacing"),
    "crossing": ("count", "speed_low", "speed_high", "jitter"),
    "cutin": ("count", "gap", "delta_v"),
    "oncoming": ("blockers", "count", "speed_low", "speed_high", "spacing"),
    "urban": ("count",),
}
"""Each family's knob: the names of its level's numbers (units in :data:`LEVELS`)."""

LEVELS = {
    # obstacles; metres of road they share, from s = 25 m
    "dense": ((2, 70.0), (3, 65.0), (5, 55.0), (6, 45.0), (8, 35.0)),
    # gap width w, m (the vehicle's disc is 2 m wide); spacing Δs between the cars, m
    "narrow": ((5.0, 25.0), (4.4, 25.0), (3.8, 25.0), (3.2, 25.0), (2.6, 25.0)),
    # pedestrians; speed range, m/s; timing jitter, s
    "crossing": ((2, 0.8, 1.4, 3.0), (3, 1.0, 1.7, 2.5), (4, 1.2, 2.0, 2.0), (5, 1.4, 2.3, 1.5), (6, 1.6, 2.6, 1.0)),
    # cars cutting in; gap at the cut-in, m; speed deficit Δv, m/s
    "cutin": ((1, 25.0, 1.0), (1, 18.0, 2.0), (2, 14.0, 3.0), (2, 10.0, 4.0), (3, 7.0, 5.0)),
    # parked cars in the ego lane; oncoming cars; their speed range, m/s; their spacing, m
    "oncoming": ((1, 1, 4.0, 6.0, 40.0), (1, 2, 5.0, 8.0, 32.0), (2, 3, 6.0, 10.0, 26.0), (2, 4, 7.0, 11.0, 22.0),
                 (2, 5, 8.0, 12.0, 18.0)),
    # obstacles, each of a kind drawn among parked, crossing, cut-in and oncoming
    "urban": ((4,), (5,), (6,), (7,), (8,)),
}
"""Each family's five levels (level 1 first), in the order of :data:`KNOBS`."""

FAMILIES = tuple(LEVELS)
LEVEL_COUNT = 5


def check_range(name: str, value, low: int, high: int) -> None:
    """An integer in [low, high], refused with a ValidationError naming ``name`` and the range."""
    check_int(name, value, low)
    if value > high:
        raise ValidationError(f"{name} must be an integer in [{low}, {high}], got {value!r}")


def check_levels(family: str, levels) -> None:
    """A level table for ``family``: :data:`LEVEL_COUNT` rows of ``len(KNOBS[family])`` finite numbers each."""
    width = len(KNOBS[family])
    shaped = (isinstance(levels, (tuple, list)) and len(levels) == LEVEL_COUNT
              and all(isinstance(row, (tuple, list)) and len(row) == width for row in levels))
    if not shaped or not all(is_finite_number(v) for row in levels for v in row):
        raise ValidationError(f"levels for family {family!r} must be {LEVEL_COUNT} rows of {width} finite numbers "
                              f"({', '.join(KNOBS[family])}), got {levels!r}")


def level_knobs(family: str, level: int, levels=None) -> dict[str, float]:
    """The knob of ``family`` at ``level`` (1–5) by name, from ``levels`` (a table like ``LEVELS[family]``) or the
    family's own :data:`LEVELS`; refused with a ValidationError otherwise."""
    if family not in LEVELS:
        raise ValidationError(f"family must be one of {list(FAMILIES)}, got {family!r}")
    check_range("level", level, 1, LEVEL_COUNT)
    if levels is None:
        levels = LEVELS[family]
    check_levels(family, levels)
    return dict(zip(KNOBS[family], (float(v) for v in levels[level - 1]), strict=True))


def generate(family: str, level: int, keys, levels=None) -> Scenario:
    """One scenario of ``family`` at ``level`` per key of ``keys`` (K,), in one vectorised call: a batched
    :class:`~jaxavoid.model.scenarios.Scenario` with K scenes, :data:`CAPACITY` obstacle rows, road edges on.
    ``levels`` replaces ``LEVELS[family]`` (a suite's own table); the other families (an urban scene's rows) keep
    their :data:`LEVELS`.

    Family and level are traced (one compilation serves every suite): each key's rows are drawn by every family's
    row generator and the scene keeps ``family``'s."""
    level_knobs(family, level, levels)
    if jnp.ndim(keys) != 1 or not jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        raise ValidationError(f"keys must be a 1-D array of typed PRNG keys, got shape {jnp.shape(keys)}")
    knobs = {f"{name}.{knob}": jnp.asarray(value, jnp.float32) for name in FAMILIES
             for knob, value in level_knobs(name, level, levels if name == family else None).items()}
    return _generate(keys, jnp.asarray(FAMILIES.index(family)), knobs)


@jax.jit
def _generate(keys, family, knobs):
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)
    return jax.vmap(lambda key: _one_scene(key, family, knobs, dtype))(keys)


def _family_knobs(knobs, name):
    return {n.split(".", 1)[1]: v for n, v in knobs.items() if n.startswith(name + ".")}


def _one_scene(key, family, knobs, dtype):
    k_path, k_speed, k_rows = jax.random.split(key, 3)
    path = _path(k_path, dtype)
    start_speed = jax.random.uniform(k_speed, (), dtype, *START_SPEED)
    drawn = {name: ROWS[name](k_rows, start_speed, _family_knobs(knobs, name), dtype) for name in FAMILIES
             if name != "urban"}
    drawn["urban"] = _urban_rows(k_rows, drawn, _family_knobs(knobs, "urban"))
    s, d, vs, vd, radius, number = (jnp.choose(family, [drawn[name][field] for name in FAMILIES], mode="clip")
                                    for field in range(6))
    base, tangent = jax.vmap(point_at, in_axes=(None, 0))(path, s)
    normal = jnp.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    valid = jnp.arange(CAPACITY) < number
    obstacles = Obstacles(
        position=jnp.where(valid[:, None], base + d[:, None] * normal, 0.0),
        velocity=jnp.where(valid[:, None], vs[:, None] * tangent + vd[:, None] * normal, 0.0),
        radius=jnp.where(valid, radius, 0.0).astype(dtype),
        valid=valid,
    )
    heading = jnp.arctan2(path.tangent[0, 1], path.tangent[0, 0])
    vehicle = VehicleState(x=path.points[0, 0], y=path.points[0, 1], heading=heading, speed=start_speed,
                           steer=jnp.zeros((), dtype))
    return Scenario(path=path, obstacles=obstacles, vehicle=vehicle, subtarget_s=jnp.full((), 7.0, dtype),
                    edges=offset_edges(path.points, LEFT_EDGE, RIGHT_EDGE))


def _path(key, dtype):
    """The gently curved path of :func:`jaxavoid.random_road`: y = a·(sin(2πx/λ + φ) − sin φ)."""
    k_amp, k_wave, k_phase = jax.random.split(key, 3)
    x = jnp.linspace(0.0, SUITE_ROAD_LENGTH, PATH_POINTS, dtype=dtype)
    wave = jax.random.uniform(k_wave, (), dtype, 100.0, 300.0)
    phase = jax.random.uniform(k_phase, (), dtype, 0.0, 2 * math.pi)
    amplitude = jax.random.uniform(k_amp, (), dtype, 0.0, CURVE_AMPLITUDE)
    return make_path(jnp.stack([x, amplitude * (jnp.sin(2 * math.pi * x / wave + phase) - jnp.sin(phase))], -1))


def _uniform(key, low, high, dtype, shape=(CAPACITY,)):
    return low + (high - low) * jax.random.uniform(key, shape, dtype)


def _side(key, dtype):
    """±1 per row: +1 the left, −1 the right."""
    return jnp.where(jax.random.bernoulli(key, 0.5, (CAPACITY,)), 1.0, -1.0).astype(dtype)


# Every row generator returns, per obstacle row (CAPACITY,): arc length s, lateral offset d, speeds along (v_s) and
# across (v_d) the road, radius, and the number of valid rows (a scalar).


def _dense_rows(key, start_speed, knobs, dtype):
    """Parked, crossing, oncoming and same-direction obstacles, ``count`` of them on [25, 25 + window] m."""
    k_kind, k_s, k_side, k_lat, k_speed, k_radius = jax.random.split(key, 6)
    kind = jax.random.randint(k_kind, (CAPACITY,), 0, 4)
    s = _uniform(k_s, 25.0, 25.0 + knobs["window"], dtype)
    side = _side(k_side, dtype)
    unit_lat, unit_speed, unit_radius = (jax.random.uniform(k, (CAPACITY,), dtype) for k in (k_lat, k_speed,
                                                                                             k_radius))
    parked, crossing, oncoming = kind == 0, kind == 1, kind == 2
    radius = jnp.where(parked, 0.8 + 0.4 * unit_radius, jnp.where(crossing, 0.3 + 0.3 * unit_radius, 1.0))
    parked_d = -RIGHT_EDGE + radius + (LEFT_EDGE + RIGHT_EDGE - 2 * radius) * unit_lat  # wholly on the road
    d = jnp.where(parked, parked_d, jnp.where(crossing, side * (3.0 + 5.0 * unit_lat) + jnp.where(
        side > 0, PASSING_LANE, 0.0), jnp.where(oncoming, PASSING_LANE, 0.0)))
    vs = jnp.where(parked | crossing, 0.0, jnp.where(oncoming, -(3.0 + 7.0 * unit_speed), 2.0 + 4.0 * unit_speed))
    vd = jnp.where(crossing, -side * (0.5 + 2.0 * unit_speed), 0.0)
    return s, d, vs, vd, radius, knobs["count"]


def _narrow_rows(key, start_speed, knobs, dtype):
    """Parked cars every ``spacing`` m (±2 m) from 22 m up to 95 m, alternating sides (the first one's side random),
    radius 0.9–1.1 m, gap ``gap`` ± 0.1 m (at most 7 m − 2r: the car stays wholly on the carriageway)."""
    k_first, k_s, k_radius, k_gap = jax.random.split(key, 4)
    first = jnp.where(jax.random.bernoulli(k_first), 1.0, -1.0)
    side = first * jnp.where(jnp.arange(CAPACITY) % 2 == 0, 1.0, -1.0)
    s = 22.0 + knobs["spacing"] * jnp.arange(CAPACITY) + _uniform(k_s, -2.0, 2.0, dtype)
    radius = _uniform(k_radius, 0.9, 1.1, dtype)
    width = LEFT_EDGE + RIGHT_EDGE
    gap = jnp.minimum(knobs["gap"] + _uniform(k_gap, -0.1, 0.1, dtype), width - 2 * radius)  # the car on the road
    d = jnp.where(side > 0, -RIGHT_EDGE + gap + radius, LEFT_EDGE - gap - radius)
    number = jnp.sum(s < SUITE_ROAD_LENGTH - 5.0)
    zero = jnp.zeros((CAPACITY,), dtype)
    return s, d, zero, zero, radius.astype(dtype), number


def _crossing_rows(key, start_speed, knobs, dtype):
    """``count`` pedestrians on [25, 90] m, each reaching the ego lane's centre at s / v_0 ± ``jitter``."""
    k_s, k_side, k_speed, k_jitter, k_radius = jax.random.split(key, 5)
    s = _uniform(k_s, 25.0, 90.0, dtype)
    side = _side(k_side, dtype)
    speed = _uniform(k_speed, knobs["speed_low"], knobs["speed_high"], dtype)
    meet = jnp.maximum(s / start_speed + _uniform(k_jitter, -knobs["jitter"], knobs["jitter"], dtype), 0.0)
    d = side * speed * meet  # from the side it walks away from: at d = 0 after `meet` seconds
    radius = _uniform(k_radius, 0.3, 0.5, dtype)
    return s, d, jnp.zeros((CAPACITY,), dtype), -side * speed, radius, knobs["count"]


def _cutin_rows(key, start_speed, knobs, dtype):
    """``count`` cars in the passing lane, each cutting in ``gap`` m ahead of a vehicle that held v_0."""
    k_time, k_gap, k_dv = jax.random.split(key, 3)
    cut = _uniform(k_time, 2.5, 4.0, dtype) + 3.0 * jnp.arange(CAPACITY)
    gap = knobs["gap"] + _uniform(k_gap, -2.0, 2.0, dtype)
    delta_v = knobs["delta_v"] + _uniform(k_dv, -0.5, 0.5, dtype)
    s = gap + delta_v * cut
    vs = start_speed - delta_v
    return s, jnp.full((CAPACITY,), PASSING_LANE, dtype), vs, -PASSING_LANE / cut, jnp.ones((CAPACITY,), dtype), \
        knobs["count"]


def _oncoming_rows(key, start_speed, knobs, dtype):
    """``blockers`` parked cars in the ego lane (30–45 m, 65–80 m), then ``count`` oncoming cars in the passing
    lane from 40 m on, ``spacing`` (±4 m) apart."""
    k_block, k_lat, k_s, k_speed = jax.random.split(key, 4)
    row = jnp.arange(CAPACITY)
    blocker = row < knobs["blockers"]
    block_s = jnp.where(row == 0, 30.0, 65.0) + _uniform(k_block, 0.0, 15.0, dtype)
    oncoming_index = row - knobs["blockers"]
    oncoming_s = 40.0 + knobs["spacing"] * oncoming_index + _uniform(k_s, -4.0, 4.0, dtype)
    s = jnp.where(blocker, block_s, oncoming_s)
    d = jnp.where(blocker, _uniform(k_lat, -0.25, 0.25, dtype), PASSING_LANE)
    vs = jnp.where(blocker, 0.0, -_uniform(k_speed, knobs["speed_low"], knobs["speed_high"], dtype))
    return s, d, vs, jnp.zeros((CAPACITY,), dtype), jnp.ones((CAPACITY,), dtype), knobs["blockers"] + knobs["count"]


def _urban_rows(key, drawn, knobs):
    """``count`` rows, each taken from the rows the narrow, crossing, cut-in and oncoming families drew at the same
    level (the kind drawn per row)."""
    names = ("narrow", "crossing", "cutin", "oncoming")
    kind = jax.random.randint(jax.random.fold_in(key, 6), (CAPACITY,), 0, len(names))
    picked = tuple(jnp.choose(kind, [drawn[name][field] for name in names], mode="clip") for field in range(5))
    return (*picked, knobs["count"])


ROWS = {"dense": _dense_rows, "narrow": _narrow_rows, "crossing": _crossing_rows, "cutin": _cutin_rows,
        "oncoming": _oncoming_rows}
