"""Property-based tests (hypothesis) over the public API.

- Valid generated scenes, road edges included (curved paths, 0–3 obstacles anywhere near the road, radii from 0,
  any start speed, heading and steering angle in range), give finite metrics (NaN and inf only where
  :class:`jaxavoid.Metrics` documents them), exactly one outcome, and the invariances of test_invariants.py with
  its helpers: a rigid motion of the scene moves the trajectory with it and changes no metric, a permutation of
  the obstacle rows changes nothing but the row named by ``collision_obstacle``, junk in the invalid padding rows
  changes nothing; random roads are determined by their key.
- Every field's invalid values (out of range, NaN, ±inf, beyond float32's range such as 1e39, the wrong type or
  shape) give a :class:`jaxavoid.ValidationError` naming the field, from the host checks, never an exception from
  inside JAX or NumPy: Params, SimConfig, ``from_arrays``, ``random_road`` and a Scenario's own arrays.
- Every command's bad options and files give exit status 2, one error line and no traceback, and create nothing.

CI runs the ``ci`` profile: derandomised (the same examples every run), few examples, no deadline. Every rollout
has one shape (a batch of 4 scenes, 4 obstacle rows, 16 path points, 15 edge segments a side, 60 steps, float64
for the tight rigid-motion tolerances), so the closed loop compiles once and no example recompiles (checked).
``sweeps/fuzz.py`` runs the same tests under the ``fuzz`` profile (random, not derandomised) with many more
examples (``JAXAVOID_FUZZ_ROLLOUT``, ``_HOST``, ``_CLI`` per test) and counts the cases (:data:`CASES`). The
profile is chosen by ``JAXAVOID_HYPOTHESIS_PROFILE`` (default ``ci``).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import io
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxavoid as ja
from jaxavoid.core.validation import ANY, FLOAT32_MAX, MAX_SEED, NON_NEGATIVE, POSITIVE, Interval
from jaxavoid.model.params import PARAM_GROUPS
from jaxavoid.model.road import RoadEdges
from jaxavoid.model.scenarios import STEER_RANGE
from jaxavoid.sim import loop
from tests.test_invariants import (
    METRIC_NAMES,
    ROW_FREE_METRICS,
    assert_metrics_close,
    check_rigid_motion,
    numpy_tree,
    rigid_motion,
)

_COMMON = {"deadline": None, "database": None, "print_blob": True,
           "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.function_scoped_fixture]}
settings.register_profile("ci", derandomize=True, **_COMMON)
settings.register_profile("fuzz", derandomize=False, **_COMMON)
PROFILE = os.environ.get("JAXAVOID_HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)
# examples per test: rollouts are the expensive cases, host-side refusals the cheap ones
EXAMPLES = {"ci": {"rollout": 6, "host": 40, "cli": 12},
            "fuzz": {kind: int(os.environ.get(f"JAXAVOID_FUZZ_{kind.upper()}", default))
                     for kind, default in (("rollout", 150), ("host", 1700), ("cli", 150))}}[PROFILE]
CASES: collections.Counter = collections.Counter()  # what ran, by kind: sweeps/fuzz.py prints it

CAPACITY, POINTS, SCENES, HORIZON = 4, 16, 4, 60
CONFIG = ja.SimConfig(horizon=HORIZON, obstacle_capacity=CAPACITY, record=True)


def one_device():
    return jax.devices()[:1]


# ------------------------------------------------------------------------------------------------ valid scenes


def normals(points: np.ndarray) -> np.ndarray:
    """Unit left normals of a polyline at its points (central differences)."""
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


@st.composite
def scene_arrays(draw) -> dict:
    """from_arrays keywords of one valid scene with edges: a curved road, 0–3 obstacles near it."""
    finite = {"allow_nan": False, "allow_infinity": False}
    length = draw(st.floats(20.0, 150.0, **finite))
    amplitude = draw(st.floats(0.0, 6.0, **finite))
    wavelength = draw(st.floats(60.0, 300.0, **finite))
    x = np.linspace(0.0, length, POINTS)
    points = np.stack([x, amplitude * np.sin(2 * np.pi * x / wavelength)], axis=1)
    normal = normals(points)
    left, right = draw(st.floats(1.5, 8.0, **finite)), draw(st.floats(1.5, 8.0, **finite))
    count = draw(st.integers(0, CAPACITY - 1))  # at least one padding row
    along = np.array([draw(st.floats(3.0, length, **finite)) for _ in range(count)])
    lateral = np.array([draw(st.floats(-right - 3.0, left + 3.0, **finite)) for _ in range(count)])
    rows = np.interp(along, x, np.arange(POINTS)).round().astype(int)
    position = points[rows] + normal[rows] * lateral[:, None] if count else np.zeros((0, 2))
    velocity = np.array([[draw(st.floats(-8.0, 8.0, **finite)), draw(st.floats(-3.0, 3.0, **finite))]
                         for _ in range(count)]).reshape(count, 2)
    radius = np.array([draw(st.floats(0.0, 2.0, **finite)) for _ in range(count)])
    tangent = points[1] - points[0]
    return {"path_points": points, "obstacle_position": position, "obstacle_velocity": velocity,
            "obstacle_radius": radius, "capacity": CAPACITY, "start_speed": draw(st.floats(0.0, 15.0, **finite)),
            "start_heading": math.atan2(tangent[1], tangent[0]) + draw(st.floats(-0.6, 0.6, **finite)),
            "start_steer": draw(st.floats(-0.45, 0.45, **finite)), "subtarget_s": draw(st.floats(0.0, 12.0, **finite)),
            "left_edge": points + normal * left, "right_edge": points - normal * right,
            "edge_capacity": POINTS - 1}


def batch_of(scenario) -> ja.Scenario:
    return ja.stack_scenarios([scenario])


def permuted(batch, permutation) -> ja.Scenario:
    order = np.asarray(permutation)
    obstacles = batch.obstacles
    return dataclasses.replace(batch, obstacles=ja.Obstacles(*(jnp.asarray(np.asarray(leaf)[:, order]) for leaf in (
        obstacles.position, obstacles.velocity, obstacles.radius, obstacles.valid))))


def with_junk(batch) -> ja.Scenario:
    """Large, fast obstacles on top of the vehicle in every invalid row."""
    obstacles = batch.obstacles
    invalid = ~np.asarray(obstacles.valid)
    start = np.asarray(batch.vehicle.position)[:, None, :]
    position = np.where(invalid[..., None], start + np.array([3.0, 0.5]), np.asarray(obstacles.position))
    velocity = np.where(invalid[..., None], np.array([-20.0, 4.0]), np.asarray(obstacles.velocity))
    radius = np.where(invalid, 6.0, np.asarray(obstacles.radius))
    dtype = obstacles.position.dtype
    return dataclasses.replace(batch, obstacles=ja.Obstacles(jnp.asarray(position, dtype), jnp.asarray(velocity, dtype),
                                                             jnp.asarray(radius, dtype), obstacles.valid))


def moved(batch, angle: float, shift) -> ja.Scenario:
    """test_invariants' rigid motion, and the road edges moved with it."""
    out = rigid_motion(batch, angle, shift)
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])

    def move(points):
        return jnp.asarray(np.asarray(points, np.float64) @ rotation.T + np.asarray(shift), points.dtype)

    edges = batch.edges
    return dataclasses.replace(out, edges=RoadEdges(move(edges.start), move(edges.end), edges.valid))


