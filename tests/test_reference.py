"""The JAX closed loop against the independent NumPy reference (tests/numpy_reference.py), one scenario at a time.

Both follow tests/closed_loop_spec.md. They are compared in float64, so that a near-tie of the planner's argmin
cannot flip on float32 rounding and make the two diverge for reasons that have nothing to do with correctness; the
agreement asked is far tighter than float32 resolution.

Road edges (the spec's "Road edges" section): the reference's own functions are checked on hand-computed cases
(no JAX needed), and the two loops are compared on random roads once jaxavoid's scenarios carry edges (skipped
before that).
"""

import inspect
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.planners.free_sectors import analyse_sectors, blocked_intervals, free_gaps
from tests import numpy_reference

HORIZON = 400
COUNT = 50


def _edge_arrays(scenario):
    """The scenario's road edges as the reference's keyword arguments ({} for a scenario without a road)."""
    edges = getattr(scenario, "edges", None)
    if edges is None:
        return {}
    return {"edge_start": np.asarray(edges.start), "edge_end": np.asarray(edges.end),
            "edge_valid": np.asarray(edges.valid)}


def _lane_arrays(scenario):
    """The scenario's lane traffic as the reference's keyword arguments ({} for constant-velocity obstacles)."""
    lanes = getattr(scenario, "lanes", None)
    if lanes is None:
        return {}
    return {"lane_points": np.asarray(lanes.lane.points), "lane_start": np.asarray(lanes.start),
            "lane_speed": np.asarray(lanes.speed), "lane_follows": np.asarray(lanes.follows)}


def _reference_run(scenario, params_dict, config):
    """The reference on the same scenario, the road included when the scenario has one (both sides see it)."""
    return numpy_reference.simulate(
        np.asarray(scenario.path.points), np.asarray(scenario.obstacles.position),
        np.asarray(scenario.obstacles.velocity), np.asarray(scenario.obstacles.radius),
        np.asarray(scenario.obstacles.valid),
        {name: float(getattr(scenario.vehicle, name)) for name in ("x", "y", "heading", "speed", "steer")},
        float(scenario.subtarget_s), params_dict, dt=config.dt, horizon=config.horizon,
        candidates=config.candidates, avoid_tolerance=config.avoid_tolerance,
        reversal_deadband=config.reversal_deadband,
        road_departure=getattr(config, "road_departure", "terminate"), **_edge_arrays(scenario),
        **_lane_arrays(scenario),
    )


def _params_dict(params):
    grouped = {}
    for dotted, value in params.flat().items():
        group, field = dotted.split(".")
        if group in numpy_reference.DEFAULT_PARAMS:  # the groups the reference reads (its closed loop)
            grouped.setdefault(group, {})[field] = float(value)
    return grouped


CASES = {
    "defaults": ({}, "nearest", 0),
    "all-sectors-wide-view": ({"planner.fov": 2 * math.pi, "planner.k3": 0.5, "planner.theta_mid": 0.3}, "all", 1),
}


def _assert_episodes_match(episode, scenarios, count, params, config):
    """Scenario by scenario: the reference's trajectory and EVERY metric it computes against the JAX episode
    (rtol = atol = 1e-6). Returns the reference's metrics."""
    all_metrics = []
    for i in range(count):
        trajectory, metrics = _reference_run(scenarios[i], _params_dict(params), config)
        for field in ("x", "y", "heading", "speed", "steer"):
            np.testing.assert_allclose(np.asarray(getattr(episode.trajectory.vehicle, field)[i]),
                                       trajectory[field], rtol=1e-6, atol=1e-6,
                                       err_msg=f"scenario {i}, vehicle.{field}")
        np.testing.assert_allclose(np.asarray(episode.trajectory.subtarget_s[i]), trajectory["subtarget_s"],
                                   rtol=1e-6, atol=1e-6, err_msg=f"scenario {i}, subtarget_s")
        np.testing.assert_allclose(np.asarray(episode.trajectory.reward[i]), trajectory["reward"],
                                   rtol=1e-6, atol=1e-6, err_msg=f"scenario {i}, reward")
        for key, expected in metrics.items():
            name = "episode_return" if key == "return" else key
            got = float(np.asarray(getattr(episode.metrics, name)[i]))
            assert np.isclose(got, float(expected), rtol=1e-6, atol=1e-6, equal_nan=True), (
                f"scenario {i}, metric {name}: jax {got} vs numpy {expected}")
        all_metrics.append({**metrics, "squeezed_steps": int(np.sum(trajectory["squeezing"])),
                            "stuck_pass_steps": int(np.sum(trajectory["stuck_pass"]))})
    return all_metrics


