"""Bad input is refused on the host, before anything is traced, with a ``ValidationError`` naming the field and
its allowed range (or shape).

Every refusal runs under the ``untraced`` fixture: the jitted kernels of ``rollout`` and ``evaluate`` are wrapped
in call counters, and their compilation caches must not grow, so a check that only fired inside the trace (or
after it) would fail here.
"""

from __future__ import annotations

import dataclasses
import re

import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid import Params, SimConfig, ValidationError
from jaxavoid.model.params import validate_params
from jaxavoid.model.scenarios import validate_scenario
from jaxavoid.sim import loop as rm

CAPACITY = 4
CONFIG = SimConfig(horizon=5, obstacle_capacity=CAPACITY)
ROAD = [[0.0, 0.0], [50.0, 0.0]]
NAN, INF = float("nan"), float("inf")


def good_scenario():
    return jaxavoid.from_arrays(ROAD, [[20.0, 1.0]], [[0.0, -0.5]], [1.0], capacity=CAPACITY)


def good_batch():
    return jaxavoid.stack_scenarios([good_scenario(), good_scenario()])


def with_obstacles(scenario, **changes):
    return dataclasses.replace(scenario, obstacles=dataclasses.replace(scenario.obstacles, **changes))


def with_vehicle(scenario, **changes):
    return dataclasses.replace(scenario, vehicle=dataclasses.replace(scenario.vehicle, **changes))


@pytest.fixture(scope="module")
def warm():
    """Compile each kernel once with valid input, so the cache checks below compare against a non-empty cache.
    This also proves the unmodified inputs pass validation."""
    episode = jaxavoid.rollout(good_scenario(), config=CONFIG)
    assert int(episode.metrics.steps) == 5
    episode = jaxavoid.evaluate(good_batch(), config=CONFIG)
    assert np.shape(episode.metrics.steps) == (2,)
    return True


@pytest.fixture
def untraced(warm, monkeypatch):
    """Counts calls into the jitted kernels and checks their caches do not change."""
    calls = []
    real_rollout, real_evaluate = rm._rollout_jit, rm._evaluate_jit

    def spy(real, name):
        def wrapper(*args, **kwargs):
            calls.append(name)
            return real(*args, **kwargs)
        return wrapper

    before = (real_rollout._cache_size(), real_evaluate._cache_size())
    monkeypatch.setattr(rm, "_rollout_jit", spy(real_rollout, "rollout"))
    monkeypatch.setattr(rm, "_evaluate_jit", spy(real_evaluate, "evaluate"))
    yield
    assert calls == [], f"the jitted kernel was called: {calls}"
    assert (real_rollout._cache_size(), real_evaluate._cache_size()) == before


def test_valid_inputs_pass_the_host_checks():
    # the baseline every refusal below modifies in one place
    validate_scenario(good_scenario(), CONFIG, batched=False)
    validate_scenario(good_batch(), CONFIG, batched=True)
    validate_params(Params())
    validate_params(jaxavoid.stack_params([Params(), Params()]))


def test_the_spy_sees_a_valid_call(warm, monkeypatch):
    # the counter of the ``untraced`` fixture does see a call that reaches the kernel (so its silence means something)
    calls = []
    real = rm._rollout_jit
    monkeypatch.setattr(rm, "_rollout_jit", lambda *a, **k: calls.append(1) or real(*a, **k))
    jaxavoid.rollout(good_scenario(), config=CONFIG)
    assert calls == [1]


# ----------------------------------------------------------------------------------------------------------------
# shapes
# ----------------------------------------------------------------------------------------------------------------