def take(tree, index: int):
    return jax.tree_util.tree_map(lambda leaf: leaf[index:index + 1], tree)


# Non-finite values a metric may hold, from the Metrics docstring: "did not happen" is NaN, "no obstacle" +inf.
MAY_BE_NAN = {"reaction_time", "first_threat_time"}
MAY_BE_INF = {"min_ttc"}


def check_metrics(metrics, valid_rows: np.ndarray) -> None:
    """Finite metrics (NaN and inf only where documented) and exactly one outcome, per scene."""
    outcomes = sum(np.asarray(getattr(metrics, name), int) for name in ("success", "collision", "timeout", "off_road"))
    np.testing.assert_array_equal(outcomes, 1, err_msg="success + collision + timeout + off_road")
    success = np.asarray(metrics.success)
    for name in METRIC_NAMES:
        values = np.asarray(getattr(metrics, name))
        if values.dtype.kind in "biu":
            continue
        nan, inf = np.isnan(values), np.isposinf(values)
        assert not np.any(np.isneginf(values)), f"{name} is -inf"
        if name == "time_to_goal":
            np.testing.assert_array_equal(nan, ~success, err_msg="time_to_goal is NaN exactly without success")
            continue
        if name == "min_clearance":
            np.testing.assert_array_equal(inf, ~valid_rows.any(axis=1), err_msg="min_clearance is inf exactly "
                                          "without obstacles")
            assert not np.any(nan), name
            continue
        assert name in MAY_BE_NAN or not np.any(nan), f"{name} is NaN: {values}"
        assert name in MAY_BE_INF or not np.any(inf), f"{name} is inf: {values}"