@pytest.mark.parametrize("case", sorted(CASES))
def test_rollout_matches_numpy_reference(case):
    changes, candidates, seed = CASES[case]
    count = COUNT if case == "defaults" else 12
    with jax.enable_x64(True):
        scenarios = jaxavoid.random_road(jax.random.key(seed), count)
        params = jaxavoid.Params().replace(**changes)
        config = jaxavoid.SimConfig(horizon=HORIZON, record=True, candidates=candidates)
        episode = jaxavoid.evaluate(scenarios, params, config)
        assert episode.trajectory.vehicle.x.dtype == np.float64
        outcomes = [(m["success"], m["collision"])
                    for m in _assert_episodes_match(episode, scenarios, count, params, config)]
    # The comparison is only worth something if the set exercises both outcomes and real avoidance.
    assert any(s for s, _ in outcomes) and any(c for _, c in outcomes) or case != "defaults"
    assert np.asarray(episode.metrics.first_threat_time).size == count
    assert np.sum(np.isfinite(np.asarray(episode.metrics.reaction_time))) >= count // 4


def test_float32_rollout_tracks_reference_on_a_parked_car():
    """In the default float32, one clear avoidance manoeuvre agrees with the float64 reference to float32 scale."""
    scenario = jaxavoid.paper_road((25.0,), kind="static")[0]
    config = jaxavoid.SimConfig(horizon=300, record=True)
    episode = jaxavoid.rollout(scenario, jaxavoid.Params(), config)
    trajectory, metrics = _reference_run(scenario, _params_dict(jaxavoid.Params()), config)
    assert metrics["success"] and bool(episode.metrics.success)
    np.testing.assert_allclose(np.asarray(episode.trajectory.vehicle.x), trajectory["x"], atol=2e-3)
    np.testing.assert_allclose(np.asarray(episode.trajectory.vehicle.y), trajectory["y"], atol=2e-3)
    assert abs(float(episode.metrics.min_clearance) - metrics["min_clearance"]) < 2e-3


@pytest.mark.parametrize("fov", [math.pi, 2 * math.pi])
def test_planner_matches_numpy_reference_on_crowded_scenes(fov):
    """The free-gap search and the candidate choice (eq 18-20) on their own, against the reference's sort-and-merge
    gaps: crowded random scenes with overlapping discs, discs on top of the vehicle, duplicated rows, padding rows and
    intervals wrapping past ±π, in float64. Same direction and candidate flag, and the same gaps."""
    rng = np.random.default_rng(7)
    params = jaxavoid.Params().replace(**{"planner.fov": fov, "planner.theta_min": 0.05, "planner.theta_mid": 0.4})
    params_dict = _params_dict(params)
    capacity, scenes = 12, 300
    with jax.enable_x64(True):
        position = rng.uniform(-5, 5, (scenes, capacity, 2))
        position[::7, 0] = position[::7, 1]  # a duplicated row
        position[::11, 2] = 0.0  # a disc on top of the vehicle
        velocity = rng.uniform(-3, 3, (scenes, capacity, 2))
        radius = rng.uniform(0.1, 1.5, (scenes, capacity))
        valid = rng.uniform(size=(scenes, capacity)) < 0.7
        heading = rng.uniform(-4, 4, scenes)
        speed = rng.uniform(0, 8, scenes)
        target = rng.uniform(-math.pi, math.pi, scenes)
        previous = rng.uniform(-math.pi, math.pi, scenes)
        obstacles = jaxavoid.Obstacles(position=jnp.asarray(position), velocity=jnp.asarray(velocity),
                                       radius=jnp.asarray(radius), valid=jnp.asarray(valid))
        analysis = jax.jit(jax.vmap(lambda o, h, v, t, q: analyse_sectors(
            jnp.zeros(2), h, v, o, t, q, params)))(obstacles, heading, speed, target, previous)
        # The unrolled gap search (hard planner) and its matrix form (relaxed planner) are the same arithmetic.
        blocked = jax.vmap(lambda o, h, v: blocked_intervals(jnp.zeros(2), h, v, o, params))(obstacles, heading, speed)
        unrolled, matrix = (jax.vmap(lambda b, u=unroll: free_gaps(b, 0.5 * fov, unroll=u))(blocked)
                            for unroll in (True, False))
        for one, other in zip(unrolled, matrix, strict=True):
            np.testing.assert_array_equal(np.asarray(one), np.asarray(other))
        for i in range(scenes):
            expected = numpy_reference.free_sectors(np.zeros(2), heading[i], speed[i], position[i], velocity[i],
                                                    radius[i], valid[i], target[i], previous[i], params_dict)
            assert bool(analysis.has_candidate[i]) == expected["has_candidate"], i
            assert abs(float(analysis.direction[i]) - expected["direction"]) < 1e-9, i
            # Distinct gaps: identical rows open the same gap twice here (the same candidates, the same choice).
            right, left = np.asarray(analysis.gap_right[i]), np.asarray(analysis.gap_left[i])
            gaps = np.unique(np.round(np.stack([right, left], 1)[left - right > 1e-12], 9), axis=0)
            a, b = expected["gaps"]
            reference_gaps = np.unique(np.round(np.stack([a, b], 1)[b - a > 1e-12], 9), axis=0)
            np.testing.assert_allclose(gaps, reference_gaps, atol=2e-9)