def test_obstacle_capacity_mismatch(untraced):
    scenario = jaxavoid.from_arrays(ROAD, [[20.0, 1.0]], capacity=8)
    with pytest.raises(ValidationError, match=r"obstacles\.position must have shape \(4, 2\), got \(8, 2\)"
                                              r".*config\.obstacle_capacity is 4"):
        jaxavoid.rollout(scenario, config=CONFIG)


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("radius", np.ones(3, np.float32), r"obstacles\.radius must have shape \(4,\), got \(3,\)"),
        ("velocity", np.zeros((4, 3), np.float32), r"obstacles\.velocity must have shape \(4, 2\), got \(4, 3\)"),
        ("valid", np.ones(5, bool), r"obstacles\.valid must have shape \(4,\), got \(5,\)"),
    ],
)
def test_obstacle_array_shapes(untraced, field, value, pattern):
    with pytest.raises(ValidationError, match=pattern):
        jaxavoid.rollout(with_obstacles(good_scenario(), **{field: jnp.asarray(value)}), config=CONFIG)


def test_obstacle_valid_must_be_boolean(untraced):
    with pytest.raises(ValidationError, match=r"obstacles\.valid must be boolean"):
        jaxavoid.rollout(with_obstacles(good_scenario(), valid=jnp.ones(CAPACITY, jnp.int32)), config=CONFIG)


@pytest.mark.parametrize("points", [[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.0, 1.0, 2.0]])
def test_path_points_must_be_m_by_2_in_from_arrays(untraced, points):
    with pytest.raises(ValidationError, match=r"path_points must have shape \(any, 2\)"):
        jaxavoid.from_arrays(points)


def test_path_points_must_be_m_by_2_in_a_scenario(untraced):
    scenario = good_scenario()
    bad_path = dataclasses.replace(scenario.path, points=jnp.zeros((2, 3)))
    with pytest.raises(ValidationError, match=r"path\.points must have shape \(M, 2\), got \(2, 3\)"):
        jaxavoid.rollout(dataclasses.replace(scenario, path=bad_path), config=CONFIG)


def test_rollout_refuses_a_batch(untraced):
    with pytest.raises(ValidationError, match=r"path\.points must have shape \(M, 2\), got \(2, 2, 2\)"):
        jaxavoid.rollout(good_batch(), config=CONFIG)


def test_evaluate_refuses_an_unbatched_scenario(untraced):
    with pytest.raises(ValidationError, match=r"leading scenario axis: subtarget_s must have shape \(S,\), got \(\)"):
        jaxavoid.evaluate(good_scenario(), config=CONFIG)


def test_evaluate_refuses_a_capacity_mismatch_in_a_batch(untraced):
    with pytest.raises(ValidationError, match=r"obstacles\.position must have shape \(2, 3, 2\), got \(2, 4, 2\)"
                                              r".*config\.obstacle_capacity is 3"):
        jaxavoid.evaluate(good_batch(), config=CONFIG.replace(obstacle_capacity=3))


def test_rollout_refuses_a_parameter_batch(untraced):
    with pytest.raises(ValidationError, match=r"rollout takes one parameter set \(scalar leaves\)"):
        jaxavoid.rollout(good_scenario(), jaxavoid.stack_params([Params(), Params()]), config=CONFIG)


# ----------------------------------------------------------------------------------------------------------------
# NaN and inf
# ----------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "value"),
    [("planner.k1", NAN), ("reward.eta", INF), ("vehicle.wheelbase", -INF), ("tracking.alpha", NAN),
     ("planner.sensing_range", INF), ("planner.side_bias", NAN)],
)
def test_params_nan_and_inf(untraced, name, value):
    params = Params().replace(**{name: value})
    finite = rf"{re.escape(name)} must be finite \(no NaN or inf\) and lie in [\[(][^ ]+, [^ ]+[\])]"
    with pytest.raises(ValidationError, match=finite + r".*, got -?(nan|inf)"):
        jaxavoid.rollout(good_scenario(), params, config=CONFIG)