_COMPILED: set = set()  # the signatures (tree structure, leaf shapes and dtypes) evaluate has been called with


def evaluate_once_compiled(batch):
    """evaluate on one device; a second call with the signature of an earlier one may not compile again (scenes
    with lane traffic and scenes without are two pytree structures, each compiled once)."""
    leaves, structure = jax.tree_util.tree_flatten(batch)
    signature = (structure, tuple((np.shape(leaf), np.asarray(leaf).dtype.str) for leaf in leaves))
    before = loop._evaluate_jit._cache_size()
    episode = numpy_tree(ja.evaluate(batch, config=CONFIG, devices=one_device()))
    if signature in _COMPILED:
        assert loop._evaluate_jit._cache_size() == before, "an example recompiled evaluate"
    _COMPILED.add(signature)
    return episode


@settings(max_examples=EXAMPLES["rollout"])
@given(arrays=scene_arrays(), permutation=st.permutations(range(CAPACITY)),
       angle=st.floats(-math.pi, math.pi), shift=st.tuples(st.floats(-300.0, 300.0), st.floats(-300.0, 300.0)))
def test_generated_scenes_are_finite_single_outcome_and_invariant(arrays, permutation, angle, shift):
    CASES["rollout"] += 1
    with jax.enable_x64(True):
        base = batch_of(ja.from_arrays(**arrays))
        batch = ja.concatenate_scenarios([base, permuted(base, permutation), with_junk(base),
                                          moved(base, angle, shift)])
        episode = evaluate_once_compiled(batch)
    valid = np.asarray(base.obstacles.valid)
    check_metrics(episode.metrics, np.repeat(valid, SCENES, axis=0))
    original = take(episode, 0)
    # permutation: new row j is old row permutation[j]
    assert_metrics_close(original.metrics, take(episode, 1).metrics, rtol=1e-9, atol=1e-9, names=ROW_FREE_METRICS,
                         context="permuted rows: ")
    hit = int(episode.metrics.collision_obstacle[1])
    assert (permutation[hit] if hit >= 0 else -1) == int(episode.metrics.collision_obstacle[0])
    assert_metrics_close(original.metrics, take(episode, 2).metrics, rtol=0, atol=0, context="junk padding: ")
    check_rigid_motion(original, take(episode, 3), angle, shift, position_atol=1e-6, heading_atol=1e-7,
                       metric_rtol=1e-7, metric_atol=1e-7)