# ----------------------------------------------------------------------------------------------------------------
# Road edges: the reference's own functions on hand-computed cases (no JAX side needed)
# ----------------------------------------------------------------------------------------------------------------
R_EDGE = 1.0 + 0.25  # r_v + planner.edge_margin (defaults)


def _straight_road(left_y=5.25, right_y=-1.75, x0=-50.0, x1=50.0, left=True, right=True, padding=2):
    """A straight road along +x: one segment per side (driving direction +x), then invalid padding rows holding
    NaN (padding must influence nothing)."""
    k = 1 + padding
    start, end = np.full((2, k, 2), np.nan), np.full((2, k, 2), np.nan)
    valid = np.zeros((2, k), dtype=bool)
    start[0, 0], end[0, 0], valid[0, 0] = (x0, left_y), (x1, left_y), left
    start[1, 0], end[1, 0], valid[1, 0] = (x0, right_y), (x1, right_y), right
    return start, end, valid


def _as_kwargs(road):
    start, end, valid = road
    return {"edge_start": start, "edge_end": end, "edge_valid": valid}


def test_signed_edge_distance_on_a_straight_road():
    right_only = _straight_road(left=False)
    assert numpy_reference.signed_edge_distance(np.zeros(2), *right_only) == pytest.approx(1.75, abs=1e-15)
    assert numpy_reference.signed_edge_distance(np.array([0.0, -2.0]), *right_only) == pytest.approx(-0.25, abs=1e-15)
    # beyond the segment's end: distance to the end point, on the road's side (cross > 0)
    assert numpy_reference.signed_edge_distance(np.array([60.0, 0.0]), *right_only) == pytest.approx(
        math.hypot(10.0, 1.75), abs=1e-14)
    left_only = _straight_road(right=False)  # oriented along +x, the road on its right
    assert numpy_reference.signed_edge_distance(np.zeros(2), *left_only) == pytest.approx(5.25, abs=1e-15)
    assert numpy_reference.signed_edge_distance(np.array([0.0, 6.0]), *left_only) == pytest.approx(-0.75, abs=1e-15)
    both = _straight_road()
    assert numpy_reference.signed_edge_distance(np.zeros(2), *both) == pytest.approx(1.75, abs=1e-15)
    assert numpy_reference.signed_edge_distance(np.array([3.0, 4.0]), *both) == pytest.approx(1.25, abs=1e-15)
    assert numpy_reference.signed_edge_distance(np.zeros(2), *_straight_road(left=False, right=False)) == math.inf