def test_params_nan_in_one_set_of_a_batch(untraced):
    params = jaxavoid.stack_params([Params(), Params().replace(**{"planner.k2": NAN})])
    message = r"planner\.k2 must be finite \(no NaN or inf\) and lie in \[0, inf\), got nan"
    with pytest.raises(ValidationError, match=message):
        jaxavoid.evaluate(good_batch(), params, config=CONFIG)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"obstacle_position": [[NAN, 1.0]]}, r"obstacle_position must be finite"),
        ({"obstacle_velocity": [[0.0, INF]]}, r"obstacle_velocity must be finite"),
        ({"obstacle_radius": [NAN]}, r"obstacle_radius must be finite"),
        ({"path_points": [[0.0, 0.0], [NAN, 0.0]]}, r"path_points must be finite"),
        ({"start_speed": NAN}, r"start_speed must be a finite number in \[0, inf\)"),
        ({"start_heading": INF}, r"start_heading must be a finite number in \(-inf, inf\)"),
        ({"subtarget_s": INF}, r"subtarget_s must be a finite number in \[0, inf\)"),
    ],
)
def test_from_arrays_nan_and_inf(untraced, kwargs, pattern):
    arguments = {"path_points": ROAD, "obstacle_position": [[20.0, 1.0]], "obstacle_velocity": [[0.0, 0.0]],
                 "obstacle_radius": [1.0], "capacity": CAPACITY}
    arguments.update(kwargs)
    with pytest.raises(ValidationError, match=pattern):
        jaxavoid.from_arrays(**arguments)


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (lambda s: with_obstacles(s, position=s.obstacles.position.at[0, 0].set(NAN)), r"obstacles\.position"),
        (lambda s: with_obstacles(s, velocity=s.obstacles.velocity.at[1, 1].set(INF)), r"obstacles\.velocity"),
        (lambda s: with_obstacles(s, radius=s.obstacles.radius.at[2].set(NAN)), r"obstacles\.radius"),
        (lambda s: with_vehicle(s, x=jnp.float32(NAN)), r"vehicle\.x"),
        (lambda s: with_vehicle(s, heading=jnp.float32(INF)), r"vehicle\.heading"),
        (lambda s: with_vehicle(s, speed=jnp.float32(INF)), r"vehicle\.speed"),
        (lambda s: dataclasses.replace(s, subtarget_s=jnp.float32(NAN)), r"subtarget_s"),
        (lambda s: dataclasses.replace(s, path=jaxavoid.make_path(jnp.array([[0.0, 0.0], [INF, 0.0]]))),
         r"path\.points"),
    ],
)
def test_scenario_nan_and_inf(untraced, edit, pattern):
    with pytest.raises(ValidationError, match=pattern + r" must be finite \(no NaN or inf\)"):
        jaxavoid.rollout(edit(good_scenario()), config=CONFIG)


def test_scenario_nan_in_one_scenario_of_a_batch(untraced):
    batch = good_batch()
    batch = with_obstacles(batch, position=batch.obstacles.position.at[1, 0, 1].set(NAN))
    with pytest.raises(ValidationError, match=r"obstacles\.position must be finite \(no NaN or inf\)"):
        jaxavoid.evaluate(batch, config=CONFIG)


# ----------------------------------------------------------------------------------------------------------------
# ranges
# ----------------------------------------------------------------------------------------------------------------


def test_negative_obstacle_radius_in_from_arrays(untraced):
    with pytest.raises(ValidationError, match=r"obstacle_radius must lie in \[0, inf\) m, got -1"):
        jaxavoid.from_arrays(ROAD, [[20.0, 1.0]], [[0.0, 0.0]], [-1.0], capacity=CAPACITY)


def test_negative_obstacle_radius_in_a_scenario(untraced):
    scenario = good_scenario()
    with pytest.raises(ValidationError, match=r"obstacles\.radius must lie in \[0, inf\) m, got -0\.5"):
        jaxavoid.rollout(with_obstacles(scenario, radius=scenario.obstacles.radius.at[0].set(-0.5)), config=CONFIG)


def test_negative_vehicle_radius_param(untraced):
    with pytest.raises(ValidationError, match=r"vehicle\.radius must lie in \[0, inf\) m, got -1"):
        jaxavoid.rollout(good_scenario(), Params().replace(**{"vehicle.radius": -1.0}), config=CONFIG)


def test_negative_start_speed_in_from_arrays(untraced):
    with pytest.raises(ValidationError, match=r"start_speed must lie in \[0, inf\) m/s, got -1"):
        jaxavoid.from_arrays(ROAD, start_speed=-1.0, capacity=CAPACITY)