@settings(max_examples=EXAMPLES["rollout"])
@given(seed=st.integers(0, MAX_SEED - 1))
def test_random_roads_are_determined_by_their_key(seed):
    CASES["rollout"] += 1
    with jax.enable_x64(True):
        # the options are static arguments of the generator (a new value compiles it again): only the key varies
        options = {"capacity": CAPACITY, "road": True, "num_obstacles": (0, CAPACITY), "road_length": 60.0}
        first, again = (ja.random_road(jax.random.key(seed), SCENES, **options) for _ in range(2))
        other = ja.random_road(jax.random.key(seed + 1), SCENES, **options)
        for a, b in zip(jax.tree_util.tree_leaves(first), jax.tree_util.tree_leaves(again), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert not np.array_equal(np.asarray(first.path.points), np.asarray(other.path.points))
        episode, repeat = evaluate_once_compiled(first), evaluate_once_compiled(again)
    check_metrics(episode.metrics, np.asarray(first.obstacles.valid))
    assert_metrics_close(episode.metrics, repeat.metrics, rtol=0, atol=0, context="same key: ")


# ------------------------------------------------------------------------------------------- invalid values


def out_of(allowed: Interval):
    """Numbers outside ``allowed`` or not finite in float32: NaN, ±inf, beyond ±FLOAT32_MAX, and past each end."""
    finite = {"allow_nan": False, "allow_infinity": False}
    huge = st.floats(min_value=FLOAT32_MAX * 1.0001, max_value=1e300, **finite)
    options = [st.sampled_from([math.nan, math.inf, -math.inf]), huge, huge.map(lambda v: -v)]
    if allowed.low is not None:
        options.append(st.floats(min_value=allowed.low - 1e6, max_value=allowed.low, exclude_max=not allowed.low_open,
                                 **finite))
    if allowed.high is not None:
        options.append(st.floats(min_value=allowed.high, max_value=allowed.high + 1e6,
                                 exclude_min=not allowed.high_open, **finite))
    return st.one_of(options)


NOT_NUMBERS = st.sampled_from(["fast", "", b"\x00", 1j, object()])
PARAM_FIELDS = [(f"{group}.{field.name}", field.metadata["allowed"])
                for group, kind in PARAM_GROUPS.items() for field in dataclasses.fields(kind)]


FLOAT_CONFIG = ja.SimConfig(horizon=HORIZON, obstacle_capacity=CAPACITY)  # float32, the default
ROAD = [[0.0, 0.0], [50.0, 0.0]]
GOOD = {"path_points": ROAD, "obstacle_position": [[20.0, 1.0]], "obstacle_velocity": [[0.0, -0.5]],
        "obstacle_radius": [1.0], "capacity": CAPACITY, "left_edge": [[0.0, 3.0], [50.0, 3.0]],
        "right_edge": [[0.0, -2.0], [50.0, -2.0]]}


@functools.cache
def good_batch() -> ja.Scenario:
    return ja.stack_scenarios([ja.from_arrays(**GOOD)] * 2)


def refused(name: str, call) -> None:
    """``call()`` raises a ValidationError whose message names ``name`` (and nothing else escapes)."""
    CASES["refusal"] += 1
    with pytest.raises(ja.ValidationError) as error:
        call()
    assert name in str(error.value), f"the error does not name {name}: {error.value}"


def replace_one(data, array, bad) -> np.ndarray:
    """``array`` as float64 with one drawn element replaced by ``bad``."""
    array = np.array(array, dtype=np.float64)
    index = data.draw(st.integers(0, array.size - 1))
    array.reshape(-1)[index] = bad
    return array


@settings(max_examples=EXAMPLES["host"])
@given(data=st.data())
def test_every_parameter_refuses_its_invalid_values(data):
    name, allowed = data.draw(st.sampled_from(PARAM_FIELDS), label="field")
    value = data.draw(st.one_of(out_of(allowed), NOT_NUMBERS), label="value")
    refused(name, lambda: ja.evaluate(good_batch(), ja.Params().replace(**{name: value}), FLOAT_CONFIG))
    # one bad set among good ones in a stacked batch, when the value is still bad once stacked (as float32: -1e-250
    # becomes -0.0, a valid radius)
    if isinstance(value, float) and math.isfinite(value) and abs(value) <= FLOAT32_MAX \
            and allowed.violated(np.float32(value)):
        stacked = ja.stack_params([ja.Params(), ja.Params().replace(**{name: value})])
        refused(name, lambda: ja.evaluate(good_batch(), stacked, FLOAT_CONFIG))


@settings(max_examples=EXAMPLES["host"])
@given(data=st.data())
def test_a_positive_value_that_is_zero_in_float32_is_refused(data):
    """1e-50 > 0 in float64, but the float32 the device computes with is 0: a zero wheelbase, gain or time step."""
    name = data.draw(st.sampled_from([n for n, allowed in PARAM_FIELDS if allowed.low == 0.0 and allowed.low_open]))
    value = data.draw(st.floats(min_value=1e-300, max_value=1e-46))
    refused(name, lambda: ja.evaluate(good_batch(), ja.Params().replace(**{name: value}), FLOAT_CONFIG))
    refused("config.dt", lambda: ja.SimConfig(dt=value))


@settings(max_examples=EXAMPLES["host"])
@given(theta_mid=st.floats(0.01, 2 * math.pi, exclude_max=True), excess=st.floats(0.0, 1.0))
def test_theta_min_at_or_above_theta_mid_is_refused(theta_mid, excess):
    theta_min = min(theta_mid + excess, 2 * math.pi)
    params = ja.Params().replace(**{"planner.theta_min": theta_min, "planner.theta_mid": theta_mid})
    refused("planner.theta_min must be < planner.theta_mid", lambda: ja.evaluate(good_batch(), params, FLOAT_CONFIG))


def bad_integers(low: int, high: int | None = None):
    above = [] if high is None else [st.integers(min_value=high + 1, max_value=high + 10**6)]
    return st.one_of(st.integers(max_value=low - 1, min_value=low - 10**6), *above, st.booleans(),
                     st.floats(allow_nan=True), st.sampled_from(["3", None, (1,)]))


def not_one_of(choices):
    return st.one_of(st.text(max_size=12).filter(lambda t: t not in choices), st.sampled_from([None, 3, ("paper",)]))


CONFIG_INVALID = {
    "dt": st.one_of(out_of(POSITIVE), NOT_NUMBERS, st.booleans()),
    "horizon": bad_integers(1), "obstacle_capacity": bad_integers(1), "dwa_prediction_steps": bad_integers(1),
    "planner_obstacles": bad_integers(1),
    "record": st.sampled_from([1, 0, "yes", None, np.bool_(True)]),
    "candidates": not_one_of(("nearest", "all")), "method": not_one_of(("paper", "apf", "dwa", "direct", "policy")),
    "planner_mode": not_one_of(("hard", "relaxed", "straight_through")),
    "road_departure": not_one_of(("terminate", "record")),
    "avoid_tolerance": st.one_of(out_of(NON_NEGATIVE), NOT_NUMBERS),
    "reversal_deadband": st.one_of(out_of(NON_NEGATIVE), NOT_NUMBERS),
    "dwa_samples": st.one_of(st.tuples(bad_integers(1), st.integers(1, 9)), st.tuples(st.integers(1, 9)),
                             st.sampled_from(["59", None, (1, 2, 3)])),
}


@settings(max_examples=EXAMPLES["host"])
@given(data=st.data())
def test_every_config_field_refuses_its_invalid_values(data):
    field = data.draw(st.sampled_from(sorted(CONFIG_INVALID)), label="field")
    value = data.draw(CONFIG_INVALID[field], label="value")
    if field == "record" and value is np.bool_(True):
        value = np.bool_(True)  # a NumPy bool is not a bool: refused like any other non-bool
    refused(f"config.{field}", lambda: ja.SimConfig(**{field: value}))


def array_faults(data, name, good, allowed=ANY):
    """A bad element (outside ``allowed``, non-finite, beyond float32) or a wrong shape of a point array."""
    kind = data.draw(st.sampled_from(["element", "shape"]), label=f"{name} fault")
    if kind == "element":
        return replace_one(data, good, data.draw(out_of(allowed)))
    rows = np.asarray(good, float)
    return data.draw(st.sampled_from([rows[..., :1], np.concatenate([rows, rows[..., :1]], axis=-1), rows[None]]))


@settings(max_examples=EXAMPLES["host"])
@given(data=st.data())
def test_from_arrays_refuses_every_invalid_argument(data):
    argument = data.draw(st.sampled_from(["path_points", "obstacle_position", "obstacle_velocity", "obstacle_radius",
                                          "start_speed", "start_steer", "subtarget_s", "start_heading",
                                          "start_position", "left_edge", "right_edge", "capacity",
                                          "edge_capacity"]), label="argument")
    scalars = {"start_speed": NON_NEGATIVE, "start_steer": STEER_RANGE, "subtarget_s": NON_NEGATIVE,
               "start_heading": ANY}
    if argument in scalars:
        value = data.draw(st.one_of(out_of(scalars[argument]), NOT_NUMBERS))
    elif argument == "obstacle_radius":
        value = replace_one(data, GOOD["obstacle_radius"], data.draw(out_of(NON_NEGATIVE)))
    elif argument in ("capacity", "edge_capacity"):
        value = data.draw(bad_integers(1))
        if argument == "edge_capacity" and value is None:
            value = 0  # None means "as many as needed"
    elif argument == "start_position":
        value = data.draw(st.sampled_from([[1.0], [1.0, 2.0, 3.0]])) if data.draw(st.booleans()) else \
            replace_one(data, [0.0, 0.0], data.draw(out_of(ANY)))
    elif argument in ("left_edge", "right_edge") and data.draw(st.booleans()):
        value = GOOD[argument][:1]  # a single point
    else:
        value = array_faults(data, argument, GOOD[argument])
    refused(argument, lambda: ja.from_arrays(**(GOOD | {argument: value})))


def bad_pairs(allowed=NON_NEGATIVE):
    return st.one_of(st.tuples(out_of(allowed), st.floats(0.0, 5.0)), st.tuples(st.floats(0, 5), out_of(allowed)),
                     st.tuples(st.floats(6.0, 9.0), st.floats(0.0, 5.0)), st.tuples(st.floats(0.0, 5.0)),
                     st.sampled_from(["fast", None]))


RANDOM_ROAD_INVALID = {
    "key": st.one_of(st.integers(max_value=-1), st.integers(min_value=MAX_SEED + 1), NOT_NUMBERS, st.floats()),
    "count": bad_integers(1), "capacity": bad_integers(1), "path_points": bad_integers(2),
    "num_obstacles": st.one_of(st.integers(max_value=-1), st.integers(9, 10**6),
                               st.tuples(st.integers(3, 8), st.integers(0, 2)), st.tuples(st.integers(0, 8)),
                               st.tuples(st.integers(0, 3), st.integers(9, 100))),
    "road_length": st.one_of(out_of(POSITIVE), NOT_NUMBERS), "curvature_amplitude": out_of(NON_NEGATIVE),
    "start_speed": bad_pairs(), "crossing_speed": bad_pairs(), "oncoming_speed": bad_pairs(),
    "same_direction_speed": bad_pairs(),
    "kind_weights": st.one_of(st.tuples(*[st.floats(0, 1)] * 3), st.just((0.0, 0.0, 0.0, 0.0)),
                              st.tuples(out_of(NON_NEGATIVE), *[st.floats(0, 1)] * 3)),
    "lane_width": out_of(POSITIVE),
    "lanes": st.one_of(st.tuples(st.integers(max_value=-1), st.integers(0, 2)), st.tuples(st.integers(0, 2)),
                       st.sampled_from(["1,0", None])),
}


@settings(max_examples=EXAMPLES["host"])
@given(data=st.data())
def test_random_road_refuses_every_invalid_option(data):
    option = data.draw(st.sampled_from(sorted(RANDOM_ROAD_INVALID)), label="option")
    value = data.draw(RANDOM_ROAD_INVALID[option], label="value")
    arguments = {"key": 0, "count": 2, "road": True, option: value}
    refused("kind_weights" if option == "kind_weights" else option,
            lambda: ja.random_road(arguments.pop("key"), arguments.pop("count"), **arguments))


SCENARIO_LEAVES = {
    "path.points": (lambda s: s.path.points, ANY), "path.arc_length": (lambda s: s.path.arc_length, NON_NEGATIVE),
    "obstacles.position": (lambda s: s.obstacles.position, ANY),
    "obstacles.velocity": (lambda s: s.obstacles.velocity, ANY),
    "obstacles.radius": (lambda s: s.obstacles.radius, NON_NEGATIVE), "vehicle.x": (lambda s: s.vehicle.x, ANY),
    "vehicle.y": (lambda s: s.vehicle.y, ANY), "vehicle.heading": (lambda s: s.vehicle.heading, ANY),
    "vehicle.speed": (lambda s: s.vehicle.speed, NON_NEGATIVE),
    "vehicle.steer": (lambda s: s.vehicle.steer, STEER_RANGE),
    "subtarget_s": (lambda s: s.subtarget_s, NON_NEGATIVE), "edges.start": (lambda s: s.edges.start, ANY),
    "edges.end": (lambda s: s.edges.end, ANY),
}


@settings(max_examples=EXAMPLES["host"])
@given(data=st.data())
def test_a_scenario_refuses_a_bad_value_in_any_of_its_arrays(data):
    """One element of one array of a valid batch set (as float64, so that 1e39 reaches the check as 1e39)."""
    name = data.draw(st.sampled_from(sorted(SCENARIO_LEAVES)), label="array")
    get, allowed = SCENARIO_LEAVES[name]
    batch = good_batch()
    target = get(batch)
    bad = replace_one(data, target, data.draw(out_of(allowed), label="value"))
    leaves, tree = jax.tree_util.tree_flatten(batch)
    edited = jax.tree_util.tree_unflatten(tree, [bad if leaf is target else leaf for leaf in leaves])
    refused(name, lambda: ja.evaluate(edited, config=FLOAT_CONFIG))


# ------------------------------------------------------------------------------------------------ commands


def run_command(argv) -> tuple[int, str]:
    """``jaxavoid ARGV`` in this process: (exit status, stderr)."""
    from jaxavoid.cli import main

    error = io.StringIO()
    with contextlib.redirect_stderr(error), contextlib.redirect_stdout(io.StringIO()):
        try:
            status = main(argv)
        except SystemExit as exit_info:
            status = exit_info.code
    return status, error.getvalue()


def assert_one_line_refusal(status, stderr, what) -> None:
    CASES["command"] += 1
    assert status == 2, f"{what}: exit status {status}, stderr {stderr!r}"
    assert "Traceback" not in stderr, f"{what}: {stderr}"
    errors = [line for line in stderr.strip().splitlines() if ": error: " in line]
    assert len(errors) == 1 and stderr.strip().splitlines()[-1] == errors[0], f"{what}: {stderr!r}"


INTEGER_OPTIONS = {  # (command, option): (low, high)
    ("demo", "--scenarios"): (1, None), ("demo", "--horizon"): (1, None), ("demo", "--seed"): (0, MAX_SEED),
    ("compare", "--scenarios"): (1, None), ("compare", "--latency-calls"): (1, None),
    ("compare", "--latency-batch"): (1, None), ("tune", "--train"): (1, None), ("tune", "--heldout"): (2, None),
    ("tune", "--steps"): (1, None), ("tune", "--batch"): (1, None), ("tune", "--starts"): (1, 64),
    ("tune", "--eval-every"): (1, None), ("tune", "--truncation"): (0, None), ("tune", "--seed"): (0, MAX_SEED - 2),
    ("train", "--seeds"): (1, None), ("train", "--heldout-seed"): (0, MAX_SEED), ("sweep", "--ray-retries"): (0, None),
}
FLOAT_OPTIONS = [("compare", "--dt"), ("tune", "--learning-rate")]
CHOICE_OPTIONS = {("tune", "--objective"): None, ("tune", "--method"): ("paper", "apf", "dwa"),
                  ("tune", "--mode"): None}
TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=16)