def test_signed_edge_distance_nearest_segment_of_a_chain():
    """Two right-edge segments (a corner at (10, -1.75)); the nearest valid one decides the sign."""
    start = np.array([[[0.0, 5.25], [0.0, 5.25]], [[-10.0, -1.75], [10.0, -1.75]]])
    end = np.array([[[1.0, 5.25], [1.0, 5.25]], [[10.0, -1.75], [20.0, 8.25]]])
    valid = np.array([[False, False], [True, True]])
    # left of the first segment, far from the second: +1.75
    assert numpy_reference.signed_edge_distance(np.zeros(2), start, end, valid) == pytest.approx(1.75, abs=1e-14)
    # right of the second segment (direction (1, 1)/sqrt 2), off the road: -(distance to that line)
    p = np.array([16.0, 0.25])
    expected = -abs((p[0] - 10.0) - (p[1] + 1.75)) / math.sqrt(2.0)
    assert numpy_reference.signed_edge_distance(p, start, end, valid) == pytest.approx(expected, abs=1e-14)
    # with the second segment invalid the first one decides
    valid[1, 1] = False
    assert numpy_reference.signed_edge_distance(p, start, end, valid) == pytest.approx(math.hypot(6.0, 2.0),
                                                                                       abs=1e-14)


@pytest.mark.parametrize(("speed", "lookahead", "heading", "lh"), [
    (0.0, 30.0, 0.0, 30.0),  # Lh = 0 + 30
    (8.0, 10.0, 0.0, 18.0),  # Lh = 8 m/s * 1 s + 10
    (14.0, 20.0, 0.0, 30.0),  # 34 clipped to the sensing range
    (0.0, 30.0, 0.3, 30.0),  # the vehicle frame turns with the heading ...
    (0.0, 30.0, 0.3 + 4 * math.pi, 30.0),  # ... an unwrapped one too
])
def test_edge_interval_far_ends_are_clipped_to_the_lookahead(speed, lookahead, heading, lh):
    """Right edge y = -1.75, p = origin: the segment clipped to the disc of radius Lh ends at (-x, -1.75) and
    (x, -1.75), x = sqrt(Lh^2 - 1.75^2), both at distance Lh, so gamma = atan2(R, sqrt(Lh^2 - R^2)) = asin(R / Lh);
    the nearest point (0, -1.75) is farther than R = 1.25. The interval runs from the bearing of the far end behind
    minus gamma to the bearing of the far end ahead plus gamma."""
    prm = {"planner": {"edge_lookahead": lookahead}}
    sides = numpy_reference.edge_intervals(np.zeros(2), heading, speed, *_straight_road(left=False), prm)
    x = math.sqrt(lh**2 - 1.75**2)
    gamma = math.asin(R_EDGE / lh)
    turn = heading - 4 * math.pi if heading > 2 * math.pi else heading
    low, high, active = sides[1]
    assert active and sides[0] == (0.0, 0.0, False)
    assert abs(high - (math.atan2(-1.75, x) + gamma - turn)) < 1e-12
    assert abs(low - (math.atan2(-1.75, -x) - gamma - turn)) < 1e-12


def test_edge_intervals_of_both_sides():
    prm = {"planner": {"edge_lookahead": 30.0}}
    (low_l, high_l, on_l), (low_r, high_r, on_r) = numpy_reference.edge_intervals(
        np.zeros(2), 0.0, 0.0, *_straight_road(), prm)
    gamma = math.asin(R_EDGE / 30.0)
    xl, xr = math.sqrt(900.0 - 5.25**2), math.sqrt(900.0 - 1.75**2)
    assert on_l and on_r
    assert abs(low_l - (math.atan2(5.25, xl) - gamma)) < 1e-12
    assert abs(high_l - (math.atan2(5.25, -xl) + gamma)) < 1e-12
    assert abs(low_r - (math.atan2(-1.75, -xr) - gamma)) < 1e-12
    assert abs(high_r - (math.atan2(-1.75, xr) + gamma)) < 1e-12


@pytest.mark.parametrize("heading", [0.0, 0.5, -2.0])
def test_edge_interval_inside_r_blocks_a_half_plane(heading):
    """p = (0, -1): 0.75 m from the right edge y = -1.75, inside R = 1.25: [beta_n - pi/2, beta_n + pi/2] with
    beta_n the vehicle-frame bearing of the nearest point (0, -1.75), i.e. -pi/2 - heading (wrapped)."""
    sides = numpy_reference.edge_intervals(np.array([0.0, -1.0]), heading, 5.0, *_straight_road(left=False))
    beta_n = float(numpy_reference.wrap(-math.pi / 2 - heading))
    low, high, active = sides[1]
    assert active
    assert abs(low - (beta_n - math.pi / 2)) < 1e-12 and abs(high - (beta_n + math.pi / 2)) < 1e-12