def test_negative_speed_in_a_scenario(untraced):
    with pytest.raises(ValidationError, match=r"vehicle\.speed must lie in \[0, inf\) m/s, got -2"):
        jaxavoid.rollout(with_vehicle(good_scenario(), speed=jnp.float32(-2.0)), config=CONFIG)


def test_negative_subtarget_s(untraced):
    with pytest.raises(ValidationError, match=r"subtarget_s must lie in \[0, inf\) m, got -1"):
        jaxavoid.rollout(dataclasses.replace(good_scenario(), subtarget_s=jnp.float32(-1.0)), config=CONFIG)


@pytest.mark.parametrize(
    ("name", "value", "pattern"),
    [
        ("vehicle.max_speed", -1.0, r"vehicle\.max_speed must lie in \(0, inf\) m/s, got -1"),
        ("vehicle.max_speed", 0.0, r"vehicle\.max_speed must lie in \(0, inf\) m/s, got 0"),
        ("tracking.nominal_speed", -12.0, r"tracking\.nominal_speed must lie in \(0, inf\) m/s, got -12"),
        ("tracking.min_steer_speed", 0.0, r"tracking\.min_steer_speed must lie in \(0, inf\) m/s, got 0"),
        ("vehicle.max_steer", 2.0, r"vehicle\.max_steer must lie in \(0, 1\.5708\) rad, got 2"),  # π/2
        ("planner.fov", 7.0, r"planner\.fov must lie in \(0, 6\.28319\] rad, got 7"),  # 2π
        ("reward.goal_radius", 0.0, r"reward\.goal_radius must lie in \(0, inf\) m, got 0"),
    ],
)
def test_param_ranges(untraced, name, value, pattern):
    with pytest.raises(ValidationError, match=pattern):
        jaxavoid.rollout(good_scenario(), Params().replace(**{name: value}), config=CONFIG)


@pytest.mark.parametrize("name", ["planner.k1", "planner.k2", "planner.k3"])
def test_negative_cost_weights(untraced, name):
    with pytest.raises(ValidationError, match=rf"{re.escape(name)} must lie in \[0, inf\), got -0\.5"):
        jaxavoid.rollout(good_scenario(), Params().replace(**{name: -0.5}), config=CONFIG)


@pytest.mark.parametrize(("theta_min", "theta_mid"), [(0.6, 0.6), (0.7, 0.6), (0.3, 0.2)])
def test_theta_min_must_be_below_theta_mid(untraced, theta_min, theta_mid):
    params = Params().replace(**{"planner.theta_min": theta_min, "planner.theta_mid": theta_mid})
    pattern = (r"planner\.theta_min must be < planner\.theta_mid, got "
               rf"planner\.theta_min={theta_min:g} and planner\.theta_mid={theta_mid:g}")
    with pytest.raises(ValidationError, match=pattern):
        jaxavoid.rollout(good_scenario(), params, config=CONFIG)


def test_theta_min_below_theta_mid_in_one_set_of_a_batch(untraced):
    params = jaxavoid.stack_params([Params(), Params().replace(**{"planner.theta_min": 0.6})])
    with pytest.raises(ValidationError, match=r"planner\.theta_min must be < planner\.theta_mid"):
        jaxavoid.evaluate(good_batch(), params, config=CONFIG)


# ----------------------------------------------------------------------------------------------------------------
# degenerate paths
# ----------------------------------------------------------------------------------------------------------------


def test_from_arrays_one_point(untraced):
    with pytest.raises(ValidationError, match=r"path_points must hold at least 2 points \(M >= 2\), got M = 1"):
        jaxavoid.from_arrays([[1.0, 1.0]])


@pytest.mark.parametrize("points", [[[1.0, 1.0], [1.0, 1.0]], [[2.0, 3.0], [2.0, 3.0], [2.0, 3.0]]])
def test_from_arrays_identical_points(untraced, points):
    with pytest.raises(ValidationError, match=r"path_points must hold at least 2 distinct points "
                                              r"\(path length > 0 m\)"):
        jaxavoid.from_arrays(points)