def _integer_in(text: str, low: int, high: int | None) -> bool:
    try:
        value = int(text)
    except ValueError:
        return False
    return value >= low and (high is None or value <= high)


def _positive_float(text: str) -> bool:
    try:
        return math.isfinite(float(text)) and float(text) > 0
    except ValueError:
        return False


def command_line(command: str, tmp: str) -> list[str]:
    """The command with its required arguments, everything written under ``tmp/never``."""
    out = ["--out", os.path.join(tmp, "never")]
    if command == "sweep":
        spec = os.path.join(tmp, "spec.toml")
        if not os.path.exists(spec):
            from tests.test_shards import SPEC_TOML

            with open(spec, "w") as handle:
                handle.write(SPEC_TOML)
        return ["sweep", spec, *out]
    return [command, *out]


@settings(max_examples=EXAMPLES["cli"])
@given(data=st.data())
def test_every_command_refuses_bad_option_values_in_one_line(tmp_path_factory, data):
    tmp = str(tmp_path_factory.getbasetemp())
    kind = data.draw(st.sampled_from(["integer", "float", "choice", "unknown"]), label="kind")
    if kind == "integer":
        (command, option), (low, high) = data.draw(st.sampled_from(sorted(INTEGER_OPTIONS.items())))
        value = data.draw(st.one_of(st.integers(max_value=low - 1).map(str), TEXT,
                                    *([st.integers(min_value=high + 1).map(str)] if high is not None else []))
                          .filter(lambda t: not _integer_in(t, low, high)), label="value")
        argv = [*command_line(command, tmp), f"{option}={value}"]
    elif kind == "float":
        command, option = data.draw(st.sampled_from(FLOAT_OPTIONS))
        value = data.draw(st.one_of(st.floats().map(repr), TEXT).filter(lambda t: not _positive_float(t)))
        argv = [*command_line(command, tmp), f"{option}={value}"]
    elif kind == "choice":
        (command, option), _ = data.draw(st.sampled_from(sorted(CHOICE_OPTIONS.items(), key=str)))
        value = data.draw(TEXT.filter(lambda t: t not in ("paper", "apf", "dwa", "safety", "relaxed", "hard",
                                                          "straight_through", "success", "return")))
        argv = [*command_line(command, tmp), f"{option}={value}"]
    else:
        command = data.draw(st.sampled_from(["demo", "compare", "sweep", "tune", "train"]))
        option = data.draw(st.from_regex(r"--[a-z]{2,10}", fullmatch=True).filter(lambda o: o not in KNOWN_OPTIONS))
        argv = [*command_line(command, tmp), option]
    status, stderr = run_command(argv)
    assert_one_line_refusal(status, stderr, argv)
    assert not os.path.exists(os.path.join(tmp, "never")), f"{argv} created its --out folder"