def test_edge_interval_of_a_split_segment_is_the_whole_segments():
    """The same straight edge as two collinear segments meeting at x = 0: the side's interval (step 3, around the
    bearing of the nearest segment, the first one on the tie) is the single segment's interval."""
    prm = {"planner": {"edge_lookahead": 30.0}}
    start = np.array([[[0.0, 0.0], [0.0, 0.0]], [[-50.0, -1.75], [0.0, -1.75]]])
    end = np.array([[[1.0, 0.0], [1.0, 0.0]], [[0.0, -1.75], [50.0, -1.75]]])
    valid = np.array([[False, False], [True, True]])
    split = numpy_reference.edge_intervals(np.zeros(2), 0.0, 0.0, start, end, valid, prm)[1]
    whole = numpy_reference.edge_intervals(np.zeros(2), 0.0, 0.0, *_straight_road(left=False), prm)[1]
    assert split[2] and abs(split[0] - whole[0]) < 1e-12 and abs(split[1] - whole[1]) < 1e-12


def test_edge_interval_inactive_and_point_segments():
    # out of the look-ahead (Lh = 10 at v = 0), or invalid: no interval
    prm = {"planner": {"edge_lookahead": 10.0}}
    far = numpy_reference.edge_intervals(np.zeros(2), 0.0, 0.0, *_straight_road(left_y=10.5, right_y=-10.5), prm)
    assert [side[2] for side in far] == [False, False]
    # a zero-length segment 8 m ahead (within Lh): a point, blocking +-asin(R / 8) around its bearing
    start = np.array([[[8.0, 0.0]], [[100.0, 0.0]]])
    end = start.copy()
    valid = np.array([[True], [True]])
    (low, high, active), (_, _, far_point) = numpy_reference.edge_intervals(np.zeros(2), 0.0, 0.0, start, end, valid,
                                                                          prm)
    assert active and not far_point
    assert abs(low + math.asin(R_EDGE / 8.0)) < 1e-12 and abs(high - math.asin(R_EDGE / 8.0)) < 1e-12


def test_free_sectors_between_the_road_edges():
    """No obstacle, both edges: the only free gap runs from the right edge's high end to the left edge's low end
    (each side is one more row; the wrap copies fall outside the field of view); the target straight ahead lies in
    it and costs 0, so it is chosen."""
    prm = {"planner": {"edge_lookahead": 30.0}}
    result = numpy_reference.free_sectors(np.zeros(2), 0.0, 0.0, np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1),
                                          np.zeros(1, dtype=bool), 0.0, 0.0, prm,
                                          **_as_kwargs(_straight_road()))
    gamma = math.asin(R_EDGE / 30.0)
    right = math.atan2(-1.75, math.sqrt(900.0 - 1.75**2)) + gamma
    left = math.atan2(5.25, math.sqrt(900.0 - 5.25**2)) - gamma
    a, b = result["gaps"]
    assert a.shape == (2 * (1 + 2) + 1,)
    open_gaps = np.flatnonzero(b - a > 0.0)
    assert open_gaps.size == 1
    assert abs(a[open_gaps[0]] - right) < 1e-12 and abs(b[open_gaps[0]] - left) < 1e-12
    assert result["has_candidate"] and result["direction"] == 0.0


def test_step_reward_off_road_term():
    kwargs = {"prev_position": np.zeros(2), "position": np.array([0.5, 0.0]), "prev_heading": 0.0, "heading": 0.0,
              "goal": np.array([50.0, 0.0])}
    plain = numpy_reference.step_reward(clearance=math.inf, reward_params={}, **kwargs)
    off = numpy_reference.step_reward(clearance=math.inf, reward_params={}, off_road=True, **kwargs)
    both = numpy_reference.step_reward(clearance=-0.1, reward_params={"r_off_road": -4.0}, off_road=True, **kwargs)
    assert plain["collision"] == 0.0 and off["collision"] == -15.0 and both["collision"] == -19.0
    assert off["total"] == pytest.approx(plain["total"] - 15.0, abs=1e-12)