def test_scenario_with_a_one_point_path(untraced):
    path = jaxavoid.Path(points=jnp.zeros((1, 2)), arc_length=jnp.zeros(1), tangent=jnp.zeros((0, 2)))
    with pytest.raises(ValidationError, match=r"path\.points must hold at least 2 points \(M >= 2\), got M = 1"):
        jaxavoid.rollout(dataclasses.replace(good_scenario(), path=path), config=CONFIG)


def test_scenario_with_two_identical_points(untraced):
    path = jaxavoid.make_path(jnp.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(ValidationError, match=r"path\.points must hold at least 2 distinct points "
                                              r"\(path length > 0 m\)"):
        jaxavoid.rollout(dataclasses.replace(good_scenario(), path=path), config=CONFIG)


def test_batch_with_one_degenerate_path(untraced):
    degenerate = dataclasses.replace(good_scenario(), path=jaxavoid.make_path(jnp.array([[5.0, 5.0], [5.0, 5.0]])))
    batch = jaxavoid.stack_scenarios([good_scenario(), degenerate])
    with pytest.raises(ValidationError, match=r"path\.points must hold at least 2 distinct points"):
        jaxavoid.evaluate(batch, config=CONFIG)


# ----------------------------------------------------------------------------------------------------------------
# SimConfig
# ----------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [0.0, -0.05])
def test_dt_must_be_positive(untraced, dt):
    with pytest.raises(ValidationError, match=r"config\.dt must lie in \(0, inf\) s, got -?0"):
        SimConfig(dt=dt)


@pytest.mark.parametrize("dt", [NAN, INF])
def test_dt_must_be_finite(untraced, dt):
    with pytest.raises(ValidationError, match=r"config\.dt must be a finite number in \(0, inf\), got (nan|inf)"):
        SimConfig(dt=dt)


@pytest.mark.parametrize("horizon", [0, -3, 2.5, True])
def test_horizon_must_be_a_positive_integer(untraced, horizon):
    with pytest.raises(ValidationError, match=r"config\.horizon must be an integer >= 1, got "):
        SimConfig(horizon=horizon)


def test_horizon_zero_through_replace(untraced):
    with pytest.raises(ValidationError, match=r"config\.horizon must be an integer >= 1, got 0"):
        jaxavoid.rollout(good_scenario(), config=CONFIG.replace(horizon=0))


def test_obstacle_capacity_must_be_positive(untraced):
    with pytest.raises(ValidationError, match=r"config\.obstacle_capacity must be an integer >= 1, got 0"):
        SimConfig(obstacle_capacity=0)


@pytest.mark.parametrize("rule", ["best", "Nearest", ""])
def test_unknown_candidate_rule(untraced, rule):
    with pytest.raises(ValidationError, match=r"config\.candidates must be one of \['all', 'nearest'\], got "
                                              + re.escape(repr(rule))):
        SimConfig(candidates=rule)


# ----------------------------------------------------------------------------------------------------------------
# parameter names and batch shapes
# ----------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["planner.k4", "planner", "steering.k1", "k1", "reward.eta.x"])
def test_unknown_parameter_name(untraced, name):
    with pytest.raises(ValidationError, match=rf"unknown parameter {re.escape(repr(name))}; known parameters: "
                                              r"vehicle\.wheelbase, .*planner\.k1, .*reward\.collision_margin"):
        Params().replace(**{name: 1.0})


def test_unknown_parameter_name_in_from_flat(untraced):
    with pytest.raises(ValidationError, match=r"unknown parameter 'tracking\.gain'"):
        Params.from_flat({"tracking.k": 3.0, "tracking.gain": 1.0})


def test_mixed_batch_sizes(untraced):
    params = jaxavoid.stack_params([Params(), Params()]).replace(**{"planner.k1": jnp.ones(3)})
    with pytest.raises(ValidationError, match=r"params leaves must all be scalars \(one set\) or all have shape \(P,\)"
                                              r".*planner\.k1\(3,\)"):
        jaxavoid.evaluate(good_batch(), params, config=CONFIG)


def test_mixed_scalar_and_batched_leaves(untraced):
    params = jaxavoid.stack_params([Params(), Params()]).replace(**{"reward.eta": -2.0})
    with pytest.raises(ValidationError, match=r"params leaves must all be scalars or all have shape \(P,\); "
                                              r"scalar: reward\.eta"):
        jaxavoid.evaluate(good_batch(), params, config=CONFIG)


def test_mixed_scalar_and_batched_leaves_in_rollout(untraced):
    params = Params().replace(**{"tracking.k": jnp.array([3.0, 4.0])})
    with pytest.raises(ValidationError, match=r"params leaves must all be scalars or all have shape \(P,\); "
                                              r"scalar: vehicle\.wheelbase"):
        jaxavoid.rollout(good_scenario(), params, config=CONFIG)


def test_two_dimensional_parameter_leaf(untraced):
    params = jaxavoid.stack_params([Params(), Params()]).replace(**{"reward.beta": jnp.ones((2, 2))})
    with pytest.raises(ValidationError, match=r"all have shape \(P,\).*reward\.beta\(2, 2\)"):
        jaxavoid.evaluate(good_batch(), params, config=CONFIG)


def _recorded_like():
    """A one-row scene with a scene limit, a goal region and footprints, built by hand."""
    from jaxavoid.model.footprints import RECTANGLE, Footprints
    from jaxavoid.model.scene_rules import NO_ANGLE, GoalRegion, SceneLimits

    scenario = jaxavoid.from_arrays([[0.0, 0.0], [100.0, 0.0]], [[30.0, 0.0]], [[0.0, 0.0]], [1.0], capacity=1)
    goal = GoalRegion(vertices=np.array([[[90.0, -2.0], [95.0, -2.0], [95.0, 2.0], [90.0, 2.0]]]),
                      has_shape=np.array([True]), time=np.array([[0.0, 20.0]]), speed=np.array([[-np.inf, np.inf]]),
                      angle=np.zeros((1, 2)), angle_kind=np.array([NO_ANGLE], np.int32), valid=np.array([True]),
                      positional=np.array(True))
    footprints = Footprints(kind=np.array([RECTANGLE], np.int32), half_length=np.array([2.2]),
                            half_width=np.array([0.9]), centre=np.array([[[30.0, 0.0]]]), heading=np.zeros((1, 1)),
                            ego_half_length=np.array(2.254), ego_half_width=np.array(0.805))
    return dataclasses.replace(scenario, limits=SceneLimits(speed_limit=np.array(13.9)), goal=goal,
                               footprints=footprints)


@pytest.mark.parametrize("field, change", [
    ("limits.speed_limit", lambda s: s.limits.__class__(speed_limit=np.array(-1.0))),
    ("goal.time", lambda s: s.goal.__class__(**{**vars(s.goal), "time": np.array([[5.0, 1.0]])})),
    ("goal.vertices", lambda s: s.goal.__class__(**{**vars(s.goal), "vertices": np.full((1, 4, 2), np.nan)})),
    ("footprints.half_width", lambda s: s.footprints.__class__(**{**vars(s.footprints),
                                                                  "half_width": np.array([-0.5])})),
    ("footprints.kind", lambda s: s.footprints.__class__(**{**vars(s.footprints), "kind": np.array([7], np.int32)})),
    ("footprints.centre", lambda s: s.footprints.__class__(**{**vars(s.footprints), "centre": np.zeros((1, 2, 2))})),
])
def test_recorded_fields_are_checked_naming_the_field(field, change):
    scenario = _recorded_like()
    config = SimConfig(obstacle_capacity=1, horizon=2)
    assert validate_scenario(scenario, config, batched=False) == 1  # the hand-made scene itself is accepted
    group = field.split(".")[0]
    broken = dataclasses.replace(scenario, **{group: change(scenario)})
    with pytest.raises(ValidationError, match=field.replace(".", r"\.")):
        validate_scenario(broken, config, batched=False)