KNOWN_OPTIONS = {"--out", "--scenarios", "--horizon", "--seed", "--latency-calls", "--latency-batch", "--road",
                 "--policy", "--no-progress", "--commonroad", "--solutions", "--dt", "--resume", "--quiet", "--shard",
                 "--ray", "--ray-address", "--ray-retries", "--train", "--validation", "--heldout", "--steps",
                 "--batch", "--objective", "--method", "--params", "--starts", "--learning-rate", "--eval-every",
                 "--mode", "--truncation", "--config", "--seeds", "--timesteps", "--heldout-seed", "--help"}


BAD_FILES = [b"", b"[parameters]\n", b'chunk_size = "4"\n', b"\xff\xfe[", b"= = =",
             b'[sampler]\nname = "grid"\n[parameters]\n"planner.k1" = 3\n', b"[ppo]\nlearning_rate = -1\n"]


def refuses_file(tmp, command: str, where: str, content: bytes) -> None:
    argv = (["sweep", where, "--out", str(tmp / "never")] if command == "sweep"
            else ["train", "--out", str(tmp / "never"), "--config", where])
    status, stderr = run_command(argv)
    assert_one_line_refusal(status, stderr, (argv, content))
    assert not (tmp / "never").exists()


@pytest.mark.parametrize("command", ["sweep", "train"])
@pytest.mark.parametrize("content", BAD_FILES)
def test_known_bad_files_are_refused_in_one_line(tmp_path, command, content):
    (tmp_path / "bad.toml").write_bytes(content)
    refuses_file(tmp_path, command, str(tmp_path / "bad.toml"), content)
    refuses_file(tmp_path, command, str(tmp_path / "missing.toml"), b"")
    refuses_file(tmp_path, command, str(tmp_path), b"")  # a folder


@settings(max_examples=EXAMPLES["cli"])
@given(data=st.data())
def test_generated_bad_files_are_refused_in_one_line(tmp_path_factory, data):
    tmp = tmp_path_factory.getbasetemp()
    content = data.draw(st.one_of(st.binary(max_size=300), TEXT.map(str.encode), st.sampled_from(BAD_FILES)))
    (tmp / "bad-file.toml").write_bytes(content)
    refuses_file(tmp, data.draw(st.sampled_from(["sweep", "train"])), str(tmp / "bad-file.toml"), content)