def _straight_scenario(obstacle=True):
    """A 60 m straight path along +x, the vehicle on it at 10 m/s, optionally a parked car 25 m ahead."""
    path = np.stack([np.linspace(0.0, 60.0, 7), np.zeros(7)], 1)
    position = np.array([[25.0, 0.3], [0.0, 0.0]])
    valid = np.array([obstacle, False])
    state = {"x": 0.0, "y": 0.0, "heading": 0.0, "speed": 10.0, "steer": 0.0}
    return (path, position, np.zeros((2, 2)), np.array([1.0, 1.0]), valid, state, 5.0)


def test_without_edges_the_loop_is_unchanged():
    """edges=None, edges with no valid segment and edges never within the look-ahead: the same closed loop (the
    plain reference); only the edge metrics differ."""
    scenario = _straight_scenario()
    plain_trajectory, plain = numpy_reference.simulate(*scenario, horizon=200)
    assert plain["success"] and "off_road" not in plain
    road_off = _as_kwargs(_straight_road(left=False, right=False))
    far_road = _as_kwargs(_straight_road(left_y=100.0, right_y=-100.0, x0=-100.0, x1=300.0))
    results = {}
    for name, edges in (("no valid segment", road_off), ("far away", far_road)):
        trajectory, metrics = numpy_reference.simulate(*scenario, horizon=200, **edges)
        for key, values in plain_trajectory.items():
            np.testing.assert_array_equal(trajectory[key], values, err_msg=f"{name}: {key}")
        assert {key: metrics[key] for key in plain} == plain, name
        assert metrics["off_road"] is False and metrics["time_off_road"] == 0.0, name
        results[name] = metrics
    assert results["no valid segment"]["min_edge_clearance"] == math.inf
    y = plain_trajectory["y"][: plain["steps"]]
    expected = float(np.min(np.minimum(100.0 - y, y + 100.0))) - 1.0
    assert results["far away"]["min_edge_clearance"] == pytest.approx(expected, abs=1e-12)


def test_leaving_the_road_terminate_and_record():
    """A right edge at y = -0.5 along the whole path: the vehicle (r_v = 1) is off the road after its first step."""
    scenario = _straight_scenario(obstacle=False)
    edges = _as_kwargs(_straight_road(left_y=6.0, right_y=-0.5, x0=-10.0, x1=100.0))
    trajectory, m = numpy_reference.simulate(*scenario, horizon=200, road_departure="terminate", **edges)
    assert m["steps"] == 1 and m["off_road"] and not (m["success"] or m["collision"] or m["timeout"])
    assert m["time_off_road"] == 0.05 and m["reward_collision"] == -15.0 and bool(np.all(trajectory["done"]))
    assert m["min_edge_clearance"] == pytest.approx(trajectory["y"][0] + 0.5 - 1.0, abs=1e-12)
    trajectory, m = numpy_reference.simulate(*scenario, horizon=200, road_departure="record", **edges)
    y = trajectory["y"][: m["steps"]]
    off = int(np.sum(y + 0.5 - 1.0 < 0.0))
    assert m["steps"] > 1 and m["off_road"] and off > 1
    assert m["time_off_road"] == pytest.approx(0.05 * off, abs=1e-12)
    assert m["reward_collision"] == pytest.approx(-15.0 * off, abs=1e-9)
    assert m["min_edge_clearance"] == pytest.approx(float(np.min(y)) + 0.5 - 1.0, abs=1e-12)
    assert m["timeout"] == (not m["success"] and not m["collision"])
    with pytest.raises(ValueError):
        numpy_reference.simulate(*scenario, horizon=5, road_departure="stop", **edges)
    with pytest.raises(ValueError):
        numpy_reference.simulate(*scenario, horizon=5, edge_start=edges["edge_start"])


# ----------------------------------------------------------------------------------------------------------------
# Road edges: the JAX loop against the reference (skipped while jaxavoid's scenarios carry no edges)
# ----------------------------------------------------------------------------------------------------------------
# A deliberately weak edge setting, so that some vehicles do leave the road: no margin (R = r_v) and a look-ahead
# of 0.2 s of driving only.
WEAK_EDGES = {"planner.edge_margin": 0.0, "planner.edge_lookahead": 0.0, "planner.edge_preview": 0.2}


def _road_scenarios(seed, count, **options):
    """random_road scenarios with a road (call under float64); skip while jaxavoid has no road edges. ``options``
    go to random_road (with road=True)."""
    scenarios = jaxavoid.random_road(jax.random.key(seed), count, **({"road": True} | options if options else {}))
    if getattr(scenarios, "edges", None) is None and "road" in inspect.signature(jaxavoid.random_road).parameters:
        scenarios = jaxavoid.random_road(jax.random.key(seed), count, road=True)  # a road not (yet) the default
    if getattr(scenarios, "edges", None) is None:
        pytest.skip("road edges not in jaxavoid yet")
    for i in range(count):
        assert np.any(np.asarray(scenarios[i].edges.valid)), f"scenario {i} has no valid edge segment"
    return scenarios


def _road_comparison(seed, count, changes, road_departure, **options):
    with jax.enable_x64(True):
        scenarios = _road_scenarios(seed, count, **options)
        params = jaxavoid.Params().replace(**changes)
        config = jaxavoid.SimConfig(horizon=HORIZON, record=True, road_departure=road_departure)
        episode = jaxavoid.evaluate(scenarios, params, config)
        assert episode.trajectory.vehicle.x.dtype == np.float64
        metrics = _assert_episodes_match(episode, scenarios, count, params, config)
    for i, m in enumerate(metrics):
        assert {"off_road", "min_edge_clearance", "time_off_road"} <= m.keys(), i
    return metrics, config


def test_road_rollout_matches_numpy_reference():
    """50 random roads, the paper's method, defaults, terminate mode, full horizon: the same trajectories and the
    same value of every metric the reference computes (the edge metrics included), and the road is close. Some of
    them squeeze past a parked car (spec "Squeezing past"), and some take the pass line beside a parked car for
    want of a free sector (its rule 6), so those rules are compared too."""
    metrics, _ = _road_comparison(11, COUNT, {}, "terminate")
    assert sum(m["squeezed_steps"] > 0 for m in metrics) >= 3
    assert sum(m["stuck_pass_steps"] > 0 for m in metrics) >= 1
    for i, m in enumerate(metrics):
        assert m["success"] + m["collision"] + m["off_road"] + m["timeout"] == 1, i
    clearance = np.array([m["min_edge_clearance"] for m in metrics])
    assert np.all(np.isfinite(clearance)) and np.any(clearance < 1.0)
    assert any(m["success"] for m in metrics)


def test_road_record_mode_matches_numpy_reference():
    """record mode, the weak edge setting, a handful of roads: vehicles leave the road and drive on, and both loops
    agree on every step and every metric. The obstacles move at constant velocity (lane_traffic=False): on these
    roads it is the oncoming cars drifting out of their lane on the bends that push the vehicles over the edge;
    lane traffic is compared in test_road_rollout_matches_numpy_reference."""
    metrics, config = _road_comparison(11, 8, WEAK_EDGES, "record", lane_traffic=False)
    off = [m for m in metrics if m["off_road"]]
    assert off, "no vehicle left the road: the edges are not exercised"
    assert any(m["time_off_road"] > 10 * config.dt for m in off)  # record mode does not stop at the edge
    for m in metrics:
        assert m["off_road"] == (m["time_off_road"] > 0.0)
        assert m["timeout"] == (not m["success"] and not m["collision"])


def test_road_departure_terminates_like_the_reference():
    """terminate mode, the weak edge setting: some episodes end off the road (one off-road step), exactly one
    outcome each, and both loops agree."""
    metrics, config = _road_comparison(11, 8, WEAK_EDGES, "terminate")
    ended_off = [m for m in metrics if m["off_road"]]
    assert ended_off, "no episode ended off the road: the edges are not exercised"
    for m in ended_off:
        assert m["time_off_road"] == pytest.approx(config.dt) and m["steps"] < HORIZON
        assert m["reward_collision"] <= -15.0
    for m in metrics:
        assert m["success"] + m["collision"] + m["off_road"] + m["timeout"] == 1
